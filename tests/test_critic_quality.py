"""Tests of gradband.agents.critic_quality (the exact greedy-policy value, the critic's error,
spurious maxima, CDG's descent record) and of the trainer's ``stop="converged_critic"`` rule."""

from __future__ import annotations

import math
import sqlite3
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from gradband.agents.a2c import BatchedTrainer, train_agents
from gradband.agents.a3c import train_a3c
from gradband.agents.config import TrainConfig
from gradband.agents.critic_quality import (
    critic_error,
    critic_outputs,
    critic_quality,
    descent_stats,
    local_maxima,
    policy_value,
    quality_of,
)
from gradband.agents.evaluate import rollout, value_map
from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.config import CDGConfig
from gradband.errors import ConfigError
from gradband.experiments.store import SCHEMA, ResultStore
from gradband.report.markdown import critic_section
from gradband.report.queries import critic_table
from gradband.world.env import EnvConfig, GridPathEnv, potential
from gradband.world.maps import generate_maps, parse_rows

LINE = parse_rows(["S.G"])
RIGHT, UP = 1, 0


# -- the exact value, by hand -----------------------------------------------------------------
def test_policy_value_by_hand() -> None:
    pv = policy_value(LINE, np.full(LINE.shape, RIGHT), EnvConfig(), 0.99)
    # V(1) = -0.01 + 1 ; V(S) = -0.01 + 0.99 V(1)
    assert pv.value[0, 0, 1] == pytest.approx(0.99)
    assert pv.value[0, 0, 0] == pytest.approx(-0.01 + 0.99 * 0.99)
    assert math.isnan(pv.value[0, 0, 2])  # the destination is terminal
    assert pv.reaches[0, 0].tolist() == [True, True, False]
    assert pv.successor[0, 0].tolist() == [1, -1, -2]
    # gamma = 1: the undiscounted sums.
    pv1 = policy_value(LINE, np.full(LINE.shape, RIGHT), EnvConfig(), 1.0)
    assert pv1.value[0, 0, :2].tolist() == pytest.approx([0.98, 0.99])


def test_policy_value_of_a_loop() -> None:
    gm = parse_rows(["S.", "#G"])
    up = np.full(gm.shape, UP)  # every move bumps into the top border
    # Blocked: -(0.01 + 0.05) every step for ever: -0.06 / (1 - 0.99).
    pv = policy_value(gm, up, EnvConfig(), 0.99)
    assert pv.value[0, 0].tolist() == pytest.approx([-6.0, -6.0])
    assert not pv.reaches.any()
    # A collision that ends the episode: one step's cost.
    pv = policy_value(gm, up, EnvConfig(collision="terminate"), 0.99)
    assert pv.value[0, 0].tolist() == pytest.approx([-0.06, -0.06])
    # gamma = 1: a chain that never ends has no finite value.
    assert np.isnan(policy_value(gm, up, EnvConfig(), 1.0).value).all()


def test_shaped_value_is_unshaped_minus_potential() -> None:
    """Potential-based shaping with Phi = 0 in terminal states: V_shaped = V_unshaped - Phi."""
    rng = np.random.default_rng(0)
    maps = generate_maps(8, 3, density=0.2, seed=1)
    acts = rng.integers(0, 4, size=(3, 8, 8))
    for collision in ("block", "terminate"):
        env = EnvConfig(collision=collision)  # type: ignore[arg-type]
        u = policy_value(maps, acts, env, 0.99).value
        s = policy_value(maps, acts, env, 0.99, shaped=True).value
        phi = np.stack([potential(gm, env) for gm in maps])
        ok = ~np.isnan(u)
        assert ok.sum() > 50
        np.testing.assert_allclose(s[ok], (u - phi)[ok], atol=1e-9)


@pytest.mark.parametrize("shaping", [False, True])
def test_policy_value_matches_the_environment(shaping: bool) -> None:
    """The DP against the environment's own rewards, summed along a long episode of the policy."""
    gm = generate_maps(6, 1, density=0.2, seed=3)[0]
    rng = np.random.default_rng(4)
    acts = rng.integers(0, 4, size=gm.shape)
    gamma = 0.9  # 0.9^400 is far below the tolerance
    env_cfg = EnvConfig(shaping=shaping, shaping_gamma=gamma, max_steps=400)
    pv = policy_value(gm, acts, env_cfg, gamma, shaped=True)
    checked = 0
    for y, x in zip(*np.nonzero(gm.free)):
        if (int(x), int(y)) == gm.goal:
            continue
        env = GridPathEnv(replace(gm, start=(int(x), int(y))), env_cfg)
        env.reset()
        total, disc, pos = 0.0, 1.0, (int(x), int(y))
        for _ in range(400):
            _, r, term, trunc, info = env.step(acts[pos[1], pos[0]])
            total += disc * r
            disc *= gamma
            pos = info["position"]
            if term or trunc:
                break
        assert total == pytest.approx(pv.value[0, y, x], abs=1e-6)
        checked += 1
    assert checked > 10


def test_policy_value_checks_its_input() -> None:
    with pytest.raises(ConfigError, match="actions"):
        policy_value(LINE, np.full(LINE.shape, 7))
    with pytest.raises(ConfigError, match="gamma"):
        policy_value(LINE, np.full(LINE.shape, RIGHT), gamma=0.0)


# -- metrics ----------------------------------------------------------------------------------
def test_local_maxima() -> None:
    gm = parse_rows(["S..", ".#.", "..G"])
    v = np.array([[0.0, 1.0, 0.5], [2.0, 9.0, 0.6], [1.5, 1.6, 3.0]])
    cells = gm.free.copy()
    cells[2, 2] = False
    # (1, 0) = 1.0 >= its free neighbours 0.0 and 0.5; (0, 1) = 2.0 >= 0.0 and 1.5; the obstacle's 9 is ignored.
    assert np.argwhere(local_maxima(v, cells, gm.free)).tolist() == [[0, 1], [1, 0]]


def _optimal_actions(gm, env: EnvConfig):  # type: ignore[no-untyped-def]
    """A shortest-path policy: at each cell, the move to the neighbour nearest the destination."""
    d = gm.distance_field(env.connectivity).astype(float)
    d[d < 0] = np.inf
    acts = np.zeros(gm.shape, dtype=np.int64)
    moves = [(0, -1), (1, 0), (0, 1), (-1, 0)]
    for y in range(gm.height):
        for x in range(gm.width):
            best = np.inf
            for a, (dx, dy) in enumerate(moves):
                nx, ny = x + dx, y + dy
                if 0 <= nx < gm.width and 0 <= ny < gm.height and d[ny, nx] < best:
                    best, acts[y, x] = d[ny, nx], a
    return acts


def test_quality_of_an_exact_critic_and_of_an_offset_one() -> None:
    gm = parse_rows(["S....", ".##..", "....G"])
    env = EnvConfig()
    acts = _optimal_actions(gm, env)
    exact_raw = policy_value(gm, acts, env, 0.99, shaped=True).value[0]
    exact_raw = np.nan_to_num(exact_raw, nan=0.0)
    q = quality_of(gm, exact_raw, acts, env, 0.99)
    assert q.mean_error == pytest.approx(0.0, abs=1e-12) and q.start_error == pytest.approx(0.0, abs=1e-12)
    assert q.greedy_reach == 1.0 and q.cells == int(gm.free.sum()) - 1
    # The true value of a shortest-path policy rises towards the destination: no spurious maximum.
    assert q.spurious_maxima == 0.0
    # Per step: V(s') - V(s) = 0.01 + 0.01 V(s') on the way, about 0.02 here.
    assert 0.015 < q.step_change < 0.021
    # Read raw, the same critic has its maximum far from the destination (V_s = V_u + 0.1 d).
    qr = quality_of(gm, exact_raw, acts, env, 0.99, value="raw")
    assert qr.mean_error == pytest.approx(0.0, abs=1e-12) and qr.spurious_maxima > 0
    assert qr.step_change > 0.05
    # An offset critic: the error is the offset, in either units.
    off = quality_of(gm, exact_raw + 0.5, acts, env, 0.99)
    assert off.mean_error == pytest.approx(0.5) and off.start_error == pytest.approx(0.5)
    assert quality_of(gm, exact_raw + 0.5, acts, env, 0.99, value="raw").mean_error == pytest.approx(0.5)
    with pytest.raises(ConfigError, match="value"):
        quality_of(gm, exact_raw, acts, env, 0.99, value="shaped")  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def trained() -> tuple[object, list[object], EnvConfig]:
    torch.set_num_threads(1)
    maps = generate_maps(6, 3, density=0.1, seed=0)
    env = EnvConfig(observation="blind")
    model, _ = train_agents(maps, env, TrainConfig(max_updates=400, seed=0))
    return model, maps, env


def test_critic_outputs_agree_with_value_map_and_rollout(trained) -> None:  # type: ignore[no-untyped-def]
    model, maps, env = trained
    acts, raw = critic_outputs(model, maps, env)
    np.testing.assert_allclose(raw, value_map(model, maps, env, unshaped=False), atol=1e-6)
    ro = rollout(model, maps, env, record_trajectories=True)
    pv = policy_value(maps, acts, env, 0.99)
    for i, gm in enumerate(maps):
        # The DP's successor chain from the start is the greedy rollout's path.
        cell, path = gm.start, [gm.start]
        w = gm.width
        for _ in range(len(ro.trajectory(i)) - 1):
            nxt = int(pv.successor[i, cell[1], cell[0]])
            cell = gm.goal if nxt == -1 else (nxt % w, nxt // w)
            path.append(cell)
            if nxt < 0:
                break
        assert path == ro.trajectory(i)
    quality = critic_quality(model, maps, env, 0.99)
    errors = critic_error(model, maps, env, 0.99)
    assert [q.mean_error for q in quality] == pytest.approx(errors.tolist())
    assert all(q.mean_error > 0 and 0 <= q.spurious_maxima <= 1 for q in quality)


def test_descent_stats() -> None:
    gm = generate_maps(10, 1, density=0.1, seed=0)[0]
    left, n = descent_stats(generate_examples(gm, synthetic_value_map(gm)))
    assert left and n >= 2
    left, n = descent_stats(generate_examples(gm, np.zeros(gm.shape)))  # flat: no descent
    assert not left and n == 1


# -- the stop rule ----------------------------------------------------------------------------
ROOM = parse_rows(["S...", ".##.", "...G"])
CORRIDOR = parse_rows(["S.#.", "..#.", "...G"])


def _well_trained(model, maps, env, cfg: TrainConfig) -> np.ndarray:  # type: ignore[no-untyped-def]
    ro = rollout(model, maps, env)
    short = np.array([gm.shortest_path_length() for gm in maps])
    return ro.reached & (ro.total_time <= cfg.path_ratio * short)


def test_converged_critic_trains_on_until_the_error_is_under_the_bound() -> None:
    env = EnvConfig()
    maps = [ROOM, CORRIDOR]
    cfg = TrainConfig(n_envs=8, stop="converged_critic", critic_tol=0.05, max_updates=3000, seed=0)
    model, rep = train_agents(maps, env, cfg)
    assert rep.solved.all() and rep.critic_converged.all()
    assert (rep.critic_error <= 0.05).all()
    assert (rep.frozen_at_update >= rep.solved_at_update).all()
    assert (rep.converged_at_update == rep.frozen_at_update).all()
    np.testing.assert_allclose(critic_error(model, maps, env, cfg.gamma), rep.critic_error, atol=1e-6)
    assert _well_trained(model, maps, env, cfg).all()
    # The first-success agents of the same seed stop earlier, with a worse critic.
    _, first = train_agents(maps, env, replace(cfg, stop="first_success"))
    assert (first.frozen_at_update == first.solved_at_update).all()
    assert np.isfinite(first.critic_error).all()
    assert first.updates < rep.updates and first.critic_error.mean() > rep.critic_error.mean()


def test_converged_critic_out_of_budget_returns_the_last_well_trained_snapshot() -> None:
    env = EnvConfig()
    maps = [ROOM, CORRIDOR]
    cfg = TrainConfig(n_envs=8, stop="converged_critic", critic_tol=1e-9, max_updates=120, seed=0)
    trainer = BatchedTrainer(maps, env, cfg)
    rep = trainer.train()
    assert rep.updates == 120 and rep.solved.all()
    assert not rep.critic_converged.any() and (rep.converged_at_update == -1).all()
    assert (rep.frozen_at_update > 0).all() and (rep.frozen_at_update <= 120).all()
    # The returned networks are the snapshots: their error is the one reported, their path well trained.
    np.testing.assert_allclose(critic_error(trainer.model, maps, env, cfg.gamma), rep.critic_error, atol=1e-6)
    assert _well_trained(trainer.model, maps, env, cfg).all()
    # A further evaluation (as the command line does after training) changes nothing.
    frozen = rep.frozen_at_update.copy()
    trainer.evaluate()
    assert (trainer.report().frozen_at_update == frozen).all()


def test_stop_settings_are_checked_and_a3c_refuses_the_new_mode() -> None:
    with pytest.raises(ConfigError, match="stop"):
        TrainConfig(stop="never")  # type: ignore[arg-type]
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ConfigError, match="critic_tol"):
            TrainConfig(critic_tol=bad)
    with pytest.raises(ConfigError, match="first_success"):
        train_a3c(ROOM, EnvConfig(), TrainConfig(stop="converged_critic"))
    with pytest.raises(ConfigError, match="value"):
        CDGConfig(value="shaped")  # type: ignore[arg-type]


# -- store and report -------------------------------------------------------------------------
def test_older_store_gains_the_columns_and_the_report_skips_its_rows(tmp_path: Path) -> None:
    db = tmp_path / "results.sqlite"
    old_agents = [c for c in SCHEMA["agents"] if c[0] in ("job_id", "map_uid", "preset", "well_trained")]
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE agents (" + ", ".join(f"{n} {t}" for n, t in old_agents) + ")")
    con.execute("CREATE TABLE jobs (job_id TEXT PRIMARY KEY, size INTEGER, preset TEXT, density REAL, status TEXT)")
    con.execute("INSERT INTO agents VALUES ('j0', 'm0', 'blind', 1)")
    con.execute("INSERT INTO jobs VALUES ('j0', 10, 'blind', 0.1, 'done')")
    con.commit()
    con.row_factory = sqlite3.Row
    assert critic_table(con) == []  # the columns do not exist yet
    con.close()
    with ResultStore(db) as s:
        names = [r["name"] for r in s.query("PRAGMA table_info(agents)")]
        assert {"critic_error", "spurious_maxima", "descent_left_start", "critic_converged"} <= set(names)
        assert s.query("SELECT critic_error FROM agents")[0][0] is None
    con = sqlite3.connect(db)
    con.row_factory = sqlite3.Row
    assert critic_table(con) == []  # its rows have no critic numbers
    con.execute(
        "INSERT INTO agents (job_id, map_uid, preset, well_trained, critic_error, critic_start_error, value_step, "
        "spurious_maxima, descent_left_start, critic_converged) VALUES "
        "('j0', 'm1', 'blind', 1, 0.2, 0.5, 0.02, 0.1, 1, 0), ('j0', 'm2', 'blind', 0, 0.4, 0.9, 0.02, 0.3, 0, 1)"
    )
    rows = critic_table(con)
    con.close()
    assert len(rows) == 1
    r = rows[0]
    assert (r["size"], r["preset"], r["maps"], r["well_trained"]) == (10, "blind", 2, 1)
    assert r["critic_error"] == pytest.approx(0.3) and r["error_ci_low"] < 0.3 < r["error_ci_high"]
    assert r["spurious_maxima"] == pytest.approx(0.2) and r["descent_left_start"] == pytest.approx(0.5)
    md = "\n".join(critic_section(rows))
    assert "## Critic quality" in md and "| 10 | blind | 0.1 | 2 | 0.300 [" in md and "| 20.0 | 50.0 | 50.0 |" in md
    assert critic_section([]) == []


def test_sweep_config_keys(tmp_path: Path) -> None:
    from gradband.experiments.sweep_config import load_sweep_config

    path = tmp_path / "s.toml"
    path.write_text('sizes = [10]\n[train]\nstop = "converged_critic"\ncritic_tol = 0.03\n[cdg]\nvalue = "raw"\n')
    cfg = load_sweep_config(path)
    assert (cfg.train.stop, cfg.train.critic_tol, cfg.cdg.value) == ("converged_critic", 0.03, "raw")
    path.write_text('sizes = [10]\n[cdg]\nvalue = "shaped"\n')
    with pytest.raises(ConfigError, match="cdg.value"):
        load_sweep_config(path)
