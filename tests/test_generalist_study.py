"""The committed generalist study (results/generalist/): its agents load as a user's would (the SB3
models through the weights-only loader) and replay the clean runs its pieces recorded."""

from __future__ import annotations

import csv
import gzip
from pathlib import Path

import numpy as np
import pytest

from gradband.agents.evaluate import rollout
from gradband.agents.loading import load_agent
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps

STUDY = Path(__file__).resolve().parent.parent / "results" / "generalist"
AGENTS = {
    "gradband-r2": {},
    "gradband-r3": {},
    "sb3-ppo-r2": {"algo": "ppo", "r": 2},
    "sb3-ppo-r3": {"algo": "ppo", "r": 3},
}


def _load(name: str, size: int) -> object:
    spec = AGENTS[name]
    if "algo" in spec:
        pytest.importorskip("stable_baselines3", reason="the sb3 extra is not installed")
        env = EnvConfig(observation="local", view_radius=int(spec["r"]))
        return load_agent(
            f"sb3:{STUDY / 'agents' / (name + '.zip')}", algo="ppo", env_config=env, width=size, height=size
        )
    return load_agent(str(STUDY / "agents" / name), width=size, height=size)


@pytest.mark.parametrize("name", sorted(AGENTS))
def test_committed_agents_replay_the_recorded_clean_runs(name: str) -> None:
    with gzip.open(STUDY / "pieces" / f"attack-{name}-n20.csv.gz", "rt", newline="") as f:
        rows = list(csv.DictReader(f))[:24]
    maps = generate_maps(20, len(rows), 0.1, seed=0)
    assert [gm.digest() for gm in maps] == [r["digest"] for r in rows]
    res = rollout(_load(name, 20), maps)  # type: ignore[arg-type]
    assert res.total_time.tolist() == [int(r["t_clean"]) for r in rows]
    assert np.asarray(res.reached, dtype=int).tolist() == [int(r["reached"]) for r in rows]
