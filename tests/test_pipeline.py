"""Tests of gradband.experiments.pipeline: one sweep job end to end (clean agents, CDG, validation,
baselines, defences) on tiny random maps with small budgets, and the rows it returns for the
result store."""

from __future__ import annotations

import collections
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gradband.agents.config import TrainConfig
from gradband.attack.config import BaselineConfig
from gradband.defence.config import DefenceConfig
from gradband.errors import ConfigError
from gradband.experiments.pipeline import (
    Rows,
    band_obstacle_share,
    exhaustive_sample,
    job_maps,
    run_job,
    run_pipeline,
)
from gradband.experiments.store import RESULT_TABLES, SCHEMA, ResultStore
from gradband.experiments.sweep_config import (
    JobSpec,
    SweepConfig,
    expand_jobs,
    map_uid,
)

SOURCES = ("cdg", "random", "exhaustive")
DEFENCES = ("gb", "traditional", "gr")


def small(**kw: Any) -> SweepConfig:
    """The settings of one job with small budgets: a 6 x 6 map trains in well under a second."""
    base: dict[str, Any] = dict(
        train=TrainConfig(max_seconds=10.0, max_updates=1500),
        baseline=BaselineConfig(exhaustive_sample=20),
        defence=DefenceConfig(max_seconds=3.0, max_updates=100),
    )
    base.update(kw)
    return SweepConfig(**base)


def tiny_maps() -> list[Any]:
    return job_maps(6, 0.1, 0, [0, 1, 2])


def uids_for(n: int) -> list[str]:
    return [f"n6-d0.1-s0-m{i:04d}" for i in range(n)]


@pytest.fixture(scope="module")
def with_defences() -> Rows:
    maps = tiny_maps()
    return run_pipeline("job-a", maps, uids_for(len(maps)), "blind", 0, small())


@pytest.fixture(scope="module")
def without_defences() -> Rows:
    maps = tiny_maps()
    return run_pipeline("job-b", maps, uids_for(len(maps)), "perceptive", 0, small(defences=()))


def spec_for(job_id: str, n_maps: int) -> JobSpec:
    return JobSpec(
        job_id=job_id, size=6, preset="blind", density=0.1, seed=0, chunk=0, map_indices=tuple(range(n_maps))
    )


def check_schema(rows: Rows) -> None:
    """Every table is a result table; every row's keys are columns of its table."""
    assert set(rows) <= set(RESULT_TABLES)
    for table, table_rows in rows.items():
        columns = {n for n, _ in SCHEMA[table]}
        for row in table_rows:
            extra = set(row) - columns
            assert not extra, f"table {table}: unknown columns {extra}"


def check_counts(rows: Rows, n_maps: int, sources: tuple[str, ...], job_id: str, uids: list[str]) -> None:
    assert len(rows["maps"]) == n_maps
    assert len(rows["agents"]) == n_maps
    assert [r["map_uid"] for r in rows["agents"]] == uids
    assert [r["map_uid"] for r in rows["maps"]] == uids
    assert len(rows["attacks"]) == n_maps * len(sources)
    assert collections.Counter((r["map_uid"], r["source"]) for r in rows["attacks"]) == {
        (u, s): 1 for u in uids for s in sources
    }
    for table in RESULT_TABLES:
        assert all(r["job_id"] == job_id for r in rows[table]), table
    # attacks summarise the example rows of the same (map, source)
    per: dict[tuple[str, str], list[dict[str, Any]]] = collections.defaultdict(list)
    for e in rows["examples"]:
        per[(e["map_uid"], e["source"])].append(e)
    assert set(per) <= {(u, s) for u in uids for s in sources}
    for a in rows["attacks"]:
        ex = per[(a["map_uid"], a["source"])]
        assert a["n_examples"] == len(ex)
        assert a["n_valid"] == sum(e["category"] == "valid" for e in ex)
        assert a["n_blocking"] == sum(e["category"] == "blocking" for e in ex)
        assert a["n_empty"] == sum(e["category"] == "empty" for e in ex)
        assert a["n_success"] == sum(e["success"] for e in ex)
        assert a["n_examples"] == a["n_valid"] + a["n_blocking"] + a["n_empty"]
        if a["precision"] is not None:
            assert 0.0 <= a["precision"] <= 1.0
            assert a["precision"] == pytest.approx(a["n_success"] / a["n_valid"])
    # CDG's sample space is 2 (N - 1) examples per map
    for u in uids:
        assert len(per[(u, "cdg")]) == 2 * (6 - 1)
    # the exhaustive baseline only keeps valid examples, at most the sample size
    for u in uids:
        ex = per[(u, "exhaustive")]
        assert len(ex) <= small().baseline.exhaustive_sample
        assert all(e["category"] == "valid" for e in ex)


def check_examples(rows: Rows) -> None:
    ids = collections.Counter((e["map_uid"], e["source"], e["example_id"]) for e in rows["examples"])
    assert max(ids.values()) == 1, "example_id repeats within a (map, source)"
    for e in rows["examples"]:
        assert e["example_id"].startswith(e["source"] + "-")
        assert e["success"] in (0, 1)
        f = e["f_attack"]
        if e["success"]:
            assert f is not None and f > 0, e
        else:
            assert f is None or f == 0, e
        if e["category"] != "valid":
            assert f is None and e["t_total"] is None and not e["success"]
        else:
            assert f is not None and f >= 0 and e["t_total"] is not None
        assert e["kind"] in ("row", "column")
        share = e["band_obstacle_density"]
        assert math.isnan(share) or 0.0 <= share <= 1.0
        if "on_clean_path" in e:
            assert e["on_clean_path"] in (0, 1)


def write_to_store(tmp_path: Path, rows: Rows, job_id: str, n_maps: int) -> dict[str, int]:
    with ResultStore(tmp_path / "results.sqlite") as store:
        counts = store.write_job(spec_for(job_id, n_maps), 1.0, rows)
        assert store.done_jobs() == {job_id}
        for table, table_rows in rows.items():
            assert len(store.table_rows(table)) == len(table_rows)
    return counts


# ---------------------------------------------------------------------------------------------
def test_rows_with_defences(with_defences: Rows, tmp_path: Path) -> None:
    rows = with_defences
    uids = uids_for(3)
    check_schema(rows)
    check_counts(rows, 3, SOURCES, "job-a", uids)
    check_examples(rows)
    # one row per (map, defence)
    assert collections.Counter((d["map_uid"], d["method"]) for d in rows["defences"]) == {
        (u, m): 1 for u in uids for m in DEFENCES
    }
    for d in rows["defences"]:
        assert d["preset"] == "blind"
        for key in ("immune_fair", "immune_paper", "second_round"):
            assert d[key] is None or 0.0 <= d[key] <= 1.0
    stages = {t["stage"] for t in rows["timings"]}
    assert stages == {"train", "cdg", "validate", "baseline_random", "baseline_exhaustive"} | {
        f"{stage}_{m}" for m in DEFENCES for stage in ("defence", "judge")
    }
    # without CDG-path or certification the defences are judged on CDG's held-out split only (ours)
    assert not rows["certification"]
    defended = {(d["map_uid"], d["method"]): d for d in rows["defences"] if d["retention"] is not None}
    assert {(j["map_uid"], j["method"]) for j in rows["defence_judgements"]} == set(defended)
    for j in rows["defence_judgements"]:
        d = defended[(j["map_uid"], j["method"])]
        assert j["attack"] == "cdg" and (j["n_examples"], j["immune"]) == (d["n_test"], d["immune_fair"])
    counts = write_to_store(tmp_path, rows, "job-a", 3)
    assert counts == {t: len(r) for t, r in rows.items()}


def test_rows_without_defences(without_defences: Rows, tmp_path: Path) -> None:
    rows = without_defences
    check_schema(rows)
    check_counts(rows, 3, SOURCES, "job-b", uids_for(3))
    check_examples(rows)
    assert rows["defences"] == []
    assert not any(t["stage"].startswith("defence_") for t in rows["timings"])
    assert {a["preset"] for a in rows["agents"]} == {"perceptive"}
    write_to_store(tmp_path, rows, "job-b", 3)


def test_agents_and_maps_rows(with_defences: Rows) -> None:
    maps = tiny_maps()
    for i, (m, a) in enumerate(zip(with_defences["maps"], with_defences["agents"])):
        assert m["digest"] == maps[i].digest()
        assert (m["height"], m["width"], m["size"]) == (6, 6, 6)
        assert m["shortest"] == a["shortest"] > 0
        assert a["well_trained"] in (0, 1)
        assert a["path_length"] >= 0 and a["updates"] >= 0
        assert a["path_ratio"] is None or a["path_ratio"] >= 1.0 - 1e-9 or not a["well_trained"]
        assert 0.0 <= m["obstacle_share"] < 1.0
        # Critic quality (gradband.agents.critic_quality), recorded for every clean agent.
        assert a["critic_error"] > 0 and a["critic_start_error"] >= 0 and a["value_step"] > 0
        assert 0.0 <= a["spurious_maxima"] <= 1.0 and 0.0 < a["greedy_reach"] <= 1.0
        assert a["descent_left_start"] in (0, 1) and a["descent_points"] >= 1
        assert a["critic_converged"] in (0, 1)
        assert a["first_success_update"] == (a["updates"] if a["well_trained"] else None)


def test_pipeline_reads_the_value_map_cdg_config_names(monkeypatch: pytest.MonkeyPatch) -> None:
    """CDGConfig.value picks the value map CDG reads: raw critic output or the potential added back."""
    import gradband.agents.evaluate as evaluate
    from gradband.attack.config import CDGConfig

    seen: list[bool] = []
    real = evaluate.value_map

    def spy(*args: Any, **kw: Any) -> Any:
        seen.append(kw.get("unshaped", True))
        return real(*args, **kw)

    monkeypatch.setattr(evaluate, "value_map", spy)
    maps = job_maps(6, 0.1, 0, [0])
    rows = {}
    for value in ("raw", "unshaped"):
        cfg = small(baselines=(), defences=(), cdg=CDGConfig(value=value))  # type: ignore[arg-type]
        rows[value] = run_pipeline("job-v", maps, uids_for(1), "blind", 0, cfg)["agents"][0]
    assert seen == [False, True]
    # The critic's error does not depend on the units; the spurious maxima do.
    assert rows["raw"]["critic_error"] == pytest.approx(rows["unshaped"]["critic_error"])
    assert rows["raw"]["value_step"] != pytest.approx(rows["unshaped"]["value_step"])


def test_no_baselines() -> None:
    maps = job_maps(6, 0.1, 0, [0, 1])
    settings = small(baselines=(), defences=())
    rows = run_pipeline("job-c", maps, uids_for(2), "blind", 1, settings)
    assert {a["source"] for a in rows["attacks"]} == {"cdg"}
    assert len(rows["attacks"]) == 2
    check_examples(rows)


def test_cdg_path_rows_beside_cdg() -> None:
    """attacks = ["cdg", "cdg-path"]: CDG-path's (H - 1) + (W - 1) examples per map validated and
    stored apart (source "cdg-path"), timed as their own stage."""
    maps = job_maps(6, 0.1, 0, [0, 1])
    rows = run_pipeline("job-p", maps, uids_for(2), "blind", 0, small(attacks=("cdg", "cdg-path"), defences=()))
    assert sorted(a["source"] for a in rows["attacks"]) == sorted(["cdg", "cdg-path", "random", "exhaustive"] * 2)
    check_examples(rows)
    path = [e for e in rows["examples"] if e["source"] == "cdg-path"]
    assert len(path) == 2 * (5 + 5) and all(e["example_id"].startswith("cdg-path-") for e in path)
    assert "cdg_path" in {t["stage"] for t in rows["timings"]}


def test_unknown_baseline_raises() -> None:
    # refused by the configuration, before any job runs
    with pytest.raises(ConfigError, match="key 'baselines': expected a list of 'random' / 'exhaustive'"):
        small(baselines=("nope",), defences=())


# ---------------------------------------------------------------------------------------------
def tiny_config(**kw: Any) -> SweepConfig:
    base: dict[str, Any] = dict(
        sizes=(6,),
        maps_per_size=2,
        maps_per_job=2,
        presets=("blind",),
        train=TrainConfig(max_seconds=10.0, max_updates=1500),
        defence=DefenceConfig(max_seconds=3.0, max_updates=100),
        baseline=BaselineConfig(exhaustive_sample=20),
    )
    base.update(kw)
    return SweepConfig(**base)


def test_run_job_from_expand_jobs(tmp_path: Path) -> None:
    config = tiny_config()
    jobs = expand_jobs(config)
    assert len(jobs) == 1
    job = jobs[0]
    rows = run_job(job, config)
    check_schema(rows)
    uids = [map_uid(job, i) for i in range(2)]
    check_counts(rows, 2, SOURCES, job.job_id, uids)
    check_examples(rows)
    assert len(rows["defences"]) == 2 * len(config.defences)
    for m in rows["maps"]:
        assert m["density"] == 0.1 and m["size"] == 6 and m["seed"] == 0
    assert [m["map_index"] for m in rows["maps"]] == [0, 1]
    with ResultStore(tmp_path / "results.sqlite") as store:
        store.write_job(job, 1.0, rows)
        assert store.done_jobs() == {job.job_id}


def test_run_job_later_chunk_keeps_stream_identity() -> None:
    """Chunk 1 of (6, 0.1, 0) holds stream map 2: its maps row says so (uid, index, digest)."""
    config = tiny_config(maps_per_size=3, defences=(), baselines=())
    jobs = expand_jobs(config)
    job = jobs[1]
    assert job.chunk == 1 and job.map_indices == (2,)
    rows = run_job(job, config)
    (m,) = rows["maps"]
    assert m["map_uid"] == map_uid(job, 0) == "n6-d0.1-s0-m0002"
    assert m["map_index"] == 2
    assert m["digest"] == job_maps(6, 0.1, 0, [0, 1, 2])[2].digest()


# ---------------------------------------------------------------------------------------------
def _cells(examples: list[Any]) -> list[tuple[str, int, tuple[tuple[int, int], ...]]]:
    return [(e.kind, e.index, e.cells) for e in examples]


def test_exhaustive_sample_seeded_and_avoids_start_goal() -> None:
    (gm,) = job_maps(8, 0.1, 0, [0])
    a = exhaustive_sample(gm, 3, 15, seed=7, connectivity=4)
    b = exhaustive_sample(gm, 3, 15, seed=7, connectivity=4)
    c = exhaustive_sample(gm, 3, 15, seed=8, connectivity=4)
    assert _cells(a) == _cells(b)
    assert _cells(a) != _cells(c)
    assert 0 < len(a) <= 15
    for e in a + c:
        assert e.category == "valid"
        assert 1 <= len(e.cells) <= 3
        for x, y in e.cells:
            assert (x, y) not in (gm.start, gm.goal)
            assert not gm.obstacles[y, x]
        assert (e.index == e.cells[0][1]) if e.kind == "row" else (e.index == e.cells[0][0])


def test_exhaustive_sample_takes_all_when_few() -> None:
    (gm,) = job_maps(6, 0.1, 0, [0])
    full = exhaustive_sample(gm, 2, 10_000, seed=0, connectivity=4)
    again = exhaustive_sample(gm, 2, 10_000, seed=99, connectivity=4)
    assert _cells(full) == _cells(again)  # no sampling: the seed does not matter
    assert len(set(_cells(full))) == len(full)
    for e in full:
        assert all(c not in (gm.start, gm.goal) for c in e.cells)


def test_band_obstacle_share_in_unit_interval() -> None:
    import torch  # noqa: F401  (value_map needs it)

    from gradband.agents.a2c import train_agents
    from gradband.agents.config import TrainConfig
    from gradband.agents.evaluate import value_map
    from gradband.attack.cdg import generate_examples
    from gradband.attack.config import CDGConfig
    from gradband.world.env import EnvConfig

    maps = job_maps(6, 0.2, 3, [0, 1, 2])
    env = EnvConfig(observation="blind")
    model, _ = train_agents(maps, env, TrainConfig(max_seconds=5.0, max_updates=300, seed=0))
    values = value_map(model, maps, env)
    for i, gm in enumerate(maps):
        result = generate_examples(gm, values[i], CDGConfig())
        share = band_obstacle_share(gm, result)
        assert math.isnan(share) or 0.0 <= share <= 1.0
        mask = result.band.mask(gm.height, gm.width)
        if mask.any():
            assert share == pytest.approx(float((mask & gm.obstacles).sum() / mask.sum()))
        else:
            assert math.isnan(share)


def test_band_obstacle_share_edge_cases() -> None:
    """An empty band gives NaN; a band over every cell gives the map's obstacle share."""
    from types import SimpleNamespace

    (gm,) = job_maps(6, 0.2, 0, [0])

    def result(mask: np.ndarray) -> Any:
        return SimpleNamespace(band=SimpleNamespace(mask=lambda h, w: mask))

    assert math.isnan(band_obstacle_share(gm, result(np.zeros(gm.shape, dtype=bool))))
    assert band_obstacle_share(gm, result(np.ones(gm.shape, dtype=bool))) == pytest.approx(gm.density)
    assert band_obstacle_share(gm, result(gm.obstacles.copy())) == (1.0 if gm.obstacles.any() else math.nan)


def test_certified_training_rows(tmp_path: Path) -> None:
    """defences = ["certified"] (ours): one certified_defences row per sound map, certified training
    to [certify] max_length; the rows agree with certified_training called directly."""
    from gradband.attack.config import CertifyConfig
    from gradband.defence.certified import certified_training
    from gradband.defence.config import CertifiedConfig
    from gradband.experiments.pipeline import job_settings

    maps = tiny_maps()
    cfg = small(
        defences=("certified",),
        baselines=(),
        certify=CertifyConfig(max_length=1),
        defence=DefenceConfig(max_updates=100),  # no wall-clock budget: the two runs below must agree
    )
    rows = run_pipeline("job-c", maps, uids_for(3), "perceptive", 0, cfg)
    check_schema(rows)
    assert rows["defences"] == [] and not rows["defence_judgements"]
    got = rows["certified_defences"]
    assert [r["map_uid"] for r in got] == uids_for(3)
    assert {t["stage"] for t in rows["timings"]} >= {"defence_certified"}
    for r in got:
        assert r["max_length"] == 1 and r["preset"] == "perceptive"
        assert r["certified"] == int(r["succeeded_after"] == 0) and r["succeeded_after"] <= r["succeeded_before"]
        assert r["retained"] == 1 and r["oracle"] == "not asked"
    # the same as the API on the same agents and settings
    from gradband.agents.a2c import train_agents

    env, tc = job_settings(cfg, "perceptive", 0)
    model, _ = train_agents(maps, env, tc)
    d = cfg.defence
    direct = certified_training(
        model,
        maps,
        env,
        CertifiedConfig(max_length=1, rounds=d.iterated_rounds, max_updates=d.max_updates, max_seconds=d.max_seconds),
        train_config=tc,
    )
    assert [m.succeeded_after for m in direct.per_map] == [r["succeeded_after"] for r in got]
    # the store and the report's table and section
    import sqlite3

    from gradband.report.markdown import certified_section
    from gradband.report.queries import certified_table

    spec = JobSpec(job_id="job-c", size=6, preset="perceptive", density=0.1, seed=0, chunk=0, map_indices=(0, 1, 2))
    with ResultStore(tmp_path / "results.sqlite") as store:
        store.write_job(spec, 1.0, rows)
    con = sqlite3.connect(tmp_path / "results.sqlite")
    con.row_factory = sqlite3.Row
    (t,) = certified_table(con)
    assert (t["size"], t["preset"], t["maps"], t["max_length"]) == (6, "perceptive", 3, "1")
    assert t["certified"] == sum(r["certified"] for r in got) and t["retained"] == 1.0
    lines = certified_section([t])
    assert "## Certified training (ours, not in the paper)" in lines
    assert any(line.startswith("| 6 | perceptive | 0.1 | 1 | 3 |") for line in lines)
    con.close()


def test_certified_needs_greedy_validation() -> None:
    from gradband.attack.criteria import ValidationConfig

    with pytest.raises(ConfigError, match="'certified' certifies the greedy policy"):
        small(defences=("certified",), validation=ValidationConfig(greedy=False))
