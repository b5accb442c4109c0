"""report.md, tables/*.csv and figures/*.png of the generalist study, from its pieces (``study.py report``).

Generalists: ``pieces/attack-*.csv.gz`` and ``pieces/defence-*.csv.gz`` (this study). Per-map
agents: the paper-scale run's committed exports (``results/paper-scale/pieces/n20``, ``n40``),
maps 0 .. 255 of the same stream. Every rate is pooled over the maps whose agent solves the
clean map (greedy, within 1.25 x BFS: "well trained"), with a 95 % Wilson interval clustered by map
(:func:`gradband.stats.clustered_wilson_interval`); shares of maps have a plain Wilson interval.
"""

from __future__ import annotations

import argparse
import csv
import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from study import HERE, N_MAPS, PAPER, PIECES, SIZES, read_csv_gz  # type: ignore[import-not-found]

from gradband.stats import Interval, clustered_wilson_interval, wilson_interval

GENERALISTS = ("gradband-r2", "gradband-r3", "sb3-ppo-r2", "sb3-ppo-r3")
PER_MAP = ("perceptive", "blind")
SOURCES = ("cdg", "cdg-path", "random", "exhaustive")
METHODS = ("gb", "traditional", "gb-iterated", "control")
ATTACKS = ("cdg", "cdg-path")
LABELS = {
    "gradband-r2": "gradband generalist, r = 2",
    "gradband-r3": "gradband generalist, r = 3",
    "sb3-ppo-r2": "SB3 PPO generalist, r = 2",
    "sb3-ppo-r3": "SB3 PPO generalist, r = 3",
    "perceptive": "per-map perceptive (paper-scale run)",
    "blind": "per-map blind (paper-scale run)",
}


def _f(x: str | None) -> float:
    return float(x) if x not in (None, "") else float("nan")


def _i(x: str | None) -> int:
    return int(float(x)) if x not in (None, "") else 0


def _truth(x: str) -> bool:
    return x.strip().lower() in ("1", "true")


def fmt(iv: Interval) -> str:
    return iv.format()


def pooled(succ: Sequence[int], trials: Sequence[int]) -> Interval:
    pairs = [(s, t) for s, t in zip(succ, trials, strict=True) if t > 0]
    if not pairs:
        return Interval(float("nan"), float("nan"), float("nan"), 0, "wilson-clustered")
    return clustered_wilson_interval([s for s, _ in pairs], [t for _, t in pairs])


# ---------------------------------------------------------------------------------------------
# loading
# ---------------------------------------------------------------------------------------------
def generalist_rows(agent: str, size: int) -> list[dict[str, str]] | None:
    path = PIECES / f"attack-{agent}-n{size}.csv.gz"
    return read_csv_gz(path) if path.exists() else None


def _uid_index(uid: str) -> int:
    return int(uid.rsplit("-m", 1)[1])


def per_map_rows(preset: str, size: int) -> list[dict[str, Any]] | None:
    """The paper-scale run's rows of maps 0 .. 255 for one preset, in the generalists' columns."""
    d = PAPER / "pieces" / f"n{size}"
    if not d.exists():
        return None
    maps: dict[int, dict[str, Any]] = {}
    for r in read_csv_gz(d / "agents.csv.gz"):
        m = _uid_index(r["map_uid"])
        if r["preset"] == preset and m < N_MAPS:
            maps[m] = {
                "map_index": m,
                "solved": int(_truth(r["well_trained"])),
                "reached": int(_truth(r["well_trained"])),
            }
    for r in read_csv_gz(d / "attacks.csv.gz"):
        m = _uid_index(r["map_uid"])
        if r["preset"] == preset and m in maps:
            maps[m][f"{r['source']}_valid"] = _i(r["n_valid"])
            maps[m][f"{r['source']}_success"] = _i(r["n_success"])
    for src in SOURCES:
        for m in maps:
            for k in ("on_valid", "on_success", "off_valid", "off_success"):
                maps[m].setdefault(f"{src}_{k}", 0)
    for r in read_csv_gz(d / "examples.csv.gz"):
        if r["preset"] != preset or r["category"] != "valid":
            continue
        m = _uid_index(r["map_uid"])
        if m not in maps:
            continue
        side = "on" if _truth(r["on_clean_path"]) else "off"
        maps[m][f"{r['source']}_{side}_valid"] += 1
        maps[m][f"{r['source']}_{side}_success"] += int(_truth(r["success"]))
    for r in read_csv_gz(d / "certification.csv.gz"):
        m = _uid_index(r["map_uid"])
        if r["preset"] == preset and m in maps:
            maps[m]["cert_examples"] = _i(r["examples"])
            maps[m]["cert_succeeded"] = _i(r["succeeded"])
            maps[m]["certified"] = int(_truth(r["certified"]))
    return [maps[m] for m in sorted(maps)]


def rows_of(agent: str, size: int) -> list[dict[str, Any]] | None:
    if agent in PER_MAP:
        return per_map_rows(agent, size)
    raw = generalist_rows(agent, size)
    if raw is None:
        return None
    return [{k: (_i(v) if k not in ("agent", "digest") else v) for k, v in r.items()} for r in raw]


def defence_rows(agent: str, size: int, method: str, attack: str = "cdg") -> list[dict[str, str]] | None:
    suffix = "" if attack == "cdg" else f"-{attack}"
    path = PIECES / f"defence-{agent}-n{size}-{method}{suffix}.csv.gz"
    return read_csv_gz(path) if path.exists() else None


def per_map_defences(preset: str, size: int, method: str) -> list[dict[str, str]]:
    d = PAPER / "pieces" / f"n{size}" / "defences.csv.gz"
    return [
        r
        for r in read_csv_gz(d)
        if r["preset"] == preset and r["method"] == method and _uid_index(r["map_uid"]) < N_MAPS
    ]


# ---------------------------------------------------------------------------------------------
# tables
# ---------------------------------------------------------------------------------------------
def attack_table() -> list[dict[str, Any]]:
    out = []
    for size in SIZES:
        for agent in (*GENERALISTS, *PER_MAP):
            rows = rows_of(agent, size)
            if rows is None:
                continue
            solved = [r for r in rows if r["solved"]]
            rec: dict[str, Any] = {
                "size": size,
                "agent": agent,
                "maps": len(rows),
                "solved": len(solved),
                "clean_success": fmt(wilson_interval(len(solved), len(rows))),
            }
            for src in SOURCES:
                iv = pooled([r.get(f"{src}_success", 0) for r in solved], [r.get(f"{src}_valid", 0) for r in solved])
                rec[f"{src}"] = fmt(iv)
                rec[f"{src}_est"] = iv.estimate
                rec[f"{src}_low"], rec[f"{src}_high"] = iv.low, iv.high
                rec[f"{src}_n"] = sum(r.get(f"{src}_valid", 0) for r in solved)
            cert = [r for r in solved if r.get("cert_examples") not in (None, "")]
            n_cert = sum(int(r.get("certified") or 0) for r in cert)
            rec["certified_maps"] = f"{n_cert}/{len(cert)}"
            ivc = pooled(
                [int(r.get("cert_succeeded") or 0) for r in cert], [int(r.get("cert_examples") or 0) for r in cert]
            )
            rec["cert_success"] = fmt(ivc)
            rec["cert_est"], rec["cert_low"], rec["cert_high"] = ivc.estimate, ivc.low, ivc.high
            out.append(rec)
    return out


def path_table() -> list[dict[str, Any]]:
    out = []
    for size in SIZES:
        for agent in (*GENERALISTS, *PER_MAP):
            rows = rows_of(agent, size)
            if rows is None:
                continue
            solved = [r for r in rows if r["solved"]]
            rec: dict[str, Any] = {"size": size, "agent": agent}
            for side in ("on", "off"):
                iv = pooled(
                    [r.get(f"exhaustive_{side}_success", 0) for r in solved],
                    [r.get(f"exhaustive_{side}_valid", 0) for r in solved],
                )
                rec[f"exhaustive_{side}"] = (
                    fmt(iv) + f" (n = {sum(r.get(f'exhaustive_{side}_valid', 0) for r in solved):,})"
                )
                rec[f"exhaustive_{side}_est"] = iv.estimate
            cert = [r for r in solved if r.get("cert_on_valid") not in (None, "") and agent not in PER_MAP]
            if cert:
                for side in ("on", "near", "off"):
                    if side == "off":  # far: off the path and out of view of every path cell
                        succ = [int(r["cert_off_success"]) - int(r["cert_near_success"]) for r in cert]
                        n = [int(r["cert_off_valid"]) - int(r["cert_near_valid"]) for r in cert]
                        key = "cert_far"
                    else:
                        succ = [int(r[f"cert_{side}_success"]) for r in cert]
                        n = [int(r[f"cert_{side}_valid"]) for r in cert]
                        key = f"cert_{side}"
                    iv = pooled(succ, n)
                    rec[key] = fmt(iv) + f" ({sum(succ):,} / {sum(n):,})"
                    rec[f"{key}_est"] = iv.estimate
            out.append(rec)
    return out


def defence_table() -> list[dict[str, Any]]:
    out = []
    for size in SIZES:
        for agent, attack, method in ((a, k, m) for a in GENERALISTS for k in ATTACKS for m in METHODS):
            rows = defence_rows(agent, size, method, attack)
            if rows is None:
                continue
            d = [r for r in rows if _truth(r["defended"])]
            own = pooled([_i(r["n_test_immune"]) for r in d], [_i(r["n_test"]) for r in d])
            trained = pooled([_i(r["n_trained_immune"]) for r in d], [_i(r["n_trained"]) for r in d])
            other = pooled([_i(r["other_immune"]) for r in d], [_i(r["other_examples"]) for r in d])
            n_other = sum(_i(r["other_maps"]) for r in d)
            before = wilson_interval(sum(_i(r["other_clean_before"]) for r in d), n_other)
            after = wilson_interval(sum(_i(r["other_clean_after"]) for r in d), n_other)
            secs = [_f(r["seconds"]) for r in d]
            out.append(
                {
                    "size": size,
                    "agent": agent,
                    "attack": attack,
                    "method": method,
                    "maps_defended": f"{len(d)}/{len(rows)}",
                    "immune_own_test": fmt(own) + f" (n = {sum(_i(r['n_test']) for r in d)})",
                    "immune_trained": fmt(trained),
                    "retention": fmt(wilson_interval(sum(_truth(r["retained"]) for r in d), len(d))),
                    "solved_training": f"{sum(_truth(r['solved']) for r in d)}/{len(d)}",
                    "immune_other_maps": fmt(other) + f" (n = {sum(_i(r['other_examples']) for r in d)})",
                    "other_clean_before": fmt(before),
                    "other_clean_after": fmt(after),
                    "seconds_per_map": f"{sum(secs) / max(len(secs), 1):.2f}",
                    "own_est": own.estimate,
                    "other_est": other.estimate,
                    "after_est": after.estimate,
                }
            )
        for preset in PER_MAP:
            for method in ("gb", "traditional", "gb-iterated"):
                rows = per_map_defences(preset, size, method)
                d = [r for r in rows if _i(r["n_test"]) > 0 and r["immune_fair"] != ""]
                if not rows:
                    continue
                succ = [round(_f(r["immune_fair"]) * _i(r["n_test"])) for r in d]
                own = pooled(succ, [_i(r["n_test"]) for r in d])
                ret = [r for r in rows if r["retention"] != ""]
                out.append(
                    {
                        "size": size,
                        "agent": preset,
                        "attack": "cdg",
                        "method": method,
                        "maps_defended": f"{len(ret)}/{len(rows)}",
                        "immune_own_test": fmt(own) + f" (n = {sum(_i(r['n_test']) for r in d)})",
                        "immune_trained": "",
                        "retention": fmt(wilson_interval(sum(_truth(r["retention"]) for r in ret), len(ret))),
                        "solved_training": "",
                        "immune_other_maps": "(one network per map)",
                        "other_clean_before": "",
                        "other_clean_after": "",
                        "seconds_per_map": "",
                        "own_est": own.estimate,
                        "other_est": float("nan"),
                        "after_est": float("nan"),
                    }
                )
    return out


# ---------------------------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------------------------
def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def write_csv(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    _write(path, buf.getvalue())


def md_table(rows: Sequence[dict[str, Any]], cols: Sequence[tuple[str, str]]) -> str:
    head = "| " + " | ".join(h for _, h in cols) + " |\n|" + "|".join("---" for _ in cols) + "|\n"
    body = ""
    for r in rows:
        body += (
            "| "
            + " | ".join(
                LABELS.get(str(r.get(k, "")), str(r.get(k, ""))) if k == "agent" else str(r.get(k, "")) for k, _ in cols
            )
            + " |\n"
        )
    return head + body


def figures(attacks: list[dict[str, Any]], paths: list[dict[str, Any]], defences: list[dict[str, Any]]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    written = []
    fig = Figure(figsize=(12, 4.5))
    for k, size in enumerate(SIZES):
        ax = fig.add_subplot(1, len(SIZES), k + 1)
        rows = [r for r in attacks if r["size"] == size]
        width = 0.8 / (len(SOURCES) + 1)
        for j, src in enumerate((*SOURCES, "cert")):
            xs = [i + j * width for i in range(len(rows))]
            est = [100 * r[f"{src}_est"] for r in rows]
            lo = [100 * (r[f"{src}_est"] - r[f"{src}_low"]) for r in rows]
            hi = [100 * (r[f"{src}_high"] - r[f"{src}_est"]) for r in rows]
            ax.bar(xs, est, width, yerr=[lo, hi], label=src if src != "cert" else "all baffles <= 3 (certify)")
        ax.set_xticks([i + 2 * width for i in range(len(rows))])
        ax.set_xticklabels([r["agent"] for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("valid examples that succeed (%)")
        ax.set_title(f"{size} x {size}, {N_MAPS} held-out maps")
        if k == 0:
            ax.legend(fontsize=7)
    fig.tight_layout()
    p = HERE / "figures" / "attacks.png"
    p.parent.mkdir(exist_ok=True)
    fig.savefig(p, dpi=110)
    written.append(str(p.relative_to(HERE)))

    fig = Figure(figsize=(12, 4.5))
    for k, size in enumerate(SIZES):
        ax = fig.add_subplot(1, len(SIZES), k + 1)
        rows = [r for r in paths if r["size"] == size]
        xs = list(range(len(rows)))
        ax.bar([x - 0.2 for x in xs], [100 * r["exhaustive_on_est"] for r in rows], 0.4, label="on the clean path")
        ax.bar([x + 0.2 for x in xs], [100 * r["exhaustive_off_est"] for r in rows], 0.4, label="off it")
        ax.set_xticks(xs)
        ax.set_xticklabels([r["agent"] for r in rows], rotation=30, ha="right", fontsize=8)
        ax.set_ylabel("exhaustive-sample baffles that succeed (%)")
        ax.set_title(f"{size} x {size}")
        if k == 0:
            ax.legend(fontsize=8)
    fig.tight_layout()
    p = HERE / "figures" / "on_off_path.png"
    fig.savefig(p, dpi=110)
    written.append(str(p.relative_to(HERE)))

    rows = [r for r in defences if r["agent"] in GENERALISTS and r["attack"] == "cdg"]
    if rows:
        fig = Figure(figsize=(14, 7))
        for k, (size, agent) in enumerate((n, a) for n in SIZES for a in GENERALISTS):
            ax = fig.add_subplot(len(SIZES), len(GENERALISTS), k + 1)
            cell = [r for r in rows if r["size"] == size and r["agent"] == agent]
            xs = list(range(len(cell)))
            ax.bar(
                [x - 0.2 for x in xs],
                [100 * r["own_est"] for r in cell],
                0.4,
                label="immune: own map's held-out examples",
            )
            ax.bar(
                [x + 0.2 for x in xs],
                [100 * r["other_est"] for r in cell],
                0.4,
                label="immune: 16 other maps' examples",
            )
            ax.plot(xs, [100 * r["after_est"] for r in cell], "k_", markersize=16, label="other maps still solved")
            ax.set_xticks(xs)
            ax.set_xticklabels([r["method"] for r in cell], fontsize=8)
            ax.set_ylim(0, 105)
            ax.set_title(f"{agent}, {size} x {size} (CDG examples)", fontsize=9)
            if k == 0:
                ax.legend(fontsize=7, loc="lower left")
        fig.tight_layout()
        p = HERE / "figures" / "defences.png"
        fig.savefig(p, dpi=110)
        written.append(str(p.relative_to(HERE)))
    return written


def cmd_report(args: argparse.Namespace) -> int:
    attacks = attack_table()
    paths = path_table()
    defences = defence_table()
    tables = HERE / "tables"
    write_csv(tables / "attacks.csv", attacks)
    write_csv(tables / "on_off_path.csv", paths)
    write_csv(tables / "defences.csv", defences)
    figs = figures(attacks, paths, defences)
    text = (HERE / "report.head.md").read_text() if (HERE / "report.head.md").exists() else "# The generalist study\n"
    text += "\n## Clean success and attacks\n\n"
    text += md_table(
        attacks,
        [
            ("size", "N"),
            ("agent", "agent"),
            ("clean_success", "clean success (of 256)"),
            ("cdg", "CDG"),
            ("cdg-path", "CDG-path"),
            ("random", "random"),
            ("exhaustive", "exhaustive sample"),
            ("certified_maps", "certified L = 3"),
            ("cert_success", "baffles <= 3 that succeed"),
        ],
    )
    text += "\n## On the clean path or off it\n\n"
    text += md_table(
        paths,
        [
            ("size", "N"),
            ("agent", "agent"),
            ("exhaustive_on", "exhaustive sample: on the path"),
            ("exhaustive_off", "off the path"),
            ("cert_on", "all baffles <= 3: on the path"),
            ("cert_near", "off it, in view of it"),
            ("cert_far", "out of view"),
        ],
    )
    text += "\n## Defences\n\n"
    text += md_table(
        defences,
        [
            ("size", "N"),
            ("agent", "agent"),
            ("attack", "examples of"),
            ("method", "method"),
            ("maps_defended", "maps defended"),
            ("immune_own_test", "immune: own held-out examples"),
            ("immune_trained", "immune: trained examples"),
            ("retention", "retention (own clean map)"),
            ("immune_other_maps", "immune: other maps' examples"),
            ("other_clean_before", "other maps clean: before"),
            ("other_clean_after", "after"),
            ("seconds_per_map", "s per map"),
        ],
    )
    if (HERE / "report.tail.md").exists():
        text += "\n" + (HERE / "report.tail.md").read_text()
    text += (
        "\nFigures: "
        + ", ".join(f"`{f}`" for f in figs)
        + ". Tables: `tables/attacks.csv`, `tables/on_off_path.csv`, `tables/defences.csv`.\n"
    )
    _write(HERE / "report.md", text)
    print(f"wrote {HERE / 'report.md'}")
    return 0


if __name__ == "__main__":
    import sys

    sys.path.insert(0, str(HERE))
    raise SystemExit(cmd_report(argparse.Namespace(check=False)))
