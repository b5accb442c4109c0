"""Certified adversarial training (gradband.defence.certified): rounds, the best round kept, the
clean map never lost, the blind theorem against the oracle, distillation certified independently,
determinism, refusals."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from cli_helpers import CapSys, assert_one_line_error, run
from generalist_helpers import TINY
from gradband.agents import generalist as G
from gradband.agents.a2c import train_agents
from gradband.agents.config import TrainConfig
from gradband.agents.planner import LocalPlanner
from gradband.agents.retraining import distil
from gradband.attack.certify import blind_immune_path, blind_trap_cells, certify
from gradband.attack.config import CertifyConfig
from gradband.defence.certified import CertifiedConfig, certified_training
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, generate_maps, parse_rows

BLIND, PERCEPTIVE, LOCAL = (EnvConfig(observation=o) for o in ("blind", "perceptive", "local"))
OPEN = parse_rows(["S.....", "......", "......", "......", "......", ".....G"])
#: A 6 x 6 map on which some perceptive memoryless policy is immune at L = 1 (the oracle: feasible).
PERCEPTIVE_OK = parse_rows(["S.#...", ".#....", "......", "#....#", "....#.", ".....G"])
#: Every interior cell of the top path is a cut cell: a blind agent walking it is immune.
BRIDGE = parse_rows(["S..#", "##.#", "##..", "###G"])


@pytest.fixture(scope="module")
def stack() -> Any:
    maps = generate_maps(6, 2, density=0.1, seed=4)
    model, report = train_agents(maps, PERCEPTIVE, TrainConfig(max_updates=3000, seed=1))
    assert report.solved.all()
    return model, maps


def _rows(res: Any) -> list[dict[str, Any]]:
    """The per-map and per-round rows without wall times."""
    out = []
    for r in [m.to_row() for m in res.per_map] + [r.to_row() for r in res.rounds]:
        out.append({k: v for k, v in r.items() if "seconds" not in k})
    return out


def test_certified_training_of_per_map_networks_keeps_the_best_round_and_the_clean_map(stack: Any) -> None:
    model, maps = stack
    cfg = CertifiedConfig(max_length=2, rounds=3, sample=8, max_updates=200)
    res = certified_training(model, maps, PERCEPTIVE, cfg, train_config=TrainConfig())
    assert res.model is not None and res.model.n_models == len(maps)
    for md in res.per_map:
        assert md.sound and md.retained and md.clean_ratio <= 1.25
        mine = [r for r in res.rounds if r.map_index == md.map_index]
        assert mine[0].round == 0 and mine[0].succeeded == md.succeeded_before
        accepted = [r.succeeded for r in mine if r.accepted]
        # the result is the accepted round with the fewest succeeding baffles
        assert md.succeeded_after == min(accepted) <= md.succeeded_before
        assert md.certified == (md.succeeded_after == 0)
        assert md.stop in ("certified", "rounds") and md.rounds == len(mine) - 1
        assert all(not r.accepted for r in mine if r.succeeded < 0)
        # independent check: the returned network, certified again
        cert = certify(res.model, maps[md.map_index], PERCEPTIVE, CertifyConfig(max_length=2), net=md.map_index)
        assert cert.succeeded == md.succeeded_after
    assert res.summary()["succeeded_after"] <= res.summary()["succeeded_before"]
    # the given stack is unchanged
    again = certify(model, maps[0], PERCEPTIVE, CertifyConfig(max_length=2), net=0)
    assert again.succeeded == res.per_map[0].succeeded_before


def test_certified_training_is_deterministic(stack: Any) -> None:
    model, maps = stack
    cfg = CertifiedConfig(max_length=1, rounds=2, sample=4, max_updates=100, seed=3)
    a = certified_training(model, maps[1:], PERCEPTIVE, cfg, net=[1])
    b = certified_training(model, maps[1:], PERCEPTIVE, cfg, net=[1])
    assert _rows(a) == _rows(b)


def test_a_blind_agent_that_can_never_be_certified_is_not_retrained() -> None:
    model, _ = train_agents([OPEN], BLIND, TrainConfig(max_updates=3000))
    lines: list[str] = []
    res = certified_training(model, [OPEN], BLIND, CertifiedConfig(max_length=1, rounds=5), progress=lines.append)
    (md,) = res.per_map
    assert md.oracle == "infeasible (blind)" and md.stop == "impossible"
    assert md.rounds == 0 and md.updates == 0 and md.succeeded_after == md.succeeded_before > 0
    assert any("impossible" in line for line in lines)


@pytest.mark.parametrize("seed", range(3))
def test_the_blind_theorem_agrees_with_the_oracle(seed: int) -> None:
    pytest.importorskip("ortools", reason="the oracle extra (OR-Tools) is not installed")
    from gradband.defence.oracle import OracleConfig, immunity_oracle

    maps = [BRIDGE, OPEN] + generate_maps(5, 6, density=0.35, seed=seed)
    for gm in maps:
        if gm.shortest_path_length(4) < 0:
            continue
        path = blind_immune_path(gm)
        res = immunity_oracle(gm, BLIND, OracleConfig(max_length=2, max_seconds=30))
        assert res.status == ("feasible" if path is not None else "infeasible"), gm
        if path is not None:
            # a shortest path, and a blind agent walking it has no trap cell
            assert len(path) - 1 == gm.shortest_path_length(4)
            assert blind_trap_cells(gm, path) == []


def test_the_bridge_has_a_blind_immune_path() -> None:
    assert blind_immune_path(BRIDGE) == [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2), (3, 2), (3, 3)]
    assert blind_immune_path(OPEN) is None


def test_distilling_the_oracles_policy_certifies_a_per_map_network() -> None:
    pytest.importorskip("ortools", reason="the oracle extra (OR-Tools) is not installed")
    from gradband.defence.oracle import OracleConfig, immunity_oracle

    oracle = immunity_oracle(PERCEPTIVE_OK, PERCEPTIVE, OracleConfig(max_length=1, max_seconds=30))
    assert oracle.status == "feasible" and oracle.policy is not None
    model, _ = train_agents([PERCEPTIVE_OK], PERCEPTIVE, TrainConfig(max_updates=3000))
    obs, actions = oracle.policy.observations()
    assert obs.shape == (oracle.n_observations, PERCEPTIVE.obs_dim()) and actions.shape == (len(obs),)
    new, agree = distil(model, obs, actions)
    assert agree == 1.0
    assert np.array_equal(new.predict(obs), actions)
    cert = certify(new, PERCEPTIVE_OK, PERCEPTIVE, CertifyConfig(max_length=1))
    assert cert.certified and cert.examples == oracle.n_baffles


def test_certified_training_distils_a_generalist_where_the_oracle_finds_a_policy() -> None:
    pytest.importorskip("ortools", reason="the oracle extra (OR-Tools) is not installed")
    agent = G.train_generalist(TINY, LOCAL)[0]
    judge = [parse_rows(["S.....", "####..", "......", "..####", "......", ".....G"])]
    cfg = CertifiedConfig(max_length=1, rounds=2, oracle_seconds=30, distil=True)
    res = certified_training(agent, [OPEN], LOCAL, cfg, judge=judge)
    (md,) = res.per_map
    assert md.oracle == "feasible" and md.succeeded_before > 0  # the tiny generalist is breakable there
    assert md.stop == "distilled" and md.distilled and md.distil_agreement == 1.0 and md.rounds == 0
    assert md.certified and md.retained and md.agent is not None
    cert = certify(md.agent, OPEN, LOCAL, CertifyConfig(max_length=1))
    assert cert.certified
    assert 0.0 <= md.judge_after <= 1.0 and 0.0 <= md.judge_before <= 1.0
    assert res.summary()["certified_of_feasible"] == 1


def test_refusals(stack: Any) -> None:
    model, maps = stack
    with pytest.raises(ConfigError, match="distil needs"):
        CertifiedConfig(distil=True)
    for bad in ({"sample": 0}, {"rounds": -1}, {"max_seconds": 0}, {"path_ratio": math.nan}, {"oracle_seconds": 0}):
        with pytest.raises(ConfigError):
            CertifiedConfig(**bad)
    with pytest.raises(ConfigError, match="cannot retrain"):
        certified_training(LocalPlanner(LOCAL, 6, 6), [OPEN], LOCAL)
    with pytest.raises(ConfigError, match="one size"):
        certified_training(model, [maps[0], GridMap(np.zeros((5, 5), dtype=bool), (0, 0), (4, 4))], PERCEPTIVE)
    with pytest.raises(ConfigError, match="judge maps are for one agent"):
        certified_training(model, maps, PERCEPTIVE, judge=maps[:1])
    with pytest.raises(ConfigError, match="pass net="):
        certified_training(model, generate_maps(6, 3, seed=9), PERCEPTIVE)
    with pytest.raises(ConfigError, match="cannot distil"):
        distil(LocalPlanner(LOCAL, 6, 6), np.zeros((1, 27), dtype=np.float32), np.zeros(1, dtype=np.int64))


# -- the command line ---------------------------------------------------------------------------
def test_cli_defend_certified_per_map_networks(capsys: CapSys, tmp_path: Path) -> None:
    ckpt, out = tmp_path / "ck", tmp_path / "def"
    code, _, err = run(capsys, "train", "--size", "6", "--maps", "2", "--seed", "4", "--out", ckpt, "--quiet")
    assert code == 0, err
    args = ["defend", "--method", "certified", "--agent", ckpt, "--max-length", "1", "--rounds", "2"]
    code, stdout, err = run(capsys, *args, "--max-updates", "200", "--out", out, "--json")
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc["method"] == "certified" and doc["maps"] == 2 and doc["config"]["max_length"] == 1
    assert sorted(p.name for p in out.iterdir()) == ["agent", "maps.csv", "rounds.csv", "summary.json"]
    with open(out / "maps.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["map_index"] for r in rows] == ["0", "1"]
    assert doc["certified"] == sum(r["certified"] == "true" for r in rows)
    # the written agent is the defended one: certified again, it gives maps.csv's counts
    from gradband.agents.checkpoint import load_checkpoint

    new = load_checkpoint(out / "agent")
    for r in rows:
        m = int(r["map_index"])
        cert = certify(new.model, new.maps[m], PERCEPTIVE, CertifyConfig(max_length=1), net=m)
        assert cert.succeeded == int(r["succeeded_after"])


def test_cli_defend_certified_refusals(capsys: CapSys, tmp_path: Path) -> None:
    ckpt, out = tmp_path / "ck", tmp_path / "def"
    code, _, err = run(capsys, "train", "--size", "6", "--maps", "1", "--out", ckpt, "--quiet")
    assert code == 0, err
    base = ["defend", "--agent", ckpt, "--out", out]
    code, _, err = run(capsys, *base, "--method", "gb", "--examples", tmp_path, "--max-length", "3")
    assert_one_line_error(code, err, "--max-length: only for --method certified")
    code, _, err = run(capsys, *base, "--method", "certified", "--examples", tmp_path)
    assert_one_line_error(code, err, "--examples: not used by --method certified")
    code, _, err = run(capsys, *base, "--method", "certified", "--max-length", "7")
    assert_one_line_error(code, err, "--max-length 7 is longer than the 6 x 6 maps")
    code, _, err = run(capsys, *base, "--method", "certified", "--maps", "2")
    assert_one_line_error(code, err, "--maps must be in 1..1")
    code, _, err = run(capsys, *base, "--method", "certified", "--distil")
    assert_one_line_error(code, err, "distil needs the oracle's policy")
    code, _, err = run(capsys, *base, "--method", "certified", "--size", "6")
    assert_one_line_error(code, err, "--size: only for one agent for all maps")
    code, _, err = run(capsys, *base, "--method", "certified", "--sample", "0")
    assert_one_line_error(code, err, "sample must be an integer in 1..")
    assert not out.exists()


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_distilling_into_an_sb3_policy_certifies_it(algo: str) -> None:
    """distil fits an SB3 policy's logits (PPO) or Q values (DQN) to the oracle's table; the copy
    is certified independently and the given agent is unchanged."""
    sb3 = pytest.importorskip("stable_baselines3", reason="the sb3 extra is not installed")
    pytest.importorskip("ortools", reason="the oracle extra (OR-Tools) is not installed")
    import torch
    from stable_baselines3.common.vec_env import DummyVecEnv

    from gradband.agents.sb3 import SB3Agent
    from gradband.defence.oracle import OracleConfig, immunity_oracle
    from gradband.world.env import GridPathEnv

    torch.manual_seed(0)
    venv = DummyVecEnv([lambda: GridPathEnv(OPEN, config=LOCAL)])
    kwargs = {"policy_kwargs": {"net_arch": [32, 32]}, "seed": 0, "device": "cpu"}
    model = (
        sb3.PPO("MlpPolicy", venv, n_steps=32, batch_size=32, **kwargs)
        if algo == "ppo"
        else sb3.DQN("MlpPolicy", venv, **kwargs)
    )
    agent = SB3Agent(model.policy, algo, LOCAL)  # untrained: the table is all it will know
    before = {k: v.clone() for k, v in agent.policy.state_dict().items()}
    oracle = immunity_oracle(OPEN, LOCAL, OracleConfig(max_length=1, max_seconds=30))
    assert oracle.status == "feasible" and oracle.policy is not None
    obs, actions = oracle.policy.observations()
    new, agree = distil(agent, obs, actions)
    assert agree == 1.0 and isinstance(new, SB3Agent) and new.algo == algo
    assert np.array_equal(new.predict(obs), actions)
    assert certify(new, OPEN, LOCAL, CertifyConfig(max_length=1)).certified
    for k, v in agent.policy.state_dict().items():
        assert bool((v == before[k]).all())


def test_cli_defend_certified_one_agent_for_all_maps(capsys: CapSys, tmp_path: Path) -> None:
    """A generalist is defended on held-out random maps, one copy per map, judged on other maps;
    the copies are not written."""
    agent = G.train_generalist(TINY, LOCAL)[0]
    ckpt, out = tmp_path / "gen", tmp_path / "def"
    G.save_generalist(agent, ckpt)
    args = ["defend", "--method", "certified", "--agent", ckpt, "--size", "6", "--maps", "2", "--judge-maps", "3"]
    code, stdout, err = run(
        capsys, *args, "--max-length", "1", "--rounds", "1", "--max-updates", "20", "--out", out, "--json"
    )
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc["maps"] == 2 and doc["judge_maps"] == 3 and doc["observation"] == "local" and doc["size"] == [6, 6]
    assert sorted(p.name for p in out.iterdir()) == ["maps.csv", "rounds.csv", "summary.json"]
    with open(out / "maps.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and all(r["judge_before"] != "" for r in rows if r["sound"] == "true")
    code, _, err = run(capsys, *args, "--out", tmp_path / "x", "--maps", "0")
    assert_one_line_error(code, err, "--maps must be in 1..")
