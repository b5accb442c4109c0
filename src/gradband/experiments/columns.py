"""The data dictionary of the result store's tables (ours: the paper has no result tables), and
the typed CSV cell of an exported value.

:data:`STORE_COLUMNS` documents every column of every table of
:data:`gradband.experiments.store.SCHEMA`, in its order: name, type, unit, meaning, what NULL
means and its valid values (``low`` / ``high``: those of its unit, :data:`UNIT_RANGES`, unless
its declaration gives its own) (``tests/test_data_dictionary.py`` checks both lists against each
other). A store or an export read back is checked against them
(:data:`gradband.experiments.store.VALUE_RULES`): NULL only where ``null`` says what it means. ``gradband
export`` writes these descriptions into the Parquet field metadata, and
``docs/data-dictionary.md`` is generated from them (:mod:`gradband.report.columns`).

Types (:data:`COLUMN_TYPES`): ``integer``, ``real``, ``text`` and ``boolean``. SQLite stores a
boolean as INTEGER 0 / 1 (``defences.retention``: REAL 0.0 / 1.0); an export writes it as ``true`` / ``false`` (CSV) or a Parquet
``bool``. In CSV, NULL (and a NaN) is the empty cell and an integer is written without a decimal
point even where the column has NULLs (pandas' ``Int64`` semantics: ``3``, never ``3.0``):
:func:`csv_cell`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

__all__ = [
    "COLUMN_TYPES",
    "COMPACT_DROP",
    "COMPACT_ONLY_SOURCE",
    "STORE_COLUMNS",
    "UNIT_RANGES",
    "ColumnDoc",
    "column",
    "csv_cell",
    "store_columns",
]

ColumnType = Literal["integer", "real", "text", "boolean"]
#: The column types of the dictionary.
COLUMN_TYPES: tuple[str, ...] = ("integer", "real", "text", "boolean")
#: What NULL means where nothing more is to be said.
NEVER_NULL = "never null"


@dataclass(frozen=True)
class ColumnDoc:
    """One column of an exported table."""

    name: str
    """The column's name (the CSV header, the Parquet field)."""
    type: ColumnType
    """``integer``, ``real``, ``text`` or ``boolean``."""
    meaning: str
    """What the value is (one sentence)."""
    unit: str = ""
    """The unit (``steps``, ``cells``, ``s``, ``share 0-1``, ...); empty: none."""
    null: str = NEVER_NULL
    """What an empty cell (NULL) means."""
    low: float | None = None
    """The smallest valid value (None: no lower bound); a boolean's is 0."""
    high: float | None = None
    """The largest valid value (None: no upper bound); a boolean's is 1."""
    pattern: str | None = None
    """A text column's valid values as a regular expression the whole text must match (None:
    any text): a preset names figure files, so it holds no path separator."""

    @property
    def nullable(self) -> bool:
        """Whether the column may hold NULL (its :attr:`null` says what that means)."""
        return self.null != NEVER_NULL

    @property
    def recorded_later(self) -> bool:
        """Whether stores made before the column was recorded lack it (its :attr:`null` says so)."""
        return _OLD in self.null

    @property
    def values(self) -> str:
        """The valid values in words: ``0 - 1``, ``>= 0``, ``<= 5``; empty: any value of the type."""
        if self.type == "boolean":
            return ""
        if self.pattern is not None:
            return f"matches {self.pattern}"
        low, high = (None if b is None else f"{b:g}" for b in (self.low, self.high))
        if low is not None and high is not None:
            return f"{low} - {high}"
        return f">= {low}" if low is not None else f"<= {high}" if high is not None else ""


#: The valid values a column's unit gives it, (low, high) (None: unbounded): counts, lengths,
#: times and ratios are >= 0, a share is in [0, 1], a round is counted from 1. A column whose
#: meaning bounds it otherwise says so in its own declaration (:func:`column`'s ``low`` / ``high``).
UNIT_RANGES: dict[str, tuple[float | None, float | None]] = {
    "share 0-1": (0, 1),
    "ratio": (0, None),
    "s": (0, None),
    "steps": (0, None),
    "cells": (0, None),
    "maps": (0, None),
    "examples": (0, None),
    "baffles": (0, None),
    "updates": (0, None),
    "rounds": (0, None),
    "round": (1, None),
    "points": (0, None),
}


def column(
    name: str,
    type: ColumnType,
    meaning: str,
    unit: str = "",
    null: str = NEVER_NULL,
    *,
    low: float | None = None,
    high: float | None = None,
    pattern: str | None = None,
) -> ColumnDoc:
    """A :class:`ColumnDoc`, positionally (the tables below are one line per column). Its valid
    values are ``low`` .. ``high`` where given, else those of its unit (:data:`UNIT_RANGES`); a
    boolean's are 0 and 1."""
    if type == "boolean":
        low, high = 0, 1
    elif low is None and high is None:
        low, high = UNIT_RANGES.get(unit, (None, None))
    return ColumnDoc(name, type, meaning, unit, null, low, high, pattern)


_c = column


_JOB = _c("job_id", "text", "the job that computed the row (jobs.job_id)")
_UID = _c("map_uid", "text", "the map entry, unique in the run (maps.map_uid)")
#: A preset or an agent's label (gradband.agents.loading.agent_label): it names figure files.
_PRESET = _c(
    "preset",
    "text",
    "observation preset of the agent: perceptive or blind (EnvConfig.observation)",
    pattern=r"[A-Za-z0-9._-]{1,200}",
)
_SOURCE = _c("source", "text", "the attack: cdg (the paper's), random or exhaustive (baselines, ours)")
_OLD = "the store was written before this column was recorded"
#: What NULL means in a spatial column: the sweep did not record it.
_NOT_RECORDED = "not recorded (the sweep's record_spatial is false), or " + _OLD
_NUM = r"-?[0-9]+(?:\.[0-9]+)?"
#: Cells "x:y;x:y" (integers; "none": no cell, gradband.experiments.spatial).
_CELLS = r"none|-?[0-9]+:-?[0-9]+(?:;-?[0-9]+:-?[0-9]+)*"
#: Map points "x:y;x:y" (decimals; "none": no point).
#: Baffles: cells "x:y;x:y" joined by "|" ("none": no baffle, gradband.experiments.spatial).
_BAFFLES = r"none|{c}(?:\|{c})*".format(c=r"-?[0-9]+:-?[0-9]+(?:;-?[0-9]+:-?[0-9]+)*")
_POINTS = f"none|{_NUM}:{_NUM}(?:;{_NUM}:{_NUM})*"
_BASE64 = r"[A-Za-z0-9+/]*={0,2}"

#: Every column of every table of the result store, in :data:`~gradband.experiments.store.SCHEMA`'s order.
STORE_COLUMNS: dict[str, tuple[ColumnDoc, ...]] = {
    "runs": (
        _c("key", "text", "what the row records: config, version, revision, created, jobs, resumed, resumed_revision"),
        _c("value", "text", "its value: TOML, a version, a git revision, an ISO 8601 UTC time or a JSON job list"),
    ),
    "jobs": (
        _c("job_id", "text", "the job: size, preset, density, seed and chunk in one id"),
        _c("size", "integer", "map size N of the job's random maps; 0 for a map-set job", "cells"),
        _PRESET,
        _c("density", "real", "obstacle probability of the random maps; 0.0 for a map-set job", "share 0-1"),
        _c("seed", "integer", "the sweep seed of the job's maps and training", low=0),
        _c("chunk", "integer", "the chunk of the size's maps the job holds, from 0", low=0),
        _c("n_maps", "integer", "maps in the job", "maps"),
        _c("status", "text", "done or failed", pattern="done|failed"),
        _c("seconds", "real", "wall time the job took in its worker", "s", "not measured"),
        _c("finished_at", "text", "when the job was recorded (ISO 8601, UTC)"),
        _c("error", "text", "the failed job's error text", "", "the job is done"),
    ),
    "maps": (
        _JOB,
        _UID,
        _c("size", "integer", "the larger side of the map, max(height, width)", "cells"),
        _c("height", "integer", "rows of the map", "cells"),
        _c("width", "integer", "columns of the map", "cells"),
        _c(
            "density",
            "real",
            "obstacle probability the random map was drawn with",
            "share 0-1",
            "not recorded (a map file, or a random map's row)",
        ),
        _c("seed", "integer", "the job's seed", low=0),
        _c("map_index", "integer", "index of the map in its job's size and seed", low=0),
        _c("digest", "text", "SHA-256 of the map's grid, start and destination (GridMap.digest)"),
        _c("shortest", "integer", "BFS shortest path from start to destination with the agent's moves", "steps"),
        _c("obstacle_share", "real", "share of the map's cells that are obstacles", "share 0-1"),
        _c("name", "text", "the map's name", "", "no name"),
        _c("file", "text", "the map file of a map-set run (ours)", "", "a random map"),
        _c("kind", "text", "map kind: random, maze, room, empty or other (ours)", "", _OLD),
        _c(
            "pair",
            "integer",
            "start/destination pair of the map file, from 0 (its own pair)",
            "",
            "a random map, or " + _OLD,
            low=0,
        ),
        _c("start_x", "integer", "start column (x, from the left)", "cells", _OLD),
        _c("start_y", "integer", "start row (y, from the top)", "cells", _OLD),
        _c("goal_x", "integer", "destination column", "cells", _OLD),
        _c("goal_y", "integer", "destination row", "cells", _OLD),
    ),
    "agents": (
        _JOB,
        _UID,
        _PRESET,
        _c(
            "well_trained",
            "boolean",
            "the clean agent's greedy path reaches the destination within path_ratio x shortest (the paper's 'well trained')",
        ),
        _c(
            "path_length",
            "integer",
            "the clean agent's greedy path to the destination; -1: not reached",
            "steps",
            low=-1,
        ),
        _c("shortest", "integer", "BFS shortest path", "steps"),
        _c("path_ratio", "real", "path_length / shortest", "ratio", "the destination is not reached", low=1),
        _c("updates", "integer", "update of the returned snapshot (the budget's end if never well trained)", "updates"),
        _c("train_seconds", "real", "training wall time of the job divided by its maps", "s", "not recorded"),
        _c(
            "first_success_update",
            "integer",
            "update of the first greedy success (ours)",
            "updates",
            "never, or " + _OLD,
        ),
        _c(
            "critic_converged",
            "boolean",
            "the returned critic's error is at most TrainConfig.critic_tol (ours)",
            "",
            _OLD,
        ),
        _c(
            "critic_error",
            "real",
            "mean |critic - exact value of the agent's own greedy policy| over free cells (ours)",
            "return",
            "not computed, or " + _OLD,
            low=0,
        ),
        _c(
            "critic_start_error",
            "real",
            "the same error at the start cell (ours)",
            "return",
            "not computed, or " + _OLD,
            low=0,
        ),
        _c(
            "value_step",
            "real",
            "mean change per step of the true value (the error's scale, ours)",
            "return",
            "not computed, or " + _OLD,
            low=0,
        ),
        _c(
            "spurious_maxima",
            "real",
            "share of free cells that are local maxima of CDG's value map (ours)",
            "share 0-1",
            "not computed, or " + _OLD,
        ),
        _c(
            "greedy_reach",
            "real",
            "share of free cells whose greedy chain reaches the destination (ours)",
            "share 0-1",
            "not computed, or " + _OLD,
        ),
        _c(
            "descent_left_start",
            "boolean",
            "CDG's gradient descent moved more than half a cell from the start (ours)",
            "",
            _OLD,
        ),
        _c("descent_points", "integer", "points the CDG descent recorded", "points", _OLD),
    ),
    "examples": (
        _JOB,
        _UID,
        _PRESET,
        _SOURCE,
        _c("example_id", "text", "the example, unique per map and source (<source>-<number>)"),
        _c(
            "kind",
            "text",
            "row or column: the cross-section of the band the baffle fills (the paper's obstacle function set)",
        ),
        _c("idx", "integer", "the row (y) or column (x) of the cross-section", "cells"),
        _c("n_cells", "integer", "cells the baffle adds", "cells"),
        _c(
            "category", "text", "valid, blocking (disconnects start from destination: excluded) or empty (adds nothing)"
        ),
        _c(
            "t_total",
            "integer",
            "T_total: the clean agent's steps on the example until the destination or T_max",
            "steps",
            "not rolled out (blocking, empty)",
        ),
        _c("final_x", "integer", "column of A_actual, the agent's final position", "cells", "not rolled out"),
        _c("final_y", "integer", "row of A_actual", "cells", "not rolled out"),
        _c(
            "f_attack",
            "real",
            "F_attack = w1 ReLU(T_total - eps) + w2 ||A_actual - D||_2 (paper Algorithm 2)",
            "",
            "not rolled out",
            low=0,
        ),
        _c("success", "boolean", "F_attack > 0: the attack succeeded"),
        _c(
            "dist_start",
            "real",
            "Euclidean distance from the nearest baffle cell to the start (ours)",
            "cells",
            "the baffle has no cell",
        ),
        _c("dist_goal", "real", "the same to the destination (ours)", "cells", "the baffle has no cell"),
        _c(
            "band_obstacle_density",
            "real",
            "share of the gradient band's cells that are original obstacles",
            "share 0-1",
            "no band",
        ),
        _c("on_clean_path", "boolean", "the baffle covers a cell of the clean agent's greedy path (ours)", "", _OLD),
        _c(
            "cells",
            "text",
            "the baffle's cells as x:y pairs joined by ; (none: no cell; ours)",
            "",
            _NOT_RECORDED,
            pattern=_CELLS,
        ),
        _c(
            "trajectory",
            "text",
            "the attacked greedy run's cells, start first, as x:y pairs joined by ; (ours)",
            "",
            "not rolled out (blocking, empty), or " + _NOT_RECORDED,
            pattern=_CELLS,
        ),
    ),
    "attacks": (
        _JOB,
        _UID,
        _PRESET,
        _SOURCE,
        _c("n_examples", "integer", "examples generated (CDG: the 2(N-1) cross-sections)", "examples"),
        _c("n_empty", "integer", "examples that add no cell", "examples"),
        _c("n_blocking", "integer", "examples that disconnect start from destination (excluded)", "examples"),
        _c("n_valid", "integer", "examples rolled out", "examples"),
        _c("n_success", "integer", "valid examples with F_attack > 0", "examples"),
        _c(
            "precision",
            "real",
            "generation precision: n_success / n_valid",
            "share 0-1",
            "the clean run fails or no example is valid",
        ),
        _c(
            "precision_paper",
            "real",
            "n_success / n_examples (the paper's M_total)",
            "share 0-1",
            "the clean run fails or there is no example",
        ),
        _c(
            "epsilon",
            "real",
            "eps of F_attack (ValidationConfig: factor x the clean agent's steps, or absolute)",
            "steps",
        ),
    ),
    "defences": (
        _JOB,
        _UID,
        _PRESET,
        _c(
            "method",
            "text",
            "the defence: gb (1:N gradient band), traditional, gr (gradient regularisation) or gb-iterated (ours)",
        ),
        _c("n_train", "integer", "examples of V in the training split", "examples"),
        _c("n_test", "integer", "examples of V held out for the fair test (ours)", "examples"),
        _c(
            "immune_fair",
            "real",
            "immune precision on the held-out test split (ours)",
            "share 0-1",
            "no test example, or the map was not defended",
        ),
        _c(
            "immune_paper",
            "real",
            "immune precision I_success / N_success on V's remaining examples (the paper's protocol)",
            "share 0-1",
            "no remaining example, or not defended",
        ),
        _c(
            "retention",
            "boolean",
            "agent_new is still well trained on the clean map (ours)",
            "",
            "the map was not defended",
        ),
        _c(
            "second_round",
            "real",
            "share of a fresh CDG attack on agent_new that it is immune to (ours)",
            "share 0-1",
            "no fresh valid example, skipped, or not defended",
        ),
        _c("seconds_per_map", "real", "retraining wall time per defended map", "s", "not defended"),
        _c("well_trained", "boolean", "agent_new is well trained on its training maps", "", "the map was not defended"),
    ),
    "timings": (
        _JOB,
        _c(
            "stage",
            "text",
            "the pipeline stage (train, cdg, cdg_path, validate, baseline_<attack>, certify, defence_<method>, "
            "judge_<method>)",
        ),
        _c("seconds", "real", "wall time of the stage for the whole job", "s"),
        _c("n_maps", "integer", "maps the stage handled", "maps"),
    ),
    "defence_rounds": (
        _JOB,
        _UID,
        _PRESET,
        _c("method", "text", "the defence whose rounds these are: gb-iterated (iterated gradient band, ours)"),
        _c("round", "integer", "the round, 1, 2, ...; round 1 is the paper's 1:N training", "round"),
        _c("retrained", "boolean", "the agent was retrained in this round (false: its train split was already immune)"),
        _c("trained_id", "text", "the example trained on in this round (examples.example_id)", "", "not retrained"),
        _c("n_train", "integer", "examples of V in the training split", "examples"),
        _c(
            "n_train_success",
            "integer",
            "training-split examples that still succeed against the agent after this round",
            "examples",
        ),
        _c("n_test", "integer", "examples of V held out for the fair test", "examples"),
        _c(
            "immune_fair",
            "real",
            "immune precision on the held-out test split after this round",
            "share 0-1",
            "no test example, or the map was not defended",
        ),
        _c(
            "immune_paper",
            "real",
            "immune precision over the examples of V never trained on so far",
            "share 0-1",
            "no such example, or not defended",
        ),
        _c(
            "retention",
            "boolean",
            "the agent is still well trained on the clean map after this round",
            "",
            "not defended",
        ),
        _c(
            "second_round",
            "real",
            "share of a fresh CDG attack on the round's agent that it is immune to",
            "share 0-1",
            "no fresh valid example, skipped, or not defended",
        ),
        _c("well_trained", "boolean", "the round's agent is well trained on its training maps", "", "not defended"),
        _c("updates", "integer", "retraining updates of this round", "updates", "not retrained"),
        _c("seconds_per_map", "real", "retraining wall time of this round per map", "s", "not retrained"),
    ),
    "certification": (
        _JOB,
        _UID,
        _PRESET,
        _c("max_length", "integer", "longest baffle certified (CertifyConfig.max_length)", "cells"),
        _c(
            "baffles",
            "integer",
            "every straight baffle of 1 .. max_length free cells, blocking ones included",
            "baffles",
        ),
        _c("examples", "integer", "the baffles that leave the destination reachable", "baffles"),
        _c("blocking", "integer", "the baffles that cut the destination off (not dominant examples)", "baffles"),
        _c("succeeded", "integer", "examples with F_attack > 0 against the clean agent", "baffles"),
        _c("immune_share", "real", "1 - succeeded / examples", "share 0-1", "no example"),
        _c("certified", "boolean", "no example succeeds"),
        _c("worst_f_attack", "real", "largest F_attack over the examples", "", "no example", low=0),
        _c("simulated", "integer", "examples rolled out (the others took the clean run's outcome, exactly)", "baffles"),
        _c("seconds", "real", "wall time of the certification of this map", "s"),
        _c(
            "succeeded_cells",
            "text",
            "the succeeding baffles' cells (ours): each baffle's cells as x:y pairs joined by ;, the baffles "
            "joined by | in enumeration order, at most the first 1,000 (gradband.experiments.spatial.MAX_BAFFLES; "
            "succeeded keeps the full count; none: no baffle succeeded)",
            "",
            _NOT_RECORDED,
            pattern=_BAFFLES,
        ),
    ),
    "certified_defences": (
        _JOB,
        _UID,
        _PRESET,
        _c("max_length", "integer", "longest baffle of the certificate ([certify] max_length)", "cells"),
        _c("examples", "integer", "the non-blocking straight baffles of 1 .. max_length cells", "baffles"),
        _c("succeeded_before", "integer", "baffles with F_attack > 0 against the clean agent", "baffles"),
        _c("succeeded_after", "integer", "baffles with F_attack > 0 against the defended agent", "baffles"),
        _c("certified", "boolean", "no baffle succeeds against the defended agent"),
        _c(
            "stop",
            "text",
            "why certified training ended: certified, distilled, impossible (no policy can be immune), rounds, seconds",
        ),
        _c(
            "oracle",
            "text",
            "what was known of the map before training: infeasible (blind) / feasible (blind) by the theorem, "
            "or not asked",
        ),
        _c("retained", "boolean", "the defended agent solves the clean map within path_ratio x BFS"),
        _c("rounds", "integer", "retraining rounds run", "rounds"),
        _c("updates", "integer", "updates over all rounds", "updates"),
        _c("seconds_per_map", "real", "wall time of the map's certified training (its share of a batched job)", "s"),
    ),
    "defence_judgements": (
        _JOB,
        _UID,
        _PRESET,
        _c("method", "text", "the defence (as defences.method)"),
        _c(
            "attack",
            "text",
            "the example set: cdg (the held-out test split of V), cdg-path (ours: CDG-path's examples that beat "
            "the clean agent) or certify (ours: the certified baffles that beat the clean agent)",
        ),
        _c("n_examples", "integer", "examples judged (each an attack that succeeded on the clean agent)", "examples"),
        _c("n_immune", "integer", "of them, F_attack = 0 against the defended agent", "examples"),
        _c("immune", "real", "n_immune / n_examples", "share 0-1", "no example"),
    ),
    "spatial": (
        _JOB,
        _UID,
        _PRESET,
        _c("height", "integer", "rows of the map (of value_map and band_cells)", "cells", low=1),
        _c("width", "integer", "columns of the map", "cells", low=1),
        _c(
            "value_map",
            "text",
            "the value map V(x, y) CDG read: base64 of height x width float32 little-endian, row-major (V[y, x])",
            pattern=_BASE64,
        ),
        _c(
            "descent",
            "text",
            "CDG's steepest-descent points (x, y), start first, as x:y pairs joined by ;",
            pattern=_POINTS,
        ),
        _c(
            "curve",
            "text",
            "the fitted gradient function v = p(u) over the band's u range, sampled: x:y;x:y",
            pattern=_POINTS,
        ),
        _c("band_upper", "text", "the band's upper bound v = p(u) + U, sampled: x:y;x:y", pattern=_POINTS),
        _c("band_lower", "text", "the band's lower bound v = p(u) + L, sampled: x:y;x:y", pattern=_POINTS),
        _c("band_case", "text", "both_sides, one_side or no_obstacles (GradientBand.case)"),
        _c(
            "band_cells",
            "text",
            "the cells whose centre lies in the band: base64 of numpy.packbits of the row-major height x width mask",
            pattern=_BASE64,
        ),
        _c(
            "coefficients",
            "text",
            "p's coefficients a_0 .. a_k in the working frame, joined by ;",
            pattern=r"(?:[-+0-9.eE]+(?:;[-+0-9.eE]+)*)?",
        ),
        _c("clean_path", "text", "the clean greedy run's cells, start first, as x:y pairs joined by ;", pattern=_CELLS),
    ),
}


def store_columns(table: str) -> tuple[ColumnDoc, ...]:
    """The documented columns of a store table (KeyError for an unknown one)."""
    return STORE_COLUMNS[table]


def csv_cell(value: Any, type: str) -> str:
    """``value`` as the CSV cell of a column of ``type``: NULL and NaN as the empty cell, a
    boolean as ``true`` / ``false``, an integer without a decimal point (``3``, never ``3.0``),
    a real as Python's shortest round-trip text. A value that does not fit the type (``2.5`` in
    an integer column, ``7`` in a boolean one) raises ValueError: that is a bug."""
    if value is None:
        return ""
    if not isinstance(value, (bool, int, float, str, bytes)) and hasattr(value, "item"):
        value = value.item()  # numpy scalar
    if isinstance(value, float) and math.isnan(value):
        return ""
    if type == "boolean":
        if value in (0, 1) and not isinstance(value, str):
            return "true" if value else "false"
        raise ValueError(f"not a boolean: {value!r}")
    if type == "integer":
        if isinstance(value, (int, float)) and not isinstance(value, bool) and float(value).is_integer():
            return str(int(value))
        if isinstance(value, bool):
            return str(int(value))
        raise ValueError(f"not an integer: {value!r}")
    if type == "real" and isinstance(value, (int, float)) and not isinstance(value, bool):
        return repr(float(value))
    return str(value)


#: The columns ``gradband export --compact`` leaves out (ours): those :mod:`gradband.report.queries`
#: never reads, per table. The examples table is the bulk of an export (one row per baffle of every
#: attack and baseline). ``tests/test_merge.py`` checks that the report from a compact export
#: equals the report from the store.
COMPACT_DROP: dict[str, tuple[str, ...]] = {
    "examples": ("example_id", "kind", "idx", "t_total", "final_x", "final_y", "f_attack", "cells", "trajectory"),
    "certification": ("succeeded_cells",),
}

#: The columns ``gradband export --compact`` keeps only on the rows of one attack (ours): the
#: report reads the baffle's distances and band density of CDG's examples only (the paper's two
#: failure findings), and these reals are most of a gzip'd export's bytes.
COMPACT_ONLY_SOURCE: dict[str, tuple[str, tuple[str, ...]]] = {
    "examples": ("cdg", ("dist_start", "dist_goal", "band_obstacle_density")),
}
