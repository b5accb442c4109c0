"""One result store from several run directories or their exported tables (ours: the paper ran
its experiment in one piece; this lets the full 10 sizes x 1,000 maps x 2 presets run in pieces,
on different machines, and be reported once).

A *source* is either a sweep's run directory (``RUN_DIR/results.sqlite``) or a directory of
tables written by ``gradband export --format csv`` or ``--format csv.gz`` (``<table>.csv`` or
``<table>.csv.gz``, header row, cells typed by :data:`gradband.experiments.columns.STORE_COLUMNS`).
:func:`merge_sources` copies every source's rows into a fresh store with the current
:data:`~gradband.experiments.store.SCHEMA`: a table or column absent in an older source stays
empty (NULL) for its rows. It records every source and its code revision(s) in the ``runs``
table (key ``merged_sources``, JSON) with notes on what the merge did (``merge_notes``), which
the report prints (:mod:`gradband.report.markdown`).

What must agree, and what is refused (each a one-line :class:`MergeError` naming the source, its
file and line where there is one):

- the *settings* of the sources' run configurations: every key of the sections ``[env]``,
  ``[train]``, ``[model]``, ``[cdg]``, ``[validation]``, ``[defence]``, ``[baseline]``,
  ``[certify]`` that two sources both record must have one value, since the report pools every
  job of a size, preset and density into one number, and a number pooled over two settings would
  mean neither. The sweep's own keys (``sizes``, ``seeds``, ``maps_per_size``, ...) and
  ``[execution]`` may differ: that is what splitting a run into pieces changes. A key that only
  some sources record (a setting added to the code between two pieces) is not refused; the report
  names it. The wall-clock budgets (:data:`CLOCK_KEYS`, ours) may differ too: a budget changes
  a job's rows only where it ended a stage, and the merged store records every job's budgets
  (``runs`` key ``clock_budgets``), so that the report's table of the stages the clock ended
  (:func:`gradband.report.queries.clock_table`) shows which pooled numbers a budget bounds; the
  report notes the differing budgets;
- a job id in two sources with different rows (timing columns,
  :data:`~gradband.experiments.store.TIMING_COLUMNS`, aside). Identical duplicates are copied once
  (from the first source) and the report says so; a job *failed* in one source and *done* in
  another is taken from the one where it is done, one failed in both is kept once (also said).
  Duplicates are compared on the columns both sources record, so a compact or older export of a
  job matches the job's store;
- a table file that cannot be read or parsed: not a regular file, bad gzip, not UTF-8, a line
  (or a CSV record) longer than :data:`TABLE_LINE_LIMIT` bytes, more than
  :data:`TABLE_FILE_LIMIT` bytes in all (decompressed), an unknown column, a row of the wrong
  length, a cell that does not fit its column's type or valid values
  (:data:`gradband.experiments.store.VALUE_RULES`; named by file, line and column), a result row
  whose job is not in the source's ``jobs`` table;
- a run directory's store that is not what gradband writes: every table and value is checked as
  the report checks it (:func:`gradband.experiments.store.open_reader`), and every query on it is
  bounded in time.

Every exported table is read by one reader, :func:`gradband.files.read_lines` (streamed, each
line read with a byte cap before the csv module sees it, the total capped), whether the export
was gzip'd or not.
"""

from __future__ import annotations

import csv
import json
import math
import os
import sqlite3
import tomllib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gradband.errors import GradbandError
from gradband.experiments.columns import COMPACT_ONLY_SOURCE, STORE_COLUMNS
from gradband.experiments.store import RESULT_TABLES, SCHEMA, TIMING_COLUMNS, VALUE_RULES, ResultStore, open_reader
from gradband.files import read_lines

__all__ = [
    "CLOCK_KEYS",
    "SETTINGS_SECTIONS",
    "TABLE_FILE_LIMIT",
    "TABLE_LINE_LIMIT",
    "MergeError",
    "MergeResult",
    "SourceInfo",
    "merge_sources",
    "source_kind",
]

#: The run-configuration sections that must agree between merged sources (module docstring).
SETTINGS_SECTIONS: tuple[str, ...] = ("env", "train", "model", "cdg", "validation", "defence", "baseline", "certify")

#: The settings that may differ between merged sources (ours): the per-job wall-clock budgets,
#: as ``(section, key)``. Where no job reached its budget, a run's rows are those it would have
#: had without one (the stop rules and update caps end every stage).
CLOCK_KEYS: tuple[tuple[str, str], ...] = (("train", "max_seconds"), ("defence", "max_seconds"))

#: Cap on one exported table file, decompressed (bytes): it bounds what one file can make the
#: reader read (rows are streamed into the store, never held all at once), a decompression bomb
#: included.
TABLE_FILE_LIMIT = 16 << 30

#: Cap on one line of an exported table, and on one CSV record (a quoted cell may span lines),
#: in bytes: the longest a gradband export writes is the ``runs`` table's job list, one JSON
#: cell of some 40 MB at the sweep's limits (100,000 jobs, 2,000,000 map indices). A longer line
#: is refused after ``TABLE_LINE_LIMIT + 1`` bytes of it are read, so no line is held whole.
TABLE_LINE_LIMIT = 128 << 20

_DB_FILE = "results.sqlite"


class MergeError(GradbandError):
    """Sources cannot be merged into one report (one line naming the source and the problem)."""


@dataclass(frozen=True)
class SourceInfo:
    """One merged source, as recorded in the merged store's ``runs`` table."""

    source: str
    """The source's path, as given."""
    kind: str
    """``run`` (a run directory) or ``export`` (a directory of exported tables)."""
    revision: str | None
    """The code revision that made the run (None: not recorded); for a source that is itself a
    merge, its sources' revisions, comma-separated."""
    version: str | None
    """The gradband version that made the run (None: not recorded)."""
    resumed_revision: str | None
    """The revision of the run's latest resume (None: never resumed, or not recorded)."""
    jobs: int
    """Jobs this source contributed to the merged store."""
    compact: bool = False
    """The export left out columns the report does not read (``gradband export --compact``)."""


@dataclass(frozen=True)
class MergeResult:
    """What :func:`merge_sources` did."""

    sources: tuple[SourceInfo, ...]
    """Every source, in the order given."""
    notes: tuple[str, ...] = field(default=())
    """Sentences on what the merge did beyond copying (skipped duplicates, partial settings)."""


def source_kind(path: Path) -> str:
    """``run`` when ``path`` holds ``results.sqlite``, ``export`` when it holds an exported
    ``jobs.csv`` / ``jobs.csv.gz``; otherwise :class:`MergeError`."""
    if not path.is_dir():
        raise MergeError(f"{path}: not a directory (a run directory or a directory of exported tables)")
    if (path / _DB_FILE).is_file():
        return "run"
    if any((path / f"jobs{ext}").exists() for ext in (".csv", ".csv.gz")):
        return "export"
    raise MergeError(f"{path}: neither a run directory ({_DB_FILE}) nor exported tables (jobs.csv or jobs.csv.gz)")


# ---------------------------------------------------------------------------------------------
# Reading one source: table -> rows as tuples in SCHEMA's column order
# ---------------------------------------------------------------------------------------------
Row = tuple[Any, ...]


def _sqlite_value(sql_type: str, value: Any) -> Any:
    return float(value) if sql_type == "REAL" and isinstance(value, int) else value


class _RunSource:
    """A run directory's store, opened query-only (as the report opens it: no -wal / -shm left)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.compact = False  # a run's store has every column
        self.db = path / _DB_FILE
        # Its tables and every value checked, its queries bounded in time (as the report's).
        self.con, self.have = open_reader(self.db)

    def columns(self, table: str) -> set[str]:
        """The columns of ``table`` this source records (empty: it has no such table)."""
        return self.have.get(table, set())

    def rows(self, table: str) -> Iterator[tuple[Row, str]]:
        """Every row of ``table`` (by job, then as written) and where it comes from."""
        if table not in self.have:
            return
        columns = SCHEMA[table]
        select = ", ".join(f'"{n}"' if n in self.have[table] else "NULL" for n, _ in columns)
        order = "key" if table == "runs" else "job_id, rowid"
        where = f"{self.db} table {table}"
        try:
            for r in self.con.execute(f'SELECT {select} FROM "{table}" ORDER BY {order}'):
                yield tuple(_sqlite_value(t, v) for (_, t), v in zip(columns, r)), where
        except sqlite3.Error as exc:
            raise MergeError(f"{self.db}: cannot read table {table} ({exc})") from None

    def close(self) -> None:
        self.con.close()


def _parse_cell(text: str, doc_type: str, sql_type: str) -> Any:
    """One CSV cell as written by :func:`gradband.experiments.columns.csv_cell`; ValueError if it
    does not fit its type (its valid values are checked by the caller)."""
    if text == "":
        return None
    if doc_type == "boolean":
        if text not in ("true", "false"):
            raise ValueError(f"not a boolean (true / false): {text[:60]!r}")
        flag = int(text == "true")
        return float(flag) if sql_type == "REAL" else flag
    try:
        if doc_type == "integer":
            return int(text)
        if doc_type == "real":
            return float(text)
    except ValueError:
        raise ValueError(f"not {'an integer' if doc_type == 'integer' else 'a real'}: {text[:60]!r}") from None
    return text


class _Records:
    """The lines of an exported table (:func:`gradband.files.read_lines`) for the csv module,
    refusing a CSV record (lines since :meth:`next_record`) of more than :data:`TABLE_LINE_LIMIT`
    characters, so that no quoted cell spanning lines grows without bound."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.lines = read_lines(
            path, line_limit=TABLE_LINE_LIMIT, total_limit=TABLE_FILE_LIMIT, error=MergeError, what="an exported table"
        )
        self.pending = 0

    def __iter__(self) -> Iterator[str]:
        for line in self.lines:
            self.pending += len(line)
            if self.pending > TABLE_LINE_LIMIT:
                raise MergeError(f"{self.path}: a CSV record longer than {TABLE_LINE_LIMIT:,} bytes")
            yield line

    def next_record(self) -> None:
        self.pending = 0

    def close(self) -> None:
        self.lines.close()


class _ExportSource:
    """A directory of exported tables (``<table>.csv`` or ``<table>.csv.gz``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.compact = False  # set from its runs table: an export of gradband export --compact
        self.headers: dict[str, set[str]] = {}

    def columns(self, table: str) -> set[str]:
        """The columns of ``table`` this source records (empty: no such file, or not read yet)."""
        return self.headers.get(table, set())

    def _file(self, table: str) -> Path | None:
        found = [p for p in (self.path / f"{table}.csv", self.path / f"{table}.csv.gz") if os.path.lexists(p)]
        if len(found) > 1:
            raise MergeError(f"{self.path}: both {found[0].name} and {found[1].name}: keep one")
        return found[0] if found else None

    def rows(self, table: str) -> Iterator[tuple[Row, str]]:
        path = self._file(table)
        if path is None:  # an older export: the table did not exist yet
            return
        yield from self._parse(table, path)

    def _parse(self, table: str, path: Path) -> Iterator[tuple[Row, str]]:
        columns = SCHEMA[table]
        docs = {c.name: c.type for c in STORE_COLUMNS[table]}
        rules = VALUE_RULES[table]
        sql_types = dict(columns)
        line = 0
        records = _Records(path)
        try:
            csv.field_size_limit(max(csv.field_size_limit(), TABLE_LINE_LIMIT))  # a cell is within its record
            reader = csv.reader(records, strict=True)
            header = next(reader, None)
            records.next_record()
            line = 1
            if header is None:
                raise MergeError(f"{path}: line 1: no header row")
            unknown = [n for n in header if n not in sql_types]
            if unknown:
                raise MergeError(
                    f"{path}: line 1: unknown column '{unknown[0][:60]}' for table {table} "
                    f"(columns: {', '.join(n for n, _ in columns)})"
                )
            if len(set(header)) != len(header):
                raise MergeError(f"{path}: line 1: a column is named twice")
            if "job_id" not in header and table != "runs":
                raise MergeError(f"{path}: line 1: no job_id column")
            self.headers[table] = set(header)
            where = {n: i for i, n in enumerate(header)}
            for cells in reader:
                records.next_record()
                line = reader.line_num
                if len(cells) != len(header):
                    raise MergeError(f"{path}: line {line}: {len(cells)} cells, the header has {len(header)}")
                values = []
                for name, sql_type in columns:
                    i = where.get(name)
                    if i is None:
                        values.append(None)
                        continue
                    try:
                        value = _parse_cell(cells[i], docs[name], sql_type)
                    except ValueError as exc:
                        raise MergeError(f"{path}: line {line}: column {name}: {exc}") from None
                    problem = rules[name].problem(value)
                    if problem is not None:
                        raise MergeError(f"{path}: line {line}: column {name}: {problem}")
                    values.append(value)
                yield tuple(values), f"{path}: line {line}"
        except csv.Error as exc:
            raise MergeError(f"{path}: line {line + 1}: malformed CSV ({exc})") from None
        finally:
            records.close()

    def close(self) -> None:
        pass


# ---------------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------------
def _settings(source: str, config_text: str | None) -> dict[str, Any] | None:
    if config_text is None:
        return None
    try:
        config = tomllib.loads(config_text)
    except tomllib.TOMLDecodeError as exc:
        raise MergeError(f"{source}: the run's recorded configuration is not TOML ({exc})") from None
    return {
        f"[{section}] {key}": value
        for section in SETTINGS_SECTIONS
        if isinstance(config.get(section), dict)
        for key, value in config[section].items()
    }


def _clock_key(section: str, key: str) -> str:
    return f"[{section}] {key}"


def _budget(value: Any) -> float | None:
    """A recorded wall-clock budget as seconds; None: no budget (``inf``) or not a number."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def _source_budgets(
    name: str, info: dict[str, Any], settings: dict[str, Any] | None
) -> tuple[dict[str, list[float | None]], list[float | None] | None]:
    """A source's wall-clock budgets: per job where the source is itself a merge (its
    ``clock_budgets``), and the budgets of its configuration's ``settings`` (``[train, defence]``
    seconds, None: none); None for a source that records no configuration."""
    per_job: dict[str, list[float | None]] = {}
    if info.get("clock_budgets"):
        try:
            per_job = {str(k): list(v) for k, v in json.loads(info["clock_budgets"]).items()}
        except (json.JSONDecodeError, AttributeError, TypeError):
            raise MergeError(f"{name}: the run's recorded clock_budgets is not a JSON object of lists") from None
    if settings is None:
        return per_job, None
    return per_job, [_budget(settings.get(_clock_key(section, key), math.inf)) for section, key in CLOCK_KEYS]


def _clock_note(names: Sequence[str], budgets: Sequence[list[float | None] | None]) -> list[str]:
    """The note naming the wall-clock budgets of each source, when they differ."""
    recorded = [(n, b) for n, b in zip(names, budgets) if b is not None]
    if len({tuple(b) for _, b in recorded}) < 2:
        return []
    parts = []
    for i, (section, key) in enumerate(CLOCK_KEYS):
        by_value: dict[float | None, list[str]] = {}
        for n, b in recorded:
            by_value.setdefault(b[i], []).append(f"`{n}`")
        if len(by_value) > 1:
            values = "; ".join(
                f"{'none' if v is None else f'{v:g} s'} in {', '.join(ns)}" for v, ns in by_value.items()
            )
            parts.append(f"`{_clock_key(section, key)}`: {values}")
    return [
        "Wall-clock budgets per job differ between sources (ours; a budget changes a job's results only "
        "where it ended a stage, listed in the table 'Wall-clock budgets'): " + " / ".join(parts) + "."
    ]


def _check_settings(names: Sequence[str], settings: Sequence[dict[str, Any] | None]) -> list[str]:
    """Refuse settings two sources record differently (:func:`_settings` of each); notes on keys
    only some record."""
    notes = [f"`{n}` records no run configuration." for n, s in zip(names, settings) if s is None]
    seen: dict[str, tuple[str, Any]] = {}
    clock = {_clock_key(section, key) for section, key in CLOCK_KEYS}
    for name, s in zip(names, settings):
        for key, value in (s or {}).items():
            if key in clock:  # may differ (CLOCK_KEYS); noted by _clock_note
                continue
            if key in seen and seen[key][1] != value:
                first, was = seen[key]
                raise MergeError(
                    f"{name}: {key} = {value!r} differs from {first}'s {was!r}: one report pools the jobs "
                    "of a size, preset and density, so its sources must share their settings"
                )
            seen.setdefault(key, (name, value))
    recorded = [s for s in settings if s is not None]
    partial = sorted(k for k in seen if any(k not in s for s in recorded))
    if partial:
        notes.append(
            "Settings recorded by only some sources (a setting added to the code between pieces): "
            + ", ".join(f"`{k} = {seen[k][1]!r}` (in `{seen[k][0]}`)" for k in partial)
            + "."
        )
    return notes


# ---------------------------------------------------------------------------------------------
# The merge
# ---------------------------------------------------------------------------------------------
_JOBS_NAMES = [n for n, _ in SCHEMA["jobs"]]
assert all(SCHEMA[t][0][0] == "job_id" for t in RESULT_TABLES)  # _merge_one reads a row's job as row[0]
_JOB_ID = _JOBS_NAMES.index("job_id")
_STATUS = _JOBS_NAMES.index("status")


def _comparable(table: str, row: Row, keep: set[str], compact: bool) -> Row:
    """``row`` on the columns ``keep`` (those both sources record) without its timing columns,
    with an empty text as NULL (CSV cannot tell them apart), and, when either source is a compact
    export, with the cells a compact export blanks (COMPACT_ONLY_SOURCE) blanked."""
    timing = TIMING_COLUMNS.get(table, frozenset())
    values = dict(zip((n for n, _ in SCHEMA[table]), row))
    if compact and table in COMPACT_ONLY_SOURCE:
        source, blanked = COMPACT_ONLY_SOURCE[table]
        if values["source"] != source:
            values.update(dict.fromkeys(blanked))
    return tuple(None if values[n] == "" else values[n] for n, _ in SCHEMA[table] if n in keep and n not in timing)


def _insert_sql(table: str) -> str:
    names = [n for n, _ in SCHEMA[table]]
    return f'INSERT INTO "{table}" ({", ".join(chr(34) + n + chr(34) for n in names)}) VALUES ({", ".join("?" * len(names))})'


def _job_rows(con: sqlite3.Connection, table: str, job_id: str) -> list[Row]:
    names = ", ".join(f'"{n}"' for n, _ in SCHEMA[table])
    return [
        tuple(_sqlite_value(t, v) for (_, t), v in zip(SCHEMA[table], r))
        for r in con.execute(f'SELECT {names} FROM "{table}" WHERE job_id = ? ORDER BY rowid', (job_id,))
    ]


def _merged_revisions(info: dict[str, Any]) -> str | None:
    """The revisions of a source that is itself a merge (its ``merged_sources``), in order, once
    each and comma-separated; None when it is not a merge or its sources recorded none."""
    try:
        inner = json.loads(info.get("merged_sources") or "[]")
    except json.JSONDecodeError:
        return None
    revisions = [s.get("revision") for s in inner if isinstance(s, dict)]
    seen = list(dict.fromkeys(r for r in revisions if isinstance(r, str) and r))
    return ", ".join(seen) or None


def merge_sources(paths: Sequence[str | os.PathLike[str]], db: str | os.PathLike[str]) -> MergeResult:
    """Copy the rows of every source (run directories or exported-table directories) into the
    fresh store ``db`` (module docstring: what is refused, what is noted).

    ``db`` must not exist yet; on an error it may be left partly written, so the caller builds it
    in a temporary directory (``gradband report`` does).
    """
    db = Path(db)
    if db.exists():
        raise MergeError(f"{db}: exists already (the merged store is made afresh)")
    names = [str(p) for p in paths]
    if len(set(names)) != len(names):
        raise MergeError(f"{next(n for n in names if names.count(n) > 1)}: given twice")
    readers: list[_RunSource | _ExportSource] = []
    try:
        for p in map(Path, paths):
            readers.append(_RunSource(p) if source_kind(p) == "run" else _ExportSource(p))
        infos = [{row[0]: row[1] for row, _ in r.rows("runs")} for r in readers]
        for reader, info in zip(readers, infos):
            reader.compact = isinstance(reader, _ExportSource) and "export_compact" in info
        settings = [_settings(n, i.get("config")) for n, i in zip(names, infos)]
        notes = _check_settings(names, settings)
        budgets = [_source_budgets(n, i, s) for n, i, s in zip(names, infos, settings)]
        notes += _clock_note(names, [b for _, b in budgets])
        with ResultStore(db) as store:
            # One transaction for the whole merge, on the store's own connection: the store is new and
            # ours, and ResultStore.write_job's per-job API would re-check and re-coerce every row.
            con = store._con
            con.execute("BEGIN IMMEDIATE")
            origin: dict[str, tuple[str, _RunSource | _ExportSource]] = {}
            contributed = []
            for name, reader in zip(names, readers):
                n, more = _merge_one(con, name, reader, origin)
                contributed.append(n)
                notes += more
            first = infos[0]
            sources = tuple(
                SourceInfo(
                    source=name,
                    kind="run" if isinstance(reader, _RunSource) else "export",
                    revision=info.get("revision") or _merged_revisions(info),
                    version=info.get("version"),
                    resumed_revision=info.get("resumed_revision"),
                    jobs=n,
                    compact=reader.compact,
                )
                for name, reader, info, n in zip(names, readers, infos, contributed)
            )
            run_rows = {
                "merged_sources": json.dumps([s.__dict__ for s in sources]),
                "merge_notes": json.dumps(notes),
            }
            if "config" in first:
                run_rows["config"] = first["config"]  # the settings agree (but for the budgets, kept per job below)
            # Every job's wall-clock budgets ([train, defence] seconds, null: none), from the source
            # it was taken from: they may differ between sources (CLOCK_KEYS).
            by_name = dict(zip(names, budgets))
            clock_budgets = {}
            for job_id, (name, _) in origin.items():
                per_job, own = by_name[name]
                if job_id in per_job:
                    clock_budgets[job_id] = per_job[job_id]
                elif own is not None:
                    clock_budgets[job_id] = own
            run_rows["clock_budgets"] = json.dumps(clock_budgets, sort_keys=True)
            con.executemany("INSERT OR REPLACE INTO runs (key, value) VALUES (?, ?)", list(run_rows.items()))
            con.execute("COMMIT")
    finally:
        for r in readers:
            r.close()
    return MergeResult(sources, tuple(notes))


def _merge_one(
    con: sqlite3.Connection,
    name: str,
    reader: _RunSource | _ExportSource,
    origin: dict[str, tuple[str, _RunSource | _ExportSource]],
) -> tuple[int, list[str]]:
    """Copy one source's jobs and rows; ``origin`` maps every job id merged so far to its source
    (name and reader). Returns the jobs this source contributed and the notes.

    A job already merged is compared on the columns both sources record (an older export lacks
    newer ones, a compact one those of :data:`gradband.experiments.columns.COMPACT_DROP`); a table only one of them records
    is not compared."""
    notes: list[str] = []
    take: set[str] = set()
    check: dict[str, Row] = {}
    jobs_sql = _insert_sql("jobs")
    for row, where in reader.rows("jobs"):
        job_id = row[_JOB_ID]
        if job_id is None:
            raise MergeError(f"{where}: a job without a job_id")
        if job_id in take or job_id in check:
            raise MergeError(f"{where}: job {job_id} is listed twice")
        if job_id not in origin:
            take.add(job_id)
            con.execute(jobs_sql, row)
            continue
        (old,) = _job_rows(con, "jobs", job_id)
        first = origin[job_id][0]
        if old[_STATUS] == "failed" and row[_STATUS] == "done":
            notes.append(f"Job `{job_id}` failed in `{first}` and is taken from `{name}`, where it is done.")
            for table in (*RESULT_TABLES, "jobs"):
                con.execute(f'DELETE FROM "{table}" WHERE job_id = ?', (job_id,))
            take.add(job_id)
            con.execute(jobs_sql, row)
        elif old[_STATUS] == "done" and row[_STATUS] == "failed":
            notes.append(f"Job `{job_id}` failed in `{name}` and is taken from `{first}`, where it is done.")
            check[job_id] = ()  # its rows (none: a failed job keeps none) are not compared
        elif old[_STATUS] == row[_STATUS] == "failed":
            notes.append(f"Job `{job_id}` failed in `{first}` and in `{name}`.")
            check[job_id] = ()  # no rows; the error texts may differ
        else:
            check[job_id] = row
    seen: dict[tuple[str, str], list[Row]] = {}
    for table in RESULT_TABLES:
        sql = _insert_sql(table)
        batch: list[Row] = []
        for row, where in reader.rows(table):
            job_id = row[0]
            if job_id in take:
                batch.append(row)
                if len(batch) >= 10_000:
                    con.executemany(sql, batch)
                    batch.clear()
            elif job_id in check:
                seen.setdefault((job_id, table), []).append(row)
            else:
                raise MergeError(f"{where}: a row of job {job_id!r}, which the source's jobs table does not list")
        con.executemany(sql, batch)
    identical = []
    for job_id, jobs_row in check.items():
        if jobs_row == ():
            continue
        first, earlier = origin[job_id]
        either_compact = reader.compact or earlier.compact
        for table in ("jobs", *RESULT_TABLES):
            keep = reader.columns(table) & earlier.columns(table)
            if not keep:
                continue  # a table one of the two does not record
            theirs = [jobs_row] if table == "jobs" else seen.get((job_id, table), [])
            ours = _job_rows(con, table, job_id)
            if [_comparable(table, r, keep, either_compact) for r in theirs] != [
                _comparable(table, r, keep, either_compact) for r in ours
            ]:
                raise MergeError(
                    f"{name}: job {job_id} is also in {first}, with different rows in table {table}: "
                    "the sources are not pieces of one run"
                )
        identical.append(job_id)
    if identical:
        notes.append(
            f"{len(identical)} job(s) of `{name}` are also in an earlier source with identical rows (timings aside) "
            f"and were copied once, from the earlier one: {', '.join(f'`{j}`' for j in sorted(identical))}."
        )
    for job_id in take:
        origin[job_id] = (name, reader)
    return len(take), notes
