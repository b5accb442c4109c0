"""The paper's architecture end to end for one chunk of maps (one sweep job).

Chen et al., Section 4 and its "architecture" figure: clean agent -> generation module (CDG) ->
validation module -> adversarial training module ("1:N") -> second validation. One job runs it
for a chunk of maps of one shape ``(height, width)`` -- square or rectangular -- one observation
preset and one density, batched throughout:

1. **maps**: random maps ``(size, density, seed)`` (map ``i`` of the stream of
   :func:`gradband.world.maps.generate_maps`), or the user's map files, each with its start/destination
   pair (:func:`gradband.world.movingai.map_pair`);
2. **clean agents**: one agent per map, batched A2C (:mod:`gradband.agents.a2c`) until well trained or
   the budget ends — maps that miss the bar are reported, never dropped;
3. **generation**: the value map of each agent (:func:`gradband.agents.evaluate.value_map`) and CDG
   (:func:`gradband.attack.cdg.generate_examples`);
4. **validation**: all examples of all maps in one batched rollout
   (:func:`gradband.attack.validation.validate`), and the same for the baseline attacks (random
   baffles of CDG's lengths; a seeded sample of the exhaustive straight segments);
5. **defences** (:mod:`gradband.defence.adversarial_training`): gradient-band 1:N training, traditional
   adversarial training and gradient regularisation, each judged on the same held-out examples.

:func:`run_job` returns plain rows per result table (:mod:`gradband.experiments.store`), so the driver of a
sweep writes every job once, in one transaction.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gradband.attack.cdg import CDGResult, generate_examples
from gradband.attack.gradient_function import CDGConfig
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import ExampleOutcome, ValidationResult, validate
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.map_files import load_map
from gradband.world.maps import GridMap, stream_map

Rows = dict[str, list[dict[str, Any]]]


@dataclass(frozen=True)
class PipelineSettings:
    """What one job does; built from a sweep config by :func:`settings_from_config`."""

    train_max_seconds: float = 120.0
    """Wall-time budget of the clean training of one job (all its maps together)."""
    train_max_updates: int = 20_000
    """Update budget of the clean training."""
    connectivity: int = 4
    """Moves of the environment (4 or 8)."""
    epsilon_factor: float = 1.5
    """eps = epsilon_factor x the clean agent's own time on the clean map."""
    baselines: tuple[str, ...] = ("random", "exhaustive")
    """Baseline attacks to validate beside CDG."""
    exhaustive_max_length: int = 3
    """Longest straight segment of the exhaustive baseline."""
    exhaustive_sample: int = 200
    """Segments per map of the exhaustive baseline (a seeded uniform sample when there are more)."""
    defences: tuple[str, ...] = ("gb", "traditional", "gr")
    """Defences to run (empty: stop after validation)."""
    defence_max_seconds: float = 120.0
    """Wall-time budget of each defence's retraining (all maps of the job together)."""
    defence_max_updates: int = 5_000
    """Update budget of each defence's retraining."""
    test_fraction: float = 0.5
    """Share of each map's valid sample space held out to judge the defences."""
    gr_lambda: float = 1.0
    """Weight of the input-gradient penalty (gradient regularisation)."""
    cdg: CDGConfig = field(default_factory=CDGConfig)
    """CDG settings."""


def job_maps(
    size: int,
    density: float,
    seed: int,
    indices: Sequence[int],
    files: Sequence[str] = (),
    pairs: Sequence[int] = (),
    connectivity: int = 4,
) -> list[GridMap]:
    """The maps of a job: map ``i`` of the random stream ``(size, density, seed)``, or files,
    entry ``j`` with start/destination pair ``pairs[j]`` (:func:`gradband.world.movingai.map_pair`;
    empty ``pairs``: pair 0, the file's own, for every file)."""
    if files:
        from gradband.world.movingai import map_pair

        if pairs and len(pairs) != len(files):
            raise ValueError(f"{len(pairs)} pair indices for {len(files)} map files")
        loaded: dict[str, GridMap] = {}
        out = []
        for j, f in enumerate(files):
            if f not in loaded:
                loaded[f] = load_map(f)
            out.append(map_pair(loaded[f], pairs[j] if pairs else 0, connectivity, stem=Path(f).stem))
        return out
    return [stream_map(size, i, density=density, seed=seed) for i in indices]


def _baffle_distances(gm: GridMap, cells: Sequence[tuple[int, int]]) -> tuple[float, float]:
    """Euclidean distance from the nearest baffle cell to the start and to the destination."""
    if not cells:
        return math.nan, math.nan
    c = np.asarray(cells, dtype=np.float64)
    ds = float(np.min(np.hypot(c[:, 0] - gm.start[0], c[:, 1] - gm.start[1])))
    dg = float(np.min(np.hypot(c[:, 0] - gm.goal[0], c[:, 1] - gm.goal[1])))
    return ds, dg


def band_obstacle_share(gm: GridMap, result: CDGResult) -> float:
    """Share of the band's cells that are original obstacles (the paper's immunity-failure factor)."""
    mask = result.band.mask(gm.height, gm.width)
    n = int(mask.sum())
    return float((mask & gm.obstacles).sum() / n) if n else math.nan


def exhaustive_sample(
    gm: GridMap, max_length: int, sample: int, seed: int, connectivity: int
) -> list[AdversarialExample]:
    """A seeded uniform sample of the straight row/column segments of at most ``max_length``
    free cells (the exhaustive baseline, subsampled so large maps stay affordable)."""
    from gradband.attack.baselines import allowed_cells, baffle_example

    allowed = allowed_cells(gm)
    specs: list[tuple[str, int, tuple[tuple[int, int], ...]]] = []
    h, w = gm.shape
    for length in range(1, max_length + 1):
        for y in range(1, h):
            for x in range(0, w - length + 1):
                if allowed[y, x : x + length].all():
                    specs.append(("row", y, tuple((x + k, y) for k in range(length))))
        for x in range(1, w):
            for y in range(0, h - length + 1):
                if length > 1 and allowed[y : y + length, x].all():
                    specs.append(("column", x, tuple((x, y + k) for k in range(length))))
    rng = np.random.default_rng(seed)
    if len(specs) > sample:
        specs = [specs[i] for i in sorted(rng.choice(len(specs), size=sample, replace=False))]
    examples = [baffle_example(gm, kind, idx, cells, connectivity) for kind, idx, cells in specs]  # type: ignore[arg-type]
    return [e for e in examples if e.category == "valid"]


def example_rows(
    job_id: str,
    uids: Sequence[str],
    preset: str,
    source: str,
    val: ValidationResult,
    maps: Sequence[GridMap],
    band_share: Sequence[float],
    clean_paths: Sequence[set[tuple[int, int]]],
) -> list[dict[str, Any]]:
    """One row per example; ``on_clean_path`` says whether the baffle covers a cell of the clean
    agent's greedy path (a diagnostic the paper does not report)."""
    rows = []
    counter: dict[int, int] = {}
    for o in val.examples:
        eid = counter.get(o.map_id, 0)
        counter[o.map_id] = eid + 1
        on_path = bool(clean_paths[o.map_id] & set(o.cells))
        rows.append(
            _example_row(job_id, uids[o.map_id], preset, source, eid, o, maps[o.map_id], band_share[o.map_id], on_path)
        )
    return rows


def _example_row(
    job_id: str,
    uid: str,
    preset: str,
    source: str,
    eid: int,
    o: ExampleOutcome,
    gm: GridMap,
    share: float,
    on_path: bool,
) -> dict[str, Any]:
    ds, dg = _baffle_distances(gm, o.cells)
    return {
        "job_id": job_id,
        "map_uid": uid,
        "preset": preset,
        "source": source,
        "example_id": f"{source}-{eid:04d}",
        "kind": o.kind,
        "idx": o.index,
        "n_cells": len(o.cells),
        "category": o.category,
        "t_total": o.t_total,
        "final_x": None if o.actual is None else int(o.actual[0]),
        "final_y": None if o.actual is None else int(o.actual[1]),
        "f_attack": o.f_attack,
        "success": int(o.success),
        "dist_start": ds,
        "dist_goal": dg,
        "band_obstacle_density": share,
        "on_clean_path": int(on_path),
    }


def attack_rows(
    job_id: str, uids: Sequence[str], preset: str, source: str, val: ValidationResult
) -> list[dict[str, Any]]:
    rows = []
    for s in val.maps:
        rows.append(
            {
                "job_id": job_id,
                "map_uid": uids[s.map_id],
                "preset": preset,
                "source": source,
                "n_examples": s.n_examples,
                "n_empty": s.n_empty,
                "n_blocking": s.n_blocking,
                "n_valid": s.n_valid,
                "n_success": s.n_success,
                "precision": _finite(s.precision) if s.clean_ok else None,
                "precision_paper": _finite(s.precision_paper) if s.clean_ok else None,
                "epsilon": s.epsilon,
            }
        )
    return rows


def _finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def run_pipeline(
    job_id: str,
    maps: Sequence[GridMap],
    uids: Sequence[str],
    preset: str,
    seed: int,
    settings: PipelineSettings,
) -> Rows:
    """Run every stage on ``maps`` (one shape ``(height, width)``, square or not) and return the
    result rows (module docstring). ``maps`` rows carry each map's start and destination; their
    ``size`` is N for an N x N map and the longer side otherwise (height and width are exact)."""
    import torch

    from gradband.agents.a2c import TrainConfig, train_agents
    from gradband.agents.evaluate import rollout, value_map

    shapes = sorted({gm.shape for gm in maps})
    if len(shapes) > 1:
        raise ConfigError(
            f"job {job_id}: its maps must share one (height, width) (training and validation are "
            f"vectorised per shape), got {', '.join(f'{h} x {w}' for h, w in shapes)}"
        )
    torch.set_num_threads(1)
    rows: Rows = {k: [] for k in ("maps", "agents", "examples", "attacks", "defences", "timings")}
    n = len(maps)
    env_config = EnvConfig(observation=preset, connectivity=settings.connectivity)  # type: ignore[arg-type]

    def timed(stage: str, t0: float) -> None:
        rows["timings"].append({"job_id": job_id, "stage": stage, "seconds": time.perf_counter() - t0, "n_maps": n})

    # 1-2. Clean agents.
    t0 = time.perf_counter()
    train_config = TrainConfig(
        max_seconds=settings.train_max_seconds, max_updates=settings.train_max_updates, seed=seed
    )
    model, report = train_agents(maps, env_config, train_config)
    timed("train", t0)
    for i, gm in enumerate(maps):
        rows["maps"].append(
            {
                "job_id": job_id,
                "map_uid": uids[i],
                "size": max(gm.shape),
                "height": gm.height,
                "width": gm.width,
                "density": None,
                "seed": seed,
                "map_index": i,
                "digest": gm.digest(),
                "shortest": int(report.shortest[i]),
                "obstacle_share": gm.density,
                "name": gm.name,
                "start_x": gm.start[0],
                "start_y": gm.start[1],
                "goal_x": gm.goal[0],
                "goal_y": gm.goal[1],
            }
        )
        rows["agents"].append(
            {
                "job_id": job_id,
                "map_uid": uids[i],
                "preset": preset,
                "well_trained": int(report.solved[i]),
                "path_length": int(report.path_length[i]),
                "shortest": int(report.shortest[i]),
                "path_ratio": _finite(float(report.path_ratio[i])),
                "updates": int(report.solved_at_update[i]) if report.solved[i] else report.updates,
                "train_seconds": report.seconds / max(n, 1),
            }
        )

    # 3. Generation module.
    t0 = time.perf_counter()
    values = value_map(model, maps, env_config)
    cdg = [generate_examples(gm, values[i], settings.cdg) for i, gm in enumerate(maps)]
    shares = [band_obstacle_share(gm, r) for gm, r in zip(maps, cdg)]
    clean = rollout(model, maps, env_config, record_trajectories=True)
    paths = [set(clean.trajectory(i)) for i in range(n)]
    timed("cdg", t0)

    # 4. Validation module, CDG and baselines.
    t0 = time.perf_counter()
    val = validate(model, maps, cdg, env_config, epsilon_factor=settings.epsilon_factor)
    timed("validate", t0)
    rows["examples"] += example_rows(job_id, uids, preset, "cdg", val, maps, shares, paths)
    rows["attacks"] += attack_rows(job_id, uids, preset, "cdg", val)
    for name in settings.baselines:
        t0 = time.perf_counter()
        if name == "random":
            from gradband.attack.baselines import random_baseline

            base = [b.examples for b in random_baseline(maps, cdg, seed=seed, connectivity=settings.connectivity)]
        elif name == "exhaustive":
            base = [
                exhaustive_sample(
                    gm, settings.exhaustive_max_length, settings.exhaustive_sample, seed + i, settings.connectivity
                )
                for i, gm in enumerate(maps)
            ]
        else:
            raise ValueError(f"unknown baseline {name!r}")
        bval = validate(model, maps, base, env_config, epsilon_factor=settings.epsilon_factor)
        rows["examples"] += example_rows(job_id, uids, preset, name, bval, maps, shares, paths)
        rows["attacks"] += attack_rows(job_id, uids, preset, name, bval)
        timed(f"baseline_{name}", t0)

    # 5. Adversarial training module and second validation.
    if settings.defences:
        rows["defences"] += _defence_rows(job_id, uids, preset, model, maps, cdg, env_config, seed, settings, rows)
    return rows


def _defence_rows(
    job_id: str,
    uids: Sequence[str],
    preset: str,
    model: Any,
    maps: Sequence[GridMap],
    cdg: Sequence[CDGResult],
    env_config: EnvConfig,
    seed: int,
    settings: PipelineSettings,
    rows: Rows,
) -> list[dict[str, Any]]:
    """The three defences on the same held-out split (:func:`compare_defences`), one batched
    retraining job per defence."""
    from gradband.defence.adversarial_training import DefenceConfig, compare_defences

    config = DefenceConfig(
        max_updates=settings.defence_max_updates,
        max_seconds=settings.defence_max_seconds,
        test_fraction=settings.test_fraction,
        seed=seed,
        gr_lambda=settings.gr_lambda,
        epsilon_factor=settings.epsilon_factor,
        cdg=settings.cdg,
    )
    order = [m for m in ("gb", "traditional", "gr") if m in settings.defences]  # GR matches GB's updates
    results = compare_defences(model, list(maps), list(cdg), env_config, config, methods=order)
    out: list[dict[str, Any]] = []
    for method, result in results.items():
        rows["timings"].append(
            {"job_id": job_id, "stage": f"defence_{method}", "seconds": result.job_seconds, "n_maps": len(maps)}
        )
        for md in result.per_map:
            out.append(
                {
                    "job_id": job_id,
                    "map_uid": uids[md.map_id],
                    "preset": preset,
                    "method": method,
                    "n_train": len(md.train_ids),
                    "n_test": md.n_test,
                    "immune_fair": _finite(md.immune_fair),
                    "immune_paper": _finite(md.immune_paper),
                    "retention": int(md.retention) if md.defended else None,
                    "second_round": _finite(md.second_precision),
                    "seconds_per_map": _finite(md.seconds),
                    "well_trained": int(md.well_trained) if md.defended else None,
                }
            )
    return out


def settings_from_config(config: Any) -> PipelineSettings:
    """Pipeline settings from a :class:`gradband.experiments.sweep_config.SweepConfig`."""
    return PipelineSettings(
        train_max_seconds=config.train.max_seconds,
        train_max_updates=config.train.max_updates,
        connectivity=config.attack.connectivity,
        epsilon_factor=config.epsilon_factor,
        baselines=tuple(config.baselines),
        exhaustive_max_length=config.attack.exhaustive_max_length,
        exhaustive_sample=config.attack.exhaustive_sample,
        defences=tuple(config.defences),
        defence_max_seconds=config.defence.max_seconds,
        defence_max_updates=config.defence.max_updates,
        test_fraction=config.defence.test_fraction,
        gr_lambda=config.defence.gr_lambda,
    )


def run_job(job: Any, config: Any) -> Rows:
    """One sweep job (:class:`gradband.experiments.sweep_config.JobSpec`): its maps through every stage.

    Its ``maps`` rows also say where each map came from: ``file`` (the path; None for a random
    map), ``kind`` (:func:`gradband.world.movingai.map_kind` of the file; ``"random"`` for a generated
    map) and ``pair`` (the start/destination pair; 0 for a random map).
    """
    from gradband.experiments.sweep_config import map_uid
    from gradband.world.movingai import map_kind

    pairs = getattr(job, "pairs", ())
    maps = job_maps(job.size, job.density, job.seed, job.map_indices, job.map_files, pairs, config.attack.connectivity)
    uids = [map_uid(job, i) for i in range(len(maps))]
    rows = run_pipeline(job.job_id, maps, uids, job.preset, job.seed, settings_from_config(config))
    for i, r in enumerate(rows["maps"]):
        r["density"] = job.density
        r["size"] = job.size or max(r["height"], r["width"])
        r["map_index"] = job.map_indices[i]  # index in the (size, density, seed) stream / file list
        if job.map_files:
            r["file"] = job.map_files[i]
            r["kind"] = map_kind(job.map_files[i])
            r["pair"] = pairs[i] if pairs else 0
        else:
            r["file"], r["kind"], r["pair"] = None, "random", 0
    return rows
