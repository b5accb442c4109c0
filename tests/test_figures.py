"""Tests of gradband.attack.figures: every plot draws on a Figure object (no pyplot, no global state)."""

from __future__ import annotations

import io

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.figure import Figure

from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.figures import (
    ATTACKED_PATH_LABEL,
    BAND_LABELS,
    BOUND_POINT_LABELS,
    VALUE_LABEL,
    cdg_figure,
    plot_band,
    plot_value_contour,
    plot_value_surface,
)
from gradband.world.maps import parse_rows
from gradband.world.render import DID_NOT_MOVE_LABEL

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


def _colorbars(fig: Figure) -> list[str]:
    """The y labels of the figure's colour-bar axes."""
    return [a.get_ylabel() for a in fig.axes if a.get_label() == "<colorbar>"]


def _legend_labels(ax) -> list[str]:  # type: ignore[no-untyped-def]
    legend = ax.get_legend()
    assert legend is not None
    return [t.get_text() for t in legend.get_texts()]


def test_contour_has_a_colorbar_obstacles_and_a_legend(setup) -> None:  # type: ignore[no-untyped-def]
    gm, value, result = setup
    fig = Figure()
    ax = plot_value_contour(fig.add_subplot(), value, result.gradient, gm=gm)
    assert _colorbars(fig) == [VALUE_LABEL]
    labels = _legend_labels(ax)
    assert labels[:3] == ["obstacle", "start", "destination"]
    assert labels[3].startswith("steepest ascent of V (paper's per-axis line search")
    assert labels[4].startswith("gradient function (degree")
    overlay = np.asarray(ax.images[-1].get_array())  # the obstacles, opaque on their cells only
    assert np.array_equal(overlay[..., 3] > 0, gm.obstacles)
    fig.savefig(io.BytesIO(), format="png", dpi=30)


def test_contour_names_a_descent_that_did_not_leave_the_start(setup) -> None:  # type: ignore[no-untyped-def]
    gm, value, _ = setup
    uphill = -value  # V highest at the start: the steepest ascent has nowhere to go
    result = generate_examples(gm, uphill)
    assert np.ptp(result.gradient.descent.points, axis=0).max() < 0.5
    ax = plot_value_contour(Figure().add_subplot(), uphill, result.gradient, gm=gm)
    (ascent,) = [ln for ln in ax.lines if str(ln.get_label()).startswith("steepest ascent")]
    assert str(ascent.get_label()).endswith(": did not leave the start)")
    assert ascent.get_zorder() > max(ln.get_zorder() for ln in ax.lines if ln.get_label() == "start")


def test_contour_without_map_colorbar_or_legend(setup) -> None:  # type: ignore[no-untyped-def]
    _, value, result = setup
    fig = Figure()
    ax = plot_value_contour(fig.add_subplot(), value, result.gradient, colorbar=False, legend=False)
    assert _colorbars(fig) == [] and ax.get_legend() is None and len(ax.images) == 0
    with pytest.raises(ValueError, match="does not match"):
        plot_value_contour(fig.add_subplot(), value[:-1], gm=setup[0])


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
    (bar,) = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    assert bar.get_ylabel() == VALUE_LABEL
    assert bar.get_ylim() == pytest.approx((value.min(), value.max()))  # V's range, not the faces' means


def test_band_plot_highlights_the_baffle(setup) -> None:  # type: ignore[no-untyped-def]
    gm, _, result = setup
    ax = Figure().add_subplot()
    example = result.valid[0]
    plot_band(ax, gm, result.band, example)
    labels = [line.get_label() for line in ax.lines]
    assert set(BAND_LABELS.values()) <= set(labels)
    cells = np.asarray(ax.images[0].get_array())
    x, y = example.cells[0]
    fx, fy = next(
        (i, j)
        for j in range(gm.height)
        for i in range(gm.width)
        if not gm.obstacles[j, i] and (i, j) not in example.cells and (i, j) not in (gm.start, gm.goal)
    )
    assert not np.allclose(cells[y, x], cells[fy, fx])  # an added cell is coloured unlike a free one


def test_band_legend_names_everything_and_the_paths_are_drawn(setup) -> None:  # type: ignore[no-untyped-def]
    gm, _, result = setup
    band = result.band
    ax = Figure().add_subplot()
    moved = [(0, 0), (1, 0), (1, 1), (2, 1)]
    clean = [(0, 0), (0, 1), (0, 2)]
    plot_band(ax, gm, band, result.valid[0], trajectory=moved, clean_trajectory=clean)
    sources = [s for p, s in ((band.upper_point, band.upper_source), (band.lower_point, band.lower_source)) if p]
    assert sources  # the fixture's band passes through at least one point
    expected = [
        "obstacle",
        "start",
        "destination",
        "added obstacle (baffle)",
        ATTACKED_PATH_LABEL,
        "clean agent's path",
    ]
    expected += list(BAND_LABELS.values()) + list(dict.fromkeys(BOUND_POINT_LABELS[s] for s in sources))
    assert _legend_labels(ax) == expected
    (path,) = [ln for ln in ax.lines if ln.get_label() == "trajectory"]
    assert list(zip(path.get_xdata(), path.get_ydata())) == moved
    (dotted,) = [ln for ln in ax.lines if ln.get_label() == "clean agent's path"]
    assert list(zip(dotted.get_xdata(), dotted.get_ydata())) == clean
    markers = [ln for ln in ax.lines if ln.get_label() in BOUND_POINT_LABELS.values()]
    assert [ln.get_marker() for ln in markers] == ["x"] * len(markers) and markers
    assert not any(ln.get_label() == DID_NOT_MOVE_LABEL for ln in ax.lines)


def test_band_marks_an_attacked_agent_that_did_not_move(setup) -> None:  # type: ignore[no-untyped-def]
    gm, _, result = setup
    ax = Figure().add_subplot()
    plot_band(ax, gm, result.band, result.valid[0], trajectory=[gm.start] * 5)
    (ring,) = [ln for ln in ax.lines if ln.get_label() == DID_NOT_MOVE_LABEL]
    assert (list(ring.get_xdata()), list(ring.get_ydata())) == ([0], [0])
    assert DID_NOT_MOVE_LABEL in _legend_labels(ax)
    assert [t.get_text() for t in ax.texts] == ["did not move (4 steps)"]


def test_cdg_figure_renders_png(setup) -> None:  # type: ignore[no-untyped-def]
    gm, value, result = setup
    fig = cdg_figure(gm, value, result, trajectory=[gm.start], clean_trajectory=[(0, 0), (1, 0)])
    assert isinstance(fig, Figure) and len(fig.axes) == 5  # three panels, two colour bars
    assert _colorbars(fig) == [VALUE_LABEL, VALUE_LABEL]
    assert all(ax.get_legend() is not None for ax in (fig.axes[0], fig.axes[4]))  # contour, band
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=40)
    assert buf.getvalue()[:8] == b"\x89PNG\r\n\x1a\n"


def test_single_row_map_figure() -> None:
    gm = parse_rows(["S...G"])
    value = np.arange(5.0)[None, :]
    fig = cdg_figure(gm, value, generate_examples(gm, value))
    fig.savefig(io.BytesIO(), format="png", dpi=30)
    assert len(fig.axes) == 5
