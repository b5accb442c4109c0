"""User-supplied text escaped wherever it is shown (issue 29): Markdown, CSV, the terminal.

Unit and property tests of :mod:`gradband.escape`, then end to end: a map-set sweep (fake job
rows, no training) over map files named ``<img src=x onerror=alert(1)>|x.txt`` and
``=1+2@evil.txt``, with one failing job, its report (``report.md``, ``report/per_map.csv``),
an export of it and the report merged from the export; and the CLI's error and output lines for
a file name holding ESC or bytes that are not UTF-8.
"""

from __future__ import annotations

import csv
import dataclasses
import html
import io
import os
import re
import sqlite3
import unicodedata
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gradband.agents.config import TrainConfig
from gradband.attack.validation import write_csv as attack_write_csv
from gradband.cli.main import main
from gradband.defence.config import DefenceConfig
from gradband.escape import csv_row_texts, csv_text, csv_untext, markdown_cell, markdown_code, terminal
from gradband.experiments.sweep_config import Execution, JobSpec, SweepConfig
from gradband.world.map_files import save_map
from gradband.world.maps import parse_rows

IMG = "<img src=x onerror=alert(1)>|x.txt"
FORMULA = "=1+2@evil.txt"
HOSTILE_ERROR = "\x1b[31mred <img src=x onerror=alert(1)>| boom"
STORED_ERROR = 'Traceback (most recent call last):\r\n  File "x.py", line 1\rin job\n' + HOSTILE_ERROR
ROWS = ["S.....", "..#...", "..#.#.", "....#.", ".#....", ".....G"]
#: The characters that must never reach a terminal raw.
BIDI = set("\u061c\u200e\u200f\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u2028\u2029")


def one_line(text: str) -> str:
    """What markdown_cell / markdown_code show of ``text``: one line, controls visible."""
    return terminal(" ".join(text.replace("\t", " ").splitlines()))


def unescape_markdown(md: str) -> str:
    """The text CommonMark renders from markdown_cell's output (backslash escapes, the three entities)."""
    entities = {"amp": "&", "lt": "<", "gt": ">"}
    return re.sub(r"\\([!-/:-@\[-`{-~])|&(amp|lt|gt);", lambda m: m.group(1) or entities[m.group(2)], md)


def unescaped(md: str, char: str) -> list[int]:
    """Positions of ``char`` in ``md`` not preceded by an odd number of backslashes."""
    out = []
    for i, c in enumerate(md):
        if c == char:
            run = len(md[:i]) - len(md[:i].rstrip("\\"))
            if run % 2 == 0:
                out.append(i)
    return out


def table_cells(line: str) -> list[str]:
    """The cells of a Markdown table row, split on the pipes that are not escaped."""
    cuts = unescaped(line, "|")
    return [line[a + 1 : b].strip() for a, b in zip(cuts, cuts[1:])]


# ---------------------------------------------------------------------------------------------
# markdown_cell / markdown_code
# ---------------------------------------------------------------------------------------------
def test_markdown_cell_examples() -> None:
    assert markdown_cell(IMG) == "&lt;img src=x onerror=alert(1)&gt;\\|x.txt"
    assert markdown_cell("a\nb\r\nc\td") == "a b c d"
    assert markdown_cell("*bold* _it_ [l](u) `c` ~~s~~ $m$ &amp; \\") == (
        "\\*bold\\* \\_it\\_ \\[l\\](u) \\`c\\` \\~\\~s\\~\\~ \\$m\\$ &amp;amp; \\\\"
    )
    assert markdown_cell("defence_gb cdg-path random-6-6-10.txt") == "defence_gb cdg-path random-6-6-10.txt"
    assert markdown_cell("\x1b[31m") == "\\\\x1b\\[31m"  # shown as \x1b[31m


@given(st.text())
@settings(max_examples=300, deadline=None)
def test_markdown_cell_is_literal_text_on_one_line(text: str) -> None:
    md = markdown_cell(text)
    assert len(md.splitlines()) <= 1 and "\t" not in md
    assert "<" not in md and ">" not in md
    for char in "|`*[]~$":
        assert not unescaped(md, char), (char, md)
    assert unescape_markdown(md) == one_line(text)


@given(st.text(), st.booleans())
@settings(max_examples=300, deadline=None)
def test_markdown_code_is_a_code_span_of_the_text(text: str, table: bool) -> None:
    md = markdown_code(text, table=table)
    if not one_line(text):
        assert md == ""
        return
    if "<" in one_line(text) or ">" in one_line(text):
        assert md == markdown_cell(text)  # no raw HTML, not even inside a code span
        return
    assert len(md.splitlines()) == 1
    fence = re.match("`+", md).group()  # type: ignore[union-attr]
    assert md.endswith(fence) and len(md) >= 2 * len(fence)
    inner = md[len(fence) : -len(fence)]
    assert all(len(run) != len(fence) for run in re.findall("`+", inner))  # nothing closes it early
    if inner.startswith(" ") and inner.endswith(" ") and inner.strip(" "):
        inner = inner[1:-1]
    if table:
        assert not unescaped(inner, "|")
        inner = inner.replace("\\|", "|")
    assert inner == one_line(text)


def test_python_markdown_renders_a_cell_as_its_text() -> None:
    markdown = pytest.importorskip("markdown")
    cell = markdown_cell(IMG)
    rendered = markdown.markdown(f"| a | b |\n|---|---|\n| {cell} | z |\n", extensions=["tables"])
    assert "<img" not in rendered
    cells = re.findall(r"<td>(.*?)</td>", rendered)
    assert [html.unescape(c) for c in cells] == [IMG, "z"]


# ---------------------------------------------------------------------------------------------
# terminal
# ---------------------------------------------------------------------------------------------
def test_terminal_examples() -> None:
    assert terminal("\x1b[31mred.txt") == "\\x1b[31mred.txt"
    assert terminal("a\tb\nc\rd\x00\x7f\x9b") == "a\\tb\\nc\\rd\\x00\\x7f\\x9b"
    assert terminal("evil\u202etxt.exe") == "evil\\u202etxt.exe"
    assert terminal(os.fsdecode(b"bad\xff.txt")) == "bad\\xff.txt"  # a byte that is not UTF-8
    assert terminal("Käse 地図 🗺 C:\\maps") == "Käse 地図 🗺 C:\\maps"


@given(st.text())
@settings(max_examples=300, deadline=None)
def test_terminal_output_has_no_control_character(text: str) -> None:
    out = terminal(text)
    assert not [c for c in out if unicodedata.category(c) in ("Cc", "Cs") or c in BIDI]
    out.encode("utf-8")  # printable: no lone surrogate
    safe = "".join(c for c in text if unicodedata.category(c) not in ("Cc", "Cs") and c not in BIDI)
    assert terminal(safe) == safe  # everything printable is kept


# ---------------------------------------------------------------------------------------------
# csv_text
# ---------------------------------------------------------------------------------------------
def test_csv_text_examples() -> None:
    assert csv_text("=1+2") == "'=1+2"
    assert csv_text('=HYPERLINK("http://x")') == '\'=HYPERLINK("http://x")'
    assert [csv_text(t) for t in ("+x", "-x", "@x", "\tx", "\rx", "'x")] == ["'+x", "'-x", "'@x", "'\tx", "'\rx", "''x"]
    kept = ["-3", "+2.5e-3", "-.5", "abc", "", "a=b"]  # numbers, and text that starts with no formula sign
    assert [csv_text(t) for t in kept] == kept
    assert csv_row_texts({"a": "=x", "b": -0.25, "c": None, "d": 3}) == {"a": "'=x", "b": -0.25, "c": None, "d": 3}


@given(st.text())
@settings(max_examples=300, deadline=None)
def test_csv_text_round_trips_and_is_no_formula(text: str) -> None:
    cell = csv_text(text)
    assert csv_untext(cell) == text
    assert cell[:1] not in ("=", "+", "-", "@", "\t", "\r") or re.fullmatch(r"[+-][\d.eE+-]+", cell)
    buf = io.StringIO()
    csv.writer(buf).writerow([cell, "x"])  # "\r\n" rows: a lone CR in a cell is quoted
    (back,) = list(csv.reader(io.StringIO(buf.getvalue(), newline="")))
    assert [csv_untext(back[0]), back[1]] == [text, "x"]


def test_attack_csv_text_cells_are_no_formulas(tmp_path: Path) -> None:
    path = attack_write_csv(tmp_path / "e.csv", [{"map_name": FORMULA, "f_attack": -0.5, "n": -3, "ok": True}])
    with open(path, newline="") as fh:
        assert list(csv.reader(fh))[1] == ["'" + FORMULA, "-0.5", "-3", "true"]


# ---------------------------------------------------------------------------------------------
# End to end: a map-set sweep over hostile file names, its report, export and merged report
# ---------------------------------------------------------------------------------------------
def hostile_job(job: JobSpec, config: SweepConfig) -> dict[str, list[dict[str, Any]]]:
    """:func:`fake_jobs.fake_job` with each map's file and kind; a job over ``fail.txt`` raises."""
    from fake_jobs import fake_job
    from gradband.world.movingai import map_kind

    if any(Path(f).name == "fail.txt" for f in job.map_files):
        raise RuntimeError(HOSTILE_ERROR)
    tables = fake_job(job, config)
    for row, file in zip(tables["maps"], job.map_files):
        row["file"] = file
        row["kind"] = map_kind(file)
    return tables


@pytest.fixture(scope="module")
def hostile_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gradband.experiments.sweep import run_sweep

    root = tmp_path_factory.mktemp("hostile")
    maps = root / "maps"
    maps.mkdir()
    for name in (IMG, FORMULA, "fail.txt"):
        save_map(parse_rows(ROWS), maps / name)
    config = SweepConfig(
        map_files=(str(maps),),
        presets=("blind",),
        maps_per_job=1,
        train=TrainConfig(max_seconds=1.0, max_updates=10),
        defence=DefenceConfig(max_seconds=1.0, max_updates=10),
        execution=Execution(workers=1, max_retries=0),
    )
    run = root / "run"
    err = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("sys.stderr", err)
        run_sweep(config, run, job_fn=f"{__name__}:hostile_job", progress=False)
    (run / "stderr.txt").write_text(err.getvalue(), encoding="utf-8", errors="backslashreplace")
    # The report shows a failed job's last error line (a traceback's exception): make it the
    # hostile text, after a carriage return that must survive an export.
    con = sqlite3.connect(run / "results.sqlite")
    with con:
        con.execute("UPDATE jobs SET error = ? WHERE status = 'failed'", (STORED_ERROR,))
    con.close()
    return run


def report_tables(text: str) -> list[list[str]]:
    """Each Markdown table of ``text`` as its lines."""
    tables, current = [], []
    for line in text.splitlines():
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append(current)
            current = []
    return tables + ([current] if current else [])


def test_the_sweep_line_of_a_failed_job_shows_escapes(hostile_run: Path) -> None:
    err = (hostile_run / "stderr.txt").read_text(encoding="utf-8")
    assert "failed: RuntimeError: \\x1b[31mred" in err
    assert "\x1b" not in err


def test_report_md_shows_hostile_names_as_text(hostile_run: Path) -> None:
    from gradband.report.markdown import write_report

    text = write_report(hostile_run).read_text(encoding="utf-8")
    assert "<img" not in text and "\x1b" not in text
    assert "&lt;img src=x onerror=alert(1)&gt;\\|x.txt" in text  # the per-map table's file cell
    assert "\\\\x1b\\[31mred &lt;img src=x onerror=alert(1)&gt;\\| boom" in text  # the failed job's error
    tables = report_tables(text)
    assert any("| map | file | kind |" in t[0] for t in tables)
    for table in tables:
        width = len(table_cells(table[0]))
        assert all(len(table_cells(row)) == width for row in table), table
    per_map = next(t for t in tables if t[0].startswith("| map | file |"))
    files = sorted(table_cells(row)[1] for row in per_map[2:])
    assert [unescape_markdown(f) for f in files] == sorted([IMG, FORMULA])


def test_report_csvs_have_no_formula_cells(hostile_run: Path) -> None:
    from gradband.report.markdown import write_report

    write_report(hostile_run)
    for path in sorted((hostile_run / "report").glob("*.csv")):
        with open(path, newline="", encoding="utf-8") as fh:
            for row in csv.reader(fh):
                bad = [c for c in row if c[:1] in ("=", "+", "@", "\t", "\r")]
                bad += [c for c in row if c[:1] == "-" and not re.fullmatch(r"-[\d.eE+-]+|-inf", c)]
                assert not bad, (path.name, bad)
    with open(hostile_run / "report" / "per_map.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["file_name"] for r in rows) == sorted([IMG, "'" + FORMULA])
    assert sorted(csv_untext(r["file_name"]) for r in rows) == sorted([IMG, FORMULA])


def test_export_keeps_the_values_and_its_merged_report_matches(hostile_run: Path, tmp_path: Path) -> None:
    """``gradband export`` is the machine-readable interchange (not escaped); reading it back
    gives the store's values, and the report merged from it has the same escaped per-map CSV."""
    from gradband.cli.report import write_merged_report
    from gradband.experiments.store import ResultStore
    from gradband.report.markdown import write_report

    write_report(hostile_run)
    with ResultStore(hostile_run / "results.sqlite") as store:
        store.export_csv(tmp_path / "export")
    with open(tmp_path / "export" / "maps.csv", newline="", encoding="utf-8") as fh:
        files = sorted(Path(r["file"]).name for r in csv.DictReader(fh))
    assert files == sorted([IMG, FORMULA])  # byte for byte, no quote added
    with open(tmp_path / "export" / "jobs.csv", newline="", encoding="utf-8") as fh:
        errors = [r["error"] for r in csv.DictReader(fh) if r["status"] == "failed"]
    assert errors == [STORED_ERROR]  # the CR and LF inside the cell too
    merged = tmp_path / "merged"
    write_merged_report([str(tmp_path / "export")], merged)
    for name in ("per_map.csv", "per_kind.csv", "maps_run.csv"):
        assert (merged / "report" / name).read_text() == (hostile_run / "report" / name).read_text(), name


# ---------------------------------------------------------------------------------------------
# The CLI's error line and output lines
# ---------------------------------------------------------------------------------------------
def test_error_line_shows_escapes_for_control_characters(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["map", "check", str(tmp_path / "\x1b[31mred.txt")]) == 2
    out, err = capsys.readouterr()
    assert "\x1b" not in err and "\\x1b[31mred.txt" in err and err.count("\n") == 1
    assert main(["map", "check", os.fsdecode(str(tmp_path / "bad").encode() + b"\xff.txt")]) == 2
    err = capsys.readouterr().err
    assert "bad\\xff.txt" in err


def test_map_names_printed_to_stdout_show_escapes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "\x1b]0;title\x07map.txt"
    save_map(parse_rows(ROWS), path)
    assert main(["map", "check", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("OK ") and "\\x1b]0;title\\x07map.txt" in out
    assert "\x1b" not in out and "\x07" not in out


def test_report_csv_escaping_changes_no_ordinary_report(tmp_path: Path) -> None:
    """An ordinary (random-map) run's report CSVs are what csv_cell writes: no text cell changes."""
    from gradband.experiments.sweep import run_sweep
    from gradband.report.markdown import write_report

    config = SweepConfig(
        sizes=(6,),
        maps_per_size=2,
        presets=("blind",),
        train=TrainConfig(max_seconds=1.0, max_updates=10),
        execution=Execution(workers=1, max_retries=0),
    )
    run_sweep(dataclasses.replace(config), tmp_path / "run", job_fn="fake_jobs:fake_job", progress=False)
    write_report(tmp_path / "run")
    for path in (tmp_path / "run" / "report").glob("*.csv"):
        assert "'" not in path.read_text(), path.name
