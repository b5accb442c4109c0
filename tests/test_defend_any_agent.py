"""Retraining and defending agents gradband did not train per map (gradband.agents.retraining,
gradband.defence.any_agent): a tiny generalist, a tiny SB3 PPO, refusals, determinism."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from cli_helpers import CapSys, assert_one_line_error, run
from generalist_helpers import TINY
from gradband.agents import generalist as G
from gradband.agents.evaluate import rollout
from gradband.agents.planner import LocalPlanner
from gradband.agents.retraining import RetrainBudget, retrain, retrain_refusal
from gradband.attack.baselines import baffle_example
from gradband.defence.any_agent import defend_agent, defended_maps
from gradband.defence.config import DefenceConfig
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, parse_rows

LOCAL = EnvConfig(observation="local")
#: Open 6 x 6 maps, start top left, destination bottom right (the tiny generalist's maps).
OPEN = parse_rows(["S.....", "......", "......", "......", "......", ".....G"])
#: A wall with a gap: the baffle that closes the near gap forces a detour through the far one.
WALL = parse_rows(["S.....", "......", "..#.##", "......", "......", ".....G"])


@pytest.fixture(scope="module")
def agent() -> G.GeneralistAgent:
    return G.train_generalist(TINY, LOCAL)[0]


def _solves(agent: G.GeneralistAgent, gm: GridMap) -> bool:
    res = rollout(agent, [gm])
    return bool(res.reached[0]) and int(res.total_time[0]) <= 1.25 * gm.shortest_path_length(4)


def _baffles(gm: GridMap) -> list:
    """Every non-blocking single-cell and two-cell row baffle of ``gm``."""
    out = []
    free = [(x, y) for y in range(gm.height) for x in range(gm.width) if not gm.obstacles[y, x]]
    for x, y in free:
        if (x, y) in (gm.start, gm.goal):
            continue
        for cells in (((x, y),), ((x, y), (x + 1, y))):
            if any(c[0] >= gm.width or gm.obstacles[c[1], c[0]] or c in (gm.start, gm.goal) for c in cells):
                continue
            ex = baffle_example(gm, "row", y, cells, 4)
            if ex.category == "valid":
                out.append(ex)
    return out


# -- retraining ---------------------------------------------------------------------------------
def test_retrain_generalist_learns_a_new_map_and_leaves_the_agent_alone(agent: G.GeneralistAgent) -> None:
    before = {k: v.clone() for k, v in agent.net.state_dict().items()}
    target = parse_rows(["S.....", "####..", "......", "..####", "......", ".....G"])
    out = retrain(agent, [target], RetrainBudget(max_updates=200, max_seconds=60))
    assert out.solved and out.success == 1.0 and _solves(out.agent, target)  # type: ignore[arg-type]
    assert out.updates >= 1 and out.samples > 0
    for k, v in agent.net.state_dict().items():  # the given agent is unchanged
        assert bool((v == before[k]).all())


def test_retrain_stops_at_once_when_solved_unless_min_updates(agent: G.GeneralistAgent) -> None:
    assert _solves(agent, OPEN)
    out = retrain(agent, [OPEN], RetrainBudget(max_updates=50))
    assert out.updates == 0 and out.agent.net is not agent.net  # type: ignore[attr-defined]
    forced = retrain(agent, [OPEN], RetrainBudget(max_updates=50, min_updates=3, eval_every=5))
    assert forced.updates == 3
    changed = any(
        not bool((a == b).all())
        for a, b in zip(agent.net.state_dict().values(), forced.agent.net.state_dict().values(), strict=True)  # type: ignore[attr-defined]
    )
    assert changed


def test_retrain_is_deterministic(agent: G.GeneralistAgent) -> None:
    target = parse_rows(["S.....", "####..", "......", "......", "......", ".....G"])
    a = retrain(agent, [target], RetrainBudget(max_updates=10, min_updates=10, seed=3))
    b = retrain(agent, [target], RetrainBudget(max_updates=10, min_updates=10, seed=3))
    for x, y in zip(a.agent.net.state_dict().values(), b.agent.net.state_dict().values(), strict=True):  # type: ignore[attr-defined]
        assert bool((x == y).all())


def test_retrain_refusals(agent: G.GeneralistAgent) -> None:
    planner = LocalPlanner(LOCAL, 6, 6)
    assert "cannot retrain LocalPlanner" in (retrain_refusal(planner) or "")
    with pytest.raises(ConfigError, match="cannot retrain LocalPlanner"):
        retrain(planner, [OPEN])
    assert retrain_refusal(agent) is None
    with pytest.raises(ConfigError, match="at least one GridMap"):
        retrain(agent, [])
    small = parse_rows(["S..", "...", "..G"])
    with pytest.raises(ConfigError, match="one size"):
        retrain(agent, [OPEN, small])
    with pytest.raises(ConfigError, match="min_updates"):
        RetrainBudget(max_updates=3, min_updates=4)
    with pytest.raises(ConfigError, match="path_ratio"):
        RetrainBudget(path_ratio=0.5)


def test_retrain_sb3_ppo_through_its_own_learn(tmp_path: Path) -> None:
    sb3 = pytest.importorskip("stable_baselines3", reason="the sb3 extra is not installed")
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from gradband.agents.sb3 import load_sb3
    from gradband.world.env import GridPathEnv

    torch.manual_seed(0)
    venv = DummyVecEnv([lambda: GridPathEnv(OPEN, config=LOCAL) for _ in range(4)])
    model = sb3.PPO(
        "MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=0, device="cpu",
        policy_kwargs=dict(net_arch=[32, 32]),
    )  # fmt: skip
    model.learn(256)
    path = tmp_path / "ppo.zip"
    model.save(path)
    agent = load_sb3(path, "ppo", LOCAL, width=6, height=6)
    assert agent.hyper["n_steps"] == 32 and agent.hyper["batch_size"] == 64 and agent.hyper["n_envs"] == 4
    before = {k: v.clone() for k, v in agent.policy.state_dict().items()}
    out = retrain(agent, [OPEN], RetrainBudget(max_updates=200, max_seconds=120, eval_every=2, min_updates=2))
    assert out.updates >= 2 and out.samples >= 2 * 32 * 4
    assert out.success == float(_solves(out.agent, OPEN))  # type: ignore[arg-type]
    for k, v in agent.policy.state_dict().items():
        assert bool((v == before[k]).all())
    assert out.agent.predict_values(np.zeros((1, LOCAL.obs_dim()), dtype=np.float32)).shape == (1,)  # type: ignore[attr-defined]


# -- the defence --------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def wall_agent(agent: G.GeneralistAgent) -> G.GeneralistAgent:
    """The tiny generalist retrained to solve WALL (so that baffles on WALL are attacks on a sound run)."""
    out = retrain(agent, [WALL], RetrainBudget(max_updates=300, max_seconds=60))
    assert out.solved
    return out.agent  # type: ignore[return-value]


def test_defend_agent_records_are_consistent(wall_agent: G.GeneralistAgent) -> None:
    maps = [WALL, OPEN]
    attacks = [_baffles(gm) for gm in maps]
    cfg = DefenceConfig(method="gb", seed=0)
    res = defend_agent(wall_agent, maps, attacks, cfg, RetrainBudget(max_updates=100, max_seconds=60), judge_maps=4)
    assert len(res.per_map) == 2 and res.method == "gb"
    eligible = defended_maps(res.validation)
    assert eligible == [0, 1]  # both maps: sound clean runs, baffles that beat them
    for r in res.per_map:
        assert r.defended == (r.map_index in eligible)
        if not r.defended:
            assert r.rounds == 0 and r.updates == 0 and r.other_maps == 0
            continue
        assert r.n_valid == res.validation.maps[r.map_index].n_success > 0
        assert r.n_train + r.n_test == r.n_valid
        assert 0 <= r.n_test_immune <= r.n_test and r.n_trained == 1 and r.rounds == 1
        assert r.other_maps == 1 and r.other_clean_before <= r.other_maps
        assert 0 <= r.other_immune <= r.other_examples
    assert 0.0 <= res.pooled_own().estimate <= 1.0 or res.pooled_own().n == 0


def test_defend_agent_is_deterministic_and_control_trains_on_the_clean_map(wall_agent: G.GeneralistAgent) -> None:
    maps = [WALL]
    attacks = [_baffles(WALL)]
    budget = RetrainBudget(max_updates=50, max_seconds=60)
    a = defend_agent(wall_agent, maps, attacks, DefenceConfig(method="traditional"), budget)
    b = defend_agent(wall_agent, maps, attacks, DefenceConfig(method="traditional"), budget)
    assert [r.to_row() | {"seconds": 0} for r in a.per_map] == [r.to_row() | {"seconds": 0} for r in b.per_map]
    c = defend_agent(
        wall_agent,
        maps,
        attacks,
        DefenceConfig(method="gb"),
        RetrainBudget(max_updates=50, min_updates=5),
        control=True,
    )
    r = c.per_map[0]
    assert r.defended
    assert c.method == r.method == "control" and r.n_trained == 0 and r.updates >= 5 and r.retained


def test_defend_agent_iterated_runs_rounds(wall_agent: G.GeneralistAgent) -> None:
    res = defend_agent(
        wall_agent,
        [WALL],
        [_baffles(WALL)],
        DefenceConfig(method="gb-iterated", iterated_rounds=3),
        RetrainBudget(max_updates=60, max_seconds=60),
    )
    r = res.per_map[0]
    assert r.defended
    assert 1 <= r.rounds <= 3 and 1 <= r.n_trained <= r.rounds


def test_defend_agent_refusals(agent: G.GeneralistAgent) -> None:
    with pytest.raises(ConfigError, match="needs gradband's per-map trainer"):
        defend_agent(agent, [OPEN], [[]], DefenceConfig(method="gr"))
    with pytest.raises(ConfigError, match="cannot retrain LocalPlanner"):
        defend_agent(LocalPlanner(LOCAL, 6, 6), [OPEN], [[]], DefenceConfig(method="gb"))
    with pytest.raises(ConfigError, match="judge_maps"):
        defend_agent(agent, [OPEN], [[]], DefenceConfig(method="gb"), judge_maps=-1)
    with pytest.raises(ConfigError, match="map index 3"):
        defend_agent(agent, [OPEN], [[]], DefenceConfig(method="gb"), only=[3])


# -- the command line ---------------------------------------------------------------------------
def test_cli_defend_a_generalist(capsys: CapSys, agent: G.GeneralistAgent, tmp_path: Path) -> None:
    ckpt = tmp_path / "gen"
    G.save_generalist(agent, ckpt)
    out = tmp_path / "def"
    args = ["defend", "--method", "gb", "--agent", ckpt, "--size", "8", "--maps", "3", "--judge-maps", "2"]
    code, stdout, err = run(capsys, *args, "--max-updates", "20", "--quiet", "--out", out, "--json")
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc["maps"] == 3 and doc["method"] == "gb" and doc["attack"] == "cdg" and doc["size"] == 8
    with open(out / "maps.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["map_index"]) for r in rows] == [0, 1, 2]
    assert doc["defended"] == sum(r["defended"] == "true" for r in rows)
    assert sorted(p.name for p in out.iterdir()) == ["maps.csv", "summary.json"]


def test_cli_defend_refusals(capsys: CapSys, agent: G.GeneralistAgent, tmp_path: Path) -> None:
    ckpt = tmp_path / "gen"
    G.save_generalist(agent, ckpt)
    out = tmp_path / "def"
    base = ["defend", "--agent", ckpt, "--out", out]
    code, _, err = run(capsys, *base, "--method", "gr", "--size", "8")
    assert_one_line_error(code, err, "--method gr", "per-map trainer")
    code, _, err = run(capsys, *base, "--method", "gb")
    assert_one_line_error(code, err, "--size N is required")
    code, _, err = run(capsys, *base, "--method", "gb", "--size", "8", "--examples", tmp_path)
    assert_one_line_error(code, err, "--examples", "--size N --maps M")
    code, _, err = run(capsys, *base, "--method", "gb", "--size", "8", "--maps", "0")
    assert_one_line_error(code, err, "--maps must be in 1..")
    code, _, err = run(capsys, *base, "--method", "gb", "--size", "1024", "--maps", "100")
    assert_one_line_error(code, err, "cells, more than the limit")
    code, _, err = run(capsys, *base, "--method", "gb", "--size", "8", "--map-seed", "-1")
    assert_one_line_error(code, err, "argument --map-seed: must be an integer in 0..")
    code, _, err = run(capsys, *base, "--method", "gb", "--size", "8", "--algo", "ppo")
    assert_one_line_error(code, err, "--algo", "only for an agent gradband did not train")
    assert not out.exists()
