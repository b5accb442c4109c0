"""Figures of the adversarial training module (the paper's "immune precision comparison curve"
and "time efficiency comparison").

Every plotting function draws on an axis it is given and returns it; nothing touches
:mod:`matplotlib.pyplot`. The inputs are per-size summaries
(:class:`gradband.defence.records.DefenceSizeSummary`, from
:func:`~gradband.defence.records.summarize_defences` or
``DefenceResult.summary_by_size``), of any methods (by default the paper's three,
:data:`gradband.report.paper.DEFENCES`) and sizes; the x axis is the map width ``N`` (``N x N``
maps in the paper).

Colours follow the paper's comparison figure: gradient-band training red, traditional
adversarial training blue, gradient regularisation green. ``paper=True`` overlays the paper's
numbers (:mod:`gradband.report.paper`): per size for gradient-band training's immune precision
and for both training times, and as horizontal lines the three overall immune precisions of the
comparison (the paper gives no per-size values for the baselines). The paper's times are
seconds of a paced Python 2.7 maze on an i5-6400: :func:`plot_paper_times` draws them on an axis
of their own (a panel of its own in :func:`defence_comparison_figure`), never on ours.

Beyond the paper's figures: the 95 % interval of every point is an error bar (the methods'
points at one size are spread a little apart so their bars do not hide each other), and the x
axis has the map sizes drawn as its ticks (:func:`size_axis`), so a run of one size is not an
axis of 9.6 - 10.4.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Literal

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from gradband.defence.config import METHOD_NAMES
from gradband.report.paper import DEFENCE_IMMUNE_PRECISION, DEFENCES, IMMUNE_PRECISION, TRAINING_SECONDS

if TYPE_CHECKING:
    from gradband.defence.records import DefenceSizeSummary
    from gradband.world.maps import GridMap

__all__ = [
    "METHOD_COLORS",
    "METHOD_LABELS",
    "defence_comparison_figure",
    "dodge",
    "note_not_run",
    "plot_defence_time",
    "plot_immune_comparison",
    "plot_oracle_core",
    "plot_paper_times",
    "size_axis",
    "size_limits",
]

#: Legend names of the defences: :data:`gradband.defence.config.METHOD_NAMES`.
METHOD_LABELS: dict[str, str] = METHOD_NAMES
METHOD_COLORS = {"gb": "#d62728", "traditional": "#1f77b4", "gr": "#2ca02c", "gb-iterated": "#9467bd"}

Protocol = Literal["fair", "paper", "pooled_fair", "pooled_paper", "second_round"]


#: At most this many distinct sizes are each drawn as an x tick; more get integer ticks of a locator.
MAX_SIZE_TICKS = 12
#: The paper's machine and unit of time, on every axis that shows its seconds.
PAPER_TIME_LABEL = "paper: seconds per map (i5-6400, Python 2.7, paced maze)"


def size_limits(sizes: Iterable[float]) -> tuple[float, float] | None:
    """x limits of a map-size axis for ``sizes`` (None when empty): a margin of a tenth of the
    span, at least one cell, and a quarter of the size around a single size."""
    xs = sorted({float(s) for s in sizes})
    if not xs:
        return None
    span = xs[-1] - xs[0]
    pad = max(1.0, 0.1 * span if span > 0 else 0.25 * xs[0])
    return xs[0] - pad, xs[-1] + pad


def size_axis(ax: Axes, sizes: Iterable[float], *, label: str = "map size N (N x N)") -> Axes:
    """Make the x axis a map-size axis: the distinct ``sizes`` as ticks (integer ticks of a
    locator beyond :data:`MAX_SIZE_TICKS` of them), :func:`size_limits` as limits, ``label``."""
    xs = sorted({int(s) for s in sizes})
    limits = size_limits(xs)
    if limits is not None:
        ax.set_xlim(*limits)
        if len(xs) <= MAX_SIZE_TICKS:
            ax.set_xticks(xs)
        else:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel(label)
    return ax


def dodge(sizes: Iterable[float], index: int, count: int) -> float:
    """x offset of series ``index`` of ``count`` drawn at the same sizes: 1.5 % of the axis span
    apart, centred on the size, so error bars at one size do not cover each other."""
    limits = size_limits(sizes)
    if limits is None or count <= 1:
        return 0.0
    return 0.015 * (limits[1] - limits[0]) * (index - (count - 1) / 2)


def plot_paper_times(ax: Axes, methods: Sequence[str] = tuple(m for m in DEFENCES if m in TRAINING_SECONDS)) -> Axes:
    """The paper's seconds per map of each of ``methods`` it timed (Table ``Tab:efficiency``),
    dashed, on a log axis of their own labelled :data:`PAPER_TIME_LABEL`: other hardware, another
    unit of work (a paced maze), not to be read on our seconds' axis."""
    for method in methods:
        ref = TRAINING_SECONDS.get(method)
        if not ref:
            continue
        xs = sorted(ref)
        ax.plot(
            xs,
            [ref[k] for k in xs],
            ls="--",
            marker="D",
            markersize=4,
            color=METHOD_COLORS.get(method),
            label=f"paper: {METHOD_LABELS.get(method, method)}",
        )
    size_axis(ax, sorted({k for m in methods for k in TRAINING_SECONDS.get(m, {})}))
    ax.set_yscale("log")
    ax.set_ylabel(PAPER_TIME_LABEL)
    ax.grid(True, alpha=0.3)
    return ax


def _by_method(summaries: Iterable[DefenceSizeSummary]) -> dict[str, list[DefenceSizeSummary]]:
    out: dict[str, list[DefenceSizeSummary]] = {}
    for s in summaries:
        out.setdefault(s.method, []).append(s)
    for v in out.values():
        v.sort(key=lambda s: (s.width, s.height))
    return out


def plot_immune_comparison(
    ax: Axes,
    summaries: Iterable[DefenceSizeSummary],
    *,
    protocol: Protocol = "fair",
    methods: Sequence[str] = DEFENCES,
    paper: bool = False,
) -> Axes:
    """Immune precision (%) against map size, one curve per method with its 95 % interval.

    ``protocol``: ``"fair"`` (mean over maps on the held-out test split, default), ``"paper"``
    (remaining examples of V), ``"pooled_fair"`` / ``"pooled_paper"`` (pooled, Wilson) or
    ``"second_round"`` (fresh CDG examples on agent_new).
    """
    attr = {"fair": "immune_fair", "paper": "immune_paper"}.get(protocol, protocol)
    groups = _by_method(summaries)
    drawn = [m for m in methods if groups.get(m)]
    sizes = [s.width for m in drawn for s in groups[m]]
    for i, method in enumerate(drawn):
        rows = groups[method]
        x = np.array([s.width for s in rows], dtype=np.float64) + dodge(sizes, i, len(drawn))
        iv = [getattr(s, attr) for s in rows]
        y = np.array([100 * v.estimate for v in iv])
        lo = np.array([100 * v.low for v in iv])
        hi = np.array([100 * v.high for v in iv])
        ax.errorbar(
            x,
            y,
            yerr=[np.nan_to_num(y - lo), np.nan_to_num(hi - y)],  # no interval (one map): no bar
            marker="o",
            capsize=3,
            color=METHOD_COLORS.get(method, None),
            label=f"{METHOD_LABELS.get(method, method)} (95 % CI)",
        )
    if paper:
        xs = sorted(IMMUNE_PRECISION)
        ax.plot(
            xs,
            [100 * IMMUNE_PRECISION[k] for k in xs],
            ls="--",
            marker="D",
            markersize=4,
            color=METHOD_COLORS["gb"],
            alpha=0.6,
            label="paper: gradient-band training",
        )
        for method in methods:
            if method in DEFENCE_IMMUNE_PRECISION:
                ax.axhline(
                    100 * DEFENCE_IMMUNE_PRECISION[method],
                    ls=":",
                    color=METHOD_COLORS.get(method),
                    alpha=0.6,
                    label=f"paper overall: {METHOD_LABELS.get(method, method)}",
                )
    size_axis(ax, sizes)
    ax.set_ylabel(f"immune precision (%), {protocol.replace('_', ' ')}")
    ax.set_ylim(0, 105)
    ax.grid(True, alpha=0.3)
    return ax


def plot_defence_time(
    ax: Axes,
    summaries: Iterable[DefenceSizeSummary],
    *,
    methods: Sequence[str] = tuple(m for m in DEFENCES if m in TRAINING_SECONDS),
    log: bool = True,
) -> Axes:
    """Our retraining seconds per map (amortised over the batched job) against map size.

    ``methods`` defaults to those the paper timed (gradient band and traditional,
    :data:`gradband.report.paper.TRAINING_SECONDS`); a method of ``methods`` without a time is
    named on the axis as not run. The paper's seconds go on an axis of their own:
    :func:`plot_paper_times`.
    """
    groups = _by_method(summaries)
    sizes: list[int] = []
    missing = []
    for method in methods:
        rows = [s for s in groups.get(method, []) if not math.isnan(s.seconds_per_map)]
        if not rows:
            missing.append(METHOD_LABELS.get(method, method))
            continue
        sizes += [s.width for s in rows]
        ax.plot(
            [s.width for s in rows],
            [s.seconds_per_map for s in rows],
            marker="o",
            color=METHOD_COLORS.get(method),
            label=f"ours: {METHOD_LABELS.get(method, method)}",
        )
    note_not_run(ax, missing)
    size_axis(ax, sizes)
    ax.set_ylabel("ours: retraining seconds per map (this machine)")
    if log and sizes:
        ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    return ax


def note_not_run(ax: Axes, names: Sequence[str]) -> None:
    """Write "not run: ..." on the axis for the series without data: in its middle when nothing
    else is drawn, else at its foot; nothing when ``names`` is empty."""
    if not names:
        return
    alone = not ax.lines
    ax.text(
        0.5,
        0.5 if alone else 0.03,
        "not run: " + ", ".join(names),
        transform=ax.transAxes,
        ha="center",
        va="center" if alone else "bottom",
        fontsize="small",
        color="0.3",
    )


def defence_comparison_figure(
    summaries: Iterable[DefenceSizeSummary], *, protocol: Protocol = "fair", paper: bool = False
) -> Figure:
    """Immune precision vs size and our seconds per map vs size, side by side; with ``paper`` the
    paper's numbers on the first panel and its seconds per map on a third panel of their own."""
    rows = list(summaries)
    fig = Figure(figsize=(18 if paper else 12, 5), layout="constrained")
    FigureCanvasAgg(fig)
    ax1 = plot_immune_comparison(fig.add_subplot(1, 3 if paper else 2, 1), rows, protocol=protocol, paper=paper)
    ax1.set_title("immune precision comparison")
    ax1.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=2, fontsize="small")  # inside, it hides points
    ax2 = plot_defence_time(fig.add_subplot(1, 3 if paper else 2, 2), rows)
    ax2.set_title("time efficiency comparison: ours")
    if ax2.lines:
        ax2.legend(loc="upper left", fontsize="small")
    if paper:
        ax3 = plot_paper_times(fig.add_subplot(1, 3, 3))
        ax3.set_title("the paper's time table (other machine, not comparable)")
        ax3.legend(loc="upper left", fontsize="small")
    return fig


def plot_oracle_core(
    ax: Axes, gm: GridMap, core: Sequence[Sequence[tuple[int, int]]], *, title: str | None = None
) -> Axes:
    """An infeasible answer of the immunity oracle (:func:`gradband.defence.oracle.immunity_oracle`):
    the map with the baffles of its core, each in its own colour and numbered, on ``ax``.

    No memoryless policy on the oracle's observation survives all of them at once (together with
    the clean map); the title says how many there are unless ``title`` is given.
    """
    from gradband.world.render import plot_map

    plot_map(ax, gm, title=title if title is not None else f"no immune policy: a core of {len(core)} baffle(s)")
    colours = matplotlib.colormaps["tab10"]
    for k, cells in enumerate(core):
        xs = [x for x, _ in cells]
        ys = [y for _, y in cells]
        ax.scatter(xs, ys, marker="s", s=160, color=colours(k % 10), edgecolors="black", zorder=5)
        ax.annotate(str(k + 1), (xs[0], ys[0]), ha="center", va="center", fontsize=7, zorder=6)
    return ax
