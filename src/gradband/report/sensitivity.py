"""The aggregate of a sensitivity study (:mod:`gradband.experiments.sensitivity`).

One row per (reading, size, preset, density), from each reading's results store through
:mod:`gradband.report.queries` only: CDG's generation precision with its 95 % CI, the random
baffles of the same lengths, the lift (CDG / random, of the mean per-map precisions), the share
of CDG's valid examples whose baffle lies on the clean agent's greedy path, the critic's error,
the share of maps whose CDG descent did not leave the start, and the gradient-band defence's
immune precision (held-out examples). :func:`write_study_report` writes ``report.md``, the rows as
``sensitivity.csv`` and one figure, ``precision.png`` (CDG's precision per reading with its CI,
one panel per size and preset, the paper's figure and the reference reading as lines). The
reference rows are those of the readings of the reference reading's factor (``defaults`` at
each size, say).
"""

from __future__ import annotations

import io
import math
import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gradband.atomic import atomic_write_bytes, atomic_write_text
from gradband.errors import GradbandError
from gradband.escape import csv_row_texts, markdown_cell, markdown_code
from gradband.experiments.sensitivity import StudyConfig
from gradband.experiments.store import code_revision
from gradband.report.columns import SENSITIVITY_COLUMNS
from gradband.report.paper import paper_precision
from gradband.report.queries import (
    connect,
    critic_table,
    defence_table,
    job_counts,
    job_seconds,
    path_table,
    precision_table,
    run_revision,
    training_table,
    write_csv,
)

__all__ = [
    "CSV_FILE",
    "FIGURE_FILE",
    "study_rows",
    "study_figure",
    "write_study_report",
]

Row = dict[str, Any]
#: The aggregate's table and figure (in the report directory).
CSV_FILE = "sensitivity.csv"
FIGURE_FILE = "precision.png"


def _index(rows: Sequence[Row], *extra: str) -> dict[tuple[Any, ...], Row]:
    return {(r["size"], r["preset"], r["density"], *(r[k] for k in extra)): r for r in rows}


def _get(row: Row | None, key: str) -> float:
    if row is None or row.get(key) is None:
        return math.nan
    return float(row[key])


def _reference_factor(study: StudyConfig) -> str:
    """The reference reading's factor: its readings (one per size, say) are the reference rows."""
    return next(r.factor for r in study.readings if r.name == study.reference)


def _reading_rows(study: StudyConfig, name: str, factor: str, run_dir: Path) -> tuple[list[Row], Row]:
    """The rows of one reading, and what its run records (revision, jobs, seconds)."""
    con = connect(run_dir)
    try:
        cdg = precision_table(con, "cdg")
        rnd = _index(precision_table(con, "random"))
        paths = _index(path_table(con), "source")
        critic = _index(critic_table(con))
        training = _index(training_table(con))
        gb = _index([d for d in defence_table(con) if d["method"] == "gb" and d["size"] != "all"])
        meta = {
            "revision": run_revision(con).revision,
            "jobs": job_counts(con),
            "seconds": job_seconds(con),
        }
    finally:
        con.close()
    reading = next(r for r in study.readings if r.name == name)
    setting = ", ".join(f"{k} = {v!r}" for k, v in reading.overrides if k != "sizes") or "(base)"
    out = []
    for c in cdg:
        key = (c["size"], c["preset"], c["density"])
        r, t, q, g = rnd.get(key), training.get(key), critic.get(key), gb.get(key)
        p = paths.get((*key, "cdg"))
        lift = c["precision"] / _get(r, "precision") if _get(r, "precision") > 0 else math.nan
        out.append(
            {
                "reading": name,
                "factor": factor,
                "setting": setting,
                "reference": int(factor == _reference_factor(study)),
                "size": c["size"],
                "preset": c["preset"],
                "density": c["density"],
                "maps": _get(t, "maps"),
                "well_trained": _get(t, "well_trained"),
                "cdg_precision": c["precision"],
                "cdg_ci_low": c["ci_low"],
                "cdg_ci_high": c["ci_high"],
                "cdg_valid": c["valid"],
                "cdg_judged": c["maps_with_precision"],
                "cdg_success": c["success"],
                "random_precision": _get(r, "precision"),
                "random_ci_low": _get(r, "ci_low"),
                "random_ci_high": _get(r, "ci_high"),
                "lift": lift,
                "share_on_path": _get(p, "share_on_path"),
                "success_on_path": _get(p, "success_on_path"),
                "critic_error": _get(q, "critic_error"),
                "descent_stuck": 1.0 - _get(q, "descent_left_start"),
                "gb_immune": _get(g, "immune_fair"),
                "gb_ci_low": _get(g, "fair_ci_low"),
                "gb_ci_high": _get(g, "fair_ci_high"),
                "paper_generation": paper_precision(int(c["size"]))[0],
            }
        )
    return out, meta


def study_rows(study: StudyConfig, out_dir: str | os.PathLike[str]) -> tuple[list[Row], dict[str, Row]]:
    """The aggregate's rows (readings in the study's order) and, per reading that has a results
    store under ``out_dir``, what its run records; readings not run yet are left out."""
    out = Path(out_dir)
    rows: list[Row] = []
    meta: dict[str, Row] = {}
    for reading in study.readings:
        run_dir = out / reading.name
        if not (run_dir / "results.sqlite").is_file():
            continue
        got, info = _reading_rows(study, reading.name, reading.factor, run_dir)
        rows += got
        meta[reading.name] = info
    return rows, meta


def _pct(x: float) -> str:
    return "-" if math.isnan(x) else f"{100 * x:.1f}"


def _ci(est: float, lo: float, hi: float) -> str:
    if math.isnan(est):
        return "-"
    if math.isnan(lo) or math.isnan(hi):
        return _pct(est)
    return f"{_pct(est)} [{_pct(lo)}, {_pct(hi)}]"


def _overrides_text(study: StudyConfig, name: str) -> str:
    reading = next(r for r in study.readings if r.name == name)
    if not reading.overrides:
        return "(base)"
    return ", ".join(markdown_code(f"{k} = {v!r}") for k, v in reading.overrides)


def _apart_line(sel: Sequence[Row]) -> str:
    """The readings of one (size, preset) whose CDG CI does not overlap the reference's."""
    ref = next((r for r in sel if r["reference"]), None)
    if ref is None or math.isnan(ref["cdg_ci_low"]):
        return "No reference reading with a CI at this size and preset."
    apart = [
        r
        for r in sel
        if not r["reference"]
        and not math.isnan(r["cdg_ci_low"])
        and (r["cdg_ci_low"] > ref["cdg_ci_high"] or r["cdg_ci_high"] < ref["cdg_ci_low"])
    ]
    if not apart:
        return "Every reading's 95 % CI overlaps the reference's."
    moves = ", ".join(
        f"{markdown_cell(r['reading'])} ({100 * (r['cdg_precision'] - ref['cdg_precision']):+.1f} points)"
        for r in apart
    )
    return f"95 % CI apart from the reference's: {moves}; every other reading's CI overlaps it."


def _unjudged_line(rows: Sequence[Row]) -> str:
    """The readings with well-trained maps that have no precision, and why (empty if none)."""
    short = [
        f"{markdown_cell(r['reading'])} ({r['size']} x {r['size']}, {markdown_cell(r['preset'])}: {r['cdg_judged']:.0f} of {r['well_trained']:.0f})"
        for r in rows
        if r["cdg_judged"] < r["well_trained"]
    ]
    if not short:
        return ""
    return (
        "Maps with no precision, left out of CDG % (a map has none when no CDG example is valid, or "
        "when its clean run already counts as attacked, F_attack > 0, as with eps below the clean path's "
        "length): " + "; ".join(short) + "."
    )


def study_markdown(
    study: StudyConfig, rows: Sequence[Row], meta: dict[str, Row], command: str, revision: str | None = None
) -> str:
    """``report.md`` of the study: how it was made, the readings, the table per size and preset."""
    lines = [
        "# Sensitivity study",
        "",
        f"Regenerate: {markdown_code(command, table=False)}.",
        "",
        f"Code: this report was written by {markdown_code(revision or code_revision(), table=False)}; each reading's run records the revision "
        "that made it (the table below). Machine: "
        f"{platform.system()} {platform.machine()}, {os.cpu_count()} CPU(s), Python {platform.python_version()}.",
        "",
        f"Readings run: {len(meta)} of {len(study.readings)}; reference: the readings of factor "
        f"{markdown_code(_reference_factor(study), table=False)} (in bold). "
        "Each reading is one sweep (its own results store); 'seconds' is the sum of its jobs' seconds.",
        "",
        "| reading | factor | overrides | jobs done | failed | seconds | revision |",
        "|---|---|---|---:|---:|---:|---|",
    ]
    for reading in study.readings:
        m = meta.get(reading.name)
        if m is None:
            lines.append(
                f"| {markdown_cell(reading.name)} | {markdown_cell(reading.factor)} | {_overrides_text(study, reading.name)} | not run | | |"
            )
            continue
        lines.append(
            f"| {markdown_cell(reading.name)} | {markdown_cell(reading.factor)} | {_overrides_text(study, reading.name)} | "
            f"{m['jobs'].get('done', 0)} | {m['jobs'].get('failed', 0)} | {m['seconds']:.0f} | "
            f"{markdown_code(m['revision'] or 'not recorded')} |"
        )
    short = [
        f"{markdown_cell(r['reading'])} ({r['size']} x {r['size']}, {markdown_cell(r['preset'])}: {r['well_trained']:.0f} of {r['maps']:.0f})"
        for r in rows
        if r["well_trained"] < r["maps"]
    ]
    lines += [
        "",
        "Well trained: every agent of every reading run."
        if not short
        else "Not every agent well trained (precision counts the well-trained maps only): " + "; ".join(short) + ".",
    ]
    unjudged = _unjudged_line(rows)
    lines += ["", unjudged] if unjudged else []
    lines += [
        "",
        "Columns: CDG generation precision % (mean over well-trained maps of successful / valid "
        "examples, 95 % Student-t CI); the random baffles of CDG's lengths; lift = CDG / random; "
        "on path = share of CDG's valid examples whose baffle lies on the clean greedy path; on-path "
        "success = share of those that succeed; critic "
        "error = mean absolute error of the value map CDG read against the exact value of the "
        "agent's greedy policy; stuck = share of maps whose descent did not leave the start; GB "
        "immune = gradient-band defence, held-out examples, 95 % CI.",
    ]
    for size, preset in sorted({(r["size"], r["preset"]) for r in rows}):
        sel = [r for r in rows if r["size"] == size and r["preset"] == preset]
        lines += [
            "",
            f"## {size} x {size}, {markdown_cell(preset)} (paper: {_pct(paper_precision(int(size))[0])} %)",
            "",
            "| factor | reading | density | well trained | CDG % | random % | lift | on path % | on-path success % | critic error | stuck % | GB immune % |",
            "|---|---|---:|---:|---|---|---:|---:|---:|---:|---:|---|",
        ]
        for r in sel:
            lift = "-" if math.isnan(r["lift"]) else f"{r['lift']:.2f}"
            err = "-" if math.isnan(r["critic_error"]) else f"{r['critic_error']:.3f}"
            name = f"**{markdown_cell(r['reading'])}**" if r["reference"] else markdown_cell(r["reading"])
            lines.append(
                f"| {markdown_cell(r['factor'])} | {name} | {r['density']:g} | {r['well_trained']:.0f} / {r['maps']:.0f} | "
                f"{_ci(r['cdg_precision'], r['cdg_ci_low'], r['cdg_ci_high'])} | "
                f"{_ci(r['random_precision'], r['random_ci_low'], r['random_ci_high'])} | {lift} | "
                f"{_pct(r['share_on_path'])} | {_pct(r['success_on_path'])} | {err} | {_pct(r['descent_stuck'])} | "
                f"{_ci(r['gb_immune'], r['gb_ci_low'], r['gb_ci_high'])} |"
            )
        lines += ["", _apart_line(sel)]
    lines += [
        "",
        f"Figure: [{FIGURE_FILE}]({FIGURE_FILE}); table: [{CSV_FILE}]({CSV_FILE}).",
        "",
    ]
    return "\n".join(lines)


def study_figure(rows: Sequence[Row]) -> Any:
    """CDG's generation precision per reading with its 95 % CI, one panel per (size, preset), one
    line of the y axis per setting (a reading's overrides less ``sizes``: the same setting at two
    sizes shares its line); a line at the paper's figure and one at the reference reading."""
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    panels = sorted({(r["size"], r["preset"]) for r in rows})
    settings = list(dict.fromkeys((r["factor"], r["setting"]) for r in rows))
    height = max(3.0, 0.26 * len(settings) + 1.6)
    fig = Figure(figsize=(3.6 * max(1, len(panels)) + 2.4, height), layout="constrained")
    axes = fig.subplots(1, max(1, len(panels)), sharey=True, squeeze=False)[0]
    ypos = {key: i for i, key in enumerate(settings)}
    for ax, (size, preset) in zip(axes, panels, strict=False):
        sel = [r for r in rows if r["size"] == size and r["preset"] == preset]
        for r in sel:
            y = ypos[(r["factor"], r["setting"])]
            x = 100 * r["cdg_precision"]
            if math.isnan(x):
                ax.text(
                    2,
                    y,
                    "no map judged",
                    fontsize=6,
                    va="center",
                )
                continue
            lo, hi = 100 * r["cdg_ci_low"], 100 * r["cdg_ci_high"]
            xerr = [
                [0.0 if math.isnan(lo) else x - lo],
                [0.0 if math.isnan(hi) else hi - x],
            ]
            ax.errorbar([x], [y], xerr=xerr, fmt="o", color="C0", capsize=2, ms=4)
            if not math.isnan(r["random_precision"]):
                ax.plot([100 * r["random_precision"]], [y], "x", color="C1", ms=4)
        ref = [r for r in sel if r["reference"]]
        if ref:
            ax.axvline(100 * ref[0]["cdg_precision"], color="C0", ls="--", lw=1)
        paper = paper_precision(int(size))[0]
        if not math.isnan(paper):
            ax.axvline(100 * paper, color="k", lw=1.5, alpha=0.6)
        ax.set_xlim(0, 100)
        ax.set_xticks([0, 25, 50, 75, 100])
        ax.set_xlabel("generation precision (%)")
        title = f"{size} x {size}, {preset}"
        # two lines: on one, the titles of narrow neighbouring panels run into each other
        ax.set_title(title if math.isnan(paper) else f"{title}\n(paper {100 * paper:.1f} %)", fontsize="medium")
        ax.grid(axis="x", alpha=0.3)
    handles = [
        Line2D([], [], marker="o", color="C0", ls="", label="CDG, 95 % CI"),
        Line2D([], [], marker="x", color="C1", ls="", label="random baffles"),
        Line2D([], [], color="C0", ls="--", lw=1, label="reference reading (CDG)"),
        Line2D([], [], color="k", lw=1.5, alpha=0.6, label="paper (CDG)"),
    ]
    fig.legend(handles=handles, loc="outside upper center", ncols=4, fontsize=8)
    # room between the panels, so that one panel's "100" does not run into the next one's "0"
    fig.get_layout_engine().set(wspace=0.06)  # type: ignore[call-arg, union-attr]
    axes[0].set_yticks(
        range(len(settings)),
        [f"{setting} [{factor}]" for factor, setting in settings],
        fontsize=7,
    )
    axes[0].invert_yaxis()
    return fig


def write_study_report(
    study: StudyConfig,
    out_dir: str | os.PathLike[str],
    report_dir: str | os.PathLike[str],
    command: str,
) -> Path:
    """Write ``report.md``, :data:`CSV_FILE` and :data:`FIGURE_FILE` into ``report_dir`` for the
    readings run so far under ``out_dir``. Returns the markdown's path."""
    revision = code_revision()  # before the report's own files change the checkout
    rows, meta = study_rows(study, out_dir)
    if not rows:
        raise GradbandError(f"{out_dir}: no reading of the study has results yet")
    target = Path(report_dir)
    target.mkdir(parents=True, exist_ok=True)
    # typed by the data dictionary; text cells no spreadsheet reads as a formula
    write_csv(target / CSV_FILE, [csv_row_texts(r) for r in rows], SENSITIVITY_COLUMNS)
    figure = io.BytesIO()  # written atomically, like every other file of the report
    study_figure(rows).savefig(figure, format="png", dpi=110)
    atomic_write_bytes(target / FIGURE_FILE, figure.getvalue())
    path = target / "report.md"
    atomic_write_text(path, study_markdown(study, rows, meta, command, revision))
    return path
