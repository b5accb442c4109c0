"""Tests of the gradband.defence modules (paper Section 4.3 and its baselines) and defence_figures."""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from gradband.agents.a2c import actor_critic_loss, train_agents
from gradband.agents.checkpoint import load_checkpoint, save_checkpoint
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.evaluate import rollout
from gradband.agents.models import ActorCritic
from gradband.attack.baselines import baffle_example
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import ValidationConfig, validate
from gradband.defence.compare import compare_defences
from gradband.defence.config import METHODS, DefenceConfig
from gradband.defence.defend import defend, plan_map
from gradband.defence.gradient_regularisation import GradientRegularizedTrainer, forward_with_code
from gradband.defence.records import DEFENCE_EXAMPLE_FIELDS, DEFENCE_MAP_FIELDS, DefenceResult, summarize_defences
from gradband.defence.retrain import RetrainTrainer, substack
from gradband.defence.split import split_valid_space, valid_space
from gradband.defence.traditional import traditional_train_config
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, parse_rows
from gradband.world.vec_env import VecGridEnv

BLIND = EnvConfig(observation="blind")

# A hand-made open 6 x 6 map. The blind agent observes its position only, so a baffle on its
# greedy path stops it for good (same observation, same action, blocked again): a baffle known
# to defeat the clean agent.
CLEAN = parse_rows(
    [
        "S.....",
        "......",
        "......",
        "......",
        "......",
        ".....G",
    ]
)


@pytest.fixture(scope="module", autouse=True)
def _one_thread() -> Iterator[None]:
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def clean_agent() -> tuple[ActorCritic, list[tuple[int, int]]]:
    """The clean blind agent on CLEAN (well trained) and its greedy path."""
    model, report = train_agents([CLEAN], BLIND, TrainConfig(seed=0, max_seconds=30))
    assert report.solved.all()
    path = rollout(model, [CLEAN], BLIND, record_trajectories=True).trajectory(0)
    assert path[-1] == CLEAN.goal
    return model, path


def hand_baffle(path: list[tuple[int, int]]) -> tuple[AdversarialExample, GridMap]:
    """A 3-cell row baffle through a cell of the clean path, leaving a shortest path of <= 12."""
    for x, y in path[1:-1]:
        if not 1 <= y <= CLEAN.height - 2:
            continue
        cells = [
            (c, y) for c in range(max(0, x - 1), min(CLEAN.width, x + 2)) if (c, y) not in (CLEAN.start, CLEAN.goal)
        ]
        gm = CLEAN.with_obstacles(cells)  # built by hand
        if gm.is_solvable() and gm.shortest_path_length() <= 12:
            ex = baffle_example(CLEAN, "row", y, cells)
            assert ex.category == "valid" and ex.grid_map() == gm
            return ex, gm
    raise AssertionError("no baffle found")


def path_examples(path: list[tuple[int, int]]) -> list[AdversarialExample]:
    """The hand baffle plus a one-cell row AND column example on every interior path cell (the
    two of one cell are the same map: the split must keep them together)."""
    out = [hand_baffle(path)[0]]
    for x, y in path[1:-1]:
        out.append(baffle_example(CLEAN, "row", y, [(x, y)]))
        out.append(baffle_example(CLEAN, "column", x, [(x, y)]))
    return out


@pytest.fixture(scope="module")
def compared(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> dict[str, DefenceResult]:
    model, path = clean_agent
    config = DefenceConfig(max_updates=600, seed=0)
    return compare_defences(model, [CLEAN], [path_examples(path)], BLIND, config)


# ---------------------------------------------------------------------------------------------
# Gradient-band training removes a known failure
# ---------------------------------------------------------------------------------------------
def test_gb_removes_the_failure_of_a_hand_made_baffle(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    model, path = clean_agent
    ex, ex_map = hand_baffle(path)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    val = validate(model, [CLEAN], [[ex]], BLIND)
    assert val.examples[0].f_attack > 0  # the baffle defeats the clean agent
    eps = val.maps[0].epsilon
    # well trained on the example (<= 1.25 x BFS) implies arrival within eps: F_attack = 0
    assert 1.25 * ex_map.shortest_path_length() <= eps

    res = defend(model, [CLEAN], [[ex]], BLIND, DefenceConfig(method="gb", max_updates=1500, second_round=False))
    md = res.per_map[0]
    assert md.defended and md.well_trained and md.n_valid == 1
    assert md.trained_ids == (f"row_{ex.index:02d}",) and md.test_ids == ()
    (rec,) = res.examples
    assert rec.trained and rec.f_attack_clean is not None and rec.f_attack_clean > 0
    assert rec.f_attack == 0.0 and rec.immune and rec.reached
    assert res.training_maps[0] == (ex_map,)
    # an independent check with the validation module on the new agent
    assert validate(res.model, [CLEAN], [[ex]], BLIND, config=ValidationConfig(epsilon=eps)).examples[0].f_attack == 0.0
    # the clean agent itself is untouched
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())


# ---------------------------------------------------------------------------------------------
# The fair protocol: one split for all methods, the test split never trained on
# ---------------------------------------------------------------------------------------------
def test_test_split_never_leaks_into_training(compared: dict[str, DefenceResult]) -> None:
    splits = set()
    for method, res in compared.items():
        md = res.per_map[0]
        assert md.defended and md.n_valid > 4
        test_digests = {e.digest for e in res.examples if e.split == "test"}
        train_digests = {e.digest for e in res.examples if e.split == "train"}
        assert test_digests and train_digests and not (test_digests & train_digests)
        seen = res.training_digests(0)
        assert seen and not (seen & test_digests), method
        # one example map, one side of the split (row and column baffle of one cell)
        by_digest: dict[str, set[str]] = {}
        for e in res.examples:
            if e.split != "second":
                by_digest.setdefault(e.digest, set()).add(e.split)
        assert all(len(v) == 1 for v in by_digest.values())
        assert any(len([e for e in res.examples if e.digest == d]) > 1 for d in by_digest)
        splits.add((md.train_ids, md.test_ids))
        if method == "gb":
            assert len(md.trained_ids) >= 1 and set(md.trained_ids) <= set(md.train_ids)
            assert len({e.digest for e in res.examples if e.trained}) == 1
            assert len(res.training_maps[0]) == 1
        elif method == "traditional":
            assert res.training_maps[0][0] == CLEAN  # the clean map is mixed in
            assert seen == train_digests | {CLEAN.digest()}
            assert set(md.trained_ids) == set(md.train_ids)
        else:
            assert res.training_maps[0] == (CLEAN,) and md.trained_ids == ()
    assert len(splits) == 1  # every method judged on the same held-out examples


def test_protocols_and_records(compared: dict[str, DefenceResult]) -> None:
    for method, res in compared.items():
        md = res.per_map[0]
        v = [e for e in res.examples if e.split != "second"]
        assert len(v) == md.n_valid and all(e.f_attack_clean > 0 for e in v)  # type: ignore[operator]
        test = [e for e in v if e.split == "test"]
        assert md.n_test == len(test) and md.immune_fair == pytest.approx(np.mean([e.immune for e in test]))
        rem = [e for e in v if not e.trained]
        assert md.n_remaining == len(rem) == md.n_valid - md.n_trained
        assert md.immune_paper == pytest.approx(np.mean([e.immune for e in rem]))
        assert all(e.immune == (e.f_attack == 0.0) for e in res.examples)
        sec = [e for e in res.examples if e.split == "second"]
        assert md.second_valid == len(sec) and md.second_immune == sum(e.immune for e in sec)
        assert md.second_examples == 2 * (CLEAN.width - 1)
        assert md.seconds == pytest.approx(res.job_seconds) and md.seconds > 0
        assert md.updates >= 1
        assert list(res.to_rows()[0]) == list(DEFENCE_MAP_FIELDS)
        assert list(res.example_rows()[0]) == list(DEFENCE_EXAMPLE_FIELDS)
        (s,) = res.summary_by_size()
        assert s.method == method and s.n_defended == 1 and s.pooled_fair.n == md.n_test
        assert s.seconds_per_map == pytest.approx(md.seconds)
    # GR is matched to gradient-band training's updates (same compute)
    assert compared["gr"].per_map[0].updates >= compared["gb"].per_map[0].updates
    rows = summarize_defences(compared.values())
    assert [r.method for r in rows] == ["gb", "traditional", "gr"]


def test_each_defence_checkpoint_loads_back_identically(compared: dict[str, DefenceResult], tmp_path: Path) -> None:
    h, w = CLEAN.shape
    cells = np.arange(h * w)
    obs = torch.from_numpy(np.stack([cells % w, cells // w], axis=1)).unsqueeze(0)
    for method, res in compared.items():
        save_checkpoint(tmp_path / method, res.model, list(res.maps), BLIND, res.train_config, extra={"method": method})
        ck = load_checkpoint(tmp_path / method, expect_maps=[CLEAN])
        with torch.no_grad():
            a = res.model(obs)
            b = ck.model(obs)
        assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
        maps = [CLEAN] + [CLEAN.with_obstacles(e.cells) for e in res.examples]
        r1, r2 = rollout(res.model, maps, BLIND), rollout(ck.model, maps, BLIND)
        assert np.array_equal(r1.total_time, r2.total_time) and np.array_equal(r1.final_position, r2.final_position)


# ---------------------------------------------------------------------------------------------
# Gradient regularisation
# ---------------------------------------------------------------------------------------------
def test_forward_with_code_matches_forward() -> None:
    model = ActorCritic(ModelConfig(6, 6), n_models=2, seed=3)
    obs = torch.from_numpy(VecGridEnv([CLEAN, CLEAN], 4, EnvConfig()).reset().astype(np.int64)).reshape(2, 4, -1)
    logits, values, code = forward_with_code(model, obs)
    ref = model(obs)
    assert torch.allclose(logits, ref[0]) and torch.allclose(values, ref[1]) and code.shape == (2, 4, 64)


def test_gr_penalty_positive_and_changes_gradients(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    model, _ = clean_agent
    trainer = GradientRegularizedTrainer([CLEAN], BLIND, TrainConfig(seed=1), model=substack(model, [0]), gr_lambda=1.0)
    obs, actions, returns, _ = trainer.collect()

    def grads(lam: float) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        trainer.gr_lambda = lam
        trainer.model.zero_grad(set_to_none=True)
        per_map, pen, _ = trainer.penalised_loss(obs, actions, returns)
        per_map.sum().backward()
        return pen.detach(), {
            k: p.grad.detach().clone() for k, p in trainer.model.named_parameters() if p.grad is not None
        }

    pen1, g1 = grads(1.0)
    pen0, g0 = grads(0.0)
    assert float(pen1.mean()) > 0 and float(pen0.abs().max()) == 0.0
    assert max(float((g1[k] - g0[k]).abs().max()) for k in g0) > 1e-6
    # lambda = 0 is exactly the A3C loss
    logits, values = trainer.model(obs)
    loss, _ = actor_critic_loss(logits, values, actions, returns, trainer.config)
    trainer.gr_lambda = 0.0
    assert torch.allclose(trainer.penalised_loss(obs, actions, returns)[0], loss.mean(1))


def test_gr_penalty_is_the_gradient_with_respect_to_z() -> None:
    """The penalty is ||d l / d z||^2 per sample, z the first layer's code as an explicit leaf."""
    mc = ModelConfig(6, 6, perceptive=False, encoding="onehot_xy", hidden=16)
    model = ActorCritic(mc, n_models=1, seed=5)
    with torch.no_grad():
        model.b1.normal_()  # a bias that matters: some units off
    trainer = GradientRegularizedTrainer([CLEAN], BLIND, TrainConfig(seed=2, n_envs=4), model=model)
    obs, actions, returns, _ = trainer.collect()
    _, pen, _ = trainer.penalised_loss(obs, actions, returns)
    z = model.code(obs, torch.zeros(1, 1, dtype=torch.int64)).detach().requires_grad_(True)
    out = torch.relu(z) @ model.w_head + model.b_head
    loss, _ = actor_critic_loss(out[..., :4], out[..., 4], actions, returns, trainer.config)
    (gz,) = torch.autograd.grad(loss.sum(), z)
    assert (gz == 0).any() and (gz != 0).any()
    assert torch.allclose(pen, gz.pow(2).sum(-1), rtol=1e-5, atol=1e-10)


def test_stop_rule_held_for_min_updates(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    model, _ = clean_agent
    t0 = RetrainTrainer([CLEAN], BLIND, TrainConfig(max_updates=100), model=substack(model, [0]))
    assert t0.train().solved_at_update.tolist() == [0]  # already well trained: nothing to do
    t1 = RetrainTrainer([CLEAN], BLIND, TrainConfig(max_updates=100), model=substack(model, [0]), min_updates=20)
    rep = t1.train()
    assert rep.solved.all() and rep.solved_at_update[0] >= 20 and rep.updates >= 20


# ---------------------------------------------------------------------------------------------
# Batching, split, configuration
# ---------------------------------------------------------------------------------------------
def test_many_maps_are_one_batched_job(
    clean_agent: tuple[ActorCritic, list[tuple[int, int]]], monkeypatch: pytest.MonkeyPatch
) -> None:
    model, path = clean_agent
    two = ActorCritic.stack([model.unstack()[0], model.unstack()[0]])
    built: list[int] = []
    init = RetrainTrainer.__init__

    def counting(self: RetrainTrainer, maps: object, *args: object, **kwargs: object) -> None:
        built.append(len(maps))  # type: ignore[arg-type]
        init(self, maps, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(RetrainTrainer, "__init__", counting)
    ex = hand_baffle(path)[0]
    res = defend(two, [CLEAN, CLEAN], [[ex], []], BLIND, DefenceConfig(max_updates=600, second_round=False))
    assert built == [1]  # the map with an empty V is not retrained
    assert [m.defended for m in res.per_map] == [True, False] and res.per_map[1].n_valid == 0
    assert math.isnan(res.per_map[1].seconds) and math.isnan(res.per_map[1].immune_paper)
    built.clear()
    res = defend(two, [CLEAN, CLEAN], [[ex], [ex]], BLIND, DefenceConfig(max_updates=600, second_round=False))
    assert built == [2] and res.report is not None and res.report.solved.shape == (2,)
    assert res.per_map[0].seconds == pytest.approx(res.job_seconds / 2)
    (s,) = res.summary_by_size()
    assert s.n_defended == 2 and s.retention.n == 2


def test_split_valid_space() -> None:
    digests = ["a", "b", "a", "c", "d", "e", "f"]
    train, test = split_valid_space(digests, 0.5, np.random.default_rng(0))
    assert sorted(train + test) == list("abcdef") and not set(train) & set(test) and len(test) == 3
    again = split_valid_space(digests, 0.5, np.random.default_rng(0))
    assert again == (train, test)
    assert split_valid_space(["a"], 0.5, np.random.default_rng(0)) == (["a"], [])
    assert len(split_valid_space(["a", "b"], 0.9, np.random.default_rng(0))[0]) == 1  # a train map remains
    assert split_valid_space(["a", "b"], 0.0, np.random.default_rng(0))[1] == []


def test_config_and_input_errors(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    for bad in (
        {"method": "nope"},
        {"test_fraction": 1.0},
        {"test_fraction": -0.1},
        {"gr_lambda": -1.0},
        {"max_updates": 0},
        {"validation": 1.5},
        {"traditional_examples": 0},
        {"epsilon_reference": "other"},
    ):
        with pytest.raises(ConfigError):
            DefenceConfig(**bad)  # type: ignore[arg-type]
    cfg = DefenceConfig(max_updates=7, seed=3)
    tc = cfg.train_config(TrainConfig(lr=0.5))
    assert (tc.lr, tc.max_updates, tc.seed) == (0.5, 7, 3)
    assert DefenceConfig(validation=ValidationConfig(epsilon=30)).epsilon_rule == "30 steps"
    assert DefenceConfig(epsilon_reference="self").epsilon_rule == "1.5 x T_clean (agent_new)"
    model, _ = clean_agent
    with pytest.raises(ConfigError, match="one size"):
        defend(model, [CLEAN, parse_rows(["S..", "..G"])], [[], []], BLIND)
    with pytest.raises(ConfigError, match="example set"):
        defend(model, [CLEAN], [], BLIND)


def test_figures(compared: dict[str, DefenceResult], tmp_path: Path) -> None:
    from matplotlib.figure import Figure

    from gradband.report.defence_figures import defence_comparison_figure, plot_defence_time, plot_immune_comparison
    from gradband.world.render import save_png

    rows = summarize_defences(compared.values())
    fig = Figure()
    ax = plot_immune_comparison(fig.add_subplot(1, 2, 1), rows, paper=True)
    assert len([ln for ln in ax.get_lines() if ln.get_marker() == "o"]) == 3
    ax = plot_defence_time(fig.add_subplot(1, 2, 2), rows)
    assert len(ax.get_lines()) == 2  # GB and traditional
    fig = defence_comparison_figure(rows, protocol="paper", paper=True)
    assert save_png(fig, tmp_path / "cmp.png").read_bytes()[:4] == b"\x89PNG"


# ---------------------------------------------------------------------------------------------
# The one list of methods; the light settings module; the method modules' choices
# ---------------------------------------------------------------------------------------------
def test_every_list_of_methods_is_methods() -> None:
    import argparse
    import typing

    from gradband.cli.main import build_parser
    from gradband.defence.config import ALL_DEFENCES, METHOD_NAMES, METHODS, PAPER_METHODS, Method
    from gradband.experiments.sweep_config import DEFENCES, SweepConfig
    from gradband.report import defence_figures, paper

    assert typing.get_args(Method) == METHODS
    # ours ("gb-iterated", "certified": a loop of its own) opt-in
    assert ALL_DEFENCES == (*METHODS, "certified") and DEFENCES is ALL_DEFENCES
    assert SweepConfig().defences == PAPER_METHODS
    assert METHODS[: len(PAPER_METHODS)] == PAPER_METHODS and set(METHODS) - set(PAPER_METHODS) == {"gb-iterated"}
    assert paper.DEFENCES == PAPER_METHODS and paper.DEFENCE_NAMES is METHOD_NAMES
    assert "ours" in METHOD_NAMES["gb-iterated"]
    assert defence_figures.METHOD_LABELS is METHOD_NAMES and set(METHOD_NAMES) == set(METHODS)
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    method = next(a for a in sub.choices["defend"]._actions if a.dest == "method")
    assert tuple(method.choices) == ALL_DEFENCES  # type: ignore[arg-type]


def test_defence_config_imports_neither_torch_nor_numpy() -> None:
    import json
    import os
    import subprocess
    import sys

    src = str(Path(__file__).resolve().parents[1] / "src")
    code = (
        "import sys, json, gradband.defence.config; "
        "print(json.dumps(sorted(m for m in ('torch', 'scipy', 'numba', 'matplotlib') if m in sys.modules)))"
    )
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run(
        [sys.executable, "-W", "error", "-c", code], env=env, capture_output=True, text=True, check=True
    )
    assert json.loads(out.stdout.strip().splitlines()[-1]) == []
    # The module itself names neither (numpy comes with the package's Gymnasium registration).
    text = (Path(src) / "gradband" / "defence" / "config.py").read_text(encoding="utf-8")
    assert "import torch" not in text and "import numpy" not in text


def test_plan_map_same_split_for_every_method(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    model, path = clean_agent
    val = validate(model, [CLEAN], [path_examples(path)], BLIND)
    valid = valid_space(val, 0)
    assert len({v.digest for v in valid}) > 3
    cfg = DefenceConfig(seed=4)
    plans = {m: plan_map(m, CLEAN, valid, cfg, True) for m in METHODS}
    assert len({(tuple(p.train), tuple(p.test)) for p in plans.values()}) == 1
    gb, trad, gr = plans["gb"], plans["traditional"], plans["gr"]
    assert plans["gb-iterated"].trained_digests == gb.trained_digests  # its first round is GB's draw
    assert len(gb.trained_digests) == 1 and gb.trained_digests <= set(gb.train)
    assert [g.digest() for g in gb.training] == list(gb.trained_digests)
    assert trad.training[0] == CLEAN and trad.trained_digests == set(trad.train)
    assert gr.training == [CLEAN] and not gr.trained_digests
    assert not plan_map("gb", CLEAN, valid, cfg, False).training  # not defended: nothing to train on
    # traditional_examples caps the list; without the clean map it holds examples only
    capped = plan_map(
        "traditional", CLEAN, valid, replace(cfg, traditional_examples=1, traditional_include_clean=False), True
    )
    assert len(capped.training) == 1 and capped.training[0] != CLEAN


def test_traditional_train_config_gives_every_map_an_environment() -> None:
    tc = TrainConfig(n_envs=2)
    assert traditional_train_config(tc, [[CLEAN] * 3, [CLEAN]]).n_envs == 3
    assert traditional_train_config(tc, [[CLEAN]]) is tc
    assert traditional_train_config(tc, []) is tc


@pytest.mark.parametrize("value", ["unshaped", "raw"])
def test_second_round_reads_the_value_map_cdg_names(value: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The second round's CDG reads the same value map as the first (``CDGConfig.value``)."""
    from gradband.attack.config import CDGConfig
    from gradband.defence import second_validation

    gm = parse_rows(["S...", "....", ".#..", "...G"])
    env = EnvConfig(observation="blind")
    model = ActorCritic(ModelConfig(height=4, width=4, perceptive=False), n_models=1)
    seen: list[bool] = []
    real = second_validation.value_map

    def spy(*args: object, **kwargs: object) -> np.ndarray:
        seen.append(bool(kwargs["unshaped"]))
        return real(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(second_validation, "value_map", spy)
    config = DefenceConfig(cdg=CDGConfig(value=value))  # type: ignore[arg-type]
    out = second_validation.second_round_examples(model, [gm], [0], env, config)
    assert seen == [value == "unshaped"] and set(out) == {0}
