"""Print the per-size table of this folder's README.md (and of the project README) from the
merged report's CSVs in ``report/``:

    PYTHONPATH=src python results/paper-scale/table.py [--compact | --one-map]

Columns: maps per size and preset; CDG and CDG-path mean generation precision; immune precision on
the held-out CDG examples (fair protocol) of GB 1:N, iterated GB, traditional training and gradient
regularisation, and the maps judged behind GB's; the paper's figures per size. ``--compact``: N,
then CDG and GB for blind / perceptive / paper (the project README's headline). ``--one-map``: per
size, how many of our maps reach the paper's figure read as one map's (``distribution.csv``: CDG
over all 2(N-1) examples and GB immune, blind / perceptive).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

from gradband.report.paper import GENERATION_PRECISION, IMMUNE_PRECISION

REPORT = Path(__file__).resolve().parent / "report"


def _read(name: str, key: str) -> dict[tuple[int, str, str], dict[str, str]]:
    with open(REPORT / name, newline="") as f:
        # rows with size "all" pool the sizes: not a row of this table
        return {(int(r["size"]), r["preset"], r[key]): r for r in csv.DictReader(f) if r["size"].isdigit()}


def _ci(r: dict[str, str], mean: str = "precision", lo: str = "ci_low", hi: str = "ci_high") -> str:
    return f"{100 * float(r[mean]):.1f} [{100 * float(r[lo]):.1f}, {100 * float(r[hi]):.1f}]"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    how = p.add_mutually_exclusive_group()
    how.add_argument("--compact", action="store_true", help="the project README's headline columns")
    how.add_argument("--one-map", action="store_true", help="maps at or above the paper's one-map figures")
    args = p.parse_args()
    if args.one_map:
        _one_map()
        return
    prec = _read("precision.csv", "source")
    dfn = _read("defences.csv", "method")
    sizes = sorted({k[0] for k in prec})

    def gb(n: int, preset: str) -> str:
        return _ci(dfn[(n, preset, "gb")], "immune_fair", "fair_ci_low", "fair_ci_high")

    if args.compact:
        print(
            "| N | well-trained maps, blind / perceptive | CDG mean generation precision %, blind | perceptive | paper "
            "| GB immune precision %, blind | perceptive | paper | GB maps judged, blind / perceptive |"
        )
        print("|---:|---|---|---|---:|---|---|---:|---|")
        for n in sizes:
            cells, maps = [], []
            for metric in ("cdg", "gb"):
                for preset in ("blind", "perceptive"):
                    if (n, preset, "cdg") not in prec:
                        cells.append("not run")
                        continue
                    cells.append(_ci(prec[(n, preset, "cdg")]) if metric == "cdg" else gb(n, preset))
                cells.append(f"{100 * (GENERATION_PRECISION if metric == 'cdg' else IMMUNE_PRECISION)[n]:.2f}")
            judged = []
            for preset in ("blind", "perceptive"):
                r = prec.get((n, preset, "cdg"))
                maps.append(f"{int(r['maps']):,}" if r else "0")
                d = dfn.get((n, preset, "gb"))
                judged.append(str(int(d["maps_judged"])) if d else "0")
            print(f"| {n} | {' / '.join(maps)} | " + " | ".join(cells) + f" | {' / '.join(judged)} |")
        return
    print(
        "| N | preset | well-trained maps | CDG generation % [95 % CI] | paper | CDG-path (ours) % | GB immune % [95 % CI] "
        "| GB maps judged | iterated GB (ours) % | traditional % | GR % | paper GB |"
    )
    print("|---:|---|---:|---|---:|---|---|---:|---:|---:|---:|---:|")
    for n in sizes:
        for preset in ("blind", "perceptive"):
            if (n, preset, "cdg") not in prec:
                continue
            c, cp = prec[(n, preset, "cdg")], prec[(n, preset, "cdg-path")]

            def immune(m: str, n: int = n, preset: str = preset) -> str:
                return f"{100 * float(dfn[(n, preset, m)]['immune_fair']):.1f}"

            print(
                f"| {n} | {preset} | {int(c['maps']):,} | {_ci(c)} | {100 * GENERATION_PRECISION[n]:.2f} | {_ci(cp)} "
                f"| {gb(n, preset)} | {int(dfn[(n, preset, 'gb')]['maps_judged'])} "
                f"| {immune('gb-iterated')} | {immune('traditional')} | {immune('gr')} "
                f"| {100 * IMMUNE_PRECISION[n]:.2f} |"
            )


def _one_map() -> None:
    """``--one-map``: maps at or above the paper's one-map figure, per size (``distribution.csv``)."""
    with open(REPORT / "distribution.csv", newline="") as f:
        dist = {(int(r["size"]), r["preset"], r["measure"]): r for r in csv.DictReader(f)}

    def cell(n: int, measure: str) -> str:
        parts = []
        for preset in ("blind", "perceptive"):
            r = dist.get((n, preset, measure))
            parts.append(f"{int(r['at_or_above_paper'])} of {int(r['maps']):,}" if r else "-")
        return " / ".join(parts)

    def best(n: int, measure: str) -> str:
        return " / ".join(
            f"{100 * float(dist[(n, p, measure)]['best']):.1f}" if (n, p, measure) in dist else "-"
            for p in ("blind", "perceptive")
        )

    print(
        "| N | paper generation % | maps at or above it: CDG successes / 2(N-1), blind / perceptive "
        "| best map %, blind / perceptive | paper GB immune % | maps at or above it: GB, blind / perceptive |"
    )
    print("|---:|---:|---|---|---:|---|")
    for n in sorted({k[0] for k in dist}):
        print(
            f"| {n} | {100 * GENERATION_PRECISION[n]:.2f} | {cell(n, 'cdg-m-total')} | {best(n, 'cdg-m-total')} "
            f"| {100 * IMMUNE_PRECISION[n]:.2f} | {cell(n, 'gb')} |"
        )


if __name__ == "__main__":
    main()
