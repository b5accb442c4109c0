"""Tests of gradband.experiments.merge and ``gradband report SOURCE ... --out DIR`` (ours): two real
(tiny) sweeps of different sizes merged into one report, reports from exported tables (CSV, gzip'd,
compact) equal to the report from the store, and every refusal as one line with exit status 2."""

from __future__ import annotations

import dataclasses
import gzip
import json
import shutil
import sqlite3
from pathlib import Path

import pytest

from gradband.agents.config import TrainConfig
from gradband.attack.config import BaselineConfig, CertifyConfig
from gradband.cli.main import main
from gradband.defence.config import DefenceConfig
from gradband.experiments.columns import COMPACT_DROP, COMPACT_ONLY_SOURCE
from gradband.experiments.merge import MergeError, merge_sources
from gradband.experiments.store import SCHEMA
from gradband.experiments.sweep import run_sweep
from gradband.experiments.sweep_config import Execution, SweepConfig
from gradband.report.queries import clock_table, connect

CapSys = pytest.CaptureFixture[str]

#: One size, 2 maps in one job, one preset; every table of the store gets rows (CDG-path,
#: certification, iterated GB and the judgements are ours).
PIECE = SweepConfig(
    sizes=(6,),
    attacks=("cdg", "cdg-path", "certify"),
    certify=CertifyConfig(max_length=2),
    maps_per_size=2,
    maps_per_job=2,
    presets=("blind",),
    defences=("gb", "gb-iterated"),
    train=TrainConfig(max_seconds=4.0, max_updates=600),
    defence=DefenceConfig(max_seconds=1.0, max_updates=40, iterated_rounds=2),
    baseline=BaselineConfig(exhaustive_sample=10),
    execution=Execution(workers=1, max_retries=0),
)


@pytest.fixture(scope="module")
def pieces(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two pieces of one run: size 6 and size 8, the same settings."""
    root = tmp_path_factory.mktemp("merge")
    run_sweep(PIECE, root / "a", progress=False)
    run_sweep(dataclasses.replace(PIECE, sizes=(8,)), root / "b", progress=False)
    return root / "a", root / "b"


def _export(run: Path, out: Path, *options: str, capsys: CapSys | None = None) -> Path:
    assert main(["export", str(run), "--out", str(out), *options]) == 0
    if capsys is not None:
        capsys.readouterr()
    return out


def _scalar(db: Path, sql: str) -> object:
    con = sqlite3.connect(db)
    try:
        return con.execute(sql).fetchone()[0]
    finally:
        con.close()


def _one_line_error(capsys: CapSys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert captured.out == "" and len(lines) == 1, captured.err
    assert lines[0].startswith("gradband: error: ")
    return lines[0]


def _body(report: Path) -> list[str]:
    """report.md without its title and its code-revision line (they name the run and its sources)."""
    lines = report.read_text().splitlines()
    assert lines[0].startswith("# gradband report: ") and lines[4].startswith("Code: ")
    return lines[1:4] + lines[5:]


def test_merge_two_runs_reports_both_sizes(pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys) -> None:
    a, b = pieces
    out = tmp_path / "merged"
    assert main(["report", str(a), str(b), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| 6 | blind |" in printed and "| 8 | blind |" in printed  # the headline of both sizes
    text = (out / "report.md").read_text()
    assert text.startswith("# gradband report: `merged`\n")
    assert "Jobs: 2 done, 0 failed." in text
    # the sources are read, not written: no report, no -wal / -shm files appear in them
    assert sorted(p.name for p in a.iterdir()) == ["config.toml", "results.sqlite", "sweep.log"]
    revision = text.splitlines()[4]
    for src in (a, b):
        made_by = _scalar(src / "results.sqlite", "SELECT value FROM runs WHERE key='revision'")
        assert f"`{src}` (run directory, 1 jobs; made by `{made_by}`)" in revision
    assert "2 merged source(s)" in revision
    for table in ("maps", "agents", "examples", "defence_rounds", "certification", "defence_judgements"):
        merged = _scalar(out / "results.sqlite", f"SELECT COUNT(*) FROM {table}")
        parts = [_scalar(src / "results.sqlite", f"SELECT COUNT(*) FROM {table}") for src in (a, b)]
        assert merged == sum(parts) and min(parts) > 0, table  # type: ignore[operator,type-var]
    # a second merge into the same --out is refused without --force (as every command's --out) ...
    assert main(["report", str(b), str(a), "--out", str(out)]) == 2
    assert "not empty; give --force" in _one_line_error(capsys)
    # ... and with it replaces the first; nothing is left beside it
    assert main(["report", str(b), str(a), "--out", str(out), "--force"]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["merged"]
    assert sorted(p.name for p in out.iterdir()) == ["report", "report.md", "results.sqlite"]


def test_a_merged_store_merged_again_names_its_sources_revisions(
    pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys
) -> None:
    a, b = pieces
    assert main(["report", str(a), str(b), "--out", str(tmp_path / "first")]) == 0
    assert main(["report", str(tmp_path / "first"), "--out", str(tmp_path / "again")]) == 0
    capsys.readouterr()
    made_by = {str(_scalar(src / "results.sqlite", "SELECT value FROM runs WHERE key='revision'")) for src in (a, b)}
    assert len(made_by) == 1  # both pieces were made by this code
    revision = (tmp_path / "again" / "report.md").read_text().splitlines()[4]
    assert f"`{tmp_path / 'first'}` (run directory, 2 jobs; made by `{made_by.pop()}`)" in revision


@pytest.mark.parametrize("options", [("--format", "csv"), ("--format", "csv.gz", "--compact")])
def test_report_from_export_equals_report_from_store(
    pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys, options: tuple[str, ...]
) -> None:
    a, _ = pieces
    store_run = tmp_path / "store"
    shutil.copytree(a, store_run)
    assert main(["report", str(store_run)]) == 0
    exported = _export(a, tmp_path / "tables", *options, capsys=capsys)
    suffix = ".csv.gz" if "csv.gz" in options else ".csv"
    assert sorted(p.name for p in exported.iterdir()) == sorted(t + suffix for t in SCHEMA)
    assert main(["report", str(exported), "--out", str(tmp_path / "from-export")]) == 0
    capsys.readouterr()
    assert _body(tmp_path / "from-export" / "report.md") == _body(store_run / "report.md")
    ours = sorted(p.name for p in (store_run / "report").iterdir())
    assert ours == sorted(p.name for p in (tmp_path / "from-export" / "report").iterdir())
    for name in ours:
        if name.endswith(".csv"):
            assert (tmp_path / "from-export" / "report" / name).read_bytes() == (
                store_run / "report" / name
            ).read_bytes()
    revision = (tmp_path / "from-export" / "report.md").read_text().splitlines()[4]
    assert f"`{exported}` (exported tables" in revision
    assert ("compact" in revision) == ("--compact" in options)


def test_compact_export_leaves_out_what_it_says(pieces: tuple[Path, Path], tmp_path: Path) -> None:
    a, _ = pieces
    exported = _export(a, tmp_path / "tables", "--format", "csv.gz", "--compact")
    lines = gzip.decompress((exported / "examples.csv.gz").read_bytes()).decode().splitlines()
    header = lines[0].split(",")
    assert not set(COMPACT_DROP["examples"]) & set(header)
    source, kept = COMPACT_ONLY_SOURCE["examples"]
    rows = [dict(zip(header, line.split(","))) for line in lines[1:]]
    assert {r["source"] for r in rows} > {source}
    assert all(r[c] == "" for r in rows if r["source"] != source for c in kept)
    assert any(r[kept[0]] != "" for r in rows if r["source"] == source)
    # the gzip'd bytes do not depend on when they were written
    again = _export(a, tmp_path / "again", "--format", "csv.gz", "--compact")
    assert (again / "examples.csv.gz").read_bytes() == (exported / "examples.csv.gz").read_bytes()


def test_identical_duplicate_jobs_are_copied_once(pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys) -> None:
    a, b = pieces
    exported = _export(a, tmp_path / "tables", capsys=capsys)
    compact = _export(b, tmp_path / "compact", "--format", "csv.gz", "--compact", capsys=capsys)
    out = tmp_path / "merged"
    # a compact export's job equals the store's on what the export keeps
    assert main(["report", str(compact), str(a), str(b), str(exported), "--out", str(out)]) == 0
    capsys.readouterr()
    text = (out / "report.md").read_text()
    assert "Jobs: 2 done, 0 failed." in text
    for dup in (b, exported):
        assert f"- Merge: 1 job(s) of `{dup}` are also in an earlier source with identical rows" in text
    assert (
        f"`{exported}` (exported tables, 0 jobs;" in text and f"`{compact}` (exported tables, compact, 1 jobs;" in text
    )


def _edit(path: Path, old: str, new: str, count: int = 1) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, count))


def test_conflicting_job_is_refused(pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys) -> None:
    a, _ = pieces
    exported = _export(a, tmp_path / "tables", capsys=capsys)
    lines = (exported / "agents.csv").read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[1].split(",")
    cells[header.index("updates")] = str(int(cells[header.index("updates")]) + 1)
    (exported / "agents.csv").write_text("\n".join([lines[0], ",".join(cells), *lines[2:]]) + "\n")
    out = tmp_path / "merged"
    assert main(["report", str(a), str(exported), "--out", str(out)]) == 2
    error = _one_line_error(capsys)
    assert f"{exported}: job " in error and "different rows in table agents" in error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tables"]  # nothing half-written


def test_different_settings_are_refused(pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys) -> None:
    a, b = pieces
    exported = _export(b, tmp_path / "tables", capsys=capsys)
    _edit(exported / "runs.csv", "[cdg]\ndegree = 3\n", "[cdg]\ndegree = 5\n")
    with pytest.raises(MergeError, match=r"\[cdg\] degree"):
        merge_sources([a, exported], tmp_path / "m.sqlite")
    assert main(["report", str(a), str(exported), "--out", str(tmp_path / "merged")]) == 2
    error = _one_line_error(capsys)
    assert error.startswith(f"gradband: error: {exported}: [cdg] degree = ")
    assert "must share their settings" in error
    assert not (tmp_path / "merged").exists()


@pytest.mark.parametrize(
    ("table", "line", "bad", "problem"),
    [
        ("examples", 3, lambda cells, h: cells.__setitem__(h.index("n_cells"), "three"), "line 3: column n_cells"),
        (
            "agents",
            2,
            lambda cells, h: cells.__setitem__(h.index("well_trained"), "yes"),
            "line 2: column well_trained",
        ),
        ("maps", 2, lambda cells, h: cells.append("extra"), "line 2: "),
    ],
)
def test_malformed_table_is_refused_naming_file_and_line(
    pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys, table: str, line: int, bad: object, problem: str
) -> None:
    a, _ = pieces
    exported = _export(a, tmp_path / "tables", capsys=capsys)
    path = exported / f"{table}.csv"
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[line - 1].split(",")
    bad(cells, header)  # type: ignore[operator]
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    assert main(["report", str(exported), "--out", str(tmp_path / "merged")]) == 2
    assert f"{path}: {problem}" in _one_line_error(capsys)
    assert not (tmp_path / "merged").exists()


def test_bad_gzip_and_unknown_column_are_refused(pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys) -> None:
    a, _ = pieces
    exported = _export(a, tmp_path / "tables", "--format", "csv.gz", capsys=capsys)
    (exported / "timings.csv.gz").write_bytes(b"\x1f\x8b not really gzip")
    assert main(["report", str(exported), "--out", str(tmp_path / "merged")]) == 2
    assert f"{exported / 'timings.csv.gz'}: cannot read" in _one_line_error(capsys)
    plain = _export(a, tmp_path / "plain", capsys=capsys)
    _edit(plain / "defences.csv", "immune_fair", "immune_unfair")
    assert main(["report", str(plain), "--out", str(tmp_path / "merged")]) == 2
    assert f"{plain / 'defences.csv'}: line 1: unknown column 'immune_unfair'" in _one_line_error(capsys)
    assert not (tmp_path / "merged").exists()


def test_old_export_without_newer_tables_and_columns(pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys) -> None:
    a, b = pieces
    old = _export(a, tmp_path / "old", capsys=capsys)
    for table in ("defence_judgements", "certification", "defence_rounds"):
        (old / f"{table}.csv").unlink()
    lines = (old / "agents.csv").read_text().splitlines()  # an export made before the critic columns
    keep = [i for i, n in enumerate(lines[0].split(",")) if n not in ("critic_error", "critic_converged")]
    (old / "agents.csv").write_text("\n".join(",".join(line.split(",")[i] for i in keep) for line in lines) + "\n")
    out = tmp_path / "merged"
    assert main(["report", str(old), str(b), "--out", str(out)]) == 0
    capsys.readouterr()
    con = sqlite3.connect(out / "results.sqlite")
    try:
        by_size = dict(
            con.execute(
                "SELECT j.size, COUNT(c.job_id) FROM jobs j LEFT JOIN certification c USING(job_id) GROUP BY j.size"
            ).fetchall()
        )
        assert by_size[6] == 0 and by_size[8] > 0  # the old piece's table stays empty for it
        assert con.execute("SELECT COUNT(*) FROM agents WHERE critic_error IS NOT NULL").fetchone()[0] == 2
        sources = json.loads(con.execute("SELECT value FROM runs WHERE key='merged_sources'").fetchone()[0])
        assert [s["kind"] for s in sources] == ["export", "run"]
    finally:
        con.close()


def test_report_cli_refusals(pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys) -> None:
    a, b = pieces
    exported = _export(a, tmp_path / "tables", capsys=capsys)
    assert main(["report", str(a), str(b)]) == 2
    assert "--out DIR is required" in _one_line_error(capsys)
    assert main(["report", str(exported)]) == 2
    assert "--out DIR is required" in _one_line_error(capsys)
    assert main(["report", str(tmp_path / "nothing"), "--out", str(tmp_path / "m")]) == 2
    assert "not a directory" in _one_line_error(capsys)
    assert main(["report", str(a), str(a), "--out", str(tmp_path / "m")]) == 2
    assert "given twice" in _one_line_error(capsys)
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    assert main(["report", str(a), "--out", str(busy)]) == 2
    assert "not empty; give --force" in _one_line_error(capsys)
    assert main(["report", str(a), "--out", str(busy), "--force"]) == 2
    assert "holds 'notes.txt', which gradband report does not write" in _one_line_error(capsys)
    assert (busy / "notes.txt").read_text() == "mine"
    assert main(["export", str(a), "--format", "parquet", "--compact", "--out", str(tmp_path / "pq")]) == 2
    assert "--compact" in _one_line_error(capsys)


def test_job_failed_in_one_piece_is_taken_where_it_is_done(
    pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys
) -> None:
    a, _ = pieces
    failed = _export(a, tmp_path / "failed", capsys=capsys)  # the same job, failed in that piece
    _edit(failed / "jobs.csv", ",done,", ",failed,")
    for table in SCHEMA:
        if table not in ("runs", "jobs"):
            path = failed / f"{table}.csv"
            path.write_text(path.read_text().splitlines()[0] + "\n")
    out = tmp_path / "merged"
    assert main(["report", str(failed), str(a), "--out", str(out)]) == 0
    capsys.readouterr()
    text = (out / "report.md").read_text()
    assert "Jobs: 1 done, 0 failed." in text
    assert f"failed in `{failed}` and is taken from `{a}`, where it is done." in text
    assert _scalar(out / "results.sqlite", "SELECT COUNT(*) FROM agents") == 2


def test_differing_clock_budgets_merge_and_are_kept_per_job(
    pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys
) -> None:
    """The wall-clock budgets may differ between sources (CLOCK_KEYS): the merge notes them and
    records each job's, and the report's clock table reads them per job."""
    a, b = pieces
    exported = _export(b, tmp_path / "tables", capsys=capsys)
    _edit(exported / "runs.csv", "max_seconds = 4.0", "max_seconds = inf")  # [train]: no budget
    _edit(exported / "runs.csv", "max_seconds = 1.0", "max_seconds = 30.0")  # [defence]
    out = tmp_path / "merged"
    out.mkdir()
    result = merge_sources([a, exported], out / "results.sqlite")
    note = " ".join(result.notes)
    assert "Wall-clock budgets per job differ between sources" in note
    assert f"`[train] max_seconds`: 4 s in `{a}`; none in `{exported}`" in note
    assert f"`[defence] max_seconds`: 1 s in `{a}`; 30 s in `{exported}`" in note
    job_a = _scalar(a / "results.sqlite", "SELECT job_id FROM jobs")
    job_b = _scalar(b / "results.sqlite", "SELECT job_id FROM jobs")
    recorded = _scalar(out / "results.sqlite", "SELECT value FROM runs WHERE key='clock_budgets'")
    assert json.loads(str(recorded)) == {job_a: [4.0, 1.0], job_b: [None, 30.0]}
    con = connect(out)
    try:
        rows = clock_table(con)
    finally:
        con.close()
    budgets = {(r["size"], r["stage"]): r["budget_seconds"] for r in rows}
    assert budgets[(6, "train")] == 4.0 and budgets[(8, "train")] is None
    assert budgets[(6, "defence_gb")] == 1.0 and budgets[(8, "defence_gb")] == 30.0
    assert all(r["jobs_at_budget"] == 0 for r in rows if r["budget_seconds"] is None)
    # merged again, the store keeps every job's budgets
    again = tmp_path / "again"
    again.mkdir()
    merge_sources([out], again / "results.sqlite")
    assert _scalar(again / "results.sqlite", "SELECT value FROM runs WHERE key='clock_budgets'") == recorded


def test_equal_clock_budgets_give_no_note(pieces: tuple[Path, Path], tmp_path: Path) -> None:
    result = merge_sources(list(pieces), tmp_path / "m.sqlite")
    assert not any("Wall-clock budgets" in n for n in result.notes)


# ---------------------------------------------------------------------------------------------
# The spatial data (ours: record_spatial = true): exported, merged, and an old store without it
# ---------------------------------------------------------------------------------------------
#: A tiny sweep that records the spatial data: PIECE's settings, CDG and the random baseline, no defence.
SPATIAL_PIECE = dataclasses.replace(
    PIECE,
    record_spatial=True,
    attacks=("cdg",),
    defences=(),
    baselines=("random",),
)


@pytest.fixture(scope="module")
def spatial_piece(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("merge-spatial") / "run"
    run_sweep(SPATIAL_PIECE, out, progress=False)
    return out


def altered_copy(run: Path, dest: Path, *statements: str) -> Path:
    """A copy of the run directory ``run`` at ``dest``, ``statements`` run on its store."""
    shutil.copytree(run, dest)
    con = sqlite3.connect(dest / "results.sqlite")
    try:
        with con:
            for sql in statements:
                con.execute(sql)
    finally:
        con.close()
    return dest


def _rows(db: Path, sql: str) -> list[tuple[object, ...]]:
    con = sqlite3.connect(db)
    try:
        return con.execute(sql).fetchall()
    finally:
        con.close()


SPATIAL_SQL = "SELECT * FROM spatial ORDER BY map_uid"
CELLS_SQL = "SELECT example_id, source, map_uid, cells, trajectory FROM examples ORDER BY map_uid, source, example_id"


@pytest.mark.parametrize("options", [("--format", "csv"), ("--format", "csv.gz", "--compact")])
def test_spatial_table_exports_and_merges(
    spatial_piece: Path, pieces: tuple[Path, Path], tmp_path: Path, capsys: CapSys, options: tuple[str, ...]
) -> None:
    exported = _export(spatial_piece, tmp_path / "tables", *options, capsys=capsys)
    suffix = ".csv.gz" if "csv.gz" in options else ".csv"
    assert (exported / f"spatial{suffix}").is_file()
    # merged with a piece that recorded nothing: the settings agree (record_spatial is the sweep's own key)
    out = tmp_path / "merged"
    assert main(["report", str(exported), str(pieces[1]), "--out", str(out)]) == 0
    capsys.readouterr()
    db = out / "results.sqlite"
    assert _rows(db, SPATIAL_SQL) == _rows(spatial_piece / "results.sqlite", SPATIAL_SQL)  # every value, exactly
    assert len(_rows(db, SPATIAL_SQL)) == 2
    store_cells = _rows(spatial_piece / "results.sqlite", CELLS_SQL)
    assert all(isinstance(r[3], str) for r in store_cells)
    if "--compact" in options:  # the report reads no cells: a compact export leaves them out
        assert _scalar(db, "SELECT COUNT(*) FROM examples WHERE cells IS NOT NULL") == 0
    else:
        keys = {r[0:3] for r in store_cells}
        assert [r for r in _rows(db, CELLS_SQL) if r[0:3] in keys] == store_cells
    # the other piece's examples are "not recorded"
    assert (
        _scalar(
            db, "SELECT COUNT(*) FROM examples e JOIN maps m USING(job_id) WHERE m.size = 8 AND e.cells IS NOT NULL"
        )
        == 0
    )


def test_store_without_spatial_data_still_reports(spatial_piece: Path, tmp_path: Path, capsys: CapSys) -> None:
    """A store made before the spatial data was recorded: no table spatial, no examples.cells / trajectory."""
    old = altered_copy(
        spatial_piece,
        tmp_path / "old",
        "DROP TABLE spatial",
        "ALTER TABLE examples DROP COLUMN trajectory",
        "ALTER TABLE examples DROP COLUMN cells",
    )
    assert main(["report", str(old)]) == 0
    capsys.readouterr()
    assert (old / "report.md").is_file()
    reader = connect(old)
    try:
        assert reader.execute("SELECT COUNT(*) FROM examples").fetchone()[0] > 0
    finally:
        reader.close()
    # merged with the same job as recorded: the rows agree on the columns both hold (one job, copied once)
    out = tmp_path / "merged"
    assert main(["report", str(old), str(spatial_piece), "--out", str(out)]) == 0
    capsys.readouterr()
    assert _scalar(out / "results.sqlite", "SELECT COUNT(*) FROM jobs") == 1
