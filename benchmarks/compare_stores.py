"""Compare two sweeps' result stores row by row, timings aside (a check that a change left results alone).

    python benchmarks/compare_stores.py RUN_A/results.sqlite RUN_B/results.sqlite

Every table both stores hold except ``runs`` (the configuration text and dates) and ``timings``,
on the columns both have except the wall-clock ones (``seconds``, ``train_seconds``,
``seconds_per_map``, ``finished_at``), is read in a fixed order and compared exactly. Prints one
line per table and, for a table that differs, the columns that differ and in how many rows (rows
matched by their position in that order). Exit status 0 when every table is identical, 1 otherwise.

Used for the issue "Any agent": a ``gradband sweep --quick`` made before the agent interface and
one made after it (with ``GRADBAND_FAST_MATH=1``, the arithmetic of before) are identical.
"""

from __future__ import annotations

import argparse
import sqlite3
import sys

#: Columns of wall-clock time (they differ between any two runs).
TIMING_COLUMNS = frozenset({"seconds", "train_seconds", "seconds_per_map", "finished_at"})
#: Tables left out: the run's own records and the stage timings.
SKIPPED_TABLES = frozenset({"runs", "timings"})


def _columns(con: sqlite3.Connection, table: str) -> list[str]:
    return [str(r[1]) for r in con.execute(f'PRAGMA table_info("{table}")')]


def compare(a: sqlite3.Connection, b: sqlite3.Connection) -> list[str]:
    """One line per table; a differing table's line names its differing columns."""
    tables_a = {str(r[0]) for r in a.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    tables_b = {str(r[0]) for r in b.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    lines = [f"{t}: only in one store" for t in sorted(tables_a ^ tables_b)]
    for table in sorted((tables_a & tables_b) - SKIPPED_TABLES):
        in_b = set(_columns(b, table))
        cols = [c for c in _columns(a, table) if c in in_b and c not in TIMING_COLUMNS]
        quoted = ", ".join(f'"{c}"' for c in cols)
        query = f'SELECT {quoted} FROM "{table}" ORDER BY {quoted}'
        rows_a, rows_b = a.execute(query).fetchall(), b.execute(query).fetchall()
        if rows_a == rows_b:
            lines.append(f"{table}: {len(rows_a)} rows, {len(cols)} columns: identical")
            continue
        counts: dict[str, int] = {}
        for ra, rb in zip(rows_a, rows_b):
            for c, x, y in zip(cols, ra, rb):
                if x != y:
                    counts[c] = counts.get(c, 0) + 1
        detail = ", ".join(f"{c} in {n} rows" for c, n in sorted(counts.items()))
        lines.append(f"{table}: {len(rows_a)} vs {len(rows_b)} rows: DIFFERENT ({detail or 'row counts'})")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", help="the first results.sqlite")
    p.add_argument("b", help="the second results.sqlite")
    args = p.parse_args(argv)
    a = sqlite3.connect(f"file:{args.a}?mode=ro", uri=True)
    b = sqlite3.connect(f"file:{args.b}?mode=ro", uri=True)
    try:
        lines = compare(a, b)
    finally:
        a.close()
        b.close()
    print("\n".join(lines))
    same = all(line.endswith("identical") for line in lines)
    print("all identical" if same else "the stores differ")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
