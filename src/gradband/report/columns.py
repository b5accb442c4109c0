"""The data dictionary of the report's CSV tables (``RUN_DIR/report/<table>.csv``, ours: the
paper has no such tables), and ``docs/data-dictionary.md`` made from it and from the store's
(:data:`gradband.experiments.columns.STORE_COLUMNS`).

:data:`REPORT_COLUMNS` documents every column of every table of
:meth:`gradband.report.queries.ReportTables.csv_tables`, in the order the CSV has them, and
:data:`SENSITIVITY_COLUMNS` those of ``sensitivity.csv``;
:func:`gradband.report.queries.write_csv` types the cells by it, and the tests check each real
CSV header against it, so that a column cannot be added undocumented. Regenerate the page with
``python -m gradband.report.columns > docs/data-dictionary.md`` (a test says when it is stale).

Every interval is a 95 % interval: Student-t over maps (``ci_low`` / ``ci_high`` and the like,
clipped to [0, 1] for shares) unless said otherwise. A mean over maps leaves out the maps where
the quantity is undefined.
"""

from __future__ import annotations

from gradband.experiments.columns import STORE_COLUMNS, ColumnDoc, column

__all__ = ["REPORT_COLUMNS", "SENSITIVITY_COLUMNS", "data_dictionary_markdown", "report_columns"]

_c = column


_SHARE = "share 0-1"
_NONE_DEFINED = "no map of the group has a value"
_SIZE = _c("size", "integer", "map size N", "cells")
_PRESET = _c("preset", "text", "observation preset: perceptive or blind")
_DENSITY = _c("density", "real", "obstacle probability of the random maps", _SHARE, "a map-set run")
_MAPS = _c("maps", "integer", "maps (agents) in the group", "maps")
_WELL = _c("well_trained", "integer", "clean agents of the group that are well trained", "maps")
_SOURCE = _c("source", "text", "the attack: cdg (the paper's), cdg-path (ours), random or exhaustive (baselines, ours)")


def _ci(prefix: str, what: str, null: str = _NONE_DEFINED) -> tuple[ColumnDoc, ColumnDoc]:
    return (
        _c(f"{prefix}ci_low", "real", f"lower end of the 95 % interval of {what}", _SHARE, null),
        _c(f"{prefix}ci_high", "real", f"upper end of the 95 % interval of {what}", _SHARE, null),
    )


#: Every column of every report CSV table, by table, in the CSV's order.
REPORT_COLUMNS: dict[str, tuple[ColumnDoc, ...]] = {
    "certification": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _c("max_length", "text", "longest baffle certified (several, comma-separated, if the run mixed them)", "cells"),
        _MAPS,
        _c("certified", "integer", "maps on which no straight baffle of at most max_length cells succeeds", "maps"),
        _c("share_certified", "real", "certified / maps", _SHARE),
        _c("immune_share", "real", "mean over maps of 1 - succeeded / examples (ours)", _SHARE, _NONE_DEFINED),
        *_ci("", "the immune share (Student-t over maps)"),
        _c("maps_with_examples", "integer", "maps with at least one non-blocking baffle", "maps"),
        _c("baffles_per_map", "real", "mean straight baffles per map, blocking ones included", "baffles"),
        _c("examples_per_map", "real", "mean non-blocking baffles per map", "baffles"),
        _c("succeeded_per_map", "real", "mean succeeding baffles per map", "baffles"),
        _c("seconds_per_map", "real", "mean certification wall time per map", "s"),
    ),
    "certified": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _c(
            "max_length",
            "text",
            "longest baffle of the certificate (several, comma-separated, if the run mixed them)",
            "cells",
        ),
        _c("maps", "integer", "maps whose clean agent was sound (defended)", "maps"),
        _c("certified_before", "integer", "maps whose clean agent was certified already", "maps"),
        _c("certified", "integer", "maps whose defended agent is certified", "maps"),
        _c("share_certified", "real", "certified / maps", _SHARE),
        _c("impossible", "integer", "maps where no policy of the observation can be certified (not retrained)", "maps"),
        _c(
            "retained",
            "real",
            "share of maps whose defended agent solves the clean map within path_ratio x BFS",
            _SHARE,
        ),
        _c("succeeded_before_per_map", "real", "mean succeeding baffles against the clean agent", "baffles"),
        _c("succeeded_after_per_map", "real", "mean succeeding baffles against the defended agent", "baffles"),
        _c("rounds_per_map", "real", "mean retraining rounds", "rounds"),
        _c("updates_per_map", "real", "mean updates over all rounds", "updates"),
        _c("seconds_per_map", "real", "mean wall time of a map's certified training", "s"),
    ),
    "judgements": (
        _c("method", "text", "the defence: gb, traditional, gr or gb-iterated (ours)"),
        _c("size", "text", "map size N, or all: every size pooled"),
        _PRESET,
        _DENSITY,
        _c("maps", "integer", "defended maps judged", "maps"),
        *(
            doc
            for attack, what in (
                ("cdg", "the held-out CDG examples (test split of V)"),
                ("cdg-path", "CDG-path's examples that beat the clean agent (ours)"),
                ("certify", "the certified baffles that beat the clean agent (ours)"),
            )
            for doc in (
                _c(f"judged_{attack}", "integer", f"maps judged on {what}", "maps"),
                _c(f"immune_{attack}", "real", f"mean over maps of immune precision on {what}", _SHARE, _NONE_DEFINED),
                _c(f"ci_low_{attack}", "real", "lower end of its 95 % t-interval", _SHARE, "fewer than 2 maps"),
                _c(f"ci_high_{attack}", "real", "upper end of its 95 % t-interval", _SHARE, "fewer than 2 maps"),
                _c(f"maps_{attack}", "integer", "maps with at least one such example (the mean's maps)", "maps"),
                _c(f"examples_{attack}", "integer", f"examples of {what}, summed over maps", "examples"),
            )
        ),
        _c(
            "retention",
            "real",
            "share of judged maps whose defended agent is still well trained",
            _SHARE,
            _NONE_DEFINED,
        ),
        _c("seconds_per_map", "real", "mean retraining wall time per map", "s", "not measured"),
        _c("judge_seconds_per_map", "real", "wall time of the judging per map", "s", "not measured"),
        _c("paper", "real", "the paper's immune precision of the method", _SHARE, "a method of ours (no paper figure)"),
    ),
    "distribution": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _c(
            "measure",
            "text",
            "the per-map value: cdg (successes / valid examples), cdg-m-total (successes / all 2(N-1) examples, "
            "the paper's M_total), cdg-path (ours) or gb (GB 1:N immune precision on the held-out CDG examples)",
        ),
        _c(
            "maps",
            "integer",
            "maps with a value: well-trained maps with a valid example (gb: with a held-out example)",
            "maps",
        ),
        _c("mean", "real", "mean over the maps (the report's figure)", _SHARE),
        _c("p10", "real", "10th percentile over the maps (linear interpolation)", _SHARE),
        _c("p25", "real", "25th percentile over the maps", _SHARE),
        _c("median", "real", "median over the maps", _SHARE),
        _c("p75", "real", "75th percentile over the maps", _SHARE),
        _c("p90", "real", "90th percentile over the maps", _SHARE),
        _c("best", "real", "the largest per-map value", _SHARE),
        _c("best_map", "text", "the map with the largest value (the first uid on a tie)"),
        _c("share_zero", "real", "share of the maps whose value is 0", _SHARE),
        _c(
            "paper",
            "real",
            "the paper's figure for the size (generation precision; gb: immune precision), read as one map's",
            _SHARE,
            "the paper has no figure for the size",
        ),
        _c(
            "at_or_above_paper",
            "integer",
            "maps whose value is at or above the paper's figure (to its printed rounding)",
            "maps",
            "the paper has no figure for the size",
        ),
        _c(
            "share_at_or_above_paper",
            "real",
            "at_or_above_paper / maps: the chance that one random map gives the paper's figure or more",
            _SHARE,
            "the paper has no figure for the size",
        ),
    ),
    "maps_run": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _c("jobs_done", "integer", "jobs of the group that finished", "jobs"),
        _c("jobs_failed", "integer", "jobs of the group that failed (listed in failed_jobs)", "jobs"),
        _c("maps", "integer", "maps of the done jobs (each map once, whatever its presets)", "maps"),
        _c(
            "map_indices",
            "text",
            "the maps' indices in their stream (map i of size N, density and seed is the same map in every run), "
            "as ranges such as 0-767; 's<seed>: ' before each seed's where the group has several; '-' for maps "
            "without an index",
            null="no job of the group finished",
        ),
        _c(
            "failed_jobs",
            "text",
            "each failed job as '<job_id>: <its error: a traceback's last line>', separated by '; '",
            null="no job failed",
        ),
    ),
    "clock": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _c(
            "stage",
            "text",
            "train (the clean training) or defence_gb, defence_traditional, defence_gr (a defence's retraining)",
        ),
        _c(
            "budget_seconds",
            "real",
            "the stage's wall-clock budget per job ([train] or [defence] max_seconds)",
            "s",
            "no budget: these jobs ran without one",
        ),
        _c("jobs", "integer", "finished jobs of the group", "jobs"),
        _c("median_seconds", "real", "median over jobs of the stage's wall time", "s"),
        _c("max_seconds", "real", "the longest job's stage wall time", "s"),
        _c("jobs_at_budget", "integer", "jobs whose stage lasted at least the budget (the clock ended it)", "jobs"),
        _c("maps", "integer", "train: agents trained; a defence: maps it defended", "maps"),
        _c("not_well_trained", "integer", "of them, agents not well trained at the stage's end", "maps"),
    ),
    "budget": (
        _c("size", "text", "map size N, or all: every size pooled"),
        _PRESET,
        _DENSITY,
        _SOURCE,
        _c("ours", "boolean", "the attack is one of ours (cdg-path), not the paper's or a baseline"),
        _c("n_cells", "integer", "cells the example adds (its baffle's length k; nothing truncated)", "cells"),
        _c("valid", "integer", "valid examples of this attack with exactly k cells", "examples"),
        _c("success", "integer", "of them, the ones that succeed (F_attack > 0)", "examples"),
        _c("maps", "integer", "maps those examples come from", "maps"),
        _c("success_rate", "real", "success / valid (attack budget curve, ours)", _SHARE),
        *_ci("", "the success rate (Wilson at the effective sample size between maps, examples pooled over maps)"),
    ),
    "rounds": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _c("round", "integer", "round of iterated gradient-band training (ours); 1 is the paper's 1:N", "round"),
        _MAPS,
        _c("retrained", "integer", "maps whose agent was retrained in this round", "maps"),
        _c("train_still_succeeding", "integer", "training-split examples still succeeding after the round", "examples"),
        _c("train_examples", "integer", "training-split examples of V", "examples"),
        _c("maps_train_immune", "integer", "maps whose training split is immune after the round", "maps"),
        _c("immune_fair", "real", "mean over maps of held-out immune precision after the round", _SHARE, _NONE_DEFINED),
        *_ci("fair_", "it (Student-t over maps)"),
        _c("maps_judged", "integer", "maps with a held-out example (the mean's maps)", "maps"),
        _c(
            "retention",
            "real",
            "share of maps whose agent is still well trained on the clean map",
            _SHARE,
            _NONE_DEFINED,
        ),
        _c(
            "gb_immune_fair",
            "real",
            "the same group's one-round gradient band (gb), for comparison",
            _SHARE,
            "gb not run",
        ),
        *_ci("gb_", "gb's immune precision", "gb not run"),
        _c("gb_retention", "real", "gb's retention", _SHARE, "gb not run"),
        _c("paper_gb", "real", "the paper's immune precision of gradient-band training (95.50 %)", _SHARE),
    ),
    "paths": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _SOURCE,
        _c("maps", "integer", "well-trained maps with a valid example (the agents behind the precision table)", "maps"),
        _c("valid", "integer", "valid examples of well-trained agents with the on-path flag recorded", "examples"),
        _c("on_clean_path", "integer", "of them, baffles covering a cell of the clean agent's greedy path", "examples"),
        _c("share_on_path", "real", "on_clean_path / valid", _SHARE, "no valid example"),
        _c("success_on_path", "real", "attack success rate of the on-path examples", _SHARE, "no on-path example"),
        _c(
            "success_off_path",
            "real",
            "attack success rate of the other examples",
            _SHARE,
            "every example is on the path",
        ),
    ),
    "training": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _MAPS,
        _WELL,
        _c("share_well_trained", "real", "well_trained / maps", _SHARE),
        _c(
            "mean_path_ratio",
            "real",
            "mean greedy path / shortest path of the well-trained agents",
            "ratio",
            "no agent is well trained",
        ),
        _c("train_seconds_per_map", "real", "mean training wall time per map", "s", "not measured"),
    ),
    "critic": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _MAPS,
        _WELL,
        _c(
            "critic_error",
            "real",
            "mean |critic - exact value of the agent's greedy policy| over maps (ours)",
            "return",
        ),
        _c("error_ci_low", "real", "lower end of its 95 % t-interval (unclipped)", "return", "fewer than 2 maps"),
        _c("error_ci_high", "real", "upper end of its 95 % t-interval (unclipped)", "return", "fewer than 2 maps"),
        _c("start_error", "real", "mean critic error at the start cell", "return", _NONE_DEFINED),
        _c("value_step", "real", "mean change per step of the true value (the error's scale)", "return", _NONE_DEFINED),
        _c(
            "spurious_maxima",
            "real",
            "mean share of free cells that are local maxima of CDG's value map",
            _SHARE,
            _NONE_DEFINED,
        ),
        _c("descent_left_start", "real", "share of maps whose CDG descent left the start cell", _SHARE, _NONE_DEFINED),
        _c("critic_converged", "real", "share of maps whose critic met TrainConfig.critic_tol", _SHARE, _NONE_DEFINED),
    ),
    "precision": (
        _SIZE,
        _PRESET,
        _DENSITY,
        _SOURCE,
        _c("maps", "integer", "well-trained maps attacked", "maps"),
        _c("maps_with_precision", "integer", "of them, maps with a defined precision (a valid example)", "maps"),
        _c(
            "precision",
            "real",
            "generation precision (successes / valid examples), mean over maps",
            _SHARE,
            _NONE_DEFINED,
        ),
        *_ci("", "precision"),
        _c(
            "precision_paper_denominator",
            "real",
            "successes / all examples (the paper's M_total), mean over maps",
            _SHARE,
            _NONE_DEFINED,
        ),
        *_ci("paper_", "precision_paper_denominator"),
        _c("pooled", "real", "success / valid, pooled over the maps", _SHARE, "no valid example"),
        _c("examples", "integer", "examples generated", "examples"),
        _c("valid", "integer", "valid examples", "examples"),
        _c("success", "integer", "valid examples with F_attack > 0", "examples"),
        _c("blocking", "integer", "examples that disconnect start from destination", "examples"),
        _c("empty", "integer", "examples that add no cell", "examples"),
        _c(
            "paper_generation",
            "real",
            "the paper's generation precision at this size",
            _SHARE,
            "the paper has no number for this size",
        ),
    ),
    "defences": (
        _c("method", "text", "the defence: gb (1:N gradient band), traditional or gr (gradient regularisation)"),
        _c("size", "text", "map size N, or all: every size pooled"),
        _PRESET,
        _DENSITY,
        _c("maps", "integer", "maps of the group", "maps"),
        _c(
            "immune_fair",
            "real",
            "immune precision on the held-out test split, mean over maps (ours)",
            _SHARE,
            _NONE_DEFINED,
        ),
        *_ci("fair_", "immune_fair"),
        _c("maps_judged", "integer", "maps with a defined immune_fair", "maps"),
        _c(
            "immune_paper_protocol",
            "real",
            "immune precision on V's remaining examples (the paper's protocol), mean over maps",
            _SHARE,
            _NONE_DEFINED,
        ),
        *_ci("paper_", "immune_paper_protocol"),
        _c(
            "retention",
            "real",
            "share of defended agents still well trained on the clean map (ours)",
            _SHARE,
            _NONE_DEFINED,
        ),
        _c(
            "second_round",
            "real",
            "immunity to a fresh CDG attack on agent_new, mean over maps (ours)",
            _SHARE,
            _NONE_DEFINED,
        ),
        *_ci("second_", "second_round"),
        _c("seconds_per_map", "real", "mean retraining wall time per defended map", "s", "no map was defended"),
        _c("well_trained", "integer", "defended agents well trained on their training maps", "maps"),
        _c("paper", "real", "the paper's overall immune precision of the method", _SHARE, "the paper has none"),
    ),
    "failure_distance": (
        _PRESET,
        _c("distance_to", "text", "start or goal: the end the distance is measured to"),
        _c("bin_low", "real", "lower edge of the bin of distance / map size (inclusive)", "ratio"),
        _c("bin_high", "real", "upper edge (exclusive)", "ratio"),
        _c("examples", "integer", "valid CDG examples in the bin", "examples"),
        _c("success_rate", "real", "share of them that succeed", _SHARE),
    ),
    "failure_band": (
        _PRESET,
        _c(
            "band_obstacle_share_low",
            "real",
            "lower edge of the bin of the band's share of original obstacles (inclusive)",
            _SHARE,
        ),
        _c("band_obstacle_share_high", "real", "upper edge (exclusive)", _SHARE),
        _c("maps", "integer", "GB-defended maps in the bin", "maps"),
        _c("immune_failure", "real", "1 - mean immune precision (paper protocol) of those maps", _SHARE),
    ),
    "per_map": (
        _c("map_uid", "text", "the map entry, unique in the run"),
        _c("file", "text", "the map file"),
        _c("file_name", "text", "its file name"),
        _c("kind", "text", "map kind: random, maze, room, empty or other"),
        _c("pair", "integer", "start/destination pair of the file, from 0"),
        _c("height", "integer", "rows", "cells"),
        _c("width", "integer", "columns", "cells"),
        _c("endpoints", "text", "(start x, y) -> (destination x, y)"),
        _PRESET,
        _c("seed", "integer", "the job's seed"),
        _c("well_trained", "boolean", "the clean agent is well trained"),
        _c("path_ratio", "real", "greedy path / shortest path", "ratio", "the destination is not reached"),
        _c("cdg_precision", "real", "CDG generation precision", _SHARE, "no valid example, or the clean run fails"),
        _c("cdg_valid", "integer", "CDG's valid examples", "examples", "CDG did not run"),
        _c("random_precision", "real", "random-baffle precision", _SHARE, "no valid example, or not run"),
        _c("random_valid", "integer", "random baffles' valid examples", "examples", "not run"),
        _c("gb_immune", "real", "GB immune precision (fair protocol)", _SHARE, "not defended, or no test example"),
    ),
    "per_kind": (
        _c("kind", "text", "map kind: random, maze, room, empty or other"),
        _PRESET,
        _c("entries", "integer", "map entries of the kind", "maps"),
        _c("well_trained", "integer", "of them, well trained", "maps"),
        _c("cdg_precision", "real", "mean CDG precision of the well-trained entries", _SHARE, _NONE_DEFINED),
        _c(
            "random_precision",
            "real",
            "mean random-baffle precision of the well-trained entries",
            _SHARE,
            _NONE_DEFINED,
        ),
        _c("paired", "integer", "well-trained entries with both precisions", "maps"),
        _c("paired_cdg", "real", "mean CDG precision over the paired entries", _SHARE, "no paired entry"),
        _c("paired_random", "real", "mean random precision over the paired entries", _SHARE, "no paired entry"),
        _c("cdg_minus_random", "real", "mean paired difference CDG - random", _SHARE, "no paired entry"),
        _c("cdg_ahead", "integer", "paired entries where CDG beats random", "maps"),
        _c("gb_immune", "real", "mean GB immune precision (fair) of the well-trained entries", _SHARE, _NONE_DEFINED),
    ),
}


#: The columns of ``sensitivity.csv`` (``gradband sensitivity``, :mod:`gradband.report.sensitivity`):
#: one row per reading, size, preset and density.
SENSITIVITY_COLUMNS: tuple[ColumnDoc, ...] = (
    _c("reading", "text", "the reading's name in the study configuration"),
    _c("factor", "text", "the factor the reading varies (defaults: the reference)"),
    _c("setting", "text", "the reading's overrides, key = value (sizes left out); (base): none"),
    _c("reference", "boolean", "the row belongs to the reference reading's factor"),
    _SIZE,
    _PRESET,
    _DENSITY,
    _c("maps", "integer", "maps trained", "maps", "no training row"),
    _c("well_trained", "integer", "of them, well trained", "maps", "no training row"),
    _c("cdg_precision", "real", "CDG generation precision, mean over the well-trained maps", _SHARE, _NONE_DEFINED),
    *_ci("cdg_", "cdg_precision"),
    _c("cdg_valid", "integer", "CDG's valid examples", "examples"),
    _c(
        "cdg_judged",
        "integer",
        "well-trained maps with a precision (a valid example, and a clean run with F_attack = 0)",
        "maps",
    ),
    _c("cdg_success", "integer", "of them, successful", "examples"),
    _c("random_precision", "real", "random-baffle precision, mean over maps", _SHARE, "not run, or " + _NONE_DEFINED),
    *_ci("random_", "random_precision", "not run, or " + _NONE_DEFINED),
    _c("lift", "real", "cdg_precision / random_precision", "ratio", "random_precision is 0 or undefined"),
    _c(
        "share_on_path",
        "real",
        "share of CDG's valid examples on the clean agent's greedy path",
        _SHARE,
        "not recorded",
    ),
    _c(
        "success_on_path",
        "real",
        "share of those on-path examples that succeed",
        _SHARE,
        "none on the path, or not recorded",
    ),
    _c("critic_error", "real", "mean critic error against the greedy policy's exact value", "return", "not recorded"),
    _c("descent_stuck", "real", "share of maps whose CDG descent did not leave the start", _SHARE, "not recorded"),
    _c(
        "gb_immune",
        "real",
        "GB immune precision (fair protocol), mean over maps",
        _SHARE,
        "not run, or " + _NONE_DEFINED,
    ),
    *_ci("gb_", "gb_immune", "not run, or " + _NONE_DEFINED),
    _c("paper_generation", "real", "the paper's generation precision at this size", _SHARE, "the paper has none"),
)


def report_columns(table: str) -> tuple[ColumnDoc, ...]:
    """The documented columns of a report CSV table (KeyError for an unknown one)."""
    return REPORT_COLUMNS[table]


def _escape(text: str) -> str:
    return text.replace("|", "\\|")


def _table_markdown(title: str, columns: tuple[ColumnDoc, ...], values: bool = False) -> list[str]:
    """A table's columns as a Markdown table; ``values``: with each column's valid values (the
    store's tables, whose values are checked when read: :mod:`gradband.experiments.store`)."""
    head = "| column | type | unit | meaning | empty (NULL) means |" + (" valid values |" if values else "")
    lines = [f"### `{title}`", "", head, "|---|---|---|---|---|" + ("---|" if values else "")]
    for c in columns:
        line = f"| `{c.name}` | {c.type} | {c.unit or '-'} | {_escape(c.meaning)} | {_escape(c.null)} |"
        lines.append(line + (f" {c.values or '-'} |" if values else ""))
    return [*lines, ""]


def data_dictionary_markdown() -> str:
    """The text of ``docs/data-dictionary.md``: every column of every exported table."""
    lines = [
        "# Data dictionary",
        "",
        "<!-- Generated by `python -m gradband.report.columns > docs/data-dictionary.md` from",
        "gradband.experiments.columns and gradband.report.columns; tests/test_data_dictionary.py",
        "fails when it is stale. Edit those modules, not this page. -->",
        "",
        "Every column of every table that gradband exports (ours: the paper has no result tables).",
        "",
        "- **CSV** (`gradband export --format csv`, `gradband report`): an empty cell is NULL (or an",
        "  undefined mean); an `integer` is written without a decimal point even in a column with",
        "  empty cells (pandas `Int64` semantics: `3`, never `3.0`); a `boolean` is `true` / `false`;",
        "  a `real` is Python's shortest round-trip text.",
        "- **Parquet** (`gradband export --format parquet`, needs `gradband[parquet]`): `integer` is",
        "  int64, `real` float64, `text` string, `boolean` bool; each field's metadata holds its",
        "  `description`, `unit` and `null` from this page.",
        "- **SQLite** (`RUN_DIR/results.sqlite`): the same tables; a boolean is INTEGER 0 / 1.",
        "- `share 0-1`: a proportion (0.25 is 25 %); `return`: the agent's (unshaped) return scale;",
        "  intervals are 95 % (Student-t over maps, clipped to [0, 1] for shares, unless said).",
        "",
        "## The result store (`gradband export RUN_DIR`: `RUN_DIR/<format>/<table>.<format>`)",
        "",
        "A store or an export read back (`gradband report`, `gradband export`, a merge) is checked",
        "first: every value must be of its column's type (a `real` finite) and within its valid",
        "values (a `boolean` is 0 or 1), and NULL only where this page says what NULL means; a",
        "value that is not is refused, naming the file, table, column and row.",
        "",
    ]
    for table, columns in STORE_COLUMNS.items():
        lines += _table_markdown(table, columns, values=True)
    lines += ["## The report's tables (`gradband report RUN_DIR`: `RUN_DIR/report/<table>.csv`)", ""]
    lines += [
        "Every table is written, with its header only when it has no row (`per_map` and `per_kind`:",
        "map-set runs only; `critic`: stores that record the critic's quality).",
        "",
    ]
    for table, columns in REPORT_COLUMNS.items():
        lines += _table_markdown(table, columns)
    lines += ["## The sensitivity study (`gradband sensitivity`: `<report dir>/sensitivity.csv`)", ""]
    lines += _table_markdown("sensitivity", SENSITIVITY_COLUMNS)
    return "\n".join(lines).rstrip("\n") + "\n"


if __name__ == "__main__":  # pragma: no cover
    import sys

    sys.stdout.write(data_dictionary_markdown())
