"""Drawings of grid maps: matplotlib figures (as in the paper's figures) and terminal text.

Both renderers show the same things:

- the map's obstacles (dark cells / ``#``);
- the start (blue square / ``S``) and the destination (red square / ``G``);
- optionally a *trajectory*: a sequence of ``(x, y)`` cells, e.g. an agent's rollout
  (a line through the cell centres / ``*``);
- optionally *added obstacles*: the adversarial "baffles" of the paper, given as a sequence of
  ``(x, y)`` cells or a boolean ``(height, width)`` mask (orange cells / ``+``).

Coordinates follow :mod:`gradband.world.maps`: cell ``(x, y)`` is column ``x``, row ``y``; rows grow
downwards. In the figures the origin is the top-left corner, like in a text map, x grows to the
right, y downwards, and cell centres sit at integer coordinates (cell ``(x, y)`` covers
``[x - 0.5, x + 0.5] x [y - 0.5, y + 0.5]``).

Figures are built without :mod:`matplotlib.pyplot` (no global state, no GUI backend): use
:func:`map_figure` and :func:`save_png`, or draw on an axis of your own with :func:`plot_map`.
"""

from __future__ import annotations

import io
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch, Rectangle
from matplotlib.ticker import MaxNLocator, MultipleLocator
from numpy.typing import NDArray

from gradband.atomic import atomic_write_bytes
from gradband.errors import MapError
from gradband.world.maps import GOAL, OBSTACLE, START, Cell, GridMap

#: Colours of the figure elements (any matplotlib colour specification).
FREE_COLOR = "#ffffff"
OBSTACLE_COLOR = "#2b2b2b"
ADDED_COLOR = "#ff8c00"
START_COLOR = "#1f4fd8"
GOAL_COLOR = "#d62728"
TRAJECTORY_COLOR = "#2ca02c"
GRID_COLOR = "#b0b0b0"

#: Legend label of the ring :func:`plot_map` draws where a trajectory never leaves its first cell.
DID_NOT_MOVE_LABEL = "did not move"

#: Characters of :func:`ascii_render` not already defined by the text map format.
TRAJECTORY_CHAR = "*"
ADDED_CHAR = "+"
FREE_CHAR = "."

#: Maps whose longer side is at most this many cells get cell grid lines by default.
AUTO_GRID_MAX_SIDE = 40

#: Anything :func:`plot_map` and :func:`ascii_render` accept as a list of cells.
Cells = Sequence[Cell] | Iterable[Sequence[int]] | NDArray[np.integer]


# ---------------------------------------------------------------------------------------------
# Input normalisation (shared by both renderers)
# ---------------------------------------------------------------------------------------------
def _as_cells(gm: GridMap, cells: Cells | None, what: str) -> NDArray[np.int64]:
    """``cells`` as an int array ``(n, 2)`` of ``(x, y)`` rows, each checked to lie on the map."""
    if cells is None:
        return np.zeros((0, 2), dtype=np.int64)
    try:
        arr = np.asarray(list(cells) if not isinstance(cells, np.ndarray) else cells)
    except (TypeError, ValueError):
        raise MapError(f"{what} must be a sequence of (x, y) cells") from None
    if arr.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise MapError(f"{what} must be a sequence of (x, y) cells, got shape {arr.shape}")
    if arr.dtype == np.bool_ or not (
        np.issubdtype(arr.dtype, np.integer) or (np.issubdtype(arr.dtype, np.floating) and np.all(np.mod(arr, 1) == 0))
    ):
        raise MapError(f"{what} cells must be integer (x, y) pairs, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    outside = (arr[:, 0] < 0) | (arr[:, 0] >= gm.width) | (arr[:, 1] < 0) | (arr[:, 1] >= gm.height)
    if outside.any():
        x, y = (int(c) for c in arr[int(np.argmax(outside))])
        raise MapError(f"{what} cell {(x, y)} outside the {gm.width} x {gm.height} map")
    return arr


def _added_mask(gm: GridMap, added: Cells | NDArray[np.bool_] | None) -> NDArray[np.bool_]:
    """Boolean ``(height, width)`` mask of the added obstacles (all False when ``added`` is None).

    A boolean NumPy array is a mask and must have the map's shape; anything else is a list of
    cells. Added obstacles may not cover the start or the destination (like
    :meth:`GridMap.with_obstacles`).
    """
    if isinstance(added, np.ndarray) and added.dtype == np.bool_:
        if added.shape != gm.shape:
            raise MapError(f"added-obstacle mask has shape {added.shape}, expected the map's {gm.shape}")
        mask = np.array(added, dtype=np.bool_, copy=True)
    else:
        mask = np.zeros(gm.shape, dtype=np.bool_)
        cells = _as_cells(gm, added, "added obstacle")
        mask[cells[:, 1], cells[:, 0]] = True
    for label, (x, y) in (("start", gm.start), ("destination", gm.goal)):
        if mask[y, x]:
            raise MapError(f"an added obstacle covers the {label} {(x, y)}")
    return mask


# ---------------------------------------------------------------------------------------------
# Terminal rendering
# ---------------------------------------------------------------------------------------------
def ascii_render(
    gm: GridMap,
    trajectory: Cells | None = None,
    added: Cells | NDArray[np.bool_] | None = None,
) -> str:
    """The map as text, one line per row, each line ending with a newline.

    Legend:

    ==========  ===============================================================
    ``#``       obstacle of the map
    ``.``       free cell
    ``S``       start
    ``G``       destination
    ``*``       cell visited by ``trajectory`` (a sequence of ``(x, y)`` cells)
    ``+``       added obstacle (``added``: ``(x, y)`` cells or a boolean mask)
    ==========  ===============================================================

    Where symbols compete the precedence is ``S``/``G`` > ``+``/``#`` > ``*`` > ``.``: an added
    obstacle drawn on a trajectory cell shows where a baffle cuts the path; an added cell that is
    already an obstacle of the map stays ``#`` (it is not new). Without a trajectory and added
    obstacles the result equals :meth:`GridMap.to_text`, so it parses back with
    :func:`gradband.world.maps.parse_rows`.

    Raises:
        MapError: a cell outside the map, a mask of the wrong shape, or an added obstacle on the
            start or the destination.
    """
    path = _as_cells(gm, trajectory, "trajectory")
    mask = _added_mask(gm, added)
    chars = np.full(gm.shape, FREE_CHAR, dtype="<U1")
    chars[path[:, 1], path[:, 0]] = TRAJECTORY_CHAR
    chars[mask] = ADDED_CHAR
    chars[gm.obstacles] = OBSTACLE
    chars[gm.start[1], gm.start[0]] = START
    chars[gm.goal[1], gm.goal[0]] = GOAL
    return "".join("".join(row) + "\n" for row in chars)


# ---------------------------------------------------------------------------------------------
# Matplotlib rendering
# ---------------------------------------------------------------------------------------------
def cell_image(gm: GridMap, added: Cells | NDArray[np.bool_] | None = None) -> NDArray[np.float64]:
    """RGB image ``(height, width, 3)`` (floats in [0, 1]) of free, obstacle and added cells.

    Added cells that are already obstacles of the map keep the obstacle colour.
    """
    mask = _added_mask(gm, added) & ~gm.obstacles
    img = np.empty(gm.shape + (3,), dtype=np.float64)
    img[...] = to_rgb(FREE_COLOR)
    img[gm.obstacles] = to_rgb(OBSTACLE_COLOR)
    img[mask] = to_rgb(ADDED_COLOR)
    return img


def plot_map(
    ax: Axes,
    gm: GridMap,
    trajectory: Cells | None = None,
    added: Cells | NDArray[np.bool_] | None = None,
    *,
    title: str | None = None,
    show_grid: bool | None = None,
    legend: bool = False,
) -> Axes:
    """Draw ``gm`` on ``ax`` in the style of the paper's figures; returns ``ax``.

    Args:
        ax: the matplotlib axis to draw on (its limits, aspect and ticks are set).
        gm: the map.
        trajectory: cells ``(x, y)`` visited in order, drawn as a line through the cell centres
            (a single cell is drawn as a dot).
        added: added obstacles (the adversarial baffles), ``(x, y)`` cells or a boolean mask of
            shape ``(height, width)``; drawn in :data:`ADDED_COLOR`.
        title: axis title.
        show_grid: draw cell boundaries; ``None`` (default) draws them when the map's longer side
            is at most :data:`AUTO_GRID_MAX_SIDE` cells.
        legend: add a legend naming the elements drawn.

    Artists created: one image (the cells, ``ax.images[0]``, labelled ``"cells"``), two square
    patches labelled ``"start"`` and ``"destination"``, and a line labelled ``"trajectory"`` when
    a trajectory is given. A trajectory that never leaves its first cell (an agent that did not
    move: a zero-length line would be invisible) also gets a ring around that cell, a line
    labelled :data:`DID_NOT_MOVE_LABEL`, and the note "did not move (n steps)" beside it.

    Raises:
        MapError: see :func:`ascii_render`.
    """
    path = _as_cells(gm, trajectory, "trajectory")
    mask = _added_mask(gm, added)
    img = cell_image(gm, mask)
    h, w = gm.shape
    ax.imshow(
        img,
        origin="upper",
        extent=(-0.5, w - 0.5, h - 0.5, -0.5),
        interpolation="nearest",
        label="cells",
        zorder=0,
    )
    inset = 0.1
    for label, (x, y), color in (
        ("start", gm.start, START_COLOR),
        ("destination", gm.goal, GOAL_COLOR),
    ):
        ax.add_patch(
            Rectangle(
                (x - 0.5 + inset, y - 0.5 + inset),
                1 - 2 * inset,
                1 - 2 * inset,
                facecolor=color,
                edgecolor="none",
                label=label,
                zorder=2,
            )
        )
    stationary = _stationary(path)
    if len(path):
        ax.plot(
            path[:, 0],
            path[:, 1],
            color=TRAJECTORY_COLOR,
            linewidth=2.0 if max(h, w) <= 50 else 1.0,
            marker="o" if stationary else None,
            solid_capstyle="round",
            label="trajectory",
            zorder=3,
        )
    if stationary:
        x0, y0 = (int(c) for c in path[0])
        ax.plot([x0], [y0], **_RING, label=DID_NOT_MOVE_LABEL, zorder=4)
        steps = len(path) - 1
        ax.annotate(
            f"did not move ({steps} step{'' if steps == 1 else 's'})",
            (x0, y0),
            xytext=(14, 0) if x0 < w / 2 else (-14, 0),
            textcoords="offset points",
            ha="left" if x0 < w / 2 else "right",
            va="center",
            fontsize="small",
            color=TRAJECTORY_COLOR,
            fontweight="bold",
            bbox={"boxstyle": "round,pad=0.2", "facecolor": "white", "edgecolor": TRAJECTORY_COLOR, "alpha": 0.9},
            zorder=5,
        )
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)  # y grows downwards
    ax.set_aspect("equal")
    ax.xaxis.set_major_locator(MaxNLocator(nbins="auto", integer=True))
    ax.yaxis.set_major_locator(MaxNLocator(nbins="auto", integer=True))
    ax.xaxis.tick_top()
    ax.set_xlabel("x")
    ax.xaxis.set_label_position("top")
    ax.set_ylabel("y")
    if show_grid is None:
        show_grid = max(h, w) <= AUTO_GRID_MAX_SIDE
    if show_grid:
        ax.xaxis.set_minor_locator(MultipleLocator(1.0, offset=0.5))
        ax.yaxis.set_minor_locator(MultipleLocator(1.0, offset=0.5))
        ax.grid(which="minor", color=GRID_COLOR, linewidth=0.5)
        ax.tick_params(which="minor", length=0)
    ax.grid(which="major", visible=False)
    if title is not None:
        ax.set_title(title)
    if legend:
        ax.legend(
            handles=map_legend_handles(gm, path, mask), loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small"
        )
    return ax


#: How :func:`plot_map` rings the cell of a trajectory that never leaves it.
_RING = {
    "marker": "o",
    "markersize": 16,
    "markerfacecolor": "none",
    "markeredgecolor": TRAJECTORY_COLOR,
    "markeredgewidth": 2.5,
    "linestyle": "none",
}


def _stationary(path: NDArray[np.int64]) -> bool:
    """Whether a (checked) trajectory has cells and never leaves its first one."""
    return bool(len(path)) and bool(np.all(path == path[0]))


def map_legend_handles(
    gm: GridMap,
    trajectory: Cells | None = None,
    added: Cells | NDArray[np.bool_] | None = None,
) -> list[Artist]:
    """Legend handles of what :func:`plot_map` draws for these arguments: obstacle, start,
    destination, and where present the added obstacles, the trajectory and the
    :data:`DID_NOT_MOVE_LABEL` ring. For figures that add their own entries (the gradient band)."""
    path = _as_cells(gm, trajectory, "trajectory")
    mask = _added_mask(gm, added)
    handles: list[Artist] = [
        Patch(facecolor=OBSTACLE_COLOR, label="obstacle"),
        Patch(facecolor=START_COLOR, label="start"),
        Patch(facecolor=GOAL_COLOR, label="destination"),
    ]
    if (mask & ~gm.obstacles).any():
        handles.append(Patch(facecolor=ADDED_COLOR, label="added obstacle (baffle)"))
    if len(path):
        handles.append(Line2D([], [], color=TRAJECTORY_COLOR, linewidth=2.0, label="trajectory"))
    if _stationary(path):
        handles.append(Line2D([], [], **{**_RING, "markersize": 10}, label=DID_NOT_MOVE_LABEL))
    return handles


def map_figure(
    gm: GridMap,
    trajectory: Cells | None = None,
    added: Cells | NDArray[np.bool_] | None = None,
    *,
    title: str | None = None,
    show_grid: bool | None = None,
    legend: bool = False,
    max_inches: float = 8.0,
    dpi: float = 100.0,
) -> Figure:
    """A new :class:`~matplotlib.figure.Figure` (Agg canvas, no pyplot) holding :func:`plot_map`.

    The figure's longer side is about ``max_inches`` (less for small maps: 0.4 inch a cell, at
    least 3 inches); the other arguments go to :func:`plot_map`.
    """
    h, w = gm.shape
    side = min(max_inches, max(3.0, 0.4 * max(h, w)))
    scale = side / max(h, w)
    extra_w = 2.0 if legend else 0.0
    fig = Figure(figsize=(w * scale + 1.0 + extra_w, h * scale + 1.2), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    plot_map(ax, gm, trajectory, added, title=title, show_grid=show_grid, legend=legend)
    return fig


def save_png(fig: Figure, path: str | os.PathLike[str], *, dpi: float | None = None) -> Path:
    """Write ``fig`` as a PNG file, atomically (temporary file, then rename); returns the path.

    The data is PNG whatever the suffix of ``path``. Missing parent directories are created.
    Raises OSError if the path cannot be written; no partial file is left behind.
    """
    path = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi if dpi is not None else "figure", bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())


# ---------------------------------------------------------------------------------------------
# Environment frames (NumPy only: no figure, fast enough for every step of a video)
# ---------------------------------------------------------------------------------------------
#: Colour of the robot in :func:`rgb_frame` and its character in :func:`ascii_frame`.
ROBOT_COLOR = "#ffbf00"
ROBOT_CHAR = "@"
#: Colour of a cell the robot has visited in :func:`rgb_frame` (a light tint of the trajectory colour).
VISITED_COLOR = "#bfe5bf"


def _rgb8(color: str) -> NDArray[np.uint8]:
    return np.round(np.asarray(to_rgb(color)) * 255).astype(np.uint8)


def rgb_frame(
    gm: GridMap,
    position: Cell | None = None,
    trajectory: Cells | None = None,
    cell_px: int = 16,
) -> NDArray[np.uint8]:
    """The map as an RGB image ``(height * cell_px, width * cell_px, 3)``, dtype uint8.

    Each cell is a ``cell_px`` x ``cell_px`` block: free cells white, obstacles dark, cells of
    ``trajectory`` light green, the start blue, the destination red (the colours of
    :func:`plot_map`); the robot at ``position`` is a filled square of :data:`ROBOT_COLOR` in the
    middle of its cell (half the cell's side, at least one pixel), drawn over every other layer.
    Row ``y`` of the map is pixel rows ``y * cell_px .. (y + 1) * cell_px - 1`` (the origin is the
    top-left corner, as in the text map).

    Raises:
        MapError: a cell outside the map, or ``cell_px`` below 1.
    """
    if int(cell_px) < 1:
        raise MapError(f"cell_px must be at least 1, got {cell_px}")
    px = int(cell_px)
    path = _as_cells(gm, trajectory, "trajectory")
    cells = np.empty(gm.shape + (3,), dtype=np.uint8)
    cells[...] = _rgb8(FREE_COLOR)
    cells[path[:, 1], path[:, 0]] = _rgb8(VISITED_COLOR)
    cells[gm.obstacles] = _rgb8(OBSTACLE_COLOR)
    cells[gm.start[1], gm.start[0]] = _rgb8(START_COLOR)
    cells[gm.goal[1], gm.goal[0]] = _rgb8(GOAL_COLOR)
    frame = np.repeat(np.repeat(cells, px, axis=0), px, axis=1)
    if position is not None:
        (x, y) = (int(c) for c in _as_cells(gm, [position], "position")[0])
        side = max(1, px // 2)
        lo = (px - side) // 2
        frame[y * px + lo : y * px + lo + side, x * px + lo : x * px + lo + side] = _rgb8(ROBOT_COLOR)
    return frame


def ascii_frame(gm: GridMap, position: Cell | None = None, trajectory: Cells | None = None) -> str:
    """:func:`ascii_render` of the map and ``trajectory`` with the robot at ``position`` as ``@``.

    On the start and on the destination the robot is not drawn (``S`` / ``G`` stay), so the
    frame at a reset, robot on the start, equals :meth:`GridMap.to_text`.

    Raises:
        MapError: a cell outside the map.
    """
    text = ascii_render(gm, trajectory=trajectory)
    if position is None:
        return text
    (x, y) = (int(c) for c in _as_cells(gm, [position], "position")[0])
    if (x, y) in (gm.start, gm.goal):
        return text
    lines = text.split("\n")
    lines[y] = lines[y][:x] + ROBOT_CHAR + lines[y][x + 1 :]
    return "\n".join(lines)
