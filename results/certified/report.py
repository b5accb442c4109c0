"""report.md of the certified-immunity study from its pieces (``python results/certified/study.py report``).

Reads ``pieces/oracle-*.csv``, ``defend-*.csv``, ``rounds-*.csv``, ``distil-*.csv`` and writes
``report.md`` (``report.head.md``, the tables, ``report.tail.md``). A piece that is missing shows
as "not run". Every number in the tables is counted from the pieces here.
"""

from __future__ import annotations

import csv
import math
import statistics
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path

HERE = Path(__file__).resolve().parent
PIECES = HERE / "pieces"
SIZES = (8, 10)
OBSERVATIONS = ("blind", "perceptive", "local")
LENGTHS = (1, 2, 3)
METHODS = ("clean", "gb", "traditional", "gr", "gb-iterated", "certified", "distilled")
NAMES = {
    "clean": "clean agent",
    "gb": "GB 1:N (paper)",
    "traditional": "traditional (paper)",
    "gr": "GR (paper)",
    "gb-iterated": "iterated GB (ours)",
    "certified": "certified training (ours)",
    "distilled": "oracle's policy distilled (ours)",
}


def read(name: str) -> list[dict[str, str]] | None:
    path = PIECES / name
    if not path.exists():
        return None
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def true(v: str) -> bool:
    return v in ("True", "true", "1")


def oracle_status(rows: list[dict[str, str]]) -> dict[int, dict[int, tuple[str, str]]]:
    """Per map and L: (status, how), closed under the two implications: infeasible at L makes every
    longer L infeasible (its baffles are among theirs), feasible at L every shorter L feasible (the
    same policy passes a subset of the maps). how: "computed", "implied"."""
    out: dict[int, dict[int, tuple[str, str]]] = defaultdict(dict)
    for r in rows:
        out[int(r["map_index"])][int(r["max_length"])] = (r["status"], "implied" if true(r["implied"]) else "computed")
    for per in out.values():
        for k in LENGTHS:
            if per[k][0] == "unknown":
                if any(per[j][0] == "infeasible" for j in LENGTHS if j < k):
                    per[k] = ("infeasible", "implied")
                elif any(per[j][0] == "feasible" for j in LENGTHS if j > k):
                    per[k] = ("feasible", "implied")
    return out


def distilled(n: int, obs: str) -> list[dict[str, str]] | None:
    """Every distillation piece of the size and view (one per L), concatenated; None: none run."""
    got = [read(f"distil-n{n}-{obs}-L{k}.csv") for k in LENGTHS]
    return None if all(g is None for g in got) else [r for g in got if g for r in g]


def witnesses(defend: list[dict[str, str]] | None, distil: list[dict[str, str]] | None) -> dict[int, set[int]]:
    """Per L, the maps on which some agent was certified (a policy that is immune: immunity is possible)."""
    out: dict[int, set[int]] = defaultdict(set)
    for r in (defend or []) + (distil or []):
        if true(r["certified"]):
            for k in LENGTHS:
                if k <= int(r["max_length"]):
                    out[k].add(int(r["map_index"]))
    return out


def sound(rows: list[dict[str, str]], method: str, length: int) -> list[dict[str, str]]:
    """The rows of ``method`` at L = ``length`` whose clean run was sound."""
    return [r for r in rows if r["method"] == method and int(r["max_length"]) == length and true(r["sound"])]


def pieces(prefix: str) -> Iterator[tuple[int, str, list[dict[str, str]]]]:
    """``(N, view, rows)`` of each piece ``<prefix>-n<N>-<view>.csv`` that ran, N over the study's
    sizes and 20."""
    for n in (*SIZES, 20):
        for obs in OBSERVATIONS:
            rows = read(f"{prefix}-n{n}-{obs}.csv")
            if rows is not None:
                yield n, obs, rows


def pct(a: int, b: int) -> str:
    return f"{a}/{b} ({100 * a / b:.0f} %)" if b else "n/a"


def oracle_table() -> list[str]:
    md = [
        "| N | view | L | maps | oracle: feasible | infeasible | unknown | certified agent (witness) | "
        "immunity possible (oracle or witness) | impossible (proved) | median oracle s / call |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n in SIZES:
        for obs in OBSERVATIONS:
            rows = read(f"oracle-n{n}-{obs}.csv")
            if rows is None:
                md.append(f"| {n} | {obs} | 1-3 | not run | | | | | | | |")
                continue
            st = oracle_status(rows)
            wit = witnesses(read(f"defend-n{n}-{obs}.csv"), distilled(n, obs))
            secs = [float(r["seconds"]) for r in rows if not true(r["implied"])]
            med = statistics.median(secs) if secs else float("nan")
            maps = sorted(st)
            for k in LENGTHS:
                feas = {m for m in maps if st[m][k][0] == "feasible"}
                inf = {m for m in maps if st[m][k][0] == "infeasible"}
                unk = {m for m in maps if st[m][k][0] == "unknown"}
                possible = feas | wit[k]
                if possible & inf:
                    raise AssertionError(f"n{n} {obs} L{k}: a certified agent on a map the oracle proved infeasible")
                md.append(
                    f"| {n} | {obs} | {k} | {len(maps)} | {len(feas)} | {len(inf)} | {len(unk)} | {len(wit[k])} | "
                    f"{pct(len(possible), len(maps))} | {pct(len(inf), len(maps))} | {med:.2f} |"
                )
    return md


def defence_table() -> list[str]:
    md = [
        "| N | view | L | " + " | ".join(NAMES[m] for m in METHODS) + " |",
        "|---:|---|---:|" + "---:|" * len(METHODS),
    ]
    for n, obs, rows in pieces("defend"):
        rows = rows + (distilled(n, obs) or [])
        for k in LENGTHS:
            cells = []
            for m in METHODS:
                rs = sound(rows, m, k)
                if not rs:
                    cells.append("-")
                    continue
                c = sum(true(r["certified"]) for r in rs)
                cells.append(f"{c}/{len(rs)}")
            if any(c != "-" for c in cells):
                md.append(f"| {n} | {obs} | {k} | " + " | ".join(cells) + " |")
    return md


def baffle_table() -> list[str]:
    """Succeeding baffles per map (mean over sound maps) and retention, per method."""
    md = [
        "| N | view | L | " + " | ".join(NAMES[m] for m in METHODS[:-1]) + " | retention, certified training |",
        "|---:|---|---:|" + "---:|" * len(METHODS),
    ]
    for n, obs, rows in pieces("defend"):
        for k in LENGTHS:
            cells = []
            for m in METHODS[:-1]:
                rs = sound(rows, m, k)
                cells.append(f"{statistics.mean(int(r['succeeded']) for r in rs):.1f}" if rs else "-")
            cert = sound(rows, "certified", k)
            if not cert:
                continue
            ret = sum(true(r["retained"]) for r in cert)
            md.append(f"| {n} | {obs} | {k} | " + " | ".join(cells) + f" | {pct(ret, len(cert))} |")
    return md


def target_table() -> list[str]:
    """Certified training against what is possible, per size, view and L where it ran: the maps it
    certified are possible (their agent is immune); on the others the oracle decides (its second,
    longer look, ``rest-*``, where run, else its first pass). The target: certified training
    certifies >= 50 % of the maps where immunity is possible."""
    md = [
        "| N | view | L | sound maps | certified by certified training | others: oracle feasible | infeasible | "
        "unknown | immunity possible | certified training / possible | distillation certifies, of the feasible "
        "others | either / possible |",
        "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for n, obs, drows in pieces("defend"):
        orows = read(f"oracle-n{n}-{obs}.csv")
        first = oracle_status(orows) if orows else {}
        for k in LENGTHS:
            cert = {int(r["map_index"]): r for r in sound(drows, "certified", k)}
            if not cert:
                continue
            done = {m for m, r in cert.items() if true(r["certified"])}
            others = sorted(set(cert) - done)
            rest = {int(r["map_index"]): r["status"] for r in read(f"rest-n{n}-{obs}-L{k}.csv") or []}
            status = {}
            for m in others:
                st = rest.get(m, "unknown")
                if st == "unknown" and m in first:
                    st = first[m][k][0]
                status[m] = st
            feas = [m for m in others if status[m] == "feasible"]
            inf = [m for m in others if status[m] == "infeasible"]
            unk = [m for m in others if status[m] == "unknown"]
            possible = len(done) + len(feas)
            dist = {int(r["map_index"]): r for r in distilled(n, obs) or [] if int(r["max_length"]) == k}
            rescued = [m for m in feas if m in dist and true(dist[m]["certified"])]
            ran_d = read(f"distil-n{n}-{obs}-L{k}.csv") is not None
            md.append(
                f"| {n} | {obs} | {k} | {len(cert)} | {len(done)} | {len(feas)} | {len(inf)} | {len(unk)} | "
                f"{possible} | {pct(len(done), possible)} | "
                f"{pct(len(rescued), len(feas)) if ran_d else 'not run'} | "
                f"{pct(len(done) + len(rescued), possible) if ran_d else 'n/a'} |"
            )
    return md


def rounds_table() -> list[str]:
    """Mean succeeding baffles per map after each round of certified training (accepted rounds)."""
    md = [
        "| N | view | L | " + " | ".join(f"round {r}" for r in range(6)) + " | rejected rounds |",
        "|---:|---|---:|" + "---:|" * 7,
    ]
    for n in (*SIZES, 20):
        for obs in OBSERVATIONS:
            rows = read(f"rounds-n{n}-{obs}.csv")
            if not rows:
                continue
            for k in LENGTHS:
                rs = [r for r in rows if int(r["max_length"]) == k]
                if not rs:
                    continue
                cells = []
                for rnd in range(6):
                    got = [int(r["succeeded"]) for r in rs if int(r["round"]) == rnd and true(r["accepted"])]
                    cells.append(f"{statistics.mean(got):.1f} (n={len(got)})" if got else "-")
                rejected = sum(not true(r["accepted"]) for r in rs)
                md.append(f"| {n} | {obs} | {k} | " + " | ".join(cells) + f" | {rejected} |")
    return md


def cost_table() -> list[str]:
    md = [
        "| N | view | L | method | s / map (maps retrained) | updates / map |",
        "|---:|---|---:|---|---:|---:|",
    ]
    for n, obs, rows in pieces("defend"):
        for m in METHODS[1:-1]:
            for k in LENGTHS:
                rs = [r for r in rows if r["method"] == m and int(r["max_length"]) == k and r["seconds"]]
                if not rs or (m != "certified" and k != 3):
                    continue
                finite = [float(r["seconds"]) for r in rs if math.isfinite(float(r["seconds"]))]
                s = statistics.mean(finite) if finite else math.nan
                u = statistics.mean(float(r["updates"]) for r in rs if r["updates"])
                md.append(f"| {n} | {obs} | {k if m == 'certified' else '-'} | {NAMES[m]} | {s:.2f} | {u:.0f} |")
    return md


def distil_table() -> list[str]:
    md = [
        "| N | view | L | maps distilled | agreement 100 % | certified | retained | "
        "clean success on 16 other maps: clean agent -> distilled copies |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for n in SIZES:
        for obs in OBSERVATIONS:
            for k in LENGTHS:
                rows = read(f"distil-n{n}-{obs}-L{k}.csv")
                if rows is None:
                    continue
                agree = sum(r["stop"] == "agreement 1.0000" for r in rows)
                judge = [float(r["judge_after"]) for r in rows if r.get("judge_after")]
                before = [float(r["judge_before"]) for r in rows if r.get("judge_before")]
                md.append(
                    f"| {n} | {obs} | {k} | {len(rows)} | {agree} | {sum(true(r['certified']) for r in rows)} | "
                    f"{sum(true(r['retained']) for r in rows)} | "
                    + (
                        f"{100 * statistics.mean(before):.0f} % -> {100 * statistics.mean(judge):.0f} %"
                        if judge and before
                        else "n/a"
                    )
                    + " |"
                )
    return md


def render_report() -> str:
    """report.md's text from the pieces (raises where a certified agent sits on a map the oracle proved infeasible)."""
    parts: list[str] = [(HERE / "report.head.md").read_text().rstrip("\n"), ""]
    for title, table in (
        ("## 1. Is immunity possible at all? (the oracle)", oracle_table()),
        ("## 2. Which defence certifies the agent (certified / sound agents)", defence_table()),
        ("## 3. The target: certified training where immunity is possible", target_table()),
        ("## 4. Succeeding baffles per map after each defence (mean over sound maps)", baffle_table()),
        ("## 5. Certified training round by round (mean succeeding baffles per map still in training)", rounds_table()),
        ("## 6. The oracle's policy distilled into the agent's network", distil_table()),
        ("## 7. Cost per agent", cost_table()),
    ):
        parts += [title, "", *table, ""]
    parts.append((HERE / "report.tail.md").read_text().rstrip("\n"))
    return "\n".join(parts) + "\n"


def write_report() -> Path:
    out = HERE / "report.md"
    out.write_text(render_report())
    return out


if __name__ == "__main__":
    print(write_report())
