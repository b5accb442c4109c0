"""How often does a 32-map study's 95 % interval hold the 1,000-map mean?

    PYTHONPATH=src python results/paper-scale/coverage.py [--block 32] [--source cdg] [--method t]

For every size and preset with at least 900 well-trained maps in ``pieces/``, the maps are cut into
consecutive blocks of ``--block`` map indices (the sweep's own jobs, for 32). Each block's Student-t
interval of the per-map precision (``gradband.stats.t_interval``, as the report computes it) is
checked against the mean over all the maps of that size and preset. A block with fewer than two
thirds of its maps well trained and with a precision is left out. Nominal coverage is 95 %; the
blocks are part of the mean they are checked against, which if anything raises the coverage found.

``--method percentile`` or ``bca`` checks a bootstrap interval instead (``scipy.stats.bootstrap``,
9,999 resamples, a fixed seed per block), to see whether it covers better than Student-t on the
skewed per-map precision; the toolkit's report itself uses Student-t.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
from scipy import stats

from gradband.experiments.sweep_config import map_index
from gradband.stats import t_interval

PIECES = Path(__file__).resolve().parent / "pieces"


def per_map(source: str) -> dict[tuple[int, str], dict[int, float]]:
    """(size, preset) -> map index -> precision of ``source``, well-trained maps only."""
    out: dict[tuple[int, str], dict[int, float]] = defaultdict(dict)
    for piece in sorted(PIECES.iterdir()):
        with gzip.open(piece / "agents.csv.gz", "rt", newline="") as f:
            well = {(r["job_id"], r["map_uid"]) for r in csv.DictReader(f) if r["well_trained"] == "true"}
        with gzip.open(piece / "attacks.csv.gz", "rt", newline="") as f:
            for r in csv.DictReader(f):
                if r["source"] != source or (r["job_id"], r["map_uid"]) not in well or r["precision"] == "":
                    continue
                x = float(r["precision"])
                if math.isnan(x):
                    continue  # no valid example on this map
                size, preset = int(r["job_id"].split("-")[0][1:]), r["preset"]
                index = map_index(r["map_uid"])
                if index is not None:
                    out[(size, preset)][index] = x
    return out


def interval(block: list[float], method: str, seed: int) -> tuple[float, float]:
    """The block's 95 % interval of the mean by ``method`` (t, percentile or bca)."""
    if method == "t":
        iv = t_interval(block)
        return iv.low, iv.high
    x = np.asarray(block)
    if np.all(x == x[0]):
        return float(x[0]), float(x[0])  # no spread: every resample has the same mean
    res = stats.bootstrap((x,), np.mean, n_resamples=9999, method=method, random_state=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--block", type=int, default=32, help="maps per block (a small study's size)")
    p.add_argument("--source", default="cdg", help="attack: cdg, cdg-path, random, exhaustive")
    p.add_argument("--method", default="t", choices=["t", "percentile", "bca"], help="interval to check")
    args = p.parse_args()
    print("| N | preset | maps | mean % | blocks whose interval holds the mean | mean below / above the interval |")
    print("|---:|---|---:|---:|---:|---|")
    held = total = low = high = 0
    for (size, preset), maps in sorted(per_map(args.source).items()):
        if len(maps) < 900:
            continue
        full = sum(maps.values()) / len(maps)
        h = n = lo = hi = 0
        for start in range(0, max(maps) + 1, args.block):
            block = [x for i, x in maps.items() if start <= i < start + args.block]
            if len(block) < 2 * args.block / 3:
                continue
            a, b = interval(block, args.method, seed=start)
            n += 1
            h += a <= full <= b
            lo += full < a
            hi += full > b
        print(f"| {size} | {preset} | {len(maps)} | {100 * full:.1f} | {h}/{n} | {lo} / {hi} |")
        held, total, low, high = held + h, total + n, low + lo, high + hi
    print(f"\nAll: {held}/{total} = {100 * held / total:.1f} % held; the mean below / above: {low} / {high}.")


if __name__ == "__main__":
    main()
