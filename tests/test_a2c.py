"""Tests of the batched trainer's parts: n-step returns, the compact first-layer gradient, the
lazy row Adam, per-map gradient clipping, map independence, exploring starts, determinism and
the stop rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gradband.agents.a2c import BatchedTrainer, clip_grad_norm_per_model, n_step_returns, train_agents
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.models import ActorCritic
from gradband.agents.row_adam import RowAdam
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, generate_maps, parse_rows

ROOM = parse_rows(["S...", ".##.", "...G"])
CORRIDOR = parse_rows(["S.#.", "..#.", "...G"])


def random_model(n: int = 3, encoding: str = "xy+cell", perceptive: bool = True, seed: int = 0) -> ActorCritic:
    model = ActorCritic(ModelConfig(3, 4, perceptive=perceptive, encoding=encoding, hidden=8), n_models=n, seed=seed)  # type: ignore[arg-type]
    gen = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=gen))
    return model


def random_obs(n: int, s: int, perceptive: bool = True, seed: int = 0) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    x = torch.randint(0, 4, (n, s, 1), generator=gen)
    y = torch.randint(0, 3, (n, s, 1), generator=gen)
    parts = [x, y] + ([torch.randint(0, 2, (n, s, 4), generator=gen)] if perceptive else [])
    return torch.cat(parts, dim=-1)


# -- n-step returns ---------------------------------------------------------------------------
def test_n_step_returns_known_numbers() -> None:
    g = 0.5
    rew = torch.tensor([[1.0], [2.0], [3.0], [4.0]])
    no = torch.zeros(4, 1, dtype=torch.bool)
    boot = torch.tensor([10.0])
    out = n_step_returns(rew, no, no, torch.zeros(4, 1), boot, g)
    # R3 = 4 + .5 * 10 = 9; R2 = 3 + 4.5 = 7.5; R1 = 2 + 3.75 = 5.75; R0 = 1 + 2.875
    assert out[:, 0].tolist() == [3.875, 5.75, 7.5, 9.0]
    term = no.clone()
    term[1] = True  # the episode ends at step 1: R1 = r1, R0 = r0 + g r1
    out = n_step_returns(rew, term, no, torch.zeros(4, 1), boot, g)
    assert out[:, 0].tolist() == [2.0, 2.0, 7.5, 9.0]
    trunc = no.clone()
    trunc[1] = True  # cut at step 1 in state s': R1 = r1 + g V(s'), V(s') = 6
    tv = torch.zeros(4, 1)
    tv[1] = 6.0
    out = n_step_returns(rew, no, trunc, tv, boot, g)
    assert out[:, 0].tolist() == [3.5, 5.0, 7.5, 9.0]


# -- the first layer's gradient -----------------------------------------------------------------
@pytest.mark.parametrize("encoding", ["onehot_xy", "cell", "xy+cell"])
@pytest.mark.parametrize("perceptive", [True, False])
def test_compact_rows_gives_the_dense_gradient_on_touched_rows(encoding: str, perceptive: bool) -> None:
    model = random_model(encoding=encoding, perceptive=perceptive)
    obs = random_obs(3, 7, perceptive)
    weights = torch.randn(3, 7, 5, generator=torch.Generator().manual_seed(3))

    def objective(logits: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
        return (torch.cat([logits, values.unsqueeze(-1)], -1) * weights).sum()

    logits, values = model(obs)
    objective(logits, values).backward()
    dense = model.emb.grad.clone()  # type: ignore[union-attr]
    others = {n: p.grad.clone() for n, p in model.named_parameters() if n != "emb"}  # type: ignore[union-attr]
    model.zero_grad(set_to_none=True)
    with model.compact_rows(obs) as (rows, table):
        logits2, values2 = model(obs)
        assert torch.equal(logits2, logits) and torch.equal(values2, values)
        objective(logits2, values2).backward()
    assert model.emb.grad is None and model._compact is None
    assert torch.equal(rows, torch.unique(rows))  # sorted, distinct
    torch.testing.assert_close(table.grad, dense[rows])
    untouched = torch.ones(dense.shape[0], dtype=torch.bool)
    untouched[rows] = False
    assert untouched.any() and torch.count_nonzero(dense[untouched]) == 0
    for n, p in model.named_parameters():
        if n != "emb":
            torch.testing.assert_close(p.grad, others[n])


def test_compact_rows_refuses_other_rows_and_always_restores() -> None:
    model = random_model()
    obs = random_obs(3, 2)
    with pytest.raises(RuntimeError, match="not in the valid range"):
        with model.compact_rows(obs[:, :1]):
            model(obs + torch.tensor([1, 1, 0, 0, 0, 0]) % torch.tensor([4, 3, 2, 2, 2, 2]))
    assert model._compact is None
    model(obs)  # the full table again


def test_bag_backward_matches_embedding_bag() -> None:
    model = random_model(n=2)
    obs = random_obs(2, 50)  # many repeated rows
    model(obs).__getitem__(0).sum().backward()
    ours = model.emb.grad.clone()  # type: ignore[union-attr]
    net = torch.arange(2).unsqueeze(1)
    idx = model._indices(obs, net).reshape(-1, 4)
    emb = model.emb.detach().clone().requires_grad_()
    z = torch.nn.functional.embedding_bag(idx, emb, mode="sum").reshape(2, 50, -1) + model.b1.detach()
    out = torch.baddbmm(model.b_head.detach(), torch.relu(z), model.w_head.detach())
    out[..., :4].sum().backward()
    torch.testing.assert_close(ours, emb.grad)


# -- lazy row Adam ------------------------------------------------------------------------------
@pytest.mark.parametrize("kernel", ["fused", "torch"])
def test_row_adam_is_adam_when_every_row_is_touched(kernel: str) -> None:
    gen = torch.Generator().manual_seed(0)
    start = torch.randn(6, 3, generator=gen)
    ref = start.clone().requires_grad_()
    opt = torch.optim.Adam([ref], lr=0.05)
    ours = start.clone()
    row_opt = RowAdam(ours, lr=0.05, kernel=kernel)  # type: ignore[arg-type]
    rows = torch.arange(6)
    for _ in range(5):
        g = torch.randn(6, 3, generator=gen)
        ref.grad = g.clone()
        opt.step()
        row_opt.step(rows, g)
    torch.testing.assert_close(ours, ref.detach())
    assert row_opt.steps == 5


@pytest.mark.parametrize("kernel", ["fused", "torch"])
def test_row_adam_is_lazy_on_untouched_rows(kernel: str) -> None:
    gen = torch.Generator().manual_seed(1)
    start = torch.randn(6, 3, generator=gen)
    ours = start.clone()
    row_opt = RowAdam(ours, lr=0.05, kernel=kernel)  # type: ignore[arg-type]
    sub = start[[1, 4]].clone().requires_grad_()
    opt = torch.optim.Adam([sub], lr=0.05)
    rows = torch.tensor([1, 4])
    for _ in range(4):
        g = torch.randn(2, 3, generator=gen)
        sub.grad = g.clone()
        opt.step()
        row_opt.step(rows, g)
    torch.testing.assert_close(ours[rows], sub.detach())
    keep = [0, 2, 3, 5]
    assert torch.equal(ours[keep], start[keep])
    assert torch.count_nonzero(row_opt.exp_avg[keep]) == 0


def test_row_adam_errors() -> None:
    with pytest.raises(ConfigError, match="2-D"):
        RowAdam(torch.zeros(3), lr=0.1)
    with pytest.raises(ConfigError, match="invalid"):
        RowAdam(torch.zeros(3, 2), lr=0.0)
    with pytest.raises(ConfigError, match="gradient of shape"):
        RowAdam(torch.zeros(3, 2), lr=0.1).step(torch.tensor([0, 1]), torch.zeros(3, 2))
    with pytest.raises(ConfigError, match="kernel must be"):
        RowAdam(torch.zeros(3, 2), lr=0.1, kernel="numpy")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="float32"):
        RowAdam(torch.zeros(3, 2, dtype=torch.float64), lr=0.1)


# -- per-map clipping ---------------------------------------------------------------------------
def test_clip_per_model_uses_each_networks_whole_gradient() -> None:
    model = random_model(n=3)
    obs = random_obs(3, 9)
    scale = torch.tensor([1.0, 100.0, 0.001]).reshape(3, 1)
    with model.compact_rows(obs) as (rows, table):
        logits, values = model(obs)
        ((logits.sum(-1) + values) * scale).sum().backward()
    assert table.grad is not None
    owner = rows // model.rows_per_model
    before = torch.zeros(3)
    for p in model.parameters():
        if p.grad is not None:
            before += p.grad.reshape(3, -1).pow(2).sum(1)
    before += torch.zeros(3).index_add_(0, owner, table.grad.pow(2).sum(1))
    small_net = table.grad[owner == 2].clone()
    norms = clip_grad_norm_per_model(model, 1.0, rows, table.grad)
    torch.testing.assert_close(norms, before.sqrt())
    assert norms[1] > 1.0 > norms[2]
    after = torch.zeros(3)
    for p in model.parameters():
        if p.grad is not None:
            after += p.grad.reshape(3, -1).pow(2).sum(1)
    after += torch.zeros(3).index_add_(0, owner, table.grad.pow(2).sum(1))
    assert after[1].sqrt() == pytest.approx(1.0, rel=1e-4)
    assert after[0].sqrt() == pytest.approx(min(1.0, float(norms[0])), rel=1e-4)
    assert torch.equal(table.grad[owner == 2], small_net)  # under the limit: untouched
    with pytest.raises(ConfigError, match="table_rows"):
        clip_grad_norm_per_model(model, 1.0, None, table.grad)


# -- the trainer --------------------------------------------------------------------------------
def test_one_maps_loss_moves_only_its_own_network() -> None:
    tr = BatchedTrainer([ROOM, CORRIDOR, ROOM], train_config=TrainConfig(n_envs=4, seed=0))
    obs, actions, returns, _ = tr.collect()
    with tr.model.compact_rows(obs) as (rows, table):
        per_map, _ = tr.loss(obs, actions, returns)
        per_map[1].backward()
    owner = rows // tr.model.rows_per_model
    assert table.grad is not None
    assert torch.count_nonzero(table.grad[owner != 1]) == 0 and torch.count_nonzero(table.grad[owner == 1]) > 0
    for n, p in tr.model.named_parameters():
        if n != "emb" and p.grad is not None:
            assert torch.count_nonzero(p.grad[[0, 2]]) == 0


def test_update_leaves_solved_maps_loss_out() -> None:
    tr = BatchedTrainer([ROOM, CORRIDOR], train_config=TrainConfig(n_envs=4, seed=0))
    tr.solved[0] = True
    before = tr.model.network_state(0)
    tr.update()
    # Adam with zero gradients from the start leaves the network exactly as it was.
    for k, v in tr.model.network_state(0).items():
        assert torch.equal(v, before[k]), k
    moved = tr.model.network_state(1)
    assert any(not torch.equal(v, tr.model.network_state(0)[k]) for k, v in moved.items())


def test_exploring_starts_are_reachable_cells_of_each_envs_own_map() -> None:
    # the second map's free right column is walled off from the destination
    maps = [parse_rows(["S....", ".....", "....G"]), parse_rows(["S..#.", "...#.", "..G#."])]
    tr = BatchedTrainer(maps, train_config=TrainConfig(n_envs=64, seed=3))
    done = np.ones(tr.venv.num_envs, dtype=np.bool_)
    tr._explore_starts(done)
    for b in range(tr.venv.num_envs):
        slot = tr.venv.map_index[b]
        gm = tr.slots[slot]
        y, x = divmod(int(tr.venv.cell[b]), gm.width)
        assert not gm.obstacles[y, x] and gm.distance_field()[y, x] > 0
    # both maps' envs spread over several cells
    assert len(set(tr.venv.cell[:64].tolist())) > 3 and len(set(tr.venv.cell[64:].tolist())) > 3
    assert np.array_equal(tr._obs[:, 0], tr.venv.cell % 5)
    assert not (tr.venv.cell[64:] % 5 == 4).any()


def test_truncated_steps_bootstrap_from_the_state_reached() -> None:
    cfg = TrainConfig(n_envs=3, n_steps=5, episode_horizon=2, explore_start_prob=0.0, gamma=0.9, seed=0)
    tr = BatchedTrainer([ROOM], EnvConfig(shaping_gamma=0.9), cfg)
    steps = []
    real_step = tr.venv.step

    def recording_step(actions: np.ndarray) -> object:
        res = real_step(actions)
        steps.append((res.truncated.copy(), res.terminated.copy(), res.final_obs.copy()))
        return res

    tr.venv.step = recording_step  # type: ignore[method-assign]
    _, _, returns, rew = tr.collect()
    assert any(trunc.any() for trunc, _, _ in steps)  # the horizon cut some episodes
    ret = returns.reshape(1, 5, 3)[0]  # (T, E)
    r = rew[:, 0]  # (T, E)
    with torch.no_grad():
        for t, (trunc, term, final) in enumerate(steps[:-1]):
            for j in range(3):
                if trunc[j]:
                    _, v = tr.model.forward_indexed(torch.from_numpy(final[j : j + 1]).long(), torch.tensor([0]))
                    expected = r[t, j] + 0.9 * v[0]
                elif term[j]:
                    expected = r[t, j]
                else:
                    expected = r[t, j] + 0.9 * ret[t + 1, j]
                torch.testing.assert_close(ret[t, j], expected)


def test_same_seed_same_agents_and_different_seed_different() -> None:
    maps = generate_maps(8, 3, seed=0)

    def weights(seed: int) -> list[torch.Tensor]:
        tr = BatchedTrainer(maps, train_config=TrainConfig(n_envs=4, seed=seed))
        for _ in range(6):
            tr.update()
        return [p.detach().clone() for p in tr.model.parameters()]

    a, b, c = weights(0), weights(0), weights(1)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(a, c, strict=True))


@pytest.mark.parametrize("preset", ["perceptive", "blind"])
def test_small_maps_are_well_trained_and_frozen_agents_meet_the_bar(preset: str) -> None:
    maps = generate_maps(10, 6, seed=1)
    env = EnvConfig(observation=preset)  # type: ignore[arg-type]
    model, rep = train_agents(maps, env, TrainConfig(max_updates=3000, seed=0))
    assert rep.solved.all(), rep.summary()
    assert (rep.path_ratio <= 1.25).all()
    from gradband.agents.evaluate import rollout

    res = rollout(model, maps, env, net=np.arange(len(maps)))
    short = np.array([gm.shortest_path_length() for gm in maps])
    assert res.reached.all() and (res.total_time <= 1.25 * short).all()


def test_unsolvable_training_map_is_refused() -> None:
    cut = GridMap(np.array([[False, True, False]]), (0, 0), (2, 0))
    with pytest.raises(ConfigError, match="solvable"):
        BatchedTrainer([cut])


def test_set_batch_keeps_each_agents_maps_and_environment_state() -> None:
    a, b, c = ROOM, CORRIDOR, parse_rows(["S...", "....", "...G"])
    tr = BatchedTrainer([[a, b], [c], [b, c, a]], train_config=TrainConfig(n_envs=6, seed=0))
    for _ in range(3):
        tr.update()
    before = tr.venv.cell.copy(), tr.venv.steps.copy()
    tr._set_batch(np.array([0, 2]))
    assert tr.nets.tolist() == [0, 2] and tr.env_agent.tolist() == [0] * 6 + [2] * 6
    walked = [tr.venv.maps[k] for k in tr.venv.map_index]
    assert walked == [a, b] * 3 + [b, c, a] * 2
    kept = np.r_[0:6, 12:18]
    assert np.array_equal(tr.venv.cell, before[0][kept]) and np.array_equal(tr.venv.steps, before[1][kept])
    obs, actions, returns, rew = tr.collect()
    assert obs.shape[:2] == (2, 6 * tr.config.n_steps) and rew.shape == (tr.config.n_steps, 2, 6)
    tr.update()  # trains networks 0 and 2 only
    assert tr.samples == 3 * 18 * tr.config.n_steps + 12 * tr.config.n_steps


def test_solved_agents_leave_the_batch_and_come_back_frozen() -> None:
    maps = generate_maps(8, 8, seed=2)
    seen: list[int] = []
    tr = BatchedTrainer(maps, train_config=TrainConfig(n_envs=8, max_updates=4000, seed=0))
    real = tr._set_batch

    def spy(agents: np.ndarray) -> None:
        seen.append(len(agents))
        real(agents)

    tr._set_batch = spy  # type: ignore[method-assign]
    rep = tr.train()
    assert rep.solved.all(), rep.summary()
    assert seen and all(2 * k <= 8 for k in seen[:1]) and seen == sorted(seen, reverse=True)
    from gradband.agents.evaluate import rollout

    res = rollout(tr.model, maps, EnvConfig(), net=np.arange(8))
    assert res.reached.all() and (res.total_time <= 1.25 * tr.shortest).all()
    for i, state in tr._frozen.items():
        for k, v in tr.model.network_state(i).items():
            assert torch.equal(v, state[k])
    # the option off: one batch throughout
    tr2 = BatchedTrainer(maps, train_config=TrainConfig(n_envs=8, max_updates=4000, seed=0, drop_solved=False))
    tr2.train()
    assert len(tr2.batch) == 8


def test_row_adam_with_current_rows_matches_gathering_them() -> None:
    gen = torch.Generator().manual_seed(2)
    start = torch.randn(6, 3, generator=gen)
    gathered, given = start.clone(), start.clone()
    opt_a, opt_b = RowAdam(gathered, lr=0.05, kernel="torch"), RowAdam(given, lr=0.05, kernel="torch")
    rows = torch.tensor([0, 2, 5])
    for _ in range(3):
        g = torch.randn(3, 3, generator=gen)
        opt_a.step(rows, g)
        opt_b.step(rows, g, current=given.index_select(0, rows))
    torch.testing.assert_close(given, gathered)
    torch.testing.assert_close(opt_b.exp_avg_sq, opt_a.exp_avg_sq)
    with pytest.raises(ConfigError, match="current rows"):
        opt_a.step(rows, g, current=torch.zeros(2, 3))


def test_trainer_distances_are_each_maps_bfs_and_mixed_sizes_are_refused() -> None:
    maps = generate_maps(8, 3, seed=4)
    tr = BatchedTrainer(maps, train_config=TrainConfig(seed=0))
    assert tr.shortest.tolist() == [gm.shortest_path_length() for gm in maps]
    for k, gm in enumerate(maps):
        n, at = tr._reach_n[k], tr._reach_at[k]
        assert sorted(tr._reach_cells[at : at + n]) == np.flatnonzero(gm.distance_field().ravel() > 0).tolist()
    with pytest.raises(ConfigError, match="one size"):
        BatchedTrainer([[maps[0], generate_maps(9, 1, seed=0)[0]]])


@pytest.mark.parametrize(("cap", "growth"), [(None, 1), (4, 1), (7, 1), (12, 3), (128, 8)])
def test_agents_left_in_the_batch_get_more_environments_up_to_the_start_total(cap: int | None, growth: int) -> None:
    maps = generate_maps(8, 8, seed=2)
    tr = BatchedTrainer(maps, train_config=TrainConfig(n_envs=4, seed=0, tail_max_envs=cap))
    assert tr.envs_per_agent == 4 and tr.venv.num_envs == 32
    for _ in range(3):
        tr.update()
    kept = np.array([1, 6])
    cells = {a: tr.venv.cell[a * 4 : a * 4 + 4].copy() for a in kept}
    steps = {a: tr.venv.steps[a * 4 : a * 4 + 4].copy() for a in kept}
    tr._set_batch(kept)
    # 32 environments at the start; 2 agents may hold 16 each, at most the cap (multiples of 4).
    e = 4 * min(growth, 4)
    assert tr.envs_per_agent == e and tr.venv.num_envs == 2 * e
    for i, a in enumerate(kept):
        assert (tr.venv.cell[i * e : i * e + 4] == cells[a]).all()  # running episodes go on
        assert (tr.venv.steps[i * e : i * e + 4] == steps[a]).all()
        assert (tr.venv.steps[i * e + 4 : (i + 1) * e] == 0).all()  # added ones start afresh
    assert (tr.env_agent == np.repeat(kept, e)).all()
    before = tr.samples
    obs, actions, returns, _ = tr.collect()
    assert obs.shape[:2] == (2, e * tr.config.n_steps) and actions.shape == returns.shape == (2, e * tr.config.n_steps)
    tr.update()
    assert tr.samples - before == 2 * e * tr.config.n_steps
    with pytest.raises(ConfigError, match="tail_max_envs"):
        TrainConfig(tail_max_envs=0)


def test_episode_statistics_match_a_step_by_step_count() -> None:
    """The vectorised episode tracking of the progress records against a plain loop, over
    rollouts whose episodes span rollout boundaries (several ends per environment, none in some)."""
    tr = BatchedTrainer([ROOM], train_config=TrainConfig(n_envs=4, seed=0))
    rng = np.random.default_rng(0)
    b = 6
    ret, length = np.zeros(b), np.zeros(b, dtype=np.int64)
    returns, lengths = [], []
    for t_len in (5, 1, 7, 3):
        rew = rng.normal(size=(t_len, b)).astype(np.float32)
        term = rng.random((t_len, b)) < 0.2
        trunc = rng.random((t_len, b)) < 0.1
        term[:, 0] = trunc[:, 0] = False  # one environment never ends
        tr._track_episodes(rew, term, trunc)
        for t in range(t_len):
            ret += rew[t]
            length += 1
            for i in np.flatnonzero(term[t] | trunc[t]):
                returns.append(ret[i])
                lengths.append(length[i])
                ret[i], length[i] = 0.0, 0
    rec = tr._episode_record()
    assert rec["charts/episodic_return"] == pytest.approx(np.mean(returns), rel=1e-9, abs=1e-9)
    assert rec["charts/episodic_length"] == pytest.approx(np.mean(lengths))
    np.testing.assert_allclose(tr._ep_return, ret, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(tr._ep_length, length)
    assert tr._episode_record() == {}  # the sums restart after each record


def test_progress_records_every_log_every_updates() -> None:
    records: list[dict[str, float]] = []
    tr = BatchedTrainer([ROOM], train_config=TrainConfig(n_envs=4, seed=0, max_updates=12, eval_every=100, log_every=3))
    tr.track_episodes = True
    tr.train(records.append)
    assert [int(r["update"]) for r in records] == [3, 6, 9, 12]
    assert all("charts/episodic_length" in r for r in records[1:])  # 32-step episodes end by then
    assert tr.history == []  # the history keeps the evaluations' records only
    tr2 = BatchedTrainer([ROOM], train_config=TrainConfig(n_envs=4, seed=0, max_updates=4, eval_every=100))
    plain: list[dict[str, float]] = []
    tr2.train(plain.append)
    assert len(plain) == 4 and not any("charts/episodic_return" in r for r in plain)  # off by default
