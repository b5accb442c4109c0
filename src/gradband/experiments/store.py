"""The result store of a sweep: one SQLite database (``RUN_DIR/results.sqlite``), stdlib only.

Tables and columns are declared once, in :data:`SCHEMA` (table -> ``(column, sqlite type)``);
opening a store creates missing tables and indexes and adds columns that :data:`SCHEMA` gained
since the database was made (``ALTER TABLE ... ADD COLUMN``), so extending a table is one edit.

- ``runs(key, value)``: the run itself: ``config`` (TOML), ``version``, ``revision`` (the code's
  revision, :func:`code_revision`; absent in stores made before it was recorded), ``created``,
  ``jobs`` (the expanded job list, JSON), and after a resume ``resumed`` / ``resumed_revision``;
- ``jobs``: one row per job with its status (``done`` / ``failed``), seconds and finish time;
- the *result tables* (:data:`RESULT_TABLES`: ``maps``, ``agents``, ``examples``, ``attacks``,
  ``defences``, ``timings``, and, ours, ``defence_rounds`` (the per-round rows of iterated
  gradient-band training), ``certification`` (straight-baffle certification of the clean agents),
  ``defence_judgements`` (every defended agent judged on every attack's example set) and
  ``spatial`` (the value map, descent, gradient function, band and clean path of each map, when
  the sweep's ``record_spatial`` is true)): what a job computed, each row carrying its ``job_id``.

Durability: the database is in WAL mode with ``synchronous=FULL``. A job's rows and its ``jobs``
row are written by :meth:`ResultStore.write_job` in ONE transaction, so a job is either wholly
visible or not at all. In WAL mode a commit has reached the WAL file (an OS write) when
``COMMIT`` returns, so killing the writer -- even with SIGKILL -- loses no committed job, under
``NORMAL`` already; ``FULL`` also fsyncs the WAL on every commit, so a power cut or an OS crash
loses none either. Its cost is one fsync per job (jobs take minutes), which is nothing. An
interrupted transaction is rolled back when the database is next opened. WAL also lets readers
(``gradband export``, a notebook) query while a sweep writes.

Only one process writes: the sweep's driver. Workers return rows; they never open the database.

Faults: every SQLite error of opening the store, of its writes and of its own reads is a
:class:`StoreError` (a GradbandError: one line on the command line) naming the database file and
the problem -- read-only, locked by another process (after :data:`BUSY_TIMEOUT` seconds), disk
full, not a database, corrupted, moved or deleted while open -- and what the store was doing
(``runs/x/results.sqlite: the database is read-only (attempt to write a readonly database) while
writing job n10-perceptive-d0.1-s0-c000``). :meth:`ResultStore.query` runs the caller's SQL and
leaves its errors as they are.

A store is input too (a run directory may come from anywhere): whoever reads one -- this store,
the report (:func:`gradband.report.queries.connect`), a merge (:mod:`gradband.experiments.merge`)
-- opens it through :class:`BoundedConnection` and checks it before use, each refusal one
StoreError naming the file:

- its layout (:func:`check_layout`): every table of :data:`SCHEMA` that it holds is a plain table
  (not a view, a virtual or WITHOUT ROWID table, an index's name), with no generated column and
  the declared types of :data:`SCHEMA`; it has no trigger; a reader also requires every table and
  column but those that older stores lack (:data:`LATER_TABLES`, the columns whose data
  dictionary entry says so);
- its values (:func:`check_values`, one SQL scan per table, :data:`VALUE_RULES`): a REAL column
  holds finite reals, INTEGER integers, TEXT text, each within the valid values of the data
  dictionary (:class:`gradband.experiments.columns.ColumnDoc` ``low`` / ``high``; a boolean 0 or
  1), NULL only where the dictionary says what NULL means (or a compact export leaves the column
  out); the message names the table, column, row and job;
- its time: every statement is stopped after :data:`QUERY_TIMEOUT` seconds (an SQLite progress
  handler), so that no view, trigger or query can run forever.
"""

from __future__ import annotations

import datetime as _dt
import gzip
import io
import math
import os
import re
import sqlite3
import subprocess
import time
import urllib.parse
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

from gradband.atomic import atomic_write_bytes, atomic_write_text
from gradband.errors import GradbandError
from gradband.escape import csv_writer
from gradband.experiments.columns import COMPACT_DROP, COMPACT_ONLY_SOURCE, STORE_COLUMNS, ColumnDoc, csv_cell

if TYPE_CHECKING:
    from gradband.experiments.sweep_config import JobSpec

__all__ = [
    "BUSY_TIMEOUT",
    "LATER_TABLES",
    "PRIMARY_KEYS",
    "QUERY_TIMEOUT",
    "RESULT_TABLES",
    "SCHEMA",
    "TIMING_COLUMNS",
    "VALUE_RULES",
    "BoundedConnection",
    "ResultStore",
    "StoreError",
    "ValueRule",
    "check_layout",
    "check_store",
    "check_values",
    "code_revision",
    "connect_bounded",
    "open_reader",
]

Column = tuple[str, str]

#: Every table: its columns, in order, with their SQLite types (INTEGER, REAL, TEXT, BLOB).
#: Booleans are stored as INTEGER 0 / 1. Add a column here and every store opened afterwards has it.
SCHEMA: dict[str, tuple[Column, ...]] = {
    "runs": (("key", "TEXT"), ("value", "TEXT")),
    "jobs": (
        ("job_id", "TEXT"),
        ("size", "INTEGER"),
        ("preset", "TEXT"),
        ("density", "REAL"),
        ("seed", "INTEGER"),
        ("chunk", "INTEGER"),
        ("n_maps", "INTEGER"),
        ("status", "TEXT"),
        ("seconds", "REAL"),
        ("finished_at", "TEXT"),
        ("error", "TEXT"),
    ),
    "maps": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("size", "INTEGER"),
        ("height", "INTEGER"),
        ("width", "INTEGER"),
        ("density", "REAL"),
        ("seed", "INTEGER"),
        ("map_index", "INTEGER"),
        ("digest", "TEXT"),
        ("shortest", "INTEGER"),
        ("obstacle_share", "REAL"),
        ("name", "TEXT"),
        ("file", "TEXT"),  # map-set runs: the map file (None for a random map)
        ("kind", "TEXT"),  # random / maze / room / empty / other (gradband.world.movingai.map_kind)
        ("pair", "INTEGER"),  # start/destination pair of the file (0: its own)
        ("start_x", "INTEGER"),
        ("start_y", "INTEGER"),
        ("goal_x", "INTEGER"),
        ("goal_y", "INTEGER"),
    ),
    "agents": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("well_trained", "INTEGER"),
        ("path_length", "INTEGER"),
        ("shortest", "INTEGER"),
        ("path_ratio", "REAL"),
        ("updates", "INTEGER"),  # update of the returned snapshot (the budget's end if never well trained)
        ("train_seconds", "REAL"),
        # Critic quality (gradband.agents.critic_quality; NULL in stores made before it was recorded).
        ("first_success_update", "INTEGER"),  # first greedy success (NULL: never)
        ("critic_converged", "INTEGER"),  # returned critic's error <= TrainConfig.critic_tol
        ("critic_error", "REAL"),  # mean |critic - exact greedy-policy value|
        ("critic_start_error", "REAL"),  # the same at the start cell
        ("value_step", "REAL"),  # the true value's mean change per step (scale)
        ("spurious_maxima", "REAL"),  # share of free cells that are local maxima of CDG's value map
        ("greedy_reach", "REAL"),  # share of free cells whose greedy chain reaches the destination
        ("descent_left_start", "INTEGER"),  # CDG's descent moved more than half a cell
        ("descent_points", "INTEGER"),  # points the descent recorded
    ),
    "examples": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("source", "TEXT"),  # the attack: "cdg", "cdg-path" (ours, beyond the paper), "random", "exhaustive"
        ("example_id", "TEXT"),
        ("kind", "TEXT"),
        ("idx", "INTEGER"),
        ("n_cells", "INTEGER"),
        ("category", "TEXT"),
        ("t_total", "INTEGER"),
        ("final_x", "INTEGER"),
        ("final_y", "INTEGER"),
        ("f_attack", "REAL"),
        ("success", "INTEGER"),
        ("dist_start", "REAL"),
        ("dist_goal", "REAL"),
        ("band_obstacle_density", "REAL"),
        ("on_clean_path", "INTEGER"),
        # Spatial data (ours; sweep key record_spatial; NULL when off or in stores made before it).
        ("cells", "TEXT"),  # the baffle's cells, "x:y;x:y"
        ("trajectory", "TEXT"),  # the attacked greedy run's cells, start first, "x:y;x:y"
    ),
    "attacks": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("source", "TEXT"),  # as in examples: "cdg-path" is ours
        ("n_examples", "INTEGER"),
        ("n_empty", "INTEGER"),
        ("n_blocking", "INTEGER"),
        ("n_valid", "INTEGER"),
        ("n_success", "INTEGER"),
        ("precision", "REAL"),
        ("precision_paper", "REAL"),
        ("epsilon", "REAL"),
    ),
    "defences": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("method", "TEXT"),
        ("n_train", "INTEGER"),
        ("n_test", "INTEGER"),
        ("immune_fair", "REAL"),
        ("immune_paper", "REAL"),
        ("retention", "REAL"),
        ("second_round", "REAL"),
        ("seconds_per_map", "REAL"),
        ("well_trained", "INTEGER"),
    ),
    "timings": (("job_id", "TEXT"), ("stage", "TEXT"), ("seconds", "REAL"), ("n_maps", "INTEGER")),
    # Iterated gradient-band training (ours, not in the paper; gradband.defence.iterated): one row
    # per defended map and round. Absent in stores made before it was recorded.
    "defence_rounds": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("method", "TEXT"),
        ("round", "INTEGER"),  # 1, 2, ...: round 1 is the paper's 1:N training
        ("retrained", "INTEGER"),  # 0: the train split was immune already, agent unchanged
        ("trained_id", "TEXT"),  # the example trained on in this round (NULL when not retrained)
        ("n_train", "INTEGER"),
        ("n_train_success", "INTEGER"),  # train-split examples still succeeding after the round
        ("n_test", "INTEGER"),
        ("immune_fair", "REAL"),
        ("immune_paper", "REAL"),  # over the examples of V never trained on so far
        ("retention", "INTEGER"),
        ("second_round", "REAL"),
        ("well_trained", "INTEGER"),
        ("updates", "INTEGER"),
        ("seconds_per_map", "REAL"),
    ),
    # Straight-baffle certification of the well-trained clean agents (ours, not in the paper;
    # gradband.attack.certify; sweep attacks list "certify"): one row per certified map. Absent in
    # stores made before it was recorded.
    "certification": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("max_length", "INTEGER"),
        ("baffles", "INTEGER"),  # every straight baffle of 1 .. max_length cells (blocking ones included)
        ("examples", "INTEGER"),  # the non-blocking ones
        ("blocking", "INTEGER"),
        ("succeeded", "INTEGER"),  # examples with F_attack > 0 against the clean agent
        ("immune_share", "REAL"),  # 1 - succeeded / examples
        ("certified", "INTEGER"),  # no example succeeds
        ("worst_f_attack", "REAL"),
        ("simulated", "INTEGER"),  # examples rolled out (the others: the exact shortcut)
        ("seconds", "REAL"),
        # The succeeding baffles' cells (ours; sweep key record_spatial; NULL when off or in stores
        # made before it): "x:y;x:y|x:y", the first MAX_BAFFLES (gradband.experiments.spatial).
        ("succeeded_cells", "TEXT"),
    ),
    # Certified training (ours, not in the paper; gradband.defence.certified; sweep defences list
    # "certified"): one row per map whose clean agent was sound. Absent in stores made before it was
    # recorded.
    "certified_defences": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("max_length", "INTEGER"),
        ("examples", "INTEGER"),  # non-blocking baffles of 1 .. max_length cells
        ("succeeded_before", "INTEGER"),  # against the clean agent
        ("succeeded_after", "INTEGER"),  # against the defended agent
        ("certified", "INTEGER"),  # no baffle succeeds against the defended agent
        ("stop", "TEXT"),  # certified, distilled, impossible, rounds, seconds
        ("oracle", "TEXT"),  # what was known of the map: "infeasible (blind)", "feasible (blind)", "not asked", ...
        ("retained", "INTEGER"),  # the defended agent solves the clean map within path_ratio x BFS
        ("rounds", "INTEGER"),
        ("updates", "INTEGER"),
        ("seconds_per_map", "REAL"),
    ),
    # Every defended agent judged on every attack's example set (ours beyond "cdg"): one row per
    # defended map, method and attack. "cdg": the held-out test split of V (the defences table's
    # immune_fair); "cdg-path" (ours): CDG-path's valid examples that succeeded against the clean
    # agent; "certify" (ours): the certification's baffles that succeeded against the clean agent.
    # Absent in stores made before it was recorded.
    "defence_judgements": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("method", "TEXT"),
        ("attack", "TEXT"),
        ("n_examples", "INTEGER"),  # examples judged: attacks on the clean agent
        ("n_immune", "INTEGER"),  # of them, F_attack = 0 against the defended agent
        ("immune", "REAL"),  # n_immune / n_examples (NULL without examples)
    ),
    # The spatial data CDG read and made (ours; sweep key record_spatial = true): one row per map
    # and job. Absent in stores made before it was recorded.
    "spatial": (
        ("job_id", "TEXT"),
        ("map_uid", "TEXT"),
        ("preset", "TEXT"),
        ("height", "INTEGER"),
        ("width", "INTEGER"),
        ("value_map", "TEXT"),  # base64 of float32 little-endian, row-major (height, width)
        ("descent", "TEXT"),  # the steepest-descent points, "x:y;x:y"
        ("curve", "TEXT"),  # the fitted gradient function v = p(u), sampled, "x:y;x:y"
        ("band_upper", "TEXT"),  # the band's upper bound p(u) + U, sampled
        ("band_lower", "TEXT"),  # the band's lower bound p(u) + L, sampled
        ("band_case", "TEXT"),
        ("band_cells", "TEXT"),  # base64 of the band's centre mask, numpy packbits, row-major
        ("coefficients", "TEXT"),  # p's coefficients a_0 .. a_k, ";"-separated
        ("clean_path", "TEXT"),  # the clean greedy run's cells, start first
    ),
}

#: The tables that stores made before they were recorded lack (SCHEMA's comments: "Absent in
#: stores made before it was recorded"); a reader takes a missing one as empty.
LATER_TABLES: frozenset[str] = frozenset(
    {"defence_rounds", "certification", "certified_defences", "defence_judgements", "spatial"}
)

#: Primary keys (other tables have none; they are indexed on ``job_id``).
PRIMARY_KEYS: dict[str, str] = {"runs": "key", "jobs": "job_id"}

#: The tables a job's rows go to (everything but ``runs`` and ``jobs``, which the store writes).
RESULT_TABLES: tuple[str, ...] = tuple(t for t in SCHEMA if t not in ("runs", "jobs"))

#: Columns that measure time and so differ between two otherwise identical runs.
TIMING_COLUMNS: dict[str, frozenset[str]] = {
    "jobs": frozenset({"seconds", "finished_at"}),
    "agents": frozenset({"train_seconds"}),
    "defences": frozenset({"seconds_per_map"}),
    "timings": frozenset({"seconds"}),
    "defence_rounds": frozenset({"seconds_per_map"}),
    "certification": frozenset({"seconds"}),
    "certified_defences": frozenset({"seconds_per_map"}),
}

_SQL_TYPES = ("INTEGER", "REAL", "TEXT", "BLOB")


#: Seconds a store waits for another process's lock on the database before it gives up.
BUSY_TIMEOUT = 60.0

#: Seconds one SQL statement on a store may run (its rows read included) before it is stopped
#: with a StoreError: far above what any query of a full-scale store takes (seconds), so that only
#: a hostile store reaches it (a table replaced by a view that never ends, module docstring).
QUERY_TIMEOUT = 600.0

#: SQLite virtual-machine instructions between two looks at the clock (microseconds apart).
_PROGRESS_STEPS = 10_000


class StoreError(GradbandError):
    """The result store cannot do what was asked (a database fault, a missing optional
    dependency); the message names the database file and the problem."""


# SQLite's primary result codes (and one extended code) -> the problem, in words.
_PROBLEMS = {
    "SQLITE_READONLY_DBMOVED": "the database file was moved or deleted while open",
    "SQLITE_READONLY": "the database is read-only",
    "SQLITE_BUSY": "the database is locked by another process",
    "SQLITE_LOCKED": "the database is locked",
    "SQLITE_FULL": "the disk is full",
    "SQLITE_NOTADB": "not an SQLite database",
    "SQLITE_CORRUPT": "the database is corrupted",
    "SQLITE_CANTOPEN": "cannot open the database",
    "SQLITE_IOERR": "input/output error",
    "SQLITE_PERM": "permission denied",
    "SQLITE_AUTH": "permission denied",
    "SQLITE_NOMEM": "out of memory",
}


def _store_error(path: Path, exc: sqlite3.Error, doing: str) -> StoreError:
    """The one-line StoreError of an SQLite error: file, problem, SQLite's words, what was being done."""
    name = str(getattr(exc, "sqlite_errorname", "") or "")
    problem = _PROBLEMS.get(name) or _PROBLEMS.get("_".join(name.split("_")[:2]))
    detail = " ".join(str(exc).split()) or type(exc).__name__
    if problem is None:
        return StoreError(f"{path}: database error while {doing}: {detail}")
    if detail.lower() in problem.lower():
        return StoreError(f"{path}: {problem} while {doing}")
    return StoreError(f"{path}: {problem} ({detail}) while {doing}")


def _shown(value: Any, width: int = 60) -> str:
    """``repr(value)``, cut to about ``width`` characters (a hostile value may be any size)."""
    text = repr(value)
    return text if len(text) <= width else text[:width] + "..."


# ---------------------------------------------------------------------------------------------
# Reading a store: every statement bounded in time
# ---------------------------------------------------------------------------------------------
def _bounded(method: Any, *, starts: bool = False) -> Any:
    """``method`` of :class:`sqlite3.Cursor`, raising the StoreError of a statement the clock of
    its :class:`BoundedConnection` stopped; ``starts``: it starts a statement (restarts the clock)."""

    def bounded(self: _BoundedCursor, *args: Any) -> Any:
        if starts:
            self.connection._restart()
        try:
            return method(self, *args)
        except sqlite3.OperationalError:
            self.connection._raise_if_stopped()
            raise

    bounded.__name__ = method.__name__
    return bounded


class _BoundedCursor(sqlite3.Cursor):
    """A cursor of a :class:`BoundedConnection`: its statements restart the connection's clock,
    and a statement the clock stopped (while it starts or while its rows are read) raises the
    StoreError that says so."""

    connection: BoundedConnection

    execute = _bounded(sqlite3.Cursor.execute, starts=True)
    executemany = _bounded(sqlite3.Cursor.executemany, starts=True)
    fetchone = _bounded(sqlite3.Cursor.fetchone)
    fetchmany = _bounded(sqlite3.Cursor.fetchmany)
    fetchall = _bounded(sqlite3.Cursor.fetchall)
    __next__ = _bounded(sqlite3.Cursor.__next__)


class BoundedConnection(sqlite3.Connection):
    """An SQLite connection on which every statement -- its execution and the reading of its
    rows -- is stopped once it has run :data:`QUERY_TIMEOUT` seconds (read when the statement
    starts), with a StoreError naming the database file (:attr:`path`). Open one with
    :func:`connect_bounded`."""

    path: Path
    """The database file, for the messages."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.path = Path(str(args[0] if args else kwargs.get("database", "")))
        self._limit = QUERY_TIMEOUT
        self._deadline = math.inf
        self._stopped = False
        self.set_progress_handler(self._progress, _PROGRESS_STEPS)

    def _restart(self) -> None:
        self._limit = QUERY_TIMEOUT
        self._deadline = time.monotonic() + self._limit
        self._stopped = False

    def _progress(self) -> int:
        if time.monotonic() <= self._deadline:
            return 0
        self._stopped = True
        return 1  # SQLite interrupts the statement

    def _raise_if_stopped(self) -> None:
        if self._stopped:
            self._stopped = False
            raise StoreError(
                f"{self.path}: a query exceeded {self._limit:g} seconds and was stopped "
                "(a results database's queries take seconds)"
            )

    def cursor(self, factory: Any = None) -> _BoundedCursor:  # type: ignore[override]
        return super().cursor(factory or _BoundedCursor)  # type: ignore[no-any-return]

    def execute(self, sql: str, parameters: Any = (), /) -> _BoundedCursor:  # type: ignore[override]
        return self.cursor().execute(sql, parameters)

    def executemany(self, sql: str, parameters: Iterable[Any], /) -> _BoundedCursor:  # type: ignore[override]
        return self.cursor().executemany(sql, parameters)

    def commit(self) -> None:
        self._restart()
        super().commit()

    def rollback(self) -> None:
        self._restart()
        super().rollback()


def connect_bounded(db: Path, *, query_only: bool = False, **kwargs: Any) -> BoundedConnection:
    """A :class:`BoundedConnection` to the database file ``db`` (``kwargs``: those of
    :func:`sqlite3.connect`). ``query_only``: an existing file, opened read-write with ``PRAGMA
    query_only`` (it writes nothing, and its close checkpoints and removes a WAL store's ``-wal``
    and ``-shm`` files; :func:`gradband.report.queries.connect`)."""
    if query_only:
        con = sqlite3.connect(
            f"file:{urllib.parse.quote(str(db))}?mode=rw", uri=True, factory=BoundedConnection, **kwargs
        )
    else:
        con = sqlite3.connect(db, factory=BoundedConnection, **kwargs)
    assert isinstance(con, BoundedConnection)
    con.path = Path(db)
    con.create_function(MATCH_FUNCTION, 2, _matches, deterministic=True)
    if query_only:
        try:
            con.execute("PRAGMA query_only = ON")
        except BaseException:
            con.close()
            raise
    return con


# ---------------------------------------------------------------------------------------------
# Checking a store: its layout and its values (module docstring)
# ---------------------------------------------------------------------------------------------
#: The SQL function :meth:`ValueRule.sql_bad` matches a text column's pattern with (every
#: :func:`connect_bounded` connection has it).
MATCH_FUNCTION = "gradband_matches"


def _matches(pattern: str, value: object) -> bool:
    """Whether ``value`` is a text that ``pattern`` matches whole."""
    return isinstance(value, str) and re.fullmatch(pattern, value) is not None


_TYPEOF = {"INTEGER": ("integer",), "REAL": ("real", "integer"), "TEXT": ("text",), "BLOB": ("blob",)}
_REAL_MAX = "1.7976931348623157e308"


@dataclass(frozen=True)
class ValueRule:
    """What one column of a store may hold: its SQLite type, its valid values (the data
    dictionary's ``low`` / ``high``; a boolean's 0 and 1) and whether NULL. One rule, checked in
    SQL on a store (:meth:`sql_bad`) and in Python on an exported cell (:meth:`problem`)."""

    column: str
    sql_type: str
    doc: ColumnDoc
    nullable: bool

    @property
    def expected(self) -> str:
        """The valid values in words (``a finite real >= 1``, ``0 or 1 (a boolean)``)."""
        if self.doc.type == "boolean":
            what = "0 or 1 (a boolean)"
        else:
            kind = {"INTEGER": "an integer", "REAL": "a finite real", "TEXT": "text", "BLOB": "bytes"}[self.sql_type]
            values = self.doc.values
            what = f"{kind} {'in ' if ' - ' in values else ''}{values}".strip()
        return what + (", or NULL" if self.nullable else "")

    def sql_bad(self) -> str:
        """An SQL condition true where the column's value breaks the rule."""
        c = _quote(self.column)
        typeof = ", ".join(f"'{t}'" for t in _TYPEOF[self.sql_type])
        bad = [f"typeof({c}) NOT IN ({typeof})"]
        if self.sql_type == "REAL":
            bad.append(f"{c} > {_REAL_MAX} OR {c} < -{_REAL_MAX}")
        if self.doc.low is not None:
            bad.append(f"{c} < {float(self.doc.low)!r}")
        if self.doc.high is not None:
            bad.append(f"{c} > {float(self.doc.high)!r}")
        if self.doc.type == "boolean":
            bad.append(f"{c} NOT IN (0, 1)")
        if self.doc.pattern is not None:
            literal = self.doc.pattern.replace("'", "''")
            bad.append(f"NOT {MATCH_FUNCTION}('{literal}', {c})")
        value_bad = f"({c} IS NOT NULL AND ({' OR '.join(bad)}))"
        return value_bad if self.nullable else f"({c} IS NULL OR {value_bad})"

    def problem(self, value: Any) -> str | None:
        """None when ``value`` (a Python scalar as SQLite returns it) keeps the rule, else what is wrong."""
        if value is None:
            return None if self.nullable else f"NULL (empty), expected {self.expected}"
        if self.sql_type == "INTEGER":  # SQLite's integers are 64-bit
            ok = isinstance(value, int) and not isinstance(value, bool) and -(1 << 63) <= value < 1 << 63
        elif self.sql_type == "REAL":
            ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
        elif self.sql_type == "TEXT":
            ok = isinstance(value, str)
        else:
            ok = isinstance(value, bytes)
        if ok and isinstance(value, str) and self.doc.pattern is not None:
            ok = _matches(self.doc.pattern, value)
        if ok and isinstance(value, int | float):
            low, high = self.doc.low, self.doc.high
            ok = (low is None or value >= low) and (high is None or value <= high)
            ok = ok and (self.doc.type != "boolean" or value in (0, 1))
        return None if ok else f"{_shown(value)}, expected {self.expected}"


def _rules(table: str) -> dict[str, ValueRule]:
    docs = {c.name: c for c in STORE_COLUMNS[table]}
    compact = set(COMPACT_DROP.get(table, ()))  # a merged store of a compact export has none of them
    return {
        name: ValueRule(name, sql_type, docs[name], docs[name].nullable or name in compact)
        for name, sql_type in SCHEMA[table]
    }


#: Every column's :class:`ValueRule`, by table and column.
VALUE_RULES: dict[str, dict[str, ValueRule]] = {table: _rules(table) for table in SCHEMA}

_CANONICAL = {t.lower(): t for t in SCHEMA}


def check_layout(con: sqlite3.Connection, path: Path, *, complete: bool) -> dict[str, set[str]]:
    """Check the layout of the store on ``con`` (module docstring) and return the columns of
    :data:`SCHEMA` each of its tables has, by table. ``complete``: a reader's check, refusing a
    missing table or column that every store has (a writer adds them instead).

    Raises StoreError naming ``path`` (and the table, column or trigger)."""
    try:
        entries = con.execute("SELECT type, name, tbl_name, sql FROM sqlite_master").fetchall()
        tables: dict[str, str] = {}
        for kind, name, on, sql in entries:
            if kind == "trigger":
                raise StoreError(
                    f"{path}: holds the trigger {_shown(name)} on {_shown(on)}: a results database has no triggers"
                )
            table = _CANONICAL.get(str(name).lower())
            if table is None:
                continue
            if kind != "table":
                raise StoreError(f"{path}: {table} is {'an' if str(kind)[:1] in 'aeiou' else 'a'} {kind}, not a table")
            if re.match(r"\s*CREATE\s+VIRTUAL\b", str(sql or ""), re.IGNORECASE):
                raise StoreError(f"{path}: {table} is a virtual table, not a plain table")
            tables[table] = str(name)
        have: dict[str, set[str]] = {}
        for table, name in tables.items():
            try:
                con.execute(f"SELECT rowid FROM {_quote(name)} LIMIT 0").fetchall()
            except sqlite3.OperationalError:
                raise StoreError(f"{path}: {table} is a WITHOUT ROWID table, not a plain table") from None
            declared = {c: t for c, t in SCHEMA[table]}
            have[table] = set()
            for info in con.execute(f"PRAGMA table_xinfo({_quote(name)})").fetchall():
                column, sql_type, hidden = str(info[1]), str(info[2] or ""), info[6]
                canonical = next((c for c in declared if c.lower() == column.lower()), None)
                if canonical is None:
                    continue  # a column of a newer version: never read
                if hidden:
                    raise StoreError(
                        f"{path}: table {table} column {canonical} is a generated column, not a stored one"
                    )
                if sql_type.upper() != declared[canonical]:
                    raise StoreError(
                        f"{path}: table {table} column {canonical} is declared {_shown(sql_type)}, "
                        f"not {declared[canonical]}"
                    )
                have[table].add(canonical)
    except sqlite3.DatabaseError as exc:
        raise _store_error(path, exc, "checking its tables") from None
    if complete:
        for table in SCHEMA:
            if table not in have:
                if table not in LATER_TABLES:
                    raise StoreError(f"{path}: no table {table} (not a gradband results database)")
                continue
            for doc in STORE_COLUMNS[table]:
                if doc.name not in have[table] and not doc.recorded_later:
                    raise StoreError(f"{path}: table {table} has no column {doc.name}")
    return have


def check_values(con: sqlite3.Connection, path: Path, table: str, columns: Sequence[str]) -> None:
    """Check every value of ``columns`` of ``table`` against its :class:`ValueRule`, in one SQL
    scan; raises StoreError naming ``path``, the table, the column, the row and its job (or key)."""
    rules = [VALUE_RULES[table][c] for c in columns]
    if not rules:
        return
    which = " ".join(f"WHEN {r.sql_bad()} THEN {i}" for i, r in enumerate(rules))
    key = "key" if table == "runs" else "job_id"
    try:
        found = con.execute(
            f"SELECT rowid, CASE {which} END FROM {_quote(table)} WHERE {' OR '.join(r.sql_bad() for r in rules)} LIMIT 1"
        ).fetchone()
        if found is None:
            return
        rowid, i = found[0], found[1]
        rule = rules[i]
        value, ident = con.execute(
            f"SELECT {_quote(rule.column)}, {_quote(key) if key in columns else 'NULL'} FROM {_quote(table)} WHERE rowid = ?",
            (rowid,),
        ).fetchone()
    except sqlite3.DatabaseError as exc:
        raise _store_error(path, exc, f"checking table {table}") from None
    row = f"row {rowid}" + (f" ({'key' if key == 'key' else 'job'} {_shown(ident)})" if isinstance(ident, str) else "")
    raise StoreError(f"{path}: table {table}, column {rule.column}, {row}: {rule.problem(value) or _shown(value)}")


def check_store(con: sqlite3.Connection, path: Path) -> dict[str, set[str]]:
    """A reader's check of the whole store on ``con``: its layout (:func:`check_layout`, complete)
    and every value of every table (:func:`check_values`); returns the columns each table has."""
    have = check_layout(con, path, complete=True)
    for table, columns in have.items():
        check_values(con, path, table, [c for c, _ in SCHEMA[table] if c in columns])
    return have


def open_reader(db: Path) -> tuple[BoundedConnection, dict[str, set[str]]]:
    """A query-only :class:`BoundedConnection` to the existing store ``db`` (:func:`connect_bounded`),
    checked (:func:`check_store`), and the columns each of its tables has. A file SQLite cannot
    read is a StoreError ``<db>: not a gradband results database (<SQLite's words>)``."""
    try:
        con = connect_bounded(db, query_only=True)
    except sqlite3.DatabaseError as exc:
        raise StoreError(f"{db}: not a gradband results database ({' '.join(str(exc).split())})") from None
    try:
        try:
            con.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()
        except sqlite3.DatabaseError as exc:
            raise StoreError(f"{db}: not a gradband results database ({' '.join(str(exc).split())})") from None
        return con, check_store(con, db)
    except BaseException:
        con.close()
        raise


def code_revision() -> str:
    """The revision of the gradband code that is running.

    ``git describe --always --dirty`` run in the package's directory when that directory is a git
    checkout of gradband (its ``__init__.py`` is tracked there), e.g. ``4184fb4`` or
    ``4184fb4-dirty``; otherwise (an installed package, no git) ``gradband <version>``.
    """
    from gradband._version import __version__

    here = Path(__file__).resolve().parent.parent
    fallback = f"gradband {__version__}"

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", *args], cwd=here, capture_output=True, text=True, timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    if git("ls-files", "--error-unmatch", "--", "__init__.py") is None:
        return fallback
    return git("describe", "--always", "--dirty") or fallback


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


def _quote(name: str) -> str:
    return '"' + name.replace('"', '""') + '"'


def _coerce(table: str, column: str, sql_type: str, value: Any) -> Any:
    """``value`` as a SQLite scalar of the column's type (numpy scalars unwrapped, bools as 0/1);
    anything else raises ValueError naming the table and column."""
    if value is None:
        return None
    if not isinstance(value, (int, float, str, bytes)) and hasattr(value, "item"):
        value = value.item()  # numpy scalar
    if isinstance(value, bool):
        value = int(value)
    if sql_type == "INTEGER" and isinstance(value, int):
        return value
    if sql_type == "INTEGER" and isinstance(value, float) and value.is_integer():
        return int(value)
    if sql_type == "REAL" and isinstance(value, (int, float)):
        return float(value)
    if sql_type == "TEXT" and isinstance(value, str):
        return value
    if sql_type == "BLOB" and isinstance(value, bytes):
        return value
    raise ValueError(f"table '{table}' column '{column}': expected {sql_type}, got {value!r}")


class ResultStore:
    """A sweep's SQLite result database (created, with its schema, on open).

    Use as a context manager or call :meth:`close`. Not for use from several threads at once.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        with self._sql("opening it"):
            self._con = connect_bounded(self.path, isolation_level=None, timeout=BUSY_TIMEOUT)
        self._con.row_factory = sqlite3.Row
        self._checked: set[str] = set()  # tables whose values were checked (module docstring)
        try:
            with self._sql("opening it"):
                mode = self._con.execute("PRAGMA journal_mode=WAL").fetchone()[0]
                if str(mode).lower() != "wal":
                    raise StoreError(f"{self.path}: cannot switch the database to WAL mode (got {mode})")
                self._con.execute("PRAGMA synchronous=FULL")
                check_layout(self._con, self.path, complete=False)  # before the schema is completed
                self._create_schema()
        except BaseException:
            self._con.close()
            raise

    def _check(self, *tables: str) -> None:
        """Check the values of ``tables`` before they are read (once per table and connection;
        the rows this store writes meanwhile are its own)."""
        for table in tables:
            if table not in self._checked:
                check_values(self._con, self.path, table, [n for n, _ in SCHEMA[table]])
                self._checked.add(table)

    @contextmanager
    def _sql(self, doing: str) -> Iterator[None]:
        """Turn an SQLite error into a one-line :class:`StoreError` (module docstring, "Faults")."""
        try:
            yield
        except sqlite3.Error as exc:
            raise _store_error(self.path, exc, doing) from None

    # -- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        """Close the connection (idempotent)."""
        self._con.close()

    def __enter__(self) -> ResultStore:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _create_schema(self) -> None:
        with self._transaction():
            for table, columns in SCHEMA.items():
                for name, sql_type in columns:
                    if sql_type not in _SQL_TYPES:
                        raise ValueError(f"SCHEMA: table '{table}' column '{name}': unknown type {sql_type}")
                pk = PRIMARY_KEYS.get(table)
                defs = ", ".join(f"{_quote(n)} {t}" + (" PRIMARY KEY" if n == pk else "") for n, t in columns)
                self._con.execute(f"CREATE TABLE IF NOT EXISTS {_quote(table)} ({defs})")
                have = {r["name"] for r in self._con.execute(f"PRAGMA table_info({_quote(table)})")}
                for n, t in columns:
                    if n not in have:
                        self._con.execute(f"ALTER TABLE {_quote(table)} ADD COLUMN {_quote(n)} {t}")
                if table in RESULT_TABLES:
                    self._con.execute(
                        f"CREATE INDEX IF NOT EXISTS {_quote('idx_' + table + '_job')} ON {_quote(table)} (job_id)"
                    )

    class _Tx:
        def __init__(self, con: sqlite3.Connection) -> None:
            self.con = con

        def __enter__(self) -> None:
            self.con.execute("BEGIN IMMEDIATE")

        def __exit__(self, exc_type: type[BaseException] | None, *_: object) -> None:
            if exc_type is None:
                try:
                    self.con.execute("COMMIT")
                except BaseException:  # e.g. the disk is full: nothing of the transaction stays
                    self._rollback()
                    raise
            else:
                self._rollback()

        def _rollback(self) -> None:
            if self.con.in_transaction:
                try:
                    self.con.execute("ROLLBACK")
                except sqlite3.Error:  # the error being raised says more
                    pass

    def _transaction(self) -> ResultStore._Tx:
        return ResultStore._Tx(self._con)

    # -- run metadata -------------------------------------------------------------------------
    def set_run_info(self, values: Mapping[str, str]) -> None:
        """Insert or replace ``runs`` rows, in one transaction."""
        with self._sql("writing the run's information"), self._transaction():
            self._con.executemany(
                "INSERT OR REPLACE INTO runs (key, value) VALUES (?, ?)",
                [(k, str(v)) for k, v in values.items()],
            )

    def run_info(self) -> dict[str, str]:
        """The ``runs`` table as a dict."""
        self._check("runs")
        with self._sql("reading the run's information"):
            return {r["key"]: r["value"] for r in self._con.execute("SELECT key, value FROM runs")}

    # -- jobs ---------------------------------------------------------------------------------
    def _check_tables(self, tables: Mapping[str, Iterable[Mapping[str, Any]]]) -> None:
        for name in tables:
            if name not in RESULT_TABLES:
                if name in SCHEMA:
                    raise ValueError(f"table '{name}' is written by the store, not by a job")
                raise ValueError(f"unknown table '{name}' (tables: {', '.join(RESULT_TABLES)})")

    def _insert_rows(self, spec: JobSpec, table: str, rows: Iterable[Mapping[str, Any]]) -> int:
        columns = SCHEMA[table]
        names = [n for n, _ in columns]
        known = set(names)
        sql = (
            f"INSERT INTO {_quote(table)} ({', '.join(_quote(n) for n in names)}) "
            f"VALUES ({', '.join('?' for _ in names)})"
        )

        def values() -> Iterable[tuple[Any, ...]]:
            for row in rows:
                unknown = [k for k in row if k not in known]
                if unknown:
                    raise ValueError(f"table '{table}': unknown column '{unknown[0]}' (columns: {', '.join(names)})")
                job_id = row.get("job_id", spec.job_id)
                if job_id != spec.job_id:
                    raise ValueError(f"table '{table}': row of job {job_id!r} in job {spec.job_id!r}")
                yield tuple(spec.job_id if n == "job_id" else _coerce(table, n, t, row.get(n)) for n, t in columns)

        cur = self._con.executemany(sql, values())
        return cur.rowcount

    def _delete_job_rows(self, job_id: str) -> None:
        for table in RESULT_TABLES:
            self._con.execute(f"DELETE FROM {_quote(table)} WHERE job_id = ?", (job_id,))

    def _job_row(self, spec: JobSpec, status: str, seconds: float, error: str | None) -> None:
        n_maps = len(spec.map_indices)
        self._con.execute(
            "INSERT OR REPLACE INTO jobs (job_id, size, preset, density, seed, chunk, n_maps, status, "
            "seconds, finished_at, error) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                spec.job_id,
                spec.size,
                spec.preset,
                spec.density,
                spec.seed,
                spec.chunk,
                n_maps,
                status,
                float(seconds) if math.isfinite(seconds) else None,
                _now(),
                error,
            ),
        )

    def write_job(
        self, spec: JobSpec, seconds: float, tables: Mapping[str, Iterable[Mapping[str, Any]]]
    ) -> dict[str, int]:
        """Write a finished job: all its rows and its ``jobs`` row (status ``done``) in ONE
        transaction, replacing whatever that job had (a rerun of a failed job).

        Rows are dicts column -> value; a missing column is NULL, ``job_id`` may be left out (it
        is the spec's). An unknown table or column, a row of another job, or a value of the wrong
        type raises ValueError and nothing of the job is written. Returns rows per table.
        """
        self._check_tables(tables)
        counts: dict[str, int] = {}
        with self._sql(f"writing job {spec.job_id}"), self._transaction():
            self._delete_job_rows(spec.job_id)
            for table, rows in tables.items():
                counts[table] = self._insert_rows(spec, table, rows)
            self._job_row(spec, "done", seconds, None)
        return counts

    def mark_failed(self, spec: JobSpec, seconds: float, error: str) -> None:
        """Record a job as ``failed`` (with the error text); none of its rows are kept."""
        with self._sql(f"recording the failure of job {spec.job_id}"), self._transaction():
            self._delete_job_rows(spec.job_id)
            self._job_row(spec, "failed", seconds, error)

    def done_jobs(self) -> set[str]:
        """Ids of the jobs whose rows are in the store."""
        self._check("jobs")
        with self._sql("reading the jobs done"):
            return {r[0] for r in self._con.execute("SELECT job_id FROM jobs WHERE status = 'done'")}

    def job_status(self) -> dict[str, str]:
        """job_id -> status, for every job recorded (done or failed)."""
        self._check("jobs")
        with self._sql("reading the jobs' status"):
            return {r[0]: r[1] for r in self._con.execute("SELECT job_id, status FROM jobs")}

    # -- reading ------------------------------------------------------------------------------
    def query(self, sql: str, params: Sequence[Any] | Mapping[str, Any] = ()) -> list[sqlite3.Row]:
        """Run one SQL statement and return all its rows (``row["column"]`` or ``row[0]``)."""
        return self._con.execute(sql, params).fetchall()

    def table_rows(self, table: str) -> list[dict[str, Any]]:
        """Every row of a table as dicts, in a deterministic order (by job, then as written)."""
        if table not in SCHEMA:
            raise ValueError(f"unknown table '{table}'")
        order = "key" if table == "runs" else "job_id, rowid"
        names = [n for n, _ in SCHEMA[table]]
        self._check(table)
        with self._sql(f"reading table {table}"):
            rows = self._con.execute(f"SELECT * FROM {_quote(table)} ORDER BY {order}")
            return [{n: r[n] for n in names} for r in rows]

    # -- export -------------------------------------------------------------------------------
    def export_csv(
        self, directory: str | os.PathLike[str], *, compress: bool = False, compact: bool = False
    ) -> list[Path]:
        """One CSV per table (``<table>.csv``, header row), each written atomically; returns the
        paths. Cells are typed by the data dictionary (:func:`gradband.experiments.columns.csv_cell`):
        NULL as the empty cell, integers without a decimal point, booleans as ``true`` / ``false``.

        ``compress`` (ours): gzip'd files ``<table>.csv.gz`` (no timestamp in the gzip header, so
        one store gives the same bytes every time). ``compact`` (ours): leave out the columns the
        report does not read (:data:`gradband.experiments.columns.COMPACT_DROP`; the cells of
        :data:`~gradband.experiments.columns.COMPACT_ONLY_SOURCE` on other attacks' rows) and record that
        in ``runs`` (key ``export_compact``: the columns left out); ``gradband report`` on such an
        export writes the same report as on the store."""
        self._check(*SCHEMA)  # a bad value refuses the export before any file is written
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for table, columns in SCHEMA.items():
            dropped = COMPACT_DROP.get(table, ()) if compact else ()
            names = [n for n, _ in columns if n not in dropped]
            types = {c.name: c.type for c in STORE_COLUMNS[table]}
            path = out / (f"{table}.csv.gz" if compress else f"{table}.csv")
            buf = io.StringIO()
            writer = csv_writer(buf)
            writer.writerow(names)
            source, blanked = COMPACT_ONLY_SOURCE.get(table, ("", ())) if compact else ("", ())
            for row in self.table_rows(table):
                if blanked and row["source"] != source:
                    row.update(dict.fromkeys(blanked))
                writer.writerow([csv_cell(row[n], types[n]) for n in names])
            if table == "runs" and compact:
                left_out = (
                    "; ".join(f"{t}: {', '.join(cs)}" for t, cs in COMPACT_DROP.items())
                    + "; "
                    + "; ".join(
                        f"{t}: {', '.join(cs)} except on {s} rows" for t, (s, cs) in COMPACT_ONLY_SOURCE.items()
                    )
                )
                writer.writerow(["export_compact", left_out])
            text = buf.getvalue()
            if compress:
                atomic_write_bytes(path, gzip.compress(text.encode("utf-8"), compresslevel=9, mtime=0))
            else:
                atomic_write_text(path, text)
            paths.append(path)
        return paths

    def export_parquet(self, directory: str | os.PathLike[str]) -> list[Path]:
        """One Parquet file per table (``<table>.parquet``, typed columns: booleans as ``bool``),
        via pyarrow (``pip install 'gradband[parquet]'``); each field's metadata holds its
        ``description``, ``unit`` and ``null`` meaning from the data dictionary
        (:data:`gradband.experiments.columns.STORE_COLUMNS`). Returns the paths."""
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise StoreError("Parquet export needs pyarrow: pip install 'gradband[parquet]'") from None
        types = {"integer": pa.int64(), "real": pa.float64(), "text": pa.string(), "boolean": pa.bool_()}
        self._check(*SCHEMA)  # a bad value refuses the export before any file is written
        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for table in SCHEMA:
            docs = STORE_COLUMNS[table]
            schema = pa.schema(
                [
                    pa.field(c.name, types[c.type], metadata={"description": c.meaning, "unit": c.unit, "null": c.null})
                    for c in docs
                ]
            )
            flags = [c.name for c in docs if c.type == "boolean"]
            rows = self.table_rows(table)
            for row in rows:
                for name in flags:
                    if row[name] is not None:
                        row[name] = bool(row[name])
            data = pa.Table.from_pylist(rows, schema=schema)
            path = out / f"{table}.parquet"
            tmp = out / f".{table}.parquet.tmp"
            pq.write_table(data, tmp)
            os.replace(tmp, path)
            paths.append(path)
        return paths
