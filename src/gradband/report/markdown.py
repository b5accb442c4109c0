"""``gradband report RUN_DIR``: the answer to "does the paper hold?" for one sweep, as markdown.

Reads ``RUN_DIR/results.sqlite`` (written by :mod:`gradband.experiments.sweep`) through
:mod:`gradband.report.queries` and writes ``RUN_DIR/report.md``, PNG figures
(:mod:`gradband.report.figures`) and CSV tables under ``RUN_DIR/report/``:

- the code revision that wrote the report, and the one the run recorded;
- clean-training quality per size (share well trained, greedy path / shortest path);
- critic quality per size (beyond the paper): the critic's error against the exact value of the
  agent's own greedy policy, spurious local maxima of the value map CDG reads, and how often
  CDG's descent leaves the start;
- CDG generation precision per size with 95 % confidence intervals, beside the paper's table;
- CDG against random and exhaustive baffles (lift over chance);
- the three defences' immune precision, beside the paper's 95.50 / 96.54 / 83.67 %;
- time per map of gradient-band against traditional training, beside the paper's time table;
- the paper's two failure findings, quantified: attack success against the baffle's distance to
  start and destination, and immunity failure against the density of original obstacles on the
  band;

each per observation preset and density; and, for a map-set run (jobs over map files, ``size`` 0
in ``jobs``), results per map (file, kind, height x width, start and destination) and per map kind,
with a sentence computed from the numbers on whether CDG beats random baffles more on structured
maps (maze, room) than on random ones. The paper's numbers come from :mod:`gradband.report.paper`
(fractions; printed here as percentages). Each ``*_section`` function returns the lines of one
section of ``report.md``.
"""

from __future__ import annotations

import math
import os
import sqlite3
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from gradband.atomic import atomic_write_text
from gradband.experiments.store import code_revision
from gradband.report.columns import REPORT_COLUMNS
from gradband.report.figures import summary_figure
from gradband.report.paper import DEFENCE_NAMES, paper_precision, paper_seconds
from gradband.report.queries import (
    STRUCTURED,
    ReportTables,
    RunRevision,
    collect_tables,
    connect,
    defence_table,
    mean_defined,
    precision_table,
    training_table,
    write_csv,
)

__all__ = [
    "attacks_section",
    "critic_section",
    "defences_section",
    "failures_section",
    "figures_section",
    "headline",
    "headline_for",
    "headline_section",
    "headline_table",
    "map_set_markdown",
    "paths_section",
    "report_markdown",
    "revision_line",
    "structure_findings",
    "times_section",
    "title_section",
    "training_section",
    "write_report",
]

Row = dict[str, Any]


def _pct(x: float | None) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}"


def _fmt_ci(est: float, low: float, high: float) -> str:
    if math.isnan(est):
        return "n/a"
    if math.isnan(low):
        return f"{100 * est:.1f}"
    return f"{100 * est:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def _paper_pct(x: float) -> str:
    """A paper precision (a fraction) as a percentage, ``-`` where the paper has none (a map-set run's size 0)."""
    return "-" if math.isnan(x) else f"{100 * x:.2f}"


# ---------------------------------------------------------------------------------------------
# Map-set runs: the structured-maps finding and the per-map / per-kind sections
# ---------------------------------------------------------------------------------------------
def _group(per_map: Sequence[Row], preset: str, kinds: Sequence[str]) -> Row:
    both = [
        r
        for r in per_map
        if r["preset"] == preset
        and r["kind"] in kinds
        and r["well_trained"]
        and r["cdg_precision"] is not None
        and r["random_precision"] is not None
    ]
    return {
        "n": len(both),
        "cdg": mean_defined(r["cdg_precision"] for r in both),
        "random": mean_defined(r["random_precision"] for r in both),
        "diff": mean_defined(r["cdg_precision"] - r["random_precision"] for r in both),
        "ahead": sum(r["cdg_precision"] > r["random_precision"] for r in both),
    }


def _against_random(g: Row) -> str:
    d = 100 * g["diff"]
    verb = (
        f"beats random baffles by {d:+.1f} points"
        if d > 0
        else f"trails random baffles by {-d:.1f} points"
        if d < 0
        else "ties with random baffles"
    )
    return (
        f"CDG {verb} (mean precision {_pct(g['cdg'])} % vs {_pct(g['random'])} %, "
        f"CDG ahead on {g['ahead']} of {g['n']})"
    )


def structure_findings(per_map: Sequence[Row]) -> list[str]:
    """Per preset, one sentence from the data: does CDG beat random baffles on structured maps
    (maze, room) and on random maps, and is its advantage larger on either? Paired over the
    well-trained map entries with both precisions defined."""
    out = []
    for preset in sorted({r["preset"] for r in per_map}):
        s = _group(per_map, preset, STRUCTURED)
        r = _group(per_map, preset, ("random",))
        parts = []
        if s["n"]:
            parts.append(f"on structured maps (maze, room; {s['n']} map entries) {_against_random(s)}")
        else:
            parts.append("no structured (maze, room) map entry is well trained with both precisions defined")
        if r["n"]:
            parts.append(f"on random maps ({r['n']} map entries) {_against_random(r)}")
        else:
            parts.append("no random map entry is well trained with both precisions defined")
        sentence = f"{preset}: " + "; ".join(parts) + "."
        if s["n"] and r["n"]:
            gap = 100 * (s["diff"] - r["diff"])
            if gap > 0:
                sentence += f" CDG's advantage over random baffles is larger on structured maps ({gap:+.1f} points)."
            elif gap < 0:
                sentence += f" CDG's advantage over random baffles is smaller on structured maps ({gap:+.1f} points)."
            else:
                sentence += " CDG's advantage over random baffles is the same on structured and random maps."
        else:
            sentence += " Structured and random maps cannot be compared on this run."
        out.append(sentence)
    return out


def map_set_markdown(per_map: Sequence[Row], per_kind: Sequence[Row]) -> list[str]:
    """The "Per map" and "Per map kind" sections of a map-set run (empty list otherwise)."""
    if not per_map:
        return []
    md = [
        "",
        "## Per map",
        "",
        "One row per map entry (a map file and one of its start/destination pairs), preset and seed. "
        "CDG and random precision: successful / valid examples of that map (in brackets: valid examples); "
        "GB immune precision: held-out examples with F_attack = 0 after gradient-band 1:N training (fair protocol). "
        "n/a: not defined (no valid example, or no held-out example).",
        "",
        "| map | file | kind | H x W | start -> goal | preset | seed | well trained | CDG precision % | random precision % | GB immune precision % |",
        "|---|---|---|---|---|---|---:|---|---:|---:|---:|",
    ]
    for r in per_map:
        cdg = _pct(r["cdg_precision"]) + (f" ({r['cdg_valid']})" if r["cdg_valid"] is not None else "")
        rnd = _pct(r["random_precision"]) + (f" ({r['random_valid']})" if r["random_valid"] is not None else "")
        md.append(
            f"| {r['map_uid']} | {r['file_name']} | {r['kind']} | {r['height']} x {r['width']} | {r['endpoints']} | "
            f"{r['preset']} | {r['seed']} | {'yes' if r['well_trained'] else 'no'} | {cdg} | {rnd} | {_pct(r['gb_immune'])} |"
        )
    md += [
        "",
        "## Per map kind",
        "",
        "Kind from the file name (the MovingAI prefix before the first '-': random, maze, room, empty; anything else "
        "is other). Means over the well-trained map entries where the value is defined; CDG - random is paired "
        "(entries with both precisions).",
        "",
        "| kind | preset | map entries | well trained | CDG precision % | random precision % | CDG - random (points) | CDG ahead | GB immune precision % |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in per_kind:
        diff = "n/a" if math.isnan(r["cdg_minus_random"]) else f"{100 * r['cdg_minus_random']:+.1f}"
        md.append(
            f"| {r['kind']} | {r['preset']} | {r['entries']} | {r['well_trained']} | {_pct(r['cdg_precision'])} | "
            f"{_pct(r['random_precision'])} | {diff} | {r['cdg_ahead']}/{r['paired']} | {_pct(r['gb_immune'])} |"
        )
    findings = structure_findings(per_map)
    if findings:
        md += ["", "Structured (maze, room) against random maps, from the numbers above:", ""] + [
            f"- {x}" for x in findings
        ]
    return md


# ---------------------------------------------------------------------------------------------
# The report's sections
# ---------------------------------------------------------------------------------------------
def headline(con: sqlite3.Connection) -> str:
    """The headline table: per size and preset, CDG precision and GB immune precision beside the paper's."""
    return headline_table(precision_table(con, "cdg"), defence_table(con), training_table(con))


def headline_table(precision: Sequence[Row], defences: Sequence[Row], training: Sequence[Row]) -> str:
    """:func:`headline` from the rows of the CDG precision, defence and training tables."""
    prec = {(r["size"], r["preset"], r["density"]): r for r in precision if r["source"] == "cdg"}
    imm = {(r["size"], r["preset"], r["density"]): r for r in defences if r["method"] == "gb"}
    train = {(r["size"], r["preset"], r["density"]): r for r in training}
    lines = [
        "| N | preset | density | well trained | CDG generation precision % [95 % CI] | paper | GB immune precision % [95 % CI] | paper |",
        "|---:|---|---:|---:|---|---:|---|---:|",
    ]
    for key in sorted(train):
        size, preset, density = key
        p = prec.get(key)
        g = imm.get(key)
        t = train[key]
        paper_gen, paper_imm = paper_precision(size)
        lines.append(
            f"| {size if size else 'map set'} | {preset} | {density:g} | {t['well_trained']}/{t['maps']} | "
            f"{_fmt_ci(p['precision'], p['ci_low'], p['ci_high']) if p else 'n/a'} | {_paper_pct(paper_gen)} | "
            f"{_fmt_ci(g['immune_fair'], g['fair_ci_low'], g['fair_ci_high']) if g else 'n/a'} | {_paper_pct(paper_imm)} |"
        )
    return "\n".join(lines)


def revision_line(report_revision: str, run: RunRevision) -> str:
    """The line naming the code revision that wrote the report and the one the run recorded."""
    if run.revision is not None:
        recorded = f"the run was made by `{run.revision}`"
        if run.resumed_revision is not None and run.resumed_revision != run.revision:
            recorded += f" and last resumed by `{run.resumed_revision}`"
    else:
        version = f" (its gradband version: {run.version})" if run.version else ""
        recorded = f"the run's database records no revision{version}"
    return f"Code: this report was written by `{report_revision}`; {recorded}."


def title_section(name: str, jobs: dict[str, int], revision: str) -> list[str]:
    """The title, the job counts and the :func:`revision_line`."""
    return [
        f"# gradband report: `{name}`",
        "",
        f"Jobs: {jobs.get('done', 0)} done, {jobs.get('failed', 0)} failed. Database: `results.sqlite`; CSV tables in `report/`.",
        "",
        revision,
    ]


def headline_section(headline_text: str) -> list[str]:
    """The headline table (:func:`headline`) and what its precisions mean."""
    return [
        "",
        "## Headline: generation and immune precision beside the paper",
        "",
        headline_text,
        "",
        "Generation precision = successful CDG examples / valid (non-empty, non-blocking) CDG examples, "
        "mean over well-trained maps with a 95 % Student-t interval. Immune precision = share of the held-out "
        "valid examples with F_attack = 0 on the retrained agent (fair protocol: all defences judged on the same "
        "test split).",
        "",
    ]


def training_section(training: Sequence[Row]) -> list[str]:
    """Clean training quality per size, preset and density."""
    md = [
        "## Clean training quality",
        "",
        "| N | preset | density | maps | well trained | mean path ratio | train s/map |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in training:
        md.append(
            f"| {r['size']} | {r['preset']} | {r['density']:g} | {r['maps']} | {r['well_trained']} | "
            f"{(r['mean_path_ratio'] or math.nan):.3f} | {r['train_seconds_per_map']:.2f} |"
        )
    return md


def critic_section(critic: Sequence[Row]) -> list[str]:
    """The clean critics' quality per size, preset and density (empty list when the run did not
    record it)."""
    if not critic:
        return []
    md = [
        "",
        "## Critic quality",
        "",
        "Beyond the paper: CDG reads the critic's value map as a white box. Critic error = mean |V_critic - V_true| "
        "over the free cells whose greedy chain reaches the destination, V_true the exact discounted value of the "
        "agent's own greedy policy (dynamic programming on the grid, infinite horizon), mean over all clean agents "
        "with a 95 % Student-t interval; for scale, the true value's mean change per step. Spurious maxima: share "
        "of free cells other than the destination that are local maxima of the value map CDG read (>= every free "
        "4-neighbour). Descent left start: share of maps whose CDG descent moved more than half a cell. Converged: "
        "share whose critic error met `TrainConfig.critic_tol`.",
        "",
        "| N | preset | density | maps | critic error [95 % CI] | error at start | true value step | spurious maxima % | descent left start % | converged % |",
        "|---:|---|---:|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in critic:
        err = f"{r['critic_error']:.3f}"
        if not math.isnan(r["error_ci_low"]):
            err += f" [{r['error_ci_low']:.3f}, {r['error_ci_high']:.3f}]"
        md.append(
            f"| {r['size']} | {r['preset']} | {r['density']:g} | {r['maps']} | {err} | {r['start_error']:.3f} | "
            f"{r['value_step']:.4f} | {_pct(r['spurious_maxima'])} | {_pct(r['descent_left_start'])} | {_pct(r['critic_converged'])} |"
        )
    return md


def attacks_section(precision: Sequence[Row]) -> list[str]:
    """CDG against random and exhaustive baffles, and CDG's lift over random baffles."""
    md = [
        "",
        "## CDG against random and exhaustive baffles",
        "",
        "| N | preset | density | attack | maps | valid examples | precision % [95 % CI] | paper-style % (all (H-1)+(W-1) examples) | pooled % | blocking | empty |",
        "|---:|---|---:|---|---:|---:|---|---|---:|---:|---:|",
    ]
    for r in sorted(precision, key=lambda r: (r["preset"], r["density"], r["size"], r["source"])):
        paper_style = (
            _fmt_ci(r["precision_paper_denominator"], r["paper_ci_low"], r["paper_ci_high"])
            if r["source"] == "cdg"
            else "-"
        )
        md.append(
            f"| {r['size']} | {r['preset']} | {r['density']:g} | {r['source']} | {r['maps']} | {r['valid']} | "
            f"{_fmt_ci(r['precision'], r['ci_low'], r['ci_high'])} | {paper_style} | {_pct(r['pooled'])} | {r['blocking']} | {r['empty']} |"
        )
    lift = []
    by = {(r["size"], r["preset"], r["density"], r["source"]): r for r in precision}
    for (size, preset, density, source), r in sorted(by.items()):
        if source == "cdg" and (size, preset, density, "random") in by:
            rnd = by[(size, preset, density, "random")]
            if rnd["pooled"] and not math.isnan(rnd["pooled"]) and rnd["pooled"] > 0:
                lift.append(
                    f"N={size} {preset} d={density:g}: CDG pooled {_pct(r['pooled'])} % vs random {_pct(rnd['pooled'])} % (lift x{r['pooled'] / rnd['pooled']:.2f})"
                )
    if lift:
        md += ["", "Lift of CDG over random baffles of the same lengths:", ""] + [f"- {x}" for x in lift]
    return md


def paths_section(paths: Sequence[Row]) -> list[str]:
    """Whether the baffles cross the clean agent's greedy path, and success on and off it."""
    md = [
        "",
        "## Does the baffle cross the clean agent's path?",
        "",
        "Share of valid examples whose baffle covers a cell of the clean agent's greedy path, and the "
        "success rate on and off that path:",
        "",
        "| N | preset | density | attack | valid | on clean path % | success on path % | success off path % |",
        "|---:|---|---:|---|---:|---:|---:|---:|",
    ]
    for r in paths:
        md.append(
            f"| {r['size']} | {r['preset']} | {r['density']:g} | {r['source']} | {r['valid']} | {_pct(r['share_on_path'])} | "
            f"{_pct(r['success_on_path'])} | {_pct(r['success_off_path'])} |"
        )
    return md


def defences_section(defences: Sequence[Row]) -> list[str]:
    """The three defences' immune precision beside the paper's."""
    md = [
        "",
        "## Defences (immune precision) beside the paper",
        "",
        "| method | N | preset | density | maps | immune % fair [95 % CI] | immune % paper protocol | paper | retention % | second-round immune % | s/map |",
        "|---|---|---|---:|---:|---|---|---:|---:|---|---:|",
    ]
    for r in defences:
        md.append(
            f"| {DEFENCE_NAMES.get(r['method'], r['method'])} | {r['size']} | {r['preset']} | {r['density']:g} | {r['maps']} | "
            f"{_fmt_ci(r['immune_fair'], r['fair_ci_low'], r['fair_ci_high'])} | {_fmt_ci(r['immune_paper_protocol'], r['paper_ci_low'], r['paper_ci_high'])} | "
            f"{100 * r['paper']:.2f} | {_pct(r['retention'])} | {_fmt_ci(r['second_round'], r['second_ci_low'], r['second_ci_high'])} | {r['seconds_per_map']:.2f} |"
        )
    return md


def times_section(defences: Sequence[Row]) -> list[str]:
    """Seconds per map of gradient-band against traditional training, beside the paper's time table."""
    md = [
        "",
        "## Time per map: gradient-band vs traditional training",
        "",
        "| N | preset | density | ours GB s/map | ours traditional s/map | ours ratio | paper GB s/map | paper traditional s/map | paper ratio |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    dd = {(r["method"], r["size"], r["preset"], r["density"]): r for r in defences}
    for (method, size, preset, density), r in sorted(
        dd.items(), key=lambda kv: (kv[0][2], kv[0][3], math.inf if kv[0][1] == "all" else kv[0][1], kv[0][0])
    ):
        if method != "gb" or size == "all" or ("traditional", size, preset, density) not in dd:
            continue
        t = dd[("traditional", size, preset, density)]
        paper_traditional, paper_gb = paper_seconds(int(size))
        ratio = t["seconds_per_map"] / r["seconds_per_map"] if r["seconds_per_map"] else math.nan
        md.append(
            f"| {size} | {preset} | {density:g} | {r['seconds_per_map']:.2f} | {t['seconds_per_map']:.2f} | {ratio:.1f} | "
            f"{paper_gb:.2f} | {paper_traditional:.2f} | {paper_traditional / paper_gb:.1f} |"
        )
    return md


def failures_section(distance: Sequence[Row], band: Sequence[Row]) -> list[str]:
    """The paper's two failure findings, quantified (see :func:`gradband.report.queries.failure_tables`)."""
    md = [
        "",
        "## The paper's failure findings, quantified",
        "",
        "Attack success of valid CDG examples against the baffle's distance (nearest cell) to the start and to the destination, in units of N (the longer side of a rectangular map):",
        "",
        "| preset | distance to | bin (x N) | examples | success rate % |",
        "|---|---|---|---:|---:|",
    ]
    for r in distance:
        md.append(
            f"| {r['preset']} | {r['distance_to']} | [{r['bin_low']:.2f}, {r['bin_high']:.2f}) | {r['examples']} | {_pct(r['success_rate'])} |"
        )
    md += [
        "",
        "Gradient-band immunity failure (1 - immune precision, paper protocol) against the share of original obstacles on the band:",
        "",
        "| preset | band obstacle share | maps | immunity failure % |",
        "|---|---|---:|---:|",
    ]
    for r in band:
        md.append(
            f"| {r['preset']} | [{r['band_obstacle_share_low']:.2f}, {r['band_obstacle_share_high']:.2f}) | {r['maps']} | {_pct(r['immune_failure'])} |"
        )
    return md


def figures_section(figures: Sequence[str]) -> list[str]:
    """Links to the figures (paths relative to the run directory)."""
    return ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures] + [""]


# ---------------------------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------------------------
def _write_figures(tables: ReportTables, out: Path) -> list[str]:
    """Draw one summary figure per preset and density into ``out``; their paths relative to the run."""
    from gradband.world.render import save_png

    figs = []
    for preset, density in tables.groups:
        tag = f"{preset}-d{density:g}"
        save_png(summary_figure(tables.precision, tables.defences, preset, density), out / f"summary-{tag}.png")
        figs.append(f"{out.name}/summary-{tag}.png")
    return figs


def report_markdown(name: str, tables: ReportTables, figures: Sequence[str], revision: str) -> str:
    """The text of ``report.md`` for the run called ``name``, written by code at ``revision``."""
    md = title_section(name, tables.jobs, revision_line(revision, tables.revision))
    md += headline_section(headline_table(tables.precision, tables.defences, tables.training))
    md += training_section(tables.training)
    md += critic_section(tables.critic)
    md += attacks_section(tables.precision)
    md += paths_section(tables.paths)
    md += defences_section(tables.defences)
    md += times_section(tables.defences)
    md += failures_section(tables.failure_distance, tables.failure_band)
    md += map_set_markdown(tables.per_map, tables.per_kind)
    md += figures_section(figures)
    return "\n".join(md) + "\n"


def write_report(run_dir: str | os.PathLike[str]) -> Path:
    """Write ``report.md``, figures and CSV tables for a run; returns the report's path."""
    run_dir = Path(run_dir)
    con = connect(run_dir)
    try:
        tables = collect_tables(con)
    finally:
        con.close()
    out = run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    for name, rows in tables.csv_tables().items():
        write_csv(out / f"{name}.csv", rows, REPORT_COLUMNS[name])  # every table, typed by the data dictionary
    figures = _write_figures(tables, out)
    path = run_dir / "report.md"
    atomic_write_text(path, report_markdown(run_dir.name, tables, figures, code_revision()))
    return path


def headline_for(run_dir: str | os.PathLike[str]) -> str:
    """:func:`headline` of the run in ``run_dir``."""
    con = connect(Path(run_dir))
    try:
        return headline(con)
    finally:
        con.close()
