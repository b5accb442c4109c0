"""What a defence reports: per example, per map, per map size.

The paper's second validation (Section 4.3) attacks ``agent_new`` with the remaining examples
of ``V`` and reports the *immune precision* ``I_success / N_success``: the share of those
examples with ``F_attack = 0``, averaged over the maps of a size. Per map
(:class:`MapDefence`) this is reported under both protocols of :mod:`gradband.defence.split`
(fair: the held-out test split; paper: the remaining examples), and besides the paper:

*Retention*
    ``agent_new`` is still well trained on the clean map (greedy path within ``path_ratio`` x
    BFS).
*Second round*
    CDG run again on ``agent_new``'s own value map; second-round precision = share of its valid
    examples with ``F_attack = 0`` against ``agent_new`` (:mod:`gradband.defence.second_validation`).
*Timing*
    The wall time of the batched retraining job (trainer construction, training and the final
    stop-rule evaluation; not the immunity evaluation) divided by the number of maps in it
    (amortised seconds per map), plus the updates each map needed.
*Rounds* (ours, ``"gb-iterated"``)
    Iterated gradient-band training (:mod:`gradband.defence.iterated`) records every defended map
    after every round (:class:`MapRound`): immune precision on the held-out split, retention and
    the train-split examples still succeeding; :attr:`DefenceResult.rounds`.
Maps left out
    A map whose clean run fails (``MapSummary.clean_ok`` False: every example would "succeed")
    or whose ``V`` is empty is not retrained (its new network is the clean one) and has no
    precision; both are counted in the per-size summaries (:class:`DefenceSizeSummary`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from gradband.defence.config import METHODS, DefenceConfig
from gradband.stats import Interval, t_interval, wilson_interval
from gradband.world.maps import GridMap

if TYPE_CHECKING:
    from gradband.agents.a2c import TrainReport
    from gradband.agents.config import TrainConfig
    from gradband.agents.models import ActorCritic
    from gradband.attack.validation import ValidationResult

__all__ = [
    "DEFENCE_EXAMPLE_FIELDS",
    "DEFENCE_MAP_FIELDS",
    "DEFENCE_ROUND_FIELDS",
    "DefenceResult",
    "DefenceSizeSummary",
    "ExampleImmunity",
    "MapDefence",
    "MapRound",
    "summarize_defences",
]

#: Column order of :meth:`DefenceResult.example_rows`.
DEFENCE_EXAMPLE_FIELDS = (
    "method",
    "map_id",
    "map_name",
    "example_id",
    "kind",
    "index",
    "n_cells",
    "cells",
    "digest",
    "split",
    "trained",
    "remaining",
    "f_attack_clean",
    "epsilon",
    "t_total",
    "actual_x",
    "actual_y",
    "reached",
    "f_attack",
    "immune",
)

#: Column order of :meth:`DefenceResult.to_rows`.
DEFENCE_MAP_FIELDS = (
    "method",
    "map_id",
    "map_name",
    "digest",
    "height",
    "width",
    "network",
    "clean_ok",
    "defended",
    "n_valid",
    "train_ids",
    "test_ids",
    "trained_ids",
    "n_test",
    "n_test_immune",
    "immune_fair",
    "n_remaining",
    "n_remaining_immune",
    "immune_paper",
    "n_trained",
    "n_trained_immune",
    "epsilon",
    "epsilon_new",
    "clean_t_total_new",
    "shortest",
    "retention",
    "second_examples",
    "second_valid",
    "second_immune",
    "second_precision",
    "well_trained",
    "updates",
    "seconds",
)


#: Column order of :meth:`DefenceResult.round_rows` (iterated gradient band, ours).
DEFENCE_ROUND_FIELDS = (
    "method",
    "map_id",
    "map_name",
    "round",
    "retrained",
    "trained_id",
    "n_train",
    "n_train_success",
    "n_test",
    "n_test_immune",
    "immune_fair",
    "n_remaining",
    "n_remaining_immune",
    "immune_paper",
    "retention",
    "second_valid",
    "second_immune",
    "second_precision",
    "well_trained",
    "updates",
    "seconds",
    "train_immune",
)


@dataclass(frozen=True, eq=False)
class ExampleImmunity:
    """One example rolled out with ``agent_new`` (one CSV row)."""

    map_id: int
    map_name: str
    example_id: str
    """``row_03`` / ``column_12`` (validation's label; ``@j`` appended if a label repeats)."""
    kind: str
    index: int
    cells: tuple[tuple[int, int], ...]
    digest: str
    """Digest of the example map (what the leak checks compare)."""
    split: Literal["train", "test", "second"]
    """Train / test split of V, or ``"second"`` for a second-round CDG example."""
    trained: bool
    """The method trained on this example map."""
    remaining: bool
    """Counts in the paper protocol (in V and not trained on)."""
    f_attack_clean: float | None
    """F_attack against the clean agent (None for second-round examples)."""
    epsilon: float
    t_total: int
    actual: tuple[int, int]
    reached: bool
    f_attack: float
    """F_attack against agent_new."""

    @property
    def immune(self) -> bool:
        """``F_attack = 0`` against agent_new."""
        return self.f_attack == 0.0

    def to_row(self, method: str) -> dict[str, Any]:
        """This example as one row of ``method``'s example table (keys :data:`DEFENCE_EXAMPLE_FIELDS`)."""
        return {
            "method": method,
            "map_id": self.map_id,
            "map_name": self.map_name,
            "example_id": self.example_id,
            "kind": self.kind,
            "index": self.index,
            "n_cells": len(self.cells),
            "cells": ";".join(f"{x}:{y}" for x, y in self.cells),
            "digest": self.digest,
            "split": self.split,
            "trained": self.trained,
            "remaining": self.remaining,
            "f_attack_clean": self.f_attack_clean,
            "epsilon": self.epsilon,
            "t_total": self.t_total,
            "actual_x": self.actual[0],
            "actual_y": self.actual[1],
            "reached": self.reached,
            "f_attack": self.f_attack,
            "immune": self.immune,
        }


def _share(k: int, n: int) -> float:
    return k / n if n else math.nan


class _Precisions:
    """The precisions of a record with the counts ``n_test(_immune)``, ``n_remaining(_immune)``, ``second_valid`` / ``second_immune``."""

    n_test: int
    n_test_immune: int
    n_remaining: int
    n_remaining_immune: int
    second_valid: int
    second_immune: int

    @property
    def immune_fair(self) -> float:
        """Immune precision on the held-out test split (NaN if empty)."""
        return _share(self.n_test_immune, self.n_test)

    @property
    def immune_paper(self) -> float:
        """Immune precision on the remaining examples of V (paper protocol; NaN if none)."""
        return _share(self.n_remaining_immune, self.n_remaining)

    @property
    def second_precision(self) -> float:
        """Share of the second-round valid examples with F_attack = 0 (NaN if none)."""
        return _share(self.second_immune, self.second_valid)

    def _row(self, method: str, fields: tuple[str, ...]) -> dict[str, Any]:
        """This record as one row: ``method``, then ``fields[1:]`` (tuples of ids joined by ``;``)."""
        row: dict[str, Any] = {"method": method}
        for k in fields[1:]:
            v = getattr(self, k)
            row[k] = ";".join(v) if isinstance(v, tuple) else v
        return row


@dataclass(frozen=True)
class MapDefence(_Precisions):
    """Per-map outcome of one defence."""

    map_id: int
    map_name: str
    digest: str
    height: int
    width: int
    network: int
    """The clean agent's network for this map."""
    clean_ok: bool
    """The clean agent's own run was sound (validation's ``clean_ok``)."""
    defended: bool
    """The map was retrained (clean run sound and V not empty)."""
    n_valid: int
    """|V|: examples with F_attack > 0 against the clean agent."""
    train_ids: tuple[str, ...]
    """Example ids of the train split of V."""
    test_ids: tuple[str, ...]
    """Example ids of the held-out test split of V."""
    trained_ids: tuple[str, ...]
    """Example ids the method trained on (GB: one; traditional: its train-split list; GR: none)."""
    n_test: int
    n_test_immune: int
    n_remaining: int
    """Examples of V not trained on (paper protocol)."""
    n_remaining_immune: int
    n_trained: int
    """Examples trained on (same digest as a training map)."""
    n_trained_immune: int
    """Of those, F_attack = 0 for agent_new (GB removed the failure it was trained on)."""
    epsilon: float
    """eps of the first validation (clean agent)."""
    epsilon_new: float
    """eps used against agent_new (DefenceConfig.epsilon_reference)."""
    clean_t_total_new: int
    """agent_new's greedy T_total on the clean map."""
    shortest: int
    """BFS length of the clean map."""
    retention: bool
    """agent_new is still well trained on the clean map (within path_ratio x BFS)."""
    second_examples: int
    """Second round: examples CDG generated on agent_new's value map (all classes)."""
    second_valid: int
    """Second round: valid (non-empty, non-blocking) ones, rolled out."""
    second_immune: int
    """Second round: valid ones with F_attack = 0 against agent_new."""
    well_trained: bool
    """The retraining met the stop rule on every training map (False if not defended)."""
    updates: int
    """Updates until well trained (the job's total if never; 0 if not defended)."""
    seconds: float
    """Amortised wall seconds: batched job time / defended maps (NaN if not defended)."""

    def to_row(self, method: str) -> dict[str, Any]:
        """This map as one row of ``method``'s map table (keys :data:`DEFENCE_MAP_FIELDS`; id lists joined by ``;``)."""
        return self._row(method, DEFENCE_MAP_FIELDS)


@dataclass(frozen=True)
class MapRound(_Precisions):
    """One defended map after one round of iterated gradient-band training (ours; :mod:`gradband.defence.iterated`).

    A map whose train split became immune is not retrained in later rounds; its agent, and so
    this record, stays as it was (``retrained`` False), so every round averages the same maps.
    ``immune_paper`` here is over the examples of V not trained on in any round so far.
    """

    map_id: int
    map_name: str
    round: int
    """1, 2, ...: round 1 is the paper's 1:N training (GB's draw from the train split)."""
    retrained: bool
    """The map was retrained in this round (False: its train split was immune already)."""
    trained_id: str
    """Id of the example this round trained on ('' when not retrained)."""
    n_train: int
    """Examples of the train split of V."""
    n_train_success: int
    """Of those, F_attack > 0 against the agent after this round (0: the train split is immune)."""
    n_test: int
    n_test_immune: int
    n_remaining: int
    """Examples of V never trained on in rounds 1..round (paper protocol)."""
    n_remaining_immune: int
    retention: bool
    """The agent after this round is still well trained on the clean map."""
    second_valid: int
    second_immune: int
    well_trained: bool
    """This round's retraining met its stop rule (the last retraining's, when not retrained)."""
    updates: int
    """Updates of this round's retraining (0 when not retrained)."""
    seconds: float
    """Amortised wall seconds of this round's batched job (NaN when not retrained)."""

    @property
    def train_immune(self) -> bool:
        """No example of the train split succeeds any more (the loop's stop rule)."""
        return self.n_train_success == 0

    def to_row(self, method: str) -> dict[str, Any]:
        """This record as one row (keys :data:`DEFENCE_ROUND_FIELDS`)."""
        return self._row(method, DEFENCE_ROUND_FIELDS)


@dataclass(frozen=True)
class DefenceSizeSummary:
    """One defence on one map size: means over maps with 95 % intervals (validation's helpers)."""

    method: str
    height: int
    width: int
    n_maps: int
    n_excluded_clean: int
    """Maps left out: the clean run failed."""
    n_without_valid: int
    """Maps left out: V empty."""
    n_defended: int
    n_well_trained: int
    immune_fair: Interval
    """Mean over maps of the fair immune precision (Student-t)."""
    immune_paper: Interval
    """Mean over maps of the paper-protocol immune precision (Student-t)."""
    pooled_fair: Interval
    """All immune test examples / all test examples (Wilson)."""
    pooled_paper: Interval
    """All immune remaining examples / all remaining examples (Wilson)."""
    trained_immune: Interval
    """Immune share of the examples trained on, pooled (Wilson)."""
    second_round: Interval
    """Mean over maps of the second-round precision (Student-t)."""
    retention: Interval
    """Share of defended maps still well trained on the clean map (Wilson)."""
    updates: Interval
    """Mean updates per defended map (Student-t, not clipped)."""
    seconds_per_map: float
    """Batched job seconds / defended maps, over all jobs of this size."""

    def to_row(self) -> dict[str, Any]:
        """One flat row: the counts, then per interval its estimate, ``_ci_low``, ``_ci_high`` and ``_n``."""
        row: dict[str, Any] = {
            "method": self.method,
            "height": self.height,
            "width": self.width,
            "n_maps": self.n_maps,
            "n_excluded_clean": self.n_excluded_clean,
            "n_without_valid": self.n_without_valid,
            "n_defended": self.n_defended,
            "n_well_trained": self.n_well_trained,
        }
        for name in (
            "immune_fair",
            "immune_paper",
            "pooled_fair",
            "pooled_paper",
            "trained_immune",
            "second_round",
            "retention",
            "updates",
        ):
            iv: Interval = getattr(self, name)
            row[f"{name}"] = iv.estimate
            row[f"{name}_ci_low"] = iv.low
            row[f"{name}_ci_high"] = iv.high
            row[f"{name}_n"] = iv.n
        row["seconds_per_map"] = self.seconds_per_map
        return row


@dataclass(eq=False)
class DefenceResult:
    """Output of :func:`gradband.defence.defend.defend`: the new agents and what they resist."""

    method: str
    config: DefenceConfig
    model: ActorCritic
    """The new stack, network ``i`` for ``maps[i]`` (clean copy where not defended)."""
    maps: tuple[GridMap, ...]
    per_map: tuple[MapDefence, ...]
    examples: tuple[ExampleImmunity, ...]
    """Every example of V of every defended map, then the second-round ones, against agent_new."""
    clean_validation: ValidationResult
    """The first validation (clean agent): V and eps come from here."""
    train_config: TrainConfig
    """The retraining's settings (n_envs raised for traditional training if needed)."""
    report: TrainReport | None
    """The batched job's report (agents in the order of :attr:`defended_maps`; None if no map was defended)."""
    job_seconds: float
    """Wall time of the batched retraining (trainer construction, training, final evaluation)."""
    training_maps: tuple[tuple[GridMap, ...], ...]
    """Per map, what its trainer walked (empty if not defended): read off the trainer."""
    defended_maps: tuple[int, ...] = field(default=())
    """Indices of the maps that were retrained, in trainer order (gb-iterated: in its first round)."""
    rounds: tuple[MapRound, ...] = field(default=())
    """gb-iterated (ours): every defended map after every round, by round then map; empty for the other methods."""

    def to_rows(self) -> list[dict[str, Any]]:
        """One dict per map (keys :data:`DEFENCE_MAP_FIELDS`)."""
        return [r.to_row(self.method) for r in self.per_map]

    def example_rows(self) -> list[dict[str, Any]]:
        """One dict per example (keys :data:`DEFENCE_EXAMPLE_FIELDS`)."""
        return [e.to_row(self.method) for e in self.examples]

    def round_rows(self) -> list[dict[str, Any]]:
        """One dict per map and round (keys :data:`DEFENCE_ROUND_FIELDS`; empty unless gb-iterated)."""
        return [r.to_row(self.method) for r in self.rounds]

    def summary_by_size(self, confidence: float = 0.95) -> list[DefenceSizeSummary]:
        """:func:`summarize_defences` of this result alone."""
        return summarize_defences([self], confidence)

    def training_digests(self, map_id: int) -> set[str]:
        """Digests of every map the trainer of ``map_id`` walked."""
        return {gm.digest() for gm in self.training_maps[map_id]}


def summarize_defences(results: Iterable[DefenceResult], confidence: float = 0.95) -> list[DefenceSizeSummary]:
    """One :class:`DefenceSizeSummary` per (method, size), over any number of results."""
    groups: dict[tuple[str, int, int], list[tuple[DefenceResult, MapDefence]]] = {}
    seconds: dict[tuple[str, int, int], float] = {}
    for res in results:
        for md in res.per_map:
            key = (res.method, md.height, md.width)
            groups.setdefault(key, []).append((res, md))
        if res.per_map:
            key = (res.method, res.per_map[0].height, res.per_map[0].width)
            seconds[key] = seconds.get(key, 0.0) + (res.job_seconds if res.defended_maps else 0.0)
    order = {m: i for i, m in enumerate(METHODS)}
    out = []
    for key in sorted(groups, key=lambda k: (order.get(k[0], 99), k[1], k[2])):
        method, h, w = key
        mds = [md for _, md in groups[key]]
        ok = [m for m in mds if m.clean_ok]
        d = [m for m in ok if m.defended]
        out.append(
            DefenceSizeSummary(
                method=method,
                height=h,
                width=w,
                n_maps=len(mds),
                n_excluded_clean=len(mds) - len(ok),
                n_without_valid=sum(m.n_valid == 0 for m in ok),
                n_defended=len(d),
                n_well_trained=sum(m.well_trained for m in d),
                immune_fair=t_interval([m.immune_fair for m in d], confidence),
                immune_paper=t_interval([m.immune_paper for m in d], confidence),
                pooled_fair=wilson_interval(sum(m.n_test_immune for m in d), sum(m.n_test for m in d), confidence),
                pooled_paper=wilson_interval(
                    sum(m.n_remaining_immune for m in d), sum(m.n_remaining for m in d), confidence
                ),
                trained_immune=wilson_interval(
                    sum(m.n_trained_immune for m in d), sum(m.n_trained for m in d), confidence
                ),
                second_round=t_interval([m.second_precision for m in d], confidence),
                retention=wilson_interval(sum(m.retention for m in d), len(d), confidence),
                updates=t_interval([float(m.updates) for m in d], confidence, clip=None),
                seconds_per_map=seconds.get(key, 0.0) / len(d) if d else math.nan,
            )
        )
    return out
