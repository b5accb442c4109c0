"""``gradband report RUN_DIR``: the answer to "does the paper hold?" for one sweep.

Reads ``RUN_DIR/results.sqlite`` (written by :mod:`gradband.experiments.sweep`) and writes
``RUN_DIR/report.md``, PNG figures and CSV tables under ``RUN_DIR/report/``:

- clean-training quality per size (share well trained, greedy path / shortest path);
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
maps (maze, room) than on random ones. Confidence intervals are Student-t intervals over maps
(:func:`gradband.attack.validation.t_interval`), as the paper averages per-map precisions.
"""

from __future__ import annotations

import csv
import io
import math
import os
import sqlite3
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from gradband.atomic import atomic_write_text
from gradband.errors import GradbandError
from gradband.stats import t_interval

#: The paper's Table "generation / immune precision" (percent), 1,000 maps per size.
PAPER_PRECISION: dict[int, tuple[float, float]] = {
    10: (94.44, 98.64),
    20: (96.59, 97.22),
    30: (94.83, 96.36),
    40: (95.15, 95.67),
    50: (94.90, 95.70),
    60: (93.22, 94.55),
    70: (93.48, 93.02),
    80: (92.77, 94.17),
    90: (92.70, 94.05),
    100: (91.91, 93.89),
}
#: The paper's baseline comparison (immune precision, percent).
PAPER_DEFENCES: dict[str, float] = {"gb": 95.50, "traditional": 96.54, "gr": 83.67}
#: The paper's time table (seconds per map, traditional / gradient band), i5-6400, Python 2.7.
PAPER_TIMES: dict[int, tuple[float, float]] = {
    10: (984.30, 256.13),
    20: (2832.21, 501.40),
    30: (4248.63, 547.50),
    40: (7162.80, 705.28),
    50: (7818.12, 769.52),
    60: (11624.28, 925.53),
    70: (14686.98, 981.75),
    80: (19803.42, 1140.75),
    90: (25727.52, 1302.00),
    100: (32259.42, 1455.75),
}
DEFENCE_NAMES = {
    "gb": "gradient band (1:N)",
    "traditional": "traditional adv. training",
    "gr": "gradient regularisation",
}


def _connect(run_dir: Path) -> sqlite3.Connection:
    db = run_dir / "results.sqlite"
    if not db.is_file():
        raise GradbandError(f"{db}: no results database (run 'gradband sweep' first)")
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        con.row_factory = sqlite3.Row
        con.execute("SELECT 1 FROM jobs LIMIT 1")
    except sqlite3.DatabaseError as exc:
        raise GradbandError(f"{db}: not a gradband results database ({exc})") from None
    return con


def _rows(con: sqlite3.Connection, sql: str, params: Sequence[Any] = ()) -> list[sqlite3.Row]:
    return list(con.execute(sql, params))


def _pct(x: float) -> str:
    return "n/a" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}"


def _ci(values: Iterable[float | None]) -> tuple[float, float, float, int]:
    iv = t_interval([math.nan if v is None else float(v) for v in values])
    return iv.estimate, iv.low, iv.high, iv.n


def _fmt_ci(est: float, low: float, high: float) -> str:
    if math.isnan(est):
        return "n/a"
    if math.isnan(low):
        return f"{100 * est:.1f}"
    return f"{100 * est:.1f} [{100 * low:.1f}, {100 * high:.1f}]"


def _groups(con: sqlite3.Connection) -> list[tuple[str, float]]:
    return [
        (r["preset"], r["density"])
        for r in _rows(con, "SELECT DISTINCT preset, density FROM jobs WHERE status='done' ORDER BY preset, density")
    ]


def _sizes(con: sqlite3.Connection) -> list[int]:
    return [int(r["size"]) for r in _rows(con, "SELECT DISTINCT size FROM jobs WHERE status='done' ORDER BY size")]


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------
def training_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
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


def precision_table(con: sqlite3.Connection, source: str = "cdg") -> list[dict[str, Any]]:
    """Per size, preset, density: mean per-map precision of an attack with its 95 % CI."""
    out = []
    for preset, density in _groups(con):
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
                    "paper_generation": PAPER_PRECISION.get(size, (math.nan, math.nan))[0] / 100,
                }
            )
    return out


def defence_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    out = []
    for r in _rows(con, "SELECT DISTINCT method FROM defences ORDER BY method"):
        method = r["method"]
        for preset, density in _groups(con):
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
                        "paper": PAPER_DEFENCES.get(method, math.nan) / 100,
                    }
                )
    return out


def path_table(con: sqlite3.Connection) -> list[dict[str, Any]]:
    """Per size, preset and attack: how many valid examples put a baffle on the clean agent's
    greedy path, and the success rate on and off that path (a diagnostic beyond the paper)."""
    out = []
    for r in _rows(
        con,
        """SELECT j.size, j.preset, j.density, e.source, COUNT(*) AS n, SUM(e.on_clean_path) AS on_path,
                  SUM(CASE WHEN e.on_clean_path=1 THEN e.success END) AS on_success,
                  SUM(CASE WHEN e.on_clean_path=0 THEN e.success END) AS off_success
           FROM examples e JOIN jobs j USING(job_id)
           WHERE j.status='done' AND e.category='valid' AND e.on_clean_path IS NOT NULL
           GROUP BY j.size, j.preset, j.density, e.source ORDER BY j.preset, j.density, j.size, e.source""",
    ):
        n, on = r["n"], r["on_path"] or 0
        out.append(
            {
                "size": r["size"],
                "preset": r["preset"],
                "density": r["density"],
                "source": r["source"],
                "valid": n,
                "on_clean_path": on,
                "share_on_path": on / n if n else math.nan,
                "success_on_path": (r["on_success"] or 0) / on if on else math.nan,
                "success_off_path": (r["off_success"] or 0) / (n - on) if n > on else math.nan,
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


# ---------------------------------------------------------------------------------------------
# Figures (functions take an axis)
# ---------------------------------------------------------------------------------------------
def plot_precision(ax: Axes, rows: Sequence[dict[str, Any]], preset: str, density: float) -> Axes:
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
    ps = sorted(PAPER_PRECISION)
    ax.plot(ps, [PAPER_PRECISION[s][0] for s in ps], "k-", alpha=0.4, label="paper (CDG)")
    ax.set_xlabel("map size N")
    ax.set_ylabel("generation precision (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"{preset}, density {density:g}")
    ax.legend(fontsize=8)
    return ax


def plot_defences(ax: Axes, rows: Sequence[dict[str, Any]], preset: str, density: float) -> Axes:
    """Immune precision (held-out examples) vs map size for each defence, as the paper's curve."""
    for method, style in (("gb", "o-"), ("traditional", "s--"), ("gr", "^:")):
        sel = [
            r
            for r in rows
            if r["method"] == method and r["preset"] == preset and r["density"] == density and r["size"] != "all"
        ]
        if not sel:
            continue
        ax.plot([r["size"] for r in sel], [100 * r["immune_fair"] for r in sel], style, label=DEFENCE_NAMES[method])
        ax.axhline(PAPER_DEFENCES[method], color=ax.lines[-1].get_color(), alpha=0.3, lw=1)
    ax.set_xlabel("map size N")
    ax.set_ylabel("immune precision (%)")
    ax.set_ylim(0, 105)
    ax.set_title(f"{preset}, density {density:g} (faint lines: paper)")
    ax.legend(fontsize=8)
    return ax


def plot_times(ax: Axes, rows: Sequence[dict[str, Any]], preset: str, density: float) -> Axes:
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
    ps = sorted(PAPER_TIMES)
    ax.plot(ps, [PAPER_TIMES[s][1] for s in ps], "k-", alpha=0.4, label="paper: gradient band")
    ax.plot(ps, [PAPER_TIMES[s][0] for s in ps], "k--", alpha=0.4, label="paper: traditional")
    ax.set_yscale("log")
    ax.set_xlabel("map size N")
    ax.set_ylabel("seconds per map")
    ax.legend(fontsize=7)
    return ax


def _save(fig: Figure, path: Path) -> None:
    from gradband.world.render import save_png

    save_png(fig, path)


def _write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    if not rows:
        return
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0].keys()), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


# ---------------------------------------------------------------------------------------------
# Map-set runs (jobs over map files, size 0): per map and per map kind
# ---------------------------------------------------------------------------------------------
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


def _mean(values: Iterable[float | None]) -> float:
    vs = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    return float(np.mean(vs)) if vs else math.nan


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
                "cdg_precision": _mean(r["cdg_precision"] for r in well),
                "random_precision": _mean(r["random_precision"] for r in well),
                "paired": len(both),
                "paired_cdg": _mean(r["cdg_precision"] for r in both),
                "paired_random": _mean(r["random_precision"] for r in both),
                "cdg_minus_random": _mean(r["cdg_precision"] - r["random_precision"] for r in both),
                "cdg_ahead": sum(r["cdg_precision"] > r["random_precision"] for r in both),
                "gb_immune": _mean(r["gb_immune"] for r in well),
            }
        )
    return out


def _group(per_map: Sequence[dict[str, Any]], preset: str, kinds: Sequence[str]) -> dict[str, Any]:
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
        "cdg": _mean(r["cdg_precision"] for r in both),
        "random": _mean(r["random_precision"] for r in both),
        "diff": _mean(r["cdg_precision"] - r["random_precision"] for r in both),
        "ahead": sum(r["cdg_precision"] > r["random_precision"] for r in both),
    }


def _against_random(g: dict[str, Any]) -> str:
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


def structure_findings(per_map: Sequence[dict[str, Any]]) -> list[str]:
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


def map_set_markdown(per_map: Sequence[dict[str, Any]], per_kind: Sequence[dict[str, Any]]) -> list[str]:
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
# The report
# ---------------------------------------------------------------------------------------------
def _paper_pct(x: float) -> str:
    """A paper percentage, ``-`` where the paper has none (a map-set run's size 0)."""
    return "-" if math.isnan(x) else f"{x:.2f}"


def headline(con: sqlite3.Connection) -> str:
    """The headline table: per size and preset, CDG precision and GB immune precision beside the paper's."""
    prec = {(r["size"], r["preset"], r["density"]): r for r in precision_table(con, "cdg")}
    imm = {(r["size"], r["preset"], r["density"]): r for r in defence_table(con) if r["method"] == "gb"}
    train = {(r["size"], r["preset"], r["density"]): r for r in training_table(con)}
    lines = [
        "| N | preset | density | well trained | CDG generation precision % [95 % CI] | paper | GB immune precision % [95 % CI] | paper |",
        "|---:|---|---:|---:|---|---:|---|---:|",
    ]
    for key in sorted(train):
        size, preset, density = key
        p = prec.get(key)
        g = imm.get(key)
        t = train[key]
        paper = PAPER_PRECISION.get(size, (math.nan, math.nan))
        lines.append(
            f"| {size if size else 'map set'} | {preset} | {density:g} | {t['well_trained']}/{t['maps']} | "
            f"{_fmt_ci(p['precision'], p['ci_low'], p['ci_high']) if p else 'n/a'} | {_paper_pct(paper[0])} | "
            f"{_fmt_ci(g['immune_fair'], g['fair_ci_low'], g['fair_ci_high']) if g else 'n/a'} | {_paper_pct(paper[1])} |"
        )
    return "\n".join(lines)


def write_report(run_dir: str | os.PathLike[str]) -> Path:
    """Write ``report.md``, figures and CSV tables for a run; returns the report's path."""
    run_dir = Path(run_dir)
    con = _connect(run_dir)
    out = run_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    jobs = _rows(con, "SELECT status, COUNT(*) AS n FROM jobs GROUP BY status")
    status = {r["status"]: r["n"] for r in jobs}
    train = training_table(con)
    prec = [r for s in ("cdg", "random", "exhaustive") for r in precision_table(con, s)]
    defs = defence_table(con)
    dist, imm = failure_tables(con)
    paths = path_table(con)
    for name, rows in (
        ("paths", paths),
        ("training", train),
        ("precision", prec),
        ("defences", defs),
        ("failure_distance", dist),
        ("failure_band", imm),
    ):
        _write_csv(out / f"{name}.csv", rows)
    per_map = per_map_table(con) if is_map_set_run(con) else []
    per_kind = per_kind_table(per_map)
    _write_csv(out / "per_map.csv", per_map)
    _write_csv(out / "per_kind.csv", per_kind)

    groups = _groups(con)
    figs = []
    for preset, density in groups:
        tag = f"{preset}-d{density:g}"
        fig = Figure(figsize=(15, 4.2))
        axes = fig.subplots(1, 3)
        plot_precision(axes[0], prec, preset, density)
        plot_defences(axes[1], defs, preset, density)
        plot_times(axes[2], defs, preset, density)
        fig.tight_layout()
        _save(fig, out / f"summary-{tag}.png")
        figs.append(f"report/summary-{tag}.png")

    md = [f"# gradband report: `{run_dir.name}`", ""]
    md.append(
        f"Jobs: {status.get('done', 0)} done, {status.get('failed', 0)} failed. Database: `results.sqlite`; CSV tables in `report/`."
    )
    md += ["", "## Headline: generation and immune precision beside the paper", "", headline(con), ""]
    md += [
        "Generation precision = successful CDG examples / valid (non-empty, non-blocking) CDG examples, "
        "mean over well-trained maps with a 95 % Student-t interval. Immune precision = share of the held-out "
        "valid examples with F_attack = 0 on the retrained agent (fair protocol: all defences judged on the same "
        "test split).",
        "",
    ]
    md += [
        "## Clean training quality",
        "",
        "| N | preset | density | maps | well trained | mean path ratio | train s/map |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    for r in train:
        md.append(
            f"| {r['size']} | {r['preset']} | {r['density']:g} | {r['maps']} | {r['well_trained']} | "
            f"{(r['mean_path_ratio'] or math.nan):.3f} | {r['train_seconds_per_map']:.2f} |"
        )
    md += [
        "",
        "## CDG against random and exhaustive baffles",
        "",
        "| N | preset | density | attack | maps | valid examples | precision % [95 % CI] | paper-style % (all (H-1)+(W-1) examples) | pooled % | blocking | empty |",
        "|---:|---|---:|---|---:|---:|---|---|---:|---:|---:|",
    ]
    for r in sorted(prec, key=lambda r: (r["preset"], r["density"], r["size"], r["source"])):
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
    by = {(r["size"], r["preset"], r["density"], r["source"]): r for r in prec}
    for (size, preset, density, source), r in sorted(by.items()):
        if source == "cdg" and (size, preset, density, "random") in by:
            rnd = by[(size, preset, density, "random")]
            if rnd["pooled"] and not math.isnan(rnd["pooled"]) and rnd["pooled"] > 0:
                lift.append(
                    f"N={size} {preset} d={density:g}: CDG pooled {_pct(r['pooled'])} % vs random {_pct(rnd['pooled'])} % (lift x{r['pooled'] / rnd['pooled']:.2f})"
                )
    if lift:
        md += ["", "Lift of CDG over random baffles of the same lengths:", ""] + [f"- {x}" for x in lift]
    md += [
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
    md += [
        "",
        "## Defences (immune precision) beside the paper",
        "",
        "| method | N | preset | density | maps | immune % fair [95 % CI] | immune % paper protocol | paper | retention % | second-round immune % | s/map |",
        "|---|---|---|---:|---:|---|---|---:|---:|---|---:|",
    ]
    for r in defs:
        md.append(
            f"| {DEFENCE_NAMES.get(r['method'], r['method'])} | {r['size']} | {r['preset']} | {r['density']:g} | {r['maps']} | "
            f"{_fmt_ci(r['immune_fair'], r['fair_ci_low'], r['fair_ci_high'])} | {_fmt_ci(r['immune_paper_protocol'], r['paper_ci_low'], r['paper_ci_high'])} | "
            f"{100 * r['paper']:.2f} | {_pct(r['retention'])} | {_fmt_ci(r['second_round'], r['second_ci_low'], r['second_ci_high'])} | {r['seconds_per_map']:.2f} |"
        )
    md += [
        "",
        "## Time per map: gradient-band vs traditional training",
        "",
        "| N | preset | density | ours GB s/map | ours traditional s/map | ours ratio | paper GB s/map | paper traditional s/map | paper ratio |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    dd = {(r["method"], r["size"], r["preset"], r["density"]): r for r in defs}
    for (method, size, preset, density), r in sorted(
        dd.items(), key=lambda kv: (kv[0][2], kv[0][3], math.inf if kv[0][1] == "all" else kv[0][1], kv[0][0])
    ):
        if method != "gb" or size == "all" or ("traditional", size, preset, density) not in dd:
            continue
        t = dd[("traditional", size, preset, density)]
        pt = PAPER_TIMES.get(int(size), (math.nan, math.nan))
        ratio = t["seconds_per_map"] / r["seconds_per_map"] if r["seconds_per_map"] else math.nan
        md.append(
            f"| {size} | {preset} | {density:g} | {r['seconds_per_map']:.2f} | {t['seconds_per_map']:.2f} | {ratio:.1f} | "
            f"{pt[1]:.2f} | {pt[0]:.2f} | {pt[0] / pt[1]:.1f} |"
        )
    md += [
        "",
        "## The paper's failure findings, quantified",
        "",
        "Attack success of valid CDG examples against the baffle's distance (nearest cell) to the start and to the destination, in units of N (the longer side of a rectangular map):",
        "",
        "| preset | distance to | bin (x N) | examples | success rate % |",
        "|---|---|---|---:|---:|",
    ]
    for r in dist:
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
    for r in imm:
        md.append(
            f"| {r['preset']} | [{r['band_obstacle_share_low']:.2f}, {r['band_obstacle_share_high']:.2f}) | {r['maps']} | {_pct(r['immune_failure'])} |"
        )
    md += map_set_markdown(per_map, per_kind)
    md += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figs] + [""]
    path = run_dir / "report.md"
    atomic_write_text(path, "\n".join(md) + "\n")
    con.close()
    return path


def headline_for(run_dir: str | os.PathLike[str]) -> str:
    con = _connect(Path(run_dir))
    try:
        return headline(con)
    finally:
        con.close()
