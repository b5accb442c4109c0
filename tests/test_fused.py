"""The fused kernels (:mod:`gradband.agents.fused`) against the PyTorch reference: the rollout's forward
pass, the loss's gradient, the row Adam step, and a whole trainer update."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gradband.agents import fused
from gradband.agents.a2c import BatchedTrainer, actor_critic_loss
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.models import ActorCritic
from gradband.agents.row_adam import RowAdam
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps, parse_rows
from gradband.world.vec_env import VecGridEnv

ROOM = parse_rows(["S....", ".##..", "...#.", "....G"])
LANE = parse_rows(["S..#.", ".#...", ".#.#.", "...#G"])
LOOKUP = [("xy+cell", True), ("xy+cell", False), ("onehot_xy", True), ("cell", False)]


def trained_like(encoding: str, perceptive: bool, n: int = 3, value_scale: float = 1.0) -> ActorCritic:
    """A stack of networks with random (not near-initial) weights."""
    cfg = ModelConfig(4, 5, perceptive=perceptive, encoding=encoding, hidden=16, value_scale=value_scale)  # type: ignore[arg-type]
    model = ActorCritic(cfg, n_models=n, seed=0)
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=gen))
    return model


def kernel_params(model: ActorCritic) -> tuple[np.ndarray, ...]:
    n, h = model.n_models, model.config.hidden
    return (
        model.emb.detach().numpy(),
        model.b1.detach().numpy().reshape(n, h),
        model.w_head.detach().transpose(1, 2).contiguous().numpy(),
        model.b_head.detach().numpy().reshape(n, -1),
    )


def observed(model: ActorCritic, n_per_map: int = 7, seed: int = 0) -> tuple[torch.Tensor, np.ndarray]:
    """Observations (M, S, obs_dim) of random cells of ROOM / LANE and their table rows (M * S, L)."""
    maps = [ROOM, LANE, ROOM][: model.n_models]
    env = EnvConfig(observation="perceptive" if model.config.perceptive else "blind")
    venv = VecGridEnv(maps, n_per_map, env)
    venv.cell[:] = np.random.default_rng(seed).integers(0, 20, venv.num_envs)
    obs = torch.from_numpy(venv.observe().astype(np.int64)).reshape(len(maps), n_per_map, -1)
    net = np.repeat(np.arange(len(maps)), n_per_map)
    return obs, model.rows_of_cells(venv.cell, venv.blocked(), net)


@pytest.mark.parametrize(("encoding", "perceptive"), LOOKUP)
def test_rows_of_cells_are_the_observations_rows(encoding: str, perceptive: bool) -> None:
    model = trained_like(encoding, perceptive)
    obs, rows = observed(model)
    ref = model._indices(obs, torch.arange(3).unsqueeze(1)).reshape(rows.shape)
    assert np.array_equal(rows, ref.numpy())
    with torch.no_grad():
        torch.testing.assert_close(model(obs, None, torch.from_numpy(rows).view(3, 7, -1)), model(obs))


def test_rows_of_cells_refuses_the_fourier_encoding() -> None:
    model = ActorCritic(ModelConfig(4, 5, encoding="fourier"))
    with pytest.raises(ConfigError, match="lookup encoding"):
        model.rows_of_cells(np.zeros(1), np.zeros(1), np.zeros(1))


@pytest.mark.parametrize(("encoding", "perceptive"), LOOKUP)
def test_heads_kernel_is_the_forward_pass(encoding: str, perceptive: bool) -> None:
    model = trained_like(encoding, perceptive, value_scale=2.5)
    obs, rows = observed(model)
    emb, b1, w_t, b_head = kernel_params(model)
    out = np.full((rows.shape[0], 5), np.nan, dtype=np.float32)
    fused.heads(emb, rows, np.repeat(np.arange(3), 7), b1, w_t, b_head, 2.5, out)
    with torch.no_grad():
        logits, values = model(obs)
    np.testing.assert_allclose(out[:, :4], logits.reshape(-1, 4).numpy(), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(out[:, 4], values.reshape(-1).numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize(("encoding", "perceptive"), LOOKUP)
def test_gradient_kernel_is_autograd(encoding: str, perceptive: bool) -> None:
    model = trained_like(encoding, perceptive, value_scale=1.5)
    obs, rows = observed(model)
    gen = torch.Generator().manual_seed(5)
    actions = torch.randint(0, 4, (3, 7), generator=gen)
    returns = torch.randn(3, 7, generator=gen) * 3
    weight = torch.tensor([1.0, 0.0, 1.0])  # the middle agent solved: masked
    cfg = TrainConfig(entropy_coef=0.05, value_coef=0.7)
    # Networks 0, 2, 1 hold the agents (a batch after some left, in another order).
    nets = torch.tensor([0, 2, 1])
    obs = obs[[0, 2, 1]]
    rows_t = model._indices(obs, nets.unsqueeze(1))
    with model.compact_rows(obs, nets) as (used, table):
        logits, values = model(obs, nets)
        loss, parts = actor_critic_loss(logits, values, actions, returns, cfg)
        (loss.mean(1) * weight).sum().backward()
    _, _, index = model.compact_index(rows_t.reshape(-1, rows_t.shape[-1]))
    emb, b1, w_t, b_head = kernel_params(model)
    g_table = np.zeros((used.numel(), 16), dtype=np.float32)
    g_b1, g_w_t, g_b_head = np.zeros_like(b1), np.zeros_like(w_t), np.zeros_like(b_head)
    sums = np.zeros((3, 3))
    fused.actor_critic_grads(
        emb,
        rows_t.reshape(-1, rows_t.shape[-1]).numpy(),
        index.numpy(),
        nets.numpy(),
        b1,
        w_t,
        b_head,
        actions.reshape(-1).numpy(),
        returns.reshape(-1).numpy(),
        weight.numpy(),
        cfg.entropy_coef,
        cfg.value_coef,
        1.5,
        g_table,
        g_b1,
        g_w_t,
        g_b_head,
        sums,
    )
    tol = {"rtol": 1e-4, "atol": 1e-5}
    assert table.grad is not None and model.w_head.grad is not None
    np.testing.assert_allclose(g_table, table.grad.numpy(), **tol)
    np.testing.assert_allclose(g_b1, model.b1.grad.reshape(3, -1).numpy(), **tol)  # type: ignore[union-attr]
    np.testing.assert_allclose(g_w_t.transpose(0, 2, 1), model.w_head.grad.numpy(), **tol)
    np.testing.assert_allclose(g_b_head, model.b_head.grad.reshape(3, -1).numpy(), **tol)  # type: ignore[union-attr]
    assert np.count_nonzero(g_b1[2]) == 0  # network 2 is agent 1's: masked
    for col, name in enumerate(["policy", "value", "entropy"]):
        np.testing.assert_allclose(sums[:, col] / 7, parts[name].detach().mean(1).numpy(), rtol=1e-5, atol=1e-6)


def test_row_adam_kernel_is_the_torch_step() -> None:
    gen = torch.Generator().manual_seed(7)
    start = torch.randn(9, 4, generator=gen)
    a, b = start.clone(), start.clone()
    fast, ref = RowAdam(a, lr=0.03, kernel="fused"), RowAdam(b, lr=0.03, kernel="torch")
    for rows in ([0, 3, 8], [1, 3], [0, 1, 2, 3, 4, 5, 6, 7, 8]):
        r = torch.tensor(rows)
        g = torch.randn(len(rows), 4, generator=gen)
        fast.step(r, g)
        ref.step(r, g)
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(fast.exp_avg, ref.exp_avg)
    torch.testing.assert_close(fast.exp_avg_sq, ref.exp_avg_sq)


@pytest.mark.parametrize("observation", ["perceptive", "blind"])
def test_fused_trainer_updates_like_the_torch_trainer(observation: str) -> None:
    maps = generate_maps(8, 4, seed=3)
    env = EnvConfig(observation=observation)  # type: ignore[arg-type]
    trainers = [BatchedTrainer(maps, env, TrainConfig(n_envs=4, seed=1, kernels=k)) for k in ("fused", "torch")]
    assert trainers[0]._fused_loss and trainers[0]._fused_rollout and not trainers[1]._fused_rollout
    trainers[0].solved[2] = trainers[1].solved[2] = True  # one agent masked, as when it is solved
    logs = [tr.update() for tr in trainers]
    # Same rollout (same noise, same greedy choices), hence the same samples and losses ...
    assert trainers[0].samples == trainers[1].samples
    for key in logs[1]:
        assert logs[0][key] == pytest.approx(logs[1][key], rel=1e-4, abs=1e-6), key
    # ... and after the step the same weights, to rounding.
    for (name, p), q in zip(trainers[0].model.named_parameters(), trainers[1].model.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-4, atol=1e-5, msg=name)
    assert not torch.equal(trainers[0].model.emb, BatchedTrainer(maps, env, TrainConfig(n_envs=4, seed=1)).model.emb)


def test_fused_kernels_apply_only_where_they_compute_the_same_thing() -> None:
    maps = generate_maps(6, 2, seed=0)
    fourier = BatchedTrainer(maps, model_config=ModelConfig(6, 6, encoding="fourier"))
    assert not fourier._fused_rollout and not fourier._fused_loss

    class OtherLoss(BatchedTrainer):
        def loss(self, obs, actions, returns):  # type: ignore[no-untyped-def]
            per_map, parts = super().loss(obs, actions, returns)
            return 2 * per_map, parts

    other = OtherLoss(maps)
    assert other._fused_rollout and not other._fused_loss
    other.update()
    with pytest.raises(ConfigError, match="kernels"):
        TrainConfig(kernels="cuda")  # type: ignore[arg-type]


@pytest.mark.parametrize("greedy", [True, False])
def test_fused_rollout_walks_like_the_torch_rollout(greedy: bool) -> None:
    from gradband.agents.evaluate import rollout

    maps = generate_maps(8, 6, seed=2)
    tr = BatchedTrainer(maps, train_config=TrainConfig(n_envs=4, seed=0, max_updates=60))
    tr.train()  # partly trained: policies that are neither uniform nor all solved
    runs = [
        rollout(tr.model, maps, greedy=greedy, seed=3, record_trajectories=True, kernels=k) for k in ("fused", "torch")
    ]  # type: ignore[arg-type]
    assert runs[0].trajectories is not None and runs[1].trajectories is not None
    assert np.array_equal(runs[0].trajectories, runs[1].trajectories)
    assert np.array_equal(runs[0].total_time, runs[1].total_time)
    with pytest.raises(ConfigError, match="kernels"):
        rollout(tr.model, maps, kernels="cuda")  # type: ignore[arg-type]


def test_warm_up_compiles_the_signatures_the_trainer_uses() -> None:
    """After warm_up, training and evaluating compile nothing more (each extra signature costs a
    compilation of about a second); in a fresh process, as other tests call the kernels on other
    array layouts."""
    import subprocess
    import sys

    code = (
        "import torch; torch.set_num_threads(1)\n"
        "from gradband.agents import fused\n"
        "from gradband.world import env_kernels\n"
        "fused.warm_up()\n"
        "from gradband.agents.a2c import train_agents, TrainConfig\n"
        "from gradband.world.maps import generate_maps\n"
        "train_agents(generate_maps(8, 2, seed=0), train_config=TrainConfig(max_updates=20, eval_every=5))\n"
        "kernels = (fused.lookup_rows, fused.heads, fused.sample_actions, fused.n_step_returns,\n"
        "           fused.actor_critic_grads, fused.compact_rows, fused.clip_per_network, fused.row_adam,\n"
        "           env_kernels.env_step, env_kernels.write_observations)\n"
        "print([len(k.signatures) for k in kernels])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str([1] * 10)


def test_sample_actions_is_argmax_of_logits_plus_noise() -> None:
    model = trained_like("xy+cell", True)
    obs, rows = observed(model, n_per_map=40)
    net = np.repeat(np.arange(3), 40)
    logits = model.fused_heads(rows, net)[:, :4]
    noise = -np.log(-np.log(np.random.default_rng(0).uniform(1e-9, 1, (120, 4)))).astype(np.float32)
    for nz in (noise, np.zeros_like(noise)):
        assert np.array_equal(model.fused_actions(rows, net, nz), np.argmax(logits + nz, axis=1))
    tie = np.zeros((2, 4), dtype=np.float32)
    w_t = np.zeros((1, 5, 1), dtype=np.float32)  # all logits 0: ties everywhere -> the first action, as torch.argmax
    acts = np.full(2, -1, dtype=np.int64)
    fused.sample_actions(
        np.zeros((1, 1), np.float32),
        np.zeros((2, 1), np.int64),
        np.zeros(2, np.int64),
        np.zeros((1, 1), np.float32),
        w_t,
        np.zeros((1, 5), np.float32),
        tie,
        acts,
    )
    assert acts.tolist() == [0, 0]


def test_n_step_returns_kernel_is_the_torch_function() -> None:
    from gradband.agents.a2c import n_step_returns

    rng = np.random.default_rng(4)
    t_len, b = 6, 50
    rew = rng.normal(size=(t_len, b)).astype(np.float32)
    term, trunc = rng.random((t_len, b)) < 0.2, rng.random((t_len, b)) < 0.2
    trunc &= ~term
    tv, boot = rng.normal(size=(t_len, b)).astype(np.float32), rng.normal(size=b).astype(np.float32)
    out = np.empty_like(rew)
    fused.n_step_returns(rew, term, trunc, tv, boot, 0.97, out)
    ref = n_step_returns(*(torch.from_numpy(x) for x in (rew, term, trunc, tv, boot)), 0.97)
    np.testing.assert_allclose(out, ref.numpy(), rtol=1e-6, atol=1e-6)


def test_compact_rows_kernel_lists_each_row_once_and_maps_every_entry() -> None:
    rows = np.random.default_rng(1).integers(0, 30, (40, 4))
    pos = np.full(30, -1, dtype=np.int64)
    used, index = np.empty(rows.size, dtype=np.int64), np.empty_like(rows)
    n = fused.compact_rows(rows, pos, used, index)
    used = used[:n]
    assert sorted(used.tolist()) == np.unique(rows).tolist()  # each row once
    assert np.array_equal(used[index], rows)  # every entry points at its row
    assert used[0] == rows[0, 0] and (pos == -1).all()  # first-use order; scratch restored


def test_clip_kernel_is_the_torch_clip() -> None:
    from gradband.agents.a2c import clip_grad_norm_per_model

    model = trained_like("xy+cell", True)
    obs, rows = observed(model)
    with model.compact_rows(obs) as (used, table):
        logits, values = model(obs)
        ((logits.sum(-1) + values) * torch.tensor([[30.0], [0.01], [3.0]])).sum().backward()
    assert table.grad is not None and model.w_head.grad is not None
    g_table = table.grad.numpy().copy()
    g_b1 = model.b1.grad.reshape(3, -1).numpy().copy()  # type: ignore[union-attr]
    g_w_t = model.w_head.grad.transpose(1, 2).contiguous().numpy()
    g_b_head = model.b_head.grad.reshape(3, -1).numpy().copy()  # type: ignore[union-attr]
    norms = np.empty(3)
    fused.clip_per_network(g_table, used.numpy(), model.rows_per_model, g_b1, g_w_t, g_b_head, 1.0, norms)
    ref = clip_grad_norm_per_model(model, 1.0, used, table.grad)
    assert norms[1] < 1.0 < norms[0]  # one network under the limit, others over
    np.testing.assert_allclose(norms, ref.numpy(), rtol=1e-5)
    np.testing.assert_allclose(g_table, table.grad.numpy(), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(g_w_t.transpose(0, 2, 1), model.w_head.grad.numpy(), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(g_b1, model.b1.grad.reshape(3, -1).numpy(), rtol=1e-5, atol=1e-7)  # type: ignore[union-attr]
    np.testing.assert_allclose(g_b_head, model.b_head.grad.reshape(3, -1).numpy(), rtol=1e-5, atol=1e-7)  # type: ignore[union-attr]


def test_numba_is_imported_only_where_a_kernel_runs() -> None:
    """The faithful A3C's worker processes use no kernel, so importing the library must not
    import Numba (0.3-0.5 s per process); the first kernel call does."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import gradband.agents.a3c, gradband.agents.a2c, gradband.agents.evaluate, gradband.world.vec_env, gradband.agents.row_adam, gradband.cli.main\n"
        "print('numba' in sys.modules)\n"
        "from gradband.world.vec_env import VecGridEnv\n"
        "from gradband.world.maps import generate_maps\n"
        "VecGridEnv(generate_maps(5, 1, seed=0)).observe()\n"
        "print('numba' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]
