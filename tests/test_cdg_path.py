"""Tests of gradband.attack.cdg_path (CDG-path, ours): the fit follows the given greedy path, not
CDG's value descent; the paper's band and baffles follow; the agent's moves decide blocking."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.cdg_path import RIDGE_SAMPLES_PER_CELL, generate_path_examples, path_cells, path_fit_points
from gradband.attack.config import CDGConfig
from gradband.errors import ConfigError
from gradband.world.maps import bfs_distance, parse_rows

# An open 8 x 8 map: the stand-in critic (minus the BFS distance) rises towards the destination
# along the diagonal band, where CDG's descent goes; the "greedy path" below hugs the top row and
# the right column instead.
OPEN = ["S.......", "........", "........", "........", "........", "........", "........", ".......G"]
L_PATH = [(x, 0) for x in range(8)] + [(7, y) for y in range(1, 8)]


def test_fit_points_are_the_path_cells_not_the_descent() -> None:
    gm = parse_rows(OPEN)
    v = synthetic_value_map(gm)
    cdg = generate_examples(gm, v)
    res = generate_path_examples(gm, v, L_PATH)
    assert res.gradient.points.tolist() == [list(map(float, c)) for c in L_PATH]
    assert res.gradient.descent.stop_reason == "greedy_path"
    # CDG's descent stays near the diagonal; none of its fit points lies on the L-shaped path.
    assert not any(tuple(p) in set(L_PATH) for p in np.round(cdg.gradient.points[1:-1], 6).tolist())
    assert not np.array_equal(cdg.gradient.coefficients, res.gradient.coefficients)
    cdg_cells = [e.cells for e in cdg.examples]
    path_cells_ = [e.cells for e in res.examples]
    assert cdg_cells != path_cells_
    # The paper's 2 (N - 1) cross-sections, rows first, as CDG.
    assert [(e.kind, e.index) for e in res.examples] == [(e.kind, e.index) for e in cdg.examples]


def test_band_follows_the_path() -> None:
    """A staircase path far below the diagonal: every valid baffle cuts that staircase's side of the map."""
    gm = parse_rows(OPEN)
    stair = [(0, y) for y in range(8)] + [(x, 7) for x in range(1, 8)]  # down the left, along the bottom
    res = generate_path_examples(gm, synthetic_value_map(gm), stair)
    on = [bool(set(e.cells) & set(stair)) for e in res.examples if e.category == "valid"]
    assert on and sum(on) >= len(on) - 2  # the two ends of a polynomial through a corner may miss
    cdg = generate_examples(gm, synthetic_value_map(gm))
    on_cdg = [bool(set(e.cells) & set(stair)) for e in cdg.examples if e.category == "valid"]
    assert sum(on) > sum(on_cdg)


def test_path_cells_drop_repeats_and_destination_is_appended() -> None:
    assert path_cells([(0, 0), (0, 0), (1, 0), (0, 0), (1, 1)]) == [(0, 0), (1, 0), (1, 1)]
    gm = parse_rows(OPEN)
    v = synthetic_value_map(gm)
    short = [(0, 0), (1, 0), (1, 0), (2, 0)]  # bumped once, never arrived
    pts = path_fit_points(gm, v, short)
    assert pts.tolist() == [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [7.0, 7.0]]
    pts = path_fit_points(gm, v, short, CDGConfig(include_destination=False))
    assert pts.tolist() == [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
    with pytest.raises(ValueError, match="non-empty greedy path"):
        path_fit_points(gm, v, [])


def test_ridge_moves_path_cells_onto_the_value_ridge() -> None:
    """V peaks on the line y = x + 1; a diagonal path's interior cells move across the
    start -> destination axis onto it (within the sampling step), the trajectory fit does not."""
    gm = parse_rows(OPEN)
    ys, xs = np.mgrid[0:8, 0:8]
    v = -((ys - xs - 1.0) ** 2)
    diag = [(i, i) for i in range(8)]
    pts = path_fit_points(gm, v, diag, CDGConfig(path_fit="ridge"))
    inner = pts[2:6]
    step = 1.0 / RIDGE_SAMPLES_PER_CELL
    assert np.all(np.abs((inner[:, 1] - inner[:, 0]) - 1.0) <= step * np.sqrt(2) + 1e-9)
    # Each point moved along the normal (-1, 1) / sqrt(2): x + y is the cell's.
    assert np.allclose(inner.sum(axis=1), [2 * i for i in range(2, 6)])
    # Radius 0 keeps the cells.
    kept = path_fit_points(gm, v, diag, CDGConfig(path_fit="ridge", ridge_radius=0.0))
    assert kept[:8].tolist() == [[float(i), float(i)] for i in range(8)]
    res = generate_path_examples(gm, v, diag, CDGConfig(path_fit="ridge"))
    assert res.gradient.descent.stop_reason == "value_ridge"
    traj = generate_path_examples(gm, v, diag)
    assert traj.gradient.points.tolist() == [[float(i), float(i)] for i in range(8)]


# Two ways through the wall of rows 3-4: a diagonal gap at (5, 3) -> (4, 4) that only 8 moves
# pass, and the right column; the path takes the right column, so its band's baffles close it.
GAPS = [
    "S.......",
    "........",
    "........",
    "#####.#.",
    "####.##.",
    "........",
    "........",
    ".......G",
]
RIGHT = [(x, 0) for x in range(8)] + [(7, y) for y in range(1, 8)]


@pytest.mark.parametrize("connectivity", [4, 8])
def test_blocking_uses_the_agent_moves(connectivity: int) -> None:
    gm = parse_rows(GAPS)
    v = synthetic_value_map(gm, 8)
    res = generate_path_examples(gm, v, RIGHT, connectivity=connectivity)
    assert res.connectivity == connectivity
    for e in res.examples:
        if e.category == "empty":
            continue
        pert = e.grid_map()
        reach = bfs_distance(~pert.obstacles, pert.start, connectivity)[pert.goal[1], pert.goal[0]] >= 0
        assert (e.category == "valid") == reach, (e.kind, e.index, e.cells)


def test_a_baffle_on_the_right_column_blocks_four_moves_only() -> None:
    gm = parse_rows(GAPS)
    v = synthetic_value_map(gm, 8)
    four = generate_path_examples(gm, v, RIGHT, connectivity=4)
    eight = generate_path_examples(gm, v, RIGHT, connectivity=8)
    assert [e.cells for e in four.examples] == [e.cells for e in eight.examples]  # same band
    differ = [(a.kind, a.index) for a, b in zip(four.examples, eight.examples) if a.category != b.category]
    assert differ and all(
        a.category == "blocking" and b.category == "valid"
        for a, b in zip(four.examples, eight.examples)
        if a.category != b.category
    )
    with pytest.raises(ConfigError, match="connectivity must be 4 or 8"):
        generate_path_examples(gm, synthetic_value_map(gm, 8), [(0, 0)], connectivity=6)


def test_config_checks_path_settings() -> None:
    with pytest.raises(ConfigError, match="path_fit must be one of"):
        CDGConfig(path_fit="descent")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="ridge_radius"):
        CDGConfig(ridge_radius=-1.0)
    assert replace(CDGConfig(), path_fit="ridge").path_fit == "ridge"
