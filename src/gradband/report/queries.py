"""The report's data: a sweep's ``results.sqlite`` -> plain table rows (lists of dicts).

Each ``*_table`` function runs its SQL on a read-only connection (:func:`connect`) and returns
one dict per row, with the paper's number beside ours where there is one
(:mod:`gradband.report.paper`); :func:`write_csv` writes such rows as CSV. No text, no figures:
:mod:`gradband.report.markdown` writes the report, :mod:`gradband.report.figures` draws.

Confidence intervals are Student-t intervals over maps (:func:`gradband.stats.t_interval`), as
the paper averages per-map precisions.
"""

from __future__ import annotations

import io
import json
import math
import sqlite3
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gradband.atomic import atomic_write_text
from gradband.errors import GradbandError
from gradband.escape import csv_writer
from gradband.experiments.columns import ColumnDoc, csv_cell
from gradband.experiments.store import open_reader
from gradband.report.paper import DEFENCE_IMMUNE_PRECISION, paper_precision
from gradband.stats import clustered_wilson_interval, mean_defined, t_interval

__all__ = [
    "ATTACK_NAMES",
    "ATTACK_SOURCES",
    "CLOCK_STAGES",
    "DISTRIBUTION_MEASURES",
    "DISTRIBUTION_QUANTILES",
    "JUDGED_ATTACKS",
    "KIND_ORDER",
    "OURS",
    "STRUCTURED",
    "ReportTables",
    "RunRevision",
    "budget_table",
    "certification_table",
    "certified_table",
    "clock_table",
    "collect_tables",
    "connect",
    "critic_table",
    "defence_table",
    "distribution_table",
    "distribution_values",
    "failure_tables",
    "groups",
    "index_ranges",
    "is_map_set_run",
    "job_counts",
    "judgement_table",
    "job_seconds",
    "maps_run_table",
    "mean_defined",
    "path_table",
    "per_kind_table",
    "per_map_table",
    "precision_table",
    "round_table",
    "run_revision",
    "training_table",
    "write_csv",
]

#: The attacks of a run's ``attacks`` table, in the order the report lists them.
ATTACK_SOURCES: tuple[str, ...] = ("cdg", "cdg-path", "random", "exhaustive")
#: The attacks that are ours, beyond the paper (labelled so in the report).
OURS: frozenset[str] = frozenset({"cdg-path"})
#: How the report's tables and figures name each attack.
ATTACK_NAMES: dict[str, str] = {
    "cdg": "CDG",
    "cdg-path": "CDG-path (ours)",
    "random": "random baffles",
    "exhaustive": "exhaustive segments",
}

Row = dict[str, Any]


def connect(run_dir: Path) -> sqlite3.Connection:
    """A query-only connection to ``run_dir/results.sqlite`` (rows as :class:`sqlite3.Row`);
    close it when done.

    The store is in WAL mode: a reader needs the ``-wal`` and ``-shm`` files beside it, and a
    ``mode=ro`` connection, which SQLite does not let checkpoint, left them behind after the
    report. This one is opened read-write (read-only where the file is write-protected) with
    ``PRAGMA query_only``, so it writes nothing, and when it is the database's last connection
    its close checkpoints and removes both files, as the sweep's own close does. A sweep writing
    meanwhile is read consistently (WAL snapshot) and removes them itself when it ends.

    The store is input (:mod:`gradband.experiments.store`, "A store is input too"): its tables
    are checked to be the store's plain tables, every value is checked for its type and valid
    values before any query reads it, and every query on the connection is stopped after
    :data:`~gradband.experiments.store.QUERY_TIMEOUT` seconds
    (:func:`gradband.experiments.store.open_reader`).

    Raises :class:`~gradband.errors.GradbandError` when there is no database or it is not a
    gradband results database (a :class:`~gradband.experiments.store.StoreError` naming the
    file, and the table, column and row of a bad value).
    """
    db = run_dir / "results.sqlite"
    if not db.is_file():
        raise GradbandError(f"{db}: no results database (run 'gradband sweep' first)")
    con, _ = open_reader(db)
    con.row_factory = sqlite3.Row
    return con


def _rows(con: sqlite3.Connection, sql: str, params: Sequence[Any] = ()) -> list[sqlite3.Row]:
    return con.execute(sql, params).fetchall()


def _ci(values: Iterable[float | None]) -> tuple[float, float, float, int]:
    iv = t_interval([math.nan if v is None else float(v) for v in values])
    return iv.estimate, iv.low, iv.high, iv.n


def groups(con: sqlite3.Connection) -> list[tuple[str, float]]:
    """The ``(preset, density)`` pairs of the finished jobs, sorted."""
    return [
        (r["preset"], r["density"])
        for r in _rows(con, "SELECT DISTINCT preset, density FROM jobs WHERE status='done' ORDER BY preset, density")
    ]


def _sizes(con: sqlite3.Connection) -> list[int]:
    return [int(r["size"]) for r in _rows(con, "SELECT DISTINCT size FROM jobs WHERE status='done' ORDER BY size")]


def _per_group(con: sqlite3.Connection, sql: str) -> Iterator[tuple[str, float, int, list[sqlite3.Row]]]:
    """``(preset, density, size, rows)`` for every finished group and size where ``sql`` (with
    the parameters preset, density, size, in that order) returns rows."""
    for preset, density in groups(con):
        for size in _sizes(con):
            rs = _rows(con, sql, (preset, density, size))
            if rs:
                yield preset, density, size, rs


def training_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Per size, preset, density: maps, how many are well trained, their mean greedy path /
    shortest path ratio and the mean training seconds per map."""
    out = []
    for r in _rows(
        con,
        """SELECT j.size, j.preset, j.density, COUNT(*) AS maps, SUM(a.well_trained) AS trained,
                  AVG(CASE WHEN a.well_trained=1 THEN a.path_ratio END) AS ratio, AVG(a.train_seconds) AS sec
           FROM agents a JOIN jobs j USING(job_id) WHERE j.status='done'
           GROUP BY j.size, j.preset, j.density ORDER BY j.preset, j.density, j.size""",
    ):
        out.append(
            {
                "size": r["size"],
                "preset": r["preset"],
                "density": r["density"],
                "maps": r["maps"],
                "well_trained": r["trained"],
                "share_well_trained": r["trained"] / r["maps"],
                "mean_path_ratio": r["ratio"],
                "train_seconds_per_map": r["sec"],
            }
        )
    return out


def critic_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Per size, preset, density: the clean critics' quality (:mod:`gradband.agents.critic_quality`,
    beyond the paper) over all clean agents: mean critic error against the exact value of the
    agent's greedy policy with its 95 % CI (Student-t over maps, unclipped), the error at the
    start cell, the true value's change per step, the share of spurious local maxima of the value
    map CDG read, the share of maps whose CDG descent left the start, the share whose critic met
    ``TrainConfig.critic_tol``. Empty for a store written before these columns were recorded;
    agents without them (rows of an older run resumed) are left out."""
    cols = {r[1] for r in con.execute("PRAGMA table_info(agents)")}
    if "critic_error" not in cols:
        return []
    out = []
    for preset, density in groups(con):
        for size in _sizes(con):
            rs = _rows(
                con,
                """SELECT a.critic_error, a.critic_start_error, a.value_step, a.spurious_maxima,
                          a.descent_left_start, a.critic_converged, a.well_trained
                   FROM agents a JOIN jobs j USING(job_id)
                   WHERE j.status='done' AND j.preset=? AND j.density=? AND j.size=? AND a.critic_error IS NOT NULL""",
                (preset, density, size),
            )
            if not rs:
                continue
            iv = t_interval([float(r["critic_error"]) for r in rs], clip=None)
            out.append(
                {
                    "size": size,
                    "preset": preset,
                    "density": density,
                    "maps": len(rs),
                    "well_trained": sum(int(r["well_trained"] or 0) for r in rs),
                    "critic_error": iv.estimate,
                    "error_ci_low": iv.low,
                    "error_ci_high": iv.high,
                    "start_error": mean_defined(r["critic_start_error"] for r in rs),
                    "value_step": mean_defined(r["value_step"] for r in rs),
                    "spurious_maxima": mean_defined(r["spurious_maxima"] for r in rs),
                    "descent_left_start": mean_defined(r["descent_left_start"] for r in rs),
                    "critic_converged": mean_defined(r["critic_converged"] for r in rs),
                }
            )
    return out


def precision_table(con: sqlite3.Connection, source: str = "cdg") -> list[dict[str, Any]]:
    """Per size, preset, density: mean per-map precision of an attack with its 95 % CI."""
    out = []
    for preset, density in groups(con):
        for size in _sizes(con):
            rs = _rows(
                con,
                """SELECT t.precision, t.precision_paper, t.n_valid, t.n_success, t.n_blocking, t.n_empty, t.n_examples
                   FROM attacks t JOIN jobs j USING(job_id) JOIN agents a ON a.job_id=t.job_id AND a.map_uid=t.map_uid
                   WHERE j.status='done' AND t.source=? AND j.preset=? AND j.density=? AND j.size=? AND a.well_trained=1""",
                (source, preset, density, size),
            )
            if not rs:
                continue
            est, lo, hi, n = _ci(r["precision"] for r in rs)
            pest, plo, phi, _ = _ci(r["precision_paper"] for r in rs)
            valid = sum(r["n_valid"] for r in rs)
            succ = sum(r["n_success"] for r in rs)
            out.append(
                {
                    "size": size,
                    "preset": preset,
                    "density": density,
                    "source": source,
                    "maps": len(rs),
                    "maps_with_precision": n,
                    "precision": est,
                    "ci_low": lo,
                    "ci_high": hi,
                    "precision_paper_denominator": pest,
                    "paper_ci_low": plo,
                    "paper_ci_high": phi,
                    "pooled": succ / valid if valid else math.nan,
                    "examples": sum(r["n_examples"] for r in rs),
                    "valid": valid,
                    "success": succ,
                    "blocking": sum(r["n_blocking"] for r in rs),
                    "empty": sum(r["n_empty"] for r in rs),
                    "paper_generation": paper_precision(size)[0],
                }
            )
    return out


def defence_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Per defence method, preset, density and size (and over all sizes, ``size`` ``"all"``):
    immune precision (fair and paper protocol, second round) with 95 % CIs, retention, seconds
    per map, and the paper's overall immune precision of the method."""
    out = []
    for r in _rows(con, "SELECT DISTINCT method FROM defences ORDER BY method"):
        method = r["method"]
        for preset, density in groups(con):
            for size in [*_sizes(con), None]:
                q = """SELECT d.* FROM defences d JOIN jobs j USING(job_id)
                       WHERE j.status='done' AND d.method=? AND j.preset=? AND j.density=?"""
                params: list[Any] = [method, preset, density]
                if size is not None:
                    q += " AND j.size=?"
                    params.append(size)
                rs = _rows(con, q, params)
                if not rs:
                    continue
                fe, fl, fh, fn = _ci(x["immune_fair"] for x in rs)
                pe, pl, ph, _ = _ci(x["immune_paper"] for x in rs)
                re_, _, _, _ = _ci(x["retention"] for x in rs)
                se, sl, sh, sn = _ci(x["second_round"] for x in rs)
                secs = [x["seconds_per_map"] for x in rs if x["seconds_per_map"] is not None]
                out.append(
                    {
                        "method": method,
                        "size": "all" if size is None else size,
                        "preset": preset,
                        "density": density,
                        "maps": len(rs),
                        "immune_fair": fe,
                        "fair_ci_low": fl,
                        "fair_ci_high": fh,
                        "maps_judged": fn,
                        "immune_paper_protocol": pe,
                        "paper_ci_low": pl,
                        "paper_ci_high": ph,
                        "retention": re_,
                        "second_round": se,
                        "second_ci_low": sl,
                        "second_ci_high": sh,
                        "seconds_per_map": float(np.mean(secs)) if secs else math.nan,
                        "well_trained": sum(int(x["well_trained"] or 0) for x in rs),
                        "paper": DEFENCE_IMMUNE_PRECISION.get(method, math.nan),
                    }
                )
    return out


def _has_table(con: sqlite3.Connection, table: str) -> bool:
    """Whether the database has ``table`` (a store made before the table existed has not)."""
    return bool(_rows(con, "SELECT 1 FROM sqlite_master WHERE type='table' AND name=?", (table,)))


def round_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Iterated gradient-band training (ours), per preset, density, size and round: immune precision
    (fair protocol) with its 95 % CI, retention, maps retrained and train-split examples still
    succeeding, beside GB's one round on the same maps (the ``defences`` rows of ``"gb"``) and
    the paper's overall GB immune precision. Empty for a run without ``"gb-iterated"`` (or a store
    made before the ``defence_rounds`` table existed)."""
    if not _has_table(con, "defence_rounds"):
        return []
    gb = {(r["preset"], r["density"], r["size"]): r for r in defence_table(con) if r["method"] == "gb"}
    out = []
    for preset, density in groups(con):
        for size in _sizes(con):
            q = """SELECT d.* FROM defence_rounds d JOIN jobs j USING(job_id)
                   WHERE j.status='done' AND d.method='gb-iterated' AND j.preset=? AND j.density=? AND j.size=?"""
            rs = _rows(con, q, (preset, density, size))
            one = gb.get((preset, density, size))
            for rnd in sorted({int(x["round"]) for x in rs}):
                sel = [x for x in rs if int(x["round"]) == rnd]
                fe, fl, fh, fn = _ci(x["immune_fair"] for x in sel)
                re_, _, _, _ = _ci(x["retention"] for x in sel)
                out.append(
                    {
                        "size": size,
                        "preset": preset,
                        "density": density,
                        "round": rnd,
                        "maps": len(sel),
                        "retrained": sum(int(x["retrained"]) for x in sel),
                        "train_still_succeeding": sum(int(x["n_train_success"]) for x in sel),
                        "train_examples": sum(int(x["n_train"]) for x in sel),
                        "maps_train_immune": sum(int(x["n_train_success"]) == 0 for x in sel),
                        "immune_fair": fe,
                        "fair_ci_low": fl,
                        "fair_ci_high": fh,
                        "maps_judged": fn,
                        "retention": re_,
                        "gb_immune_fair": one["immune_fair"] if one else math.nan,
                        "gb_ci_low": one["fair_ci_low"] if one else math.nan,
                        "gb_ci_high": one["fair_ci_high"] if one else math.nan,
                        "gb_retention": one["retention"] if one else math.nan,
                        "paper_gb": DEFENCE_IMMUNE_PRECISION["gb"],
                    }
                )
    return out


def certification_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Straight-baffle certification of the well-trained clean agents (ours, beyond the paper), per
    preset, density and size: maps certified, the share certified (no baffle of at most
    ``max_length`` cells succeeds), the mean immune share (1 - succeeded / examples) with its 95 %
    CI over maps, baffles enumerated, examples and succeeded per map, and seconds per map. Empty
    for a run without certification (or a store made before the ``certification`` table existed)."""
    if not _has_table(con, "certification"):
        return []
    out = []
    sql = """SELECT c.* FROM certification c JOIN jobs j USING(job_id)
             WHERE j.status='done' AND j.preset=? AND j.density=? AND j.size=?"""
    for preset, density, size, rs in _per_group(con, sql):
        est, lo, hi, n = _ci(r["immune_share"] for r in rs)
        out.append(
            {
                "size": size,
                "preset": preset,
                "density": density,
                "max_length": ",".join(str(v) for v in sorted({int(r["max_length"]) for r in rs})),
                "maps": len(rs),
                "certified": sum(int(r["certified"]) for r in rs),
                "share_certified": sum(int(r["certified"]) for r in rs) / len(rs),
                "immune_share": est,
                "ci_low": lo,
                "ci_high": hi,
                "maps_with_examples": n,
                "baffles_per_map": float(np.mean([r["baffles"] for r in rs])),
                "examples_per_map": float(np.mean([r["examples"] for r in rs])),
                "succeeded_per_map": float(np.mean([r["succeeded"] for r in rs])),
                "seconds_per_map": float(np.mean([r["seconds"] for r in rs])),
            }
        )
    return out


def certified_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Certified training (ours, beyond the paper), per preset, density and size: maps defended,
    certified before (the clean agent) and after, impossible (no policy of the observation can be
    immune: blind maps by the theorem), the clean map retained, succeeding baffles per map before
    and after, rounds, updates and seconds per map. Empty for a run without it (or a store made
    before the ``certified_defences`` table existed)."""
    if not _has_table(con, "certified_defences"):
        return []
    out = []
    sql = """SELECT c.* FROM certified_defences c JOIN jobs j USING(job_id)
             WHERE j.status='done' AND j.preset=? AND j.density=? AND j.size=?"""
    for preset, density, size, rs in _per_group(con, sql):
        n = len(rs)
        out.append(
            {
                "size": size,
                "preset": preset,
                "density": density,
                "max_length": ",".join(str(v) for v in sorted({int(r["max_length"]) for r in rs})),
                "maps": n,
                "certified_before": sum(int(r["succeeded_before"]) == 0 for r in rs),
                "certified": sum(int(r["certified"]) for r in rs),
                "share_certified": sum(int(r["certified"]) for r in rs) / n,
                "impossible": sum(r["stop"] == "impossible" for r in rs),
                "retained": sum(int(r["retained"]) for r in rs) / n,
                "succeeded_before_per_map": float(np.mean([r["succeeded_before"] for r in rs])),
                "succeeded_after_per_map": float(np.mean([r["succeeded_after"] for r in rs])),
                "rounds_per_map": float(np.mean([r["rounds"] for r in rs])),
                "updates_per_map": float(np.mean([r["updates"] for r in rs])),
                "seconds_per_map": float(np.mean([r["seconds_per_map"] for r in rs])),
            }
        )
    return out


#: The example sets a defended agent is judged on (``defence_judgements.attack``), in the report's order.
JUDGED_ATTACKS: tuple[str, ...] = ("cdg", "cdg-path", "certify")


def judgement_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Every defence judged on every attack (ours beyond CDG's held-out split), per method, preset,
    density and size (and over all sizes, ``size`` ``"all"``): for each attack of
    :data:`JUDGED_ATTACKS` the mean per-map immune precision with its 95 % CI over maps and the
    maps with a precision (``immune_<attack>``, ``ci_low_<attack>``, ``ci_high_<attack>``,
    ``maps_<attack>``), the maps judged on the set at all (``judged_<attack>``; 0: the run did not
    make it) and their examples (``examples_<attack>``); the retention and seconds per map of the same ``defences`` rows; the
    judging seconds per map (``timings`` stages ``judge_<method>``); and the paper's overall
    immune precision of the method (NaN for gb-iterated, ours). Empty for a store made before the
    ``defence_judgements`` table existed or a run without defences."""
    if not _has_table(con, "defence_judgements"):
        return []
    methods = [r["method"] for r in _rows(con, "SELECT DISTINCT method FROM defence_judgements")]
    order = {m: i for i, m in enumerate(("gb", "traditional", "gr", "gb-iterated"))}
    out = []
    for method in sorted(methods, key=lambda m: (order.get(m, 99), m)):
        for preset, density in groups(con):
            for size in [*_sizes(con), None]:
                where = "j.status='done' AND t.method=? AND j.preset=? AND j.density=?"
                params: list[Any] = [method, preset, density]
                if size is not None:
                    where += " AND j.size=?"
                    params.append(size)
                js = _rows(con, f"SELECT t.* FROM defence_judgements t JOIN jobs j USING(job_id) WHERE {where}", params)
                if not js:
                    continue
                ds = _rows(
                    con,
                    f"""SELECT t.retention, t.seconds_per_map FROM defences t JOIN jobs j USING(job_id)
                        WHERE {where} AND EXISTS (SELECT 1 FROM defence_judgements x WHERE x.job_id=t.job_id
                        AND x.map_uid=t.map_uid AND x.method=t.method)""",
                    params,
                )
                ts = _rows(
                    con,
                    f"""SELECT SUM(t.seconds) AS s, SUM(t.n_maps) AS n FROM timings t JOIN jobs j USING(job_id)
                        WHERE j.status='done' AND t.stage=? AND j.preset=? AND j.density=?
                        {"AND j.size=?" if size is not None else ""}""",
                    [f"judge_{method}", preset, density, *([size] if size is not None else [])],
                )
                row: dict[str, Any] = {
                    "method": method,
                    "size": "all" if size is None else size,
                    "preset": preset,
                    "density": density,
                    "maps": len({(r["job_id"], r["map_uid"]) for r in js}),
                }
                for attack in JUDGED_ATTACKS:
                    sel = [r for r in js if r["attack"] == attack]
                    est, lo, hi, n = _ci(r["immune"] for r in sel)
                    row |= {
                        f"judged_{attack}": len(sel),
                        f"immune_{attack}": est,
                        f"ci_low_{attack}": lo,
                        f"ci_high_{attack}": hi,
                        f"maps_{attack}": n,
                        f"examples_{attack}": sum(int(r["n_examples"]) for r in sel),
                    }
                secs = [r["seconds_per_map"] for r in ds if r["seconds_per_map"] is not None]
                judge_n = ts[0]["n"] if ts else None
                row |= {
                    "retention": mean_defined(r["retention"] for r in ds),
                    "seconds_per_map": float(np.mean(secs)) if secs else math.nan,
                    "judge_seconds_per_map": ts[0]["s"] / judge_n if judge_n else math.nan,
                    "paper": DEFENCE_IMMUNE_PRECISION.get(method, math.nan),
                }
                out.append(row)
    return out


def path_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Per size, preset and attack: how many valid examples put a baffle on the clean agent's
    greedy path, and the success rate on and off that path (a diagnostic beyond the paper). Over
    the well-trained agents only, the maps behind :func:`precision_table` (an agent that does not
    reach its destination "fails" on every example, on its path or not)."""
    out = []
    for r in _rows(
        con,
        """SELECT j.size, j.preset, j.density, e.source, COUNT(*) AS n, SUM(e.on_clean_path) AS on_path,
                  SUM(CASE WHEN e.on_clean_path=1 THEN e.success END) AS on_success,
                  SUM(CASE WHEN e.on_clean_path=0 THEN e.success END) AS off_success,
                  COUNT(DISTINCT e.map_uid) AS maps
           FROM examples e JOIN jobs j USING(job_id) JOIN agents a ON a.job_id=e.job_id AND a.map_uid=e.map_uid
           WHERE j.status='done' AND e.category='valid' AND e.on_clean_path IS NOT NULL AND a.well_trained=1
           GROUP BY j.size, j.preset, j.density, e.source ORDER BY j.preset, j.density, j.size, e.source""",
    ):
        n, on = r["n"], r["on_path"] or 0
        out.append(
            {
                "size": r["size"],
                "preset": r["preset"],
                "density": r["density"],
                "source": r["source"],
                "maps": r["maps"],
                "valid": n,
                "on_clean_path": on,
                "share_on_path": on / n if n else math.nan,
                "success_on_path": (r["on_success"] or 0) / on if on else math.nan,
                "success_off_path": (r["off_success"] or 0) / (n - on) if n > on else math.nan,
            }
        )
    return out


#: The per-map measures of :func:`distribution_table`: name -> (what it is, the paper's figure it is
#: held against: ``"generation"`` or ``"immune"``, :func:`gradband.report.paper.paper_precision`).
DISTRIBUTION_MEASURES: dict[str, tuple[str, str]] = {
    "cdg": ("CDG generation precision (successes / valid examples)", "generation"),
    "cdg-m-total": ("CDG successes / all 2(N-1) examples (the paper's M_total)", "generation"),
    "cdg-path": ("CDG-path generation precision (ours)", "generation"),
    "gb": ("GB 1:N immune precision (held-out CDG examples)", "immune"),
}
#: The quantiles of :func:`distribution_table`, as column name -> q.
DISTRIBUTION_QUANTILES: dict[str, float] = {"p10": 0.1, "p25": 0.25, "median": 0.5, "p75": 0.75, "p90": 0.9}


def _distribution_values(con: sqlite3.Connection, measure: str) -> list[sqlite3.Row]:
    """``(preset, density, size, map_uid, value)`` of one :data:`DISTRIBUTION_MEASURES` measure, one
    row per well-trained map where it is defined (the maps behind the report's mean)."""
    if measure == "gb":
        return _rows(
            con,
            """SELECT j.preset, j.density, j.size, d.map_uid, d.immune_fair AS value
               FROM defences d JOIN jobs j USING(job_id)
               WHERE j.status='done' AND d.method='gb' AND d.immune_fair IS NOT NULL""",
        )
    column, source = ("precision_paper", "cdg") if measure == "cdg-m-total" else ("precision", measure)
    return _rows(
        con,
        f"""SELECT j.preset, j.density, j.size, t.map_uid, t.{column} AS value
            FROM attacks t JOIN jobs j USING(job_id) JOIN agents a ON a.job_id=t.job_id AND a.map_uid=t.map_uid
            WHERE j.status='done' AND t.source=? AND a.well_trained=1 AND t.{column} IS NOT NULL""",
        (source,),
    )


def distribution_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Per size, preset, density and measure (:data:`DISTRIBUTION_MEASURES`): the distribution of the
    per-map value over the maps behind the report's mean (ours), held against the paper's figure for
    that size read as ONE map's (:func:`gradband.report.paper.one_map_readings`): quantiles, the best
    map, the share of maps at 0 and the share at or above the paper's figure (to its printed
    rounding, :data:`gradband.report.paper.ROUNDING`)."""
    from gradband.report.paper import ROUNDING

    out = []
    for measure, (_, against) in DISTRIBUTION_MEASURES.items():
        groups_: dict[tuple[str, float, int], list[tuple[float, str]]] = {}
        for r in _distribution_values(con, measure):
            groups_.setdefault((r["preset"], r["density"], r["size"]), []).append((float(r["value"]), r["map_uid"]))
        for (preset, density, size), pairs in sorted(groups_.items()):
            values = np.array([v for v, _ in pairs])
            best_value, best_uid = min(pairs, key=lambda p: (-p[0], p[1]))  # ties: the first uid
            paper = paper_precision(size)[0 if against == "generation" else 1]
            row: dict[str, Any] = {
                "size": size,
                "preset": preset,
                "density": density,
                "measure": measure,
                "maps": len(pairs),
                "mean": float(values.mean()),
            }
            row.update({name: float(np.quantile(values, q)) for name, q in DISTRIBUTION_QUANTILES.items()})
            row.update(
                {
                    "best": best_value,
                    "best_map": best_uid,
                    "share_zero": float(np.mean(values == 0.0)),
                    "paper": paper,
                    "at_or_above_paper": int(np.sum(values >= paper - ROUNDING)) if not math.isnan(paper) else None,
                    "share_at_or_above_paper": float(np.mean(values >= paper - ROUNDING))
                    if not math.isnan(paper)
                    else math.nan,
                }
            )
            out.append(row)
    return out


def distribution_values(con: sqlite3.Connection) -> dict[tuple[str, float, int, str], list[float]]:
    """The per-map values behind :func:`distribution_table`, by ``(preset, density, size, measure)``
    (for its figure)."""
    out: dict[tuple[str, float, int, str], list[float]] = {}
    for measure in DISTRIBUTION_MEASURES:
        for r in _distribution_values(con, measure):
            out.setdefault((r["preset"], r["density"], r["size"], measure), []).append(float(r["value"]))
    return out


def budget_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Attack budget curves (ours, beyond the paper): per size, preset, density, attack and number
    of cells k, the success rate of the valid examples of exactly k added cells.

    An example of k cells is the attack's own example whose baffle has ``n_cells = k``: CDG's and
    CDG-path's baffles are their band's row / column cross-sections, so they are binned by their
    length as generated (nothing is truncated or extended); random baffles have CDG's lengths by
    construction; the exhaustive baseline's segments are 1 .. ``exhaustive_max_length`` cells.
    Valid examples of well-trained maps only (as :func:`precision_table`), pooled over maps, with a
    Wilson 95 % interval at the effective sample size that the spread between maps gives
    (:func:`gradband.stats.clustered_wilson_interval`: examples of one map are correlated, so a
    plain Wilson interval over examples would be too narrow). Rows of ``size`` ``"all"`` pool the
    sizes (the figure's curves).
    """
    # One pass over the examples, per map; every map counts in its size's row and in the "all" row.
    by_size: dict[tuple[Any, ...], tuple[list[int], list[int]]] = {}
    pooled: dict[tuple[Any, ...], tuple[list[int], list[int]]] = {}
    for r in _rows(
        con,
        """SELECT j.size, j.preset, j.density, e.source, e.n_cells, COUNT(*) AS n, SUM(e.success) AS succ
           FROM examples e JOIN jobs j USING(job_id)
                JOIN agents a ON a.job_id=e.job_id AND a.map_uid=e.map_uid
           WHERE j.status='done' AND e.category='valid' AND a.well_trained=1 AND e.success IS NOT NULL
           GROUP BY j.preset, j.density, j.size, e.source, e.n_cells, e.job_id, e.map_uid
           ORDER BY j.preset, j.density, j.size, e.source, e.n_cells""",
    ):
        rest = (r["preset"], r["density"], r["source"], int(r["n_cells"]))
        for key, groups in (((r["size"], *rest), by_size), (("all", *rest), pooled)):
            succ, n = groups.setdefault(key, ([], []))
            succ.append(int(r["succ"] or 0))
            n.append(int(r["n"]))
    groups = {**by_size, **{k: pooled[k] for k in sorted(pooled, key=lambda k: k[1:])}}
    out = []
    for (size, preset, density, source, n_cells), (succ, n) in groups.items():
        iv = clustered_wilson_interval(succ, n)
        out.append(
            {
                "size": size,
                "preset": preset,
                "density": density,
                "source": source,
                "ours": source in OURS,
                "n_cells": n_cells,
                "valid": sum(n),
                "success": sum(succ),
                "maps": len(n),
                "success_rate": iv.estimate,
                "ci_low": iv.low,
                "ci_high": iv.high,
            }
        )
    return out


def failure_tables(con: sqlite3.Connection) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Attack success vs baffle distance to start/destination (relative to the map size), and
    gradient-band immunity failure vs the band's share of original obstacles."""
    dist = []
    rs = _rows(
        con,
        """SELECT e.preset, e.success, e.dist_start, e.dist_goal, MAX(m.height, m.width) AS size FROM examples e
           JOIN maps m ON m.job_id=e.job_id AND m.map_uid=e.map_uid
           WHERE e.source='cdg' AND e.category='valid' AND e.dist_start IS NOT NULL""",
    )
    bins = [0.0, 0.1, 0.2, 0.3, 0.5, 0.75, 1.01, 2.0]
    for preset in sorted({r["preset"] for r in rs}):
        for which in ("dist_start", "dist_goal"):
            for lo, hi in zip(bins[:-1], bins[1:]):
                sel = [r["success"] for r in rs if r["preset"] == preset and lo <= r[which] / r["size"] < hi]
                if sel:
                    dist.append(
                        {
                            "preset": preset,
                            "distance_to": which[5:],
                            "bin_low": lo,
                            "bin_high": hi,
                            "examples": len(sel),
                            "success_rate": float(np.mean(sel)),
                        }
                    )
    imm = []
    rs = _rows(
        con,
        """SELECT d.preset, d.immune_fair, d.immune_paper,
                  (SELECT AVG(e.band_obstacle_density) FROM examples e WHERE e.job_id=d.job_id AND e.map_uid=d.map_uid
                   AND e.source='cdg') AS share
           FROM defences d WHERE d.method='gb'""",
    )
    sbins = [0.0, 0.02, 0.05, 0.1, 0.2, 0.4, 1.01]
    for preset in sorted({r["preset"] for r in rs}):
        for lo, hi in zip(sbins[:-1], sbins[1:]):
            sel = [
                r["immune_paper"]
                for r in rs
                if r["preset"] == preset
                and r["share"] is not None
                and lo <= r["share"] < hi
                and r["immune_paper"] is not None
            ]
            if sel:
                imm.append(
                    {
                        "preset": preset,
                        "band_obstacle_share_low": lo,
                        "band_obstacle_share_high": hi,
                        "maps": len(sel),
                        "immune_failure": 1.0 - float(np.mean(sel)),
                    }
                )
    return dist, imm


def write_csv(path: Path, rows: Sequence[Row], columns: Sequence[ColumnDoc] | None = None) -> None:
    """Write ``rows`` as CSV to ``path`` atomically.

    ``columns``: the table's data dictionary (:mod:`gradband.report.columns`): the header is its
    names, in its order, even when there is no row; the cells are typed by it
    (:func:`gradband.experiments.columns.csv_cell`: NULL and NaN empty, integers without a
    decimal point, booleans ``true`` / ``false``); a row whose keys are not exactly those names
    raises ValueError (an undocumented column is a bug). None: the columns of the first row,
    NaN and None as the empty cell, booleans ``true`` / ``false``; nothing is written if empty."""
    if columns is None:
        if not rows:
            return
        names = list(rows[0].keys())
        types = dict.fromkeys(names, "")
    else:
        names = [c.name for c in columns]
        types = {c.name: c.type for c in columns}
    buf = io.StringIO()
    w = csv_writer(buf)
    w.writerow(names)
    for row in rows:
        if columns is not None and list(row.keys()) != names:
            extra = [k for k in row if k not in types] or [k for k in names if k not in row]
            raise ValueError(f"{path.name}: column {extra[0] if extra else '?'!r} is not as the data dictionary lists")
        w.writerow([_cell(row.get(n), types[n]) for n in names])
    atomic_write_text(path, buf.getvalue())


def _cell(value: Any, type: str) -> str:
    """A CSV cell: typed by the dictionary, else NaN / None empty and booleans true / false."""
    if type:
        return csv_cell(value, type)
    if isinstance(value, bool):
        return "true" if value else "false"
    return csv_cell(value, "real" if isinstance(value, float) else "text")


#: Order of the map kinds in the tables (gradband.world.movingai.map_kind).
KIND_ORDER = ("random", "maze", "room", "empty", "other")
#: Kinds compared against ``random`` in the structured-maps finding.
STRUCTURED = ("maze", "room")


def is_map_set_run(con: sqlite3.Connection) -> bool:
    """True when the run has finished jobs over map files (``size`` 0 in ``jobs``)."""
    return bool(_rows(con, "SELECT 1 FROM jobs WHERE status='done' AND size=0 LIMIT 1"))


def _fallback_file(uid: str) -> str | None:
    """``file-<stem>-m0007[-p1]`` -> ``<stem>`` (stores written before ``maps.file`` existed)."""
    if not uid.startswith("file-"):
        return None
    body = uid[len("file-") :]
    parts = body.rsplit("-m", 1)
    return parts[0] if len(parts) == 2 else body


def per_map_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """One row per map entry (file and start/destination pair), preset and seed of the map-set
    jobs: file, kind, height x width, endpoints, whether the clean agent is well trained, CDG and
    random-baffle precision, GB immune precision (fair protocol). Empty for a random-map run."""
    from gradband.world.movingai import map_kind

    cols = {r[1] for r in con.execute("PRAGMA table_info(maps)")}

    def col(name: str) -> str:
        return f"m.{name}" if name in cols else "NULL"

    def attack(source: str, what: str) -> str:
        return (
            f"(SELECT t.{what} FROM attacks t WHERE t.job_id=a.job_id AND t.map_uid=a.map_uid AND t.source='{source}')"
        )

    rs = _rows(
        con,
        f"""SELECT m.map_uid, {col("file")} AS file, {col("kind")} AS kind, {col("pair")} AS pair,
                   m.height, m.width, m.name, {col("start_x")} AS sx, {col("start_y")} AS sy,
                   {col("goal_x")} AS gx, {col("goal_y")} AS gy, j.preset, j.seed, j.job_id,
                   a.well_trained, a.path_ratio,
                   {attack("cdg", "precision")} AS cdg, {attack("cdg", "n_valid")} AS cdg_valid,
                   {attack("random", "precision")} AS rnd, {attack("random", "n_valid")} AS rnd_valid,
                   (SELECT d.immune_fair FROM defences d WHERE d.job_id=a.job_id AND d.map_uid=a.map_uid
                    AND d.method='gb') AS gb
            FROM agents a JOIN jobs j USING(job_id) JOIN maps m ON m.job_id=a.job_id AND m.map_uid=a.map_uid
            WHERE j.status='done' AND j.size=0
            ORDER BY m.file, m.pair, m.map_uid, j.preset, j.seed""",
    )
    out = []
    for r in rs:
        file = r["file"] or _fallback_file(r["map_uid"]) or (r["name"] or "").split(":", 1)[0]
        kind = r["kind"] or map_kind(file)
        endpoints = f"({r['sx']}, {r['sy']}) -> ({r['gx']}, {r['gy']})" if r["sx"] is not None else (r["name"] or "")
        out.append(
            {
                "map_uid": r["map_uid"],
                "file": file,
                "file_name": Path(file).name,
                "kind": kind,
                "pair": r["pair"] if r["pair"] is not None else 0,
                "height": r["height"],
                "width": r["width"],
                "endpoints": endpoints,
                "preset": r["preset"],
                "seed": r["seed"],
                "well_trained": int(r["well_trained"] or 0),
                "path_ratio": r["path_ratio"],
                "cdg_precision": r["cdg"],
                "cdg_valid": r["cdg_valid"],
                "random_precision": r["rnd"],
                "random_valid": r["rnd_valid"],
                "gb_immune": r["gb"],
            }
        )
    return out


def _kind_key(kind: str) -> tuple[int, str]:
    return (KIND_ORDER.index(kind) if kind in KIND_ORDER else len(KIND_ORDER), kind)


def per_kind_table(per_map: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Means per map kind and preset over the rows of :func:`per_map_table`.

    Precisions are averaged over the well-trained entries where they are defined (as in the
    per-size tables); ``cdg_minus_random`` and ``cdg_ahead`` are paired, over the well-trained
    entries with both precisions defined (``paired``).
    """
    out = []
    keys = sorted({(r["kind"], r["preset"]) for r in per_map}, key=lambda k: (_kind_key(k[0]), k[1]))
    for kind, preset in keys:
        sel = [r for r in per_map if r["kind"] == kind and r["preset"] == preset]
        well = [r for r in sel if r["well_trained"]]
        both = [r for r in well if r["cdg_precision"] is not None and r["random_precision"] is not None]
        out.append(
            {
                "kind": kind,
                "preset": preset,
                "entries": len(sel),
                "well_trained": len(well),
                "cdg_precision": mean_defined(r["cdg_precision"] for r in well),
                "random_precision": mean_defined(r["random_precision"] for r in well),
                "paired": len(both),
                "paired_cdg": mean_defined(r["cdg_precision"] for r in both),
                "paired_random": mean_defined(r["random_precision"] for r in both),
                "cdg_minus_random": mean_defined(r["cdg_precision"] - r["random_precision"] for r in both),
                "cdg_ahead": sum(r["cdg_precision"] > r["random_precision"] for r in both),
                "gb_immune": mean_defined(r["gb_immune"] for r in well),
            }
        )
    return out


#: The stages a per-job wall-clock budget can end (ours), with the section of the budget and
#: the defence method: the clean training (``[train] max_seconds``) and each one-round
#: defence's retraining (``[defence] max_seconds``). Iterated GB is not listed: every round has
#: its own budget and its stage time sums the rounds.
CLOCK_STAGES: dict[str, tuple[str, str | None]] = {
    "train": ("train", None),
    "defence_gb": ("defence", "gb"),
    "defence_traditional": ("defence", "traditional"),
    "defence_gr": ("defence", "gr"),
}


def _clock_budgets(con: sqlite3.Connection) -> tuple[dict[str, dict[str, float]], dict[str, float] | None]:
    """The wall-clock budgets, ``{"train": s, "defence": s}`` (``inf``: none): per job where the
    store records them (a merged store: ``runs`` key ``clock_budgets``, as the sources differ in
    them, :data:`gradband.experiments.merge.CLOCK_KEYS`), and those of the run's saved
    configuration for every other job (None when it holds none, or one this version cannot read)."""
    from gradband.experiments.sweep_config import config_from_dict, parse_sweep_toml

    try:
        info = {r["key"]: r["value"] for r in _rows(con, "SELECT key, value FROM runs")}
    except sqlite3.OperationalError:  # a store without a runs table
        return {}, None
    try:
        per_job = {
            str(job): {"train": math.inf if t is None else float(t), "defence": math.inf if d is None else float(d)}
            for job, (t, d) in (json.loads(info["clock_budgets"]) if info.get("clock_budgets") else {}).items()
        }
    except (json.JSONDecodeError, AttributeError, TypeError, ValueError):
        raise GradbandError("the results database's runs table holds a malformed clock_budgets entry") from None
    try:
        text = info.get("config")
        config = (
            config_from_dict(parse_sweep_toml(text, "saved configuration"), origin="saved configuration")
            if text
            else None
        )
    except GradbandError:
        config = None
    own = None if config is None else {"train": config.train.max_seconds, "defence": config.defence.max_seconds}
    return per_job, own


def index_ranges(indices: Iterable[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` -> ``"0-2, 5, 7-8"``: sorted, runs of consecutive indices joined."""
    runs: list[list[int]] = []
    for i in sorted(set(indices)):
        if runs and runs[-1][1] == i - 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


def error_summary(error: str | None) -> str:
    """The line of a failed job's error text that says what went wrong: of a traceback (what a
    sweep records), its last line, the exception; of any other text, its first line."""
    lines = [line.strip() for line in (error or "").splitlines() if line.strip()]
    if not lines:
        return "no error recorded"
    return lines[-1] if lines[0].startswith("Traceback (most recent call last)") else lines[0]


def maps_run_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Which maps the run holds (ours): per size, preset and density, the jobs done and failed,
    the maps of the done jobs and their indices in the map stream (per seed, as ranges), and each
    failed job with the line of its error that names it (:func:`error_summary`). A report merged from pieces of a sweep says here
    which maps each group covers, and which jobs failed and why."""
    from gradband.experiments.sweep_config import map_index

    maps: dict[tuple[Any, ...], set[tuple[int, int]]] = {}
    for r in _rows(
        con,
        """SELECT j.size, j.preset, j.density, j.seed, a.map_uid FROM agents a JOIN jobs j USING(job_id)
           WHERE j.status='done'""",
    ):
        idx = map_index(r["map_uid"])
        idx = -1 if idx is None else idx  # -1: a uid not from the sweep (no stream index)
        maps.setdefault((r["size"], r["preset"], r["density"]), set()).add((int(r["seed"]), idx))
    jobs: dict[tuple[Any, ...], dict[str, Any]] = {}
    for r in _rows(con, "SELECT job_id, size, preset, density, status, error FROM jobs ORDER BY job_id"):
        g = jobs.setdefault((r["size"], r["preset"], r["density"]), {"done": 0, "failed": []})
        if r["status"] == "done":
            g["done"] += 1
        elif r["status"] == "failed":
            g["failed"].append(f"{r['job_id']}: {error_summary(r['error'])}")
    out = []
    for key in sorted(jobs, key=lambda k: (k[1], k[2], k[0])):
        size, preset, density = key
        got = maps.get(key, set())
        seeds = sorted({s for s, _ in got})
        ranges = "; ".join(
            (f"s{seed}: " if len(seeds) > 1 else "") + (index_ranges(i for s, i in got if s == seed and i >= 0) or "-")
            for seed in seeds
        )
        out.append(
            {
                "size": size,
                "preset": preset,
                "density": density,
                "jobs_done": jobs[key]["done"],
                "jobs_failed": len(jobs[key]["failed"]),
                "maps": len(got),
                "map_indices": ranges or None,
                "failed_jobs": "; ".join(jobs[key]["failed"]) or None,
            }
        )
    return out


def clock_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Where the wall clock, not the stop rule, ended a stage (ours): per size, preset, density,
    stage (:data:`CLOCK_STAGES`) and budget, the jobs, their stage seconds (median, largest), the
    jobs whose stage lasted at least the budget, and the maps of the stage with the agents that are
    not well trained at its end (clean training: every agent; a defence: the maps it defended,
    whose retraining did not meet its stop rule on every training map, the defences' ``well_trained``;
    not their retention, which is the clean map's).

    The budgets are per job, all its maps together (``[train]`` / ``[defence] max_seconds``), so
    they bind by job size and machine speed: a group with jobs at the budget has figures that
    measure the clock as well as the method, and a group with none has the figures it would have
    had without a budget. Jobs without a budget (``inf``) are listed with ``budget_seconds`` None
    where other jobs of the store have one; a store with no budget at all gives no rows. The
    stage's seconds include its set-up, so a job whose trainer ended by its update cap just
    before the budget may count as at the budget.
    """
    per_job, own = _clock_budgets(con)

    def budget(job_id: str, section: str) -> float:
        b = per_job.get(job_id, own)
        return math.inf if b is None else b[section]

    # Agents per job and stage: (maps, not well trained).
    agents: dict[tuple[str, str], tuple[int, int]] = {}
    for r in _rows(con, "SELECT job_id, COUNT(*) AS n, SUM(well_trained=0) AS missed FROM agents GROUP BY job_id"):
        agents[(r["job_id"], "train")] = (int(r["n"]), int(r["missed"] or 0))
    if _has_table(con, "defences"):
        for r in _rows(
            con,
            """SELECT job_id, method, COUNT(well_trained) AS n, SUM(well_trained=0) AS missed
               FROM defences GROUP BY job_id, method""",
        ):
            agents[(r["job_id"], f"defence_{r['method']}")] = (int(r["n"]), int(r["missed"] or 0))
    marks = ",".join("?" * len(CLOCK_STAGES))
    groups: dict[tuple[Any, ...], list[tuple[float, int, int]]] = {}
    for r in _rows(
        con,
        f"""SELECT j.size, j.preset, j.density, t.job_id, t.stage, t.seconds FROM timings t JOIN jobs j USING(job_id)
            WHERE j.status='done' AND t.stage IN ({marks})""",
        list(CLOCK_STAGES),
    ):
        b = budget(r["job_id"], CLOCK_STAGES[r["stage"]][0])
        key = (r["size"], r["preset"], r["density"], r["stage"], b)
        groups.setdefault(key, []).append((float(r["seconds"]), *agents.get((r["job_id"], r["stage"]), (0, 0))))
    if not any(math.isfinite(k[4]) for k in groups):
        return []
    order = {s: i for i, s in enumerate(CLOCK_STAGES)}
    out = []
    for (size, preset, density, stage, b), jobs in sorted(
        groups.items(), key=lambda kv: (kv[0][1], kv[0][2], kv[0][0], order[kv[0][3]], kv[0][4])
    ):
        secs = [j[0] for j in jobs]
        out.append(
            {
                "size": size,
                "preset": preset,
                "density": density,
                "stage": stage,
                "budget_seconds": b if math.isfinite(b) else None,
                "jobs": len(jobs),
                "median_seconds": float(np.median(secs)),
                "max_seconds": max(secs),
                "jobs_at_budget": sum(x >= b for x in secs),
                "maps": sum(j[1] for j in jobs),
                "not_well_trained": sum(j[2] for j in jobs),
            }
        )
    return out


# ---------------------------------------------------------------------------------------------
# The run itself
# ---------------------------------------------------------------------------------------------
def job_seconds(con: sqlite3.Connection) -> float:
    """Seconds the finished jobs took, summed over jobs (worker time, not wall time)."""
    r = _rows(con, "SELECT SUM(seconds) AS s FROM jobs WHERE status='done'")
    return float(r[0]["s"] or 0.0)


def job_counts(con: sqlite3.Connection) -> dict[str, int]:
    """Number of jobs per status (``done``, ``failed``)."""
    return {r["status"]: int(r["n"]) for r in _rows(con, "SELECT status, COUNT(*) AS n FROM jobs GROUP BY status")}


@dataclass(frozen=True)
class RunRevision:
    """What a run's ``runs`` table records about the code that made it (``None``: not recorded,
    as in stores written before the revision was recorded)."""

    revision: str | None
    version: str | None
    resumed_revision: str | None
    sources: tuple[dict[str, Any], ...] = ()
    """A merged store's sources (ours; :class:`gradband.experiments.merge.SourceInfo` as dicts);
    empty for a sweep's own store."""
    merge_notes: tuple[str, ...] = ()
    """A merged store's notes on what the merge did (skipped duplicates, partial settings)."""


def _json_list(text: str | None) -> list[Any]:
    try:
        value = json.loads(text) if text else []
    except json.JSONDecodeError:
        raise GradbandError(f"the results database's runs table holds malformed JSON: {text[:40]!r}") from None
    return value if isinstance(value, list) else []


def run_revision(con: sqlite3.Connection) -> RunRevision:
    """The code revision (and package version) recorded in the run's ``runs`` table, and the
    revision of its latest resume (see :func:`gradband.experiments.store.code_revision`); for a
    merged store (``gradband report SOURCE SOURCE ... --out DIR``), its sources and notes."""
    try:
        info = {r["key"]: r["value"] for r in _rows(con, "SELECT key, value FROM runs")}
    except sqlite3.OperationalError:  # a store without a runs table
        info = {}
    return RunRevision(
        info.get("revision"),
        info.get("version"),
        info.get("resumed_revision"),
        tuple(s for s in _json_list(info.get("merged_sources")) if isinstance(s, dict)),
        tuple(str(n) for n in _json_list(info.get("merge_notes"))),
    )


@dataclass(frozen=True)
class ReportTables:
    """Every table of one report, as plain rows (see the ``*_table`` functions)."""

    jobs: dict[str, int]
    revision: RunRevision
    groups: list[tuple[str, float]]
    training: list[Row]
    precision: list[Row]
    defences: list[Row]
    paths: list[Row]
    failure_distance: list[Row]
    failure_band: list[Row]
    per_map: list[Row]
    per_kind: list[Row]
    critic: list[Row] = field(default_factory=list)
    budget: list[Row] = field(default_factory=list)
    rounds: list[Row] = field(default_factory=list)
    """Iterated gradient band per round (ours; :func:`round_table`)."""
    certification: list[Row] = field(default_factory=list)
    """Straight-baffle certification of the clean agents (ours; :func:`certification_table`)."""
    certified: list[Row] = field(default_factory=list)
    """Certified training (ours; :func:`certified_table`)."""
    judgements: list[Row] = field(default_factory=list)
    """Every defence judged on every attack (ours beyond CDG; :func:`judgement_table`)."""
    clock: list[Row] = field(default_factory=list)
    """Stages the per-job wall-clock budgets ended (ours; :func:`clock_table`)."""
    maps_run: list[Row] = field(default_factory=list)
    """Maps and jobs per group, failed jobs with their error (ours; :func:`maps_run_table`)."""
    distribution: list[Row] = field(default_factory=list)
    """Per-map distributions against the paper's one-map figures (ours; :func:`distribution_table`)."""
    distribution_values: dict[tuple[str, float, int, str], list[float]] = field(default_factory=dict)
    """The per-map values behind :attr:`distribution` (for its figure; not a CSV table)."""

    def csv_tables(self) -> dict[str, list[Row]]:
        """The tables written as ``report/<name>.csv``, by name."""
        return {
            "paths": self.paths,
            "training": self.training,
            "critic": self.critic,
            "precision": self.precision,
            "budget": self.budget,
            "defences": self.defences,
            "failure_distance": self.failure_distance,
            "failure_band": self.failure_band,
            "per_map": self.per_map,
            "per_kind": self.per_kind,
            "rounds": self.rounds,
            "certification": self.certification,
            "certified": self.certified,
            "judgements": self.judgements,
            "clock": self.clock,
            "maps_run": self.maps_run,
            "distribution": self.distribution,
        }


def collect_tables(con: sqlite3.Connection) -> ReportTables:
    """Run every query of the report on ``con``."""
    dist, imm = failure_tables(con)
    per_map = per_map_table(con) if is_map_set_run(con) else []
    return ReportTables(
        jobs=job_counts(con),
        revision=run_revision(con),
        groups=groups(con),
        training=training_table(con),
        precision=[r for s in ATTACK_SOURCES for r in precision_table(con, s)],
        defences=defence_table(con),
        paths=path_table(con),
        failure_distance=dist,
        failure_band=imm,
        per_map=per_map,
        per_kind=per_kind_table(per_map),
        critic=critic_table(con),
        budget=budget_table(con),
        rounds=round_table(con),
        certification=certification_table(con),
        certified=certified_table(con),
        judgements=judgement_table(con),
        clock=clock_table(con),
        maps_run=maps_run_table(con),
        distribution=distribution_table(con),
        distribution_values=distribution_values(con),
    )
