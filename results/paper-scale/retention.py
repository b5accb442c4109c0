"""Does the retraining's update cap explain a defended agent's lost retention?

    PYTHONPATH=src python results/paper-scale/retention.py

For every size and preset in ``pieces/``: GB's retrainings (round 1 of iterated GB, which is the
paper's 1:N training: the ``defence_rounds`` tables), the share that ran to ``[defence] max_updates``
of ``config.toml``, and the retention (the retrained agent still well trained on the clean map)
of all of them, of those at the cap and of those that stopped earlier.
"""

from __future__ import annotations

import csv
import gzip
import tomllib
from collections import defaultdict
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    cap = int(tomllib.loads((HERE / "config.toml").read_text())["defence"]["max_updates"])
    runs: dict[tuple[int, str], list[tuple[bool, bool]]] = defaultdict(list)  # (at cap, retained)
    for piece in sorted((HERE / "pieces").iterdir()):
        with gzip.open(piece / "defence_rounds.csv.gz", "rt", newline="") as f:
            for r in csv.DictReader(f):
                if r["round"] != "1" or r["retrained"] != "true":
                    continue  # a later round, or a map whose train split had nothing to retrain on
                size = int(r["job_id"].split("-")[0][1:])
                runs[(size, r["preset"])].append((int(r["updates"]) >= cap, r["retention"] == "true"))

    def pct(rows: list[tuple[bool, bool]]) -> str:
        return f"{100 * sum(k for _, k in rows) / len(rows):.1f}" if rows else "-"

    print(f"| N | preset | retrained | at the cap ({cap} updates) % | retention % | at the cap | below it |")
    print("|---:|---|---:|---:|---:|---:|---:|")
    for (size, preset), rows in sorted(runs.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        at = [x for x in rows if x[0]]
        below = [x for x in rows if not x[0]]
        print(
            f"| {size} | {preset} | {len(rows)} | {100 * len(at) / len(rows):.1f} | {pct(rows)} | {pct(at)} "
            f"| {pct(below)} |"
        )


if __name__ == "__main__":
    main()
