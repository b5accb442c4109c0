"""Tests of the report's figures and the defence figures on hand-made rows (no sweep): error bars
of the intervals, map sizes as x ticks, the paper's seconds on an axis of their own, "not run"
where a method was not run; and the time table of ``report.md`` when a method was not run."""

from __future__ import annotations

import io
import math
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pytest
from matplotlib.axes import Axes
from matplotlib.container import ErrorbarContainer
from matplotlib.figure import Figure

from gradband.defence.records import DefenceSizeSummary
from gradband.report import paper
from gradband.report.defence_figures import (
    PAPER_TIME_LABEL,
    defence_comparison_figure,
    dodge,
    plot_defence_time,
    plot_immune_comparison,
    size_limits,
)
from gradband.report.figures import plot_defences, plot_paper_times, plot_precision, plot_times, summary_figure
from gradband.report.markdown import times_section
from gradband.stats import Interval

Row = dict[str, Any]


def _precision_rows(sizes: tuple[int, ...]) -> list[Row]:
    return [
        {
            "source": src,
            "preset": "blind",
            "density": 0.1,
            "size": n,
            "precision": p,
            "ci_low": p - 0.2,
            "ci_high": p + 0.1,
        }
        for n in sizes
        for src, p in (("cdg", 0.5), ("random", 0.3), ("exhaustive", 0.25))
    ]


def _defence_rows(sizes: tuple[int, ...], methods: tuple[str, ...] = paper.DEFENCES) -> list[Row]:
    rows = [
        {
            "method": m,
            "preset": "blind",
            "density": 0.1,
            "size": n,
            "immune_fair": 0.6,
            "fair_ci_low": 0.3,
            "fair_ci_high": 0.9,
            "seconds_per_map": 0.1 * (i + 1) * n,
        }
        for n in sizes
        for i, m in enumerate(methods)
    ]
    return rows + [{**r, "size": "all"} for r in rows[: len(methods)]]  # the over-all-sizes rows are left out


def _ticks(ax: Axes) -> list[float]:
    return [float(t) for t in ax.get_xticks()]


def _bars(ax: Axes) -> list[ErrorbarContainer]:
    return [c for c in ax.containers if isinstance(c, ErrorbarContainer)]


def _bar_spans(container: ErrorbarContainer) -> list[float]:
    """low, high, low, high, ... of the vertical error bars of a container."""
    (segments,) = container.lines[2]
    return [float(y) for s in segments.get_segments() for y in (s[0][1], s[1][1])]


@pytest.mark.parametrize("sizes", [(10,), (10, 20)])
def test_precision_has_error_bars_and_integer_size_ticks(sizes: tuple[int, ...]) -> None:
    ax = plot_precision(Figure().add_subplot(), _precision_rows(sizes), "blind", 0.1)
    bars = _bars(ax)
    assert [c.get_label() for c in bars] == [
        "CDG (95 % CI)",
        "random baffles (95 % CI)",
        "exhaustive segments (95 % CI)",
    ]
    assert _bar_spans(bars[0]) == pytest.approx([30.0, 60.0] * len(sizes))
    assert _ticks(ax) == list(sizes)
    lo, hi = ax.get_xlim()
    assert lo < sizes[0] - 0.9 and hi > sizes[-1] + 0.9  # not the 9.6 - 10.4 of a one-size run
    assert hi - lo <= max(10.0, 1.2 * (sizes[-1] - sizes[0]) + 2)  # ... nor the paper's 10 - 100
    assert ax.get_legend() is not None


def test_defences_have_error_bars_spread_apart_at_one_size() -> None:
    ax = plot_defences(Figure().add_subplot(), _defence_rows((10,)), "blind", 0.1)
    bars = _bars(ax)
    assert len(bars) == 3
    xs = [float(c.lines[0].get_xdata()[0]) for c in bars]
    assert xs == sorted(xs) and len(set(xs)) == 3 and xs[1] == pytest.approx(10)  # dodged around the size
    assert all(_bar_spans(c) == pytest.approx([30.0, 90.0]) for c in bars)
    assert _ticks(ax) == [10.0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "paper: gradient band" in labels and sum(lab.startswith("paper overall: ") for lab in labels) == 3


def test_our_times_and_the_papers_are_on_separate_axes() -> None:
    fig = summary_figure(_precision_rows((10, 20)), _defence_rows((10, 20)), "blind", 0.1)
    ours, theirs = fig.axes[2], fig.axes[3]
    assert [ln.get_label() for ln in ours.get_lines()] == [
        "ours: gradient band (1:N)",
        "ours: traditional adv. training",
    ]
    assert ours.get_yscale() == "log" and "this machine" in ours.get_ylabel()
    assert _ticks(ours) == [10.0, 20.0]
    assert [ln.get_label() for ln in theirs.get_lines()] == [
        "paper: gradient band (1:N)",
        "paper: traditional adv. training",
    ]
    assert theirs.get_ylabel() == PAPER_TIME_LABEL and theirs.get_yscale() == "log"
    assert _ticks(theirs) == [float(n) for n in paper.SIZES]
    fig.savefig(io.BytesIO(), format="png", dpi=30)


def test_times_say_not_run() -> None:
    ax = plot_times(Figure().add_subplot(), _defence_rows((10,), ("gb", "gr")), "blind", 0.1)
    assert [ln.get_label() for ln in ax.get_lines()] == ["ours: gradient band (1:N)"]
    assert [t.get_text() for t in ax.texts] == ["not run: traditional adv. training"]
    ax = plot_times(Figure().add_subplot(), _defence_rows((10,), ("gr",)), "blind", 0.1)
    assert not ax.get_lines() and ax.get_legend() is None
    assert [t.get_text() for t in ax.texts] == ["not run: gradient band (1:N), traditional adv. training"]
    assert plot_paper_times(Figure().add_subplot(), ("gr",)).get_lines() == []  # the paper timed no GR


def test_time_table_says_not_run() -> None:
    text = "\n".join(times_section(_defence_rows((10, 20), ("gb", "gr"))))
    assert "Not run in this sweep: traditional adv. training" in text
    rows = [line for line in text.splitlines() if line.startswith("| 10 ") or line.startswith("| 20 ")]
    assert [r.split(" | ")[3:6] for r in rows] == [["1.00", "not run", "-"], ["2.00", "not run", "-"]]
    text = "\n".join(times_section(_defence_rows((10,), ("gr",))))
    assert "| N |" not in text  # no table of a header only
    assert "Not run: neither gradient band (1:N) nor traditional adv. training" in text
    both = "\n".join(times_section(_defence_rows((10,), ("gb", "traditional"))))
    assert "Not run" not in both and "| 10 | blind | 0.1 | 1.00 | 2.00 | 2.0 | 256.13 | 984.30 | 3.8 |" in both


def test_size_axis_helpers() -> None:
    assert size_limits([]) is None
    assert size_limits([10]) == (7.5, 12.5)
    assert size_limits([10, 20, 20]) == (9.0, 21.0)
    assert dodge([10], 0, 1) == 0.0
    assert dodge([10], 0, 3) == pytest.approx(-0.075) and dodge([10], 2, 3) == pytest.approx(0.075)


def _interval(est: float, low: float, high: float) -> Interval:
    return Interval(est, low, high, 4, "t")


def _summary(method: str, width: int, seconds: float = 1.0) -> DefenceSizeSummary:
    iv = _interval(0.7, 0.4, 0.95)
    nan = _interval(math.nan, math.nan, math.nan)
    return DefenceSizeSummary(
        method, width, width, 4, 0, 0, 4, 4, iv, iv, iv, iv, nan, nan, iv, nan, seconds_per_map=seconds
    )


def test_defence_figures_have_error_bars_size_ticks_and_a_paper_panel() -> None:
    summaries = [_summary(m, 10) for m in ("gb", "gr")]
    fig = defence_comparison_figure(summaries, paper=True)
    immune, ours, theirs = fig.axes
    bars = _bars(immune)
    assert len(bars) == 2 and all(_bar_spans(c) == pytest.approx([40.0, 95.0]) for c in bars)
    assert _ticks(immune) == [10.0] and _ticks(ours) == [10.0]
    assert [t.get_text() for t in ours.texts] == ["not run: traditional adv. training"]
    assert theirs.get_ylabel() == PAPER_TIME_LABEL and len(theirs.get_lines()) == 2
    assert not any(str(ln.get_label()).startswith("paper") for ln in ours.get_lines())
    assert len(defence_comparison_figure(summaries).axes) == 2
    fig.savefig(io.BytesIO(), format="png", dpi=30)


def test_defence_figures_without_data() -> None:
    ax = plot_immune_comparison(Figure().add_subplot(), [])
    assert _bars(ax) == [] and ax.get_xlabel() == "map size N (N x N)"
    ax = plot_defence_time(Figure().add_subplot(), [_summary("gb", 10, math.nan)])
    assert not ax.get_lines() and ax.get_yscale() == "linear"
    assert [t.get_text() for t in ax.texts] == ["not run: gradient band (1:N), traditional adv. training"]
    np.testing.assert_allclose(ax.get_xlim(), (0.0, 1.0))  # nothing to place: matplotlib's default


def test_sensitivity_figure_names_its_marks_and_keeps_titles_apart() -> None:
    from gradband.report.sensitivity import study_figure

    rows = [
        {
            "size": size,
            "preset": preset,
            "factor": factor,
            "setting": setting,
            "reading": f"{factor}-{size}",
            "reference": int(factor == "defaults"),
            "cdg_precision": 0.3,
            "cdg_ci_low": 0.2,
            "cdg_ci_high": 0.45,
            "random_precision": 0.1,
        }
        for size in (20, 40)
        for preset in ("blind",)
        for factor, setting in (("defaults", "(base)"), ("degree", "cdg.degree = 1"))
    ]
    fig = study_figure(rows)
    left, right = fig.axes
    assert [t.get_text() for t in fig.legends[0].get_texts()] == [
        "CDG, 95 % CI",
        "random baffles",
        "reference reading (CDG)",
        "paper (CDG)",
    ]
    assert len(_bars(left)) == 2
    xerr = [float(x) for c in _bars(left) for s in c.lines[2][0].get_segments() for x in (s[0][0], s[1][0])]
    assert xerr == pytest.approx([20.0, 45.0, 20.0, 45.0])  # the CI as a horizontal bar
    assert left.get_title() == "20 x 20, blind\n(paper 96.6 %)" and right.get_title().startswith("40 x 40, blind\n")
    fig.savefig(io.BytesIO(), format="png", dpi=30)
