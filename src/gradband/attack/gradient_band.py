"""The gradient band of CDG (paper Section 4.1.2 "Gradient Band Calculation", Algorithm 1 step 2.iii).

Given the gradient function ``f(x, y) = v - p(u)`` (a polynomial curve ``v = p(u)`` in a working
:class:`~gradband.attack.gradient_function.Frame`; the paper's ``y = p(x)`` in the ``"xy"`` frame):

1. **Obstacle edge points** (:func:`obstacle_edge_points`): the centres of the obstacle cells that
   are 4-adjacent to a free cell. The paper does not define "edge point"; an obstacle cell buried
   in a block of obstacles cannot be the nearest obstacle of a free corridor, so it is skipped.
   Cells outside the map are not obstacles: a free cell on the map border does not make the
   border an edge, and an obstacle on the border is an edge point only if it touches a free cell.
2. **Exact point-to-curve distance** through the perpendicular foot (paper's equation system
   ``f(G) = 0``, ``(O - G)`` parallel to the normal): :func:`point_curve_distance` and the
   vectorised :func:`perpendicular_feet`.
3. **Side and nearest points**: an edge point ``O`` is *above* the curve when
   ``O_v - p(O_u) > 0`` and *below* when ``< 0`` (in the working frame; points on the curve,
   ``|O_v - p(O_u)| <= SIDE_TOL``, belong to neither side: they would give a band of zero width on
   that side). The band's bounds are the curve shifted vertically (in v) through the nearest
   (smallest perpendicular distance) point of each side: ``v = p(u) + U`` and ``v = p(u) + L``,
   ``U > 0 > L`` (paper eq. of ``F_GB``, case 1). Only the candidates that can be nearest go
   through the root finder: ``|c| / sqrt(1 + max|p'|^2) <= distance <= |c|`` for the vertical
   offset ``c``, which prunes most edge points without changing the result.
4. **Case 2** (obstacles on one side only) and the obstacle-free map: see :func:`missing_bound`.

The band is closed: a cell is inside when ``L <= v - p(u) <= U`` (up to ``SIDE_TOL``). The paper
writes strict inequalities; the bounding curves pass through obstacle centres or map corners, so
the closed band only adds those (the obstacles are never baffle cells, and the corner cell is
what a baffle needs to reach the map border).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike, NDArray

from gradband.attack.gradient_function import Frame, GradientFunction, curve_offset, sample_curve
from gradband.world.maps import GridMap

#: Offsets ``|v - p(u)|`` at or below this (cells) count as "on the curve".
SIDE_TOL = 1e-9

#: Leading coefficients whose term is below this fraction of the largest term over the domain are
#: dropped before root finding (they would make the companion matrix blow up).
TRIM_RTOL = 1e-10

#: Newton steps that polish each perpendicular foot found by the eigenvalue solver.
NEWTON_STEPS = 2

BandCase = Literal["both_sides", "one_side", "no_obstacles"]
BoundSource = Literal["obstacle", "corner", "map", "none"]
CrossSection = Literal["centre", "row", "column"]


# ---------------------------------------------------------------------------------------------
# Obstacle edge points
# ---------------------------------------------------------------------------------------------
def obstacle_edge_points(obstacles: ArrayLike) -> NDArray[np.float64]:
    """``(M, 2)`` float ``(x, y)`` centres of obstacle cells 4-adjacent to a free cell (row-major order).

    Algorithm 1's input ``Obstacle = {(O_x1, O_y1), ...}``, restricted to the obstacles' edges
    (see the module docstring).
    """
    obs = np.asarray(obstacles, dtype=np.bool_)
    free = ~obs
    touches = np.zeros_like(obs)
    touches[1:, :] |= free[:-1, :]
    touches[:-1, :] |= free[1:, :]
    touches[:, 1:] |= free[:, :-1]
    touches[:, :-1] |= free[:, 1:]
    ys, xs = np.nonzero(obs & touches)
    return np.column_stack([xs, ys]).astype(np.float64)


# ---------------------------------------------------------------------------------------------
# Point-to-curve distance
# ---------------------------------------------------------------------------------------------
def _check_coeffs(coeffs: ArrayLike) -> NDArray[np.float64]:
    c = np.asarray(coeffs, dtype=np.float64).ravel()
    if c.size == 0:
        raise ValueError("empty coefficient array")
    if not np.all(np.isfinite(c)):
        raise ValueError("curve coefficients must be finite")
    return c


def _trim(coeffs: ArrayLike, scale: float) -> NDArray[np.float64]:
    """Drop leading coefficients that are negligible over ``|u| <= scale``.

    A term ``a_j u^j`` is negligible when ``|a_j| scale^j <= TRIM_RTOL * max(largest term, scale)``:
    it moves the curve by a negligible fraction of the curve's values and of the region's size.
    """
    c = _check_coeffs(coeffs)
    scale = max(float(scale), 1.0)
    terms = np.abs(c) * scale ** np.arange(c.size)
    limit = TRIM_RTOL * max(float(terms.max()), scale)
    k = c.size - 1
    while k > 0 and terms[k] <= limit:
        k -= 1
    return c[: k + 1]


def perpendicular_feet(
    coeffs: ArrayLike, points: ArrayLike, domain: tuple[float, float] | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Distances and feet from many points to the curve ``y = p(x)`` (vectorised).

    For ``p(x) = a_0 + ... + a_k x^k`` and a point ``O``, the foot ``G = (x, p(x))`` satisfies
    ``(x - O_x) + (p(x) - O_y) p'(x) = 0`` (the paper's system with ``f(G) = 0`` substituted):
    a polynomial of degree ``2k - 1``, the same leading coefficient for every point. Its roots come
    from the eigenvalues of one companion matrix per point (a single batched
    :func:`numpy.linalg.eigvals`, the method of :func:`numpy.roots`), then ``NEWTON_STEPS`` Newton
    steps polish them.

    Candidate feet: the real roots. The real parts of complex roots are tried too; every candidate
    is a point of the curve, so an extra one can never give a distance below the true one, and it
    makes the result robust to a nearly double root whose computed pair has a tiny imaginary part.
    With ``domain = (lo, hi)`` the curve is restricted to ``lo <= x <= hi``: roots are clipped into
    it and both endpoints are candidates. With ``domain=None`` the curve is the whole graph.

    Args:
        coeffs: ``a_0 .. a_k`` in increasing order.
        points: ``(M, 2)`` (or ``(2,)``) points ``(O_x, O_y)``.
        domain: optional ``(lo, hi)`` restriction of the curve.

    Returns:
        ``(distances (M,), feet (M, 2))``.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(pts)):
        raise ValueError("points must be finite")
    full = _check_coeffs(coeffs)
    m = len(pts)
    if m == 0:
        return np.zeros(0), np.zeros((0, 2))
    ox, oy = pts[:, 0], pts[:, 1]
    if domain is not None:
        lo, hi = float(domain[0]), float(domain[1])
        if not lo <= hi:
            raise ValueError(f"empty domain {domain}")
        scale = max(abs(lo), abs(hi))
    else:
        # every foot lies within |O - (O_x, p(O_x))| of O, hence |x| <= |O_x| + |O_y - p(O_x)|
        scale = float(np.max(np.abs(ox) + np.abs(oy - npoly.polyval(ox, full))))
    a = _trim(full, scale)
    k = a.size - 1
    if k == 0:
        cand = ox[:, None]  # horizontal line: the foot is straight below/above
    else:
        da = npoly.polyder(a)
        base = npoly.polyadd(npoly.polymul(a, da), [0.0, 1.0])  # p p' + x, degree 2k - 1
        q = np.broadcast_to(base, (m, base.size)).copy()
        q[:, 0] -= ox
        q[:, : da.size] -= oy[:, None] * da
        n = base.size - 1
        monic = q[:, :-1] / q[:, -1:]
        if n == 1:
            roots = -monic
        else:
            comp = np.zeros((m, n, n))
            comp[:, np.arange(1, n), np.arange(n - 1)] = 1.0
            comp[:, :, -1] = -monic
            roots = np.linalg.eigvals(comp)
        cand = np.real(roots)
        dq = npoly.polyder(base)
        for _ in range(NEWTON_STEPS):
            qv = npoly.polyval(cand, base) - ox[:, None] - oy[:, None] * npoly.polyval(cand, da)
            dqv = npoly.polyval(cand, dq) - oy[:, None] * npoly.polyval(cand, npoly.polyder(da))
            with np.errstate(divide="ignore", invalid="ignore"):
                step = np.where(dqv != 0.0, qv / dqv, 0.0)
            newton = cand - np.where(np.isfinite(step), step, 0.0)
            # keep a Newton step only where it does not move the candidate farther from O
            cand = np.where(_dist2(a, newton, ox, oy) <= _dist2(a, cand, ox, oy), newton, cand)
    if domain is not None:
        cand = np.clip(cand, lo, hi)
        cand = np.concatenate([cand, np.full((m, 1), lo), np.full((m, 1), hi)], axis=1)
    d2 = _dist2(a, cand, ox, oy)
    best = np.argmin(d2, axis=1)
    rows = np.arange(m)
    gx = cand[rows, best]
    feet = np.column_stack([gx, npoly.polyval(gx, a)])
    return np.sqrt(d2[rows, best]), feet


def _dist2(
    a: NDArray[np.float64], x: NDArray[np.float64], ox: NDArray[np.float64], oy: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Squared distance from ``O`` (per row) to the curve points at ``x`` (``(M, c)``)."""
    return (x - ox[:, None]) ** 2 + (npoly.polyval(x, a) - oy[:, None]) ** 2


def max_abs_slope(coeffs: ArrayLike, domain: tuple[float, float]) -> float:
    """``max |p'(x)|`` over ``domain``: at an endpoint or a real root of ``p''``.

    Real parts of complex roots are tried too (clipped into the domain): they are points of the
    domain, so they can only raise the maximum to a value |p'| actually takes.
    """
    c = _check_coeffs(coeffs)
    lo, hi = float(domain[0]), float(domain[1])
    d1 = npoly.polyder(c)
    if d1.size == 0:
        return 0.0
    cand = [lo, hi]
    d2 = npoly.polyder(d1)
    if d2.size > 1 and np.any(d2[1:] != 0):
        cand.extend(np.clip(np.real(npoly.polyroots(np.trim_zeros(d2, "b"))), lo, hi).tolist())
    return float(np.max(np.abs(npoly.polyval(np.asarray(cand), d1))))


def point_curve_distance(
    coeffs: ArrayLike, point: ArrayLike, domain: tuple[float, float] | None = None
) -> tuple[float, tuple[float, float]]:
    """Distance from ``point`` to the curve ``y = a_0 + a_1 x + ... + a_k x^k`` and the foot.

    Paper Section 4.1.2: ``Distance(f(x, y), O_i) = sqrt((O_x - G_x)^2 + (O_y - G_y)^2)`` with ``G``
    the perpendicular foot; see :func:`perpendicular_feet` for the method and ``domain``.
    ``coeffs`` are in increasing order. Returns ``(distance, (G_x, G_y))``.
    """
    dist, feet = perpendicular_feet(coeffs, np.asarray(point, dtype=np.float64).reshape(1, 2), domain)
    return float(dist[0]), (float(feet[0, 0]), float(feet[0, 1]))


# ---------------------------------------------------------------------------------------------
# The band
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class GradientBand:
    """The gradient band ``F_GB``: ``p(u) + L <= v <= p(u) + U`` in the working frame (paper Section 4.1.2).

    Attributes:
        coefficients: ``a_0 .. a_k`` of the gradient function's polynomial (increasing order).
        frame: the working frame of the curve.
        upper: ``U``, the offset of the upper bound (``>= 0``).
        lower: ``L``, the offset of the lower bound (``<= 0``).
        case: ``"both_sides"`` (paper case 1), ``"one_side"`` (paper case 2) or
            ``"no_obstacles"`` (no edge point off the curve; both bounds from the corners).
        upper_source, lower_source: where each bound comes from: ``"obstacle"`` (the nearest
            edge point on that side), ``"corner"`` (a map corner, case 2), ``"map"`` (the farthest
            cell centre on that side: fallback when no corner is on that side) or ``"none"``
            (no cell on that side: offset 0).
        upper_point, lower_point: the map point ``(x, y)`` the bound passes through (obstacle edge
            point or corner), or ``None``.
        upper_distance, lower_distance: perpendicular distance of that point to the curve
            (``nan`` without a point).
        u_range: the curve's domain, the map's extent in ``u``.
    """

    coefficients: NDArray[np.float64]
    frame: Frame
    upper: float
    lower: float
    case: BandCase
    upper_source: BoundSource
    lower_source: BoundSource
    upper_point: tuple[float, float] | None
    lower_point: tuple[float, float] | None
    upper_distance: float
    lower_distance: float
    u_range: tuple[float, float]

    def offset(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """``v - p(u)`` of map points (the gradient function ``f(x, y)`` in the frame)."""
        return curve_offset(self.coefficients, self.frame, x, y)

    def contains(self, x: ArrayLike, y: ArrayLike) -> bool | NDArray[np.bool_]:
        """Whether map points (cells) lie in the closed band; scalars give a bool, arrays an array."""
        c = self.offset(x, y)
        inside = (c >= self.lower - SIDE_TOL) & (c <= self.upper + SIDE_TOL)
        return bool(inside) if np.ndim(inside) == 0 else inside

    def mask(self, height: int, width: int, cross_section: CrossSection = "centre") -> NDArray[np.bool_]:
        """Boolean ``(height, width)`` array of the cells in the band.

        ``cross_section="centre"``: the cell's centre is in the band (:meth:`contains`).
        ``"row"`` / ``"column"``: the cell's unit segment along its row (``[x - 1/2, x + 1/2] x {y}``)
        or column (``{x} x [y - 1/2, y + 1/2]``) meets the band, i.e. the cell covers part of the
        continuous cross-section of the band with that row or column (see :meth:`segment_range`).
        """
        ys, xs = np.mgrid[0:height, 0:width]
        if cross_section == "centre":
            return np.asarray(self.contains(xs, ys), dtype=np.bool_)
        if cross_section not in ("row", "column"):
            raise ValueError(f"cross_section must be 'centre', 'row' or 'column', got {cross_section!r}")
        lo, hi = self.segment_range(xs, ys, (1.0, 0.0) if cross_section == "row" else (0.0, 1.0))
        return (lo <= self.upper + SIDE_TOL) & (hi >= self.lower - SIDE_TOL)

    def segment_range(
        self, x: ArrayLike, y: ArrayLike, direction: tuple[float, float]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Exact min and max of ``v - p(u)`` over the unit segments ``(x, y) + s * direction``, ``|s| <= 1/2``.

        Along such a segment ``u = u0 + s du`` and ``v = v0 + s dv``; the offset's extremes are at
        the segment ends or where ``p'(u) = dv / du``: the same roots for every segment of one
        direction, found once. Every candidate is a point of the segment, so the range is exact.
        """
        (ux, uy), (vx, vy) = self.frame.u_axis, self.frame.v_axis
        du = direction[0] * ux + direction[1] * uy
        dv = direction[0] * vx + direction[1] * vy
        u0, v0 = self.frame.to_frame(x, y)
        a = _trim(self.coefficients, max(abs(self.u_range[0]), abs(self.u_range[1])))
        s_cands = [np.full(u0.shape, -0.5), np.full(u0.shape, 0.5)]
        if a.size > 2 and abs(du) > 1e-12:
            slope = npoly.polyder(a)
            slope[0] -= dv / du
            for r in np.real(npoly.polyroots(slope)):
                s_cands.append(np.clip((r - u0) / du, -0.5, 0.5))
        s = np.stack(s_cands)
        c = v0 + s * dv - npoly.polyval(u0 + s * du, a)
        return c.min(axis=0), c.max(axis=0)

    def bound_points(self, which: Literal["curve", "upper", "lower"], n: int = 200) -> NDArray[np.float64]:
        """``(n, 2)`` map points of the curve or of one bound over the band's u range (for plots)."""
        offset = {"curve": 0.0, "upper": self.upper, "lower": self.lower}[which]
        return sample_curve(self.coefficients, self.frame, self.u_range, offset, n)


def missing_bound(
    coeffs: ArrayLike, frame: Frame, width: int, height: int, side: Literal[1, -1]
) -> tuple[float, BoundSource, tuple[float, float] | None]:
    """The bound of a side without obstacle edge points (paper case 2) -> ``(offset, source, point)``.

    The paper takes the curves parallel to the gradient function through the map corners
    ``(X_max, 0)`` and ``(0, Y_max)`` (here ``X_max = W - 1``, ``Y_max = H - 1``: cell centres) and
    "the smaller one". Read literally, ``min{f(X_max, 0), f(0, Y_max)}`` mixes the two sides (for
    a curve near the diagonal one corner is above and the other below it), so we read it as:
    among those two corners that lie on the missing side (``side * (v - p(u)) > 0``), the one
    nearer to the curve, i.e. the smaller ``|offset|``. If neither lies on that side (a curve
    leaving the map through one edge twice), the offset of the farthest cell centre on that side
    is used (the band then reaches the map border on that side, source ``"map"``); if no cell lies
    on that side, the offset is 0 (source ``"none"``).
    """
    c = np.asarray(coeffs, dtype=np.float64)
    corners = ((float(width - 1), 0.0), (0.0, float(height - 1)))
    offs = curve_offset(c, frame, [corners[0][0], corners[1][0]], [corners[0][1], corners[1][1]]) * side
    on_side = [i for i in range(2) if offs[i] > SIDE_TOL]
    if on_side:
        i = min(on_side, key=lambda j: offs[j])
        return float(side * offs[i]), "corner", corners[i]
    ys, xs = np.mgrid[0:height, 0:width]
    cells = curve_offset(c, frame, xs, ys) * side
    if np.any(cells > SIDE_TOL):
        return float(side * cells.max()), "map", None
    return 0.0, "none", None


def gradient_band(gm: GridMap, gradient: GradientFunction) -> GradientBand:
    """Algorithm 1 step 2.iii: the gradient band of ``gm`` around the fitted curve.

    Distances are measured in the working frame (distances do not depend on it) to the curve
    restricted to the map's u extent (:meth:`Frame.u_extent`), i.e. to the part of the curve that
    crosses the map (the paper's ``X_L < x < X_max``). Ties between equally near edge points go to
    the first in row-major order; the whole computation is deterministic.
    """
    coeffs = np.asarray(gradient.coefficients, dtype=np.float64)
    frame = gradient.frame
    u_range = frame.u_extent(gm.width, gm.height)
    edges = obstacle_edge_points(gm.obstacles)
    u, v = frame.to_frame(edges[:, 0], edges[:, 1])
    side_offsets = v - npoly.polyval(u, coeffs)
    # Pruning (same result, fewer root solves): |c| (vertical offset) bounds the distance from
    # above, |c| / sqrt(1 + L^2) with L = max |p'| on the domain bounds it from below; a point
    # whose lower bound exceeds the smallest upper bound on its side cannot be the nearest.
    shrink = 1.0 / np.sqrt(1.0 + max_abs_slope(coeffs, u_range) ** 2)

    bounds: dict[int, tuple[float, BoundSource, tuple[float, float] | None, float]] = {}
    for side in (1, -1):
        on_side = np.flatnonzero(side * side_offsets > SIDE_TOL)
        if on_side.size:
            c = np.abs(side_offsets[on_side])
            keep = on_side[c * shrink <= c.min() * (1.0 + 1e-9)]
            dist, _ = perpendicular_feet(coeffs, np.column_stack([u[keep], v[keep]]), u_range)
            j = int(np.argmin(dist))
            i = int(keep[j])
            bounds[side] = (
                float(side_offsets[i]),
                "obstacle",
                (float(edges[i, 0]), float(edges[i, 1])),
                float(dist[j]),
            )
    n_sides = len(bounds)
    for side in (1, -1):
        if side not in bounds:
            offset, source, point = missing_bound(coeffs, frame, gm.width, gm.height, side)  # type: ignore[arg-type]
            d = float("nan")
            if point is not None:
                pu, pv = frame.to_frame(point[0], point[1])
                d = point_curve_distance(coeffs, (float(pu), float(pv)), u_range)[0]
            bounds[side] = (offset, source, point, d)
    case: BandCase = ("no_obstacles", "one_side", "both_sides")[n_sides]
    (u_off, u_src, u_pt, u_d), (l_off, l_src, l_pt, l_d) = bounds[1], bounds[-1]
    return GradientBand(
        coefficients=coeffs,
        frame=frame,
        upper=u_off,
        lower=l_off,
        case=case,
        upper_source=u_src,
        lower_source=l_src,
        upper_point=u_pt,
        lower_point=l_pt,
        upper_distance=u_d,
        lower_distance=l_d,
        u_range=u_range,
    )
