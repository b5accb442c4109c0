"""The report's figures: functions that draw the report's tables on a matplotlib axis.

Each ``plot_*`` function takes an :class:`~matplotlib.axes.Axes` and rows of
:mod:`gradband.report.queries` (one preset and density at a time), draws ours beside the
paper's (:mod:`gradband.report.paper`) and returns the axis; :func:`summary_figure` puts the
four panels on a new :class:`~matplotlib.figure.Figure`. Nothing touches
:mod:`matplotlib.pyplot`.

Beyond the paper's figures: every point of ours carries its 95 % interval as an error bar (the
series at one size spread a little apart, :func:`gradband.report.defence_figures.dodge`), the x
axis has our map sizes as its ticks and limits around them
(:func:`gradband.report.defence_figures.size_axis`; the paper's curves are clipped to them), and
the paper's seconds per map (a paced Python 2.7 maze on an i5-6400) have a panel of their own
(:func:`plot_paper_times`) instead of sharing our seconds' axis.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.container import ErrorbarContainer
from matplotlib.figure import Figure

from gradband.report.defence_figures import (
    METHOD_COLORS,
    dodge,
    note_not_run,
    plot_paper_times,
    size_axis,
)
from gradband.report.paper import (
    DEFENCE_IMMUNE_PRECISION,
    DEFENCE_NAMES,
    GENERATION_PRECISION,
    IMMUNE_PRECISION,
    TRAINING_SECONDS,
)
from gradband.report.queries import ATTACK_NAMES

__all__ = [
    "budget_figure",
    "distribution_figure",
    "plot_distribution",
    "plot_budget",
    "plot_defences",
    "plot_paper_times",
    "plot_precision",
    "plot_times",
    "summary_figure",
]

Row = dict[str, Any]

#: The attacks of the precision panel, their marker style and legend name.
ATTACK_STYLES: dict[str, tuple[str, str]] = {
    s: (style, ATTACK_NAMES[s])
    for s, style in (("cdg", "o-"), ("cdg-path", "D-"), ("random", "s--"), ("exhaustive", "^:"))
}
#: The defences of the immune-precision and time panels, and their marker style.
DEFENCE_STYLES = {"gb": "o-", "traditional": "s--", "gr": "^:", "gb-iterated": "D-."}


def _select(rows: Sequence[Row], key: str, value: str, preset: str, density: float) -> list[Row]:
    """The rows of one attack / method, preset and density, one size each (the ``"all"`` row left out)."""
    return [
        r for r in rows if r[key] == value and r["preset"] == preset and r["density"] == density and r["size"] != "all"
    ]


def _errorbars(
    ax: Axes, x: Sequence[float], est: Sequence[float], lo: Sequence[float], hi: Sequence[float], **kw: Any
) -> ErrorbarContainer:
    """Percent error bars of fractions ``est`` in ``[lo, hi]`` (no bar where the interval is NaN)."""
    y = 100 * np.asarray(est, dtype=np.float64)
    low = 100 * np.asarray(lo, dtype=np.float64)
    high = 100 * np.asarray(hi, dtype=np.float64)
    return ax.errorbar(x, y, yerr=[np.nan_to_num(y - low), np.nan_to_num(high - y)], capsize=3, **kw)


#: Font size of the legends of the summary panels (7 was unreadable at the report's width).
LEGEND_SIZE = 9
#: A budget point backed by fewer valid examples than this is drawn hollow and labelled ``n=``.
FEW_EXAMPLES = 10


def _legend_below(ax: Axes) -> None:
    """The axis' legend under its x label, in two columns (inside, it would hide points)."""
    ax.legend(fontsize=LEGEND_SIZE, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=2)


def _with_gaps(sel: Sequence[Row], key: str, grid: Sequence[Any]) -> list[Row]:
    """``sel`` (sorted by ``key``) with an empty row (``key`` only) at each value of ``grid``
    between its first and last that it lacks, so that its line breaks there instead of joining
    two points across a size (or a k) with no data."""
    have = {r[key] for r in sel}
    if not have:
        return []
    lo, hi = min(have), max(have)
    by = {r[key]: r for r in sel}
    return [by.get(g, {key: g}) for g in sorted(set(grid) | have) if lo <= g <= hi]


def _get(rows: Sequence[Row], name: str) -> list[float]:
    """Column ``name`` of ``rows``, NaN where a row lacks it (a gap of :func:`_with_gaps`)."""
    return [r.get(name, np.nan) for r in rows]


def plot_precision(ax: Axes, rows: Sequence[Row], preset: str, density: float) -> Axes:
    """Generation precision vs map size for each attack, with 95 % CIs, and the paper's."""
    series = {s: _select(rows, "source", s, preset, density) for s in ATTACK_STYLES}
    series = {s: sel for s, sel in series.items() if sel}
    sizes = [r["size"] for sel in series.values() for r in sel]
    for i, (source, sel) in enumerate(series.items()):
        style, name = ATTACK_STYLES[source]
        sel = _with_gaps(sel, "size", sizes)
        x = [r["size"] + dodge(sizes, i, len(series)) for r in sel]
        est, lo, hi = (_get(sel, k) for k in ("precision", "ci_low", "ci_high"))
        _errorbars(ax, x, est, lo, hi, fmt=style, label=f"{name} (95 % CI)")
    ps = sorted(GENERATION_PRECISION)
    ax.plot(ps, [100 * GENERATION_PRECISION[s] for s in ps], "kD-", ms=4, alpha=0.4, label="paper (CDG)")
    size_axis(ax, sizes)
    ax.set_ylabel("generation precision (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"generation precision: {preset}, density {density:g}")
    ax.grid(True, alpha=0.3)
    _legend_below(ax)
    return ax


def plot_defences(ax: Axes, rows: Sequence[Row], preset: str, density: float) -> Axes:
    """Immune precision (held-out examples, fair protocol) vs map size for each defence with its
    95 % CI, beside the paper's per-size figure of gradient-band training and its overall figure
    of each defence (dotted horizontal lines)."""
    series = {m: _select(rows, "method", m, preset, density) for m in DEFENCE_STYLES}
    series = {m: sel for m, sel in series.items() if sel}
    sizes = [r["size"] for sel in series.values() for r in sel]
    for i, (method, sel) in enumerate(series.items()):
        sel = _with_gaps(sel, "size", sizes)
        x = [r["size"] + dodge(sizes, i, len(series)) for r in sel]
        est, lo, hi = (_get(sel, k) for k in ("immune_fair", "fair_ci_low", "fair_ci_high"))
        color = METHOD_COLORS[method]
        _errorbars(
            ax, x, est, lo, hi, fmt=DEFENCE_STYLES[method], color=color, label=f"{DEFENCE_NAMES[method]} (95 % CI)"
        )
    ps = sorted(IMMUNE_PRECISION)
    ax.plot(
        ps,
        [100 * IMMUNE_PRECISION[s] for s in ps],
        "D--",
        ms=4,
        color=METHOD_COLORS["gb"],
        alpha=0.5,
        label="paper: gradient band",
    )
    # The paper's overall figures (gb 95.5 %, traditional 96.5 %) lie one point apart: each its
    # own dash pattern, and its value in the legend, so that neither hides the other.
    dashes = iter([(0, (1, 2)), (0, (6, 3)), (0, (3, 2, 1, 2))])
    for method in (m for m in DEFENCE_STYLES if m in DEFENCE_IMMUNE_PRECISION):  # none for ours (gb-iterated)
        value = 100 * DEFENCE_IMMUNE_PRECISION[method]
        ax.axhline(
            value,
            color=METHOD_COLORS[method],
            ls=next(dashes),
            alpha=0.7,
            lw=1.4,
            label=f"paper overall: {DEFENCE_NAMES[method]} ({value:.1f} %)",
        )
    size_axis(ax, sizes)
    ax.set_ylabel("immune precision (%), held-out examples")
    ax.set_ylim(0, 105)
    ax.set_title(f"immune precision: {preset}, density {density:g}")
    ax.grid(True, alpha=0.3)
    _legend_below(ax)
    return ax


def plot_times(ax: Axes, rows: Sequence[Row], preset: str, density: float) -> Axes:
    """Our seconds per map of gradient-band and traditional training vs size (log scale); a
    method the run did not include is named on the axis as not run. The paper's seconds are
    on an axis of their own: :func:`plot_paper_times`."""
    sizes: list[int] = []
    missing = []
    for method in (m for m in DEFENCE_STYLES if m in TRAINING_SECONDS):
        sel = [
            r for r in _select(rows, "method", method, preset, density) if r["seconds_per_map"] == r["seconds_per_map"]
        ]
        if not sel:
            missing.append(DEFENCE_NAMES[method])
            continue
        sizes += [r["size"] for r in sel]
        ax.plot(
            [r["size"] for r in sel],
            [r["seconds_per_map"] for r in sel],
            DEFENCE_STYLES[method],
            color=METHOD_COLORS[method],
            label=f"ours: {DEFENCE_NAMES[method]}",
        )
    note_not_run(ax, missing)
    size_axis(ax, sizes)
    if sizes:
        ax.set_yscale("log")
        ax.legend(fontsize=LEGEND_SIZE, loc="upper left")
    ax.set_ylabel("ours: retraining seconds per map (this machine)")
    ax.set_title(f"our training time: {preset}, density {density:g}")
    ax.grid(True, alpha=0.3)
    return ax


def summary_figure(precision: Sequence[Row], defences: Sequence[Row], preset: str, density: float) -> Figure:
    """The report's summary figure of one preset and density, four panels: generation precision,
    immune precision and our seconds per map against map size, and the paper's seconds per map."""
    fig = Figure(figsize=(13, 9.5), layout="constrained")
    axes = fig.subplots(2, 2)
    plot_precision(axes[0, 0], precision, preset, density)
    plot_defences(axes[0, 1], defences, preset, density)
    plot_times(axes[1, 0], defences, preset, density)
    paper = plot_paper_times(axes[1, 1])
    paper.set_title("the paper's training time (other machine and unit of work: not comparable)", fontsize="medium")
    paper.legend(fontsize=LEGEND_SIZE, loc="upper left")
    return fig


def plot_budget(ax: Axes, rows: Sequence[Row], preset: str, density: float, size: int | str = "all") -> Axes:
    """Attack budget curves (ours, beyond the paper): success rate of the valid examples against
    the number of cells k they add, one curve per attack, with 95 % intervals (clustered Wilson); ``rows`` of
    :func:`gradband.report.queries.budget_table` (``size`` ``"all"``: the sizes pooled)."""
    for source, (style, name) in ATTACK_STYLES.items():
        sel = sorted(
            (
                r
                for r in rows
                if r["source"] == source and r["preset"] == preset and r["density"] == density and r["size"] == size
            ),
            key=lambda r: r["n_cells"],
        )
        if not sel:
            continue
        ks = [r["n_cells"] for r in sel]
        sel = _with_gaps(sel, "n_cells", range(min(ks), max(ks) + 1))  # no line across a k without examples
        x = [r["n_cells"] for r in sel]
        est, lo, hi = (_get(sel, k) for k in ("success_rate", "ci_low", "ci_high"))
        bars = _errorbars(ax, x, est, lo, hi, fmt=style, label=name)
        few = [r for r in sel if "valid" in r and r["valid"] < FEW_EXAMPLES]
        if few:  # hollow over the filled marker, and how many examples are behind it
            color = bars.lines[0].get_color()
            ax.plot(
                [r["n_cells"] for r in few],
                [100 * r["success_rate"] for r in few],
                linestyle="none",
                marker=style[0],
                markerfacecolor="white",
                markeredgecolor=color,
                zorder=3,
            )
            for r in few:
                ax.annotate(
                    f"n={r['valid']}",
                    (r["n_cells"], 100 * r["success_rate"]),
                    textcoords="offset points",
                    xytext=(0, 6),
                    ha="center",
                    fontsize=6,
                    color=color,
                )
    ax.set_xlabel("cells added k")
    ax.set_ylabel("success rate of valid examples (%)")
    ax.set_ylim(0, 105)
    where = "sizes pooled" if size == "all" else f"N = {size}"
    ax.set_title(f"attack budget (ours): {preset}, density {density:g}, {where}")
    ax.legend(fontsize=8, title=f"hollow: fewer than {FEW_EXAMPLES} valid examples (n)", title_fontsize=7)
    return ax


def budget_figure(rows: Sequence[Row], preset: str, density: float) -> Figure:
    """The report's budget figure of one preset and density (:func:`plot_budget`, sizes pooled)."""
    fig = Figure(figsize=(6.5, 4.2))
    plot_budget(fig.subplots(1, 1), rows, preset, density)
    fig.tight_layout()
    return fig


#: The measures of the distribution panels (:data:`gradband.report.queries.DISTRIBUTION_MEASURES`),
#: their line style and legend name.
DISTRIBUTION_STYLES: dict[str, tuple[str, str]] = {
    "cdg": ("C0-", "CDG (successes / valid)"),
    "cdg-m-total": ("C0:", "CDG (successes / 2(N-1))"),
    "cdg-path": ("C1--", "CDG-path (ours)"),
    "gb": ("C2-", "GB 1:N immune"),
}


def plot_distribution(
    ax: Axes, values: dict[tuple[str, float, int, str], Sequence[float]], preset: str, density: float, size: int
) -> Axes:
    """Per-map distributions of one size (ours): the empirical CDF of each measure over the maps
    (``values`` of :func:`gradband.report.queries.distribution_values`), the maps behind the curves
    (n, in their order) in the lower right, and the paper's figures for the size as vertical lines (generation dashed,
    GB immune dotted). The legend is the caller's (:func:`distribution_figure` puts one under the
    panels)."""
    counts = []
    for measure, (style, name) in DISTRIBUTION_STYLES.items():
        v = np.sort(np.asarray(values.get((preset, density, size, measure), ()), dtype=np.float64))
        if v.size == 0:
            continue
        y = np.arange(1, v.size + 1) / v.size
        ax.step(100 * v, y, style, where="post", lw=1.2, label=name)
        counts.append(str(v.size))
    gen, imm = GENERATION_PRECISION.get(size), IMMUNE_PRECISION.get(size)
    if gen is not None:
        ax.axvline(100 * gen, color="0.3", ls="--", lw=1, label="paper: generation precision")
    if imm is not None:
        ax.axvline(100 * imm, color="k", ls=":", lw=1.2, label="paper: GB immune precision")
    ax.text(0.88, 0.04, "n = " + " / ".join(counts), transform=ax.transAxes, ha="right", va="bottom", fontsize=7)
    ax.set_xlim(-2, 102)
    ax.set_ylim(0, 1.02)
    ax.set_title(f"N = {size}", fontsize="medium")
    ax.set_xlabel("per-map value (%)", fontsize=8)
    ax.set_ylabel("share of maps at or below", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.grid(True, alpha=0.3)
    return ax


def distribution_figure(
    values: dict[tuple[str, float, int, str], Sequence[float]], preset: str, density: float
) -> Figure:
    """The report's per-map distribution figure of one preset and density (ours): one
    :func:`plot_distribution` panel per map size, five to a row, one legend under them."""
    sizes = sorted({k[2] for k in values if k[0] == preset and k[1] == density})
    cols = min(5, max(1, len(sizes)))
    rows = max(1, -(-len(sizes) // cols))
    fig = Figure(figsize=(3.4 * cols, 3.1 * rows + 0.9), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    for ax, size in zip(axes, sizes):
        plot_distribution(ax, values, preset, density, size)
    for ax in axes[len(sizes) :]:
        ax.set_visible(False)
    handles: dict[str, Any] = {}
    for ax in axes[: len(sizes)]:
        for h, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, h)
    fig.legend(
        list(handles.values()), list(handles), loc="outside lower center", ncols=min(6, len(handles)), fontsize=8
    )
    fig.suptitle(
        f"per-map distributions (ours) against the paper's one-map figures: {preset}, density {density:g} "
        "(n: the maps behind each curve, in the legend's order)",
        fontsize="medium",
    )
    return fig
