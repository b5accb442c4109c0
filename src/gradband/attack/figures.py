"""Figures of the CDG generation module (as in the paper's Figures "white-box analysis" and "gradient band").

Every function draws on an axis it is given and returns it; nothing here touches
:mod:`matplotlib.pyplot` or any global state. :func:`cdg_figure` builds a
:class:`matplotlib.figure.Figure` object directly.

Coordinates follow :mod:`gradband.world.maps` and :mod:`gradband.world.render`: cell ``(x, y)`` is centred at
``(x, y)``, x grows to the right, y downwards (row 0 at the top), so the contour plot and the map
plot show the map the same way up.
"""

from __future__ import annotations

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from numpy.typing import ArrayLike, NDArray

from gradband.attack.cdg import CDGResult
from gradband.attack.gradient_band import GradientBand
from gradband.attack.gradient_function import GradientFunction
from gradband.attack.obstacle_set import AdversarialExample
from gradband.world.maps import GridMap
from gradband.world.render import plot_map

PATH_COLOR = "#d62728"
CURVE_COLOR = "#ff7f0e"
BOUND_COLOR = "#1f77b4"


def _inside(points: NDArray[np.float64], height: int, width: int) -> NDArray[np.float64]:
    """Curve points with those outside the map's drawing area replaced by NaN (line breaks)."""
    pts = np.array(points, dtype=np.float64)
    out = (pts[:, 0] < -0.5) | (pts[:, 0] > width - 0.5) | (pts[:, 1] < -0.5) | (pts[:, 1] > height - 0.5)
    pts[out] = np.nan
    return pts


def _map_axes(ax: Axes, height: int, width: int) -> None:
    ax.set_xlim(-0.5, width - 0.5)
    ax.set_ylim(height - 0.5, -0.5)  # y grows downwards, as in the map figures
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def plot_value_contour(
    ax: Axes,
    value_map: ArrayLike,
    gradient: GradientFunction | None = None,
    *,
    levels: int = 20,
    cmap: str = "viridis",
    path_label: str = "steepest ascent of V",
) -> Axes:
    """Contour plot of the value map ``V`` with the descent path and the fitted curve (paper's white-box figure).

    ``path_label`` names the recorded path (CDG-path's record is the clean greedy path, ours).
    """
    v = np.asarray(value_map, dtype=np.float64)
    h, w = v.shape
    if np.ptp(v) > 0 and h > 1 and w > 1:
        ax.contourf(np.arange(w), np.arange(h), v, levels=levels, cmap=cmap)
    else:  # contouring a constant (or 1-row) map has no levels; show it as an image
        ax.imshow(v, cmap=cmap, origin="upper", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    if gradient is not None:
        pts = gradient.descent.points
        ax.plot(pts[:, 0], pts[:, 1], color=PATH_COLOR, marker="o", markersize=3, label=path_label)
        curve = _inside(gradient.curve_points(w, h), h, w)
        ax.plot(curve[:, 0], curve[:, 1], color=CURVE_COLOR, linestyle="--", label="gradient function")
    _map_axes(ax, h, w)
    return ax


def plot_value_surface(ax: Axes, value_map: ArrayLike, *, cmap: str = "viridis") -> Axes:
    """3-D surface of the value map; ``ax`` must be a 3-D axis (``projection="3d"``)."""
    if getattr(ax, "name", "") != "3d":
        raise ValueError("plot_value_surface needs a 3-D axis (add_subplot(projection='3d'))")
    v = np.asarray(value_map, dtype=np.float64)
    h, w = v.shape
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    ax.plot_surface(xs, ys, v, cmap=cmap, linewidth=0, antialiased=False)  # type: ignore[attr-defined]
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_zlabel("V")  # type: ignore[attr-defined]
    return ax


def plot_band(ax: Axes, gm: GridMap, band: GradientBand, example: AdversarialExample | None = None) -> Axes:
    """The map with the gradient function, the band's bounds and (optionally) one example's baffle."""
    plot_map(ax, gm, added=list(example.cells) if example is not None else None)
    h, w = gm.shape
    for which, color, style in (("curve", CURVE_COLOR, "--"), ("upper", BOUND_COLOR, "-"), ("lower", BOUND_COLOR, "-")):
        pts = _inside(band.bound_points(which), h, w)  # type: ignore[arg-type]
        ax.plot(pts[:, 0], pts[:, 1], color=color, linestyle=style, linewidth=1.2, label=which)
    for point in (band.upper_point, band.lower_point):
        if point is not None:
            ax.plot([point[0]], [point[1]], marker="x", color=BOUND_COLOR, markersize=6)
    _map_axes(ax, h, w)
    return ax


def cdg_figure(
    gm: GridMap, value_map: ArrayLike, result: CDGResult, example: AdversarialExample | None = None
) -> Figure:
    """A three-panel :class:`~matplotlib.figure.Figure`: contour + path, 3-D surface, band + baffle."""
    fig = Figure(figsize=(15, 5))
    plot_value_contour(fig.add_subplot(1, 3, 1), value_map, result.gradient)
    plot_value_surface(fig.add_subplot(1, 3, 2, projection="3d"), value_map)
    if example is None and result.valid:
        example = result.valid[len(result.valid) // 2]
    plot_band(fig.add_subplot(1, 3, 3), gm, result.band, example)
    return fig
