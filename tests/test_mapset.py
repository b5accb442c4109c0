"""Map-set sweeps: the whole study on a user's own map files (issue 7).

A tmp directory holds three tiny hand-made maps in three formats and two shapes -- a ``.txt``
(6 x 6, kind ``random``), a MovingAI ``.map`` written by ``to_movingai_text`` (6 x 6, ``maze``) and
a ``.json`` (5 high x 8 wide, ``room``) -- plus a README and a ``.scen`` that a directory sweep
must skip. One real sweep (the default job function, tiny budgets, one worker) runs over it with
``pairs_per_map = 2``, then the report; the other tests check the pieces without training.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import sqlite3
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gradband.agents.config import TrainConfig
from gradband.attack.config import BaselineConfig
from gradband.cli.main import main
from gradband.defence.config import DefenceConfig
from gradband.errors import ConfigError, MapError
from gradband.experiments.pipeline import job_maps
from gradband.experiments.sweep import run_sweep, sweep_summary
from gradband.experiments.sweep_config import (
    Execution,
    SweepConfig,
    expand_jobs,
    load_sweep_config,
    map_uid,
    resolve_map_files,
    to_toml,
)
from gradband.report.markdown import structure_findings, write_report
from gradband.report.queries import per_kind_table
from gradband.world.map_files import load_map, save_map
from gradband.world.maps import GridMap, bfs_distance, parse_rows
from gradband.world.movingai import (
    BENCHMARK_DIR,
    choose_endpoints,
    endpoint_pairs,
    largest_component,
    map_kind,
    map_pair,
    to_movingai_text,
)
from store_rows import AGENT, MAP

MOVINGAI = BENCHMARK_DIR  # shipped inside the package

TXT_ROWS = [
    "S.....",
    "..#...",
    "..#.#.",
    "....#.",
    ".#....",
    ".....G",
]
MAZE_ROWS = [
    "......",
    ".####.",
    "......",
    ".####.",
    "......",
    "......",
]
ROOM_ROWS = [  # 5 high x 8 wide
    "S..#....",
    "...#....",
    "........",
    "...#....",
    "...#...G",
]
FILES = {"random-6-6-10.txt": ("random", (6, 6)), "maze-6-6-1.map": ("maze", (6, 6)), "room-5-8.json": ("room", (5, 8))}


def make_map_dir(root: Path) -> Path:
    d = root / "maps"
    d.mkdir()
    save_map(parse_rows(TXT_ROWS), d / "random-6-6-10.txt")
    maze = GridMap(np.array([[c == "#" for c in r] for r in MAZE_ROWS]), (0, 0), (5, 5))
    (d / "maze-6-6-1.map").write_text(to_movingai_text(maze))
    save_map(parse_rows(ROOM_ROWS), d / "room-5-8.json")
    (d / "README.md").write_text("# my maps\n")
    (d / "maze-6-6-1.map.scen").write_text("version 1\n")
    return d


def tiny_config(map_dir: Path, **changes: Any) -> SweepConfig:
    config = SweepConfig(
        map_files=(str(map_dir),),
        presets=("perceptive",),
        pairs_per_map=2,
        maps_per_job=8,
        train=TrainConfig(max_seconds=6.0, max_updates=400),
        defence=DefenceConfig(max_seconds=3.0, max_updates=30),
        baseline=BaselineConfig(exhaustive_sample=10),
        execution=Execution(workers=1, max_retries=0),
    )
    return dataclasses.replace(config, **changes)


# ---------------------------------------------------------------------------------------------
# One real sweep over the map set, then the report
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, SweepConfig]:
    root = tmp_path_factory.mktemp("mapset")
    map_dir = make_map_dir(root)
    config = tiny_config(map_dir)
    run = root / "run"
    run_sweep(config, run, progress=False)
    return map_dir, run, config


def query(run: Path, sql: str) -> list[sqlite3.Row]:
    con = sqlite3.connect(run / "results.sqlite")
    con.row_factory = sqlite3.Row
    try:
        return list(con.execute(sql))
    finally:
        con.close()


def test_sweep_runs_every_map_of_the_set(swept: tuple[Path, Path, SweepConfig]) -> None:
    map_dir, run, config = swept
    summary = sweep_summary(run)
    assert (summary.done, summary.failed, summary.total) == (2, 0, 2)  # one job per shape
    jobs = query(run, "SELECT job_id, size, n_maps, error FROM jobs ORDER BY job_id")
    assert [(j["job_id"], j["size"], j["n_maps"]) for j in jobs] == [
        ("files-h5w8-perceptive-s0-c000", 0, 2),
        ("files-h6w6-perceptive-s0-c000", 0, 4),
    ]
    maps = query(run, "SELECT * FROM maps ORDER BY file, pair")
    assert len(maps) == 3 * 2
    for name, (kind, shape) in FILES.items():
        entries = [m for m in maps if Path(m["file"]).name == name]
        assert [m["pair"] for m in entries] == [0, 1]
        assert all(m["kind"] == kind and (m["height"], m["width"]) == shape for m in entries)
        assert all(Path(m["file"]) == (map_dir / name).resolve() for m in entries)
        ends = [((m["start_x"], m["start_y"]), (m["goal_x"], m["goal_y"])) for m in entries]
        assert ends[0] != ends[1]  # two entries per map, with different endpoints
        assert entries[1]["map_uid"] == entries[0]["map_uid"] + "-p1"
        assert entries[1]["name"].endswith(":pair1")
        # The stored endpoints are those the job used (the agents' shortest path agrees).
        gm0 = load_map(map_dir / name)
        assert ends[0] == (gm0.start, gm0.goal)
    txt = next(m for m in maps if m["file"].endswith(".txt") and m["pair"] == 0)
    assert (txt["start_x"], txt["start_y"], txt["goal_x"], txt["goal_y"]) == (0, 0, 5, 5)  # the file's S and G
    # Every stage produced rows for every map entry.
    for table in ("agents", "attacks", "defences"):
        uids = {r["map_uid"] for r in query(run, f"SELECT map_uid FROM {table}")}
        assert uids == {m["map_uid"] for m in maps}, table
    cdg = query(
        run,
        "SELECT a.n_examples, m.height, m.width FROM attacks a JOIN maps m USING(job_id, map_uid) WHERE a.source='cdg'",
    )
    assert all(r["n_examples"] == (r["height"] - 1) + (r["width"] - 1) for r in cdg)


def test_report_groups_a_map_set_run_per_map_and_per_kind(swept: tuple[Path, Path, SweepConfig]) -> None:
    _, run, _ = swept
    text = write_report(run).read_text()
    per_map = text.split("## Per map\n", 1)[1].split("## Per map kind", 1)[0]
    table = [ln for ln in per_map.splitlines() if ln.startswith("| file-")]
    assert len(table) == 3 * 2  # every map, both pairs
    for name, (kind, (h, w)) in FILES.items():
        rows = [ln for ln in table if f"| {name} |" in ln]
        assert len(rows) == 2, name
        assert all(f"| {kind} | {h} x {w} |" in ln for ln in rows)
    kinds = text.split("## Per map kind\n", 1)[1]
    for kind in ("random", "maze", "room"):
        assert f"\n| {kind} | perceptive | 2 |" in kinds
    assert "Structured (maze, room) against random maps" in kinds
    assert "- perceptive: " in kinds
    assert "| map set | perceptive |" in text  # the headline names the run's maps, not "N = 0"
    assert not [line for line in text.splitlines() if line.startswith("| 0 |")]  # nor does any other table
    with open(run / "report" / "per_map.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6 and {r["kind"] for r in rows} == {"random", "maze", "room"}
    assert {r["well_trained"] for r in rows} <= {"true", "false"}  # a boolean column (data dictionary)
    assert all("." not in r["pair"] + r["height"] + r["seed"] for r in rows)
    from gradband.report.columns import REPORT_COLUMNS

    assert list(rows[0]) == [c.name for c in REPORT_COLUMNS["per_map"]]
    with open(run / "report" / "per_kind.csv", newline="") as fh:
        kinds = list(csv.DictReader(fh))
    assert kinds and list(kinds[0]) == [c.name for c in REPORT_COLUMNS["per_kind"]]


def test_a_random_map_run_has_no_per_map_section(tmp_path: Path) -> None:
    from gradband.experiments.store import ResultStore
    from gradband.experiments.sweep_config import JobSpec
    from gradband.report.markdown import map_set_markdown
    from gradband.report.queries import connect as _connect
    from gradband.report.queries import is_map_set_run, per_map_table

    spec = JobSpec("n8-blind-d0.1-s0-c000", 8, "blind", 0.1, 0, 0, (0,))
    with ResultStore(tmp_path / "results.sqlite") as store:
        store.write_job(
            spec,
            1.0,
            {
                "maps": [{**MAP, "map_uid": "m"}],
                "agents": [{**AGENT, "map_uid": "m", "well_trained": 1}],
            },
        )
    con = _connect(tmp_path)
    try:
        assert not is_map_set_run(con) and per_map_table(con) == []
    finally:
        con.close()
    assert map_set_markdown([], []) == []


# ---------------------------------------------------------------------------------------------
# The structured-vs-random sentence comes from the numbers
# ---------------------------------------------------------------------------------------------
def _row(kind: str, cdg: float | None, rnd: float | None, well: int = 1, preset: str = "blind") -> dict[str, Any]:
    return {
        "kind": kind,
        "preset": preset,
        "well_trained": well,
        "cdg_precision": cdg,
        "random_precision": rnd,
        "gb_immune": None,
    }


def test_structure_finding_is_computed_from_the_data() -> None:
    rows = [
        _row("maze", 0.9, 0.5),
        _row("room", 0.7, 0.5),
        _row("random", 0.6, 0.5),
        _row("random", 0.4, 0.3),
        _row("maze", 0.0, 1.0, well=0),
    ]  # not well trained: left out
    (sentence,) = structure_findings(rows)
    assert sentence.startswith(
        "blind: on structured maps (maze, room; 2 map entries) CDG beats random baffles by +30.0 points"
    )
    assert "CDG ahead on 2 of 2" in sentence
    assert "on random maps (2 map entries) CDG beats random baffles by +10.0 points" in sentence
    assert "larger on structured maps (+20.0 points)" in sentence
    swapped = [
        _row(
            "random" if r["kind"] != "random" else "maze", r["cdg_precision"], r["random_precision"], r["well_trained"]
        )
        for r in rows
    ]
    (sentence,) = structure_findings(swapped)
    assert "smaller on structured maps (-20.0 points)" in sentence
    worse = [_row("maze", 0.2, 0.6), _row("random", 0.5, 0.5)]
    (sentence,) = structure_findings(worse)
    assert "trails random baffles by 40.0 points" in sentence and "ties with random baffles" in sentence
    (sentence,) = structure_findings([_row("random", 0.5, 0.2), _row("maze", None, 0.2)])
    assert "no structured (maze, room) map entry" in sentence and "cannot be compared" in sentence
    kinds = per_kind_table(rows)
    maze = next(k for k in kinds if k["kind"] == "maze")
    assert (maze["entries"], maze["well_trained"], maze["paired"]) == (2, 1, 1)
    assert math.isclose(maze["cdg_minus_random"], 0.4)
    assert [k["kind"] for k in kinds] == ["random", "maze", "room"]


# ---------------------------------------------------------------------------------------------
# Jobs: files grouped by shape, pairs as entries
# ---------------------------------------------------------------------------------------------
def test_expand_jobs_groups_files_by_shape_and_pairs(tmp_path: Path) -> None:
    map_dir = make_map_dir(tmp_path)
    files = resolve_map_files(tiny_config(map_dir))
    assert [Path(f).name for f in files] == ["maze-6-6-1.map", "random-6-6-10.txt", "room-5-8.json"]  # no README/.scen
    jobs = expand_jobs(tiny_config(map_dir, maps_per_job=3, presets=("perceptive", "blind"), seeds=(0, 1)))
    assert [j.job_id for j in jobs[:6]] == [
        "files-h5w8-perceptive-s0-c000",
        "files-h5w8-blind-s0-c000",
        "files-h6w6-perceptive-s0-c000",
        "files-h6w6-blind-s0-c000",
        "files-h6w6-perceptive-s0-c001",
        "files-h6w6-blind-s0-c001",
    ]
    assert len(jobs) == 12 and jobs[6].job_id == "files-h5w8-perceptive-s1-c000"
    for job in jobs:
        shapes = {FILES[Path(f).name][1] for f in job.map_files}
        assert len(shapes) == 1 and job.size == 0
        assert len(job.pairs) == len(job.map_files) == len(job.map_indices)
    h6 = [j for j in jobs if j.job_id.startswith("files-h6w6-perceptive-s0")]
    entries = [(Path(f).name, k) for j in h6 for f, k in zip(j.map_files, j.pairs)]
    assert entries == [("maze-6-6-1.map", 0), ("maze-6-6-1.map", 1), ("random-6-6-10.txt", 0), ("random-6-6-10.txt", 1)]
    assert [map_uid(h6[0], i) for i in range(3)] == [
        "file-maze-6-6-1-m0000",
        "file-maze-6-6-1-m0000-p1",
        "file-random-6-6-10-m0001",
    ]
    # Both presets' jobs name the same entries; one pair per file by default.
    assert [j.pairs for j in expand_jobs(tiny_config(map_dir, pairs_per_map=1))] == [(0,), (0, 0)]


def test_job_maps_gives_each_pair_its_own_endpoints(tmp_path: Path) -> None:
    map_dir = make_map_dir(tmp_path)
    path = str(map_dir / "maze-6-6-1.map")
    maps = job_maps(0, 0.0, 0, (0, 0, 0), (path, path, path), (0, 1, 2))
    assert [gm.name for gm in maps] == ["maze-6-6-1:farthest", "maze-6-6-1:pair1", "maze-6-6-1:pair2"]
    assert len({(gm.start, gm.goal) for gm in maps}) == 3
    assert all(np.array_equal(gm.obstacles, maps[0].obstacles) and gm.is_solvable() for gm in maps)
    assert job_maps(0, 0.0, 0, (0,), (path,)) == maps[:1]  # no pairs: pair 0


# ---------------------------------------------------------------------------------------------
# The pair rule and the kind rule
# ---------------------------------------------------------------------------------------------
def test_endpoint_pairs_follow_the_documented_rule() -> None:
    gm = parse_rows(TXT_ROWS)
    pairs = endpoint_pairs(gm.obstacles, 6, (gm.start, gm.goal))
    assert pairs == endpoint_pairs(gm.obstacles, 6, (gm.start, gm.goal))  # deterministic
    assert pairs[0] == (gm.start, gm.goal) and len(set(pairs)) == 6
    a, b = choose_endpoints(gm.obstacles)
    diameter = int(bfs_distance(gm.free, a)[b[1], b[0]])
    comp = largest_component(gm.obstacles)
    for s, g in pairs[1:]:
        assert comp[s[1], s[0]] and comp[g[1], g[0]]
        assert bfs_distance(gm.free, s)[g[1], g[0]] >= math.ceil(diameter / 2)
    assert endpoint_pairs(gm.obstacles, 1) == [(a, b)]  # pair 0 defaults to the farthest rule
    assert endpoint_pairs(gm.obstacles, 3, (gm.start, gm.goal))[:3] == pairs[:3]  # a prefix
    moved = map_pair(gm, 2)
    assert (moved.start, moved.goal) == pairs[2] and moved.name.endswith(":pair2")
    assert map_pair(gm, 0) is gm


def test_endpoint_pairs_refuse_a_component_too_small() -> None:
    obs = np.ones((3, 4), dtype=bool)
    obs[1, 1:3] = False  # two free cells: only two ordered pairs exist
    assert len(endpoint_pairs(obs, 2)) == 2
    with pytest.raises(MapError, match="cannot find 3 distinct start/destination pairs"):
        endpoint_pairs(obs, 3)


@pytest.mark.parametrize(
    ("name", "kind"),
    [
        ("random-32-32-10.map", "random"),
        ("maze-32-32-2.map", "maze"),
        ("room-32-32-4.map", "room"),
        ("empty-32-32.map", "empty"),
        ("den312d.map", "other"),
        ("/x/Maze-big.txt", "maze"),
        ("mazes.json", "other"),
        ("random.npz", "random"),
    ],
)
def test_map_kind_is_the_name_prefix(name: str, kind: str) -> None:
    assert map_kind(name) == kind


# ---------------------------------------------------------------------------------------------
# Configuration and command line
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [0, -1, "2", 1.5, True])
def test_pairs_per_map_must_be_a_positive_integer(tmp_path: Path, value: object) -> None:
    with pytest.raises(ConfigError, match="key 'pairs_per_map': expected an integer >= 1"):
        load_sweep_config(None, {"map_files": [str(tmp_path)], "pairs_per_map": value})


def test_pairs_per_map_needs_map_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="key 'pairs_per_map': 2 pairs apply to map files only"):
        load_sweep_config(None, {"pairs_per_map": 2}, overrides_source="command line")
    toml = tmp_path / "sweep.toml"
    toml.write_text("pairs_per_map = 3\n")
    with pytest.raises(ConfigError, match=f"{toml}: key 'pairs_per_map'"):
        load_sweep_config(toml)


def test_map_set_config_round_trips_through_toml(tmp_path: Path) -> None:
    map_dir = make_map_dir(tmp_path)
    toml = tmp_path / "sweep.toml"
    toml.write_text(f'map_files = ["{map_dir}", "{map_dir}/*.map"]\npairs_per_map = 3\n')
    config = load_sweep_config(toml)
    assert config.pairs_per_map == 3 and config.map_files == (str(map_dir), f"{map_dir}/*.map")
    again = tmp_path / "again.toml"
    again.write_text(to_toml(config))
    assert load_sweep_config(again) == config
    assert len(resolve_map_files(config)) == 3  # the directory and the glob overlap


def test_map_sets_that_find_no_map_are_refused(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "README.md").write_text("nothing here\n")
    with pytest.raises(ConfigError, match="key 'map_files': directory .* holds no map file"):
        expand_jobs(SweepConfig(map_files=(str(empty),)))
    with pytest.raises(ConfigError, match="key 'map_files': pattern .* matches no map file"):
        expand_jobs(SweepConfig(map_files=(str(empty / "*"),)))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "broken.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n")
    with pytest.raises(ConfigError, match="key 'map_files': .*broken.map: header says height 2 but 1 map row"):
        expand_jobs(SweepConfig(map_files=(str(bad),)))


def test_cli_maps_option_runs_a_map_set(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    map_dir = make_map_dir(tmp_path)
    run = tmp_path / "run"
    common = ["--presets", "blind", "--workers", "1", "--quiet", "--job-fn", "fake_jobs:fake_job"]
    assert main(["sweep", "--out", str(run), "--maps", str(map_dir), "--pairs-per-map", "2", *common]) == 0
    assert "2 of 2 job(s) done" in capsys.readouterr().out
    saved = tomllib.loads((run / "config.toml").read_text())
    assert saved["map_files"] == [str(map_dir)] and saved["pairs_per_map"] == 2
    # --maps-glob is the same option; a broken map stops the run before any work.
    run2 = tmp_path / "run2"
    assert main(["sweep", "--out", str(run2), "--maps-glob", str(map_dir / "*.json"), *common]) == 0
    assert tomllib.loads((run2 / "config.toml").read_text())["map_files"] == [str(map_dir / "*.json")]
    (map_dir / "zz.map").write_text("type octile\nheight 2\n")
    run3 = tmp_path / "run3"
    assert main(["sweep", "--out", str(run3), "--maps", str(map_dir), *common]) == 2
    assert "zz.map" in capsys.readouterr().err and not run3.exists()


def test_the_shipped_maps_make_one_job_per_shape_and_preset() -> None:
    jobs = expand_jobs(SweepConfig(map_files=(str(MOVINGAI),)))
    assert [j.job_id for j in jobs] == [
        f"files-{shape}-{preset}-s0-c000"
        for shape in ("h32w32", "h64w64", "h81w65")
        for preset in ("perceptive", "blind")
    ]
    assert [len(j.map_files) for j in jobs] == [6, 6, 2, 2, 1, 1]
    assert Path(jobs[-1].map_files[0]).name == "den312d.map"
