"""A store is input too (issue 29): hostile run directories and exports through ``gradband report``
(a run directory, or sources merged into ``--out``) and ``gradband export``. Each refusal is one
``gradband: error:`` line naming the file, exit status 2, no traceback, nothing written.

1. Layout and time: a table replaced by a view that never ends (a recursive CTE), a trigger, a
   virtual / WITHOUT ROWID table, a generated column, a changed declared type, a missing table or
   column; every query is bounded by ``store.QUERY_TIMEOUT`` (made small here, so that a
   regression fails with another message instead of hanging).
2. Streamed limits on an exported table: a gzip'd ``jobs.csv.gz`` of 3 MB that decompresses to
   ONE 3 GiB line (under an address-space limit), a line or a quoted multi-line record over the
   per-line cap, a decompression bomb over the total cap (the caps made small here).
3. Values: every value read back from a store or an export has its column's type and valid
   values (``path_ratio = 'NaN'`` as text gave exit 0 and a mean path ratio of 0.875).
"""

from __future__ import annotations

import gzip
import math
import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest

from cli_helpers import CapSys, assert_one_line_error, run
from gradband.experiments import merge as merge_module
from gradband.experiments import store as store_module
from gradband.experiments.store import (
    QUERY_TIMEOUT,
    SCHEMA,
    VALUE_RULES,
    StoreError,
    check_store,
    connect_bounded,
)
from gradband.experiments.sweep import run_sweep
from gradband.experiments.sweep_config import Execution, SweepConfig
from limited_run import run_limited, subprocess_env

#: A tiny sweep of the fake job function (tests/fake_jobs.py): 2 jobs of 2 maps, every result table
#: of a default sweep filled in seconds.
TINY = SweepConfig(
    sizes=(10,), maps_per_size=4, maps_per_job=2, presets=("blind",), defences=("gb",), execution=Execution(workers=1)
)
#: Every refusal takes well under a second; a hang would take forever.
SECONDS = 5.0
#: The query bound of these tests: a regression of a layout check is then refused by the bound (a
#: different message, so the test fails) instead of hanging the suite.
BOUND = 2.0

ENDLESS = "WITH RECURSIVE c(x) AS (SELECT 1 UNION ALL SELECT x + 1 FROM c)"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hostile-store") / "run"
    run_sweep(TINY, out, job_fn="fake_jobs:fake_job", progress=False)
    return out


@pytest.fixture(autouse=True)
def _bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(store_module, "QUERY_TIMEOUT", BOUND)


def tampered(run_dir: Path, dest: Path, script: str) -> Path:
    """A copy of ``run_dir``'s store in the new run directory ``dest``, with ``script`` run on it."""
    dest.mkdir()
    src = sqlite3.connect(run_dir / "results.sqlite")
    dst = sqlite3.connect(dest / "results.sqlite")
    try:
        src.backup(dst)
        dst.executescript(script)
        dst.commit()
    finally:
        src.close()
        dst.close()
    return dest


def endless_view(table: str) -> str:
    """``table`` dropped and replaced by a view of its columns over a recursive CTE that never ends."""
    values = {"INTEGER": "x", "REAL": "0.5", "TEXT": "'j' || x"}
    cols = ", ".join(f"{values[t]} AS {n}" for n, t in SCHEMA[table])
    return f"DROP TABLE {table}; CREATE VIEW {table} AS {ENDLESS} SELECT {cols} FROM c;"


def timed(capsys: CapSys, *argv: str | Path) -> tuple[int, str, str]:
    start = time.perf_counter()
    result = run(capsys, *argv)
    assert time.perf_counter() - start < SECONDS, argv
    return result


def commands(source: Path, tmp_path: Path) -> dict[str, tuple[list[str | Path], Path]]:
    """Each command that reads the run directory ``source``, with what it must not leave behind."""
    return {
        "report": (["report", source], source / "report.md"),
        "merge": (["report", source, "--out", tmp_path / "merged"], tmp_path / "merged"),
        "export": (["export", source, "--out", tmp_path / "exported"], tmp_path / "exported"),
    }


def test_the_untampered_run_reports_and_merges(run_dir: Path, tmp_path: Path, capsys: CapSys) -> None:
    """The baseline: the checks refuse nothing of a store the sweep wrote, nor of its export (the
    merge reads both, then the report reads the merged store)."""
    code, _, err = run(capsys, "export", run_dir, "--format", "csv.gz", "--out", tmp_path / "exp")
    assert code == 0, err
    code, _, err = run(capsys, "report", run_dir, tmp_path / "exp", "--out", tmp_path / "merged")
    assert code == 0, err
    assert (tmp_path / "merged" / "report.md").is_file()


# ---------------------------------------------------------------------------------------------
# 1. Tables that are not the store's plain tables; every query bounded in time
# ---------------------------------------------------------------------------------------------
LAYOUT_CASES: dict[str, tuple[str, str, bool | str]] = {
    # name: (script, the refusal, whether the writer (gradband export: ResultStore) refuses it too,
    # or its own refusal)
    "jobs an endless view": (endless_view("jobs"), "jobs is a view, not a table", True),
    "agents an endless view": (endless_view("agents"), "agents is a view, not a table", True),
    "examples an endless view": (endless_view("examples"), "examples is a view, not a table", True),
    "runs an endless view": (endless_view("runs"), "runs is a view, not a table", True),
    "a view named in capitals": (
        endless_view("timings").replace("VIEW timings", "VIEW TIMINGS"),
        "timings is a view, not a table",
        True,
    ),
    "an endless trigger": (
        f"CREATE TRIGGER slow AFTER INSERT ON agents BEGIN SELECT count(*) FROM ({ENDLESS} SELECT x FROM c); END;",
        "holds the trigger 'slow' on 'agents': a results database has no triggers",
        True,
    ),
    "an index in a table's name": (
        "DROP TABLE timings; CREATE INDEX timings ON jobs (status);",
        "timings is an index, not a table",
        True,
    ),
    "a virtual table": (
        "DROP TABLE timings; CREATE VIRTUAL TABLE timings USING fts5(job_id, stage, seconds, n_maps);",
        "timings is a virtual table, not a plain table",
        True,
    ),
    "a WITHOUT ROWID table": (
        "DROP TABLE timings; CREATE TABLE timings (job_id TEXT, stage TEXT, seconds REAL, n_maps INTEGER, "
        "PRIMARY KEY (job_id, stage)) WITHOUT ROWID;",
        "timings is a WITHOUT ROWID table, not a plain table",
        True,
    ),
    "a generated column": (
        "ALTER TABLE agents RENAME COLUMN path_ratio TO kept; "
        "ALTER TABLE agents ADD COLUMN path_ratio REAL GENERATED ALWAYS AS (kept * 0.5) VIRTUAL;",
        "table agents column path_ratio is a generated column, not a stored one",
        True,
    ),
    "a column of another type": (
        "ALTER TABLE agents RENAME COLUMN path_ratio TO kept; ALTER TABLE agents ADD COLUMN path_ratio TEXT;",
        "table agents column path_ratio is declared 'TEXT', not REAL",
        True,
    ),
    "a missing table": ("DROP TABLE agents;", "no table agents (not a gradband results database)", False),
    "a missing column": (  # the writer adds the column: its rows have no value
        "ALTER TABLE agents DROP COLUMN shortest;",
        "table agents has no column shortest",
        "table agents, column shortest, row 1 (job 'n10-blind-d0.1-s0-c000'): NULL (empty), expected an integer >= 0",
    ),
}


@pytest.mark.parametrize("command", ["report", "merge", "export"])
@pytest.mark.parametrize("case", list(LAYOUT_CASES))
def test_a_store_that_is_not_plain_tables_is_refused(
    run_dir: Path, tmp_path: Path, capsys: CapSys, case: str, command: str
) -> None:
    script, problem, writer = LAYOUT_CASES[case]
    bad = tampered(run_dir, tmp_path / "run", script)
    db = bad / "results.sqlite"
    argv, not_written = commands(bad, tmp_path)[command]
    code, out, err = timed(capsys, *argv)
    if command == "export" and writer is False:  # the writer adds the table an older store lacks
        assert code == 0, err
        return
    if command == "export" and isinstance(writer, str):
        problem = writer
    assert_one_line_error(code, err, f"{db}: {problem}")
    assert out == "" and not not_written.exists()
    assert not (bad / "report").exists()


def test_a_resumed_sweep_refuses_an_endless_trigger(run_dir: Path, tmp_path: Path, capsys: CapSys) -> None:
    """The sweep's own store (the writer) is checked on open: a trigger would run on its next write."""
    bad = tampered(run_dir, tmp_path / "run", LAYOUT_CASES["an endless trigger"][0])
    with pytest.raises(StoreError, match="holds the trigger 'slow'"):
        run_sweep(TINY, bad, job_fn="fake_jobs:fake_job", progress=False, resume=True)


def test_every_query_is_bounded_in_time(run_dir: Path, tmp_path: Path, capsys: CapSys, monkeypatch: Any) -> None:
    """A query past the bound is stopped with one line naming the database (here a big, valid table
    read under a bound of 50 ms); the default bound is generous."""
    assert QUERY_TIMEOUT >= 60
    rows = f"{ENDLESS} SELECT x FROM c LIMIT 300000"
    big = tampered(
        run_dir,
        tmp_path / "run",
        "INSERT INTO examples (job_id, map_uid, preset, source, example_id, kind, idx, n_cells, category, success) "
        f"SELECT (SELECT job_id FROM jobs LIMIT 1), 'm' || x, 'blind', 'random', 'r' || x, 'row', 1, 2, 'empty', 0 "
        f"FROM ({rows});",
    )
    monkeypatch.setattr(store_module, "QUERY_TIMEOUT", 0.05)
    code, _, err = timed(capsys, "report", big)
    assert_one_line_error(code, err, f"{big / 'results.sqlite'}: a query exceeded 0.05 seconds and was stopped")
    assert not (big / "report.md").exists()


@pytest.mark.parametrize("how", ["iterated", "fetchall", "sorted"])
def test_the_bound_stops_a_query_while_its_rows_are_read(tmp_path: Path, monkeypatch: Any, how: str) -> None:
    """The bound holds while the rows are fetched (an endless stream), not only while the statement starts."""
    monkeypatch.setattr(store_module, "QUERY_TIMEOUT", 0.2)
    db = tmp_path / "x.sqlite"
    con = connect_bounded(db)
    try:
        start = time.perf_counter()
        with pytest.raises(StoreError, match=f"^{db}: a query exceeded 0.2 seconds"):
            if how == "iterated":
                for _ in con.execute(f"{ENDLESS} SELECT x FROM c"):
                    pass
            elif how == "fetchall":
                con.execute(f"{ENDLESS} SELECT x FROM c").fetchall()
            else:
                con.execute(f"{ENDLESS} SELECT x FROM c ORDER BY x").fetchone()
        assert time.perf_counter() - start < SECONDS
        assert con.execute("SELECT 1").fetchone() == (1,)  # the next statement has its own bound
    finally:
        con.close()


# ---------------------------------------------------------------------------------------------
# 2. Exported tables: a line, a record and the whole file are capped while they are read
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def exported(run_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from gradband.cli.main import main

    root = tmp_path_factory.mktemp("exports")
    for fmt in ("csv", "csv.gz"):
        assert main(["export", str(run_dir), "--format", fmt, "--out", str(root / fmt)]) == 0
    return {"csv": root / "csv", "csv.gz": root / "csv.gz"}


def copy_export(exported: dict[str, Path], fmt: str, dest: Path) -> Path:
    dest.mkdir()
    for p in exported[fmt].iterdir():
        (dest / p.name).write_bytes(p.read_bytes())
    return dest


def write_table(path: Path, text: bytes) -> None:
    path.write_bytes(gzip.compress(text, mtime=0) if path.name.endswith(".gz") else text)


def test_one_3_gib_line_is_refused_without_reading_it(exported: dict[str, Path], tmp_path: Path) -> None:
    """jobs.csv.gz of 3 MB that decompresses to ONE line of 3 GiB (no newline at all): refused
    once the per-line cap is read, under an address-space limit of 1 GiB (it read the whole line:
    3.2 GB)."""
    exp = copy_export(exported, "csv.gz", tmp_path / "exp")
    member = gzip.compress(b"a" * (64 << 20), compresslevel=9, mtime=0)
    (exp / "jobs.csv.gz").write_bytes(member * 48)  # gzip members concatenated: 3 GiB decompressed
    assert (exp / "jobs.csv.gz").stat().st_size < 4 << 20
    out = tmp_path / "merged"
    results = run_limited({"line": ["report", str(exp), "--out", str(out)]}, 1 << 30, subprocess_env(), relative=True)
    r = results["line"]
    limit = merge_module.TABLE_LINE_LIMIT
    assert_one_line_error(r["code"], r["err"], f"{exp / 'jobs.csv.gz'}: line 1: longer than {limit:,} bytes")
    assert r["out"] == "" and not out.exists()


#: Over the per-line cap (4,096 bytes here): table -> (its text, the problem named).
LONG_CASES: dict[str, tuple[bytes, str]] = {
    "a line": (b",".join(n.encode() for n, _ in SCHEMA["maps"]) + b"\n" + b"x" * 5000 + b"\n", "line 2: longer than"),
    # a quoted cell of short lines: the cap is on the CSV record, so no cell grows line by line
    "a quoted record": (b'key,value\nconfig,"' + b"a = 1\n" * 2000 + b'"\n', "a CSV record longer than"),
}


@pytest.mark.parametrize("fmt", ["csv", "csv.gz"])
@pytest.mark.parametrize("case", list(LONG_CASES))
def test_a_line_or_record_over_the_cap_is_refused(
    exported: dict[str, Path], tmp_path: Path, capsys: CapSys, fmt: str, case: str, monkeypatch: Any
) -> None:
    monkeypatch.setattr(merge_module, "TABLE_LINE_LIMIT", 4096)
    exp = copy_export(exported, fmt, tmp_path / "exp")
    text, problem = LONG_CASES[case]
    path = exp / f"{'maps' if case == 'a line' else 'runs'}.{fmt}"
    write_table(path, text)
    code, _, err = timed(capsys, "report", exp, "--out", tmp_path / "merged")
    assert_one_line_error(code, err, f"{path}: {problem} 4,096 bytes")
    assert not (tmp_path / "merged").exists()


@pytest.mark.parametrize("fmt", ["csv", "csv.gz"])
def test_a_decompression_bomb_is_refused_at_the_total_cap(
    exported: dict[str, Path], tmp_path: Path, capsys: CapSys, fmt: str, monkeypatch: Any
) -> None:
    """Valid short lines, but more of them (decompressed) than the total cap."""
    monkeypatch.setattr(merge_module, "TABLE_FILE_LIMIT", 1 << 16)
    exp = copy_export(exported, fmt, tmp_path / "exp")
    path = exp / f"timings.{fmt}"
    lines = ((gzip.decompress if fmt == "csv.gz" else bytes)(path.read_bytes())).splitlines(keepends=True)
    write_table(path, lines[0] + lines[1] * (2 * (1 << 16) // len(lines[1])))
    code, _, err = timed(capsys, "report", exp, "--out", tmp_path / "merged")
    decompressed = " decompressed" if fmt == "csv.gz" else ""
    assert_one_line_error(code, err, f"{path}: more than 65,536 bytes{decompressed}, the limit for an exported table")
    assert not (tmp_path / "merged").exists()


# ---------------------------------------------------------------------------------------------
# 3. Every value read back has its column's type and valid values
# ---------------------------------------------------------------------------------------------
#: ``UPDATE <table> SET <column> = <value>`` (of the table's last row) -> the problem named.
VALUE_CASES: dict[str, str] = {
    "agents SET path_ratio = 'NaN'": "'NaN', expected a finite real >= 1",  # the case
    "agents SET path_ratio = 0.875": "0.875, expected a finite real >= 1",  # shorter than the shortest path
    "jobs SET seconds = 1e999": "inf, expected a finite real >= 0, or NULL",
    "attacks SET precision = 1.5": "1.5, expected a finite real in 0 - 1",
    "maps SET obstacle_share = -0.1": "-0.1, expected a finite real in 0 - 1",
    "attacks SET n_valid = -3": "-3, expected an integer >= 0",
    "maps SET shortest = 17.5": "17.5, expected an integer >= 0",
    "jobs SET size = 'ten'": "'ten', expected an integer >= 0",
    "agents SET well_trained = 7": "7, expected 0 or 1 (a boolean)",
    "defences SET retention = 0.5": "0.5, expected 0 or 1 (a boolean)",  # a REAL boolean
    "examples SET category = X'00ff'": "b'\\x00\\xff', expected text",
    "attacks SET n_valid = NULL": "NULL (empty), expected an integer >= 0",
    "timings SET job_id = NULL": "NULL (empty), expected text",
    # a preset names figure files: no path in it (report/summary-<preset>-d<density>.png)
    "agents SET preset = '../../../../tmp/x'": "'../../../../tmp/x', expected text matches [A-Za-z0-9._-]{1,200}",
    "jobs SET status = 'maybe'": "'maybe', expected text matches done|failed",
}


@pytest.mark.parametrize("command", ["report", "merge", "export"])
@pytest.mark.parametrize("case", list(VALUE_CASES))
def test_a_tampered_value_in_a_store_is_refused(
    run_dir: Path, tmp_path: Path, capsys: CapSys, case: str, command: str
) -> None:
    problem = VALUE_CASES[case]
    table, _, column, *_ = case.split()
    bad = tampered(run_dir, tmp_path / "run", f"UPDATE {case} WHERE rowid = (SELECT MAX(rowid) FROM {table});")
    argv, not_written = commands(bad, tmp_path)[command]
    code, out, err = timed(capsys, *argv)
    assert_one_line_error(code, err, f"{bad / 'results.sqlite'}: table {table}, column {column}, row ", problem)
    if column != "job_id":
        assert "(job 'n10-blind-d0.1-s0-c00" in err
    assert out == "" and not not_written.exists()


CELL_CASES: dict[str, tuple[str, str, str, str]] = {
    # name: (table, column, the cell, the problem)
    "nan": ("agents", "path_ratio", "nan", "nan, expected a finite real >= 1, or NULL"),
    "inf": ("defences", "seconds_per_map", "inf", "inf, expected a finite real >= 0, or NULL"),
    "a share above 1": ("defences", "immune_fair", "1.25", "1.25, expected a finite real in 0 - 1, or NULL"),
    "a negative count": ("attacks", "n_success", "-1", "-1, expected an integer >= 0"),
    "beyond 64 bits": ("maps", "seed", "99999999999999999999", "99999999999999999999, expected an integer >= 0"),
    "empty where never": ("agents", "shortest", "", "NULL (empty), expected an integer >= 0"),
    "not a number": ("timings", "seconds", "soon", "not a real: 'soon'"),
}


@pytest.mark.parametrize("case", list(CELL_CASES))
def test_a_tampered_cell_in_an_export_is_refused(
    exported: dict[str, Path], tmp_path: Path, capsys: CapSys, case: str
) -> None:
    table, column, cell, problem = CELL_CASES[case]
    exp = copy_export(exported, "csv", tmp_path / "exp")
    path = exp / f"{table}.csv"
    lines = path.read_text(encoding="utf-8").splitlines()
    i = lines[0].split(",").index(column)
    cells = lines[-1].split(",")
    cells[i] = cell
    lines[-1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    code, _, err = timed(capsys, "report", exp, "--out", tmp_path / "merged")
    assert_one_line_error(code, err, f"{path}: line {len(lines)}: column {column}: {problem}")
    assert not (tmp_path / "merged").exists()


#: Values of every SQLite type and beyond each column's valid values.
PROBES: list[Any] = [
    *(None, 0, 1, -1, 2, 0.5, 1.5, -0.25, 1e300, math.inf, -math.inf, 2**62),
    *("x", "NaN", "", "done", "a/b", b"\x00"),
]


def test_the_sql_and_python_checks_agree_on_every_column() -> None:
    """One rule, two checks (SQL on a store, Python on an export's cells): for every column of every
    table and a value of every kind, they refuse the same values."""
    con = connect_bounded(Path(":memory:"))  # the store's own connection: its pattern function too
    try:
        for table, rules in VALUE_RULES.items():
            for name, rule in rules.items():
                con.execute(f'CREATE TABLE t ("{name}" {rule.sql_type})')
                con.executemany("INSERT INTO t VALUES (?)", [(v,) for v in PROBES])
                for stored, bad in con.execute(f'SELECT "{name}", {rule.sql_bad()} FROM t'):
                    assert bool(bad) == (rule.problem(stored) is not None), (table, name, stored)
                con.execute("DROP TABLE t")
    finally:
        con.close()


def test_checking_a_store_of_100k_rows_is_cheap(run_dir: Path, tmp_path: Path) -> None:
    """The values are checked in one SQL scan per table: 100,000 agents and 100,000 examples in well
    under a second on the project's machine (2 shared cores); bounded here at 3 s."""
    rows = f"{ENDLESS} SELECT x FROM c LIMIT 100000"
    job = "(SELECT job_id FROM jobs LIMIT 1)"
    big = tampered(
        run_dir,
        tmp_path / "run",
        "INSERT INTO agents (job_id, map_uid, preset, well_trained, path_length, shortest, path_ratio, updates, "
        f"train_seconds) SELECT {job}, 'm' || x, 'blind', 1, 20, 18, 20.0 / 18, 100, 0.5 FROM ({rows});"
        "INSERT INTO examples (job_id, map_uid, preset, source, example_id, kind, idx, n_cells, category, success, "
        f"f_attack, dist_start, dist_goal) SELECT {job}, 'm' || x, 'blind', 'cdg', 'c' || x, 'row', 1, 3, 'valid', 1, "
        f"0.75, 2.0, 5.0 FROM ({rows});",
    )
    con = connect_bounded(big / "results.sqlite")
    try:
        start = time.perf_counter()
        check_store(con, big / "results.sqlite")
        assert time.perf_counter() - start < 3.0
        con.execute("UPDATE examples SET dist_goal = -1 WHERE rowid = (SELECT MAX(rowid) FROM examples)")
        with pytest.raises(StoreError, match="table examples, column dist_goal"):
            check_store(con, big / "results.sqlite")
    finally:
        con.close()
