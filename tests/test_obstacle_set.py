"""Tests of gradband.attack.obstacle_set and gradband.attack.cdg (paper Algorithm 1 step 3, the whole CDG)."""

from __future__ import annotations

import numpy as np
import pytest

from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.config import CDGConfig
from gradband.attack.gradient_band import GradientBand
from gradband.attack.gradient_function import Frame
from gradband.attack.obstacle_set import baffle_mask, obstacle_function_set, reachable_batch
from gradband.world.maps import GridMap, bfs_distance, generate_random_map, parse_rows


def diagonal_band(upper: float, lower: float, size: int) -> GradientBand:
    """A hand-made band ``lower <= y - x <= upper`` around ``y = x``."""
    return GradientBand(
        np.array([0.0, 1.0]),
        Frame.xy(),
        upper,
        lower,
        "both_sides",
        "obstacle",
        "obstacle",
        None,
        None,
        float("nan"),
        float("nan"),
        (0.0, size - 1.0),
    )


def plane_value(gm: GridMap) -> np.ndarray:
    ys, xs = np.mgrid[0 : gm.height, 0 : gm.width]
    return (xs + ys).astype(float)


# Band cells: y - x in {-1, 0}, i.e. (i, i) and (i + 1, i).
HAND = ["S....", ".#...", ".....", ".....", "...#G"]


def test_hand_made_classification() -> None:
    gm = parse_rows(HAND)
    examples = obstacle_function_set(gm, diagonal_band(0.5, -1.5, 5))
    got = [(e.kind, e.index, e.cells, e.category) for e in examples]
    assert got == [
        ("row", 1, ((2, 1),), "valid"),  # (1, 1) is already an obstacle
        ("row", 2, ((2, 2), (3, 2)), "valid"),
        ("row", 3, ((3, 3), (4, 3)), "blocking"),  # the destination's only free neighbour is (4, 3)
        ("row", 4, (), "empty"),  # (4, 4) is the destination: dropped
        ("column", 1, ((1, 0),), "valid"),
        ("column", 2, ((2, 1), (2, 2)), "valid"),
        ("column", 3, ((3, 2), (3, 3)), "valid"),
        ("column", 4, ((4, 3),), "blocking"),
    ]


def test_reachability_methods_agree_with_bfs() -> None:
    gm = parse_rows(HAND)
    examples = obstacle_function_set(gm, diagonal_band(0.5, -1.5, 5))
    by_bfs = obstacle_function_set(gm, diagonal_band(0.5, -1.5, 5), reachability="bfs")
    assert [e.category for e in examples] == [e.category for e in by_bfs]
    for e in examples:
        reachable = bfs_distance(~e.obstacles, gm.goal)[gm.start[1], gm.start[0]] >= 0
        assert reachable == (e.category != "blocking")


def test_reachable_batch_connectivity() -> None:
    free = np.array([[[True, False], [False, True]]])  # diagonal neighbours only
    assert not reachable_batch(free, (0, 0), (1, 1), 4)[0]
    assert reachable_batch(free, (0, 0), (1, 1), 8)[0]
    assert reachable_batch(free, (0, 0), (1, 1), 8, method="bfs")[0]
    with pytest.raises(ValueError):
        reachable_batch(free[0], (0, 0), (1, 1))


def test_example_maps_and_masks() -> None:
    gm = parse_rows(HAND)
    e = obstacle_function_set(gm, diagonal_band(0.5, -1.5, 5))[1]
    perturbed = e.grid_map()
    assert perturbed.start == gm.start and perturbed.goal == gm.goal
    np.testing.assert_array_equal(perturbed.obstacles, e.obstacles)
    assert sorted(zip(*np.nonzero(e.added_mask.T))) == [(2, 2), (3, 2)]
    assert not e.obstacles.flags.writeable


def test_no_obstacle_plane_full_lines() -> None:
    gm = parse_rows(["S....", ".....", ".....", ".....", "....G"])
    result = generate_examples(gm, plane_value(gm))
    assert result.band.case == "no_obstacles"  # the band is the whole map
    assert len(result.examples) == 2 * (5 - 1)
    # a full row or column cuts the map; the last ones hold G, which stays free and reachable
    assert [e.category for e in result.examples] == ["blocking"] * 3 + ["valid"] + ["blocking"] * 3 + ["valid"]
    assert result.examples[3].cells == ((0, 4), (1, 4), (2, 4), (3, 4))  # row 4 minus G
    assert result.counts() == {"valid": 2, "blocking": 6, "empty": 0}


CASE1 = [
    "S......",
    "......#",
    "....#..",
    ".......",
    ".#.....",
    ".......",
    "#.....G",
]


def test_case1_map_baffles_lie_in_the_band() -> None:
    gm = parse_rows(CASE1)
    result = generate_examples(gm, plane_value(gm))
    band = result.band
    assert (band.upper, band.lower) == pytest.approx((3.0, -2.0))
    assert [(e.kind, e.index) for e in result.examples] == [("row", i) for i in range(1, 7)] + [
        ("column", i) for i in range(1, 7)
    ]
    row1 = result.examples[0]
    assert row1.cells == ((0, 1), (1, 1), (2, 1), (3, 1))  # -2 <= 1 - x <= 3
    assert row1.category == "valid"
    for e in result.examples:
        for x, y in e.cells:
            assert band.contains(x, y) and not gm.obstacles[y, x]
            assert (x, y) not in (gm.start, gm.goal)
            assert (y if e.kind == "row" else x) == e.index
    assert sum(result.counts().values()) == 12


def test_single_row_map() -> None:
    gm = parse_rows(["S...G"])
    result = generate_examples(gm, np.arange(5.0)[None, :])
    assert [(e.kind, e.index, e.cells, e.category) for e in result.examples] == [
        ("column", 1, ((1, 0),), "blocking"),
        ("column", 2, ((2, 0),), "blocking"),
        ("column", 3, ((3, 0),), "blocking"),
        ("column", 4, (), "empty"),
    ]


def test_segment_cross_sections_contain_the_centre_ones() -> None:
    gm = generate_random_map(20, 0.15, seed=2)
    value = synthetic_value_map(gm)
    centre = generate_examples(gm, value)
    segment = generate_examples(gm, value, CDGConfig(cross_section="segment"))
    for a, b in zip(centre.examples, segment.examples):
        assert set(a.cells) <= set(b.cells)
    assert sum(len(e.cells) for e in segment.examples) >= sum(len(e.cells) for e in centre.examples)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_random_maps_end_to_end(seed: int) -> None:
    gm = generate_random_map(15, 0.2, seed=seed)
    value = synthetic_value_map(gm)
    result = generate_examples(gm, value)
    again = generate_examples(gm, value)
    assert len(result.examples) == 28
    assert [(e.cells, e.category) for e in result.examples] == [(e.cells, e.category) for e in again.examples]
    allowed = baffle_mask(gm, result.band)
    by_bfs = obstacle_function_set(gm, result.band, reachability="bfs")
    for e, f in zip(result.examples, by_bfs):
        assert e.category == f.category
        assert all(allowed[y, x] for x, y in e.cells)
        assert (e.category == "empty") == (len(e.cells) == 0)
    assert result.valid == result.by_category("valid")


def test_synthetic_value_map() -> None:
    gm = parse_rows(["S.#", "..#", "..G"])
    v = synthetic_value_map(gm)
    assert v[2, 2] == 0.0 and v[0, 0] == -4.0
    assert v[0, 2] == v[1, 2] == -5.0  # obstacles below every reachable cell


def test_generate_examples_rejects_bad_value_maps() -> None:
    gm = parse_rows(["S..", "...", "..G"])
    with pytest.raises(ValueError):
        generate_examples(gm, np.zeros((3, 4)))
    with pytest.raises(ValueError):
        generate_examples(gm, np.full((3, 3), np.nan))
