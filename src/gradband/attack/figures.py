"""Figures of the CDG generation module (as in the paper's Figures "white-box analysis" and "gradient band").

Every function draws on an axis it is given and returns it; nothing here touches
:mod:`matplotlib.pyplot` or any global state. :func:`cdg_figure` builds a
:class:`matplotlib.figure.Figure` object directly.

Every figure explains itself (beyond the paper, whose figures are described only in its text): the
contour and the surface carry a colour bar of ``V``, the contour shows the map's obstacles, start
and destination, and the contour and the band carry a legend naming every element (the band's
``x`` markers are the points its bounds pass through). The band figure can also show the clean
agent's path and the attacked agent's path on the example; an attacked agent that never leaves
the start is ringed (:func:`gradband.world.render.plot_map`).

Coordinates follow :mod:`gradband.world.maps` and :mod:`gradband.world.render`: cell ``(x, y)`` is centred at
``(x, y)``, x grows to the right, y downwards (row 0 at the top), so the contour plot and the map
plot show the map the same way up.
"""

from __future__ import annotations

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.cm import ScalarMappable
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator
from numpy.typing import ArrayLike, NDArray

from gradband.attack.cdg import CDGResult
from gradband.attack.gradient_band import GradientBand
from gradband.attack.gradient_function import GradientFunction
from gradband.attack.obstacle_set import AdversarialExample
from gradband.world.maps import GridMap
from gradband.world.render import (
    GOAL_COLOR,
    OBSTACLE_COLOR,
    START_COLOR,
    Cells,
    map_legend_handles,
    plot_map,
)

PATH_COLOR = "#d62728"
CURVE_COLOR = "#ff7f0e"
BOUND_COLOR = "#1f77b4"
#: Colour of the clean agent's path in :func:`plot_band` (the attacked path has the map's trajectory colour).
CLEAN_PATH_COLOR = "#9467bd"
#: Legend label of the attacked agent's path in :func:`plot_band`.
ATTACKED_PATH_LABEL = "attacked agent's path"
#: Colour-bar label of the value map.
VALUE_LABEL = "V(x, y), critic's value"
#: Legend labels of :func:`plot_band`'s curves and of the points the bounds pass through, by source.
#: The map's y axis grows downwards (row 0 at the top, as every map figure draws it), so the
#: bound of the larger y, p + U, is drawn BELOW p + L: the labels say so.
BAND_LABELS = {
    "curve": "gradient function y = p(x)",
    "upper": "band bound p + U (larger y: drawn lower)",
    "lower": "band bound p + L (smaller y: drawn higher)",
}
BOUND_POINT_LABELS = {
    "obstacle": "nearest obstacle edge point (fixes a bound)",
    "corner": "map corner (fixes a bound, paper case 2)",
    "map": "farthest cell (fixes a bound, no corner)",
}
#: Line-search names of the descent (:class:`gradband.attack.config.CDGConfig` ``mode``) in the legend.
_MODE_NAMES = {"per_axis": "paper's per-axis line search", "joint": "joint line search"}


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
    ax.xaxis.set_major_locator(MaxNLocator(nbins="auto", integer=True))  # cells: integer ticks
    ax.yaxis.set_major_locator(MaxNLocator(nbins="auto", integer=True))
    ax.set_xlabel("x (cell)")
    ax.set_ylabel("y (cell)")


def _colorbar(ax: Axes, mappable: ScalarMappable, **kw: float) -> None:
    """A colour bar of ``V`` beside ``ax`` (on its figure)."""
    fig = ax.get_figure()
    if fig is None:  # pragma: no cover - an Axes always belongs to a figure
        raise ValueError("the axis belongs to no figure")
    fig.colorbar(mappable, ax=ax, label=VALUE_LABEL, **kw)


def _outside_legend(ax: Axes, handles: list[Artist]) -> None:
    """A legend to the right of the axis (it would hide cells inside)."""
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small", borderaxespad=0.0)


def plot_value_contour(
    ax: Axes,
    value_map: ArrayLike,
    gradient: GradientFunction | None = None,
    *,
    gm: GridMap | None = None,
    levels: int = 20,
    cmap: str = "viridis",
    colorbar: bool = True,
    legend: bool = True,
    path_label: str | None = None,
) -> Axes:
    """Contour plot of the value map ``V`` with the descent path and the fitted curve (paper's white-box figure).

    With ``gm`` the map's obstacles are drawn over the contour (the critic's value there is
    meaningless: the agent never stands on them) and its start and destination are marked.
    ``colorbar`` adds a colour bar of ``V`` (an axis labelled :data:`VALUE_LABEL` on the figure);
    ``legend`` a legend of what is drawn, outside the axis on the right. ``path_label`` names the
    recorded path when it is not CDG's steepest ascent (CDG-path's record is the clean greedy path, ours).
    """
    v = np.asarray(value_map, dtype=np.float64)
    h, w = v.shape
    mappable: ScalarMappable
    if np.ptp(v) > 0 and h > 1 and w > 1:
        mappable = ax.contourf(np.arange(w), np.arange(h), v, levels=levels, cmap=cmap)
    else:  # contouring a constant (or 1-row) map has no levels; show it as an image
        mappable = ax.imshow(v, cmap=cmap, origin="upper", extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    handles: list[Artist] = []
    if gm is not None:
        if gm.shape != (h, w):
            raise ValueError(f"value map of shape {(h, w)} does not match the {gm.width} x {gm.height} map")
        overlay = np.zeros((h, w, 4))
        overlay[gm.obstacles] = to_rgba(OBSTACLE_COLOR)
        ax.imshow(overlay, origin="upper", extent=(-0.5, w - 0.5, h - 0.5, -0.5), interpolation="nearest", zorder=1)
        handles.append(Patch(facecolor=OBSTACLE_COLOR, label="obstacle"))
        for label, (x, y), color in (("start", gm.start, START_COLOR), ("destination", gm.goal, GOAL_COLOR)):
            handles += ax.plot([x], [y], "s", color=color, markeredgecolor="white", markersize=9, label=label, zorder=4)
    if gradient is not None:
        pts = gradient.descent.points
        mode = _MODE_NAMES.get(gradient.descent.mode, gradient.descent.mode)
        # a descent that stays within half a cell of the start would hide under the start's square
        stuck = bool(np.ptp(pts, axis=0).max() < 0.5) if len(pts) else False
        ascent = path_label or f"steepest ascent of V ({mode}{': did not leave the start' if stuck else ''})"
        size, z = (7, 5) if stuck else (3, 3)
        handles += ax.plot(*pts.T, color=PATH_COLOR, marker="o", markersize=size, label=ascent, zorder=z)
        curve = _inside(gradient.curve_points(w, h), h, w)
        fit = f"gradient function (degree {gradient.degree} fit)"
        handles += ax.plot(*curve.T, color=CURVE_COLOR, linestyle="--", linewidth=1.8, label=fit, zorder=3)
    _map_axes(ax, h, w)
    if colorbar:
        _colorbar(ax, mappable, fraction=0.046, pad=0.04)
    if legend and handles:
        # below the axis: to the right sits the colour bar
        ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncols=2, fontsize="small")
    return ax


def plot_value_surface(ax: Axes, value_map: ArrayLike, *, cmap: str = "viridis", colorbar: bool = True) -> Axes:
    """3-D surface of the value map; ``ax`` must be a 3-D axis (``projection="3d"``).

    ``colorbar`` adds a colour bar of ``V`` (an axis labelled :data:`VALUE_LABEL` on the figure).
    """
    if getattr(ax, "name", "") != "3d":
        raise ValueError("plot_value_surface needs a 3-D axis (add_subplot(projection='3d'))")
    v = np.asarray(value_map, dtype=np.float64)
    h, w = v.shape
    xs, ys = np.meshgrid(np.arange(w), np.arange(h))
    # vmin / vmax: the faces are coloured by their mean height, whose range is narrower than V's;
    # the colour bar is to span V itself, like the contour's.
    surface = ax.plot_surface(  # type: ignore[attr-defined]
        xs, ys, v, cmap=cmap, linewidth=0, antialiased=False, vmin=float(v.min()), vmax=float(v.max())
    )
    ax.set_xlabel("x (cell)")
    ax.set_ylabel("y (cell)")
    ax.set_zlabel("V")  # type: ignore[attr-defined]
    if colorbar:
        _colorbar(ax, surface, shrink=0.65, pad=0.12)
    return ax


def plot_band(
    ax: Axes,
    gm: GridMap,
    band: GradientBand,
    example: AdversarialExample | None = None,
    *,
    trajectory: Cells | None = None,
    clean_trajectory: Cells | None = None,
    legend: bool = True,
) -> Axes:
    """The map with the gradient function, the band's bounds and (optionally) one example's baffle.

    ``trajectory``: the attacked agent's path on ``example`` (the map's trajectory line; ringed
    when it never leaves the start); ``clean_trajectory``: the clean agent's path on the clean
    map (dotted). The ``x`` markers are the points the bounds pass through (paper Section 4.1.2:
    the nearest obstacle edge point on each side, or a map corner in case 2). ``legend`` puts a
    legend naming each element to the right of the axis.
    """
    added = list(example.cells) if example is not None else None
    plot_map(ax, gm, trajectory=trajectory, added=added)
    h, w = gm.shape
    handles = map_legend_handles(gm, trajectory, added)
    for handle in handles:  # beside the clean agent's path, say whose the trajectory is
        if handle.get_label() == "trajectory":
            handle.set_label(ATTACKED_PATH_LABEL)
    if clean_trajectory is not None:
        clean = np.asarray(list(clean_trajectory), dtype=np.float64).reshape(-1, 2)
        handles += ax.plot(
            clean[:, 0],
            clean[:, 1],
            color=CLEAN_PATH_COLOR,
            linestyle=":",
            linewidth=2.0,
            label="clean agent's path",
            zorder=2.5,
        )
    lines: dict[str, Artist] = {}
    for which, color, style in (  # the curve last: where the band is thin the bounds would hide it
        ("upper", BOUND_COLOR, "-"),
        ("lower", BOUND_COLOR, "-."),
        ("curve", CURVE_COLOR, "--"),
    ):
        pts = _inside(band.bound_points(which), h, w)  # type: ignore[arg-type]
        (lines[which],) = ax.plot(*pts.T, color=color, linestyle=style, linewidth=1.4, label=BAND_LABELS[which])
    handles += [lines[which] for which in BAND_LABELS]  # the legend in the order curve, upper, lower
    seen: set[str] = set()
    for point, source in ((band.upper_point, band.upper_source), (band.lower_point, band.lower_source)):
        if point is None:
            continue
        label = BOUND_POINT_LABELS.get(source, f"point fixing a bound ({source})")
        (marker,) = ax.plot(
            [point[0]],
            [point[1]],
            linestyle="none",
            marker="x",
            color=BOUND_COLOR,
            markersize=9,
            markeredgewidth=2.5,
            label=label,
            clip_on=False,  # a corner sits on the drawing area's edge
            zorder=5,
        )
        if label not in seen:
            seen.add(label)
            handles.append(marker)
    _map_axes(ax, h, w)
    ax.set_ylabel("y (cell; grows downwards)")
    if legend:
        _outside_legend(ax, handles)
    return ax


def cdg_figure(
    gm: GridMap,
    value_map: ArrayLike,
    result: CDGResult,
    example: AdversarialExample | None = None,
    *,
    trajectory: Cells | None = None,
    clean_trajectory: Cells | None = None,
) -> Figure:
    """A three-panel :class:`~matplotlib.figure.Figure`: contour + path, 3-D surface, band + baffle
    (with the attacked and the clean agent's paths when given, see :func:`plot_band`)."""
    fig = Figure(figsize=(19, 6), layout="constrained")
    plot_value_contour(fig.add_subplot(1, 3, 1), value_map, result.gradient, gm=gm)
    plot_value_surface(fig.add_subplot(1, 3, 2, projection="3d"), value_map)
    if example is None and result.valid:
        example = result.valid[len(result.valid) // 2]
    plot_band(
        fig.add_subplot(1, 3, 3), gm, result.band, example, trajectory=trajectory, clean_trajectory=clean_trajectory
    )
    return fig
