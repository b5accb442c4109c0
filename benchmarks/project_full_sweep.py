"""Projected wall time of the paper-scale sweep (10 sizes x 1,000 maps, both presets) on this
machine, from the measured per-job cost of finished sweeps (issue 6).

    python benchmarks/project_full_sweep.py runs/random-study runs/scale-study

Cost per map = job wall seconds / maps in the job (each job runs on one core; the local backend
runs one job per core). Sizes not measured are interpolated linearly between measured sizes.
The full sweep's wall time = sum over sizes and presets of 1,000 x cost / workers.
"""

from __future__ import annotations

import argparse
import sqlite3
from collections import defaultdict

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "runs", nargs="+", metavar="RUN", help="a finished sweep's output directory (holding results.sqlite)"
    )
    args = p.parse_args()
    cost: dict[tuple[str, int], list[float]] = defaultdict(list)
    workers = 2
    for run in args.runs:
        con = sqlite3.connect(f"file:{run}/results.sqlite?mode=ro", uri=True)
        for size, preset, seconds, n in con.execute(
            "SELECT size, preset, seconds, n_maps FROM jobs WHERE status='done'"
        ):
            cost[(preset, int(size))].append(seconds / n)
    sizes = list(range(10, 101, 10))
    total = 0.0
    print("| N | perceptive s/map | blind s/map | measured? |")
    print("|---:|---:|---:|---|")
    for n in sizes:
        row = []
        for preset in ("perceptive", "blind"):
            known = sorted((s, float(np.mean(v))) for (p, s), v in cost.items() if p == preset)
            xs, ys = [k[0] for k in known], [k[1] for k in known]
            c = float(np.interp(n, xs, ys))
            row.append(c)
            total += 1000 * c / workers
        measured = all((p, n) in cost for p in ("perceptive", "blind"))
        print(f"| {n} | {row[0]:.2f} | {row[1]:.2f} | {'yes' if measured else 'interpolated'} |")
    print(f"\nprojected wall time, 10 sizes x 1,000 maps x 2 presets, {workers} workers: {total / 3600:.1f} h")


if __name__ == "__main__":
    main()
