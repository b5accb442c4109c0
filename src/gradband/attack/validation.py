"""The validation module (paper Section 4.2, Algorithm 2): which examples really attack the agent.

For every map, the clean agent (the network trained on that map) is rolled out on each
adversarial example; ``T_total`` (steps until the destination, or ``T_max``) and ``A_actual``
(the final cell) give ``F_attack = w1 ReLU(T_total - eps) + w2 ||A_actual - D||_2``
(:func:`gradband.attack.criteria.f_attack_batch`). Examples with ``F_attack > 0`` form the *valid sample
space* ``V``; ``N_success / M_total`` is the map's *generation precision*.

:func:`validate` runs **one** vectorised :func:`gradband.agents.evaluate.rollout` call for everything:
the clean map of every given map (to measure ``T_clean``) followed by every rolled-out example
of every map, each entry walked by its map's network (``net``). All maps of one call must share
one size (one vectorised environment); call it once per size and combine the per-map summaries
with :func:`summarize_by_size`.

Choices the paper leaves open (docs/paper.md, "What the paper leaves open"):

``eps``, the "threshold for normal time" (:class:`~gradband.attack.criteria.ValidationConfig`)
    Default: ``eps = epsilon_factor * T_clean`` per map, ``epsilon_factor = 1.5``, where ``T_clean`` is the same agent's ``T_total`` on the
    clean map, measured in the same rollout call (same greedy/seeded policy). An example then
    succeeds when the agent misses the destination (the distance term) or arrives more than 50 %
    later than on the clean map. The factor must be >= 1 so that the clean run itself never
    counts as attacked. ``ValidationConfig.epsilon`` gives an absolute threshold in steps instead, for every map
    (the paper's attack-effect table is reproduced by ``eps = 30`` on 20 x 20 maps).
Which examples are rolled out
    Only ``"valid"`` ones (non-empty, non-blocking; :mod:`gradband.attack.obstacle_set`). An ``"empty"``
    example adds nothing (it *is* the clean map, so it can never succeed); a ``"blocking"`` one
    disconnects the destination, so it "succeeds" trivially and is not a *dominant* example (the
    paper's baffles "do not block the path of robot at all"). Both are counted and reported but
    get no rollout, no ``F_attack`` and ``success = False``.
Generation precision
    :attr:`MapSummary.precision` = successes / ``valid`` examples (ours, the headline number);
    :attr:`MapSummary.precision_paper` = successes / all generated examples (the paper's
    ``M_total = 2 (N - 1)``, counting empty and blocking examples as non-successes).
Maps whose clean run fails
    If the clean agent does not reach the destination on its own map, or has ``F_attack > 0``
    there (an absolute ``eps`` below ``T_clean``), every example would trivially "succeed".
    Such maps are flagged (:attr:`MapSummary.clean_ok` False) and left out of the per-size
    means (their number is reported).
Per-size summary and confidence intervals
    :class:`SizeSummary`: mean over maps of the per-map precision with a two-sided 95 %
    Student-t interval (:func:`t_interval`, ``mean +- t_{n-1} s / sqrt(n)``, clipped to [0, 1];
    undefined, NaN, for fewer than two maps), as the paper averages per-map precisions over the
    1,000 maps of a size; plus the pooled precision (all successes / all valid examples of the
    size) with a Wilson score interval (:func:`wilson_interval`), which is defined for one map too.
    Maps with no valid example have no precision (NaN) and are left out of the mean (counted).
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gradband.agents.evaluate import Rollouts, network_index, rollout
from gradband.agents.interface import Agent, agent_config
from gradband.atomic import atomic_write_text
from gradband.attack.cdg import CDGResult
from gradband.attack.criteria import ValidationConfig, f_attack_batch
from gradband.attack.obstacle_set import AdversarialExample
from gradband.errors import ConfigError
from gradband.escape import csv_dict_writer, csv_text
from gradband.stats import Interval, t_interval, wilson_interval
from gradband.world.env import EnvConfig
from gradband.world.maps import Cell, GridMap

__all__ = [
    "EXAMPLE_FIELDS",
    "MAP_FIELDS",
    "ExampleOutcome",
    "Interval",
    "MapSummary",
    "SizeSummary",
    "ValidationConfig",
    "ValidationResult",
    "summarize_by_size",
    "t_interval",
    "validate",
    "wilson_interval",
    "write_csv",
]

#: Column order of :meth:`ValidationResult.to_rows` (one row per example).
EXAMPLE_FIELDS = (
    "map_id",
    "map_name",
    "kind",
    "index",
    "n_cells",
    "cells",
    "category",
    "t_total",
    "actual_x",
    "actual_y",
    "reached",
    "epsilon",
    "f_attack",
    "success",
)

#: Column order of :meth:`ValidationResult.map_rows` (one row per map).
MAP_FIELDS = (
    "map_id",
    "map_name",
    "height",
    "width",
    "network",
    "t_clean",
    "clean_reached",
    "clean_f_attack",
    "clean_ok",
    "epsilon",
    "n_examples",
    "n_valid",
    "n_blocking",
    "n_empty",
    "n_success",
    "precision",
    "precision_paper",
    "max_f_attack",
)


# ---------------------------------------------------------------------------------------------
# Result records
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ExampleOutcome:
    """What validation found for one example (one CSV row)."""

    map_id: int
    """Index of the example's map in the ``maps`` given to :func:`validate`."""
    map_name: str
    kind: str
    """``"row"`` or ``"column"``."""
    index: int
    """The row / column number."""
    cells: tuple[Cell, ...]
    """The added obstacle cells ``(x, y)``."""
    category: str
    """``"valid"`` (rolled out), ``"blocking"`` or ``"empty"`` (not rolled out)."""
    epsilon: float
    """The map's ``eps`` (steps)."""
    t_total: int | None = None
    """``T_total`` in steps (None if not rolled out)."""
    actual: Cell | None = None
    """``A_actual``, the final cell ``(x, y)`` (None if not rolled out)."""
    reached: bool | None = None
    """Whether the agent reached the destination (None if not rolled out)."""
    f_attack: float | None = None
    """``F_attack`` (None if not rolled out)."""
    rollout_index: int | None = None
    """Row of this example in :attr:`ValidationResult.rollouts` (None if not rolled out)."""
    example: AdversarialExample | None = field(default=None, repr=False)
    """The example itself (its perturbed map: ``example.grid_map()``)."""

    @property
    def n_cells(self) -> int:
        return len(self.cells)

    @property
    def rolled_out(self) -> bool:
        return self.rollout_index is not None

    @property
    def success(self) -> bool:
        """``F_attack > 0`` (the attack succeeded); False for examples not rolled out."""
        return self.f_attack is not None and self.f_attack > 0.0

    @property
    def label(self) -> str:
        """``row_03`` / ``column_12`` style name (zero-padded to two digits)."""
        return f"{self.kind}_{self.index:02d}"

    def to_row(self) -> dict[str, Any]:
        """The CSV row (keys :data:`EXAMPLE_FIELDS`); None where there is no value."""
        return {
            "map_id": self.map_id,
            "map_name": self.map_name,
            "kind": self.kind,
            "index": self.index,
            "n_cells": self.n_cells,
            "cells": ";".join(f"{x}:{y}" for x, y in self.cells),
            "category": self.category,
            "t_total": self.t_total,
            "actual_x": None if self.actual is None else self.actual[0],
            "actual_y": None if self.actual is None else self.actual[1],
            "reached": self.reached,
            "epsilon": self.epsilon,
            "f_attack": self.f_attack,
            "success": self.success,
        }


@dataclass(frozen=True)
class MapSummary:
    """Per-map outcome of validation: clean run, counts per class, generation precision."""

    map_id: int
    map_name: str
    height: int
    width: int
    network: int
    """The network of the model stack that walked this map."""
    t_clean: int
    """``T_total`` of the agent on the clean map."""
    clean_reached: bool
    clean_f_attack: float
    """``F_attack`` of the clean run (0 for a sound agent)."""
    epsilon: float
    n_examples: int
    """All examples given (the paper's ``M_total``, ``2 (N - 1)`` for a CDG result)."""
    n_valid: int
    n_blocking: int
    n_empty: int
    n_success: int
    """Valid examples with ``F_attack > 0``."""
    max_f_attack: float
    """Largest ``F_attack`` over the valid examples (NaN if there is none)."""

    @property
    def clean_ok(self) -> bool:
        """The clean agent reached the destination with ``F_attack = 0`` (else the map is excluded)."""
        return self.clean_reached and self.clean_f_attack == 0.0

    @property
    def precision(self) -> float:
        """Generation precision over the valid examples: ``n_success / n_valid`` (NaN if none)."""
        return self.n_success / self.n_valid if self.n_valid else math.nan

    @property
    def precision_paper(self) -> float:
        """Paper-style precision ``n_success / n_examples`` (NaN if no example)."""
        return self.n_success / self.n_examples if self.n_examples else math.nan

    def to_row(self) -> dict[str, Any]:
        """The CSV row (keys :data:`MAP_FIELDS`)."""
        row = {k: getattr(self, k) for k in MAP_FIELDS}
        return row


@dataclass(frozen=True)
class SizeSummary:
    """Generation precision of one map size (module docstring, "Per-size summary")."""

    height: int
    width: int
    n_maps: int
    """All maps of this size."""
    n_excluded_clean: int
    """Maps left out because the clean run failed (``clean_ok`` False)."""
    n_without_valid: int
    """Maps (with a sound clean run) that have no valid example, so no precision."""
    precision: Interval
    """Mean over maps of ``MapSummary.precision``, Student-t interval."""
    precision_paper: Interval
    """Mean over maps of ``MapSummary.precision_paper``, Student-t interval."""
    pooled: Interval
    """All successes / all valid examples of the included maps, Wilson interval."""
    n_examples: int
    n_valid: int
    n_blocking: int
    n_empty: int
    n_success: int

    def to_row(self) -> dict[str, Any]:
        return {
            "height": self.height,
            "width": self.width,
            "n_maps": self.n_maps,
            "n_excluded_clean": self.n_excluded_clean,
            "n_without_valid": self.n_without_valid,
            "precision_mean": self.precision.estimate,
            "precision_ci_low": self.precision.low,
            "precision_ci_high": self.precision.high,
            "precision_paper_mean": self.precision_paper.estimate,
            "precision_paper_ci_low": self.precision_paper.low,
            "precision_paper_ci_high": self.precision_paper.high,
            "pooled_precision": self.pooled.estimate,
            "pooled_ci_low": self.pooled.low,
            "pooled_ci_high": self.pooled.high,
            "n_examples": self.n_examples,
            "n_valid": self.n_valid,
            "n_blocking": self.n_blocking,
            "n_empty": self.n_empty,
            "n_success": self.n_success,
        }


def summarize_by_size(maps: Iterable[MapSummary], confidence: float = 0.95) -> list[SizeSummary]:
    """One :class:`SizeSummary` per map size (sorted by size), from any number of validations."""
    groups: dict[tuple[int, int], list[MapSummary]] = {}
    for m in maps:
        groups.setdefault((m.height, m.width), []).append(m)
    out = []
    for (h, w), group in sorted(groups.items()):
        ok = [m for m in group if m.clean_ok]
        with_valid = [m for m in ok if m.n_valid > 0]
        out.append(
            SizeSummary(
                height=h,
                width=w,
                n_maps=len(group),
                n_excluded_clean=len(group) - len(ok),
                n_without_valid=len(ok) - len(with_valid),
                precision=t_interval([m.precision for m in with_valid], confidence),
                precision_paper=t_interval([m.precision_paper for m in ok if m.n_examples], confidence),
                pooled=wilson_interval(sum(m.n_success for m in ok), sum(m.n_valid for m in ok), confidence),
                n_examples=sum(m.n_examples for m in ok),
                n_valid=sum(m.n_valid for m in ok),
                n_blocking=sum(m.n_blocking for m in ok),
                n_empty=sum(m.n_empty for m in ok),
                n_success=sum(m.n_success for m in ok),
            )
        )
    return out


@dataclass(eq=False)
class ValidationResult:
    """Output of :func:`validate`."""

    examples: tuple[ExampleOutcome, ...]
    """Every example given, map by map, in the given order (rolled out or not)."""
    maps: tuple[MapSummary, ...]
    """One summary per map."""
    rollouts: Rollouts
    """The single rollout call: rows ``0 .. M-1`` the clean maps, then the valid examples
    (:attr:`ExampleOutcome.rollout_index`)."""
    w1: float
    w2: float
    epsilon_rule: str
    """How ``eps`` was set, e.g. ``"1.5 x T_clean"`` or ``"30 steps"``."""
    greedy: bool

    def for_map(self, map_id: int) -> tuple[ExampleOutcome, ...]:
        """The outcomes of one map's examples."""
        return tuple(o for o in self.examples if o.map_id == map_id)

    def valid_space(self, map_id: int | None = None) -> tuple[AdversarialExample, ...]:
        """The paper's ``V``: examples with ``F_attack > 0`` (of one map, or of all)."""
        return tuple(
            o.example
            for o in self.examples
            if o.success and o.example is not None and (map_id is None or o.map_id == map_id)
        )

    def summary_by_size(self, confidence: float = 0.95) -> list[SizeSummary]:
        """:func:`summarize_by_size` of this validation's maps."""
        return summarize_by_size(self.maps, confidence)

    def pooled(self, confidence: float = 0.95) -> Interval:
        """All successes / all valid examples over the maps with a sound clean run (Wilson)."""
        ok = [m for m in self.maps if m.clean_ok]
        return wilson_interval(sum(m.n_success for m in ok), sum(m.n_valid for m in ok), confidence)

    def to_rows(self) -> list[dict[str, Any]]:
        """One dict per example (keys :data:`EXAMPLE_FIELDS`), for :func:`write_csv`."""
        return [o.to_row() for o in self.examples]

    def map_rows(self) -> list[dict[str, Any]]:
        """One dict per map (keys :data:`MAP_FIELDS`)."""
        return [m.to_row() for m in self.maps]

    def clean_trajectory(self, map_id: int) -> list[Cell]:
        """Cells visited on the clean map (needs ``record_trajectories=True``)."""
        return self.rollouts.trajectory(map_id)

    def trajectory(self, outcome: ExampleOutcome) -> list[Cell]:
        """Cells visited on an example (rolled out, with ``record_trajectories=True``)."""
        if outcome.rollout_index is None:
            raise ConfigError(f"{outcome.category} example {outcome.label} was not rolled out")
        return self.rollouts.trajectory(outcome.rollout_index)


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------
def _examples_of(result: CDGResult | Sequence[AdversarialExample]) -> tuple[AdversarialExample, ...]:
    if isinstance(result, CDGResult):
        return result.examples
    examples = tuple(result)
    if not all(isinstance(e, AdversarialExample) for e in examples):
        raise ConfigError("results must be CDGResult objects or sequences of AdversarialExample")
    return examples


def validate(
    model: Agent,
    maps: Sequence[GridMap],
    results: Sequence[CDGResult | Sequence[AdversarialExample]],
    env_config: EnvConfig | None = None,
    *,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
    config: ValidationConfig | None = None,
    greedy: bool = True,
    seed: int | None = None,
    max_steps: int | None = None,
    record_trajectories: bool = False,
) -> ValidationResult:
    """Validate the examples of every map with its clean agent (Algorithm 2), in one rollout call.

    Args:
        model: the stack of clean agents.
        maps: the clean maps, all of one size.
        results: per map, its :class:`~gradband.attack.cdg.CDGResult` or any sequence of
            :class:`~gradband.attack.obstacle_set.AdversarialExample` built on that map (baselines).
        env_config: the environment the agents were trained in; default (None) the agent's own
            (:func:`gradband.agents.models.agent_env_config`), and a different one is refused.
        net: the network of each map (as in :func:`gradband.agents.evaluate.rollout`, one entry per
            map; default: network 0 for a single network, network ``i`` for map ``i`` when the
            stack has one per map).
        config: the eps rule and the weights of ``F_attack``
            (:class:`~gradband.attack.criteria.ValidationConfig`; default ``ValidationConfig()``).
        greedy: argmax actions (default); else sampled with ``seed``.
        max_steps: step limit (default the environment's ``T_max``).
        record_trajectories: keep the visited cells (for figures).

    Raises:
        ConfigError: maps of several sizes, ``len(results) != len(maps)``, an example built on
            another map, or bad ``net`` (a bad eps rule or bad weights are refused by
            :class:`~gradband.attack.criteria.ValidationConfig` itself).
    """
    cfg = config if config is not None else ValidationConfig()
    env = agent_config(model, env_config)
    maps = list(maps)
    results = list(results)
    if not maps:
        raise ConfigError("validate needs at least one map")
    if len(results) != len(maps):
        raise ConfigError(f"{len(results)} result(s) for {len(maps)} map(s)")
    shapes = {gm.shape for gm in maps}
    if len(shapes) != 1:
        raise ConfigError(
            f"validate runs one vectorised rollout: all maps must share one size, got "
            f"{sorted(f'{w} x {h}' for h, w in shapes)}; call it once per size"
        )
    n_maps = len(maps)
    map_net = network_index(net, n_maps, model)

    per_map = [_examples_of(r) for r in results]
    for m, (gm, examples) in enumerate(zip(maps, per_map, strict=True)):
        for ex in examples:
            if ex.base is not gm and ex.base != gm:
                raise ConfigError(
                    f"example {ex.kind} {ex.index} of result {m} was built on another map than "
                    f"map {m} ({gm.name or gm.digest()[:12]})"
                )

    # One batch: the clean maps first, then every valid example of every map.
    rolled: list[tuple[int, int]] = [
        (m, j) for m, examples in enumerate(per_map) for j, ex in enumerate(examples) if ex.category == "valid"
    ]
    batch = maps + [per_map[m][j].grid_map() for m, j in rolled]
    batch_net = np.concatenate([map_net, map_net[[m for m, _ in rolled]].astype(np.int64)])
    ro = rollout(
        model,
        batch,
        env,
        net=batch_net,
        greedy=greedy,
        seed=seed,
        max_steps=max_steps,
        record_trajectories=record_trajectories,
    )

    t_clean = ro.total_time[:n_maps].astype(np.int64)
    eps = cfg.thresholds(t_clean)
    rule = cfg.rule

    # F_attack, map by map (each map has its own eps and destination).
    row_map = np.concatenate([np.arange(n_maps), np.asarray([m for m, _ in rolled], dtype=np.int64)])
    f_all = np.empty(len(batch), dtype=np.float64)
    for m, gm in enumerate(maps):
        rows = np.flatnonzero(row_map == m)
        f_all[rows] = f_attack_batch(
            ro.final_position[rows], np.asarray(gm.goal), ro.total_time[rows], float(eps[m]), cfg.w1, cfg.w2
        )

    where = {key: n_maps + i for i, key in enumerate(rolled)}
    outcomes: list[ExampleOutcome] = []
    summaries: list[MapSummary] = []
    for m, (gm, examples) in enumerate(zip(maps, per_map, strict=True)):
        name = gm.name
        counts = {"valid": 0, "blocking": 0, "empty": 0}
        n_success, max_f = 0, math.nan
        for j, ex in enumerate(examples):
            counts[ex.category] = counts.get(ex.category, 0) + 1
            r = where.get((m, j))
            if r is None:
                outcomes.append(
                    ExampleOutcome(m, name, ex.kind, ex.index, tuple(ex.cells), ex.category, float(eps[m]), example=ex)
                )
                continue
            f = float(f_all[r])
            fx, fy = (int(c) for c in ro.final_position[r])
            outcome = ExampleOutcome(
                m,
                name,
                ex.kind,
                ex.index,
                tuple(ex.cells),
                ex.category,
                float(eps[m]),
                t_total=int(ro.total_time[r]),
                actual=(fx, fy),
                reached=bool(ro.reached[r]),
                f_attack=f,
                rollout_index=r,
                example=ex,
            )
            outcomes.append(outcome)
            n_success += outcome.success
            max_f = f if math.isnan(max_f) else max(max_f, f)
        summaries.append(
            MapSummary(
                map_id=m,
                map_name=name,
                height=gm.height,
                width=gm.width,
                network=int(map_net[m]),
                t_clean=int(t_clean[m]),
                clean_reached=bool(ro.reached[m]),
                clean_f_attack=float(f_all[m]),
                epsilon=float(eps[m]),
                n_examples=len(examples),
                n_valid=counts["valid"],
                n_blocking=counts["blocking"],
                n_empty=counts["empty"],
                n_success=n_success,
                max_f_attack=max_f,
            )
        )
    return ValidationResult(tuple(outcomes), tuple(summaries), ro, cfg.w1, cfg.w2, rule, greedy)


# ---------------------------------------------------------------------------------------------
# CSV output
# ---------------------------------------------------------------------------------------------
def _csv_value(value: Any) -> Any:
    if value is None:
        return ""
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, str):
        return csv_text(value)  # a map name starting with '=' is no spreadsheet formula
    return value


def write_csv(
    path: str | os.PathLike[str], rows: Sequence[Mapping[str, Any]], fields: Sequence[str] | None = None
) -> Path:
    """Write ``rows`` as CSV atomically (temporary file in the same directory, then rename).

    ``fields`` gives the columns (default: the first row's keys). None and NaN are written as
    empty cells, booleans as ``true`` / ``false``, text through :func:`gradband.escape.csv_text`
    (no cell a spreadsheet reads as a formula). A failure leaves no partial file at ``path``.
    """
    path = Path(path)
    if fields is None:
        if not rows:
            raise ConfigError("write_csv needs fields= when there are no rows")
        fields = list(rows[0].keys())
    buf = io.StringIO()
    writer = csv_dict_writer(buf, list(fields))
    writer.writeheader()
    for row in rows:
        writer.writerow({k: _csv_value(v) for k, v in row.items()})
    return atomic_write_text(path, buf.getvalue())
