"""The "gradient function" of CDG (paper Section 4.1.1 and step 1 / 2.i-ii of Algorithm 1).

Pipeline, for a value map ``V`` of shape ``(H, W)`` (``V[y, x]`` is the critic's value of the
agent standing on cell ``(x, y)``, see :mod:`gradband.world.maps` for the coordinates):

1. **Preprocessing** (paper eq. ``Value_new = Value_max - Value_original``): :func:`preprocess`.
   The critic's value is lowest near the start and the obstacles and highest at the destination,
   so steepest *descent* of ``V_new`` is steepest *ascent* of ``V``.
2. **Continuous surface** between cell centres: :class:`ValueSurface`. Cell ``(x, y)`` is the point
   ``(x, y)`` of the plane; the surface is defined on the rectangle ``[0, W-1] x [0, H-1]`` of the
   cell centres. Interpolation (the paper does not say how V is evaluated between cells):

   The three Hermite methods are piecewise bicubic Hermite interpolation whose nodal derivatives
   ``V_x``, ``V_y``, ``V_xy`` come from 1-D slope estimates along the rows and columns (``V_xy``:
   the estimate along y of ``V_x``). They interpolate every cell value, are C1 (continuous
   gradient, what the exact line searches need), exact on planes, and local (a 4 x 4 stencil), so
   an obstacle's value drop only shapes the cells next to it.

   - ``"makima"`` (default): the modified Akima slopes (:class:`scipy.interpolate.Akima1DInterpolator`,
     ``method="makima"``): a weighted mean of the two neighbouring secants, each weighted by how
     little the secants on the *other* side change. On smooth data it is close to the central
     difference, so it does not force a zero slope where a cell is a peak along its row or column
     (on a smooth ridge the gradient stays non-zero and the descent can climb it); next to a sharp
     drop it leans on the smooth side, so it overshoots far less than Catmull-Rom.
   - ``"catmull_rom"``: central differences (Keys' cubic convolution, ``a = -1/2``): exact on
     quadratics, the most accurate on smooth surfaces, but it undershoots next to obstacles.
   - ``"pchip"`` (the former default): Fritsch-Carlson (PCHIP) slopes. Monotone along rows and
     columns, hence no overshoot at all, but it sets the slope to exactly 0 at every cell that is
     a peak along its row or column (and at a border cell whose second secant exceeds 3 times the
     first): on a smooth ridge the descent lands on such a cell and stops there.
   - ``"cubic"``: the interpolating tensor-product bicubic spline
     (:class:`scipy.interpolate.RectBivariateSpline`, smoothing ``s = 0``): C2, but global, so it
     rings near obstacles -- enough to turn the gradient at a corner start cell outwards, so the
     descent stops at once (see the test ``test_hermite_does_not_ring_at_a_corner_start``).
     :class:`scipy.interpolate.RegularGridInterpolator`'s ``"cubic"`` gives the same surface on
     these maps and its ``"quintic"`` rings more (measured, not offered).
   - ``"linear"``: bilinear interpolation (the same spline class with degree 1); its gradient is
     piecewise constant and jumps across cell centres.

   Why makima (measured on these candidates; per-axis descent, global line search): on 40 smooth
   random 20 x 20 surfaces PCHIP's gradient had an exactly zero component at 2,202 of 25,920
   interior (cell, axis) pairs, both components zero at 122 of 12,960 cells; every other method
   at none. On a Gaussian ridge (sigma 2.5 cells) rising along ``y = 9 (x / 9)^2`` PCHIP with the
   former Brent search stops at (5, 3), makima climbs to the top (9, 9) (the test
   ``test_descent_follows_a_curved_ridge_to_its_top``). A Gaussian bump's top between cells is
   reached within 0.06 cell by makima and Catmull-Rom, 0.5-0.57 cell by PCHIP (its nearest cell).
   Near obstacles (30 random maps per size, density 0.1, the stand-in critic "minus the BFS
   distance", obstacle cells below every free cell) the descent ends within half a cell of the
   destination on 30 / 30 maps of 10 x 10 / 20 x 20 with PCHIP, 27 / 28 with makima, 27 / 24 with
   Catmull-Rom and 26 / 10 with the spline: a non-monotone surface dips next to an obstacle's
   drop, and the dip can be the lowest point of a line search (largest dip below a cell's lowest
   corner: PCHIP 0, makima 8 %, Catmull-Rom 10 %, spline 45 % of the value range; cells dipping
   by more than 0.1 %: 0, 432, 2,612, 3,188 over 20 maps of 20 x 20). Makima is the trade-off:
   none of PCHIP's zero slopes, most of its robustness at obstacles.

   The splines use degree ``min(k, n - 1)`` on an axis of ``n < 4`` cells; an axis with a single
   cell (a 1-row or 1-column map) is constant (zero derivative) for every method.
3. **Steepest descent with exact line search** (paper eqs. for ``X^{k+1}``, ``Y^{k+1}`` and
   ``phi(alpha_J)``): :func:`steepest_descent`, in two modes:

   - ``"per_axis"`` (default, the paper's formula): ``alpha_x`` minimises ``V_new`` along the x
     direction alone, ``alpha_y`` along the y direction alone (each with the other coordinate held
     at its current value), then both coordinates are updated at once:
     ``X^{k+1} = X^k - alpha_x dV/dX``, ``Y^{k+1} = Y^k - alpha_y dV/dY``.
   - ``"joint"`` (textbook steepest descent): one ``alpha`` along the whole gradient.

   Each line search is global over its segment, as the paper's ``alpha_J = argmin V(...)`` asks
   (:func:`_line_minimum`): the segment (the step lengths that keep the point inside the map, as
   before; it may cross obstacle cells) is sampled ``line_samples`` times per cell crossed, then
   Brent's bounded method (``scipy.optimize.minimize_scalar``, ``method="bounded"``) refines the
   ``line_brackets`` lowest sampled local minima. Brent alone over the whole segment
   (``line_samples = 0``, the former search) finds *a* local minimum: on 30 random 10 x 10 maps
   with the stand-in critic it missed the lowest one in 9 of 90 per-axis line searches (PCHIP) and
   12 of 94 (Catmull-Rom), the sampled search in none (each checked against 400 samples per cell).
   The descent stops when one iteration lowers ``V_new`` by less than ``tol * (V_max - V_min)``
   (the paper's "descending height ... less than the predefined threshold"), at a zero gradient,
   when no step lowers ``V_new``, or after ``max_iter`` iterations. The recorded points are the start point followed by
   every accepted iterate.
4. **Least-squares polynomial fit** (paper eqs. for ``R^2`` and the Vandermonde system):
   :func:`fit_polynomial`, ``v = a_0 + a_1 u + ... + a_k u^k`` in a working :class:`Frame`
   (``u = x``, ``v = y`` in the paper's own ``"xy"`` frame; :func:`choose_frame` for the rule),
   through the points of :func:`fit_points` (the descent path sampled every cell, plus the
   destination; both choices of ours, documented there).

The result is a :class:`GradientFunction`; all of it is configured by :class:`CDGConfig`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.polynomial import Polynomial
from numpy.polynomial import polynomial as npoly
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import RectBivariateSpline
from scipy.optimize import minimize_scalar

from gradband.attack.config import (
    HERMITE_INTERPOLATIONS,
    INTERPOLATIONS,
    CDGConfig,
    DescentMode,
    FrameKind,
    Interpolation,
)
from gradband.errors import ConfigError

Point = tuple[float, float]

#: Two u values closer than this (cells) count as one when the fit degree is chosen: iterates that
#: differ by less than half a cell carry no information about the curve's shape.
DISTINCT_TOL = 0.5


# ---------------------------------------------------------------------------------------------
# Step 1.i: preprocessing and the continuous surface
# ---------------------------------------------------------------------------------------------
def _as_value_map(value_map: ArrayLike) -> NDArray[np.float64]:
    values = np.asarray(value_map, dtype=np.float64)
    if values.ndim != 2 or 0 in values.shape:
        raise ValueError(f"value map must be a non-empty 2-D array (H, W), got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError("value map contains NaN or infinite values")
    return values


def preprocess(value_map: ArrayLike) -> NDArray[np.float64]:
    """``V_new = V_max - V`` (paper Section 4.1.1, Algorithm 1 step 1.i); non-negative, 0 at the max."""
    values = _as_value_map(value_map)
    return values.max() - values


#: Bicubic Hermite basis: patch coefficients ``A = M F M^T`` from the nodal matrix ``F``.
_HERMITE = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [-3.0, 3.0, -2.0, -1.0], [2.0, -2.0, 1.0, 1.0]])


def _pchip_slopes(z: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """Fritsch-Carlson (PCHIP) derivative estimates at the nodes of ``z`` along ``axis`` (unit spacing).

    The formulas of :class:`scipy.interpolate.PchipInterpolator` for equal spacing: the harmonic
    mean of the neighbouring secants inside (0 where they differ in sign), the shape-preserving
    three-point formula at the ends; vectorised over the other axis.
    """
    zz = np.moveaxis(np.asarray(z, dtype=np.float64), axis, 0)
    n = zz.shape[0]
    d = np.zeros_like(zz)
    delta = np.diff(zz, axis=0)
    if n == 2:
        d[:] = delta[0]
        return np.moveaxis(d, 0, axis)
    left, right = delta[:-1], delta[1:]
    same = left * right > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        harmonic = 2.0 / (1.0 / left + 1.0 / right)
    d[1:-1] = np.where(same, harmonic, 0.0)
    for end, (d0, d1) in ((0, (delta[0], delta[1])), (-1, (delta[-1], delta[-2]))):
        slope = (3.0 * d0 - d1) / 2.0
        slope = np.where(np.sign(slope) != np.sign(d0), 0.0, slope)
        slope = np.where((np.sign(d0) != np.sign(d1)) & (np.abs(slope) > 3.0 * np.abs(d0)), 3.0 * d0, slope)
        d[end] = slope
    return np.moveaxis(d, 0, axis)


def _end_sign_guard(d: NDArray[np.float64], zz: NDArray[np.float64]) -> NDArray[np.float64]:
    """End slopes ``d[0]``, ``d[-1]`` (axis 0) replaced by the end secant where their sign differs from it.

    A slope extrapolated from three or more nodes (the one-sided three-point formula, makima's
    extended secants) takes the wrong sign at an end where the data curve sharply, e.g. the
    second secant more than 3 times the first with the same sign: the surface then has a false
    extremum on the map border, which turns the gradient out of the map (the start cell is a map
    corner, so the descent stops at once). PCHIP sets such a slope to 0, which stops it as well;
    the end secant keeps the data's direction (first-order accurate there) and is 0 only on
    flat data. Our choice; the paper does not interpolate.
    """
    for end, nxt in ((0, 1), (-1, -2)):
        secant = zz[nxt] - zz[end] if end == 0 else zz[end] - zz[nxt]
        wrong = np.sign(d[end]) != np.sign(secant)
        d[end] = np.where(wrong, secant, d[end])
    return d


def _catmull_rom_slopes(z: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """Catmull-Rom / Keys (a = -1/2) derivative estimates at the nodes of ``z`` along ``axis`` (unit spacing).

    Central differences ``(z[i+1] - z[i-1]) / 2`` inside; at the ends the one-sided three-point
    formula ``(-3 z[0] + 4 z[1] - z[2]) / 2``, which is Keys' (1981) boundary condition (the
    extrapolated node ``3 z[0] - 3 z[1] + z[2]``), guarded by :func:`_end_sign_guard`. Exact on
    quadratics away from a guarded end; two nodes give the secant.
    """
    zz = np.moveaxis(np.asarray(z, dtype=np.float64), axis, 0)
    n = zz.shape[0]
    d = np.empty_like(zz)
    if n == 2:
        d[:] = zz[1] - zz[0]
        return np.moveaxis(d, 0, axis)
    d[1:-1] = 0.5 * (zz[2:] - zz[:-2])
    d[0] = 0.5 * (-3.0 * zz[0] + 4.0 * zz[1] - zz[2])
    d[-1] = 0.5 * (3.0 * zz[-1] - 4.0 * zz[-2] + zz[-3])
    return np.moveaxis(_end_sign_guard(d, zz), 0, axis)


def _makima_slopes(z: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """Modified Akima ("makima") derivative estimates at the nodes of ``z`` along ``axis`` (unit spacing).

    The formulas of :class:`scipy.interpolate.Akima1DInterpolator` with ``method="makima"``:
    the slope is a weighted mean of the two neighbouring secants, weights
    ``|d[i+1] - d[i]| + |d[i+1] + d[i]| / 2`` and ``|d[i-1] - d[i-2]| + |d[i-1] + d[i-2]| / 2``,
    the secants extended linearly by two beyond each end; vectorised over the other axis. The end
    slopes are guarded by :func:`_end_sign_guard` (a deviation from scipy's formula there).
    """
    zz = np.moveaxis(np.asarray(z, dtype=np.float64), axis, 0)
    n = zz.shape[0]
    if n == 2:
        d = np.empty_like(zz)
        d[:] = zz[1] - zz[0]
        return np.moveaxis(d, 0, axis)
    m = np.empty((n + 3, *zz.shape[1:]))
    m[2:-2] = np.diff(zz, axis=0)
    m[1] = 2.0 * m[2] - m[3]
    m[0] = 2.0 * m[1] - m[2]
    m[-2] = 2.0 * m[-3] - m[-4]
    m[-1] = 2.0 * m[-2] - m[-3]
    dm = np.abs(np.diff(m, axis=0))
    pm = np.abs(m[1:] + m[:-1])
    f1 = dm[2:] + 0.5 * pm[2:]
    f2 = dm[:-2] + 0.5 * pm[:-2]
    f12 = f1 + f2
    fill = 0.5 * (m[3:] + m[:-3])  # scipy's value where both weights vanish
    defined = f12 > 1e-9 * (f12.max() if f12.size else 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        slope = m[1:-2] + (f2 / f12) * (m[2:-1] - m[1:-2])
    return np.moveaxis(_end_sign_guard(np.where(defined, slope, fill), zz), 0, axis)


#: Nodal slope estimates of the bicubic Hermite interpolations.
_SLOPES: dict[str, Callable[[NDArray[np.float64], int], NDArray[np.float64]]] = {
    "makima": _makima_slopes,
    "catmull_rom": _catmull_rom_slopes,
    "pchip": _pchip_slopes,
}


def _powers(t: float, derivative: bool = False) -> NDArray[np.float64]:
    """``(1, t, t^2, t^3)`` or its derivative ``(0, 1, 2t, 3t^2)``."""
    if derivative:
        return np.array([0.0, 1.0, 2.0 * t, 3.0 * t * t])
    return np.array([1.0, t, t * t, t * t * t])


class ValueSurface:
    """A continuous surface through the cell values of a ``(H, W)`` map, with its gradient.

    The surface lives on ``[0, W-1] x [0, H-1]`` (cell centres at integer points); coordinates
    outside are clamped onto it. See the module docstring for the interpolation choices. A map
    axis of a single cell is duplicated internally (two identical rows or columns), so the
    surface is constant along it and its derivative there is 0.
    """

    def __init__(self, values: ArrayLike, interpolation: Interpolation = "makima") -> None:
        if interpolation not in INTERPOLATIONS:
            raise ConfigError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
        z = _as_value_map(values)
        self.height, self.width = z.shape
        self.interpolation = interpolation
        self.values_range = float(z.max() - z.min())
        self.x_max = float(self.width - 1)
        self.y_max = float(self.height - 1)
        if self.height == 1:
            z = np.vstack([z, z])
        if self.width == 1:
            z = np.hstack([z, z])
        self._nx, self._ny = z.shape[1], z.shape[0]
        self._hermite = interpolation in HERMITE_INTERPOLATIONS
        if self._hermite:
            slopes = _SLOPES[interpolation]
            fx, fy = slopes(z, 1), slopes(z, 0)
            fxy = slopes(fx, 0)

            # Nodal matrix per cell [j, i] (x first index, y second):
            # [[f00, f01, fy00, fy01], [f10, f11, fy10, fy11], [fx00, fx01, fxy00, fxy01], [fx10, ...]]
            def corners(a: NDArray[np.float64]) -> NDArray[np.float64]:
                return np.stack([np.stack([a[:-1, :-1], a[1:, :-1]], -1), np.stack([a[:-1, 1:], a[1:, 1:]], -1)], -2)

            nodal = np.block([[corners(z), corners(fy)], [corners(fx), corners(fxy)]])
            self._patches = _HERMITE @ nodal @ _HERMITE.T  # (ny - 1, nx - 1, 4, 4)
        else:
            k = 3 if interpolation == "cubic" else 1
            self._ky, self._kx = min(k, self._ny - 1), min(k, self._nx - 1)
            rows = np.arange(self._ny, dtype=np.float64)
            cols = np.arange(self._nx, dtype=np.float64)
            # RectBivariateSpline's first coordinate is the row (y), the second the column (x).
            self._spline = RectBivariateSpline(rows, cols, z, kx=self._ky, ky=self._kx, s=0)

    def clamp(self, x: float, y: float) -> Point:
        """The nearest point of the surface's rectangle."""
        return (min(max(x, 0.0), self.x_max), min(max(y, 0.0), self.y_max))

    def _patch(self, x: float, y: float) -> tuple[NDArray[np.float64], float, float]:
        i, j = min(int(x), self._nx - 2), min(int(y), self._ny - 2)
        return self._patches[j, i], x - i, y - j

    def value(self, x: float, y: float) -> float:
        """Surface value at ``(x, y)`` (clamped into the map)."""
        x, y = self.clamp(x, y)
        if not self._hermite:
            return float(self._spline.ev(y, x))
        a, t, s = self._patch(x, y)
        return float(_powers(t) @ a @ _powers(s))

    def values(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """Vectorised :meth:`value`."""
        xs = np.clip(np.asarray(x, dtype=np.float64), 0.0, self.x_max)
        ys = np.clip(np.asarray(y, dtype=np.float64), 0.0, self.y_max)
        if not self._hermite:
            return np.asarray(self._spline.ev(ys, xs), dtype=np.float64)
        xs, ys = np.broadcast_arrays(xs, ys)
        i = np.minimum(xs.astype(np.int64), self._nx - 2)
        j = np.minimum(ys.astype(np.int64), self._ny - 2)
        t, s = xs - i, ys - j
        tp = np.stack([np.ones_like(t), t, t * t, t**3], -1)
        sp = np.stack([np.ones_like(s), s, s * s, s**3], -1)
        return np.einsum("...a,...ab,...b->...", tp, self._patches[j, i], sp)

    def gradient(self, x: float, y: float) -> tuple[float, float]:
        """``(dV/dx, dV/dy)`` at ``(x, y)`` (clamped into the map).

        For the splines, along an axis of degree 1 (``"linear"``, or an axis of 2 cells) the
        derivative is the slope of the cell interval holding the point (on a cell centre the
        interval to the right / below, on the last cell the one to the left / above): FITPACK
        has no derivative of the order of the spline's degree.
        """
        x, y = self.clamp(x, y)
        if self._hermite:
            a, t, s = self._patch(x, y)
            gx = float(_powers(t, derivative=True) @ a @ _powers(s))
            gy = float(_powers(t) @ a @ _powers(s, derivative=True))
        else:
            gx = self._spline_derivative(x, y, self._kx, axis=1)
            gy = self._spline_derivative(x, y, self._ky, axis=0)
        return (0.0 if self.width == 1 else gx), (0.0 if self.height == 1 else gy)

    def _spline_derivative(self, x: float, y: float, degree: int, axis: int) -> float:
        if degree > 1:
            return float(self._spline.ev(y, x, dx=int(axis == 0), dy=int(axis == 1)))
        if axis == 1:
            i = float(min(int(x), self._nx - 2))
            return float(self._spline.ev(y, i + 1.0) - self._spline.ev(y, i))
        j = float(min(int(y), self._ny - 2))
        return float(self._spline.ev(j + 1.0, x) - self._spline.ev(j, x))


# ---------------------------------------------------------------------------------------------
# Step 1.ii-iii: steepest descent with an exact line search
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class DescentPath:
    """Points recorded by the steepest descent (paper: ``(X^1, Y^1) ... (X^n, Y^n)``).

    Attributes:
        points: float array ``(n, 2)`` of ``(x, y)``; row 0 is the start point.
        values: ``V_new`` at each point (non-increasing).
        n_iter: number of iterations run.
        stop_reason: ``"tolerance"`` (decrease under the threshold), ``"flat"`` (zero gradient),
            ``"no_decrease"`` (no step lowers V_new), ``"max_iter"``.
        mode: the line-search mode used.
    """

    points: NDArray[np.float64]
    values: NDArray[np.float64]
    n_iter: int
    stop_reason: str
    mode: DescentMode


def _line_minimum(
    phi: Callable[[float], float],
    phis: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    t_max: float,
    f0: float,
    xtol: float,
    n_samples: int,
    brackets: int,
) -> tuple[float, float]:
    """Exact line search: ``argmin_{0 <= t <= t_max} phi(t)`` -> ``(t, phi(t))``; ``(0, f0)`` if none is lower.

    The paper asks for the minimum along the whole line (``alpha_J = argmin V(J - alpha_J dV/dJ)``),
    the global one, not the first local one. With ``n_samples > 0``: ``phi`` is sampled at
    ``n_samples + 1`` equally spaced points of ``[0, t_max]`` (``phis``, vectorised; the callers
    ask for several samples per cell crossed, so every basin of the piecewise-cubic surface wider
    than two sample spacings holds a sample lower than both its neighbours), then Brent's bounded
    method refines each of the ``brackets`` lowest discrete local minima inside its two
    neighbouring intervals; the answer is the lowest of those and of all samples (the far end
    ``t_max`` included: on a monotone ray, e.g. a plane, the exact minimiser is the map border).
    What this can miss is a basin narrower than two sample spacings, whose depth below its
    neighbouring samples is then tiny (a cubic's dip over a sub-cell interval).

    ``n_samples = 0`` is the former, local search: Brent over the whole interval, plus ``t_max``;
    it finds *a* local minimum, not necessarily the lowest one.
    """
    best_t, best_f = 0.0, f0
    if t_max <= 0.0:
        return best_t, best_f
    candidates: list[tuple[float, float]] = []
    if n_samples <= 0:
        candidates.append((t_max, phi(t_max)))
        if t_max > xtol:
            res = minimize_scalar(phi, bounds=(0.0, t_max), method="bounded", options={"xatol": xtol})
            candidates.append((float(res.x), float(res.fun)))
    else:
        ts = np.linspace(0.0, t_max, n_samples + 1)
        fs = np.asarray(phis(ts), dtype=np.float64)
        fs[0] = f0
        k = int(np.argmin(fs))
        candidates.append((float(ts[k]), float(fs[k])))
        # discrete local minima, the two ends included: t = 0 is one when the basin the gradient
        # points into is narrower than one sample spacing (close to the minimum), t_max when the
        # minimum lies just short of the border
        lower_left = np.concatenate([[True], fs[1:] <= fs[:-1]])
        lower_right = np.concatenate([fs[:-1] <= fs[1:], [True]])
        minima = np.flatnonzero(lower_left & lower_right)
        if ts[1] > xtol:
            for i in minima[np.argsort(fs[minima], kind="stable")[:brackets]]:
                lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, n_samples)]
                res = minimize_scalar(phi, bounds=(lo, hi), method="bounded", options={"xatol": xtol})
                candidates.append((float(res.x), float(res.fun)))
    for t, f in candidates:
        if f < best_f:
            best_t, best_f = t, f
    return best_t, best_f


def _n_samples(length: float, samples_per_cell: int) -> int:
    """Sample intervals for a search over ``length`` cells (0 when bracketing is off)."""
    if samples_per_cell <= 0 or not np.isfinite(length):
        return 0
    return max(int(np.ceil(length * samples_per_cell)), 2)


def _max_step(p: float, d: float, hi: float) -> float:
    """Largest ``t >= 0`` with ``0 <= p + t d <= hi``."""
    if d > 0:
        return max((hi - p) / d, 0.0)
    if d < 0:
        return max(-p / d, 0.0)
    return np.inf


def _projected_direction(surface: ValueSurface, x: float, y: float) -> tuple[float, float]:
    """``-grad V`` with the components that point out of the map at a border zeroed.

    Deviation from the paper (which has no map borders in its formulas): projecting the gradient
    lets the descent slide along a border instead of stopping as soon as it touches one.
    """
    gx, gy = surface.gradient(x, y)
    dx, dy = -gx, -gy
    if (x <= 0.0 and dx < 0) or (x >= surface.x_max and dx > 0):
        dx = 0.0
    if (y <= 0.0 and dy < 0) or (y >= surface.y_max and dy > 0):
        dy = 0.0
    return dx, dy


def _axis_search(
    surface: ValueSurface, x: float, y: float, axis: int, d: float, f: float, search: _Search
) -> tuple[float, float]:
    """Exact 1-D line search along x (``axis=0``) or y (``axis=1``) in the direction of sign ``d``.

    Returns the signed step in cells and the value there (``(0, f)`` when ``d == 0``). The search
    is parametrised by the step length in cells (``alpha_J = t_J / |dV/dJ|``), so the tolerance
    and the bracketing density are in cells; the minimiser is the paper's ``alpha_J``. The segment
    is bounded by the map only (it may cross obstacle cells: the paper's line search knows the
    value surface, not the obstacles).
    """
    if d == 0.0:
        return 0.0, f
    sign = 1.0 if d > 0 else -1.0
    if axis == 0:
        t_max = _max_step(x, sign, surface.x_max)
        t, fv = _line_minimum(
            lambda t: surface.value(x + sign * t, y),
            lambda ts: surface.values(x + sign * ts, np.full_like(ts, y)),
            t_max,
            f,
            search.xtol,
            _n_samples(t_max, search.samples),
            search.brackets,
        )
    else:
        t_max = _max_step(y, sign, surface.y_max)
        t, fv = _line_minimum(
            lambda t: surface.value(x, y + sign * t),
            lambda ts: surface.values(np.full_like(ts, x), y + sign * ts),
            t_max,
            f,
            search.xtol,
            _n_samples(t_max, search.samples),
            search.brackets,
        )
    return sign * t, fv


def _step_per_axis(
    surface: ValueSurface, x: float, y: float, f: float, dx: float, dy: float, search: _Search
) -> tuple[float, float, float]:
    """Paper's update: ``alpha_x`` and ``alpha_y`` from separate 1-D line searches, applied together."""
    tx, fx = _axis_search(surface, x, y, 0, dx, f, search)
    ty, fy = _axis_search(surface, x, y, 1, dy, f, search)
    nx, ny = surface.clamp(x + tx, y + ty)
    fn = surface.value(nx, ny)
    if fn >= f and min(fx, fy) < f:
        # Deviation (safeguard): the two 1-D minimisers applied together can land higher than the
        # start of the iteration; then keep only the better of the two single-axis moves.
        if fx <= fy:
            return (*surface.clamp(x + tx, y), fx)
        return (*surface.clamp(x, y + ty), fy)
    return nx, ny, fn


def _step_joint(
    surface: ValueSurface, x: float, y: float, f: float, dx: float, dy: float, search: _Search
) -> tuple[float, float, float]:
    """Textbook update: one exact line search along the (projected) negative gradient."""
    norm = float(np.hypot(dx, dy))
    ux, uy = dx / norm, dy / norm
    t_max = min(_max_step(x, ux, surface.x_max), _max_step(y, uy, surface.y_max))
    # cells crossed along the segment: the x and y cell boundaries it passes, about t (|ux| + |uy|)
    n = _n_samples(t_max * (abs(ux) + abs(uy)), search.samples)
    t, _ = _line_minimum(
        lambda s: surface.value(x + s * ux, y + s * uy),
        lambda ss: surface.values(x + ss * ux, y + ss * uy),
        t_max,
        f,
        search.xtol,
        n,
        search.brackets,
    )
    nx, ny = surface.clamp(x + t * ux, y + t * uy)
    return nx, ny, surface.value(nx, ny)


@dataclass(frozen=True)
class _Search:
    """Line-search settings: Brent tolerance (cells), samples per cell crossed, brackets refined."""

    xtol: float
    samples: int
    brackets: int


def steepest_descent(
    surface: ValueSurface,
    start: Sequence[float],
    *,
    mode: DescentMode = "per_axis",
    tol: float = 1e-4,
    max_iter: int = 100,
    line_xtol: float = 1e-3,
    line_samples: int = 8,
    line_brackets: int = 3,
) -> DescentPath:
    """Steepest descent of ``surface`` from ``start`` with exact line searches (paper Section 4.1.1).

    Args:
        surface: the preprocessed surface ``V_new``.
        start: ``(x, y)``; clamped into the map.
        mode: ``"per_axis"`` (paper) or ``"joint"`` (textbook); see the module docstring.
        tol: stop when an iteration lowers the value by less than ``tol * (V_max - V_min)``; an
            iteration with a positive but too small decrease still records its point.
        max_iter: iteration bound.
        line_xtol: Brent tolerance in cells.
        line_samples: samples per cell crossed of the dense bracketing of each line search
            (0: Brent alone, a local search); see :func:`_line_minimum`.
        line_brackets: number of the lowest sampled brackets refined with Brent's method.

    Flat and degenerate surfaces (zero gradient, constant map, 1-row maps) stop immediately or
    after a few points; the start point is always recorded.
    """
    if mode not in ("per_axis", "joint"):
        raise ConfigError(f"mode must be 'per_axis' or 'joint', got {mode!r}")
    step = _step_per_axis if mode == "per_axis" else _step_joint
    search = _Search(float(line_xtol), int(line_samples), max(int(line_brackets), 1))
    threshold = tol * surface.values_range
    # Gradient components below this are numerical noise of the spline (a constant map).
    grad_floor = 1e-12 * max(surface.values_range, 1e-300)
    x, y = surface.clamp(float(start[0]), float(start[1]))
    f = surface.value(x, y)
    points, values = [(x, y)], [f]
    reason = "max_iter"
    n_iter = 0
    if surface.values_range == 0.0:
        return DescentPath(np.array(points), np.array(values), 0, "flat", mode)
    for n_iter in range(1, max_iter + 1):  # noqa: B007 (the count is returned after the loop)
        dx, dy = _projected_direction(surface, x, y)
        if abs(dx) <= grad_floor:
            dx = 0.0
        if abs(dy) <= grad_floor:
            dy = 0.0
        if dx == 0.0 and dy == 0.0:
            reason = "flat"
            break
        nx, ny, fn = step(surface, x, y, f, dx, dy, search)
        decrease = f - fn
        if decrease <= 0.0:
            reason = "no_decrease"
            break
        x, y, f = nx, ny, fn
        points.append((x, y))
        values.append(f)
        if decrease < threshold:
            reason = "tolerance"
            break
    return DescentPath(np.array(points, dtype=np.float64), np.array(values, dtype=np.float64), n_iter, reason, mode)


# ---------------------------------------------------------------------------------------------
# Step 2.i-ii: frames and the least-squares fit
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Frame:
    """An orthonormal working frame ``(u, v)`` of the plane in which the curve is ``v = p(u)``.

    ``u = (P - origin) . u_axis`` and ``v = (P - origin) . v_axis`` with ``v_axis`` the ``u_axis``
    turned by +90 degrees (``(-u_y, u_x)``). Distances are the same in every frame.

    - ``"xy"``: the paper's frame, ``u = x``, ``v = y`` (origin (0, 0), ``u_axis = (1, 0)``).
    - ``"axis"``: origin at the start cell, ``u`` along start -> destination, ``v``
      perpendicular; used where ``y`` is not a function of ``x`` (deviation from the paper, whose
      ``y = p(x)`` cannot describe a path that runs along one column).

    "Above" the curve always means ``v - p(u) > 0`` in the frame (in the xy frame: larger y,
    i.e. *lower* on a picture with row 0 at the top).
    """

    kind: Literal["xy", "axis"] = "xy"
    origin: Point = (0.0, 0.0)
    u_axis: Point = (1.0, 0.0)

    @classmethod
    def xy(cls) -> Frame:
        return cls("xy", (0.0, 0.0), (1.0, 0.0))

    @classmethod
    def axis(cls, start: Sequence[float], destination: Sequence[float]) -> Frame:
        sx, sy = float(start[0]), float(start[1])
        ex, ey = float(destination[0]) - sx, float(destination[1]) - sy
        norm = float(np.hypot(ex, ey))
        if norm == 0.0:
            raise ValueError("the axis frame needs distinct start and destination")
        return cls("axis", (sx, sy), (ex / norm, ey / norm))

    @property
    def v_axis(self) -> Point:
        return (-self.u_axis[1], self.u_axis[0])

    def to_frame(self, x: ArrayLike, y: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Map coordinates ``(x, y)`` -> frame coordinates ``(u, v)`` (arrays broadcast)."""
        dx = np.asarray(x, dtype=np.float64) - self.origin[0]
        dy = np.asarray(y, dtype=np.float64) - self.origin[1]
        (ux, uy), (vx, vy) = self.u_axis, self.v_axis
        return dx * ux + dy * uy, dx * vx + dy * vy

    def to_map(self, u: ArrayLike, v: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Frame coordinates ``(u, v)`` -> map coordinates ``(x, y)``."""
        u = np.asarray(u, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        (ux, uy), (vx, vy) = self.u_axis, self.v_axis
        return self.origin[0] + u * ux + v * vx, self.origin[1] + u * uy + v * vy

    def u_extent(self, width: int, height: int) -> tuple[float, float]:
        """Range of ``u`` over the rectangle of cell centres ``[0, W-1] x [0, H-1]``."""
        u, _ = self.to_frame([0, width - 1, 0, width - 1], [0, 0, height - 1, height - 1])
        return float(u.min()), float(u.max())


def choose_frame(
    points: NDArray[np.float64],
    start: Sequence[float],
    destination: Sequence[float],
    frame: FrameKind = "auto",
    *,
    min_spread: float = 1.0,
    max_slope: float = 5.0,
) -> Frame:
    """The working frame of the fit.

    ``"auto"`` picks ``"xy"`` (the paper's ``y = p(x)``) unless the fit points are degenerate
    in x: it picks ``"axis"`` when their x-spread ``ptp(x)`` is below ``min_spread`` cells, or
    when their y-spread exceeds ``max_slope * ptp(x)`` (a path steeper than ``max_slope`` on
    average is badly described as a function of x).
    """
    if frame == "xy":
        return Frame.xy()
    if frame == "axis":
        return Frame.axis(start, destination)
    if frame != "auto":
        raise ConfigError(f"frame must be 'xy', 'axis' or 'auto', got {frame!r}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    spread_x = float(np.ptp(pts[:, 0]))
    spread_y = float(np.ptp(pts[:, 1]))
    if spread_x < min_spread or spread_y > max_slope * spread_x:
        return Frame.axis(start, destination)
    return Frame.xy()


def _distinct_count(u: NDArray[np.float64], tol: float = DISTINCT_TOL) -> int:
    """Number of groups of sorted ``u`` values, a group spanning at most ``tol``."""
    count, group_start = 0, -np.inf
    for value in np.sort(u):
        if value - group_start > tol:
            count, group_start = count + 1, value
    return count


def fit_polynomial(u: ArrayLike, v: ArrayLike, degree: int) -> NDArray[np.float64]:
    """Least-squares ``v = a_0 + a_1 u + ... + a_k u^k`` (paper eqs. for ``R^2`` and the Vandermonde system).

    Returns the coefficients in increasing order, length ``k + 1`` with ``k`` the *effective*
    degree: ``min(degree, number of distinct u values - 1)`` (values within ``DISTINCT_TOL`` = half a
    cell of each other count once), lowered further if the (scaled)
    Vandermonde matrix is numerically rank-deficient. The system is solved with
    ``numpy.linalg.lstsq`` on ``u`` mapped to ``[-1, 1]`` (better conditioned than the paper's
    normal equations, same minimiser), then converted back to coefficients of ``u``.
    """
    u = np.asarray(u, dtype=np.float64).ravel()
    v = np.asarray(v, dtype=np.float64).ravel()
    if u.size == 0 or u.size != v.size:
        raise ValueError(f"need matching non-empty u and v, got {u.size} and {v.size} values")
    if degree < 0:
        raise ValueError(f"degree must be non-negative, got {degree}")
    k = max(min(int(degree), _distinct_count(u) - 1), 0)
    lo, hi = float(u.min()), float(u.max())
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    if half <= 1e-9:
        return np.array([float(v.mean())])
    t = (u - mid) / half
    while True:
        A = np.vander(t, k + 1, increasing=True)
        coef, _, rank, _ = np.linalg.lstsq(A, v, rcond=None)
        if rank == k + 1 or k == 0:
            break
        k -= 1
    raw = Polynomial(coef, domain=[lo, hi], window=[-1.0, 1.0]).convert().coef
    out = np.zeros(k + 1)
    out[: raw.size] = raw[: k + 1]
    return out


@dataclass(frozen=True, eq=False)
class GradientFunction:
    """The fitted "gradient function" ``f(x, y) = v - p(u)`` (paper Section 4.1.2, Algorithm 1 step 2.ii).

    Attributes:
        coefficients: ``a_0 .. a_k`` (increasing order) of ``p`` in the working frame.
        frame: the working frame (``v = p(u)``; the paper's ``y = p(x)`` in the ``"xy"`` frame).
        points: ``(n, 2)`` map coordinates of the points the fit went through.
        descent: the steepest-descent record (the fit points are its points, plus the destination
            when ``include_destination``).
        value_new: the preprocessed value map ``V_new`` (``(H, W)``).
    """

    coefficients: NDArray[np.float64]
    frame: Frame
    points: NDArray[np.float64]
    descent: DescentPath
    value_new: NDArray[np.float64] = field(repr=False)

    @property
    def degree(self) -> int:
        """Effective polynomial degree k."""
        return int(self.coefficients.size - 1)

    def __call__(self, u: ArrayLike) -> NDArray[np.float64]:
        """``p(u)``."""
        return np.asarray(npoly.polyval(np.asarray(u, dtype=np.float64), self.coefficients))

    def offset(self, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
        """``f(x, y) = v - p(u)`` of map points: > 0 above the curve, < 0 below (in the frame)."""
        return curve_offset(self.coefficients, self.frame, x, y)

    def curve_points(self, width: int, height: int, offset: float = 0.0, n: int = 200) -> NDArray[np.float64]:
        """``(n, 2)`` map points of the curve ``v = p(u) + offset`` over the map's u extent."""
        return sample_curve(self.coefficients, self.frame, self.frame.u_extent(width, height), offset, n)


def curve_offset(coefficients: ArrayLike, frame: Frame, x: ArrayLike, y: ArrayLike) -> NDArray[np.float64]:
    """``v - p(u)`` of map points ``(x, y)`` for the curve ``v = p(u)`` in ``frame``."""
    u, v = frame.to_frame(x, y)
    return v - npoly.polyval(u, np.asarray(coefficients, dtype=np.float64))


def sample_curve(
    coefficients: ArrayLike, frame: Frame, u_range: tuple[float, float], offset: float = 0.0, n: int = 200
) -> NDArray[np.float64]:
    """``(n, 2)`` map coordinates of ``v = p(u) + offset`` for ``n`` values of u in ``u_range``."""
    u = np.linspace(u_range[0], u_range[1], n)
    x, y = frame.to_map(u, npoly.polyval(u, np.asarray(coefficients, dtype=np.float64)) + offset)
    return np.column_stack([x, y])


def densify(points: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """The polyline through ``points`` sampled every ``step`` cells (vertices kept); ``step <= 0``: as is."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    if step <= 0 or len(pts) < 2:
        return pts
    out = [pts[:1]]
    for a, b in zip(pts[:-1], pts[1:]):
        n = max(int(np.ceil(np.hypot(*(b - a)) / step)), 1)
        t = np.arange(1, n + 1, dtype=np.float64)[:, None] / n
        out.append(a + t * (b - a))
    return np.vstack(out)


def fit_points(
    descent: DescentPath, destination: Sequence[float], include_destination: bool, sample_step: float = 1.0
) -> NDArray[np.float64]:
    """The points of the least-squares fit (Algorithm 1 step 1.iii -> 2.i).

    - The descent polyline is sampled every ``sample_step`` cells (:func:`densify`). Deviation
      from a literal reading, which fits the iterates only (``sample_step = 0``): an exact line
      search crosses the map in a few long steps, so there are often no more iterates than
      coefficients and the "least-squares" fit would interpolate a zigzag. The sampled points all
      lie on the path the descent followed, and weigh each part of it by its length.
    - The destination is appended when ``include_destination`` (the default; our choice, the
      paper fits the descent points only). For a well-trained critic the descent ends at the
      destination anyway (the value is highest there), so the extra point changes little; where
      the descent stalls early (a flat or noisy critic, a constant map) it pulls the curve onto
      the start -> destination corridor that the baffles must cut, and it guarantees two distinct
      points, hence at least a line. It is one point, not a sampled segment: the descent did not
      travel there.
    """
    pts = densify(descent.points, sample_step)
    if include_destination:
        dest = np.asarray(destination, dtype=np.float64).reshape(1, 2)
        if np.hypot(*(pts[-1] - dest[0])) > 1e-9:
            pts = np.vstack([pts, dest])
    return pts


def gradient_function(
    value_map: ArrayLike,
    start: Sequence[float],
    destination: Sequence[float],
    config: CDGConfig | None = None,
) -> GradientFunction:
    """Algorithm 1 steps 1 and 2.i-ii: preprocess, descend, fit.

    Args:
        value_map: ``V`` of shape ``(H, W)``, ``V[y, x]`` (obstacle cells included).
        start: the start cell ``(x, y)``: the descent's first point.
        destination: the destination cell ``(x, y)`` (for the axis frame and the optional anchor).
        config: :class:`CDGConfig`; defaults if ``None``.
    """
    cfg = config or CDGConfig()
    v_new = preprocess(value_map)
    surface = ValueSurface(v_new, cfg.interpolation)
    descent = steepest_descent(
        surface,
        start,
        mode=cfg.mode,
        tol=cfg.tol,
        max_iter=cfg.max_iter,
        line_xtol=cfg.line_xtol,
        line_samples=cfg.line_samples,
        line_brackets=cfg.line_brackets,
    )
    pts = fit_points(descent, destination, cfg.include_destination, cfg.sample_step)
    frame = choose_frame(
        pts, start, destination, cfg.frame, min_spread=cfg.auto_min_spread, max_slope=cfg.auto_max_slope
    )
    u, v = frame.to_frame(pts[:, 0], pts[:, 1])
    coefficients = fit_polynomial(u, v, cfg.degree)
    return GradientFunction(coefficients, frame, pts, descent, v_new)
