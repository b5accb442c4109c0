"""Tests of gradband.world.maps: generation, GridMap validation, file formats, BFS distances.

Small maps are written as ASCII rows (``.`` free, ``#`` obstacle, ``S`` start, ``G`` goal).
"""

from __future__ import annotations

import gc
import json
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, reject, settings
from hypothesis import strategies as st

from gradband.errors import MapError
from gradband.world.map_files import load_map, save_map
from gradband.world.maps import (
    MAX_SIZE,
    MOVES_4,
    MOVES_8,
    GridMap,
    bfs_distance,
    generate_maps,
    generate_random_map,
    moves_for,
    parse_rows,
)

#: Hypothesis settings shared by the property tests (moderate counts: the suite must stay fast).
PROPS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

SMALL = ["S.#", "...", "#.G"]

#: Pinned output of the generator: guards cross-machine / cross-version determinism (PCG64).
PINNED_SEED_DIGEST = (20, 0.2, 1, "b1b06f17efdc77e81bff389a48aeeb4a3be34dc801923d72006d470a8cf701d9")
PINNED_TEXT = (6, 0.3, 7)


def ref_bfs(free: np.ndarray, source: tuple[int, int], moves: tuple[tuple[int, int], ...]) -> np.ndarray:
    """Textbook BFS with a deque: distance from ``source`` (x, y) over free cells, -1 elsewhere."""
    h, w = free.shape
    dist = np.full((h, w), -1, dtype=np.int32)
    sx, sy = source
    if not free[sy, sx]:
        return dist
    dist[sy, sx] = 0
    queue = deque([(sx, sy)])
    while queue:
        x, y = queue.popleft()
        for dx, dy in moves:
            nx, ny = x + dx, y + dy
            if 0 <= nx < w and 0 <= ny < h and free[ny, nx] and dist[ny, nx] < 0:
                dist[ny, nx] = dist[y, x] + 1
                queue.append((nx, ny))
    return dist


# Map sizes (height, width), square and rectangular, with at least two cells.
sizes = st.tuples(st.integers(1, 14), st.integers(1, 14)).filter(lambda hw: hw[0] * hw[1] >= 2)
densities = st.floats(0.0, 0.35, allow_nan=False)
seeds = st.integers(0, 2**32 - 1)


def random_map(hw: tuple[int, int], density: float, seed: int) -> GridMap:
    try:
        return generate_random_map(hw, density, seed)
    except MapError:  # tiny corridors at high density: no solvable draw in the tries allowed
        reject()
        raise  # unreachable


# ---------------------------------------------------------------------------------------------
# Generator
# ---------------------------------------------------------------------------------------------
@PROPS
@given(hw=sizes, density=densities, seed=seeds, conn=st.sampled_from([4, 8]))
def test_generator_deterministic_free_endpoints_and_solvable(
    hw: tuple[int, int], density: float, seed: int, conn: int
) -> None:
    try:
        gm = generate_random_map(hw, density, seed, connectivity=conn)
    except MapError:
        reject()
    again = generate_random_map(hw, density, seed, connectivity=conn)
    assert gm == again and gm.digest() == again.digest()
    assert np.array_equal(gm.obstacles, again.obstacles)
    assert gm.shape == hw
    h, w = hw
    assert gm.start == (0, 0) and gm.goal == (w - 1, h - 1)
    assert not gm.obstacles[0, 0] and not gm.obstacles[h - 1, w - 1]
    assert gm.is_solvable(conn)
    assert gm.shortest_path_length(conn) >= 1


def test_generator_pinned_digest() -> None:
    size, density, seed, digest = PINNED_SEED_DIGEST
    gm = generate_random_map(size, density, seed)
    assert gm.digest() == digest
    assert hash(gm) == hash(generate_random_map(size, density, seed))


def test_generator_pinned_text() -> None:
    size, density, seed = PINNED_TEXT
    assert generate_random_map(size, density, seed).to_rows() == [
        "S..#..",
        "#....#",
        "#.....",
        "..##.#",
        "#.....",
        ".###.G",
    ]


def test_generator_different_seeds_differ() -> None:
    digests = {generate_random_map(15, 0.2, s).digest() for s in range(10)}
    assert len(digests) == 10


def test_generator_custom_endpoints() -> None:
    gm = generate_random_map((7, 9), 0.3, seed=3, start=(8, 0), goal=(0, 6))
    assert gm.start == (8, 0) and gm.goal == (0, 6)
    assert not gm.obstacles[0, 8] and not gm.obstacles[6, 0]
    assert gm.is_solvable()


def test_generator_zero_density_is_empty() -> None:
    gm = generate_random_map((3, 8), 0.0, seed=5)
    assert not gm.obstacles.any()
    assert gm.shortest_path_length() == 2 + 7


def test_generator_impossible_request_bounded_retries() -> None:
    with pytest.raises(MapError, match=r"no solvable 30 x 30 map at density 0.95 in 3 tries"):
        generate_random_map(30, 0.95, seed=0, max_tries=3)


@pytest.mark.parametrize("size", [0, -1, MAX_SIZE + 1, (0, 5), (5, 0), (1, MAX_SIZE + 1), 1, (1, 1)])
def test_generator_bad_size(size: int | tuple[int, int]) -> None:
    with pytest.raises(MapError, match="map size"):
        generate_random_map(size, 0.1)


@pytest.mark.parametrize("density", [-0.1, 1.0, 1.5, float("nan")])
def test_generator_bad_density(density: float) -> None:
    with pytest.raises(MapError, match="density"):
        generate_random_map(10, density)


def test_generator_bad_endpoints_and_tries() -> None:
    with pytest.raises(MapError, match="max_tries"):
        generate_random_map(10, 0.1, max_tries=0)
    with pytest.raises(MapError, match="start"):
        generate_random_map(10, 0.1, start=(10, 0))
    with pytest.raises(MapError, match="goal"):
        generate_random_map(10, 0.1, goal=(-1, 3))
    with pytest.raises(MapError, match="same cell"):
        generate_random_map(10, 0.1, start=(4, 4), goal=(4, 4))


def test_generate_maps_deterministic_and_distinct() -> None:
    a = generate_maps(12, 6, density=0.2, seed=11)
    b = generate_maps(12, 6, density=0.2, seed=11)
    assert len(a) == 6 and a == b
    assert len({m.digest() for m in a}) == 6
    c = generate_maps(12, 6, density=0.2, seed=12)
    assert [m.digest() for m in a] != [m.digest() for m in c]
    for m in generate_maps((5, 8), 4, density=0.3, seed=0, connectivity=8):
        assert m.shape == (5, 8) and m.is_solvable(8)


# ---------------------------------------------------------------------------------------------
# GridMap validation and with_obstacles
# ---------------------------------------------------------------------------------------------
def test_gridmap_basics() -> None:
    gm = parse_rows(SMALL)
    assert gm.shape == (3, 3) and gm.width == 3 and gm.height == 3
    assert gm.start == (0, 0) and gm.goal == (2, 2)
    assert gm.obstacles[0, 2] and gm.obstacles[2, 0]  # indexed [y, x]
    assert gm.density == pytest.approx(2 / 9)
    assert np.array_equal(gm.free, ~gm.obstacles)
    assert gm.to_rows() == SMALL and gm.to_text() == "S.#\n...\n#.G\n"
    assert gm.shortest_path_length() == 4 and gm.shortest_path_length(8) == 2
    assert not gm.obstacles.flags.writeable
    with pytest.raises(ValueError):
        gm.obstacles[1, 1] = True


def test_gridmap_rectangular_orientation() -> None:
    gm = parse_rows(["S..#.", "#...G"])
    assert gm.shape == (2, 5) and gm.start == (0, 0) and gm.goal == (4, 1)
    assert gm.obstacles[0, 3] and gm.obstacles[1, 0] and gm.obstacles.sum() == 2


def test_gridmap_equality_ignores_name() -> None:
    a = parse_rows(SMALL)
    b = GridMap(a.obstacles, a.start, a.goal, name="other")
    assert a == b and hash(a) == hash(b)
    assert a != GridMap(a.obstacles, a.start, (1, 2))
    assert a != "not a map"


@pytest.mark.parametrize(
    ("obstacles", "start", "goal", "msg"),
    [
        (np.zeros((3,), bool), (0, 0), (1, 0), "2-D"),
        (np.zeros((2, 2, 2), bool), (0, 0), (1, 0), "2-D"),
        (np.zeros((3, 3), np.int64), (0, 0), (1, 0), "boolean"),
        (np.zeros((0, 3), bool), (0, 0), (1, 0), "outside"),
        (np.zeros((3, 3), bool), (3, 0), (1, 0), "start"),
        (np.zeros((3, 3), bool), (0, 0), (0, -1), "goal"),
        (np.zeros((3, 3), bool), (1, 1), (1, 1), "same cell"),
        (np.zeros((3, 3), bool), "ab", (1, 1), "pair"),
        (np.eye(3, dtype=bool), (0, 0), (1, 0), "start .* obstacle"),
    ],
)
def test_gridmap_rejects_bad_input(obstacles: np.ndarray, start: object, goal: object, msg: str) -> None:
    with pytest.raises(MapError, match=msg):
        GridMap(obstacles, start, goal)  # type: ignore[arg-type]


def test_with_obstacles_cells_and_mask() -> None:
    gm = parse_rows(SMALL)
    cells = gm.with_obstacles([(1, 1)], name="blocked")
    assert cells.obstacles[1, 1] and cells.name == "blocked"
    assert not gm.obstacles[1, 1]  # the original is untouched
    assert cells.start == gm.start and cells.goal == gm.goal
    mask = np.zeros(gm.shape, bool)
    mask[1, 1] = True
    assert gm.with_obstacles(mask) == cells
    assert gm.with_obstacles([]) == gm
    assert not cells.is_solvable()  # the map is cut in two; with_obstacles does not require a path


@pytest.mark.parametrize("cell", [(0, 0), (2, 2)])
def test_with_obstacles_refuses_start_or_goal(cell: tuple[int, int]) -> None:
    gm = parse_rows(SMALL)
    with pytest.raises(MapError, match="on an obstacle"):
        gm.with_obstacles([cell])
    mask = np.zeros(gm.shape, bool)
    mask[cell[1], cell[0]] = True
    with pytest.raises(MapError, match="on an obstacle"):
        gm.with_obstacles(mask)


def test_with_obstacles_mask_shape_and_bounds() -> None:
    gm = parse_rows(SMALL)
    with pytest.raises(MapError, match="mask has shape"):
        gm.with_obstacles(np.zeros((3, 4), bool))
    with pytest.raises(MapError, match="mask has shape"):
        gm.with_obstacles(np.zeros((9,), bool))
    with pytest.raises(MapError, match="outside"):
        gm.with_obstacles([(3, 0)])
    with pytest.raises(MapError, match="outside"):
        gm.with_obstacles([(0, -1)])


# ---------------------------------------------------------------------------------------------
# Round trips
# ---------------------------------------------------------------------------------------------
@PROPS
@given(hw=sizes, density=densities, seed=seeds, suffix=st.sampled_from([".txt", ".json", ".npz"]))
def test_round_trip(tmp_path: Path, hw: tuple[int, int], density: float, seed: int, suffix: str) -> None:
    gm = random_map(hw, density, seed)
    path = tmp_path / f"map{suffix}"
    assert save_map(gm, path) == path
    back = load_map(path)
    assert back == gm
    assert back.digest() == gm.digest()
    assert np.array_equal(back.obstacles, gm.obstacles) and back.obstacles.dtype == np.bool_
    assert back.start == gm.start and back.goal == gm.goal
    assert back.name == (gm.name if suffix == ".json" else "map")
    # Nothing but the file itself is left in the directory (atomic write, no temporaries).
    assert [p.name for p in tmp_path.iterdir()] == [path.name]
    path.unlink()


def test_round_trip_custom_endpoints_all_formats(tmp_path: Path) -> None:
    gm = parse_rows(["..#.G", ".#...", "S...#"])
    for suffix in (".txt", ".json", ".npz"):
        path = save_map(gm, tmp_path / "sub" / f"m{suffix}")
        assert load_map(path) == gm
    assert (tmp_path / "sub" / "m.txt").read_text() == "..#.G\n.#...\nS...#\n"
    doc = json.loads((tmp_path / "sub" / "m.json").read_text())
    assert doc["format"] == "gradband-map" and doc["version"] == 1
    assert (doc["width"], doc["height"], doc["start"], doc["goal"]) == (5, 3, [0, 2], [4, 0])


def test_parse_rows_tolerates_crlf_and_trailing_blank_lines() -> None:
    assert parse_rows(["S.#\r\n", "...\r\n", "#.G\r\n", "", "  "]) == parse_rows(SMALL)


# ---------------------------------------------------------------------------------------------
# Bad files: every MapError names the file (and the line for text)
# ---------------------------------------------------------------------------------------------
def _raises_naming(path: Path, *fragments: str) -> str:
    with pytest.raises(MapError) as info:
        load_map(path)
    msg = str(info.value)
    assert str(path) in msg, msg
    for frag in fragments:
        assert frag in msg, msg
    return msg


@pytest.mark.parametrize(
    ("text", "fragments"),
    [
        ("S..\n..\n..G\n", (":2:", "ragged row", "2 characters, expected 3")),
        ("S..\n...\n..G.\n", (":3:", "ragged row")),
        ("S.x\n..G\n", (":1:", "unknown symbol 'x'", "column 3")),
        ("S..\n.o.\n..G\n", (":2:", "unknown symbol 'o'", "column 2")),
        ("S. \n..G\n", (":1:", "unknown symbol ' '")),
        ("\n..\n", (":1:", "empty row")),
        ("", ("empty map",)),
        ("\n\n\n", ("empty map",)),
        ("...\n..G\n", ("no start ('S')",)),
        ("S..\n...\n", ("no destination ('G')",)),
        ("S.S\n..G\n", ("2 start symbols", "lines 1, 1")),
        ("S.G\n...\n..G\n", ("2 destination symbols", "lines 1, 3")),
        ("S#.\n##.\n..G\n", ("unreachable", "(2, 2)", "(0, 0)")),
    ],
)
def test_bad_text_file(tmp_path: Path, text: str, fragments: tuple[str, ...]) -> None:
    path = tmp_path / "bad.txt"
    path.write_text(text)
    _raises_naming(path, *fragments)


def test_text_file_not_utf8_missing_or_directory(tmp_path: Path) -> None:
    path = tmp_path / "bin.txt"
    path.write_bytes(b"S.\xff\n..G\n")
    _raises_naming(path, "UTF-8")
    _raises_naming(tmp_path / "absent.txt", "no such file")
    (tmp_path / "dir.txt").mkdir()
    _raises_naming(tmp_path / "dir.txt", "directory")
    _raises_naming(tmp_path / "absent.npz", "no such file")


def test_unknown_suffix(tmp_path: Path) -> None:
    path = tmp_path / "m.csv"
    path.write_text("S.G\n")
    _raises_naming(path, "unknown map format '.csv'")
    with pytest.raises(MapError, match="unknown map format"):
        save_map(parse_rows(SMALL), tmp_path / "m.bmp")
    assert not (tmp_path / "m.bmp").exists()


def _json(tmp_path: Path, doc: object) -> Path:
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return path


@pytest.mark.parametrize(
    ("doc", "fragments"),
    [
        ({"rows": SMALL, "width": 5}, ("'width' is 5 but the rows give 3",)),
        ({"rows": SMALL, "height": 2}, ("'height' is 2",)),
        ({"rows": SMALL, "start": [1, 0]}, ("'start' is [1, 0]",)),
        ({"rows": SMALL, "goal": [0, 2]}, ("'goal'",)),
        ({"rows": ["S.#", "..", "#.G"]}, ("row:2:", "ragged row")),
        ({"rows": ["S.#", "..?", "#.G"]}, ("row:2:", "unknown symbol '?'")),
        ({"rows": []}, ("empty map",)),
        ({"rows": "S.G"}, ("'rows' must be a list of strings",)),
        ({"rows": ["S.G", 3]}, ("'rows' must be a list of strings",)),
        ({"cells": SMALL}, ("'rows' must be a list of strings",)),
        ({"format": "other", "rows": SMALL}, ("unknown format 'other'",)),
        ([1, 2], ("expected a JSON object",)),
        ('{"rows": [', ("invalid JSON at line 1",)),
    ],
)
def test_bad_json_file(tmp_path: Path, doc: object, fragments: tuple[str, ...]) -> None:
    _raises_naming(_json(tmp_path, doc), *fragments)


def test_json_minimal_document_loads(tmp_path: Path) -> None:
    gm = load_map(_json(tmp_path, {"rows": SMALL}))
    assert gm == parse_rows(SMALL) and gm.name == "bad"


def _npz(tmp_path: Path, **arrays: np.ndarray) -> Path:
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)  # type: ignore[arg-type]
    return path


GOOD_OBS = np.array([[0, 0, 1], [0, 0, 0], [1, 0, 0]], dtype=bool)
S0 = np.array([0, 0])
G2 = np.array([2, 2])


@pytest.mark.parametrize(
    ("arrays", "fragments"),
    [
        ({"obstacles": GOOD_OBS.astype(np.int8), "start": S0, "goal": G2}, ("dtype bool", "int8")),
        ({"obstacles": GOOD_OBS.astype(np.float32), "start": S0, "goal": G2}, ("dtype bool",)),
        ({"obstacles": GOOD_OBS.ravel(), "start": S0, "goal": G2}, ("2-D", "(9,)")),
        ({"obstacles": GOOD_OBS[None], "start": S0, "goal": G2}, ("2-D", "(1, 3, 3)")),
        ({"obstacles": np.zeros((0, 3), bool), "start": S0, "goal": G2}, ("non-empty",)),
        ({"obstacles": GOOD_OBS, "start": np.array([0, 0, 0]), "goal": G2}, ("'start' must be 2 integers",)),
        ({"obstacles": GOOD_OBS, "start": S0, "goal": np.array([2.0, 2.0])}, ("'goal' must be 2 integers", "float64")),
        ({"obstacles": GOOD_OBS, "start": S0}, ("missing array(s) goal",)),
        ({"grid": GOOD_OBS}, ("missing array(s) obstacles, start, goal",)),
        ({"obstacles": GOOD_OBS, "start": np.array([2, 0]), "goal": G2}, ("start (2, 0) is on an obstacle",)),
        ({"obstacles": GOOD_OBS, "start": S0, "goal": np.array([3, 2])}, ("goal (3, 2) outside",)),
        (
            {"obstacles": GOOD_OBS | np.eye(3, k=1, dtype=bool) | np.eye(3, k=-1, dtype=bool), "start": S0, "goal": G2},
            ("unreachable",),
        ),
    ],
)
def test_bad_npz_file(tmp_path: Path, arrays: dict[str, np.ndarray], fragments: tuple[str, ...]) -> None:
    _raises_naming(_npz(tmp_path, **arrays), *fragments)


def test_npz_good_arrays_load(tmp_path: Path) -> None:
    gm = load_map(_npz(tmp_path, obstacles=GOOD_OBS, start=S0.astype(np.int32), goal=G2.astype(np.uint8)))
    assert gm == parse_rows(SMALL)


def test_npy_payload_in_npz(tmp_path: Path) -> None:
    path = tmp_path / "single.npz"
    with path.open("wb") as fh:
        np.save(fh, GOOD_OBS)
    _raises_naming(path, "single .npy array")


def test_npz_pickled_object_and_garbage(tmp_path: Path) -> None:
    path = tmp_path / "obj.npz"
    np.savez(path, obstacles=np.array([None, 1], dtype=object), start=S0, goal=G2)
    _raises_naming(path, "not a readable .npz")
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"PK\x03\x04 this is not a zip archive")
    _raises_naming(garbage, "not a readable .npz")
    gc.collect()  # a leaked file handle would surface here as an unraisable ResourceWarning


# ---------------------------------------------------------------------------------------------
# BFS distances
# ---------------------------------------------------------------------------------------------
def _random_free(rng: np.random.Generator, h: int, w: int, density: float) -> np.ndarray:
    return rng.random((h, w)) >= density


def test_moves_order() -> None:
    assert moves_for(4) == MOVES_4 == ((0, -1), (1, 0), (0, 1), (-1, 0))
    assert moves_for(8) == MOVES_8 and MOVES_8[:4] == MOVES_4 and len(set(MOVES_8)) == 8
    with pytest.raises(ValueError, match="connectivity"):
        moves_for(6)


@settings(max_examples=60, deadline=None)
@given(
    h=st.integers(1, 12),
    w=st.integers(1, 12),
    density=st.floats(0.0, 0.6),
    seed=seeds,
    conn=st.sampled_from([4, 8]),
)
def test_bfs_matches_reference(h: int, w: int, density: float, seed: int, conn: int) -> None:
    rng = np.random.default_rng(seed)
    free = _random_free(rng, h, w, density)
    src = (int(rng.integers(w)), int(rng.integers(h)))  # may be an obstacle: all -1 then
    got = bfs_distance(free, src, conn)
    assert got.dtype == np.int32 and got.shape == (h, w)
    assert np.array_equal(got, ref_bfs(free, src, moves_for(conn)))


@settings(max_examples=20, deadline=None)
@given(seed=seeds, conn=st.sampled_from([4, 8]))
def test_bfs_batch_matches_reference(seed: int, conn: int) -> None:
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(1, 10)), int(rng.integers(1, 10))
    free = rng.random((2, 3, h, w)) >= 0.3
    srcs = np.stack([rng.integers(0, w, (2, 3)), rng.integers(0, h, (2, 3))], axis=-1)
    got = bfs_distance(free, srcs, conn)
    assert got.shape == (2, 3, h, w)
    moves = moves_for(conn)
    for i in range(2):
        for j in range(3):
            src = (int(srcs[i, j, 0]), int(srcs[i, j, 1]))
            assert np.array_equal(got[i, j], ref_bfs(free[i, j], src, moves))
    # One source broadcast to the whole batch.
    shared = bfs_distance(free, (0, 0), conn)
    for i in range(2):
        for j in range(3):
            assert np.array_equal(shared[i, j], ref_bfs(free[i, j], (0, 0), moves))


def test_bfs_hand_made() -> None:
    gm = parse_rows(["S.#.", "..#.", "...G"])
    assert gm.distance_field().tolist() == [
        [5, 4, -1, 2],
        [4, 3, -1, 1],
        [3, 2, 1, 0],
    ]
    assert gm.distance_field(8).tolist() == [
        [3, 3, -1, 2],
        [3, 2, -1, 1],
        [3, 2, 1, 0],
    ]
    assert bfs_distance(gm.free, (2, 0)).tolist() == [[-1] * 4] * 3  # source on an obstacle
    with pytest.raises(ValueError, match="2 dimensions"):
        bfs_distance(np.ones(4, bool), (0, 0))


def test_bfs_diagonal_squeeze() -> None:
    # 8-connectivity lets the robot pass between two diagonal obstacles (corner cutting, as in
    # the environment's 8-move option: a diagonal move is blocked only by its target cell).
    free = np.array([[True, False], [False, True]])
    assert bfs_distance(free, (1, 1), 8).tolist() == [[1, -1], [-1, 0]]
    assert bfs_distance(free, (1, 1), 4).tolist() == [[-1, -1], [-1, 0]]
