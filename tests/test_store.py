"""Tests of the sweep's result store (gradband.experiments.store)."""

from __future__ import annotations

import csv
import importlib.util
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gradband.errors import GradbandError
from gradband.experiments import store as store_mod
from gradband.experiments.store import RESULT_TABLES, SCHEMA, ResultStore
from gradband.experiments.sweep_config import JobSpec

SPEC = JobSpec("n10-perceptive-d0.1-s0-c000", 10, "perceptive", 0.1, 0, 0, (0, 1))
OTHER = JobSpec("n10-blind-d0.1-s0-c000", 10, "blind", 0.1, 0, 0, (0, 1))


def rows_for(spec: JobSpec) -> dict[str, list[dict[str, Any]]]:
    return {
        "maps": [
            {
                "map_uid": f"m{i}",
                "size": 10,
                "height": 10,
                "width": 10,
                "density": 0.1,
                "seed": 0,
                "map_index": i,
                "digest": f"d{i}",
                "shortest": 18,
                "obstacle_share": 0.1,
                "name": f"m{i}",
            }
            for i in spec.map_indices
        ],
        "agents": [
            {
                "map_uid": f"m{i}",
                "preset": spec.preset,
                "well_trained": True,
                "path_length": 18,
                "shortest": 18,
                "path_ratio": 1.0,
                "updates": 10,
                "train_seconds": 1.5,
            }
            for i in spec.map_indices
        ],
        "examples": [
            {
                "map_uid": "m0",
                "preset": spec.preset,
                "source": "cdg",
                "example_id": "row_01",
                "kind": "row",
                "idx": 1,
                "n_cells": 3,
                "category": "valid",
                "t_total": 40,
                "final_x": 9,
                "final_y": 9,
                "f_attack": 2.5,
                "success": True,
                "dist_start": 1.0,
                "dist_goal": 8.0,
                "band_obstacle_density": 0.2,
            }
        ],
        "timings": [{"stage": "train", "seconds": 1.0, "n_maps": 2}],
    }


@pytest.fixture
def store(tmp_path: Path) -> Iterator[ResultStore]:
    with ResultStore(tmp_path / "r.sqlite") as s:
        yield s


def count_rows(s: ResultStore, job_id: str) -> int:
    total = 0
    for table in (*RESULT_TABLES, "jobs"):
        total += s.query(f"SELECT COUNT(*) FROM {table} WHERE job_id = ?", (job_id,))[0][0]
    return total


def test_schema_wal_and_synchronous(store: ResultStore) -> None:
    names = {r["name"] for r in store.query("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert set(SCHEMA) <= names
    for table, columns in SCHEMA.items():
        info = store.query(f"PRAGMA table_info({table})")
        assert [(r["name"], r["type"]) for r in info] == list(columns)
    assert store.query("PRAGMA journal_mode")[0][0] == "wal"
    assert store.query("PRAGMA synchronous")[0][0] == 2  # FULL


def test_round_trip_and_done_jobs(store: ResultStore) -> None:
    counts = store.write_job(SPEC, 3.25, rows_for(SPEC))
    assert counts == {"maps": 2, "agents": 2, "examples": 1, "timings": 1}
    assert store.done_jobs() == {SPEC.job_id}
    job = store.query("SELECT * FROM jobs")[0]
    assert (job["job_id"], job["size"], job["preset"], job["density"], job["seed"], job["chunk"]) == (
        SPEC.job_id,
        10,
        "perceptive",
        0.1,
        0,
        0,
    )
    assert (job["n_maps"], job["status"], job["seconds"], job["error"]) == (2, "done", 3.25, None)
    assert job["finished_at"]
    ex = store.table_rows("examples")[0]
    assert ex["job_id"] == SPEC.job_id and ex["success"] == 1 and ex["f_attack"] == 2.5
    agents = store.query("SELECT map_uid, well_trained FROM agents ORDER BY map_uid")
    assert [tuple(r) for r in agents] == [("m0", 1), ("m1", 1)]
    # Missing columns are NULL.
    assert store.query("SELECT COUNT(*) FROM attacks")[0][0] == 0


def test_rewrite_replaces_a_jobs_rows(store: ResultStore) -> None:
    store.write_job(SPEC, 1.0, rows_for(SPEC))
    store.write_job(SPEC, 2.0, {"maps": rows_for(SPEC)["maps"][:1]})
    assert store.query("SELECT COUNT(*) FROM maps")[0][0] == 1
    assert store.query("SELECT COUNT(*) FROM agents")[0][0] == 0
    assert store.query("SELECT seconds FROM jobs")[0][0] == 2.0


def test_numpy_scalars_and_bools(store: ResultStore) -> None:
    rows = rows_for(SPEC)
    rows["examples"][0].update(t_total=np.int64(41), f_attack=np.float32(0.5), success=np.bool_(False))
    store.write_job(SPEC, 1.0, rows)
    ex = store.table_rows("examples")[0]
    assert (ex["t_total"], ex["f_attack"], ex["success"]) == (41, 0.5, 0)
    assert isinstance(ex["t_total"], int)


@pytest.mark.parametrize(
    ("tables", "message"),
    [
        ({"nope": [{}]}, "unknown table 'nope'"),
        ({"jobs": [{}]}, "table 'jobs' is written by the store"),
        ({"maps": [{"map_uid": "m", "bogus": 1}]}, "table 'maps': unknown column 'bogus'"),
        ({"maps": [{"map_uid": "m", "size": "ten"}]}, "table 'maps' column 'size': expected INTEGER"),
        ({"maps": [{"map_uid": 3}]}, "table 'maps' column 'map_uid': expected TEXT"),
        ({"maps": [{"job_id": "other"}]}, "row of job 'other'"),
        ({"maps": [{"name": object()}]}, "column 'name'"),
    ],
)
def test_bad_rows_raise_and_write_nothing(store: ResultStore, tables: dict[str, Any], message: str) -> None:
    store.write_job(OTHER, 1.0, rows_for(OTHER))
    with pytest.raises(ValueError, match=message):
        store.write_job(SPEC, 1.0, {**rows_for(SPEC), **tables})
    assert count_rows(store, SPEC.job_id) == 0
    assert store.done_jobs() == {OTHER.job_id}
    assert count_rows(store, OTHER.job_id) == 1 + 2 + 2 + 1 + 1


def test_exception_mid_write_leaves_nothing_of_the_job(store: ResultStore) -> None:
    """Rows already inserted in the transaction vanish when a later table's rows raise."""
    store.write_job(SPEC, 1.0, rows_for(SPEC))  # an earlier version of the job, replaced below

    def exploding() -> Iterator[dict[str, Any]]:
        yield {"stage": "train", "seconds": 1.0, "n_maps": 2}
        raise RuntimeError("disk on fire")

    new = rows_for(SPEC)
    new["maps"] = new["maps"] * 3
    with pytest.raises(RuntimeError, match="disk on fire"):
        store.write_job(SPEC, 9.0, {**new, "timings": exploding()})
    # The transaction rolled back as a whole: the old version is intact, nothing new is visible.
    assert store.query("SELECT COUNT(*) FROM maps")[0][0] == 2
    assert store.query("SELECT seconds FROM jobs")[0][0] == 1.0
    with ResultStore(store.path) as other:  # another connection sees the same
        assert other.query("SELECT COUNT(*) FROM maps")[0][0] == 2


def test_mark_failed_drops_rows(store: ResultStore) -> None:
    store.write_job(SPEC, 1.0, rows_for(SPEC))
    store.mark_failed(SPEC, 2.0, "Traceback ...\nRuntimeError: boom")
    assert store.done_jobs() == set()
    assert store.job_status() == {SPEC.job_id: "failed"}
    assert count_rows(store, SPEC.job_id) == 1
    assert store.query("SELECT error FROM jobs")[0][0].endswith("boom")


def test_sigkill_loses_no_committed_job_and_no_half_job(tmp_path: Path) -> None:
    """A writer SIGKILLed in the middle of a transaction: the job committed before it is there,
    the one being written is absent without a trace."""
    db = tmp_path / "r.sqlite"
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_store import SPEC, OTHER, rows_for
        from gradband.experiments.store import ResultStore
        s = ResultStore({str(db)!r})
        s.write_job(SPEC, 1.0, rows_for(SPEC))
        def rows():
            for i in range(1000):
                yield {{"map_uid": f"x{{i}}"}}
                if i == 500:
                    os.kill(os.getpid(), signal.SIGKILL)
        s.write_job(OTHER, 1.0, {{"maps": rows()}})
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    with ResultStore(db) as s:
        assert s.done_jobs() == {SPEC.job_id}
        assert count_rows(s, SPEC.job_id) == 1 + 2 + 2 + 1 + 1
        assert count_rows(s, OTHER.job_id) == 0
        assert s.query("PRAGMA integrity_check")[0][0] == "ok"


def test_schema_gains_columns_on_open(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    db = tmp_path / "r.sqlite"
    with ResultStore(db) as s:
        s.write_job(SPEC, 1.0, rows_for(SPEC))
    schema = dict(SCHEMA)
    schema["maps"] = (*SCHEMA["maps"], ("connectivity", "INTEGER"))
    monkeypatch.setattr(store_mod, "SCHEMA", schema)
    with ResultStore(db) as s:
        assert [r["name"] for r in s.query("PRAGMA table_info(maps)")][-1] == "connectivity"
        assert s.query("SELECT COUNT(*) FROM maps WHERE connectivity IS NULL")[0][0] == 2
        s.write_job(OTHER, 1.0, {"maps": [{"map_uid": "z", "connectivity": 8}]})
        assert s.query("SELECT connectivity FROM maps WHERE map_uid = 'z'")[0][0] == 8


def test_query_params(store: ResultStore) -> None:
    store.write_job(SPEC, 1.0, rows_for(SPEC))
    rows = store.query("SELECT map_uid FROM maps WHERE map_index = :i", {"i": 1})
    assert [r["map_uid"] for r in rows] == ["m1"]
    with pytest.raises(sqlite3.OperationalError):
        store.query("SELECT * FROM no_such_table")


def test_export_csv(store: ResultStore, tmp_path: Path) -> None:
    store.set_run_info({"version": "0.1.0"})
    store.write_job(SPEC, 1.0, rows_for(SPEC))
    paths = store.export_csv(tmp_path / "csv")
    assert sorted(p.name for p in paths) == sorted(f"{t}.csv" for t in SCHEMA)
    with open(tmp_path / "csv" / "maps.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == [n for n, _ in SCHEMA["maps"]]
    assert len(rows) == 3 and rows[1][0] == SPEC.job_id and rows[1][1] == "m0"
    with open(tmp_path / "csv" / "attacks.csv", newline="") as fh:
        assert len(list(csv.reader(fh))) == 1  # header only
    with open(tmp_path / "csv" / "jobs.csv", newline="") as fh:
        job = list(csv.DictReader(fh))[0]
    assert job["status"] == "done" and job["error"] == ""
    assert not [p for p in os.listdir(tmp_path / "csv") if p.startswith(".")]


@pytest.mark.skipif(importlib.util.find_spec("pyarrow") is not None, reason="pyarrow is installed")
def test_export_parquet_without_pyarrow(store: ResultStore, tmp_path: Path) -> None:
    with pytest.raises(GradbandError, match=r"pip install 'gradband\[parquet\]'"):
        store.export_parquet(tmp_path / "pq")


def test_export_parquet(store: ResultStore, tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    store.write_job(SPEC, 1.0, rows_for(SPEC))
    store.export_parquet(tmp_path / "pq")
    table = pq.read_table(tmp_path / "pq" / "examples.parquet")
    assert table.column_names == [n for n, _ in SCHEMA["examples"]]
    assert table.to_pylist() == store.table_rows("examples")
    assert pq.read_table(tmp_path / "pq" / "attacks.parquet").num_rows == 0


def round_rows(spec: JobSpec) -> list[dict[str, Any]]:
    """Iterated-GB rows (ours): map m0 two rounds (retrained, then immune and kept), m1 one."""
    base = {"preset": spec.preset, "method": "gb-iterated", "n_train": 3, "n_test": 4, "well_trained": True}
    return [
        {**base, "map_uid": "m0", "round": 1, "retrained": True, "trained_id": "row_02", "n_train_success": 1,
         "immune_fair": 0.5, "immune_paper": 0.4, "retention": True, "second_round": None, "updates": 30,
         "seconds_per_map": 0.2},
        {**base, "map_uid": "m0", "round": 2, "retrained": True, "trained_id": "column_03", "n_train_success": 0,
         "immune_fair": 0.75, "immune_paper": 0.8, "retention": False, "second_round": 1.0, "updates": 12,
         "seconds_per_map": 0.1},
        {**base, "map_uid": "m1", "round": 1, "retrained": True, "trained_id": "row_01", "n_train_success": 0,
         "immune_fair": 1.0, "immune_paper": 1.0, "retention": True, "second_round": None, "updates": 5,
         "seconds_per_map": 0.2},
    ]  # fmt: skip


def test_defence_rounds_round_trip_and_old_stores(tmp_path: Path) -> None:
    from gradband.report.queries import connect, round_table

    run = tmp_path / "run"
    run.mkdir()
    db = run / "results.sqlite"
    with ResultStore(db) as s:
        counts = s.write_job(SPEC, 1.0, {**rows_for(SPEC), "defence_rounds": round_rows(SPEC)})
        assert counts["defence_rounds"] == 3
        back = s.table_rows("defence_rounds")
        assert [(r["map_uid"], r["round"], r["retrained"], r["trained_id"]) for r in back] == [
            ("m0", 1, 1, "row_02"), ("m0", 2, 1, "column_03"), ("m1", 1, 1, "row_01")
        ]  # fmt: skip
        assert back[1]["immune_fair"] == 0.75 and back[1]["retention"] == 0 and back[0]["second_round"] is None
    con = connect(run)
    try:
        rows = round_table(con)
    finally:
        con.close()
    assert [(r["round"], r["maps"], r["train_still_succeeding"]) for r in rows] == [(1, 2, 1), (2, 1, 0)]
    assert rows[0]["immune_fair"] == pytest.approx(0.75) and rows[1]["retention"] == 0.0
    # A store made before the table existed: the report has no rounds, and opening it adds the table.
    raw = sqlite3.connect(db)
    raw.execute("DROP TABLE defence_rounds")
    raw.commit()
    raw.close()
    con = connect(run)
    try:
        assert round_table(con) == []
    finally:
        con.close()
    with ResultStore(db) as s:
        assert s.table_rows("defence_rounds") == [] and s.done_jobs() == {SPEC.job_id}
