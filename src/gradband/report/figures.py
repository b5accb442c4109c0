"""The report's figures: functions that draw the report's tables on a matplotlib axis.

Each ``plot_*`` function takes an :class:`~matplotlib.axes.Axes` and rows of
:mod:`gradband.report.queries` (one preset and density at a time), draws ours beside the
paper's (:mod:`gradband.report.paper`) and returns the axis; :func:`summary_figure` puts the
three side by side on a new :class:`~matplotlib.figure.Figure`. Nothing touches
:mod:`matplotlib.pyplot`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from gradband.report.paper import DEFENCE_IMMUNE_PRECISION, DEFENCE_NAMES, GENERATION_PRECISION, TRAINING_SECONDS

__all__ = ["plot_defences", "plot_precision", "plot_times", "summary_figure"]

Row = dict[str, Any]


def plot_precision(ax: Axes, rows: Sequence[Row], preset: str, density: float) -> Axes:
    """Generation precision vs map size for each attack, with 95 % CIs, and the paper's."""
    for source, style in (("cdg", "o-"), ("random", "s--"), ("exhaustive", "^:")):
        sel = [r for r in rows if r["source"] == source and r["preset"] == preset and r["density"] == density]
        if not sel:
            continue
        x = [r["size"] for r in sel]
        y = np.array([100 * r["precision"] for r in sel])
        lo = np.array([100 * r["ci_low"] for r in sel])
        hi = np.array([100 * r["ci_high"] for r in sel])
        ax.errorbar(x, y, yerr=[np.nan_to_num(y - lo), np.nan_to_num(hi - y)], fmt=style, capsize=3, label=source)
    ps = sorted(GENERATION_PRECISION)
    ax.plot(ps, [100 * GENERATION_PRECISION[s] for s in ps], "k-", alpha=0.4, label="paper (CDG)")
    ax.set_xlabel("map size N")
    ax.set_ylabel("generation precision (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"{preset}, density {density:g}")
    ax.legend(fontsize=8)
    return ax


def plot_defences(ax: Axes, rows: Sequence[Row], preset: str, density: float) -> Axes:
    """Immune precision (held-out examples) vs map size for each defence, as the paper's curve."""
    for method, style in (("gb", "o-"), ("traditional", "s--"), ("gr", "^:"), ("gb-iterated", "D-.")):
        sel = [
            r
            for r in rows
            if r["method"] == method and r["preset"] == preset and r["density"] == density and r["size"] != "all"
        ]
        if not sel:
            continue
        ax.plot([r["size"] for r in sel], [100 * r["immune_fair"] for r in sel], style, label=DEFENCE_NAMES[method])
        if method in DEFENCE_IMMUNE_PRECISION:  # the paper has no number for ours (gb-iterated)
            ax.axhline(100 * DEFENCE_IMMUNE_PRECISION[method], color=ax.lines[-1].get_color(), alpha=0.3, lw=1)
    ax.set_xlabel("map size N")
    ax.set_ylabel("immune precision (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"{preset}, density {density:g} (faint lines: paper)")
    ax.legend(fontsize=8)
    return ax


def plot_times(ax: Axes, rows: Sequence[Row], preset: str, density: float) -> Axes:
    """Seconds per map of GB and traditional training vs size, beside the paper's (log scale)."""
    for method, style in (("gb", "o-"), ("traditional", "s--")):
        sel = [
            r
            for r in rows
            if r["method"] == method and r["preset"] == preset and r["density"] == density and r["size"] != "all"
        ]
        if sel:
            ax.plot(
                [r["size"] for r in sel],
                [r["seconds_per_map"] for r in sel],
                style,
                label=f"ours: {DEFENCE_NAMES[method]}",
            )
    for method, style, label in (("gb", "k-", "paper: gradient band"), ("traditional", "k--", "paper: traditional")):
        ref = TRAINING_SECONDS[method]
        ax.plot(sorted(ref), [ref[s] for s in sorted(ref)], style, alpha=0.4, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("map size N")
    ax.set_ylabel("seconds per map")
    ax.legend(fontsize=7)
    return ax


def summary_figure(precision: Sequence[Row], defences: Sequence[Row], preset: str, density: float) -> Figure:
    """The report's summary figure of one preset and density: generation precision, immune
    precision and seconds per map against map size, side by side."""
    fig = Figure(figsize=(15, 4.2))
    axes = fig.subplots(1, 3)
    plot_precision(axes[0], precision, preset, density)
    plot_defences(axes[1], defences, preset, density)
    plot_times(axes[2], defences, preset, density)
    fig.tight_layout()
    return fig
