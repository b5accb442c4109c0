"""``gradband view`` (gradband.report.view, ours): the static explorer of a run or an export.

A tiny real sweep (the real job function: 2 maps of 6 x 6, CDG, CDG-path, certification, two
defences) and a map-set sweep of fake job rows over map files with hostile names; the pages
written from them, from their exports, the cap, ``--force`` and the one-line errors; then the
pages in a real headless browser (Debian's Chromium; skipped, naming the reason, without one).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import shutil
import sqlite3
import subprocess
import tempfile
from html.parser import HTMLParser
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cli_helpers import CapSys, assert_one_line_error, run
from gradband.cli.main import main
from gradband.experiments.sweep_config import JobSpec, SweepConfig
from gradband.report.view import NOT_STORED, PER_MAP_TABLES, VIEW_OUTPUTS, script_json
from gradband.world.map_files import save_map
from gradband.world.maps import parse_rows, stream_map
from test_merge import PIECE

#: Two 6 x 6 maps, one job, the blind preset; every attack and two defences (test_merge's piece).
TINY = PIECE

IMG = "<img src=x onerror=alert(1)>.txt"
AMP = "a&b\u2028c.txt"
HOSTILE_NAME = "</script><script>alert(2)</script><!--"
HOSTILE_ERROR = "boom </script><img src=y onerror=alert(3)>"
ROWS = ["S.......", "..#.....", "..#.#...", "....#...", ".#......", "...##...", "........", ".......G"]

#: What the page's script must never call: a request of any kind, or HTML parsed from a string.
NETWORK_OR_HTML_CALLS = (
    "fetch(",
    "XMLHttpRequest",
    "import(",
    "WebSocket",
    "EventSource",
    "sendBeacon",
    "innerHTML",
    "outerHTML",
    "insertAdjacentHTML",
    "document.write",
)
_DATA_BLOCK = re.compile(r'<script id="gradband-data" type="application/json">(.*?)</script>', re.S)
_MAP_CALL = re.compile(r"\Awindow\.__gradband_map\((.*)\);\n\Z", re.S)


def hostile_job(job: JobSpec, config: SweepConfig) -> dict[str, list[dict[str, Any]]]:
    """:func:`fake_jobs.fake_job` with the real map of each file (shape, digest, endpoints) and a
    hostile map name; a job over ``fail.txt`` raises with a hostile error."""
    from fake_jobs import fake_job
    from gradband.world.map_files import load_map
    from gradband.world.movingai import map_kind

    if any(Path(f).name == "fail.txt" for f in job.map_files):
        raise RuntimeError(HOSTILE_ERROR)
    tables = fake_job(job, config)
    for row, file in zip(tables["maps"], job.map_files):
        gm = load_map(file)
        row.update(
            file=file,
            kind=map_kind(file),
            name=HOSTILE_NAME,
            size=max(gm.height, gm.width),
            height=gm.height,
            width=gm.width,
            digest=gm.digest(),
            start_x=gm.start[0],
            start_y=gm.start[1],
            goal_x=gm.goal[0],
            goal_y=gm.goal[1],
        )
    return tables


@pytest.fixture(scope="module")
def real_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from gradband.experiments.sweep import run_sweep

    out = tmp_path_factory.mktemp("view-real") / "run"
    run_sweep(TINY, out, progress=False)
    return out


@pytest.fixture(scope="module")
def hostile_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``gradband sweep`` over three map files with hostile names (:func:`hostile_job`'s rows)."""
    root = tmp_path_factory.mktemp("view-hostile")
    maps = root / "maps"
    maps.mkdir()
    for name in (IMG, AMP, "fail.txt"):
        save_map(parse_rows(ROWS), maps / name)
    config = root / "sweep.toml"
    config.write_text(
        f'map_files = [{json.dumps(str(maps))}]\npresets = ["blind"]\nmaps_per_job = 1\n'
        "[execution]\nworkers = 1\nmax_retries = 0\n",
        encoding="utf-8",
    )
    out = root / "run"
    argv = ["sweep", "--config", str(config), "--out", str(out), "--job-fn", f"{__name__}:hostile_job", "--quiet"]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as err:
        code = main(argv)
    assert code == 1 and "1 job(s) failed" in err.getvalue()  # the job over fail.txt; the others are done
    return out


def view(capsys: CapSys, source: Path, out: Path, *extra: str) -> str:
    """``gradband view source --out out ...``, which must succeed; its stdout."""
    code, stdout, err = run(capsys, "view", source, "--out", out, *extra)
    assert code == 0, err
    assert err == ""
    return stdout


def page_data(out: Path) -> dict[str, Any]:
    """The JSON index inside ``out/index.html``."""
    found = _DATA_BLOCK.search((out / "index.html").read_text(encoding="utf-8"))
    assert found, "no data block in the page"
    return json.loads(found.group(1))


def map_data(out: Path, entry: dict[str, Any]) -> dict[str, Any]:
    """The data of one map's file ``out/maps/NNNNNN.js`` (``window.__gradband_map(<JSON>);``)."""
    found = _MAP_CALL.match((out / entry["file"]).read_text(encoding="utf-8"))
    assert found, entry["file"]
    return json.loads(found.group(1))


def rows_of(table: dict[str, Any]) -> list[dict[str, Any]]:
    return [dict(zip(table["columns"], r)) for r in table["rows"]]


def obstacle_runs(rows: list[str]) -> int:
    """Horizontal runs of obstacle cells: the rectangles the page draws."""
    return sum(len(re.findall(r"#+", line)) for line in rows)


# ---------------------------------------------------------------------------------------------
# script_json
# ---------------------------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(
    st.recursive(
        st.none() | st.booleans() | st.integers() | st.floats() | st.text(),
        lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(), c, max_size=4),
        max_leaves=12,
    )
)
def test_script_json_is_inert_in_a_script_element_and_round_trips(value: Any) -> None:
    text = script_json(value)
    assert text.isascii()
    assert not set(text) & set("<>&")

    def finite(v: Any) -> Any:
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, list):
            return [finite(x) for x in v]
        if isinstance(v, dict):
            return {k: finite(x) for k, x in v.items()}
        return v

    assert json.loads(text) == finite(value)


def test_script_json_escapes_the_break_outs() -> None:
    text = script_json({"n": "</script><!--\u2028\u2029&"})
    assert text == '{"n":"\\u003c/script\\u003e\\u003c!--\\u2028\\u2029\\u0026"}'


# ---------------------------------------------------------------------------------------------
# A real run
# ---------------------------------------------------------------------------------------------
def test_view_of_a_real_run_holds_what_the_store_holds(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    stdout = view(capsys, real_run, out)
    assert "2 maps (2 drawn)" in stdout and str(out / "index.html") in stdout
    assert sorted(p.name for p in out.iterdir()) == sorted(VIEW_OUTPUTS)
    assert sorted(p.name for p in (out / "maps").iterdir()) == ["000000.js", "000001.js"]
    index = page_data(out)
    assert index["kind"] == "run" and index["cap"] == {"max_maps": 1000, "maps": 2, "drawn": 2}
    assert [tuple(p) for p in index["not_stored"]] == [tuple(p) for p in NOT_STORED]
    assert index["settings"]["w1"] == 0.25 and index["settings"]["attacks"] == ["cdg", "cdg-path", "certify"]
    assert index["jobs"]["done"] == 1 and index["jobs"]["failed"] == 0

    con = sqlite3.connect(real_run / "results.sqlite")
    con.row_factory = sqlite3.Row
    w1, w2 = index["settings"]["w1"], index["settings"]["w2"]
    for entry in index["maps"]:
        data = map_data(out, entry)
        m = con.execute("SELECT * FROM maps WHERE map_uid = ?", (entry["uid"],)).fetchone()
        gm = stream_map(6, m["map_index"], m["density"], m["seed"])
        assert data["grid"]["rows"] == ["".join("#" if c else "." for c in line) for line in gm.obstacles.tolist()]
        assert data["grid"]["goal"] == list(gm.goal) and "digest matches" in data["grid_note"]
        (job,) = data["runs"]
        assert job["preset"] == "blind"
        for table in PER_MAP_TABLES:
            n = con.execute(f"SELECT COUNT(*) FROM {table} WHERE map_uid = ?", (entry["uid"],)).fetchone()[0]
            assert len(job["tables"][table]["rows"]) == n, table
        assert {r["source"] for r in rows_of(job["tables"]["examples"])} == {"cdg", "cdg-path", "random", "exhaustive"}
        assert len(job["tables"]["certification"]["rows"]) == 1
        # F_attack's terms, recomputed from the stored T_total, end cell, eps and weights, add
        # up to the stored F_attack on every rolled-out example of every attack.
        eps = {r["source"]: r["epsilon"] for r in rows_of(job["tables"]["attacks"])}
        rolled = [r for r in rows_of(job["tables"]["examples"]) if r["f_attack"] is not None]
        assert rolled
        for r in rolled:
            assert r["epsilon"] == eps[r["source"]]
            assert r["late_term"] == pytest.approx(w1 * max(r["t_total"] - r["epsilon"], 0))
            assert r["distance"] == pytest.approx(math.hypot(r["final_x"] - gm.goal[0], r["final_y"] - gm.goal[1]))
            assert r["terms_sum"] == pytest.approx(r["f_attack"], abs=1e-9), r
            assert r["distance_term"] == pytest.approx(w2 * r["distance"])
    con.close()


def test_page_is_self_contained(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    view(capsys, real_run, out)
    for path in [out / "index.html", *sorted((out / "maps").iterdir())]:
        text = path.read_text(encoding="utf-8")
        assert not re.search(r"(?i)\b(?:https?|ftp|wss?):", text), path.name  # no URL of any network scheme
        assert not re.search(r"//[a-z0-9-]+\.[a-z]", text.replace("://", "")), path.name  # no protocol-relative URL
        for call in NETWORK_OR_HTML_CALLS:
            assert call not in text, (path.name, call)
    page = (out / "index.html").read_text(encoding="utf-8")
    tags = re.findall(r"<[a-zA-Z][^>]*>", _DATA_BLOCK.sub("", page))
    assert not [t for t in tags if re.search(r"\b(?:src|href|action|srcset|data)\s*=", t)]
    csp = re.search(r'http-equiv="Content-Security-Policy" content="([^"]*)"', page)
    assert csp and "default-src 'none'" in csp.group(1) and "connect-src 'none'" in csp.group(1)
    assert "'unsafe-inline'" not in csp.group(1).split("script-src", 1)[1].split(";", 1)[0]


def test_views_of_exports(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    full, compact = tmp_path / "csv", tmp_path / "compact"
    assert run(capsys, "export", real_run, "--format", "csv", "--out", full)[0] == 0
    assert run(capsys, "export", real_run, "--format", "csv.gz", "--compact", "--out", compact)[0] == 0
    view(capsys, real_run, tmp_path / "from-run")
    view(capsys, full, tmp_path / "from-csv")
    view(capsys, compact, tmp_path / "from-compact")
    from_run, from_csv, from_compact = (page_data(tmp_path / n) for n in ("from-run", "from-csv", "from-compact"))
    assert from_csv["kind"] == from_compact["kind"] == "export"
    assert from_compact["run"]["compact"] is True and from_csv["run"]["compact"] is False
    assert from_run["maps"] == from_csv["maps"]
    for entry in from_run["maps"]:
        assert map_data(tmp_path / "from-run", entry) == map_data(tmp_path / "from-csv", entry)
    entry = from_compact["maps"][0]
    examples = rows_of(map_data(tmp_path / "from-compact", entry)["runs"][0]["tables"]["examples"])
    assert examples and all(r["f_attack"] is None and r["terms_sum"] is None for r in examples)
    assert all(r["category"] is not None for r in examples)


# ---------------------------------------------------------------------------------------------
# Hostile names, the cap, --force, errors
# ---------------------------------------------------------------------------------------------
def test_hostile_names_never_reach_the_page_raw(hostile_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    view(capsys, hostile_run, out)
    raw = ["<img", "</script><script>", "<!--", "\u2028", "a&b"]
    files = [out / "index.html", *sorted((out / "maps").iterdir())]
    page = files[0].read_text(encoding="utf-8")
    assert page.count("</script>") == 2 and page.count("<script") == 2  # the data block and the script
    for path in files:
        text = path.read_text(encoding="utf-8")
        body = _DATA_BLOCK.search(text).group(1) if path.suffix == ".html" else text  # type: ignore[union-attr]
        for fragment in raw:
            assert fragment not in body, (path.name, fragment)
    index = page_data(out)
    assert index["jobs"]["failed"] == 1
    assert index["jobs"]["failed_shown"][0][1].endswith(HOSTILE_ERROR)
    names = sorted(Path(m["map_file"]).name for m in index["maps"])
    assert names == sorted([IMG, AMP]) and all(m["name"] == HOSTILE_NAME for m in index["maps"])
    for entry in index["maps"]:
        data = map_data(out, entry)
        assert data["grid"]["rows"][0] == "." * 8 and data["grid"]["start"] == [0, 0]
        assert data["map"]["file"] == entry["map_file"] and "digest matches" in data["grid_note"]


def test_the_cap_and_the_selection(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    code, _, err = run(capsys, "view", real_run, "--out", out, "--max-maps", "1")
    assert_one_line_error(code, err, "2 maps to view", "--max-maps 1", "--first")
    assert not out.exists()
    code, _, err = run(capsys, "view", real_run, "--out", out, "--size", "7")
    assert_one_line_error(code, err, "--size 7", "sizes: 6")
    code, _, err = run(capsys, "view", real_run, "--out", out, "--max-maps", "0")
    assert_one_line_error(code, err, "--max-maps")
    stdout = view(capsys, real_run, out, "--max-maps", "1", "--first", "1", "--size", "6")
    assert "1 map (1 drawn)" in stdout
    index = page_data(out)
    assert [m["map_index"] for m in index["maps"]] == [0] and index["cap"]["max_maps"] == 1
    assert sorted(p.name for p in (out / "maps").iterdir()) == ["000000.js"]


def test_force_clears_only_an_earlier_page(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    view(capsys, real_run, out)
    code, _, err = run(capsys, "view", real_run, "--out", out)
    assert_one_line_error(code, err, "not empty", "--force")
    (out / "maps" / "999999.js").write_text("stale", encoding="utf-8")
    view(capsys, real_run, out, "--force", "--first", "1")
    assert sorted(p.name for p in (out / "maps").iterdir()) == ["000000.js"]
    (out / "notes.txt").write_text("mine", encoding="utf-8")
    code, _, err = run(capsys, "view", real_run, "--out", out, "--force")
    assert_one_line_error(code, err, "notes.txt", "gradband view")
    assert (out / "notes.txt").read_text(encoding="utf-8") == "mine" and (out / "index.html").is_file()


def test_sources_that_are_not_runs(tmp_path: Path, capsys: CapSys) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run(capsys, "view", empty, "--out", tmp_path / "o")
    assert_one_line_error(code, err, "neither a run directory", str(empty))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "results.sqlite").write_bytes(b"not a database at all" * 100)
    code, _, err = run(capsys, "view", bad, "--out", tmp_path / "o")
    assert_one_line_error(code, err, "results.sqlite")
    assert not (tmp_path / "o").exists()


def test_a_map_whose_grid_differs_from_the_store_is_not_drawn(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    copy = tmp_path / "run"
    shutil.copytree(real_run, copy)
    con = sqlite3.connect(copy / "results.sqlite")
    with con:
        con.execute("UPDATE maps SET seed = 5 WHERE map_index = 1")
    con.close()
    stdout = view(capsys, copy, tmp_path / "page")
    assert "2 maps (1 drawn)" in stdout and "not the map the run used" in stdout
    index = page_data(tmp_path / "page")
    data = map_data(tmp_path / "page", index["maps"][1])
    assert data["grid"] is None and "digest differs" in data["grid_note"]


# ---------------------------------------------------------------------------------------------
# In a real browser
# ---------------------------------------------------------------------------------------------
def chromium(*args: str) -> subprocess.CompletedProcess[str]:
    """Headless Chromium with a fresh profile, console messages on stderr."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("Chromium not installed (Debian: apt-get install chromium)")
    with tempfile.TemporaryDirectory(prefix="gradband-chromium-") as profile:
        return subprocess.run(
            [
                exe,
                "--headless",
                "--disable-gpu",
                "--no-sandbox",
                "--no-first-run",
                f"--user-data-dir={profile}",
                "--enable-logging=stderr",
                "--v=0",
                "--virtual-time-budget=10000",
                *args,
            ],
            capture_output=True,
            text=True,
            timeout=90,
            check=False,
        )


def dump_dom(page: Path, fragment: str) -> tuple[str, str]:
    """The DOM of ``page#fragment`` once it has loaded (and its map file with it), and the
    browser's console lines."""
    done = chromium("--dump-dom", page.as_uri() + "#" + fragment)
    assert done.returncode == 0, done.stderr[-2000:]
    console = [ln for ln in done.stderr.splitlines() if ":CONSOLE" in ln]
    return done.stdout, "\n".join(console)


class StartTags(HTMLParser):
    """Every start tag of a document, in order: its name and its attributes (entities decoded)."""

    def __init__(self, document: str) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.feed(document)
        self.close()

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))

    @property
    def names(self) -> list[str]:
        return [t for t, _ in self.tags]

    def by_id(self, id_: str) -> dict[str, str | None]:
        (found,) = [a for _, a in self.tags if a.get("id") == id_]
        return found


def errors_box(dom: str) -> str:
    found = re.search(r'<pre id="errors"[^>]*>(.*?)</pre>', dom, re.S)
    assert found, "no errors box in the DOM"
    return found.group(1)


def test_browser_draws_the_map_of_the_fragment(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    view(capsys, real_run, out)
    index = page_data(out)
    entry = index["maps"][1]
    data = map_data(out, entry)
    example = next(r for r in rows_of(data["runs"][0]["tables"]["examples"]) if r["f_attack"] is not None)
    fragment = urlencode({"map": entry["uid"], "source": example["source"], "example": example["example_id"]})
    dom, console = dump_dom(out / "index.html", fragment)
    assert errors_box(dom) == "" and console == ""
    tags = StartTags(dom)
    svg = tags.by_id("map-svg")
    runs = obstacle_runs(data["grid"]["rows"])
    assert svg["data-drawn"] == entry["uid"] and svg["data-obstacle-runs"] == str(runs)
    classes = [a.get("class") for _, a in tags.tags]
    assert classes.count("obstacle") == runs and classes.count("start") == 1 and classes.count("section") == 1
    terms = re.search(r'<table id="terms-table">(.*?)</table>', dom, re.S)
    assert terms and "F_attack (stored)" in terms.group(1)
    assert '<td>the terms add up to it</td><td class="num">yes</td>' in terms.group(1)
    assert f"Example {example['example_id']} ({example['source']})" in dom


def test_browser_shows_hostile_names_as_text(hostile_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    view(capsys, hostile_run, out)
    entry = next(m for m in page_data(out)["maps"] if Path(m["map_file"]).name == IMG)
    dom, console = dump_dom(out / "index.html", urlencode({"map": entry["uid"]}))
    assert errors_box(dom) == "" and console == ""
    tags = StartTags(dom)
    assert "img" not in tags.names and tags.names.count("script") == 3  # the data block, the script, the map's file
    assert "&lt;/script&gt;&lt;script&gt;alert(2)&lt;/script&gt;" in dom  # the map's name, as text
    assert "&lt;img src=x onerror=alert(1)&gt;.txt" in dom  # its file, as text
    assert "boom &lt;/script&gt;&lt;img src=y onerror=alert(3)&gt;" in dom  # the failed job's error
    assert tags.by_id("map-svg")["data-drawn"] == entry["uid"]


def test_browser_reports_a_missing_map_file(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    view(capsys, real_run, out)
    entry = page_data(out)["maps"][0]
    (out / entry["file"]).unlink()
    dom, _ = dump_dom(out / "index.html", "map=" + entry["uid"])
    assert "could not load " + entry["file"] in errors_box(dom)
    assert "data-drawn" not in StartTags(dom).by_id("map-svg")


def test_browser_screenshot_is_not_blank(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    from matplotlib.image import imread

    out = tmp_path / "page"
    view(capsys, real_run, out)
    entry = page_data(out)["maps"][0]
    png = tmp_path / "shot.png"
    done = chromium(
        f"--screenshot={png}", "--window-size=1200,900", (out / "index.html").as_uri() + "#map=" + entry["uid"]
    )
    assert done.returncode == 0 and png.is_file(), done.stderr[-2000:]
    image = np.asarray(imread(png))
    assert image.shape[:2] == (900, 1200)
    colours = np.unique(image.reshape(-1, image.shape[-1]), axis=0)
    assert len(colours) > 20  # text, the map's cells, start and destination: not one colour
    # The map's own colours are on screen: the start's green and the destination's red.
    rgb = (image[..., :3] * 255).round().astype(int) if image.dtype.kind == "f" else image[..., :3].astype(int)
    assert ((rgb == (0x2E, 0x7D, 0x32)).all(axis=-1)).sum() > 50
    assert ((rgb == (0xC6, 0x28, 0x28)).all(axis=-1)).sum() > 50


def test_json_is_one_object_on_stdout(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    code, stdout, err = run(capsys, "view", real_run, "--out", tmp_path / "page", "--json")
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc["command"] == "view" and doc["page"] == str(tmp_path / "page" / "index.html")
    assert doc["maps"] >= 1 and doc["bytes"] > 0 and "open" in err


# ---------------------------------------------------------------------------------------------
# The spatial data (ours: record_spatial = true)
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def spatial_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny real sweep that records the spatial data (test_merge's SPATIAL_PIECE: 2 maps of 6 x 6),
    certifying too (PIECE's [certify] max_length = 2)."""
    import dataclasses

    from gradband.experiments.sweep import run_sweep
    from test_merge import SPATIAL_PIECE

    out = tmp_path_factory.mktemp("view-spatial") / "run"
    run_sweep(dataclasses.replace(SPATIAL_PIECE, attacks=("cdg", "certify")), out, progress=False)
    return out


def test_spatial_rows_decode_and_reach_the_page(spatial_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    from gradband.experiments.spatial import decode_cells, decode_mask, decode_points, decode_values

    con = sqlite3.connect(spatial_run / "results.sqlite")
    con.row_factory = sqlite3.Row
    spatial = {r["map_uid"]: dict(r) for r in con.execute("SELECT * FROM spatial")}
    examples = [dict(r) for r in con.execute("SELECT * FROM examples ORDER BY rowid")]
    maps = {r["map_uid"]: dict(r) for r in con.execute("SELECT * FROM maps")}
    con.close()
    assert len(spatial) == 2 and set(spatial) == set(maps)
    for uid, row in spatial.items():
        gm = stream_map(6, maps[uid]["map_index"], maps[uid]["density"], maps[uid]["seed"])
        assert (row["height"], row["width"]) == (6, 6) and row["preset"] == "blind"
        values = decode_values(row["value_map"], 6, 6)
        assert values.shape == (6, 6) and values.dtype == np.float32 and np.isfinite(values).all()
        assert decode_mask(row["band_cells"], 6, 6).shape == (6, 6)
        descent = decode_points(row["descent"])
        assert descent and descent[0] == (float(gm.start[0]), float(gm.start[1]))  # the descent starts at S
        assert len(decode_points(row["curve"])) == len(decode_points(row["band_upper"])) == 64
        path = decode_cells(row["clean_path"])
        assert path[0] == gm.start and all(not gm.obstacles[y, x] for x, y in path)
        assert row["band_case"] in ("both_sides", "one_side", "no_obstacles")
    assert {e["source"] for e in examples} == {"cdg", "random"}
    for e in examples:
        cells = decode_cells(e["cells"])
        assert len(cells) == e["n_cells"]
        assert (e["trajectory"] is None) == (e["t_total"] is None)  # recorded where rolled out
        if e["trajectory"] is not None:
            run_cells = decode_cells(e["trajectory"])
            assert run_cells[-1] == (e["final_x"], e["final_y"]) and not set(run_cells) & set(cells)

    out = tmp_path / "page"
    view(capsys, spatial_run, out)
    for entry in page_data(out)["maps"]:
        (run_data,) = map_data(out, entry)["runs"]
        sp, row = run_data["spatial"], spatial[entry["uid"]]
        assert run_data["spatial_note"].startswith("recorded")
        want = decode_values(row["value_map"], 6, 6)
        assert np.allclose(np.array(sp["values"], dtype=np.float64), want, rtol=1e-3, atol=1e-6)
        assert sp["band"] == ["".join("1" if c else "0" for c in line) for line in decode_mask(row["band_cells"], 6, 6)]
        assert [tuple(c) for c in sp["clean_path"]] == decode_cells(row["clean_path"])
        assert [tuple(p) for p in sp["descent"]] == decode_points(row["descent"])
        ex = rows_of(run_data["tables"]["examples"])
        assert [r["cells"] for r in ex] == [e["cells"] for e in examples if e["map_uid"] == entry["uid"]]


def test_view_without_spatial_data_says_not_recorded(real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    from gradband.report.view import NOT_RECORDED

    out = tmp_path / "page"
    view(capsys, real_run, out)
    for entry in page_data(out)["maps"]:
        for run_data in map_data(out, entry)["runs"]:
            assert run_data["spatial"] is None and run_data["spatial_note"] == NOT_RECORDED
            assert all(r["cells"] is None and r["trajectory"] is None for r in rows_of(run_data["tables"]["examples"]))
    assert "record_spatial = true" in NOT_RECORDED


def test_browser_draws_the_recorded_band(spatial_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "page"
    view(capsys, spatial_run, out)
    entry = page_data(out)["maps"][0]
    data = map_data(out, entry)
    (run_data,) = data["runs"]
    example = next(r for r in rows_of(run_data["tables"]["examples"]) if r["trajectory"] is not None)
    fragment = urlencode({"map": entry["uid"], "source": example["source"], "example": example["example_id"]})
    dom, console = dump_dom(out / "index.html", fragment)
    assert errors_box(dom) == "" and console == ""
    tags = StartTags(dom)
    svg = tags.by_id("map-svg")
    assert svg["data-drawn"] == entry["uid"] and svg["data-spatial"] == "recorded"
    for id_ in ("value-map", "band", "band-upper", "band-lower", "gradient-curve", "descent", "clean-path"):
        tags.by_id(id_)
    classes = [a.get("class") for _, a in tags.tags]
    assert classes.count("value-cell") == 36
    assert classes.count("band-cell") == sum(line.count("1") for line in run_data["spatial"]["band"])
    assert classes.count("baffle") == example["n_cells"]
    if example["n_cells"]:
        tags.by_id("baffle")
    tags.by_id("attacked-path")
    assert not [a for _, a in tags.tags if a.get("id") == "spatial-missing"]
    # the page of a run without the spatial data draws none of it, and says why
    from test_merge import altered_copy

    plain = tmp_path / "plain"
    view(capsys, altered_copy(spatial_run, tmp_path / "copy", "DROP TABLE spatial"), plain)
    dom, console = dump_dom(plain / "index.html", urlencode({"map": entry["uid"]}))
    assert errors_box(dom) == "" and console == ""
    tags = StartTags(dom)
    assert tags.by_id("map-svg")["data-spatial"] == "none" and not [a for _, a in tags.tags if a.get("id") == "band"]
    tags.by_id("spatial-missing")
    assert "trajectories: not recorded \u2014 run the sweep with record_spatial = true." in dom


# ---------------------------------------------------------------------------------------------
# Certification's succeeding baffles (ours: record_spatial = true and attacks with "certify")
# ---------------------------------------------------------------------------------------------
def _certification_rows(run: Path) -> dict[str, dict[str, Any]]:
    con = sqlite3.connect(run / "results.sqlite")
    con.row_factory = sqlite3.Row
    try:
        return {r["map_uid"]: dict(r) for r in con.execute("SELECT * FROM certification")}
    finally:
        con.close()


def test_certified_baffles_decode_and_reach_the_page(spatial_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    from gradband.attack.certify import enumerate_baffles
    from gradband.experiments.columns import STORE_COLUMNS
    from gradband.experiments.spatial import MAX_BAFFLES, decode_baffles, encode_baffles

    con = sqlite3.connect(spatial_run / "results.sqlite")
    con.row_factory = sqlite3.Row
    maps = {r["map_uid"]: dict(r) for r in con.execute("SELECT * FROM maps")}
    con.close()
    rows = _certification_rows(spatial_run)
    assert rows and any(r["succeeded"] for r in rows.values())
    for uid, row in rows.items():
        gm = stream_map(6, maps[uid]["map_index"], maps[uid]["density"], maps[uid]["seed"])
        baffles = decode_baffles(row["succeeded_cells"])
        assert len(baffles) == min(row["succeeded"], MAX_BAFFLES)
        straight = {tuple(enumerate_baffles(gm, row["max_length"]).cells(i)) for i in range(row["baffles"])}
        assert all(tuple(b) in straight for b in baffles)  # each one of the enumerated straight baffles
    # the cap, and its statement in the data dictionary
    many = [[(i, 0)] for i in range(MAX_BAFFLES + 5)]
    assert len(decode_baffles(encode_baffles(many))) == MAX_BAFFLES and decode_baffles(encode_baffles([])) == []
    (doc,) = [c for c in STORE_COLUMNS["certification"] if c.name == "succeeded_cells"]
    assert f"{MAX_BAFFLES:,}" in doc.meaning and doc.nullable
    # the page's map file holds the text as the store does
    out = tmp_path / "page"
    view(capsys, spatial_run, out)
    for entry in page_data(out)["maps"]:
        (run_data,) = map_data(out, entry)["runs"]
        got = rows_of(run_data["tables"]["certification"])
        assert [r["succeeded_cells"] for r in got] == [rows[entry["uid"]]["succeeded_cells"]]


def test_browser_draws_the_certified_baffles(spatial_run: Path, real_run: Path, tmp_path: Path, capsys: CapSys) -> None:
    from gradband.experiments.spatial import decode_baffles

    rows = _certification_rows(spatial_run)
    uid, row = next((u, r) for u, r in rows.items() if r["succeeded"])
    baffles = decode_baffles(row["succeeded_cells"])
    out = tmp_path / "page"
    view(capsys, spatial_run, out)
    dom, console = dump_dom(out / "index.html", urlencode({"map": uid, "certified": "1"}))
    assert errors_box(dom) == "" and console == ""
    tags = StartTags(dom)
    group = tags.by_id("certified-baffles")
    assert group["data-count"] == str(len(baffles)) and group["data-succeeded"] == str(row["succeeded"])
    classes = [a.get("class") for _, a in tags.tags]
    assert classes.count("certified") == len(baffles)
    assert classes.count("certified-baffle") == sum(len(b) for b in baffles)
    assert f"{len(baffles)} drawn of {row['succeeded']} that succeeded" in dom
    # off by default; a run that did not record them says so
    dom, _ = dump_dom(out / "index.html", urlencode({"map": uid}))
    assert not [a for _, a in StartTags(dom).tags if a.get("id") == "certified-baffles"]
    plain = tmp_path / "plain"
    view(capsys, real_run, plain)
    uid = next(iter(_certification_rows(real_run)))
    dom, console = dump_dom(plain / "index.html", urlencode({"map": uid, "certified": "1"}))
    assert errors_box(dom) == "" and console == ""
    assert not [a for _, a in StartTags(dom).tags if a.get("id") == "certified-baffles"]
    assert "certification's succeeding baffles: not recorded" in dom
