"""Tests of gradband.attack.gradient_function (paper Section 4.1.1: preprocessing, descent, fit)."""

from __future__ import annotations

import numpy as np
import pytest

from gradband.attack.config import CDGConfig
from gradband.attack.gradient_function import (
    Frame,
    ValueSurface,
    choose_frame,
    densify,
    fit_points,
    fit_polynomial,
    gradient_function,
    preprocess,
    steepest_descent,
)
from gradband.errors import ConfigError


def grid(h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
    """``(xs, ys)`` of shape (h, w): column and row index of every cell."""
    ys, xs = np.mgrid[0:h, 0:w]
    return xs.astype(float), ys.astype(float)


def plane(h: int, w: int, ax: float = 1.0, ay: float = 1.0) -> np.ndarray:
    xs, ys = grid(h, w)
    return ax * xs + ay * ys


def bowl(h: int, w: int, goal: tuple[float, float]) -> np.ndarray:
    xs, ys = grid(h, w)
    return -np.hypot(xs - goal[0], ys - goal[1])


# -- preprocessing and surface ------------------------------------------------------------------
def test_preprocess_is_max_minus_value() -> None:
    v = np.array([[1.0, 3.0], [-2.0, 0.5]])
    new = preprocess(v)
    np.testing.assert_allclose(new, 3.0 - v)
    assert new.min() == 0.0 and new[0, 1] == 0.0


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((0, 2)), np.array([[0.0, np.nan]])])
def test_preprocess_rejects_bad_maps(bad: np.ndarray) -> None:
    with pytest.raises(ValueError):
        preprocess(bad)


@pytest.mark.parametrize("interpolation", ["makima", "catmull_rom", "pchip", "cubic", "linear"])
def test_surface_interpolates_cell_values(interpolation: str) -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(6, 7))
    s = ValueSurface(v, interpolation)  # type: ignore[arg-type]
    xs, ys = grid(6, 7)
    np.testing.assert_allclose(s.values(xs, ys), v, atol=1e-10)
    assert s.value(2, 3) == pytest.approx(v[3, 2])


def test_surface_gradient_of_plane_is_exact() -> None:
    s = ValueSurface(plane(8, 9, 2.0, -0.5))
    for x, y in [(0.0, 0.0), (3.3, 4.7), (8.0, 7.0)]:
        gx, gy = s.gradient(x, y)
        assert gx == pytest.approx(2.0) and gy == pytest.approx(-0.5)


def test_linear_surface_is_bilinear() -> None:
    v = np.array([[0.0, 1.0], [2.0, 5.0]])
    s = ValueSurface(v, "linear")
    assert s.value(0.5, 0.5) == pytest.approx(2.0)  # mean of the four corners
    assert s.value(0.5, 0.0) == pytest.approx(0.5)


def test_surface_clamps_outside_points() -> None:
    s = ValueSurface(plane(4, 4))
    assert s.value(-3.0, -1.0) == pytest.approx(0.0)
    assert s.value(10.0, 10.0) == pytest.approx(6.0)


def test_single_row_surface_is_constant_across_rows() -> None:
    s = ValueSurface(np.array([[0.0, 1.0, 4.0, 9.0]]))
    assert s.gradient(1.5, 0.0)[1] == 0.0
    assert s.value(2.0, 0.7) == pytest.approx(4.0)  # y clamped to the only row


# -- descent -----------------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["per_axis", "joint"])
def test_descent_on_tilted_plane_follows_the_diagonal(mode: str) -> None:
    # V = x + y rises fastest along the diagonal; V_new descends from (0, 0) to (9, 9).
    s = ValueSurface(preprocess(plane(10, 10)))
    path = steepest_descent(s, (0, 0), mode=mode)  # type: ignore[arg-type]
    np.testing.assert_allclose(path.points[0], (0, 0))
    np.testing.assert_allclose(path.points[-1], (9, 9), atol=1e-6)
    np.testing.assert_allclose(path.points[:, 0], path.points[:, 1], atol=1e-9)
    assert np.all(np.diff(path.values) < 0)


def test_per_axis_and_joint_differ_on_anisotropic_plane() -> None:
    # V = 2x + y: the paper's per-axis step minimises along x and y separately and reaches the
    # corner at once; the textbook step follows (2, 1) to the border x = 9 at y = 4.5, then slides.
    s = ValueSurface(preprocess(plane(10, 10, 2.0, 1.0)))
    per_axis = steepest_descent(s, (0, 0), mode="per_axis")
    joint = steepest_descent(s, (0, 0), mode="joint")
    np.testing.assert_allclose(per_axis.points, [(0, 0), (9, 9)], atol=1e-9)
    np.testing.assert_allclose(joint.points[1], (9, 4.5), atol=1e-3)
    np.testing.assert_allclose(joint.points[-1], (9, 9), atol=1e-3)


@pytest.mark.parametrize("mode", ["per_axis", "joint"])
@pytest.mark.parametrize("goal", [(7.0, 3.0), (2.0, 8.0), (5.0, 5.0)])
def test_descent_on_radial_bowl_reaches_the_goal(mode: str, goal: tuple[float, float]) -> None:
    s = ValueSurface(preprocess(bowl(10, 10, goal)))
    path = steepest_descent(s, (0, 0), mode=mode)  # type: ignore[arg-type]
    # the bicubic spline rounds the cone's tip off, which moves its minimum by up to ~0.2 cell
    assert np.hypot(*(path.points[-1] - goal)) < 0.3
    assert path.stop_reason in ("tolerance", "flat", "no_decrease")


def test_constant_map_returns_the_start_only() -> None:
    s = ValueSurface(np.full((5, 5), 3.0))
    path = steepest_descent(s, (1, 2))
    np.testing.assert_array_equal(path.points, [(1.0, 2.0)])
    assert path.stop_reason == "flat" and path.n_iter == 0


def test_zero_gradient_at_start_stops_immediately() -> None:
    xs, ys = grid(5, 5)
    v = -((xs - 2) ** 2 + (ys - 2) ** 2)  # V_new has its minimum at (2, 2)
    path = steepest_descent(ValueSurface(preprocess(v)), (2, 2))
    assert len(path.points) == 1 and path.stop_reason == "flat"


def test_max_iter_bounds_the_descent() -> None:
    s = ValueSurface(preprocess(plane(10, 10, 2.0, 1.0)))
    path = steepest_descent(s, (0, 0), mode="joint", max_iter=1)
    assert path.n_iter == 1 and len(path.points) == 2


def test_single_row_descent() -> None:
    s = ValueSurface(preprocess(np.arange(6.0)[None, :]))
    path = steepest_descent(s, (0, 0))
    np.testing.assert_allclose(path.points[-1], (5, 0))
    assert np.all(path.points[:, 1] == 0)


def test_descent_rejects_unknown_mode() -> None:
    with pytest.raises(ConfigError):
        steepest_descent(ValueSurface(plane(3, 3)), (0, 0), mode="diagonal")  # type: ignore[arg-type]


# -- fit ---------------------------------------------------------------------------------------
def test_fit_recovers_a_cubic() -> None:
    u = np.linspace(0, 20, 30)
    coeffs = np.array([1.0, -0.5, 0.03, 0.002])
    v = np.polynomial.polynomial.polyval(u, coeffs)
    np.testing.assert_allclose(fit_polynomial(u, v, 3), coeffs, atol=1e-9)


def test_fit_is_least_squares() -> None:
    u = np.array([0.0, 1.0, 2.0, 3.0])
    v = np.array([0.0, 1.0, 1.0, 3.0])
    np.testing.assert_allclose(fit_polynomial(u, v, 1), np.polynomial.polynomial.polyfit(u, v, 1))


def test_fit_degree_drops_with_few_points() -> None:
    assert fit_polynomial([0.0, 4.0], [1.0, 3.0], 3).tolist() == pytest.approx([1.0, 0.5])
    assert fit_polynomial([2.0], [5.0], 3).tolist() == pytest.approx([5.0])
    # points closer than half a cell count once: three groups -> degree 2 at most
    assert fit_polynomial([0.0, 0.1, 5.0, 5.2, 9.0], [0.0, 0.0, 1.0, 1.0, 0.0], 3).size == 3


def test_fit_rejects_mismatched_input() -> None:
    with pytest.raises(ValueError):
        fit_polynomial([0.0, 1.0], [1.0], 1)


def test_densify_keeps_vertices_and_spacing() -> None:
    pts = densify(np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 6.0]]), 1.0)
    assert np.max(np.hypot(*np.diff(pts, axis=0).T)) <= 1.0 + 1e-12
    for vertex in ([0, 0], [3, 4], [3, 6]):
        assert np.any(np.all(np.isclose(pts, vertex), axis=1))
    assert len(densify(pts[:2], 0.0)) == 2


# -- frames ------------------------------------------------------------------------------------
def test_frame_round_trip_and_orthonormality() -> None:
    f = Frame.axis((1.0, 2.0), (4.0, 6.0))
    assert f.u_axis == pytest.approx((0.6, 0.8)) and f.v_axis == pytest.approx((-0.8, 0.6))
    x, y = np.array([0.0, 3.5, -2.0]), np.array([1.0, 7.0, 0.5])
    u, v = f.to_frame(x, y)
    xb, yb = f.to_map(u, v)
    np.testing.assert_allclose(xb, x, atol=1e-12)
    np.testing.assert_allclose(yb, y, atol=1e-12)
    np.testing.assert_allclose(np.hypot(u[1] - u[0], v[1] - v[0]), np.hypot(x[1] - x[0], y[1] - y[0]))
    u_dest, v_dest = f.to_frame(4.0, 6.0)
    assert (float(u_dest), float(v_dest)) == pytest.approx((5.0, 0.0))


def test_xy_frame_is_identity() -> None:
    u, v = Frame.xy().to_frame(3.0, -2.0)
    assert (float(u), float(v)) == (3.0, -2.0)
    assert Frame.xy().u_extent(5, 3) == (0.0, 4.0)


def test_auto_frame_rule() -> None:
    diag = np.array([[0.0, 0.0], [5.0, 5.0], [9.0, 9.0]])
    assert choose_frame(diag, (0, 0), (9, 9)).kind == "xy"
    column = np.array([[2.0, 0.0], [2.3, 5.0], [2.0, 9.0]])  # x-spread 0.3 < 1 cell
    assert choose_frame(column, (2, 0), (2, 9)).kind == "axis"
    steep = np.array([[0.0, 0.0], [1.5, 9.0]])  # y-spread 9 > 5 * 1.5
    assert choose_frame(steep, (0, 0), (1, 9)).kind == "axis"
    assert choose_frame(column, (2, 0), (2, 9), "xy").kind == "xy"
    assert choose_frame(diag, (0, 0), (9, 9), "axis").kind == "axis"


# -- whole gradient function -------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["per_axis", "joint"])
def test_plane_gives_y_equals_x(mode: str) -> None:
    g = gradient_function(plane(10, 10), (0, 0), (9, 9), CDGConfig(mode=mode))  # type: ignore[arg-type]
    assert g.frame.kind == "xy"
    u = np.linspace(0, 9, 10)
    np.testing.assert_allclose(g(u), u, atol=1e-9)
    np.testing.assert_allclose(g.offset([0.0, 3.0], [2.0, 1.0]), [2.0, -2.0], atol=1e-9)


def test_bowl_fit_passes_start_and_goal() -> None:
    g = gradient_function(bowl(12, 12, (8.0, 4.0)), (0, 0), (8, 4))
    np.testing.assert_allclose(g([0.0, 8.0]), [0.0, 4.0], atol=0.05)


def test_constant_map_fit_is_start_destination_line() -> None:
    g = gradient_function(np.zeros((6, 6)), (0, 1), (5, 4))
    assert g.descent.stop_reason == "flat"
    assert g.degree == 1
    np.testing.assert_allclose(g([0.0, 5.0]), [1.0, 4.0])
    # without the destination anchor: one point, a constant in the axis frame = the same axis
    g2 = gradient_function(np.zeros((6, 6)), (0, 1), (5, 4), CDGConfig(include_destination=False))
    assert g2.frame.kind == "axis" and g2.degree == 0
    np.testing.assert_allclose(g2.offset(5.0, 4.0), 0.0, atol=1e-12)


def test_single_column_map_uses_axis_frame() -> None:
    v = np.arange(6.0)[:, None]  # 6 rows, 1 column; rises towards the bottom
    g = gradient_function(v, (0, 0), (0, 5))
    assert g.frame.kind == "axis"
    np.testing.assert_allclose(g.offset(np.zeros(6), np.arange(6.0)), 0.0, atol=1e-9)


def test_fit_points_anchor_and_sampling() -> None:
    g = gradient_function(plane(10, 10), (0, 0), (9, 9), CDGConfig(sample_step=0.0))
    np.testing.assert_allclose(g.points, [(0, 0), (9, 9)], atol=1e-9)  # iterates only
    pts = fit_points(g.descent, (9, 9), include_destination=True, sample_step=1.0)
    assert len(pts) > 10 and np.allclose(pts[-1], (9, 9))
    half = gradient_function(plane(10, 10), (0, 0), (9, 9), CDGConfig(max_iter=0))
    np.testing.assert_allclose(half.points, [(0, 0), (9, 9)])  # start + destination anchor


def test_gradient_function_is_deterministic() -> None:
    rng = np.random.default_rng(3)
    v = rng.normal(size=(15, 15)).cumsum(axis=0).cumsum(axis=1)
    a = gradient_function(v, (0, 0), (14, 14))
    b = gradient_function(v, (0, 0), (14, 14))
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.coefficients, b.coefficients)


def test_curve_points_cover_the_map_extent() -> None:
    g = gradient_function(plane(10, 10), (0, 0), (9, 9))
    pts = g.curve_points(10, 10, n=11)
    np.testing.assert_allclose(pts[:, 0], np.linspace(0, 9, 11))
    np.testing.assert_allclose(pts[:, 1], pts[:, 0], atol=1e-9)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"degree": -1},
        {"degree": 2.5},
        {"mode": "newton"},
        {"tol": -1.0},
        {"max_iter": -2},
        {"interpolation": "quintic"},
        {"line_samples": -1},
        {"line_samples": 2.5},
        {"line_brackets": 0},
        {"frame": "polar"},
        {"line_xtol": 0.0},
        {"cross_section": "edge"},
        {"reachability": "dfs"},
        {"sample_step": float("nan")},
    ],
)
def test_config_validation(kwargs: dict[str, object]) -> None:
    with pytest.raises(ConfigError):
        CDGConfig(**kwargs)  # type: ignore[arg-type]


# -- interpolation choices ---------------------------------------------------------------------
def test_pchip_slopes_match_scipy() -> None:
    from scipy.interpolate import PchipInterpolator

    from gradband.attack.gradient_function import _pchip_slopes

    rng = np.random.default_rng(0)
    for shape in [(2, 5), (3, 7), (9, 4)]:
        z = rng.normal(size=shape)
        z[z > 0.8] = 0.8  # plateaus: equal neighbours
        for axis in (0, 1):
            nodes = np.arange(shape[axis], dtype=float)
            ref = PchipInterpolator(nodes, z, axis=axis).derivative()(nodes)
            np.testing.assert_allclose(_pchip_slopes(z, axis), ref, atol=1e-12)


@pytest.mark.parametrize("interpolation", ["makima", "catmull_rom", "pchip"])
def test_hermite_does_not_ring_at_a_corner_start(interpolation: str) -> None:
    # V rises towards (5, 5); two low obstacle values 3 cells from the start. The global cubic
    # spline rings: its gradient at (0, 0) points out of the map and the descent stops at once.
    # The local Hermite surfaces leave the start and reach (5, 5).
    ys, xs = np.mgrid[0:6, 0:6]
    v = (xs + ys - 10.0).astype(float)
    v[0, 3] = v[3, 0] = -20.0
    cubic = steepest_descent(ValueSurface(preprocess(v), "cubic"), (0, 0))
    hermite = steepest_descent(ValueSurface(preprocess(v), interpolation), (0, 0))  # type: ignore[arg-type]
    assert len(cubic.points) == 1
    np.testing.assert_allclose(hermite.points[-1], (5, 5), atol=1e-6)


@pytest.mark.parametrize("interpolation", ["makima", "catmull_rom", "pchip", "cubic", "linear"])
def test_every_interpolation_gives_y_equals_x_on_the_plane(interpolation: str) -> None:
    g = gradient_function(plane(8, 8), (0, 0), (7, 7), CDGConfig(interpolation=interpolation))  # type: ignore[arg-type]
    np.testing.assert_allclose(g(np.arange(8.0)), np.arange(8.0), atol=1e-9)


@pytest.mark.parametrize("interpolation", ["makima", "catmull_rom", "pchip", "cubic", "linear"])
def test_two_row_map(interpolation: str) -> None:
    # an axis of 2 cells has spline degree 1: its derivative is the cell slope
    s = ValueSurface(plane(2, 6, 1.0, 3.0), interpolation)  # type: ignore[arg-type]
    assert s.gradient(2.5, 0.5) == pytest.approx((1.0, 3.0))
    path = steepest_descent(ValueSurface(preprocess(plane(2, 6)), interpolation), (0, 0))  # type: ignore[arg-type]
    np.testing.assert_allclose(path.points[-1], (5, 1), atol=1e-6)


@pytest.mark.parametrize("interpolation", ["makima", "catmull_rom", "pchip"])
def test_hermite_surface_values_vectorised(interpolation: str) -> None:
    rng = np.random.default_rng(2)
    s = ValueSurface(rng.normal(size=(5, 6)), interpolation)  # type: ignore[arg-type]
    x, y = rng.uniform(0, 5, 20), rng.uniform(0, 4, 20)
    np.testing.assert_allclose(s.values(x, y), [s.value(a, b) for a, b in zip(x, y)])


def test_per_axis_safeguard_when_the_combined_step_goes_up() -> None:
    # V_new = (x - y)^2 from (0, 2): x alone -> x = 2, y alone -> y = 0, both at once -> (2, 0),
    # as high as the start; the safeguard keeps one single-axis move, (2, 2) or (0, 0) (a tie),
    # both on the valley floor.
    xs, ys = grid(6, 6)
    path = steepest_descent(ValueSurface((xs - ys) ** 2), (0, 2))
    assert len(path.points) == 2
    assert min(np.hypot(*(path.points[1] - c)) for c in ((2, 2), (0, 0))) < 1e-3
    assert path.values[-1] == pytest.approx(0.0, abs=1e-6)


def test_makima_slopes_match_scipy_where_the_end_guard_is_idle() -> None:
    from scipy.interpolate import Akima1DInterpolator

    from gradband.attack.gradient_function import _makima_slopes

    rng = np.random.default_rng(0)
    for shape in [(3, 5), (7, 4), (9, 9)]:
        z = rng.normal(size=shape)
        for axis in (0, 1):
            nodes = np.arange(shape[axis], dtype=float)
            ref = Akima1DInterpolator(nodes, z, axis=axis, method="makima").derivative()(nodes)
            got = _makima_slopes(z, axis)
            zz, rr, gg = (np.moveaxis(a, axis, 0) for a in (z, ref, got))
            np.testing.assert_allclose(gg[1:-1], rr[1:-1], atol=1e-12)
            for end, secant in ((0, zz[1] - zz[0]), (-1, zz[-1] - zz[-2])):
                same = np.sign(rr[end]) == np.sign(secant)
                np.testing.assert_allclose(gg[end][same], rr[end][same], atol=1e-12)
                np.testing.assert_allclose(gg[end][~same], secant[~same], atol=1e-12)


def test_catmull_rom_is_exact_on_a_quadratic() -> None:
    xs, ys = grid(6, 7)
    # away from the border cells (their end slopes may be guarded, see _end_sign_guard)
    s = ValueSurface(0.3 * xs**2 - 0.2 * xs * ys + 0.1 * ys**2 + xs, "catmull_rom")
    for x, y in [(1.5, 1.5), (2.3, 3.7), (4.9, 3.2)]:
        assert s.value(x, y) == pytest.approx(0.3 * x * x - 0.2 * x * y + 0.1 * y * y + x, abs=1e-12)
        gx, gy = s.gradient(x, y)
        assert (gx, gy) == pytest.approx((0.6 * x - 0.2 * y + 1.0, -0.2 * x + 0.2 * y), abs=1e-12)


def test_end_slope_keeps_the_direction_of_the_data() -> None:
    # V_new falls from the start with curvature: the second secant is more than 3 times the
    # first. PCHIP's end slope is 0 there (and a three-point extrapolation has the wrong sign),
    # so its descent cannot leave the start; the guarded end slope follows the first secant.
    prof = np.array([[1.0, 0.95, 0.76, 0.6, 0.76]])
    assert ValueSurface(prof, "pchip").gradient(0.0, 0.0) == (0.0, 0.0)
    for interpolation in ("makima", "catmull_rom"):
        gx, _ = ValueSurface(prof, interpolation).gradient(0.0, 0.0)  # type: ignore[arg-type]
        assert gx == pytest.approx(-0.05)


# -- exact CDG: analytic surfaces on which the former defaults (PCHIP + Brent alone) fail ---------
#: The former defaults, for the record: each test below fails with them.
OLD_DEFAULTS = CDGConfig(interpolation="pchip", line_samples=0)


#: 2 sigma^2 of the ridge's Gaussian cross-section (sigma = 2.5 cells). On a much narrower ridge
#: the paper's per-axis descent zigzags in ever shorter steps and meets its stopping threshold
#: before the top, whatever the interpolation.
RIDGE_WIDTH = 12.5


def curved_ridge() -> np.ndarray:
    """10 x 10: V rises slowly towards (9, 9) along the ridge y = 9 (x / 9)^2 and falls off it."""
    xs, ys = grid(10, 10)
    return (xs + ys) / 18.0 + np.exp(-((ys - 9.0 * (xs / 9.0) ** 2) ** 2) / RIDGE_WIDTH)


def test_descent_follows_a_curved_ridge_to_its_top() -> None:
    # PCHIP snaps every line search onto a cell that is a peak along its row or column, where its
    # gradient is exactly 0: the former defaults stop at (3, 1).
    g = gradient_function(curved_ridge(), (0, 0), (9, 9), CDGConfig())
    path = g.descent.points
    assert np.hypot(*(path[-1] - (9.0, 9.0))) < 0.5
    # it follows the ridge: every iterate within one cell of the ridge line (measured: 0.87)
    assert np.max(np.abs(path[:, 1] - 9.0 * (path[:, 0] / 9.0) ** 2)) < 1.0
    assert len(path) > 10


def test_descent_reaches_a_bump_between_cells() -> None:
    # a Gaussian bump whose top (6.4, 4.4) lies between cells; PCHIP's surface peaks at the cell
    # (6, 4), 0.57 cell away (its slopes vanish at every discrete maximum)
    xs, ys = grid(10, 10)
    top = (6.4, 4.4)
    v = np.exp(-((xs - top[0]) ** 2 + (ys - top[1]) ** 2) / (2 * 2.5**2))
    for mode in ("per_axis", "joint"):
        g = gradient_function(v, (0, 0), (9, 9), CDGConfig(mode=mode))  # type: ignore[arg-type]
        assert np.hypot(*(g.descent.points[-1] - top)) < 0.5


def test_line_search_finds_the_global_minimum_along_the_segment() -> None:
    from gradband.attack.gradient_function import _line_minimum

    # phi falls from t = 0 into a shallow basin at t = 3, rises, then falls into a deeper one at 9
    def phi(t: float) -> float:
        return float(1.0 - 0.4 * np.exp(-((t - 3.0) ** 2) / 2) - np.exp(-((t - 9.0) ** 2) / 2))

    def phis(ts: np.ndarray) -> np.ndarray:
        return np.array([phi(t) for t in ts])

    t, f = _line_minimum(phi, phis, 11.0, phi(0.0), 1e-6, 88, 3)
    assert t == pytest.approx(9.0, abs=1e-4) and f == pytest.approx(phi(9.0), abs=1e-9)
    # Brent alone over the whole segment stops in the shallow basin
    t_local, _ = _line_minimum(phi, phis, 11.0, phi(0.0), 1e-6, 0, 3)
    assert t_local == pytest.approx(3.0, abs=1e-3)
    # the same profile as a 1-row map: one iteration of the descent jumps to the deeper basin
    prof = np.array([[phi(float(x)) for x in range(12)]])
    g = gradient_function(-prof, (0, 0), (11, 0), CDGConfig(max_iter=1))
    assert g.descent.points[-1, 0] == pytest.approx(9.0, abs=0.05)


def test_gradient_is_not_zero_at_non_stationary_cells_of_a_smooth_surface() -> None:
    # PCHIP's gradient is exactly (0, 0) at the ridge cells that are peaks along both their row
    # and column, e.g. (3, 1), and has a zero component at every peak along one axis.
    v = curved_ridge()
    s = ValueSurface(v, CDGConfig().interpolation)
    xs, ys = grid(10, 10)
    r = 9.0 * (xs / 9.0) ** 2
    bump = np.exp(-((ys - r) ** 2) / RIDGE_WIDTH)
    true_gy = 1.0 / 18.0 - bump * 2.0 * (ys - r) / RIDGE_WIDTH
    true_gx = 1.0 / 18.0 + bump * 2.0 * (ys - r) / RIDGE_WIDTH * 2.0 * xs / 9.0
    checked = 0
    for y in range(1, 9):
        for x in range(1, 9):
            gx, gy = s.gradient(float(x), float(y))
            for got, true in ((gx, true_gx[y, x]), (gy, true_gy[y, x])):
                if abs(true) > 0.02:  # non-stationary along this axis
                    checked += 1
                    assert got != 0.0 and np.sign(got) == np.sign(true)
    assert checked > 80
