"""Tests of gradband.attack.gradient_band (paper Section 4.1.2: distances, cases 1 and 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gradband.attack.gradient_band import (
    GradientBand,
    gradient_band,
    missing_bound,
    obstacle_edge_points,
    perpendicular_feet,
    point_curve_distance,
)
from gradband.attack.gradient_function import Frame, gradient_function
from gradband.world.maps import GridMap, parse_rows


def plane_band(rows: list[str]) -> GradientBand:
    """The band of a square ASCII map around the curve of V = x + y (y = x from S at (0, 0))."""
    gm = parse_rows(rows)
    h, w = gm.shape
    ys, xs = np.mgrid[0:h, 0:w]
    return gradient_band(gm, gradient_function((xs + ys).astype(float), gm.start, gm.goal))


# -- edge points -------------------------------------------------------------------------------
def test_edge_points_skip_buried_obstacles() -> None:
    obs = np.zeros((5, 5), dtype=bool)
    obs[1:4, 1:4] = True  # a 3 x 3 block: the centre (2, 2) touches no free cell
    pts = obstacle_edge_points(obs)
    assert len(pts) == 8
    assert not np.any(np.all(pts == (2, 2), axis=1))
    assert pts.tolist()[0] == [1.0, 1.0]  # row-major order, (x, y)


def test_edge_points_map_border_is_not_an_obstacle() -> None:
    obs = np.ones((3, 4), dtype=bool)
    obs[1, 1] = False
    pts = {tuple(p) for p in obstacle_edge_points(obs).tolist()}
    assert pts == {(1.0, 0.0), (0.0, 1.0), (2.0, 1.0), (1.0, 2.0)}
    assert len(obstacle_edge_points(np.zeros((3, 3), dtype=bool))) == 0


# -- point-to-curve distance -------------------------------------------------------------------
def test_distance_to_a_line() -> None:
    d, foot = point_curve_distance([0.0, 1.0], (0.0, 2.0))
    assert d == pytest.approx(math.sqrt(2))
    assert foot == pytest.approx((1.0, 1.0))


def test_distance_to_a_parabola() -> None:
    # y = x^2 from (0, 2): d^2 = x^2 + (x^2 - 2)^2, minimal at x^2 = 3/2, d^2 = 7/4
    d, (gx, gy) = point_curve_distance([0.0, 0.0, 1.0], (0.0, 2.0))
    assert d == pytest.approx(math.sqrt(1.75))
    assert abs(gx) == pytest.approx(math.sqrt(1.5)) and gy == pytest.approx(1.5)


def test_distance_to_a_constant() -> None:
    assert point_curve_distance([5.0], (3.0, 2.0)) == (3.0, (3.0, 5.0))


def test_domain_endpoints() -> None:
    # the foot on y = x would be (1, 1); with the curve restricted to x <= 0 it is the endpoint
    d, foot = point_curve_distance([0.0, 1.0], (0.0, 2.0), domain=(-5.0, 0.0))
    assert d == pytest.approx(2.0) and foot == pytest.approx((0.0, 0.0))


def test_negligible_leading_coefficient_is_trimmed() -> None:
    d, _ = point_curve_distance([0.0, 1.0, 1e-18, -1e-19], (0.0, 2.0), domain=(0.0, 10.0))
    assert d == pytest.approx(math.sqrt(2))


def test_vectorised_feet_match_single_calls() -> None:
    rng = np.random.default_rng(1)
    coeffs = [0.5, -1.0, 0.3, 0.05]
    pts = rng.uniform(-4, 4, size=(50, 2))
    dist, feet = perpendicular_feet(coeffs, pts, domain=(-3.0, 3.0))
    for i, p in enumerate(pts):
        d, f = point_curve_distance(coeffs, p, domain=(-3.0, 3.0))
        assert dist[i] == pytest.approx(d) and tuple(feet[i]) == pytest.approx(f)
    assert perpendicular_feet(coeffs, np.zeros((0, 2)))[0].shape == (0,)


coefficients = st.lists(st.floats(-3, 3, allow_nan=False, allow_infinity=False), min_size=1, max_size=5)
coordinates = st.floats(-4, 4, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(coefficients, coordinates, coordinates)
def test_distance_properties(coeffs: list[float], ox: float, oy: float) -> None:
    d, (gx, gy) = point_curve_distance(coeffs, (ox, oy))
    scale = 1.0 + abs(ox) + abs(oy) + sum(abs(c) * 4.0**i for i, c in enumerate(coeffs))
    assert d >= 0.0
    # the foot is on the curve and realises the distance
    assert gy == pytest.approx(np.polynomial.polynomial.polyval(gx, coeffs), abs=1e-9 * scale)
    assert d == pytest.approx(math.hypot(ox - gx, oy - gy), abs=1e-9 * scale)
    # never more than the distance to any sampled curve point
    xs = np.linspace(-6.0, 6.0, 2001)
    sampled = np.hypot(xs - ox, np.polynomial.polynomial.polyval(xs, coeffs) - oy)
    assert d <= sampled.min() + 1e-9 * scale


@settings(max_examples=150, deadline=None)
@given(coefficients, coordinates)
def test_points_on_the_curve_have_zero_distance(coeffs: list[float], x0: float) -> None:
    y0 = float(np.polynomial.polynomial.polyval(x0, coeffs))
    d, foot = point_curve_distance(coeffs, (x0, y0))
    scale = 1.0 + abs(x0) + abs(y0)
    assert d <= 1e-7 * scale


@settings(max_examples=100, deadline=None)
@given(coefficients, coordinates, coordinates, st.floats(-3, 0), st.floats(0, 3))
def test_restricted_distance_properties(coeffs: list[float], ox: float, oy: float, lo: float, hi: float) -> None:
    d, (gx, _) = point_curve_distance(coeffs, (ox, oy), domain=(lo, hi))
    assert lo - 1e-12 <= gx <= hi + 1e-12
    xs = np.linspace(lo, hi, 1001)
    sampled = np.hypot(xs - ox, np.polynomial.polynomial.polyval(xs, coeffs) - oy)
    scale = 1.0 + abs(ox) + abs(oy) + sum(abs(c) * 3.0**i for i, c in enumerate(coeffs))
    assert d <= sampled.min() + 1e-9 * scale
    assert d >= point_curve_distance(coeffs, (ox, oy))[0] - 1e-9 * scale


# -- the band ----------------------------------------------------------------------------------
CASE1 = [
    "S......",
    "......#",
    "....#..",
    ".......",
    ".#.....",
    ".......",
    "#.....G",
]


def test_case1_obstacles_on_both_sides() -> None:
    band = plane_band(CASE1)
    assert band.case == "both_sides"
    # (4, 2): y - x = -2, distance sqrt(2); (1, 4): y - x = 3, distance 3 / sqrt(2)
    assert band.lower == pytest.approx(-2.0) and band.lower_point == (4.0, 2.0)
    assert band.upper == pytest.approx(3.0) and band.upper_point == (1.0, 4.0)
    assert band.lower_distance == pytest.approx(math.sqrt(2))
    assert band.upper_distance == pytest.approx(3 / math.sqrt(2))
    assert (band.upper_source, band.lower_source) == ("obstacle", "obstacle")
    assert band.contains(3, 5) and band.contains(4, 2) and not band.contains(5, 2) and not band.contains(0, 4)


def test_case1_ties_go_to_the_first_in_row_major_order() -> None:
    rows = list(CASE1)
    rows[3] = ".....#."  # (5, 3): y - x = -2 as well, after (4, 2) in row-major order
    assert plane_band(rows).lower_point == (4.0, 2.0)


def test_case2_missing_upper_bound_from_corner() -> None:
    band = plane_band(["S......", "......#", "....#..", ".......", ".......", ".......", "......G"])
    assert band.case == "one_side"
    assert band.lower == pytest.approx(-2.0) and band.lower_source == "obstacle"
    # corners (X_max, 0) = (6, 0): offset -6 (below); (0, Y_max) = (0, 6): offset +6 (above)
    assert band.upper == pytest.approx(6.0) and band.upper_source == "corner"
    assert band.upper_point == (0.0, 6.0)
    assert band.upper_distance == pytest.approx(6 / math.sqrt(2))


def test_case2_missing_lower_bound_from_corner() -> None:
    band = plane_band(["S......", ".......", ".......", ".......", ".#.....", ".......", "......G"])
    assert band.case == "one_side"
    assert band.upper == pytest.approx(3.0)
    assert band.lower == pytest.approx(-6.0) and band.lower_point == (6.0, 0.0)


def test_no_obstacles_both_bounds_from_corners() -> None:
    band = plane_band(["S....", ".....", ".....", ".....", "....G"])
    assert band.case == "no_obstacles"
    assert (band.upper, band.lower) == pytest.approx((4.0, -4.0))
    assert band.mask(5, 5).all()


def test_missing_bound_takes_the_nearer_corner_on_the_side() -> None:
    # y = 10 lies below the 7 x 7 map (larger y): both corners are "below" it (offsets -10, -4)
    assert missing_bound([10.0], Frame.xy(), 7, 7, -1) == (-4.0, "corner", (0.0, 6.0))
    assert missing_bound([10.0], Frame.xy(), 7, 7, 1) == (0.0, "none", None)


def test_missing_bound_falls_back_to_the_farthest_cell() -> None:
    # p(x) = (x - 3)^2 - 1: both named corners lie below it, but cells near (3, *) lie above
    offset, source, point = missing_bound([8.0, -6.0, 1.0], Frame.xy(), 7, 7, 1)
    assert (offset, source, point) == (7.0, "map", None)  # cell (3, 6): 6 - (-1)


def test_band_in_the_axis_frame() -> None:
    gm = parse_rows(["S..", "...", ".#.", "...", "G.."])
    ys, _ = np.mgrid[0:5, 0:3]
    grad = gradient_function(ys.astype(float), gm.start, gm.goal)
    assert grad.frame.kind == "axis"  # start and destination in column 0
    band = gradient_band(gm, grad)
    # frame: u = y, v = -x; the obstacle (1, 2) has v = -1 (below); nothing has v > 0
    assert band.case == "one_side"
    assert band.lower == pytest.approx(-1.0) and band.lower_point == (1.0, 2.0)
    assert band.upper == 0.0 and band.upper_source == "none"
    np.testing.assert_array_equal(band.mask(5, 3), np.tile([True, True, False], (5, 1)))


def test_contains_and_mask_agree() -> None:
    band = plane_band(CASE1)
    mask = band.mask(7, 7)
    assert mask.shape == (7, 7)
    assert isinstance(band.contains(1, 1), bool)
    ys, xs = np.nonzero(mask)
    assert band.contains(xs, ys).all()
    ys, xs = np.nonzero(~mask)
    assert not band.contains(xs, ys).any()


def _band(coeffs: list[float], upper: float, lower: float, frame: Frame | None = None) -> GradientBand:
    return GradientBand(
        np.asarray(coeffs, dtype=float),
        frame or Frame.xy(),
        upper,
        lower,
        "both_sides",
        "obstacle",
        "obstacle",
        None,
        None,
        float("nan"),
        float("nan"),
        (0.0, 9.0),
    )


def test_segment_cross_sections_of_a_thin_band() -> None:
    band = _band([0.0, 1.0], 0.7, 0.6)  # 0.6 <= y - x <= 0.7: no cell centre inside
    assert not band.mask(6, 6).any()
    expected = np.eye(6, k=-1, dtype=bool)  # cells with y = x + 1 reach the band within half a cell
    np.testing.assert_array_equal(band.mask(6, 6, "row"), expected)
    np.testing.assert_array_equal(band.mask(6, 6, "column"), expected)


def test_segment_range_is_exact_for_a_cubic() -> None:
    band = _band([1.0, -0.8, 0.3, -0.02], 0.0, 0.0, Frame.axis((0.0, 0.0), (3.0, 4.0)))
    xs, ys = np.meshgrid(np.arange(8.0), np.arange(8.0))
    for direction in ((1.0, 0.0), (0.0, 1.0)):
        lo, hi = band.segment_range(xs, ys, direction)
        s = np.linspace(-0.5, 0.5, 4001)[:, None, None]
        dense = band.offset(xs + s * direction[0], ys + s * direction[1])
        np.testing.assert_allclose(lo, dense.min(axis=0), atol=1e-6)
        np.testing.assert_allclose(hi, dense.max(axis=0), atol=1e-6)


def test_band_is_deterministic_on_a_random_map() -> None:
    rng = np.random.default_rng(5)
    obs = rng.random((20, 20)) < 0.15
    obs[0, 0] = obs[19, 19] = False
    gm = GridMap(obs, (0, 0), (19, 19))
    v = rng.normal(size=(20, 20)).cumsum(axis=1).cumsum(axis=0)
    a = gradient_band(gm, gradient_function(v, gm.start, gm.goal))
    b = gradient_band(gm, gradient_function(v, gm.start, gm.goal))
    assert (a.upper, a.lower, a.upper_point, a.lower_point) == (b.upper, b.lower, b.upper_point, b.lower_point)
    assert a.upper >= 0.0 >= a.lower


def test_max_abs_slope() -> None:
    from gradband.attack.gradient_band import max_abs_slope

    assert max_abs_slope([1.0, 2.0], (-5.0, 5.0)) == pytest.approx(2.0)
    assert max_abs_slope([0.0, 0.0, 1.0], (-1.0, 3.0)) == pytest.approx(6.0)
    # p' = 3x^2 - 3 on [-0.5, 0.5]: largest |p'| at the interior critical point x = 0
    assert max_abs_slope([0.0, -3.0, 0.0, 1.0], (-0.5, 0.5)) == pytest.approx(3.0)
    assert max_abs_slope([4.0], (0.0, 1.0)) == 0.0


@pytest.mark.parametrize("seed", range(4))
def test_pruned_nearest_points_match_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    obs = rng.random((25, 25)) < 0.2
    obs[0, 0] = obs[24, 24] = False
    gm = GridMap(obs, (0, 0), (24, 24))
    v = rng.normal(size=(25, 25)).cumsum(axis=1).cumsum(axis=0)
    grad = gradient_function(v, gm.start, gm.goal)
    band = gradient_band(gm, grad)
    edges = obstacle_edge_points(gm.obstacles)
    u, vv = grad.frame.to_frame(edges[:, 0], edges[:, 1])
    dist, _ = perpendicular_feet(grad.coefficients, np.column_stack([u, vv]), band.u_range)
    offsets = grad.offset(edges[:, 0], edges[:, 1])
    for side, point in ((1, band.upper_point), (-1, band.lower_point)):
        on_side = np.flatnonzero(side * offsets > 1e-9)
        if on_side.size:
            best = on_side[np.argmin(dist[on_side])]
            assert point == (edges[best, 0], edges[best, 1])
