"""Tests of gradband.world.render: matplotlib drawings (Agg, no pyplot) and the ASCII rendering."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from gradband.errors import MapError
from gradband.world.maps import GridMap, generate_random_map, parse_rows
from gradband.world.render import (
    ADDED_COLOR,
    DID_NOT_MOVE_LABEL,
    FREE_COLOR,
    OBSTACLE_COLOR,
    ascii_render,
    cell_image,
    map_figure,
    map_legend_handles,
    plot_map,
    save_png,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

#: The hand-made 3 x 3 map of the tests, its trajectory and an added obstacle.
ROWS = ["S.#", "...", "#.G"]
PATH = [(0, 0), (1, 0), (1, 1), (1, 2), (2, 2)]
ADDED = [(2, 1)]


@pytest.fixture
def small() -> GridMap:
    return parse_rows(ROWS)


def _new_ax() -> tuple[Figure, Axes]:
    fig = Figure()
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot()


# ---------------------------------------------------------------------------------------------
# ASCII
# ---------------------------------------------------------------------------------------------
def test_ascii_exact_with_trajectory_and_added(small: GridMap) -> None:
    assert ascii_render(small, PATH, ADDED) == "S*#\n.*+\n#*G\n"


def test_ascii_plain_equals_text_format(small: GridMap) -> None:
    assert ascii_render(small) == small.to_text() == "S.#\n...\n#.G\n"
    gm = generate_random_map(15, 0.3, seed=4)
    assert parse_rows(ascii_render(gm).splitlines()) == gm


def test_ascii_accepts_mask_and_arrays(small: GridMap) -> None:
    mask = np.zeros(small.shape, dtype=bool)
    mask[1, 2] = True
    assert ascii_render(small, np.array(PATH), mask) == "S*#\n.*+\n#*G\n"
    assert ascii_render(small, [], []) == small.to_text()


def test_ascii_precedence(small: GridMap) -> None:
    # an added cell on the trajectory shows '+'; an added cell on an existing obstacle stays '#';
    # a trajectory through an obstacle cell shows the obstacle; S and G always win.
    out = ascii_render(small, [(0, 0), (1, 1), (2, 0), (2, 2)], [(1, 1), (2, 0)])
    assert out == "S.#\n.+.\n#.G\n"


@pytest.mark.parametrize(
    ("trajectory", "added", "match"),
    [
        ([(3, 0)], None, "outside"),
        ([(0, -1)], None, "outside"),
        (None, [(0, 0)], "start"),
        (None, [(2, 2)], "destination"),
        (None, np.zeros((2, 3), dtype=bool), "shape"),
        ([(0.5, 1)], None, "integer"),
        ([(0, 1, 2)], None, "shape"),
    ],
)
def test_bad_overlays_raise_maperror(small: GridMap, trajectory: object, added: object, match: str) -> None:
    with pytest.raises(MapError, match=match):
        ascii_render(small, trajectory, added)  # type: ignore[arg-type]
    _, ax = _new_ax()
    with pytest.raises(MapError, match=match):
        plot_map(ax, small, trajectory, added)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# matplotlib
# ---------------------------------------------------------------------------------------------
def test_plot_map_draws_on_given_axis(small: GridMap) -> None:
    fig, ax = _new_ax()
    assert plot_map(ax, small, PATH, ADDED, title="attack") is ax
    assert len(ax.images) == 1
    labels = {p.get_label() for p in ax.patches}
    assert {"start", "destination"} <= labels
    (line,) = [ln for ln in ax.lines if ln.get_label() == "trajectory"]
    assert list(line.get_xdata()) == [x for x, _ in PATH]
    assert list(line.get_ydata()) == [y for _, y in PATH]
    assert ax.get_title() == "attack"
    # y grows downwards, cell centres on integers, equal aspect
    assert ax.get_xlim() == (-0.5, 2.5)
    assert ax.get_ylim() == (2.5, -0.5)
    assert ax.get_aspect() == 1.0
    fig.canvas.draw()


def test_start_and_goal_squares_sit_on_their_cells(small: GridMap) -> None:
    _, ax = _new_ax()
    plot_map(ax, small)
    squares = {p.get_label(): p for p in ax.patches if isinstance(p, Rectangle)}
    for label, (x, y) in (("start", small.start), ("destination", small.goal)):
        sq = squares[label]
        cx = sq.get_x() + sq.get_width() / 2
        cy = sq.get_y() + sq.get_height() / 2
        assert (cx, cy) == pytest.approx((x, y))
        assert sq.get_width() == pytest.approx(sq.get_height())
    assert squares["start"].get_facecolor() != squares["destination"].get_facecolor()
    assert not any(ln.get_label() == "trajectory" for ln in ax.lines)


def test_added_obstacle_colour_differs(small: GridMap) -> None:
    _, ax = _new_ax()
    plot_map(ax, small, added=ADDED)
    img = np.asarray(ax.images[0].get_array())
    assert img.shape == (3, 3, 3)
    added_px, obstacle_px, free_px = img[1, 2], img[0, 2], img[1, 1]
    assert np.allclose(added_px, to_rgb(ADDED_COLOR))
    assert np.allclose(obstacle_px, to_rgb(OBSTACLE_COLOR))
    assert np.allclose(free_px, to_rgb(FREE_COLOR))
    assert not np.allclose(added_px, obstacle_px)
    assert not np.allclose(added_px, free_px)


def test_cell_image_mask_and_list_agree(small: GridMap) -> None:
    mask = np.zeros(small.shape, dtype=bool)
    mask[1, 2] = True
    assert np.array_equal(cell_image(small, mask), cell_image(small, ADDED))
    # an added cell that is already an obstacle keeps the obstacle colour
    assert np.array_equal(cell_image(small, [(2, 0)]), cell_image(small))


def test_rectangular_map_orientation() -> None:
    gm = parse_rows(["S...#", "....G"])  # width 5, height 2
    _, ax = _new_ax()
    plot_map(ax, gm, show_grid=True, legend=True)
    img = np.asarray(ax.images[0].get_array())
    assert img.shape[:2] == (2, 5)
    assert np.allclose(img[0, 4], to_rgb(OBSTACLE_COLOR))  # cell (4, 0): top-right
    assert ax.get_xlim() == (-0.5, 4.5) and ax.get_ylim() == (1.5, -0.5)
    assert ax.get_legend() is not None


def test_map_figure_and_png(tmp_path: Path, small: GridMap) -> None:
    fig = map_figure(small, PATH, ADDED, title="baffle", legend=True)
    assert isinstance(fig, Figure)
    assert isinstance(fig.canvas, FigureCanvasAgg)
    out = save_png(fig, tmp_path / "sub" / "map.png")
    assert out == tmp_path / "sub" / "map.png"
    assert out.read_bytes().startswith(PNG_MAGIC)
    assert [p.name for p in out.parent.iterdir()] == ["map.png"]  # no temporary file left


def test_single_cell_trajectory_and_large_map(tmp_path: Path) -> None:
    gm = generate_random_map(60, 0.2, seed=2)
    fig = map_figure(gm, [gm.start])
    line, ring = fig.axes[0].lines
    assert line.get_marker() == "o" and line.get_label() == "trajectory"
    assert ring.get_label() == DID_NOT_MOVE_LABEL
    assert [t.get_text() for t in fig.axes[0].texts] == ["did not move (0 steps)"]
    assert save_png(fig, tmp_path / "big.png").read_bytes().startswith(PNG_MAGIC)


def test_an_agent_that_did_not_move_is_ringed_and_named(small: GridMap) -> None:
    """An attacked agent that bumps in place for 5 steps: a zero-length line would be invisible."""
    _, ax = _new_ax()
    plot_map(ax, small, [small.start] * 6, ADDED, legend=True)
    (ring,) = [ln for ln in ax.lines if ln.get_label() == DID_NOT_MOVE_LABEL]
    assert (list(ring.get_xdata()), list(ring.get_ydata())) == ([0], [0])
    assert ring.get_marker() == "o" and ring.get_markerfacecolor() == "none"
    assert [t.get_text() for t in ax.texts] == ["did not move (5 steps)"]
    legend = ax.get_legend()
    assert legend is not None
    assert [t.get_text() for t in legend.get_texts()] == [
        "obstacle",
        "start",
        "destination",
        "added obstacle (baffle)",
        "trajectory",
        DID_NOT_MOVE_LABEL,
    ]
    ax.figure.canvas.draw()


def test_a_moving_agent_gets_no_ring(small: GridMap) -> None:
    _, ax = _new_ax()
    plot_map(ax, small, PATH, legend=True)
    assert not any(ln.get_label() == DID_NOT_MOVE_LABEL for ln in ax.lines) and not ax.texts
    assert [h.get_label() for h in map_legend_handles(small, PATH)] == [
        "obstacle",
        "start",
        "destination",
        "trajectory",
    ]
    assert [h.get_label() for h in map_legend_handles(small)] == ["obstacle", "start", "destination"]


def test_save_png_failure_leaves_nothing(tmp_path: Path, small: GridMap) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(OSError):
        save_png(map_figure(small), blocker / "m.png")
    target = tmp_path / "dir.png"
    target.mkdir()
    with pytest.raises(OSError):
        save_png(map_figure(small), target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dir.png", "file"]
