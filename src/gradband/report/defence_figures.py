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
seconds of a paced Python 2.7 maze on an i5-6400: they are drawn on their own right-hand axis,
never on ours.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Literal

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from gradband.defence.config import METHOD_NAMES
from gradband.report.paper import DEFENCE_IMMUNE_PRECISION, DEFENCES, IMMUNE_PRECISION, TRAINING_SECONDS

if TYPE_CHECKING:
    from gradband.defence.records import DefenceSizeSummary

__all__ = [
    "METHOD_COLORS",
    "METHOD_LABELS",
    "defence_comparison_figure",
    "plot_defence_time",
    "plot_immune_comparison",
]

#: Legend names of the defences: :data:`gradband.defence.config.METHOD_NAMES`.
METHOD_LABELS: dict[str, str] = METHOD_NAMES
METHOD_COLORS = {"gb": "#d62728", "traditional": "#1f77b4", "gr": "#2ca02c"}

Protocol = Literal["fair", "paper", "pooled_fair", "pooled_paper", "second_round"]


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
    for method in methods:
        rows = groups.get(method, [])
        if not rows:
            continue
        x = np.array([s.width for s in rows], dtype=np.float64)
        iv = [getattr(s, attr) for s in rows]
        y = np.array([100 * i.estimate for i in iv])
        lo = np.array([100 * i.low for i in iv])
        hi = np.array([100 * i.high for i in iv])
        color = METHOD_COLORS.get(method, None)
        ax.plot(x, y, marker="o", color=color, label=METHOD_LABELS.get(method, method))
        ok = ~(np.isnan(lo) | np.isnan(hi))
        if ok.any():
            ax.fill_between(x[ok], lo[ok], hi[ok], color=color, alpha=0.15, linewidth=0)
    if paper:
        xs = sorted(IMMUNE_PRECISION)
        ax.plot(
            xs,
            [100 * IMMUNE_PRECISION[k] for k in xs],
            ls="--",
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
    ax.set_xlabel("map size N (N x N)")
    ax.set_ylabel(f"immune precision (%), {protocol.replace('_', ' ')}")
    ax.set_ylim(0, 105)
    ax.grid(True, alpha=0.3)
    return ax


def plot_defence_time(
    ax: Axes,
    summaries: Iterable[DefenceSizeSummary],
    *,
    methods: Sequence[str] = tuple(m for m in DEFENCES if m in TRAINING_SECONDS),
    paper: bool = False,
    log: bool = True,
) -> Axes:
    """Retraining seconds per map (amortised over the batched job) against map size.

    ``methods`` defaults to those the paper timed (gradient band and traditional,
    :data:`gradband.report.paper.TRAINING_SECONDS`).

    With ``paper=True`` the paper's seconds per map go on a right-hand axis (other hardware,
    other unit of work), dashed.
    """
    groups = _by_method(summaries)
    for method in methods:
        rows = [s for s in groups.get(method, []) if not math.isnan(s.seconds_per_map)]
        if not rows:
            continue
        ax.plot(
            [s.width for s in rows],
            [s.seconds_per_map for s in rows],
            marker="o",
            color=METHOD_COLORS.get(method),
            label=f"{METHOD_LABELS.get(method, method)} (ours)",
        )
    ax.set_xlabel("map size N (N x N)")
    ax.set_ylabel("retraining seconds per map (ours)")
    if log:
        ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    if paper:
        twin = ax.twinx()
        for method in methods:
            ref = TRAINING_SECONDS.get(method)
            if ref:
                xs = sorted(ref)
                twin.plot(
                    xs,
                    [ref[k] for k in xs],
                    ls="--",
                    color=METHOD_COLORS.get(method),
                    alpha=0.6,
                    label=f"paper: {METHOD_LABELS.get(method, method)}",
                )
        twin.set_ylabel("paper: seconds per map (i5-6400, Python 2.7)")
        if log:
            twin.set_yscale("log")
    return ax


def defence_comparison_figure(
    summaries: Iterable[DefenceSizeSummary], *, protocol: Protocol = "fair", paper: bool = False
) -> Figure:
    """Both panels side by side: immune precision vs size, and seconds per map vs size."""
    rows = list(summaries)
    fig = Figure(figsize=(12, 4.8))
    FigureCanvasAgg(fig)
    ax1 = plot_immune_comparison(fig.add_subplot(1, 2, 1), rows, protocol=protocol, paper=paper)
    ax1.set_title("immune precision comparison")
    ax1.legend(loc="lower left", fontsize="small")
    ax2 = plot_defence_time(fig.add_subplot(1, 2, 2), rows, paper=paper)
    ax2.set_title("time efficiency comparison")
    handles, labels = ax2.get_legend_handles_labels()
    for other in fig.axes[2:]:
        h, lab = other.get_legend_handles_labels()
        handles, labels = handles + h, labels + lab
    if handles:
        ax2.legend(handles, labels, loc="upper left", fontsize="small")
    fig.tight_layout()
    return fig
