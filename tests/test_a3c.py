"""Tests of gradband.agents.a3c: the asynchronous A3C trainer (Mnih et al. 2016, Algorithm S3)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest
import torch

from gradband.agents.a3c import (
    SharedAdam,
    SharedRMSprop,
    make_shared_optimizer,
    new_worker_state,
    train_a3c,
    worker_seed,
    worker_update,
)
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.evaluate import rollout
from gradband.agents.models import ActorCritic
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig, GridPathEnv
from gradband.world.maps import GridMap, parse_rows

#: A 6 x 6 map whose shortest path (10 steps) has to go around two walls.
ROWS = [
    "S..#..",
    ".#.#..",
    ".#...#",
    ".##.#.",
    "....#.",
    "##...G",
]

#: Never solved within a few dozen steps: the start sits at the far end of a long corridor.
CORRIDOR = [
    "S.........",
    "#########.",
    "..........",
    ".#########",
    ".........G",
]


@pytest.fixture(scope="module")
def gm() -> GridMap:
    return parse_rows(ROWS)


@pytest.fixture(autouse=True)
def one_thread() -> Iterator[None]:
    """The in-process worker updates run on tiny tensors: one intra-op thread, as train_a3c
    uses (PyTorch's thread pool costs milliseconds per op when the cores are busy)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _params(model: ActorCritic) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.named_parameters()}


def _setup(
    gm: GridMap, optimizer: str = "adam", seed: int = 0
) -> tuple[ActorCritic, ActorCritic, torch.optim.Optimizer, GridPathEnv, TrainConfig]:
    cfg = TrainConfig(seed=seed)
    mc = ModelConfig(height=gm.height, width=gm.width)
    global_model = ActorCritic(mc, n_models=1, seed=seed)
    global_model.share_memory()
    opt = make_shared_optimizer(global_model, cfg, optimizer)  # type: ignore[arg-type]
    local = ActorCritic(mc, n_models=1, seed=seed + 99)
    return global_model, local, opt, GridPathEnv(gm), cfg


@pytest.mark.parametrize("optimizer", ["adam", "rmsprop"])
def test_worker_update_changes_shared_parameters(gm: GridMap, optimizer: str) -> None:
    global_model, local, opt, env, cfg = _setup(gm, optimizer)
    assert isinstance(opt, SharedAdam if optimizer == "adam" else SharedRMSprop)
    assert all(p.is_shared() for p in global_model.parameters())
    # Shared statistics exist before the first step (eager), in shared memory.
    assert len(opt.state) == len(list(global_model.parameters()))
    for p in global_model.parameters():
        state = opt.state[p]
        assert state and all(t.is_shared() for t in state.values())
    before = _params(global_model)
    state = new_worker_state(env, seed=0)
    gen = torch.Generator().manual_seed(0)
    info = worker_update(local, global_model, opt, env, state, cfg, gen)
    assert 1 <= info["steps"] <= cfg.n_steps
    assert state.steps == info["steps"] and state.updates == 1
    after = _params(global_model)
    assert any(not torch.equal(before[k], after[k]) for k in before)
    # The local copy was synchronised from the *old* global parameters, then only the global
    # ones were stepped.
    for k, v in local.named_parameters():
        assert torch.equal(v.detach(), before[k])
    # Still the same shared storage, and still shared after the step.
    assert all(p.is_shared() for p in global_model.parameters())
    for p in global_model.parameters():
        assert p.grad is None
        assert all(t.is_shared() for t in opt.state[p].values())
        assert float(opt.state[p]["step"]) == 1.0


def test_shared_adam_matches_torch_adam() -> None:
    """In one process SharedAdam is Adam (its lock-free ordering changes nothing there)."""
    gen = torch.Generator().manual_seed(0)
    a = torch.nn.Parameter(torch.randn(5, 3, generator=gen))
    b = torch.nn.Parameter(a.detach().clone())
    ours, ref = SharedAdam([a], lr=3e-3), torch.optim.Adam([b], lr=3e-3)
    for _ in range(20):
        g = torch.randn(5, 3, generator=gen) * (torch.rand(5, 3, generator=gen) < 0.5)
        a.grad, b.grad = g.clone(), g.clone()
        ours.step()
        ref.step()
    assert torch.allclose(a, b, rtol=1e-5, atol=1e-7)


def test_shared_rmsprop_is_the_papers_update() -> None:
    p = torch.nn.Parameter(torch.tensor([1.0, -2.0]))
    opt = SharedRMSprop([p], lr=0.1, alpha=0.9, eps=0.1)
    p.grad = torch.tensor([0.5, 1.0])
    opt.step()
    g = 0.1 * p.grad**2  # g = alpha * 0 + (1 - alpha) * dtheta^2
    expected = torch.tensor([1.0, -2.0]) - 0.1 * p.grad / torch.sqrt(g + 0.1)
    assert torch.allclose(p.detach(), expected)
    assert torch.allclose(opt.state[p]["square_avg"], g)


def test_worker_update_counts_into_shared_counter(gm: GridMap) -> None:
    import torch.multiprocessing as mp

    global_model, local, opt, env, cfg = _setup(gm)
    counter = mp.get_context("spawn").Array("q", 2)
    state = new_worker_state(env, seed=0)
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        worker_update(local, global_model, opt, env, state, cfg, gen, counter=counter)
    assert counter[0] == state.steps and counter[1] == 5


def test_worker_process_steps_the_parents_shared_state(gm: GridMap) -> None:
    """A spawned actor-learner steps the very tensors the parent holds: parameters and the
    optimiser statistics arrive in shared memory, not as copies."""
    import torch.multiprocessing as mp

    from gradband.agents.a3c import _worker_process

    global_model, _, opt, _, cfg = _setup(gm)
    before = _params(global_model)
    ctx = mp.get_context("spawn")
    counter, stop, errors = ctx.Array("q", 2), ctx.Event(), ctx.SimpleQueue()
    budget = 3 * cfg.n_steps
    proc = ctx.Process(
        target=_worker_process,
        args=(0, global_model, opt, gm, EnvConfig(), cfg, counter, stop, budget, errors),
    )
    proc.start()
    proc.join(timeout=60)
    assert proc.exitcode == 0 and errors.empty()
    proc.close()
    errors.close()
    n_updates = counter[1]
    assert counter[0] >= budget and n_updates >= 3
    assert any(not torch.equal(before[k], v.detach()) for k, v in global_model.named_parameters())
    for p in global_model.parameters():
        assert float(opt.state[p]["step"]) == n_updates
        assert bool((opt.state[p]["exp_avg_sq"] > 0).any())


def test_one_worker_is_deterministic(gm: GridMap) -> None:
    def run(seed: int) -> dict[str, torch.Tensor]:
        model, report = train_a3c(
            gm,
            train_config=TrainConfig(seed=seed),
            n_workers=1,
            max_global_steps=400,
            eval_every_steps=10**9,
        )
        assert report.samples >= 400
        return _params(model)

    a, b, c = run(3), run(3), run(4)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], c[k]) for k in a)
    assert worker_seed(3, 0) != worker_seed(3, 1)


def test_worker_update_is_deterministic(gm: GridMap) -> None:
    def run() -> dict[str, torch.Tensor]:
        global_model, local, opt, env, cfg = _setup(gm, seed=1)
        state = new_worker_state(env, seed=5)
        gen = torch.Generator().manual_seed(7)
        for _ in range(30):
            worker_update(local, global_model, opt, env, state, cfg, gen)
        return _params(global_model)

    a, b = run(), run()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_exploring_starts_move_the_start(gm: GridMap) -> None:
    cfg = TrainConfig(explore_start_prob=1.0)
    global_model, local, opt, _, _ = _setup(gm)
    env = GridPathEnv(gm, EnvConfig(max_steps=2))  # every episode ends after two steps
    state = new_worker_state(env, seed=0)
    gen = torch.Generator().manual_seed(0)
    starts = set()
    for _ in range(20):
        worker_update(local, global_model, opt, env, state, cfg, gen)
        starts.add(env.map.start)
        assert env.map.goal == gm.goal and bool((env.map.obstacles == gm.obstacles).all())
    assert len(starts) > 3 and state.base_map is gm


def test_step_budget_stops_one_worker() -> None:
    corridor = parse_rows(CORRIDOR)
    model, report = train_a3c(corridor, n_workers=1, max_global_steps=50, eval_every_steps=16)
    assert not report.solved[0]
    assert 50 <= report.samples < 50 + TrainConfig().n_steps
    assert report.shortest[0] == corridor.shortest_path_length()
    assert model.n_models == 1 and not any(p.is_shared() for p in model.parameters())


def test_seconds_budget_stops() -> None:
    corridor = parse_rows(CORRIDOR)
    _, report = train_a3c(corridor, n_workers=1, max_seconds=0.0)
    assert not report.solved[0] and report.samples == 0


def test_two_workers_solve_tiny_map(gm: GridMap) -> None:
    cfg = TrainConfig(seed=0)
    records: list[dict[str, float]] = []
    model, report = train_a3c(
        gm,
        train_config=cfg,
        n_workers=2,
        max_global_steps=200_000,
        max_seconds=60.0,
        eval_every_steps=200,
        progress=records.append,
    )
    assert report.solved.shape == (1,) and report.solved[0], report.summary()
    assert report.solved_at_update[0] > 0
    assert report.samples > 0 and report.updates > 0
    assert records and records[-1]["charts/solved_share"] == 1.0
    # The returned (private) model's greedy policy meets the well-trained bar.
    assert not any(p.is_shared() for p in model.parameters())
    res = rollout(model, [gm], EnvConfig())
    assert res.reached[0]
    assert res.total_time[0] <= cfg.path_ratio * gm.shortest_path_length()
    assert report.path_length[0] == res.total_time[0]


def test_two_workers_stop_on_step_budget() -> None:
    corridor = parse_rows(CORRIDOR)
    budget = 60
    model, report = train_a3c(corridor, n_workers=2, max_global_steps=budget, eval_every_steps=10**9, max_seconds=60.0)
    assert not report.solved[0]
    # Each worker checks the shared counter before an update: at most one update each beyond.
    assert budget <= report.samples <= budget + 2 * TrainConfig().n_steps
    assert report.path_length[0] == -1
    assert model.n_models == 1


def test_checkpoint_written(gm: GridMap, tmp_path: Path) -> None:
    checkpoint = pytest.importorskip("gradband.agents.checkpoint")
    directory = tmp_path / "a3c"
    model, report = train_a3c(gm, n_workers=1, max_global_steps=40, checkpoint_dir=directory, checkpoint_every_s=0.0)
    ck = checkpoint.load_checkpoint(directory, expect_maps=[gm])
    # The final checkpoint (written last, replacing the periodic ones) holds the returned model.
    assert ck.extra["engine"] == "a3c" and ck.extra["final"] is True
    assert ck.extra["global_steps"] == report.samples
    for (k, v), (k2, v2) in zip(model.named_parameters(), ck.model.named_parameters(), strict=True):
        assert k == k2 and torch.equal(v.detach(), v2.detach())


def test_config_errors(gm: GridMap) -> None:
    with pytest.raises(ConfigError):
        train_a3c(gm, n_workers=0)
    with pytest.raises(ConfigError):
        train_a3c(gm, env_config=EnvConfig(shaping_gamma=0.9), n_workers=1)
    with pytest.raises(ConfigError):
        train_a3c(gm, n_workers=1, optimizer="sgd")  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        train_a3c(gm, model=ActorCritic(ModelConfig(gm.height, gm.width), n_models=2), n_workers=1)


def test_continue_training_copies_model(gm: GridMap) -> None:
    start = ActorCritic(ModelConfig(gm.height, gm.width), n_models=1, seed=11)
    before = _params(start)
    model, _ = train_a3c(gm, model=start, n_workers=1, max_global_steps=40, eval_every_steps=10**9)
    assert all(torch.equal(before[k], v.detach()) for k, v in start.named_parameters())
    assert any(not torch.equal(before[k], v.detach()) for k, v in model.named_parameters())
    assert all(bool(torch.isfinite(v.detach()).all()) for v in model.parameters())
