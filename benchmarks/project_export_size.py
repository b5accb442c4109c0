"""Projected size of the paper-scale run's exported tables (10 sizes x 1,000 maps, both presets),
gzip'd in full and compact (``gradband export --format csv.gz [--compact]``), from a finished
sweep's export.

    gradband sweep --config sweep.toml --out runs/export-size   # sizes [10, 20], 32 maps, see below
    python benchmarks/project_export_size.py runs/export-size [runs/export-size-50 ...]

The sweep measured in the README: ``sizes = [10, 20]``, ``maps_per_size = maps_per_job = 32``,
``presets = ["perceptive", "blind"]``, ``defences = ["gb", "traditional", "gr", "gb-iterated"]``,
``baselines = ["random", "exhaustive"]``, ``attacks = ["cdg", "cdg-path", "certify"]``, the rest
defaults; and the same with ``sizes = [50]``, ``maps_per_size = maps_per_job = 8``. Bytes per map and preset at size N = the gzip'd size of each table's rows of that size
alone (header included, so slightly more than their share of one file), over the size's maps x
presets; sizes not measured are extrapolated by the least-squares line in N through the measured ones.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import sqlite3
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

from gradband.experiments.store import ResultStore


def per_map_bytes(run: Path, compact: bool) -> dict[int, float]:
    """Gzip'd export bytes per map and preset, per size of the run."""
    con = sqlite3.connect(f"file:{run}/results.sqlite?mode=ro", uri=True)
    try:
        size_of = dict(con.execute("SELECT job_id, size FROM jobs WHERE status='done'").fetchall())
        pairs = dict(con.execute("SELECT j.size, COUNT(*) FROM agents a JOIN jobs j USING(job_id) GROUP BY j.size"))
    finally:
        con.close()
    total: dict[int, int] = defaultdict(int)
    with tempfile.TemporaryDirectory() as tmp, ResultStore(run / "results.sqlite") as store:
        for path in store.export_csv(tmp, compress=True, compact=compact):
            rows = list(csv.reader(io.StringIO(gzip.decompress(path.read_bytes()).decode())))
            if "job_id" not in rows[0]:
                continue  # the runs table: a few kB once per export
            j = rows[0].index("job_id")
            for size in pairs:
                buf = io.StringIO()
                csv.writer(buf, lineterminator="\n").writerows(
                    [rows[0], *(r for r in rows[1:] if size_of.get(r[j]) == size)]
                )
                total[size] += len(gzip.compress(buf.getvalue().encode(), compresslevel=9, mtime=0))
    return {size: total[size] / pairs[size] for size in sorted(pairs)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "runs", nargs="+", type=Path, metavar="RUN", help="a finished sweep's directory (holding results.sqlite)"
    )
    args = p.parse_args()
    sizes = list(range(10, 101, 10))
    print("| export | " + " | ".join(f"N = {n} B/map" for n in sizes) + " | 10 sizes x 1,000 maps x 2 presets |")
    print("|---|" + "---:|" * (len(sizes) + 1))
    for compact in (False, True):
        measured = {size: b for run in args.runs for size, b in per_map_bytes(run, compact).items()}
        xs = np.array(list(measured), dtype=float)
        slope, intercept = (
            np.polyfit(xs, np.array(list(measured.values())), 1) if len(xs) > 1 else (0.0, *measured.values())
        )
        est = {n: measured.get(n, intercept + slope * n) for n in sizes}
        total = sum(est.values()) * 1000 * 2
        print(
            f"| csv.gz{' --compact' if compact else ''} | "
            + " | ".join(f"{est[n]:.0f}{'' if n in measured else '*'}" for n in sizes)
            + f" | {total / 1e6:.1f} MB |"
        )
    print("\n*: on the least-squares line in N through the measured sizes")


if __name__ == "__main__":
    main()
