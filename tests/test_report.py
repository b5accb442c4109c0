"""Tests of gradband.report and ``gradband report``: a real (tiny) sweep with the real job
function, end to end, then the report written from its database."""

from __future__ import annotations

import csv
import math
import os
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

import gradband
from gradband.agents.config import TrainConfig
from gradband.attack.config import BaselineConfig, CertifyConfig
from gradband.cli.main import main
from gradband.defence.config import DefenceConfig
from gradband.errors import GradbandError
from gradband.experiments.store import code_revision
from gradband.experiments.sweep import run_sweep, sweep_summary
from gradband.experiments.sweep_config import (
    Execution,
    SweepConfig,
    expand_jobs,
)
from gradband.report.markdown import headline_for, write_report
from gradband.report.paper import DEFENCE_IMMUNE_PRECISION, DEFENCE_NAMES, paper_precision
from gradband.stats import clustered_wilson_interval

CapSys = pytest.CaptureFixture[str]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

#: Two sizes (6 has no paper number, 10 has one), 3 maps each in one job per size, one preset;
#: CDG-path (ours) validated beside CDG, the clean agents certified (ours) against baffles of 1-2 cells.
TINY = SweepConfig(
    sizes=(6, 10),
    attacks=("cdg", "cdg-path", "certify"),
    certify=CertifyConfig(max_length=2),
    maps_per_size=3,
    maps_per_job=3,
    presets=("blind",),
    defences=("gb", "traditional", "gr", "gb-iterated"),
    train=TrainConfig(max_seconds=5.0, max_updates=800),
    defence=DefenceConfig(max_seconds=2.0, max_updates=60, iterated_rounds=2),
    baseline=BaselineConfig(exhaustive_sample=20),
    execution=Execution(workers=1, max_retries=0),
)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny sweep, run once for the module with the real job function."""
    out = tmp_path_factory.mktemp("report") / "run"
    run_sweep(TINY, out, progress=False)
    return out


@pytest.fixture(scope="module")
def report_path(run_dir: Path) -> Path:
    return write_report(run_dir)


def test_sweep_ran_every_job(run_dir: Path) -> None:
    summary = sweep_summary(run_dir)
    assert (summary.total, summary.done, summary.failed) == (len(expand_jobs(TINY)), 2, 0)
    con = sqlite3.connect(run_dir / "results.sqlite")
    try:
        assert con.execute("SELECT COUNT(*) FROM agents").fetchone()[0] == 6
        assert con.execute("SELECT COUNT(*) FROM attacks").fetchone()[0] == 6 * 4
        sources = {r[0] for r in con.execute("SELECT DISTINCT source FROM examples")}
        assert sources == {"cdg", "cdg-path", "random", "exhaustive"}
        # the random baffles keep CDG's lengths (the defences and baselines work off CDG, not CDG-path)
        for src in ("cdg", "random"):
            assert con.execute(f"SELECT COUNT(*) FROM examples WHERE source='{src}'").fetchone()[0] > 0
        assert con.execute("SELECT COUNT(DISTINCT method) FROM defences").fetchone()[0] == 4
    finally:
        con.close()


def test_report_markdown(run_dir: Path, report_path: Path) -> None:
    assert report_path == run_dir / "report.md"
    text = report_path.read_text()
    assert "## Headline: generation and immune precision beside the paper" in text
    header = next(line for line in text.splitlines() if line.startswith("| N | preset | density | well trained"))
    assert header.count("| paper |") == 2 and header.rstrip().endswith("| paper |")
    # the size-10 row carries the paper's generation and immune precision
    paper_gen, paper_imm = paper_precision(10)
    row10 = next(line for line in text.splitlines() if line.startswith("| 10 | blind | 0.1 |"))
    assert f"{100 * paper_gen:.2f}" in row10 and f"{100 * paper_imm:.2f}" in row10
    assert "| 94.44 |" in row10 and "| 98.64 |" in row10
    for section in (
        "## Clean training quality",
        "## CDG against random and exhaustive baffles",
        "## Defences (immune precision) beside the paper",
        "## Time per map",
        "## The paper's failure findings, quantified",
        "## Figures",
    ):
        assert section in text, section
    assert f"| {100 * DEFENCE_IMMUNE_PRECISION['gb']:.2f} |" in text
    # the time table lists sizes in numeric order (6 before 10), with the paper's times for N=10
    times = text.split("## Time per map", 1)[1].split("\n## ", 1)[0]
    time_rows = [line for line in times.splitlines() if line.startswith("| ") and not line.startswith("| N ")]
    assert [line.split("|")[1].strip() for line in time_rows] == ["6", "10"]
    assert "256.13" in time_rows[1] and "984.30" in time_rows[1]
    assert "Jobs: 2 done, 0 failed." in text
    # the code revision that wrote the report, and the one the sweep recorded in its runs table
    revision = code_revision()
    assert f"Code: this report was written by `{revision}`; the run was made by `{revision}`." in text
    assert "![report/summary-blind-d0.1.png](report/summary-blind-d0.1.png)" in text


def test_iterated_rounds_are_stored_and_reported(run_dir: Path, report_path: Path) -> None:
    con = sqlite3.connect(run_dir / "results.sqlite")
    con.row_factory = sqlite3.Row
    try:
        rounds = con.execute("SELECT * FROM defence_rounds ORDER BY job_id, map_uid, round").fetchall()
        defended = con.execute(
            "SELECT map_uid FROM defences WHERE method='gb-iterated' AND retention IS NOT NULL ORDER BY job_id, map_uid"
        ).fetchall()
        gb = {r["map_uid"]: r for r in con.execute("SELECT * FROM defences WHERE method='gb'")}
    finally:
        con.close()
    assert rounds and {r["method"] for r in rounds} == {"gb-iterated"}
    by_map: dict[str, list[sqlite3.Row]] = {}
    for r in rounds:
        by_map.setdefault(r["map_uid"], []).append(r)
    assert sorted(by_map) == sorted(r["map_uid"] for r in defended)  # every defended map, no other
    n_rounds = {len(rs) for rs in by_map.values()}
    assert len(n_rounds) == 1 and n_rounds <= {1, 2}  # same rounds for every map of a job here (one job per size)
    for uid, rs in by_map.items():
        assert [r["round"] for r in rs] == list(range(1, len(rs) + 1))
        assert rs[0]["immune_fair"] == gb[uid]["immune_fair"] and rs[0]["retention"] == gb[uid]["retention"]
        assert rs[0]["retrained"] == 1 and rs[0]["trained_id"]
    text = report_path.read_text()
    section = text.split("## Iterated gradient band (ours, not in the paper)", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and not line.startswith("| N ")]
    assert len(rows) == len({(r["job_id"], r["round"]) for r in rounds})  # one row per size and round here
    assert all(line.rstrip().endswith(f"| {100 * DEFENCE_IMMUNE_PRECISION['gb']:.2f} |") for line in rows)
    assert (run_dir / "report" / "rounds.csv").is_file()


def test_report_csv_and_png(run_dir: Path, report_path: Path) -> None:
    out = run_dir / "report"
    for name in ("training", "precision", "defences"):
        path = out / f"{name}.csv"
        assert path.is_file(), name
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert rows, name
    with (out / "precision.csv").open(newline="") as fh:
        prec = list(csv.DictReader(fh))
    assert {r["source"] for r in prec} <= {"cdg", "cdg-path", "random", "exhaustive"}
    assert "cdg-path" in {r["source"] for r in prec}
    assert {(r["size"], r["source"]) for r in prec if r["source"] == "cdg"} <= {("6", "cdg"), ("10", "cdg")}
    with (out / "training.csv").open(newline="") as fh:
        train = list(csv.DictReader(fh))
    assert sorted(int(r["size"]) for r in train) == [6, 10]
    assert all(int(r["maps"]) == 3 for r in train)
    pngs = sorted(out.glob("*.png"))
    assert [p.name for p in pngs] == ["budget-blind-d0.1.png", "distribution-blind-d0.1.png", "summary-blind-d0.1.png"]
    assert all(p.read_bytes()[:8] == PNG_MAGIC for p in pngs)
    assert not list(out.glob(".*.tmp")) and not list(run_dir.glob(".*.tmp"))


def test_report_attacks_of_ours_and_budget_curves(run_dir: Path, report_path: Path) -> None:
    """The per-attack precision table (CDG-path labelled ours) and the budget table agree with the store."""
    text = report_path.read_text()
    per_attack = text.split("## Generation precision per attack (CDG-path: ours, beyond the paper)", 1)[1]
    per_attack = per_attack.split("\n## ", 1)[0]
    header = next(line for line in per_attack.splitlines() if line.startswith("| N |"))
    assert "| CDG % | CDG-path (ours) % | random baffles % | exhaustive segments % | paper (CDG) |" in header
    assert "| 94.44 |" in next(line for line in per_attack.splitlines() if line.startswith("| 10 | blind"))
    budget = text.split("## Attack budget curves (ours, beyond the paper)", 1)[1].split("\n## ", 1)[0]
    assert "CDG-path (ours)" in budget
    assert "![report/budget-blind-d0.1.png](report/budget-blind-d0.1.png)" in text
    con = sqlite3.connect(run_dir / "results.sqlite")
    try:
        expect = dict(
            con.execute(
                """SELECT e.source || ':' || e.n_cells, COUNT(*) FROM examples e JOIN agents a
                   ON a.job_id=e.job_id AND a.map_uid=e.map_uid
                   WHERE e.category='valid' AND a.well_trained=1 GROUP BY e.source, e.n_cells"""
            ).fetchall()
        )
    finally:
        con.close()
    assert any(k.startswith("cdg-path:") for k in expect) and any(k.startswith("cdg:") for k in expect)
    with (run_dir / "report" / "budget.csv").open(newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["size"] == "all"]
    assert {f"{r['source']}:{r['n_cells']}": int(r["valid"]) for r in rows} == expect
    assert all(r["ours"] == ("true" if r["source"] == "cdg-path" else "false") for r in rows)
    # the interval is over maps: the clustered Wilson interval of the per-map counts
    con = sqlite3.connect(run_dir / "results.sqlite")
    try:
        per_map = con.execute(
            """SELECT SUM(e.success), COUNT(*) FROM examples e JOIN agents a
               ON a.job_id=e.job_id AND a.map_uid=e.map_uid
               WHERE e.category='valid' AND a.well_trained=1 AND e.source='cdg' AND e.success IS NOT NULL
                     AND e.n_cells=(SELECT MIN(n_cells) FROM examples WHERE source='cdg' AND category='valid')
               GROUP BY e.job_id, e.map_uid"""
        ).fetchall()
    finally:
        con.close()
    iv = clustered_wilson_interval([s for s, _ in per_map], [n for _, n in per_map])
    first = min((r for r in rows if r["source"] == "cdg"), key=lambda r: int(r["n_cells"]))
    assert int(first["maps"]) == len(per_map)
    for key, value in (("success_rate", iv.estimate), ("ci_low", iv.low), ("ci_high", iv.high)):
        assert (first[key] == "" and math.isnan(value)) or float(first[key]) == pytest.approx(value), key


def test_headline_one_row_per_group(run_dir: Path, report_path: Path) -> None:
    lines = headline_for(run_dir).splitlines()
    assert lines[0].startswith("| N | preset | density |") and "paper" in lines[0]
    assert lines[1].startswith("|---:|")
    body = lines[2:]
    keys = [tuple(cell.strip() for cell in line.strip("|").split("|")[:3]) for line in body]
    assert keys == [("6", "blind", "0.1"), ("10", "blind", "0.1")]
    for line in body:
        assert line.split("|")[4].strip().endswith("/3")  # well trained k / 3 maps
    assert headline_for(run_dir) in report_path.read_text()


def test_report_cli_on_run(run_dir: Path, capsys: CapSys) -> None:
    assert main(["report", str(run_dir)]) == 0
    out = capsys.readouterr().out
    assert headline_for(run_dir) in out
    assert out.rstrip().endswith(f"report: {run_dir / 'report.md'}")


def test_report_leaves_no_wal_or_shm_files(run_dir: Path, capsys: CapSys) -> None:
    db = run_dir / "results.sqlite"
    # What a read-only reader (the report before) left behind: the report's close removes it.
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    con.execute("SELECT COUNT(*) FROM jobs").fetchone()
    con.close()
    assert (run_dir / "results.sqlite-wal").exists() or (run_dir / "results.sqlite-shm").exists()
    before = db.read_bytes()
    assert main(["report", str(run_dir)]) == 0
    capsys.readouterr()
    assert sorted(p.name for p in run_dir.glob("results.sqlite*")) == ["results.sqlite"]
    assert db.read_bytes() == before  # the report wrote nothing into the database


def test_every_report_column_is_in_the_data_dictionary(run_dir: Path, report_path: Path) -> None:
    """Each table's rows have exactly the dictionary's columns, and each CSV its header."""
    from gradband.report.columns import REPORT_COLUMNS
    from gradband.report.queries import collect_tables, connect

    con = connect(run_dir)
    try:
        tables = collect_tables(con).csv_tables()
    finally:
        con.close()
    assert set(tables) == set(REPORT_COLUMNS)
    for name, rows in tables.items():
        names = [c.name for c in REPORT_COLUMNS[name]]
        assert all(list(r) == names for r in rows), name
        with (run_dir / "report" / f"{name}.csv").open(newline="") as fh:
            assert next(csv.reader(fh)) == names, name
    with (run_dir / "report" / "training.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert all("." not in r["maps"] and "." not in r["well_trained"] for r in rows)
    assert not any("nan" in v for r in rows for v in r.values())


def test_report_cli_without_database(tmp_path: Path, capsys: CapSys) -> None:
    assert main(["report", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("gradband: error:") and "results.sqlite" in lines[0]
    assert not (tmp_path / "report.md").exists()


def test_report_on_non_database(tmp_path: Path, capsys: CapSys) -> None:
    (tmp_path / "results.sqlite").write_bytes(b"not a database, just some bytes" * 64)
    with pytest.raises(GradbandError, match="not a gradband results database"):
        write_report(tmp_path)
    assert main(["report", str(tmp_path)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_the_sweep_records_its_code_revision(run_dir: Path) -> None:
    con = sqlite3.connect(run_dir / "results.sqlite")
    try:
        info = dict(con.execute("SELECT key, value FROM runs").fetchall())
    finally:
        con.close()
    assert info["revision"] == code_revision()
    assert "resumed_revision" not in info


def test_report_imports_neither_torch_nor_pyplot(run_dir: Path) -> None:
    """Every report module, and ``gradband report`` on a real run, in a fresh interpreter."""
    script = f"""
import sys
import gradband.report.defence_figures, gradband.report.figures, gradband.report.markdown
import gradband.report.paper, gradband.report.queries
from gradband.cli.main import main
assert main(["report", {str(run_dir)!r}]) == 0
print("torch" in sys.modules, "matplotlib.pyplot" in sys.modules, file=sys.stderr)
"""
    src = str(Path(gradband.__file__).resolve().parents[1])  # the gradband under test, first
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([src, os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300, check=False, env=env
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip().splitlines()[-1] == "False False"


def test_certification_and_judgements_are_stored(run_dir: Path) -> None:
    """One certification row per well-trained agent, and every defended map judged by every
    method on every attack set; the CDG judgement is the defences table's fair precision."""
    con = sqlite3.connect(run_dir / "results.sqlite")
    con.row_factory = sqlite3.Row
    try:
        cert = {r["map_uid"]: r for r in con.execute("SELECT * FROM certification")}
        trained = {r["map_uid"] for r in con.execute("SELECT map_uid FROM agents WHERE well_trained=1")}
        judged = con.execute("SELECT * FROM defence_judgements").fetchall()
        defended = {
            (r["map_uid"], r["method"]): r for r in con.execute("SELECT * FROM defences WHERE retention IS NOT NULL")
        }
        path_success = dict(
            con.execute(
                "SELECT map_uid, SUM(success) FROM examples WHERE source='cdg-path' AND category='valid' GROUP BY map_uid"
            ).fetchall()
        )
        stages = {r[0] for r in con.execute("SELECT DISTINCT stage FROM timings")}
    finally:
        con.close()
    assert trained and set(cert) == trained  # every clean run of a well-trained greedy agent is sound
    for r in cert.values():
        assert r["max_length"] == 2 and r["examples"] + r["blocking"] == r["baffles"] > 0
        assert 0 <= r["succeeded"] <= r["examples"] and r["certified"] == (r["succeeded"] == 0)
        assert r["immune_share"] == pytest.approx(1 - r["succeeded"] / r["examples"]) and r["seconds"] > 0
    by_key = {(r["map_uid"], r["method"], r["attack"]): r for r in judged}
    assert len(by_key) == len(judged) and {r["method"] for r in judged} == {"gb", "traditional", "gr", "gb-iterated"}
    assert {(u, m) for u, m, _ in by_key} == set(defended)  # every defended map, no other
    for (uid, method), d in defended.items():
        cdg = by_key[(uid, method, "cdg")]
        assert cdg["n_examples"] == d["n_test"] and cdg["immune"] == d["immune_fair"]
        path = by_key[(uid, method, "cdg-path")]
        assert (
            path["n_examples"] == path_success.get(uid, 0) >= path["n_immune"] >= 0
        )  # greedy: all attack the clean agent
        if uid in cert:
            c = by_key[(uid, method, "certify")]
            assert c["n_examples"] == cert[uid]["succeeded"] >= c["n_immune"]
            assert c["immune"] == (c["n_immune"] / c["n_examples"] if c["n_examples"] else None)
        else:
            assert (uid, method, "certify") not in by_key
    assert {"certify", "judge_gb", "judge_gb-iterated"} <= stages


def test_report_certification_and_judgement_tables(run_dir: Path, report_path: Path) -> None:
    text = report_path.read_text()
    cert = text.split("## Certification (ours, not in the paper)", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in cert.splitlines() if line.startswith("| ") and not line.startswith("| N ")]
    con = sqlite3.connect(run_dir / "results.sqlite")
    try:  # one row per size with a well-trained (so certified) agent
        sizes = con.execute(
            """SELECT DISTINCT m.size FROM maps m JOIN agents a USING(job_id, map_uid)
               WHERE a.well_trained=1 ORDER BY m.size"""
        ).fetchall()
    finally:
        con.close()
    assert sizes and [line.split("|")[1].strip() for line in rows] == [str(r[0]) for r in sizes]
    assert all(line.split("|")[4].strip() == "2" for line in rows)  # L
    judged = text.split("## Defences judged against the strongest attacks", 1)[1].split("\n## ", 1)[0]
    assert "CDG-path (ours)" in judged and "certified set (ours)" in judged
    header = next(line for line in judged.splitlines() if line.startswith("| method |"))
    assert header.rstrip().endswith("| paper |")
    body = [line for line in judged.splitlines() if line.startswith("| ") and not line.startswith("| method")]
    gb = [line for line in body if line.startswith(f"| {DEFENCE_NAMES['gb']} |")]
    assert gb and all(line.rstrip().endswith(f"| {100 * DEFENCE_IMMUNE_PRECISION['gb']:.2f} |") for line in gb)
    iterated = [line for line in body if line.startswith(f"| {DEFENCE_NAMES['gb-iterated']} |")]
    assert iterated and all(line.rstrip().endswith("| - |") for line in iterated)  # ours: no paper number
    with (run_dir / "report" / "judgements.csv").open(newline="") as fh:
        rows_csv = list(csv.DictReader(fh))
    with (run_dir / "report" / "defences.csv").open(newline="") as fh:
        fair = {(r["method"], r["size"]): r["immune_fair"] for r in csv.DictReader(fh)}
    for r in rows_csv:  # the CDG column is the defences table's fair immune precision
        assert r["immune_cdg"] == fair[(r["method"], r["size"])]
    assert (run_dir / "report" / "certification.csv").is_file()


def _altered_copy(run_dir: Path, dest: Path, *statements: str) -> Path:
    """A copy of ``run_dir``'s store in ``dest``, with ``statements`` run on it (an older or odder store)."""
    dest.mkdir()
    src = sqlite3.connect(run_dir / "results.sqlite")
    dst = sqlite3.connect(dest / "results.sqlite")
    try:
        src.backup(dst)
        for sql in statements:
            dst.execute(sql)
        dst.commit()
    finally:
        src.close()
        dst.close()
    return dest


def test_report_of_a_store_without_the_new_tables(run_dir: Path, tmp_path: Path) -> None:
    """A store made before certification and judgements were recorded still reports, without their sections."""
    old = _altered_copy(run_dir, tmp_path / "old", "DROP TABLE certification", "DROP TABLE defence_judgements")
    text = write_report(old).read_text()
    assert "## Defences (immune precision) beside the paper" in text
    assert "## Certification (ours" not in text and "## Defences judged against" not in text
    for name in ("judgements", "certification"):  # every table is written, header only when empty
        assert len((old / "report" / f"{name}.csv").read_text().splitlines()) == 1


def test_report_of_agents_without_training_seconds(run_dir: Path, tmp_path: Path) -> None:
    """Agents that recorded no training time (NULL train_seconds) give '-' in the training table, no TypeError."""
    old = _altered_copy(run_dir, tmp_path / "old", "UPDATE agents SET train_seconds = NULL")
    text = write_report(old).read_text()
    section = text.split("## Clean training quality", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and ln[2].isdigit()]
    assert rows and all(ln.endswith("| - |") for ln in rows)


def test_distribution_table_matches_the_store(run_dir: Path, report_path: Path) -> None:
    """The per-map distributions (ours) are over the maps behind the report's means, and the share at or
    above the paper's one-map figure is counted from the store's per-map values."""
    import numpy as np

    con = sqlite3.connect(run_dir / "results.sqlite")
    try:
        cdg = con.execute(
            """SELECT j.size, t.precision, t.map_uid FROM attacks t JOIN jobs j USING(job_id) JOIN agents a
               ON a.job_id=t.job_id AND a.map_uid=t.map_uid
               WHERE t.source='cdg' AND a.well_trained=1 AND t.precision IS NOT NULL"""
        ).fetchall()
        gb = con.execute(
            """SELECT j.size, d.immune_fair FROM defences d JOIN jobs j USING(job_id)
               WHERE d.method='gb' AND d.immune_fair IS NOT NULL"""
        ).fetchall()
    finally:
        con.close()
    with (run_dir / "report" / "distribution.csv").open(newline="") as fh:
        rows = {(int(r["size"]), r["measure"]): r for r in csv.DictReader(fh)}
    assert {m for _, m in rows} <= {"cdg", "cdg-m-total", "cdg-path", "gb"}
    for size in (6, 10):
        values = np.array([p for s, p, _ in cdg if s == size])
        if values.size == 0:
            continue
        r = rows[(size, "cdg")]
        assert int(r["maps"]) == values.size
        assert float(r["median"]) == pytest.approx(float(np.median(values)))
        assert float(r["best"]) == pytest.approx(values.max())
        assert r["best_map"] == min(u for s, p, u in cdg if s == size and p == values.max())
        paper = paper_precision(size)[0]
        if math.isnan(paper):
            assert r["at_or_above_paper"] == "" and r["paper"] == ""
        else:
            assert int(r["at_or_above_paper"]) == int(np.sum(values >= paper - 0.00005))
    for size in {s for s, _ in gb}:
        assert int(rows[(size, "gb")]["maps"]) == sum(1 for s, _ in gb if s == size)
    text = report_path.read_text()
    title = "## Per-map distributions against the paper's one-map figures (ours)"
    section = text.split(title, 1)[1].split("\n## ", 1)[0]
    assert "17/18" in section and "paper_fractions.py" in section
    assert "![report/distribution-blind-d0.1.png](report/distribution-blind-d0.1.png)" in text


def test_path_table_is_over_the_well_trained_agents(run_dir: Path) -> None:
    """The on-path table counts the same agents as the precision table, and a blind agent's success is
    exactly "on its clean path" (a consequence of its observation)."""
    con = sqlite3.connect(run_dir / "results.sqlite")
    try:
        valid = dict(
            con.execute(
                """SELECT e.source, COUNT(*) FROM examples e JOIN agents a ON a.job_id=e.job_id AND a.map_uid=e.map_uid
                   WHERE e.category='valid' AND a.well_trained=1 AND e.on_clean_path IS NOT NULL GROUP BY e.source"""
            ).fetchall()
        )
    finally:
        con.close()
    with (run_dir / "report" / "paths.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    by_source: dict[str, int] = {}
    for r in rows:
        by_source[r["source"]] = by_source.get(r["source"], 0) + int(r["valid"])
        assert int(r["maps"]) >= 1
        if r["success_on_path"]:
            assert float(r["success_on_path"]) == 1.0  # blind: a baffle on the path traps the agent
        if r["success_off_path"]:
            assert float(r["success_off_path"]) == 0.0  # blind: off the path the clean run is unchanged
    assert by_source == valid


def test_defence_tables_show_the_maps_judged(run_dir: Path, report_path: Path) -> None:
    with (run_dir / "report" / "defences.csv").open(newline="") as fh:
        gb = {r["size"]: r for r in csv.DictReader(fh) if r["method"] == "gb"}
    text = report_path.read_text()
    headline = text.split("## Headline", 1)[1].split("\n## ", 1)[0]
    assert "| maps judged |" in headline
    for line in headline.splitlines():
        if line.startswith("| 10 | blind"):
            assert f"| {gb['10']['maps_judged']} | {100 * paper_precision(10)[1]:.2f} |" in line
    defences = text.split("## Defences (immune precision) beside the paper", 1)[1].split("\n## ", 1)[0]
    assert "| maps | maps judged |" in defences
