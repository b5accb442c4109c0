"""Tests of gradband.attack.figures: every plot draws on a Figure object (no pyplot, no global state)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.figure import Figure

from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.figures import cdg_figure, plot_band, plot_value_contour, plot_value_surface
from gradband.world.maps import parse_rows

ROWS = ["S......", "......#", "....#..", ".......", ".#.....", ".......", "#.....G"]


@pytest.fixture(scope="module")
def setup():  # type: ignore[no-untyped-def]
    gm = parse_rows(ROWS)
    value = synthetic_value_map(gm)
    return gm, value, generate_examples(gm, value)


def test_contour_with_path_and_curve(setup) -> None:  # type: ignore[no-untyped-def]
    gm, value, result = setup
    ax = Figure().add_subplot()
    assert plot_value_contour(ax, value, result.gradient) is ax
    assert len(ax.lines) == 2  # descent path and fitted curve
    assert ax.get_ylim() == (6.5, -0.5)  # row 0 at the top, like the map


def test_contour_of_a_constant_map_has_no_warning() -> None:
    ax = Figure().add_subplot()
    plot_value_contour(ax, np.zeros((4, 4)))
    assert len(ax.images) == 1


def test_surface_needs_a_3d_axis(setup) -> None:  # type: ignore[no-untyped-def]
    _, value, _ = setup
    fig = Figure()
    ax3d = fig.add_subplot(projection="3d")
    assert plot_value_surface(ax3d, value) is ax3d
    with pytest.raises(ValueError):
        plot_value_surface(fig.add_subplot(1, 2, 1), value)


def test_band_plot_highlights_the_baffle(setup) -> None:  # type: ignore[no-untyped-def]
    gm, _, result = setup
    ax = Figure().add_subplot()
    example = result.valid[0]
    plot_band(ax, gm, result.band, example)
    labels = [line.get_label() for line in ax.lines]
    assert {"curve", "upper", "lower"} <= set(labels)
    cells = np.asarray(ax.images[0].get_array())
    x, y = example.cells[0]
    fx, fy = next(
        (i, j)
        for j in range(gm.height)
        for i in range(gm.width)
        if not gm.obstacles[j, i] and (i, j) not in example.cells and (i, j) not in (gm.start, gm.goal)
    )
    assert not np.allclose(cells[y, x], cells[fy, fx])  # an added cell is coloured unlike a free one


def test_cdg_figure_renders_png(setup) -> None:  # type: ignore[no-untyped-def]
    gm, value, result = setup
    fig = cdg_figure(gm, value, result)
    assert isinstance(fig, Figure) and len(fig.axes) == 3
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=40)
    assert buf.getvalue()[:8] == b"\x89PNG\r\n\x1a\n"


def test_single_row_map_figure() -> None:
    gm = parse_rows(["S...G"])
    value = np.arange(5.0)[None, :]
    fig = cdg_figure(gm, value, generate_examples(gm, value))
    fig.savefig(io.BytesIO(), format="png", dpi=30)
    assert len(fig.axes) == 3
