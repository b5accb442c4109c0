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
3. **generation**: the value map of each agent (:func:`gradband.agents.evaluate.value_map`; the
   critic's raw output or with the shaping potential added back, ``CDGConfig.value``) and CDG
   (:func:`gradband.attack.cdg.generate_examples`); the quality of each agent's critic against
   the exact value of its own greedy policy, and whether CDG's descent left the start
   (:mod:`gradband.agents.critic_quality`; columns of the ``agents`` rows, beyond the paper);
4. **validation**: all examples of all maps in one batched rollout
   (:func:`gradband.attack.validation.validate`), and the same for the baseline attacks (random
   baffles of CDG's lengths; a seeded sample of the exhaustive straight segments) and, when the
   sweep's ``attacks`` lists it, CDG-path (ours: the gradient function fitted to the clean greedy
   path, :mod:`gradband.attack.cdg_path`; store ``source`` ``"cdg-path"``); the defences and the
   random baseline work off CDG's examples;
5. **defences** (:mod:`gradband.defence`): gradient-band 1:N training, traditional
   adversarial training and gradient regularisation, each judged on the same held-out examples;
   optionally (ours) iterated gradient-band training, with one ``defence_rounds`` row per map and round;
   beyond the paper, every defended agent judged on every other attack set the job made
   (:func:`judgement_rows`, table ``defence_judgements``): CDG-path's and the certification's
   examples that beat the clean agent.

Certification (ours, when ``attacks`` lists ``"certify"``): after validation, every well-trained
clean agent against every straight baffle of at most ``[certify] max_length`` cells
(:mod:`gradband.attack.certify`; one ``certification`` row per map).

With the sweep's ``record_spatial`` (ours, off by default) a job also returns the spatial data
of every map (table ``spatial``: the value map CDG read, its descent, the gradient function and
the band, the clean greedy path; :func:`gradband.experiments.spatial.spatial_row`) and of every
example (``examples.cells``, ``examples.trajectory``: the attacked greedy run, recorded by the
validation's own rollouts) and, when it certifies, the cells of the first
:data:`~gradband.experiments.spatial.MAX_BAFFLES` succeeding baffles of every certified map
(``certification.succeeded_cells``), for ``gradband view`` to draw.

Every setting comes from the sweep's configuration
(:class:`gradband.experiments.sweep_config.SweepConfig`: its sections are the settings
dataclasses of the steps); :func:`job_settings` fills in what a job derives (observation preset,
seed, the maps' shape), in one place. :func:`run_job` returns plain rows per result table (:mod:`gradband.experiments.store`), so the driver of a
sweep writes every job once, in one transaction.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from gradband.attack.cdg import CDGResult, generate_examples
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import ExampleOutcome, ValidationResult, validate
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.map_files import load_map
from gradband.world.maps import Cell, GridMap, stream_map

if TYPE_CHECKING:
    from gradband.agents.config import TrainConfig
    from gradband.defence.records import DefenceResult, MapRound
    from gradband.experiments.sweep_config import JobSpec, SweepConfig

Rows = dict[str, list[dict[str, Any]]]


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
    agent's greedy path (a diagnostic the paper does not report). When ``val`` recorded its
    trajectories (the sweep's ``record_spatial``), each row also holds its baffle's ``cells`` and
    the attacked run's ``trajectory`` (None: not rolled out)."""
    from gradband.experiments.spatial import encode_cells

    spatial = val.rollouts.trajectories is not None
    rows = []
    counter: dict[int, int] = {}
    for o in val.examples:
        eid = counter.get(o.map_id, 0)
        counter[o.map_id] = eid + 1
        on_path = bool(clean_paths[o.map_id] & set(o.cells))
        row = _example_row(
            job_id, uids[o.map_id], preset, source, eid, o, maps[o.map_id], band_share[o.map_id], on_path
        )
        if spatial:
            row["cells"] = encode_cells(o.cells)
            row["trajectory"] = (
                None if o.rollout_index is None else encode_cells(val.rollouts.trajectory(o.rollout_index))
            )
        rows.append(row)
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


def job_settings(config: SweepConfig, preset: str, seed: int) -> tuple[EnvConfig, TrainConfig]:
    """The environment and the training of one job: the sweep's ``[env]`` with the job's
    observation preset, its ``[train]`` with the job's seed (the only place they are derived)."""
    # A given agent (the sweep's ``agents``) states what it observes: _given_agent reads it.
    env = config.env if config.agent_spec(preset) is not None else replace(config.env, observation=preset)
    return env, replace(config.train, seed=seed)


def run_pipeline(
    job_id: str,
    maps: Sequence[GridMap],
    uids: Sequence[str],
    preset: str,
    seed: int,
    config: SweepConfig,
) -> Rows:
    """Run every stage on ``maps`` (one shape ``(height, width)``, square or not) and return the
    result rows (module docstring). ``maps`` rows carry each map's start and destination; their
    ``size`` is N for an N x N map and the longer side otherwise (height and width are exact).

    The settings are ``config``'s sections; the moves of the environment (``env.connectivity``)
    are also those of CDG's and the baselines' blocking checks."""
    import torch

    from gradband.agents.a2c import train_agents
    from gradband.agents.critic_quality import critic_quality
    from gradband.agents.evaluate import rollout, value_map

    shapes = sorted({gm.shape for gm in maps})
    if len(shapes) > 1:
        raise ConfigError(
            f"job {job_id}: its maps must share one (height, width) (training and validation are "
            f"vectorised per shape), got {', '.join(f'{h} x {w}' for h, w in shapes)}"
        )
    torch.set_num_threads(1)
    rows: Rows = {
        k: []
        for k in (
            "maps",
            "agents",
            "examples",
            "attacks",
            "defences",
            "timings",
            "defence_rounds",
            "certification",
            "defence_judgements",
            "certified_defences",
            "spatial",
        )
    }
    n = len(maps)
    env_config, train_config = job_settings(config, preset, seed)
    conn = env_config.connectivity
    h, w = shapes[0]
    model_config = replace(
        config.model,
        height=h,
        width=w,
        n_actions=env_config.n_actions,
        perceptive=env_config.observation == "perceptive",
    )

    def timed(stage: str, t0: float) -> None:
        rows["timings"].append({"job_id": job_id, "stage": stage, "seconds": time.perf_counter() - t0, "n_maps": n})

    # 1-2. Clean agents: trained here, one per map, or (ours) a given agent for all maps.
    t0 = time.perf_counter()
    spec = config.agent_spec(preset)
    if spec is None:
        model, report = train_agents(maps, env_config, train_config, model_config)
    else:
        model, env_config, report = _given_agent(spec, maps, config, train_config)
        conn = env_config.connectivity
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
                "updates": int(report.frozen_at_update[i]) if report.solved[i] else report.updates,
                "train_seconds": report.seconds / max(n, 1),
                "first_success_update": int(report.solved_at_update[i]) if report.solved[i] and spec is None else None,
                "critic_converged": int(report.critic_converged[i]) if spec is None else None,
            }
        )

    # 3. Generation module.
    t0 = time.perf_counter()
    values = value_map(model, maps, env_config, unshaped=config.cdg.value == "unshaped")
    cdg = [generate_examples(gm, values[i], config.cdg, connectivity=conn) for i, gm in enumerate(maps)]
    # The critic's quality is measured for gradband's per-map networks (critic_quality walks them).
    quality = (
        critic_quality(model, maps, env_config, train_config.gamma, value=config.cdg.value) if spec is None else None
    )
    _critic_columns(rows["agents"], quality, cdg)
    shares = [band_obstacle_share(gm, r) for gm, r in zip(maps, cdg)]
    clean = rollout(model, maps, env_config, record_trajectories=True)
    trajectories = [clean.trajectory(i) for i in range(n)]
    paths = [set(t) for t in trajectories]
    spatial = config.record_spatial  # ours: the spatial data too (table spatial, examples.cells / trajectory)
    if spatial:
        from gradband.experiments.spatial import spatial_row

        rows["spatial"] = [
            spatial_row(job_id, uids[i], preset, gm, values[i], cdg[i], trajectories[i]) for i, gm in enumerate(maps)
        ]
    timed("cdg", t0)

    # 4. Validation module, CDG and baselines (greedy, or sampled with the job's seed).
    t0 = time.perf_counter()
    sampling: dict[str, Any] = {
        "greedy": config.validation.greedy,
        "seed": None if config.validation.greedy else seed,
        "record_trajectories": spatial,
    }
    val = validate(model, maps, cdg, env_config, config=config.validation, **sampling)
    timed("validate", t0)
    rows["examples"] += example_rows(job_id, uids, preset, "cdg", val, maps, shares, paths)
    rows["attacks"] += attack_rows(job_id, uids, preset, "cdg", val)
    attack_sets: dict[str, dict[int, list[tuple[Cell, ...]]]] = {}  # ours: more example sets to judge the defences on
    if "cdg-path" in config.attacks:  # ours, beyond the paper (gradband.attack.cdg_path)
        t0 = time.perf_counter()
        from gradband.attack.cdg_path import generate_path_examples

        cdg_path = [
            generate_path_examples(gm, values[i], trajectories[i], config.cdg, connectivity=conn)
            for i, gm in enumerate(maps)
        ]
        pval = validate(model, maps, cdg_path, env_config, config=config.validation, **sampling)
        path_shares = [band_obstacle_share(gm, r) for gm, r in zip(maps, cdg_path)]
        rows["examples"] += example_rows(job_id, uids, preset, "cdg-path", pval, maps, path_shares, paths)
        rows["attacks"] += attack_rows(job_id, uids, preset, "cdg-path", pval)
        # The defences are judged on these too (ours): the valid examples that beat the clean agent.
        attack_sets["cdg-path"] = _succeeded_sets(pval, n)
        timed("cdg_path", t0)
    if "certify" in config.attacks:  # ours, beyond the paper (gradband.attack.certify)
        t0 = time.perf_counter()
        rows["certification"], attack_sets["certify"] = _certification(
            job_id, uids, preset, model, maps, report.solved, val, env_config, config, seed
        )
        timed("certify", t0)
    for name in config.baselines:
        t0 = time.perf_counter()
        if name == "random":
            from gradband.attack.baselines import random_baseline

            base = [b.examples for b in random_baseline(maps, cdg, seed=seed, connectivity=conn)]
        elif name == "exhaustive":
            bc = config.baseline
            base = [
                exhaustive_sample(gm, bc.exhaustive_max_length, bc.exhaustive_sample, seed + i, conn)
                for i, gm in enumerate(maps)
            ]
        else:
            raise ValueError(f"unknown baseline {name!r}")
        bval = validate(model, maps, base, env_config, config=config.validation, **sampling)
        rows["examples"] += example_rows(job_id, uids, preset, name, bval, maps, shares, paths)
        rows["attacks"] += attack_rows(job_id, uids, preset, name, bval)
        timed(f"baseline_{name}", t0)

    # 5. Adversarial training module and second validation.
    example_defences = [m for m in config.defences if m != "certified"]
    if example_defences and spec is None:
        rows["defences"] += _defence_rows(
            job_id, uids, preset, model, maps, cdg, env_config, train_config, config, rows, attack_sets
        )
    elif example_defences:
        rows["defences"] += _given_agent_defence_rows(
            job_id, uids, preset, model, maps, cdg, config, train_config, rows
        )
    if "certified" in config.defences:  # ours, beyond the paper (gradband.defence.certified)
        t0 = time.perf_counter()
        rows["certified_defences"] = _certified_rows(
            job_id, uids, preset, model, maps, env_config, train_config, config, given=spec is not None
        )
        timed("defence_certified", t0)
    return rows


def _certified_rows(
    job_id: str,
    uids: Sequence[str],
    preset: str,
    model: Any,
    maps: Sequence[GridMap],
    env_config: EnvConfig,
    train_config: TrainConfig,
    config: SweepConfig,
    *,
    given: bool,
) -> list[dict[str, Any]]:
    """Certified training (ours): :func:`gradband.defence.certified.certified_training` of every
    map to ``[certify] max_length``, ``[defence]``'s ``iterated_rounds``, ``max_updates`` (per
    round) and ``max_seconds`` (the job), the job's seed and ``[validation]``, retraining from the
    clean agents' ``train_config`` (a given agent: its own trainer, one copy per map, or none where
    gradband cannot retrain it). The oracle is not asked (blind maps: the theorem); one row per map
    whose clean run is sound."""
    from gradband.agents.retraining import retrain_refusal
    from gradband.defence.certified import certified_training
    from gradband.defence.config import CertifiedConfig

    if given and retrain_refusal(model) is not None:
        return []
    d = config.defence
    cfg = CertifiedConfig(
        max_length=config.certify.max_length,
        rounds=d.iterated_rounds,
        max_updates=d.max_updates,
        max_seconds=d.max_seconds,
        path_ratio=train_config.path_ratio,
        seed=train_config.seed,
        validation=config.validation,
    )
    result = certified_training(model, maps, env_config, cfg, train_config=train_config)
    return [
        {
            "job_id": job_id,
            "map_uid": uids[md.map_index],
            "preset": preset,
            "max_length": cfg.max_length,
            "examples": md.examples,
            "succeeded_before": md.succeeded_before,
            "succeeded_after": md.succeeded_after,
            "certified": int(md.certified),
            "stop": md.stop,
            "oracle": md.oracle,
            "retained": int(md.retained),
            "rounds": md.rounds,
            "updates": md.updates,
            "seconds_per_map": md.seconds,
        }
        for md in result.per_map
        if md.sound
    ]


def check_given_agents(config: SweepConfig, jobs: Sequence[JobSpec]) -> None:
    """Load every agent of ``config.agents`` for every map shape of ``jobs`` and check it has a
    critic (CDG reads its value map), so that a bad spec, a mismatched observation space or an
    agent without values is refused, one line naming it, before any job runs."""
    from gradband.agents.interface import require_values
    from gradband.agents.loading import load_with_options

    shapes: set[tuple[int, int]] = set()
    for job in jobs:
        if config.agent_spec(job.preset) is None:
            continue
        if job.map_files:
            from gradband.experiments.sweep_config import map_file_shape

            shapes.update(map_file_shape(f) for f in job.map_files)
        else:
            shapes.add((job.size, job.size))
    for spec in config.agents:
        for h, w in sorted(shapes):
            agent = load_with_options(spec, config.agent, config.env, w, h)
            require_values(agent, f"a sweep's CDG attack (agent {spec})")


def _given_agent(
    spec: str, maps: Sequence[GridMap], config: SweepConfig, train_config: TrainConfig
) -> tuple[Any, EnvConfig, Any]:
    """A given agent (the sweep's ``agents``, ours) for the job's maps, its EnvConfig, and a
    stand-in for the training report: its clean greedy run judged by the training's stop rule
    ("well trained": within ``[train] path_ratio`` x BFS), no updates, no training time."""
    from types import SimpleNamespace

    from gradband.agents.evaluate import rollout
    from gradband.agents.interface import agent_config, require_values
    from gradband.agents.loading import load_with_options

    h, w = maps[0].shape
    agent = load_with_options(spec, config.agent, config.env, w, h)
    env = agent_config(agent)
    require_values(agent, f"a sweep's CDG attack (agent {spec})")
    res = rollout(agent, maps, env)
    shortest = np.array([gm.shortest_path_length(env.connectivity) for gm in maps], dtype=np.int64)
    length = res.total_time.astype(np.int64)
    solved = res.reached & (length <= train_config.path_ratio * shortest)
    ratio = np.where(res.reached, length / np.maximum(shortest, 1), np.inf)
    report = SimpleNamespace(
        solved=solved,
        path_length=length,
        shortest=shortest,
        path_ratio=ratio,
        frozen_at_update=np.zeros(len(maps), dtype=np.int64),
        solved_at_update=np.zeros(len(maps), dtype=np.int64),
        critic_converged=np.zeros(len(maps), dtype=np.bool_),
        updates=0,
        seconds=0.0,
    )
    return agent, env, report


def _given_agent_defence_rows(
    job_id: str,
    uids: Sequence[str],
    preset: str,
    agent: Any,
    maps: Sequence[GridMap],
    cdg: Sequence[CDGResult],
    config: SweepConfig,
    train_config: TrainConfig,
    rows: Rows,
) -> list[dict[str, Any]]:
    """The defences of a given agent (ours): :func:`gradband.defence.any_agent.defend_agent`, one
    retrained copy per map, on CDG's examples and the same split rule; ``gr`` (a penalty in
    gradband's per-map loss) is skipped. Each retraining's budget is ``[defence]``'s
    ``max_updates`` and ``max_seconds`` (per map here: the copies are trained one by one); other
    maps are not judged (``judge_maps = 0``: a sweep's store has no column for it; the study
    script and ``gradband defend --size`` report it). ``second_round`` and ``immune_paper`` are not
    computed (None)."""
    from gradband.agents.retraining import RetrainBudget, retrain_refusal
    from gradband.defence.any_agent import METHODS as ANY_METHODS
    from gradband.defence.any_agent import defend_agent

    if retrain_refusal(agent) is not None:
        return []
    d = config.defence
    budget = RetrainBudget(
        max_updates=d.max_updates,
        max_seconds=d.max_seconds,
        seed=train_config.seed,
        path_ratio=train_config.path_ratio,
    )
    out: list[dict[str, Any]] = []
    for method in (m for m in config.defences if m in ANY_METHODS):
        t0 = time.perf_counter()
        dc = replace(d, method=method, seed=train_config.seed, cdg=config.cdg, validation=config.validation)  # type: ignore[arg-type]
        result = defend_agent(agent, maps, cdg, dc, budget, judge_maps=0)
        rows["timings"].append(
            {"job_id": job_id, "stage": f"defence_{method}", "seconds": time.perf_counter() - t0, "n_maps": len(maps)}
        )
        for r in result.per_map:
            out.append(
                {
                    "job_id": job_id,
                    "map_uid": uids[r.map_index],
                    "preset": preset,
                    "method": method,
                    "n_train": r.n_train,
                    "n_test": r.n_test,
                    "immune_fair": _finite(r.immune_fair) if r.defended else None,
                    "immune_paper": None,
                    "retention": int(r.retained) if r.defended else None,
                    "second_round": None,
                    "seconds_per_map": r.seconds if r.defended else None,
                    "well_trained": int(r.solved) if r.defended else None,
                }
            )
    return out


def _defence_rows(
    job_id: str,
    uids: Sequence[str],
    preset: str,
    model: Any,
    maps: Sequence[GridMap],
    cdg: Sequence[CDGResult],
    env_config: EnvConfig,
    train_config: TrainConfig,
    config: SweepConfig,
    rows: Rows,
    attack_sets: dict[str, dict[int, list[tuple[Cell, ...]]]] | None = None,
) -> list[dict[str, Any]]:
    """The defences on the same held-out split (:func:`compare_defences`), one batched
    retraining job per defence (per round for ``gb-iterated``, ours, whose per-round rows go to
    ``rows["defence_rounds"]``): the sweep's ``[defence]`` with the job's seed, the ``[cdg]`` and
    ``[validation]`` sections, retraining from the clean agents' ``train_config``.

    Every defended agent (``gb-iterated``: its final one) is also judged (ours) on every attack
    set of ``attack_sets`` (:func:`judgement_rows`; rows to ``rows["defence_judgements"]``, the
    time as ``timings`` stage ``judge_<method>``). The defences still train on CDG's examples
    only, as the paper's protocol has it."""
    from gradband.defence.compare import compare_defences
    from gradband.defence.config import METHODS

    defence = replace(config.defence, seed=train_config.seed, cdg=config.cdg, validation=config.validation)
    order = [m for m in METHODS if m in config.defences]  # GR matches GB's updates
    results = compare_defences(
        model, list(maps), list(cdg), env_config, defence, methods=order, clean_train_config=train_config
    )
    out: list[dict[str, Any]] = []
    for method, result in results.items():
        rows["defence_rounds"] += [_round_row(job_id, uids[r.map_id], preset, method, r) for r in result.rounds]
        rows["timings"].append(
            {"job_id": job_id, "stage": f"defence_{method}", "seconds": result.job_seconds, "n_maps": len(maps)}
        )
        t0 = time.perf_counter()
        rows["defence_judgements"] += judgement_rows(job_id, uids, preset, result, maps, attack_sets or {}, env_config)
        rows["timings"].append(
            {
                "job_id": job_id,
                "stage": f"judge_{method}",
                "seconds": time.perf_counter() - t0,
                "n_maps": len(maps),
            }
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


def _succeeded_sets(val: ValidationResult, n: int) -> dict[int, list[tuple[Cell, ...]]]:
    """Per map (0 .. n-1), the cells of every valid example of ``val`` that succeeded (F_attack > 0)."""
    out: dict[int, list[tuple[Cell, ...]]] = {m: [] for m in range(n)}
    for o in val.examples:
        if o.category == "valid" and o.success:
            out[o.map_id].append(tuple(o.cells))
    return out


def _certification(
    job_id: str,
    uids: Sequence[str],
    preset: str,
    model: Any,
    maps: Sequence[GridMap],
    well_trained: Sequence[bool] | np.ndarray,
    val: ValidationResult,
    env_config: EnvConfig,
    config: SweepConfig,
    seed: int,
) -> tuple[list[dict[str, Any]], dict[int, list[tuple[Cell, ...]]]]:
    """Certify every well-trained clean agent whose clean run is sound (ours, beyond the paper:
    :func:`gradband.attack.certify.certify`, one map per call, its baffles batched per
    ``[certify] batch_size``; eps rule, weights and greedy / sampled actions of ``[validation]``,
    the job's seed). Returns the ``certification`` rows and, per certified map, the cells of every
    baffle that succeeded against the clean agent (the set the defences are judged on).

    A map with a side shorter than ``max_length`` on both axes (only a map file can be: the sweep
    config refuses such ``sizes``) has no baffle of that length and is skipped."""
    from gradband.agents.interface import n_networks
    from gradband.attack.certify import certify

    rows: list[dict[str, Any]] = []
    sets: dict[int, list[tuple[Cell, ...]]] = {}
    for i, gm in enumerate(maps):
        if not well_trained[i] or not val.maps[i].clean_ok or config.certify.max_length > max(gm.shape):
            continue
        try:
            net = i if n_networks(model) > 1 else 0  # one network per map, or one for all maps
            res = certify(model, gm, env_config, config.certify, config.validation, net=net, seed=seed)
        except ConfigError:
            # Only with sampled actions (validation.greedy = false): certify's own seeded clean run
            # missed the destination, so there is no sound clean run to certify against.
            continue
        rows.append(
            {
                "job_id": job_id,
                "map_uid": uids[i],
                "preset": preset,
                "max_length": res.max_length,
                "baffles": len(res.baffles),
                "examples": res.examples,
                "blocking": res.n_blocking,
                "succeeded": res.succeeded,
                "immune_share": _finite(res.immune_share),
                "certified": int(res.certified),
                "worst_f_attack": _finite(res.worst_f_attack),
                "simulated": int(res.simulated.sum()),
                "seconds": res.seconds,
            }
        )
        sets[i] = [o.cells for o in res.succeeded_baffles()]
        if config.record_spatial:  # ours: the succeeding baffles' cells too, the first MAX_BAFFLES
            from gradband.experiments.spatial import encode_baffles

            rows[-1]["succeeded_cells"] = encode_baffles(sets[i])
    return rows, sets


def judgement_rows(
    job_id: str,
    uids: Sequence[str],
    preset: str,
    result: DefenceResult,
    maps: Sequence[GridMap],
    attack_sets: dict[str, dict[int, list[tuple[Cell, ...]]]],
    env_config: EnvConfig,
) -> list[dict[str, Any]]:
    """One ``defence_judgements`` row per defended map of ``result`` and attack set (ours beyond "cdg").

    ``"cdg"``: the held-out test split of ``V`` as the second validation judged it (the counts of
    the ``defences`` row, so its ``immune`` is that row's ``immune_fair``: the paper's protocol,
    unchanged). Every set of ``attack_sets`` (attack -> map -> obstacle sets that succeeded
    against the clean agent; a map absent from a set was not attacked by it, e.g. not certified,
    and gets no row): the defended agent ``result.model`` (network ``m`` for ``maps[m]``) judged by
    :func:`gradband.defence.second_validation.judge_examples` by the second validation's rules:
    greedy actions, ``result.config``'s weights and eps rule, the clean agent's eps being the first
    validation's (``result.clean_validation``). As ``V`` is for the second validation, the sets are
    taken as the attacks the first validation found (not re-judged against the clean agent: that
    would repeat its rollouts for every method); ``n_examples`` counts the valid ones, ``n_immune``
    those with ``F_attack = 0`` against the defended agent. All sets of a map are rolled out in one
    call."""
    from gradband.defence.second_validation import judge_examples

    cfg = result.config
    vc = cfg.validation
    out = []
    for md in result.per_map:
        if not md.defended:  # not retrained: its "defended" agent is the clean one
            continue
        m = md.map_id
        counts = [("cdg", md.n_test, md.n_test_immune)]
        names = [attack for attack, per_map in attack_sets.items() if m in per_map]
        if names:
            sets = [c for attack in names for c in attack_sets[attack][m]]
            map_cfg = cfg
            if vc.epsilon is None and cfg.epsilon_reference == "clean":  # the first validation's eps (epsilon_after)
                map_cfg = replace(cfg, validation=replace(vc, epsilon=float(result.clean_validation.maps[m].epsilon)))
            judged = judge_examples(result.model, maps[m], sets, env_config, map_cfg, net=m).examples
            start = 0
            for attack in names:
                part = judged[start : start + len(attack_sets[attack][m])]
                start += len(part)
                counts.append((attack, sum(e.judged for e in part), sum(e.immune for e in part)))
        for attack, n_ex, n_imm in counts:
            out.append(
                {
                    "job_id": job_id,
                    "map_uid": uids[m],
                    "preset": preset,
                    "method": result.method,
                    "attack": attack,
                    "n_examples": n_ex,
                    "n_immune": n_imm,
                    "immune": n_imm / n_ex if n_ex else None,
                }
            )
    return out


def _round_row(job_id: str, uid: str, preset: str, method: str, r: MapRound) -> dict[str, Any]:
    """One ``defence_rounds`` row from a :class:`gradband.defence.records.MapRound`."""
    return {
        "job_id": job_id,
        "map_uid": uid,
        "preset": preset,
        "method": method,
        "round": r.round,
        "retrained": int(r.retrained),
        "trained_id": r.trained_id or None,
        "n_train": r.n_train,
        "n_train_success": r.n_train_success,
        "n_test": r.n_test,
        "immune_fair": _finite(r.immune_fair),
        "immune_paper": _finite(r.immune_paper),
        "retention": int(r.retention),
        "second_round": _finite(r.second_precision),
        "well_trained": int(r.well_trained),
        "updates": r.updates,
        "seconds_per_map": _finite(r.seconds),
    }


def _critic_columns(agents: list[dict[str, Any]], quality: Sequence[Any] | None, cdg: Sequence[CDGResult]) -> None:
    """Add each agent's critic quality (:class:`gradband.agents.critic_quality.CriticQuality`,
    in the units of the value map CDG read; None for a given agent: not measured) and CDG's
    descent record to its ``agents`` row."""
    from gradband.agents.critic_quality import descent_stats

    for k, (row, result) in enumerate(zip(agents, cdg, strict=True)):
        left, points = descent_stats(result)
        q = None if quality is None else quality[k]
        row.update(
            {
                "critic_error": None if q is None else _finite(q.mean_error),
                "critic_start_error": None if q is None else _finite(q.start_error),
                "value_step": None if q is None else _finite(q.step_change),
                "spurious_maxima": None if q is None else _finite(q.spurious_maxima),
                "greedy_reach": None if q is None else _finite(q.greedy_reach),
                "descent_left_start": int(left),
                "descent_points": points,
            }
        )


def run_job(job: JobSpec, config: SweepConfig) -> Rows:
    """One sweep job (:class:`gradband.experiments.sweep_config.JobSpec`): its maps through every stage.

    Its ``maps`` rows also say where each map came from: ``file`` (the path; None for a random
    map), ``kind`` (:func:`gradband.world.movingai.map_kind` of the file; ``"random"`` for a generated
    map) and ``pair`` (the start/destination pair; 0 for a random map).
    """
    from gradband.experiments.sweep_config import map_uid
    from gradband.world.movingai import map_kind

    pairs = getattr(job, "pairs", ())
    maps = job_maps(job.size, job.density, job.seed, job.map_indices, job.map_files, pairs, config.env.connectivity)
    uids = [map_uid(job, i) for i in range(len(maps))]
    rows = run_pipeline(job.job_id, maps, uids, job.preset, job.seed, config)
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
