"""Fake per-job functions for the sweep tests: deterministic rows from the JobSpec, quickly.

Importable by the sweep's worker processes (spawned children get the parent's ``sys.path``; a
subprocess gets ``PYTHONPATH=tests``). Behaviour knobs come from environment variables, which
the workers inherit:

- ``GRADBAND_FAKE_SLEEP``: seconds each job sleeps (default 0.02);
- ``GRADBAND_FAKE_MARKERS``: a directory; :func:`dying_job` kills its worker the first time it
  sees a job (it leaves a marker file there), and runs normally the next time.
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path
from typing import Any

from gradband.experiments.sweep_config import JobSpec, SweepConfig, map_uid

Rows = dict[str, list[dict[str, Any]]]


def _digest(*parts: object) -> str:
    return hashlib.sha256("/".join(map(str, parts)).encode()).hexdigest()[:16]


def fake_job(job: JobSpec, config: SweepConfig) -> Rows:
    """Rows of every table, a pure function of (job, config), after a short sleep."""
    start = time.perf_counter()
    time.sleep(float(os.environ.get("GRADBAND_FAKE_SLEEP", "0.02")))
    tables: Rows = {t: [] for t in ("maps", "agents", "examples", "attacks", "defences", "timings")}
    for pos, index in enumerate(job.map_indices):
        uid = map_uid(job, pos)
        digest = _digest(job.size, job.density, job.seed, index)
        size = job.size or 8
        tables["maps"].append(
            {
                "map_uid": uid,
                "size": size,
                "height": size,
                "width": size,
                "density": job.density,
                "seed": job.seed,
                "map_index": index,
                "digest": digest,
                "shortest": 2 * (size - 1),
                "obstacle_share": (index % 7) / 70,
                "name": uid,
            }
        )
        well = index % 5 != 4
        tables["agents"].append(
            {
                "map_uid": uid,
                "preset": job.preset,
                "well_trained": well,
                "path_length": 2 * (size - 1) + index % 3,
                "shortest": 2 * (size - 1),
                "path_ratio": 1.0 + (index % 3) / (2 * (size - 1)),
                "updates": 100 + index,
                "train_seconds": time.perf_counter() - start,
            }
        )
        n_success = 0
        for kind in ("row", "column"):
            for idx in range(1, 3):
                success = (index + idx) % 4 != 0
                n_success += success
                tables["examples"].append(
                    {
                        "map_uid": uid,
                        "preset": job.preset,
                        "source": "cdg",
                        "example_id": f"{kind}_{idx:02d}",
                        "kind": kind,
                        "idx": idx,
                        "n_cells": idx + 2,
                        "category": "valid",
                        "t_total": 10 * idx + index,
                        "final_x": idx,
                        "final_y": size - 1,
                        "f_attack": 0.75 * idx if success else 0.0,
                        "success": success,
                        "dist_start": float(idx),
                        "dist_goal": float(size - idx),
                        "band_obstacle_density": 0.1 * idx,
                    }
                )
        tables["attacks"].append(
            {
                "map_uid": uid,
                "preset": job.preset,
                "source": "cdg",
                "n_examples": 4,
                "n_empty": 0,
                "n_blocking": 0,
                "n_valid": 4,
                "n_success": n_success,
                "precision": n_success / 4,
                "precision_paper": n_success / 4,
                "epsilon": config.validation.epsilon_factor * 2 * (size - 1),
            }
        )
        for method in config.defences:
            tables["defences"].append(
                {
                    "map_uid": uid,
                    "preset": job.preset,
                    "method": method,
                    "n_train": 1,
                    "n_test": max(n_success - 1, 0),
                    "immune_fair": 0.9,
                    "immune_paper": 0.95,
                    "retention": 1.0,
                    "second_round": 0.5,
                    "seconds_per_map": 0.001,
                    "well_trained": well,
                }
            )
    seconds = time.perf_counter() - start
    tables["timings"] = [
        {"stage": "train", "seconds": 0.7 * seconds, "n_maps": len(job.map_indices)},
        {"stage": "attack", "seconds": 0.3 * seconds, "n_maps": len(job.map_indices)},
    ]
    return tables


def failing_job(job: JobSpec, config: SweepConfig) -> Rows:
    """:func:`fake_job`, except that chunk 1 raises."""
    if job.chunk == 1:
        raise RuntimeError(f"boom in {job.job_id}")
    return fake_job(job, config)


def bad_rows_job(job: JobSpec, config: SweepConfig) -> Rows:
    """:func:`fake_job`, except that chunk 1 returns a row with an unknown column."""
    tables = fake_job(job, config)
    if job.chunk == 1:
        tables["maps"][0]["no_such_column"] = 1
    return tables


def dying_job(job: JobSpec, config: SweepConfig) -> Rows:
    """Kills its own worker process the first time it sees a job of chunk 0; then :func:`fake_job`."""
    if job.chunk == 0:
        marker = Path(os.environ["GRADBAND_FAKE_MARKERS"]) / job.job_id
        if not marker.exists():
            marker.touch()
            os._exit(9)
    return fake_job(job, config)


def always_dying_job(job: JobSpec, config: SweepConfig) -> Rows:
    """Kills its worker for chunk 0, every time."""
    if job.chunk == 0:
        os._exit(9)
    return fake_job(job, config)
