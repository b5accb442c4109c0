"""Tests of gradband.world.movingai: the MovingAI ``.map`` / ``.scen`` formats and the start /
destination rules.

The nine benchmark maps ship inside the package (:data:`gradband.world.movingai.BENCHMARK_DIR`),
so every test here runs on a clone.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from gradband.cli.main import main
from gradband.errors import MapError
from gradband.world.map_files import load_map, save_map
from gradband.world.maps import MAX_SIZE, GridMap, generate_random_map
from gradband.world.movingai import (
    BENCHMARK_DIR,
    benchmark_map,
    benchmark_names,
    choose_endpoints,
    largest_component,
    load_movingai,
    load_scen,
    parse_movingai,
    to_movingai_text,
)

MOVINGAI = BENCHMARK_DIR  # shipped inside the package

#: file -> (width, height, blocked cells, sha256 prefix from the README, 'farthest' start, goal).
#: Blocked counts were computed once from the files (@, O, T, W cells) and are hard-coded here.
SHIPPED: dict[str, tuple[int, int, int, str, tuple[int, int], tuple[int, int]]] = {
    "random-32-32-10.map": (32, 32, 102, "4240fddfa77d", (31, 31), (0, 0)),
    "random-32-32-20.map": (32, 32, 205, "8c5a83498ab9", (31, 31), (0, 0)),
    "random-64-64-10.map": (64, 64, 409, "b31c671228f8", (63, 62), (0, 0)),
    "random-64-64-20.map": (64, 64, 826, "0702bcc7df05", (63, 63), (0, 0)),
    "maze-32-32-2.map": (32, 32, 358, "5c549328775c", (28, 28), (5, 1)),
    "maze-32-32-4.map": (32, 32, 234, "7ff67aa59f71", (11, 21), (26, 1)),
    "room-32-32-4.map": (32, 32, 342, "f107fefbf63c", (29, 29), (1, 1)),
    "empty-32-32.map": (32, 32, 0, "5b11a28f65d0", (31, 31), (0, 0)),
    # Dragon Age level: 'height 81', 'width 65' -> 65 columns x 81 rows.
    "den312d.map": (65, 81, 2820, "1b3d72a35832", (64, 77), (59, 5)),
}


def movingai(rows: list[str], *, height: int | None = None, width: int | None = None) -> str:
    h = len(rows) if height is None else height
    w = len(rows[0]) if width is None and rows else (width or 0)
    return f"type octile\nheight {h}\nwidth {w}\nmap\n" + "".join(r + "\n" for r in rows)


def write(tmp: Path, text: str | bytes, name: str = "m.map") -> Path:
    path = tmp / name
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


# Hand-made map with a known answer. Two components: a 2 x 2 block (4 cells, first in (y, x)
# order) and an 8-cell corridor (3,0)-(3,1)-(3,2)-(4,2)-(5,2)-(5,1)-(5,0)-(6,0), the largest.
CORRIDOR = [
    "..@.@..",
    "..@.@.@",
    "@@@...@",
]


# ---------------------------------------------------------------------------------------------
# Shipped maps
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_map_loads_with_documented_size(name: str) -> None:
    width, height, blocked, sha, start, goal = SHIPPED[name]
    path = MOVINGAI / name
    assert hashlib.sha256(path.read_bytes()).hexdigest().startswith(sha), "file differs from the README's"
    gm = load_map(path)
    assert isinstance(gm, GridMap)
    assert (gm.width, gm.height) == (width, height)
    assert gm.shape == (height, width)
    assert int(gm.obstacles.sum()) == blocked
    assert (gm.start, gm.goal) == (start, goal)
    assert gm.name == f"{path.stem}:farthest"
    comp = largest_component(gm.obstacles)
    assert comp[start[1], start[0]] and comp[goal[1], goal[0]]
    assert gm.shortest_path_length() > 0


def test_den312d_is_65_wide_81_high() -> None:
    text = (MOVINGAI / "den312d.map").read_text().splitlines()
    assert text[1:3] == ["height 81", "width 65"]
    gm = load_movingai(MOVINGAI / "den312d.map")
    assert gm.obstacles.shape == (81, 65)
    # T (trees) and @ (out of bounds) are both blocked.
    body = "".join(text[4:])
    assert int(gm.obstacles.sum()) == body.count("T") + body.count("@")


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_map_round_trips(tmp_path: Path, name: str) -> None:
    gm = load_map(MOVINGAI / name)
    again = parse_movingai(to_movingai_text(gm), "round trip")
    assert np.array_equal(again, gm.obstacles)
    out = save_map(gm, tmp_path / name)
    back = load_map(out, start=gm.start, goal=gm.goal)
    assert back == gm
    # Files holding only '.' and '@' come back byte for byte.
    original = (MOVINGAI / name).read_text()
    if set("".join(original.splitlines()[4:])) <= set(".@"):
        assert out.read_text() == original


def test_the_package_ships_the_nine_maps_and_their_source() -> None:
    assert benchmark_names() == sorted(name.removesuffix(".map") for name in SHIPPED)
    assert "Sturtevant" in (BENCHMARK_DIR / "README.md").read_text()
    assert benchmark_map("maze-32-32-2", rule="corners") == load_movingai(MOVINGAI / "maze-32-32-2.map", rule="corners")
    with pytest.raises(MapError, match="not a shipped benchmark map; choose one of den312d"):
        benchmark_map("maze")


def test_shipped_corners_rule() -> None:
    gm = load_movingai(MOVINGAI / "maze-32-32-2.map", rule="corners")
    assert (gm.start, gm.goal) == ((1, 1), (31, 31))
    assert gm.name == "maze-32-32-2:corners"


# ---------------------------------------------------------------------------------------------
# Refusals: every bad file is one MapError line naming the file (and the line)
# ---------------------------------------------------------------------------------------------
BAD: dict[str, tuple[str | bytes, str]] = {
    "empty file": ("", "empty file"),
    "blank file": ("\n\n", "empty file"),
    "not a movingai map": ("this is not a MovingAI map\n", "m.map:1: expected 'type"),
    "missing type line": ("height 2\nwidth 2\nmap\n..\n..\n", "m.map:1: expected 'type"),
    "wrong type": ("type tile\nheight 2\nwidth 2\nmap\n..\n..\n", "m.map:1: map type 'tile'"),
    "missing height": ("type octile\nwidth 2\nmap\n..\n..\n", "m.map:3:"),
    "duplicate width": ("type octile\nwidth 2\nwidth 2\nmap\n..\n..\n", "m.map:3: expected 'height'"),
    "height not a number": ("type octile\nheight two\nwidth 2\nmap\n..\n..\n", "m.map:2: height must be an integer"),
    "height zero": ("type octile\nheight 0\nwidth 2\nmap\n", "m.map:2: height must be positive"),
    "height extra token": ("type octile\nheight 2 3\nwidth 2\nmap\n..\n..\n", "m.map:2: expected 'height <value>'"),
    "width negative": ("type octile\nheight 2\nwidth -2\nmap\n..\n..\n", "m.map:3: width must be positive"),
    "header cut short": ("type octile\nheight 2\n", "header ends at line 2"),
    "missing map line": ("type octile\nheight 2\nwidth 2\n..\n..\n", "m.map:4: expected 'map'"),
    "map line missing at end": ("type octile\nheight 2\nwidth 2\n", "m.map:4: expected 'map'"),
    "too few rows": (movingai(["..", ".."], height=3), "height 3 but 2 map row(s)"),
    "too many rows": (movingai(["..", "..", ".."], height=2), "height 2 but 3 map row(s)"),
    "no rows": ("type octile\nheight 2\nwidth 2\nmap\n", "height 2 but 0 map row(s)"),
    "row too short": (movingai(["...", ".."], width=3), "m.map:6: row has 2 characters, header says width 3"),
    "row too long": (movingai(["...", "...."], width=3), "m.map:6: row has 4 characters"),
    "unknown character": (movingai(["...", ".x."]), "m.map:6: unknown character 'x' at column 2"),
    "hash is not movingai": (movingai(["S..", "..#"]), "m.map:6: unknown character '#' at column 3"),
    "height above limit": (
        f"type octile\nheight {MAX_SIZE + 1}\nwidth 2\nmap\n",
        f"m.map:2: height {MAX_SIZE + 1} is above the limit {MAX_SIZE}",
    ),
    "width above limit": (
        f"type octile\nheight 2\nwidth {MAX_SIZE + 1}\nmap\n",
        f"m.map:3: width {MAX_SIZE + 1} is above the limit",
    ),
    "all blocked": (movingai(["@@", "TW"]), "no two connected free cells"),
    "single free cell": (movingai(["@.", "O@"]), "no two connected free cells"),
    "not utf-8": (b"type octile\nheight 1\nwidth 2\nmap\n.\xff\n", "not a UTF-8"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_map_refused(tmp_path: Path, case: str) -> None:
    text, fragment = BAD[case]
    path = write(tmp_path, text)
    with pytest.raises(MapError) as info:
        load_movingai(path)
    message = str(info.value)
    assert "\n" not in message
    assert str(path) in message
    assert fragment in message
    # The same refusal through load_map's suffix dispatch.
    with pytest.raises(MapError, match="m.map"):
        load_map(path)


@pytest.mark.parametrize("case", ["unknown character", "too few rows", "wrong type", "height above limit"])
def test_bad_map_one_line_cli_error(tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str) -> None:
    path = write(tmp_path, BAD[case][0])
    assert main(["map", "check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("gradband: error: ") and "m.map" in lines[0]


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(MapError, match="no such file"):
        load_movingai(tmp_path / "absent.map")
    (tmp_path / "dir.map").mkdir()
    with pytest.raises(MapError, match="is a directory"):
        load_movingai(tmp_path / "dir.map")


@pytest.mark.parametrize(
    ("kwargs", "fragment"),
    [
        ({"start": (0, 2)}, "start (0, 2) is on an obstacle"),
        ({"goal": (9, 0)}, "goal (9, 0) outside the 7 x 3 map"),
        ({"start": (3, 0), "goal": (3, 0)}, "same cell"),
        ({"start": (0, 0), "goal": (6, 0)}, "unreachable"),
        ({"start": "xy"}, "start must be a pair"),
        ({"rule": "nearest"}, "unknown start/destination rule 'nearest'"),
    ],
)
def test_bad_endpoints_refused(tmp_path: Path, kwargs: dict[str, object], fragment: str) -> None:
    path = write(tmp_path, movingai(CORRIDOR))
    with pytest.raises(MapError) as info:
        load_movingai(path, **kwargs)  # type: ignore[arg-type]
    assert fragment in str(info.value) and str(path) in str(info.value)


# ---------------------------------------------------------------------------------------------
# Start / destination rules
# ---------------------------------------------------------------------------------------------
def grid(rows: list[str]) -> np.ndarray:
    return np.array([[ch in "@OTW" for ch in r] for r in rows], dtype=bool)


def test_farthest_rule_known_answer(tmp_path: Path) -> None:
    obs = grid(CORRIDOR)
    comp = largest_component(obs)
    assert int(comp.sum()) == 8 and not comp[0, 0]  # the corridor, not the first-found 2 x 2 block
    # Double sweep: corridor's first cell (3, 0) -> farthest (6, 0) = a -> farthest (3, 0) = b.
    assert choose_endpoints(obs, "farthest") == ((6, 0), (3, 0))
    gm = load_movingai(write(tmp_path, movingai(CORRIDOR)))
    assert (gm.start, gm.goal, gm.name) == ((6, 0), (3, 0), "m:farthest")
    assert gm.shortest_path_length() == 7


def test_farthest_rule_tie_breaks_by_lowest_y_then_x() -> None:
    plus = grid(["@.@", "...", "@.@"])
    # From (1, 0): (0, 1), (2, 1) and (1, 2) all at distance 2 -> (0, 1); from it, (1, 0),
    # (2, 1) and (1, 2) at distance 2 -> (1, 0).
    assert choose_endpoints(plus) == ((0, 1), (1, 0))
    # Two equally large components: the one holding the lowest (y, x) cell wins.
    assert choose_endpoints(grid(["..@.."])) == ((1, 0), (0, 0))
    assert choose_endpoints(np.zeros((3, 3), dtype=bool)) == ((2, 2), (0, 0))


def test_corners_rule_known_answer() -> None:
    assert choose_endpoints(grid(CORRIDOR), "corners") == ((3, 0), (5, 2))
    assert choose_endpoints(np.zeros((4, 6), dtype=bool), "corners") == ((0, 0), (5, 3))


def test_eight_connectivity() -> None:
    diagonal = grid([".@", "@."])
    with pytest.raises(MapError, match="no two connected"):
        choose_endpoints(diagonal)
    assert choose_endpoints(diagonal, connectivity=8) == ((1, 1), (0, 0))


def test_given_endpoints(tmp_path: Path) -> None:
    path = write(tmp_path, movingai(CORRIDOR))
    gm = load_movingai(path, start=(0, 0), goal=(1, 1))
    assert (gm.start, gm.goal, gm.name) == ((0, 0), (1, 1), "m:given")
    # Only one given: the other is the farthest reachable cell from it.
    gm = load_movingai(path, start=(3, 1))
    assert (gm.start, gm.goal) == ((3, 1), (6, 0))
    gm = load_movingai(path, goal=(4, 2))
    assert (gm.start, gm.goal) == ((6, 0), (4, 2))  # (6, 0) at 4 steps, (3, 0) at 3


# ---------------------------------------------------------------------------------------------
# .scen
# ---------------------------------------------------------------------------------------------
SCEN = "version 1\n0\tm.map\t7\t3\t3\t0\t6\t0\t7\n1\tm.map\t7\t3\t0\t0\t1\t1\t1.41421356\n"


def test_scen_parsing(tmp_path: Path) -> None:
    scen = write(tmp_path, SCEN, "m.map.scen")
    entries = load_scen(scen)
    assert len(entries) == 2
    e = entries[1]
    assert (e.bucket, e.map, e.width, e.height, e.start, e.goal) == (1, "m.map", 7, 3, (0, 0), (1, 1))
    assert e.optimal == pytest.approx(1.41421356)
    # Space-separated rows are accepted too.
    spaced = write(tmp_path, "version 1.0\n0 m.map 7 3 3 0 6 0 7\n\n", "spaced.scen")
    assert load_scen(spaced)[0].goal == (6, 0)


def test_scen_picks_endpoints(tmp_path: Path) -> None:
    path = write(tmp_path, movingai(CORRIDOR))
    scen = write(tmp_path, SCEN, "m.map.scen")
    gm = load_movingai(path, scen=scen)
    assert (gm.start, gm.goal, gm.name) == ((3, 0), (6, 0), "m:scen0")
    gm = load_map(path, scen=scen, scen_row=1)
    assert (gm.start, gm.goal, gm.name) == ((0, 0), (1, 1), "m:scen1")
    # Explicit cells win over the scenario.
    assert load_movingai(path, scen=scen, start=(5, 0), goal=(5, 2)).start == (5, 0)


@pytest.mark.parametrize(
    ("text", "row", "fragment"),
    [
        ("0\tm.map\t7\t3\t3\t0\t6\t0\t7\n", 0, ":1: expected 'version 1'"),
        ("version\n", 0, ":1: expected 'version <number>'"),
        ("version one\n", 0, "version must be a number"),
        ("version 1\n0\tm.map\t7\t3\t3\t0\t6\n", 0, ":2: expected 9 fields"),
        ("version 1\n0\tm.map\t7\t3\t3\tzero\t6\t0\t7\n", 0, ":2: bucket, sizes and coordinates must be integers"),
        (SCEN, 2, "no scenario row 2 (the file has 2"),
        (SCEN, -1, "no scenario row -1"),
        ("version 1\n0\tm.map\t8\t3\t3\t0\t6\t0\t7\n", 0, "is for a 8 x 3 map, m.map is 7 x 3"),
        ("", 0, "expected 'version 1'"),
    ],
)
def test_bad_scen_refused(tmp_path: Path, text: str, row: int, fragment: str) -> None:
    path = write(tmp_path, movingai(CORRIDOR))
    scen = write(tmp_path, text, "bad.scen")
    with pytest.raises(MapError) as info:
        load_movingai(path, scen=scen, scen_row=row)
    message = str(info.value)
    assert "bad.scen" in message and fragment in message and "\n" not in message


# ---------------------------------------------------------------------------------------------
# Round trip and load_map / save_map dispatch
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(("size", "seed"), [((7, 12), 1), ((12, 7), 2), (9, 3)])
def test_round_trip_rectangular(tmp_path: Path, size: int | tuple[int, int], seed: int) -> None:
    gm = generate_random_map(size, density=0.3, seed=seed)
    text = to_movingai_text(gm)
    assert text.splitlines()[:4] == ["type octile", f"height {gm.height}", f"width {gm.width}", "map"]
    assert np.array_equal(parse_movingai(text, "x"), gm.obstacles)
    path = save_map(gm, tmp_path / "r.MAP")  # the suffix is case-insensitive
    assert path.read_text() == text
    back = load_map(path, start=gm.start, goal=gm.goal)
    assert back == gm and back.shape == gm.shape


def test_load_map_dispatch_by_suffix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = write(tmp_path, movingai(["S.G", "T.W", "..."]))  # S and G are terrain here
    gm = load_map(path)
    assert gm == load_movingai(path)
    assert gm.obstacles.tolist() == [[False, False, False], [True, False, True], [False, False, False]]
    assert load_map(path, rule="corners").start == (0, 0)
    # A .txt file with the same rows is the gradband text format, not MovingAI.
    txt = write(tmp_path, "S.G\n...\n", "m.txt")
    assert load_map(txt).start == (0, 0)
    assert main(["map", "check", str(path)]) == 0
    assert capsys.readouterr().out.startswith(f"OK {path}: 3 x 3")
