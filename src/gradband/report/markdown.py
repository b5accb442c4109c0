"""``gradband report RUN_DIR``: the answer to "does the paper hold?" for one sweep, as markdown.

Reads ``RUN_DIR/results.sqlite`` (written by :mod:`gradband.experiments.sweep`) through
:mod:`gradband.report.queries` and writes ``RUN_DIR/report.md``, PNG figures
(:mod:`gradband.report.figures`) and CSV tables under ``RUN_DIR/report/``:

- the code revision that wrote the report, and the one the run recorded;
- which maps each size and preset holds, by their indices in the map stream, and every failed
  job with its error (ours: a report merged from pieces says here what it covers);
- clean-training quality per size (share well trained, greedy path / shortest path);
- critic quality per size (beyond the paper): the critic's error against the exact value of the
  agent's own greedy policy, spurious local maxima of the value map CDG reads, and how often
  CDG's descent leaves the start;
- CDG generation precision per size with 95 % confidence intervals, beside the paper's table;
- CDG against random and exhaustive baffles (lift over chance);
- when the run validated CDG-path (ours, beyond the paper: the gradient function fitted to the
  clean greedy path), generation precision per attack side by side with the paper's;
- attack budget curves (ours): success rate against the number of cells an example adds, per
  attack, as a table and a figure;
- the three defences' immune precision, beside the paper's 95.50 / 96.54 / 83.67 %;
- where the run has it, iterated gradient-band training (ours): immune precision and retention
  after each round, beside GB's one round and the paper's 95.50 %;
- where the run has it, straight-baffle certification of the clean agents (ours): maps certified,
  mean immune share, baffles and seconds per map;
- every defence judged on every attack (ours beyond CDG): immune precision against CDG's held-out
  examples, CDG-path's and the certification's successful examples, beside the paper's numbers;
- time per map of gradient-band against traditional training, beside the paper's time table;
- where the run set wall-clock budgets (ours): the stages the clock ended, per job, and the
  agents not well trained at their end, so that the reader sees which figures the budget bounds;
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
import re
import sqlite3
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from gradband.atomic import atomic_write_text
from gradband.escape import csv_row_texts, markdown_cell, markdown_code
from gradband.experiments.store import code_revision
from gradband.report.columns import REPORT_COLUMNS
from gradband.report.figures import budget_figure, distribution_figure, summary_figure
from gradband.report.paper import DEFENCE_NAMES, one_map_readings, paper_precision, paper_seconds, tail_probability
from gradband.report.queries import (
    ATTACK_NAMES,
    ATTACK_SOURCES,
    CLOCK_STAGES,
    DISTRIBUTION_MEASURES,
    JUDGED_ATTACKS,
    OURS,
    STRUCTURED,
    ReportTables,
    RunRevision,
    collect_tables,
    connect,
    defence_table,
    job_counts,
    mean_defined,
    precision_table,
    training_table,
    write_csv,
)

__all__ = [
    "attack_precision_section",
    "attacks_section",
    "budget_section",
    "certification_section",
    "certified_section",
    "clock_section",
    "critic_section",
    "defences_section",
    "distribution_section",
    "failures_section",
    "figures_section",
    "headline",
    "headline_for",
    "headline_markdown",
    "headline_rows",
    "headline_summary",
    "write_report_with_headline",
    "headline_section",
    "headline_table",
    "judgements_section",
    "map_set_markdown",
    "maps_run_section",
    "merge_section",
    "paths_section",
    "report_markdown",
    "revision_line",
    "rounds_section",
    "structure_findings",
    "times_section",
    "title_section",
    "training_section",
    "write_report",
]

Row = dict[str, Any]


def _md(value: object) -> str:
    """A string from the store (a name, a label, error text) as literal Markdown text
    (:func:`gradband.escape.markdown_cell`)."""
    return markdown_cell(str(value))


def _code(value: object) -> str:
    """A string from the store as a code span in prose (:func:`gradband.escape.markdown_code`)."""
    return markdown_code(str(value), table=False)


def _note(note: str) -> str:
    """A merge note (:mod:`gradband.experiments.merge`: text with the sources' paths in backticks)
    as Markdown: each backticked part a code span of its text, the rest literal text."""
    parts = re.split(r"(`[^`]*`)", note)
    return "".join(_code(p[1:-1]) if p.startswith("`") and p.endswith("`") and len(p) > 1 else _md(p) for p in parts)


def _size(size: int) -> str:
    """The N column: a map set's jobs have size 0 (their maps differ in shape), shown as "map set"."""
    return str(size) if size else "map set"


def _pct(x: float | None) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}"


def _fmt_ci(est: float, low: float, high: float) -> str:
    if math.isnan(est):
        return "n/a"
    if math.isnan(low):
        return f"{100 * est:.1f}"
    return f"{100 * est:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def _seconds(x: float) -> str:
    """Seconds per map, ``-`` where there are none (the paper's, of a size it did not run)."""
    return "-" if math.isnan(x) else f"{x:.2f}"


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
        sentence = f"{_md(preset)}: " + "; ".join(parts) + "."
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
            f"| {_md(r['map_uid'])} | {_md(r['file_name'])} | {_md(r['kind'])} | {r['height']} x {r['width']} | {_md(r['endpoints'])} | "
            f"{_md(r['preset'])} | {r['seed']} | {'yes' if r['well_trained'] else 'no'} | {cdg} | {rnd} | {_pct(r['gb_immune'])} |"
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
            f"| {_md(r['kind'])} | {_md(r['preset'])} | {r['entries']} | {r['well_trained']} | {_pct(r['cdg_precision'])} | "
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


def headline_rows(precision: Sequence[Row], defences: Sequence[Row], training: Sequence[Row]) -> list[Row]:
    """The headline's numbers as data, one row per size, preset and density (fractions, NaN where
    there are none): maps and how many were well trained, CDG's mean generation precision and its
    95 % interval, GB's immune precision (fair protocol) and its interval over the maps judged, and
    the paper's two figures. :func:`headline_markdown` prints them; ``--json`` of ``gradband
    sweep``, ``demo`` and ``report`` gives them (:func:`headline_summary`)."""
    prec = {(r["size"], r["preset"], r["density"]): r for r in precision if r["source"] == "cdg"}
    imm = {(r["size"], r["preset"], r["density"]): r for r in defences if r["method"] == "gb"}
    train = {(r["size"], r["preset"], r["density"]): r for r in training}
    rows = []
    for key in sorted(train):
        size, preset, density = key
        p, g, t = prec.get(key), imm.get(key), train[key]
        paper_gen, paper_imm = paper_precision(size)
        rows.append(
            {
                "size": size,
                "preset": preset,
                "density": density,
                "maps": t["maps"],
                "well_trained": t["well_trained"],
                "precision": p["precision"] if p else math.nan,
                "precision_ci_low": p["ci_low"] if p else math.nan,
                "precision_ci_high": p["ci_high"] if p else math.nan,
                "paper_precision": paper_gen,
                "immune_precision": g["immune_fair"] if g else math.nan,
                "immune_ci_low": g["fair_ci_low"] if g else math.nan,
                "immune_ci_high": g["fair_ci_high"] if g else math.nan,
                "maps_judged": g["maps_judged"] if g else 0,
                "paper_immune_precision": paper_imm,
            }
        )
    return rows


def headline_markdown(rows: Sequence[Row]) -> str:
    """The headline table of :func:`headline_rows`' rows, as Markdown."""
    lines = [
        "| N | preset | density | well trained | CDG mean generation precision % [95 % CI] | paper | GB immune precision % [95 % CI] | maps judged | paper |",
        "|---:|---|---:|---:|---|---:|---|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {r['well_trained']}/{r['maps']} | "
            f"{_fmt_ci(r['precision'], r['precision_ci_low'], r['precision_ci_high'])} | "
            f"{_paper_pct(r['paper_precision'])} | "
            f"{_fmt_ci(r['immune_precision'], r['immune_ci_low'], r['immune_ci_high'])} | "
            f"{r['maps_judged']} | {_paper_pct(r['paper_immune_precision'])} |"
        )
    return "\n".join(lines)


def headline_table(precision: Sequence[Row], defences: Sequence[Row], training: Sequence[Row]) -> str:
    """:func:`headline` from the rows of the CDG precision, defence and training tables."""
    return headline_markdown(headline_rows(precision, defences, training))


def _made_by(revision: str | None, version: str | None, resumed: str | None) -> str:
    if revision is None:
        return "records no revision" + (f" (its gradband version: {_md(version)})" if version else "")
    made = f"made by {_code(revision)}"
    if resumed is not None and resumed != revision:
        made += f", last resumed by {_code(resumed)}"
    return made


def revision_line(report_revision: str, run: RunRevision) -> str:
    """The line naming the code revision that wrote the report and the one the run recorded (for
    a merged store, ours: every source, its kind, revision(s) and the jobs it gave)."""
    if run.sources:
        kinds = {"run": "run directory", "export": "exported tables"}
        parts = [
            f"{_code(s.get('source'))} ({kinds.get(str(s.get('kind'))) or _md(s.get('kind'))}"
            + (", compact" if s.get("compact") else "")
            + f", {_md(s.get('jobs'))} jobs; "
            + _made_by(s.get("revision"), s.get("version"), s.get("resumed_revision"))
            + ")"
            for s in run.sources
        ]
        return (
            f"Code: this report was written by {_code(report_revision)} from {len(parts)} merged source(s) "
            f"(ours: `gradband report SOURCE ... --out DIR`): {'; '.join(parts)}."
        )
    if run.revision is not None:
        recorded = f"the run was made by {_code(run.revision)}"
        if run.resumed_revision is not None and run.resumed_revision != run.revision:
            recorded += f" and last resumed by {_code(run.resumed_revision)}"
    else:
        version = f" (its gradband version: {_md(run.version)})" if run.version else ""
        recorded = f"the run's database records no revision{version}"
    return f"Code: this report was written by {_code(report_revision)}; {recorded}."


def title_section(name: str, jobs: dict[str, int], revision: str) -> list[str]:
    """The title, the job counts and the :func:`revision_line`."""
    return [
        f"# gradband report: {_code(name)}",
        "",
        f"Jobs: {jobs.get('done', 0)} done, {jobs.get('failed', 0)} failed. Database: `results.sqlite`; CSV tables in `report/`.",
        "",
        revision,
    ]


def merge_section(run: RunRevision) -> list[str]:
    """A merged store's notes (ours): duplicates copied once, jobs taken from where they are
    done, settings only some sources record. Nothing for a sweep's own store."""
    return ["", *(f"- Merge: {_note(note)}" for note in run.merge_notes)] if run.merge_notes else []


def headline_section(headline_text: str) -> list[str]:
    """The headline table (:func:`headline`) and what its precisions mean."""
    return [
        "",
        "## Headline: generation and immune precision beside the paper",
        "",
        headline_text,
        "",
        "Mean generation precision = the mean over well-trained maps of each map's successful CDG examples / "
        "valid (non-empty, non-blocking) CDG examples, with a 95 % Student-t interval over maps (the paper's "
        "definition: per map, averaged over the maps of a size). Immune precision = share of a map's held-out "
        "valid examples with F_attack = 0 on the retrained agent (fair protocol: all defences judged on the same "
        "test split), mean over the maps judged: the well-trained maps with at least one held-out example (a map "
        "needs two successful CDG examples, one to train on and one to judge). The paper's figures are "
        "consistent with ONE map per size (section \"Per-map distributions against the paper's one-map "
        "figures\"), so the like-with-like comparison is that section's, not this table's.",
        "",
    ]


def maps_run_section(maps_run: Sequence[Row]) -> list[str]:
    """Which maps each group holds and which jobs failed (ours; :func:`maps_run_table`)."""
    if not maps_run:
        return []
    failed = sum(r["jobs_failed"] for r in maps_run)
    lines = [
        "## Maps and jobs per size and preset (ours)",
        "",
        "Map i of a size, density and seed is the same map in every run, so a sweep run in pieces covers "
        "ranges of map indices; the figures above are over these maps (and, for precision, their well-trained "
        "agents). "
        + (
            f"{failed} job(s) failed; each is listed with its error (a traceback's last line), and its maps are in no table."
            if failed
            else "No job failed."
        ),
        "",
        "| N | preset | density | jobs done | jobs failed | maps | map indices | failed jobs |",
        "|---:|---|---:|---:|---:|---:|---|---|",
    ]
    for r in maps_run:
        lines.append(
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {r['jobs_done']} | {r['jobs_failed']} | "
            f"{r['maps']} | {_md(r['map_indices'] or '-')} | {_md(r['failed_jobs'] or '-')} |"
        )
    return [*lines, ""]


def training_section(training: Sequence[Row]) -> list[str]:
    """Clean training quality per size, preset and density."""
    md = [
        "## Clean training quality",
        "",
        "| N | preset | density | maps | well trained | mean path ratio | train s/map |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in training:
        sec = r["train_seconds_per_map"]  # NULL where no agent of the group recorded its time
        md.append(
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {r['maps']} | {r['well_trained']} | "
            f"{(r['mean_path_ratio'] or math.nan):.3f} | {'-' if sec is None else f'{sec:.2f}'} |"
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
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {r['maps']} | {err} | {r['start_error']:.3f} | "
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
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {_md(r['source'])} | {r['maps']} | {r['valid']} | "
            f"{_fmt_ci(r['precision'], r['ci_low'], r['ci_high'])} | {paper_style} | {_pct(r['pooled'])} | {r['blocking']} | {r['empty']} |"
        )
    lift = []
    by = {(r["size"], r["preset"], r["density"], r["source"]): r for r in precision}
    for (size, preset, density, source), r in sorted(by.items()):
        if source == "cdg" and (size, preset, density, "random") in by:
            rnd = by[(size, preset, density, "random")]
            if rnd["pooled"] and not math.isnan(rnd["pooled"]) and rnd["pooled"] > 0:
                lift.append(
                    f"{f'N={size}' if size else 'map set'} {_md(preset)} d={density:g}: CDG pooled {_pct(r['pooled'])} % vs random {_pct(rnd['pooled'])} % (lift x{r['pooled'] / rnd['pooled']:.2f})"
                )
    if lift:
        md += ["", "Lift of CDG over random baffles of the same lengths:", ""] + [f"- {x}" for x in lift]
    return md


def attack_precision_section(precision: Sequence[Row]) -> list[str]:
    """Generation precision per attack side by side (CDG, CDG-path (ours), the baselines) beside
    the paper's CDG; empty unless the run validated an attack of ours (CDG alone: the table above)."""
    sources = [s for s in ATTACK_SOURCES if any(r["source"] == s for r in precision)]
    if not any(s in OURS for s in sources):
        return []
    by = {(r["size"], r["preset"], r["density"], r["source"]): r for r in precision}
    keys = sorted({(r["preset"], r["density"], r["size"]) for r in precision})
    md = [
        "",
        "## Generation precision per attack (CDG-path: ours, beyond the paper)",
        "",
        "CDG-path fits the paper's gradient function to the clean agent's greedy path on the clean map "
        "(`gradband.attack.cdg_path`; `[cdg] path_fit`), then builds the paper's band and baffles unchanged. "
        "Mean per-map precision over well-trained maps with a 95 % Student-t interval; the paper reports CDG only.",
        "",
        "| N | preset | density | " + " | ".join(f"{ATTACK_NAMES.get(s, s)} %" for s in sources) + " | paper (CDG) |",
        "|---:|---|---:|" + "---|" * len(sources) + "---:|",
    ]
    for preset, density, size in keys:
        cells = []
        for s in sources:
            r = by.get((size, preset, density, s))
            cells.append(_fmt_ci(r["precision"], r["ci_low"], r["ci_high"]) if r else "n/a")
        md.append(
            f"| {_size(size)} | {_md(preset)} | {density:g} | "
            + " | ".join(cells)
            + f" | {_paper_pct(paper_precision(size)[0])} |"
        )
    return md


def budget_section(budget: Sequence[Row]) -> list[str]:
    """Attack budget curves (ours): success rate of valid examples against their number of added
    cells k, per attack (:func:`gradband.report.queries.budget_table`)."""
    if not budget:
        return []
    sources = [s for s in ATTACK_SOURCES if any(r["source"] == s for r in budget)]
    by = {(r["preset"], r["density"], r["size"], r["n_cells"], r["source"]): r for r in budget}
    sizes: dict[tuple[str, float], set[Any]] = {}
    for r in budget:
        sizes.setdefault((r["preset"], r["density"]), set()).add(r["size"])
    keys = sorted(
        {
            (r["preset"], r["density"], r["size"], r["n_cells"])
            for r in budget
            # the pooled rows repeat the only size's when there is one
            if r["size"] != "all" or len(sizes[(r["preset"], r["density"])] - {"all"}) > 1
        },
        key=lambda k: (k[0], k[1], math.inf if k[2] == "all" else k[2], k[3]),
    )
    md = [
        "",
        "## Attack budget curves (ours, beyond the paper)",
        "",
        "Success rate (F_attack > 0) of the valid examples that add exactly k cells, pooled over the "
        "well-trained maps, with a 95 % Wilson interval at the effective sample size the spread between maps "
        "gives (examples of one map are correlated; one map alone: no interval) and the number of examples. An example "
        "of k cells is the attack's own example of that length, nothing truncated: CDG's and CDG-path's "
        "baffles are binned by their band cross-section's length, random baffles have CDG's lengths, the "
        "exhaustive segments are 1 .. `exhaustive_max_length` cells. Size `all` pools the sizes (the figure; "
        "listed when a run has several).",
        "",
        "| N | preset | density | k cells | " + " | ".join(ATTACK_NAMES.get(s, s) for s in sources) + " |",
        "|---|---|---:|---:|" + "---|" * len(sources),
    ]
    for preset, density, size, k in keys:
        cells = []
        for s in sources:
            r = by.get((preset, density, size, k, s))
            cells.append(f"{_fmt_ci(r['success_rate'], r['ci_low'], r['ci_high'])} ({r['valid']})" if r else "-")
        md.append(f"| {_size(size)} | {_md(preset)} | {density:g} | {k} | " + " | ".join(cells) + " |")
    return md


def paths_section(paths: Sequence[Row]) -> list[str]:
    """Whether the baffles cross the clean agent's greedy path, and success on and off it."""
    md = [
        "",
        "## Does the baffle cross the clean agent's path?",
        "",
        "Share of valid examples whose baffle covers a cell of the clean agent's greedy path, and the "
        "success rate on and off that path, over the well-trained agents (the maps behind the precision "
        "tables). For a blind agent validated greedily (the default) the answer is known before any rollout: its "
        "greedy move depends on its "
        "position only, so a baffle off its clean path leaves the clean run unchanged (it arrives: F_attack = 0) "
        "and a baffle on it stops the agent at the cell before, where it repeats the same blocked move until "
        'T_max (success). "On the path or nothing" is then a consequence of the observation, and the blind '
        "rows check the implementation, not a finding. A perceptive agent sees the blocked flags of its "
        "neighbours and may walk around a baffle on its path: there the on-path success is measured.",
        "",
        "| N | preset | density | attack | maps | valid | on clean path % | success on path % | success off path % |",
        "|---:|---|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in paths:
        md.append(
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {_md(r['source'])} | {r['maps']} | {r['valid']} | {_pct(r['share_on_path'])} | "
            f"{_pct(r['success_on_path'])} | {_pct(r['success_off_path'])} |"
        )
    return md


def one_map_reading_text() -> str:
    """The paper's table read as one map per size, in one paragraph (from :func:`one_map_readings`)."""
    rows = one_map_readings()
    gen = [r for r in rows if r.successes is not None]
    imm = [r for r in gen if r.immune_numerator is not None]
    p_gen = tail_probability([r.hit_chance for r in rows], len(gen))
    p_imm = tail_probability([r.immune_hit_chance for r in gen], len(imm))
    near = [r for r in rows if r.successes is None and r.generation_gap < 0.0001]
    return (
        f"The paper's generation precisions are exact fractions k / 2(N-1) of ONE map's CDG examples at {len(gen)} "
        f"of its {len(rows)} sizes ("
        + ", ".join(f"{100 * r.generation:.2f} = {r.successes}/{r.examples}" for r in gen)
        + ")"
        + "".join(
            f", and {100 * r.generation:.2f} is {r.nearest_successes}/{r.examples} "
            f"= {100 * r.nearest_successes / r.examples:.3f} to within one unit of its last digit"
            for r in near
        )
        + f"; its GB immune precisions are j / k with the same k at {len(imm)} of them ("
        + ", ".join(f"{100 * r.immune:.2f} = {r.immune_numerator}/{r.successes}" for r in imm)
        + "). Were each figure a mean over 1,000 maps (a two-decimal share, taken as uniform on [90, 100] %), "
        f"so many exact fractions would have probability {p_gen:.0e} and {p_imm:.0e} "
        "(`results/paper-scale/paper_fractions.py`). So the paper's table is consistent with one map per size, "
        "and the like-with-like comparison is that of ONE of our maps with the paper's figure: how our per-map "
        "values are spread, and how often a single random map reaches the paper's figure."
    )


def distribution_section(distribution: Sequence[Row]) -> list[str]:
    """Per-map distributions against the paper's one-map figures (ours; none: no lines)."""
    if not distribution:
        return []
    md = [
        "",
        "## Per-map distributions against the paper's one-map figures (ours)",
        "",
        one_map_reading_text(),
        "",
        "Per size and measure, over the maps behind the report's means (well-trained maps with a valid example; "
        "GB: with a held-out example): "
        + "; ".join(f"**{m}** {what}" for m, (what, _) in DISTRIBUTION_MEASURES.items())
        + ". Quantiles p10 ... p90 (linear interpolation); best: the largest per-map value and its map; at 0: "
        "share of maps with value 0; at or above the paper: maps whose value reaches the paper's figure for the "
        "size (generation for the attacks, GB immune for gb; to its printed rounding), their share being the "
        "chance that one random map of ours gives the paper's figure. Figures: `distribution-*.png`.",
    ]
    for preset, density in sorted({(r["preset"], r["density"]) for r in distribution}):
        md += [
            "",
            f"{_md(preset)}, density {density:g}:",
            "",
            "| N | measure | maps | mean % | p10 | p25 | median | p75 | p90 | best % (map) | at 0 % | at or above the paper: maps (%) | paper % |",
            "|---:|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---|---:|",
        ]
        for r in sorted(
            (r for r in distribution if (r["preset"], r["density"]) == (preset, density)),
            key=lambda r: (r["size"], list(DISTRIBUTION_MEASURES).index(r["measure"])),
        ):
            at = (
                "-"
                if r["at_or_above_paper"] is None
                else f"{r['at_or_above_paper']} ({_pct(r['share_at_or_above_paper'])})"
            )
            md.append(
                f"| {_size(r['size'])} | {_md(r['measure'])} | {r['maps']} | {_pct(r['mean'])} | {_pct(r['p10'])} | "
                f"{_pct(r['p25'])} | {_pct(r['median'])} | {_pct(r['p75'])} | {_pct(r['p90'])} | "
                f"{_pct(r['best'])} ({markdown_code(str(r['best_map']))}) | {_pct(r['share_zero'])} | {at} | {_paper_pct(r['paper'])} |"
            )
    return md + [""]


def defences_section(defences: Sequence[Row]) -> list[str]:
    """The three defences' immune precision beside the paper's."""
    md = [
        "",
        "## Defences (immune precision) beside the paper",
        "",
        "Maps: every map the defence's rows cover; maps judged: those behind the fair immune precision (a "
        "well-trained map with at least one held-out successful CDG example). The other columns are means over "
        "the maps where each is defined.",
        "",
        "| method | N | preset | density | maps | maps judged | immune % fair [95 % CI] | immune % paper protocol | paper | retention % | second-round immune % | s/map |",
        "|---|---|---|---:|---:|---:|---|---|---:|---:|---|---:|",
    ]
    for r in defences:
        md.append(
            f"| {DEFENCE_NAMES.get(r['method']) or _md(r['method'])} | {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {r['maps']} | {r['maps_judged']} | "
            f"{_fmt_ci(r['immune_fair'], r['fair_ci_low'], r['fair_ci_high'])} | {_fmt_ci(r['immune_paper_protocol'], r['paper_ci_low'], r['paper_ci_high'])} | "
            f"{_paper_pct(r['paper'])} | {_pct(r['retention'])} | {_fmt_ci(r['second_round'], r['second_ci_low'], r['second_ci_high'])} | {r['seconds_per_map']:.2f} |"
        )
    return md


def certification_section(certification: Sequence[Row]) -> list[str]:
    """Straight-baffle certification of the clean agents (ours; none: no lines)."""
    if not certification:
        return []
    md = [
        "",
        "## Certification (ours, not in the paper)",
        "",
        "Every well-trained clean agent (whose clean run is sound) against EVERY straight baffle of 1 .. L free "
        "cells (`[certify] max_length`; not the start or the destination), validated with the clean agent as CDG's "
        "examples are (F_attack, eps rule, weights). Certified: no non-blocking baffle succeeds. Immune share = "
        "1 - succeeded / non-blocking baffles, mean over maps with a 95 % Student-t interval. Baffles per map: "
        "all enumerated (blocking ones included). The paper has no such table.",
        "",
        "| N | preset | density | L | maps | certified % | immune share % [95 % CI] | baffles / map | succeeded / map | s/map |",
        "|---:|---|---:|---|---:|---:|---|---:|---:|---:|",
    ]
    for r in certification:
        md.append(
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {_md(r['max_length'])} | {r['maps']} | "
            f"{_pct(r['share_certified'])} | {_fmt_ci(r['immune_share'], r['ci_low'], r['ci_high'])} | "
            f"{r['baffles_per_map']:.1f} | {r['succeeded_per_map']:.1f} | {r['seconds_per_map']:.2f} |"
        )
    return md


def certified_section(certified: Sequence[Row]) -> list[str]:
    """Certified training (ours; none: no lines)."""
    if not certified:
        return []
    md = [
        "",
        "## Certified training (ours, not in the paper)",
        "",
        "Each sound clean agent certified against every straight baffle of 1 .. L cells, retrained on the "
        "baffles that still succeed with the clean map in the mix, certified again, until certified or "
        "`[defence] iterated_rounds` rounds (gradband.defence.certified; L = `[certify] max_length`). The agent "
        "kept is the round with the fewest succeeding baffles whose clean map is solved within path_ratio x BFS. "
        "Impossible: no policy of the observation can be certified on the map (blind agents: a path of cut "
        "cells is missing; docs/paper.md, 'What can be certified'), so it was not retrained.",
        "",
        "| N | preset | density | L | maps | certified before | certified after % | impossible | retained % | "
        "succeeded / map before -> after | rounds / map | s/map |",
        "|---:|---|---:|---|---:|---:|---:|---:|---:|---|---:|---:|",
    ]
    for r in certified:
        md.append(
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {_md(r['max_length'])} | {r['maps']} | "
            f"{r['certified_before']} | {_pct(r['share_certified'])} | {r['impossible']} | {_pct(r['retained'])} | "
            f"{r['succeeded_before_per_map']:.1f} -> {r['succeeded_after_per_map']:.1f} | "
            f"{r['rounds_per_map']:.1f} | {r['seconds_per_map']:.2f} |"
        )
    return md


def judgements_section(judgements: Sequence[Row]) -> list[str]:
    """Every defence judged on every attack (ours beyond CDG), one table per preset and density (none: no lines)."""
    if not judgements:
        return []
    md = [
        "",
        "## Defences judged against the strongest attacks (CDG-path and certified set: ours)",
        "",
        "Immune precision (share of a map's attack examples with F_attack = 0 against the defended agent), mean "
        "over the defended maps with a 95 % Student-t interval, per example set. **CDG**: the held-out test "
        "split of CDG's valid sample space V (the paper's examples; the same numbers as the defences table's "
        "fair column). **CDG-path (ours)**: every valid CDG-path example that succeeded against the clean "
        "agent. **certified set (ours)**: every straight baffle of the certification that succeeded against "
        "the clean agent. All defences retrain on CDG's examples only (the paper's protocol). Retention: the "
        "defended agent is still well trained on the clean map; s/map: the defence's retraining; judging s/map: "
        "the extra judging on every set (ours). gb-iterated's agent is its final round's. The paper's column is "
        "its overall immune precision of the method (on its own CDG examples); none for gb-iterated (ours). "
        "`-`: the run did not make that example set; n/a: no defended map had an example of it.",
    ]
    for preset, density in sorted({(r["preset"], r["density"]) for r in judgements}):
        md += [
            "",
            f"{_md(preset)}, density {density:g}:",
            "",
            "| method | N | maps | CDG immune % [95 % CI] | CDG-path (ours) immune % | certified set (ours) immune % | retention % | s/map | judging s/map | paper |",
            "|---|---|---:|---|---|---|---:|---:|---:|---:|",
        ]
        for r in judgements:
            if (r["preset"], r["density"]) != (preset, density):
                continue
            cells = []
            for attack in JUDGED_ATTACKS:
                if not r[f"judged_{attack}"]:
                    cells.append("-")
                    continue
                cells.append(
                    f"{_fmt_ci(r[f'immune_{attack}'], r[f'ci_low_{attack}'], r[f'ci_high_{attack}'])} "
                    f"({r[f'maps_{attack}']} maps)"
                )
            name = DEFENCE_NAMES.get(r["method"]) or _md(r["method"])
            md.append(
                f"| {name} | {_size(r['size'])} | {r['maps']} | " + " | ".join(cells) + f" | {_pct(r['retention'])} | "
                f"{_seconds(r['seconds_per_map'])} | {_seconds(r['judge_seconds_per_map'])} | {_paper_pct(r['paper'])} |"
            )
    return md


def rounds_section(rounds: Sequence[Row]) -> list[str]:
    """Iterated gradient band (ours) after each round, beside GB's one round and the paper's 95.50 % (none: no lines)."""
    if not rounds:
        return []
    md = [
        "",
        "## Iterated gradient band (ours, not in the paper): immune precision after each round",
        "",
        "Round 1 is the paper's 1:N training; each later round retrains the current agent on ONE train-split "
        "example that still succeeds against it, until the train split is immune or the rounds end "
        "(`defence.iterated_rounds`). A map whose train split became immune keeps its agent in later rounds. "
        "Immune precision is on the held-out test split (never trained on); retention: the agent is still "
        "well trained on the clean map.",
        "",
        "| N | preset | density | round | maps | maps judged | retrained | train examples still succeeding | immune % fair [95 % CI] | retention % | GB (1 round) immune % [95 % CI] | GB retention % | paper GB |",
        "|---:|---|---:|---:|---:|---:|---:|---|---|---:|---|---:|---:|",
    ]
    for r in rounds:
        md.append(
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {r['round']} | {r['maps']} | {r['maps_judged']} | {r['retrained']} | "
            f"{r['train_still_succeeding']} / {r['train_examples']} | {_fmt_ci(r['immune_fair'], r['fair_ci_low'], r['fair_ci_high'])} | "
            f"{_pct(r['retention'])} | {_fmt_ci(r['gb_immune_fair'], r['gb_ci_low'], r['gb_ci_high'])} | "
            f"{_pct(r['gb_retention'])} | {_paper_pct(r['paper_gb'])} |"
        )
    return md


def times_section(defences: Sequence[Row]) -> list[str]:
    """Seconds per map of gradient-band against traditional training, beside the paper's time table.

    One row per size, preset and density where either method ran; a method the run did not
    include reads "not run" (and the ratios "-"); no table at all, but a sentence saying so, when
    neither ran.
    """
    md = ["", "## Time per map: gradient-band vs traditional training", ""]
    dd = {(r["method"], r["size"], r["preset"], r["density"]): r for r in defences if r["size"] != "all"}
    keys = sorted(
        {(size, preset, density) for method, size, preset, density in dd if method in ("gb", "traditional")},
        key=lambda k: (k[1], k[2], k[0]),
    )
    if not keys:
        return md + [
            f"Not run: neither {DEFENCE_NAMES['gb']} nor {DEFENCE_NAMES['traditional']} was among this run's defences."
        ]
    not_run = [DEFENCE_NAMES[m] for m in ("gb", "traditional") if not any(k[0] == m for k in dd)]
    if not_run:
        md += [f"Not run in this sweep: {', '.join(not_run)} (its columns read 'not run').", ""]
    md += [
        "| N | preset | density | ours GB s/map | ours traditional s/map | ours ratio | paper GB s/map | paper traditional s/map | paper ratio |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for size, preset, density in keys:
        g, t = dd.get(("gb", size, preset, density)), dd.get(("traditional", size, preset, density))
        ours = [f"{r['seconds_per_map']:.2f}" if r is not None else "not run" for r in (g, t)]
        ratio = (
            f"{t['seconds_per_map'] / g['seconds_per_map']:.1f}"
            if g is not None and t is not None and g["seconds_per_map"]
            else "-"
        )
        paper_traditional, paper_gb = paper_seconds(int(size))
        paper_ratio = "-" if math.isnan(paper_gb) else f"{paper_traditional / paper_gb:.1f}"
        md.append(
            f"| {_size(size)} | {_md(preset)} | {density:g} | {ours[0]} | {ours[1]} | {ratio} | "
            f"{_seconds(paper_gb)} | {_seconds(paper_traditional)} | {paper_ratio} |"
        )
    return md


def _budget_text(seconds: float | None) -> str:
    return "none" if seconds is None else f"{seconds:g}"


def clock_section(clock: Sequence[Row]) -> list[str]:
    """Where the per-job wall-clock budgets ended a stage (ours; :func:`gradband.report.queries.clock_table`).

    Lists every group and stage with its budget, the jobs that reached it and the longest stage (the
    margin), so that the reader sees which figures the clock bounds; nothing without budgets.
    """
    if not clock:
        return []
    md = ["", "## Wall-clock budgets (ours): where the clock ended a stage", ""]
    kinds: dict[str, set[str]] = {}
    for r in clock:
        kinds.setdefault(CLOCK_STAGES[r["stage"]][0], set()).add(
            "none" if r["budget_seconds"] is None else f"{r['budget_seconds']:g} s"
        )
    budgets = ", ".join(
        f"{kind} {' or '.join(sorted(v))}" for kind, v in sorted(kinds.items(), key=lambda kv: kv[0] != "train")
    )
    reached = [r for r in clock if r["jobs_at_budget"]]
    if not reached:
        md.append(
            f"No job reached its wall-clock budget per job ({budgets}; `[train]` / `[defence] max_seconds`; none: "
            "the jobs ran without one): every clean training and one-round defence ended by its stop rule or "
            "its update cap, so the figures are those the run would give without a budget. The table gives "
            "the margin (the longest stage against its budget)."
        )
    else:
        md.append(
            f"The budgets are per job, all its maps together ({budgets}; `[train]` / `[defence] max_seconds`; "
            "none: the jobs ran without one), so they bind by job size and machine speed. A job at the budget "
            "was stopped by the clock (its stage lasted at least the budget; the stage's seconds include its "
            "set-up), and the figures of its maps measure the budget as well as the method; a group with no "
            "job at the budget has the figures it would have without one."
        )
    md += [
        "",
        "Not well trained: agents that miss the criterion at the stage's end (train: of the agents trained; "
        "a defence: of the maps it defended, the retrained agent that missed its stop rule on its training "
        "maps, the defences table's `well_trained`; whether it still solves the clean map is its retention, "
        "in the defences table). Iterated GB is not listed (every round has its own budget).",
        "",
        "| N | preset | density | stage | jobs | budget s | median s | max s | jobs at budget | maps | not well trained |",
        "|---:|---|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in clock:
        md.append(
            f"| {_size(r['size'])} | {_md(r['preset'])} | {r['density']:g} | {_md(r['stage'])} | {r['jobs']} | "
            f"{_budget_text(r['budget_seconds'])} | {r['median_seconds']:.0f} | {r['max_seconds']:.0f} | "
            f"{r['jobs_at_budget']} | {r['maps']} | {r['not_well_trained']} |"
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
            f"| {_md(r['preset'])} | {_md(r['distance_to'])} | [{r['bin_low']:.2f}, {r['bin_high']:.2f}) | {r['examples']} | {_pct(r['success_rate'])} |"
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
            f"| {_md(r['preset'])} | [{r['band_obstacle_share_low']:.2f}, {r['band_obstacle_share_high']:.2f}) | {r['maps']} | {_pct(r['immune_failure'])} |"
        )
    return md


def figures_section(figures: Sequence[tuple[str, str]]) -> list[str]:
    """Links to the figures (paths relative to the run directory), each with its caption, after a
    line on what they show."""
    legend = (
        "One summary figure per preset and density: generation precision and immune precision against map "
        "size (ours with 95 % intervals as error bars, the paper's figures as grey / faint lines), our "
        "retraining seconds per map, and, on a panel of its own, the paper's seconds per map (an i5-6400 "
        "running a paced Python 2.7 maze: not comparable with ours)."
    )
    lines = ["", "## Figures", "", legend, ""]
    for f, caption in figures:
        lines += [f"![{f}]({f})", "", f"*{caption}*", ""]
    return lines


#: The caption under each kind of figure (its file name's first word), of one preset and density.
FIGURE_CAPTIONS = {
    "summary": "Summary of {group}: generation precision and immune precision (held-out examples, fair protocol) "
    "against map size with 95 % intervals, the paper's figures beside; our and the paper's training seconds "
    "per map. A line breaks at a size without data.",
    "budget": "Attack budget of {group} (ours): success rate of the valid examples against the cells k a baffle "
    "adds, sizes pooled, 95 % clustered Wilson intervals; hollow points rest on fewer than ten valid examples "
    "(their n is written above them); a line breaks at a k without examples.",
    "distribution": "Per-map distributions of {group} (ours): for each map size, the share of maps at or below "
    "each per-map value, with the paper's one-map figures as vertical lines.",
}


# ---------------------------------------------------------------------------------------------
# The report
# ---------------------------------------------------------------------------------------------
def _write_figures(tables: ReportTables, out: Path) -> list[tuple[str, str]]:
    """Draw the figures of each preset and density into ``out``: their paths relative to the run,
    each with its caption (:data:`FIGURE_CAPTIONS`)."""
    from gradband.world.render import save_png

    figs = []
    for preset, density in tables.groups:
        tag = f"{preset}-d{density:g}"
        drawn = [("summary", summary_figure(tables.precision, tables.defences, preset, density))]
        if any(r["preset"] == preset and r["density"] == density for r in tables.budget):
            drawn.append(("budget", budget_figure(tables.budget, preset, density)))
        if any(k[0] == preset and k[1] == density for k in tables.distribution_values):
            drawn.append(("distribution", distribution_figure(tables.distribution_values, preset, density)))
        group = f"{_md(preset)}, density {density:g}"
        for kind, fig in drawn:
            save_png(fig, out / f"{kind}-{tag}.png")
            figs.append((f"{out.name}/{kind}-{tag}.png", FIGURE_CAPTIONS[kind].format(group=group)))
    return figs


def report_markdown(name: str, tables: ReportTables, figures: Sequence[str], revision: str) -> str:
    """The text of ``report.md`` for the run called ``name``, written by code at ``revision``."""
    md = title_section(name, tables.jobs, revision_line(revision, tables.revision))
    md += merge_section(tables.revision)
    md += headline_section(headline_table(tables.precision, tables.defences, tables.training))
    md += distribution_section(tables.distribution)
    md += maps_run_section(tables.maps_run)
    md += training_section(tables.training)
    md += critic_section(tables.critic)
    md += attacks_section(tables.precision)
    md += attack_precision_section(tables.precision)
    md += budget_section(tables.budget)
    md += paths_section(tables.paths)
    md += defences_section(tables.defences)
    md += rounds_section(tables.rounds)
    md += certification_section(tables.certification)
    md += certified_section(tables.certified)
    md += judgements_section(tables.judgements)
    md += times_section(tables.defences)
    md += clock_section(tables.clock)
    md += failures_section(tables.failure_distance, tables.failure_band)
    md += map_set_markdown(tables.per_map, tables.per_kind)
    md += figures_section(figures)
    return "\n".join(md) + "\n"


def write_report(run_dir: str | os.PathLike[str], name: str | None = None) -> Path:
    """Write ``report.md``, figures and CSV tables for a run; returns the report's path. ``name``:
    the run's name in the title (default: the directory's name)."""
    return write_report_with_headline(run_dir, name)[0]


def write_report_with_headline(run_dir: str | os.PathLike[str], name: str | None = None) -> tuple[Path, Row]:
    """:func:`write_report`, and the run's :func:`headline_summary` from the tables the report
    read (not a second pass over the store)."""
    run_dir = Path(run_dir)
    title = name or run_dir.name
    con = connect(run_dir)
    try:
        tables = collect_tables(con)
    finally:
        con.close()
    out = run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    for name, rows in tables.csv_tables().items():
        # every table, typed by the data dictionary; text cells no spreadsheet reads as a formula
        write_csv(out / f"{name}.csv", [csv_row_texts(r) for r in rows], REPORT_COLUMNS[name])
    figures = _write_figures(tables, out)
    path = run_dir / "report.md"
    atomic_write_text(path, report_markdown(title, tables, figures, code_revision()))
    return path, _headline(tables.jobs, tables.precision, tables.defences, tables.training)


def _headline(
    counts: Mapping[str, int], precision: Sequence[Row], defences: Sequence[Row], training: Sequence[Row]
) -> Row:
    return {
        "jobs": {"done": counts.get("done", 0), "failed": counts.get("failed", 0)},
        "headline": headline_rows(precision, defences, training),
    }


def headline_summary(run_dir: str | os.PathLike[str]) -> Row:
    """What ``--json`` of ``sweep``, ``demo`` and ``report`` says of the run in ``run_dir``, read
    through one connection: ``jobs`` (done and failed, :func:`~gradband.report.queries.job_counts`)
    and ``headline`` (:func:`headline_rows`)."""
    con = connect(Path(run_dir))
    try:
        return _headline(job_counts(con), precision_table(con, "cdg"), defence_table(con), training_table(con))
    finally:
        con.close()


def headline_for(run_dir: str | os.PathLike[str]) -> str:
    """:func:`headline` of the run in ``run_dir``."""
    return headline_markdown(headline_summary(run_dir)["headline"])
