"""The second validation (paper Section 4.3): attack ``agent_new`` and score every example with F_attack.

The paper attacks ``agent_new`` with the remaining examples of ``V`` and counts those with
``F_attack = 0`` (immune). Here every example of ``V`` of every retrained map is rolled out
(each record says whether it was trained on, is in the train or test split, and counts as
"remaining"; :mod:`gradband.defence.split`), plus, beyond the paper, a *second round*: CDG run
again on ``agent_new``'s own value map (:func:`gradband.agents.evaluate.value_map`,
:func:`gradband.attack.cdg.generate_examples`), its valid examples attacking ``agent_new``.
The clean maps are rolled out too (retention, ``eps`` of ``"self"``). All of it -- clean maps,
every example of ``V``, every second-round example, all maps -- is one vectorised
:func:`gradband.agents.evaluate.rollout` call.

``eps`` of ``F_attack`` after training (``DefenceConfig.epsilon_reference``; the paper does not
say which agent's "normal time" applies after retraining):

``"clean"`` (default)
    the clean agent's threshold, ``epsilon_factor x T_clean`` with ``T_clean`` the *clean*
    agent's greedy time on the clean map (as :func:`gradband.attack.validation.validate` sets it
    for the first validation): an example is immunised when the new agent arrives within the
    same "normal time" that defined the attack's success.
``"self"``
    validation's rule applied to ``agent_new`` (its own greedy time on the clean map).

``ValidationConfig.epsilon`` gives an absolute threshold in steps for every map instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from gradband.agents.evaluate import Rollouts, rollout, value_map
from gradband.agents.models import ActorCritic
from gradband.attack.cdg import CDGResult, generate_examples
from gradband.attack.criteria import f_attack_batch
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import ValidationResult
from gradband.defence.config import DefenceConfig
from gradband.defence.records import ExampleImmunity
from gradband.defence.split import MapPlan
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

__all__ = ["SecondValidation", "epsilon_after", "second_round_examples", "second_validation"]


@dataclass(frozen=True, eq=False)
class SecondValidation:
    """``agent_new`` on the clean maps, on ``V`` and on the second-round examples."""

    clean_t_total: NDArray[np.int32]
    """(n,) agent_new's greedy T_total on each clean map."""
    clean_reached: NDArray[np.bool_]
    """(n,) whether agent_new reached the destination of each clean map."""
    epsilon_new: NDArray[np.float64]
    """(n,) eps used against agent_new (:func:`epsilon_after`)."""
    examples: tuple[ExampleImmunity, ...]
    """Every example of V of every retrained map (maps in trainer order), then the second-round ones."""
    valid_by_map: dict[int, list[ExampleImmunity]]
    """Per map (all of them), its records of V."""
    second_by_map: dict[int, list[ExampleImmunity]]
    """Per map (all of them), its second-round records."""
    second_generated: dict[int, int]
    """Per retrained map, how many examples the second round's CDG generated (all classes); absent without a second round."""


@dataclass(frozen=True)
class _Row:
    """One example row of the rollout batch and what its record will say."""

    map_id: int
    example_id: str
    example: AdversarialExample
    digest: str
    split: Literal["train", "test", "second"]
    trained: bool
    remaining: bool
    f_attack_clean: float | None


def second_round_examples(
    model: ActorCritic, maps: Sequence[GridMap], active: Sequence[int], env: EnvConfig, config: DefenceConfig
) -> dict[int, CDGResult]:
    """CDG on agent_new's own value map of each retrained map (``active``; network ``m`` for ``maps[m]``)."""
    if not config.second_round or not active:
        return {}
    unshaped = config.cdg is None or config.cdg.value == "unshaped"  # the value map the first round read
    vm = value_map(model, [maps[m] for m in active], env, net=np.asarray(active), unshaped=unshaped)
    return {
        m: generate_examples(maps[m], vm[k], config.cdg, connectivity=env.connectivity) for k, m in enumerate(active)
    }


def epsilon_after(
    config: DefenceConfig, validation: ValidationResult, t_clean_new: NDArray[np.integer]
) -> NDArray[np.float64]:
    """eps of each map against agent_new: the first validation's (``"clean"``) or the rule on ``t_clean_new`` (module docstring)."""
    vc = config.validation
    if vc.epsilon is None and config.epsilon_reference == "clean":
        return np.array([s.epsilon for s in validation.maps], dtype=np.float64)
    return vc.thresholds(t_clean_new)


def _example_rows(plans: Sequence[MapPlan], active: Sequence[int], second: dict[int, CDGResult]) -> list[_Row]:
    """The example rows of the batch: V of every retrained map, then every valid second-round example."""
    rows: list[_Row] = []
    for m in active:
        p = plans[m]
        for v in p.valid:
            trained = v.digest in p.trained_digests
            split = "test" if v.digest in p.test else "train"
            rows.append(_Row(m, v.example_id, v.example, v.digest, split, trained, not trained, v.f_attack_clean))
    for m in active:
        for ex in second[m].valid if m in second else ():
            eid = f"{ex.kind}_{ex.index:02d}"  # CDG gives one example per row / column: unique
            rows.append(_Row(m, eid, ex, ex.grid_map().digest(), "second", False, False, None))
    return rows


def _f_attack(
    ro: Rollouts, maps: Sequence[GridMap], row_map: NDArray[np.int64], eps: NDArray[np.float64], config: DefenceConfig
) -> NDArray[np.float64]:
    """F_attack of every rollout row, against its map's destination and eps."""
    vc = config.validation
    f_all = np.empty(len(row_map), dtype=np.float64)
    for m, gm in enumerate(maps):
        rows = np.flatnonzero(row_map == m)
        f_all[rows] = f_attack_batch(
            ro.final_position[rows], np.asarray(gm.goal), ro.total_time[rows], float(eps[m]), vc.w1, vc.w2
        )
    return f_all


def second_validation(
    model: ActorCritic,
    maps: Sequence[GridMap],
    plans: Sequence[MapPlan],
    active: Sequence[int],
    env: EnvConfig,
    config: DefenceConfig,
    validation: ValidationResult,
) -> SecondValidation:
    """Roll agent_new (``model``, network ``m`` for ``maps[m]``) out on everything, in one call, and record it.

    Args:
        model: agent_new, one network per map.
        maps: the clean maps.
        plans: per map, V, its split and what was trained on.
        active: the retrained maps (trainer order); only their examples are rolled out.
        env: the environment.
        config: the defence (eps rule, F_attack weights, second round and its CDG settings).
        validation: the first validation (the clean agent's eps).
    """
    n = len(maps)
    second = second_round_examples(model, maps, active, env, config)
    rows = _example_rows(plans, active, second)
    # One batch: the n clean maps first (row m is maps[m]), then the example rows.
    batch = list(maps) + [r.example.grid_map() for r in rows]
    row_map = np.asarray(list(range(n)) + [r.map_id for r in rows], dtype=np.int64)
    ro = rollout(model, batch, env, net=row_map)
    eps_new = epsilon_after(config, validation, ro.total_time[:n])
    f_all = _f_attack(ro, maps, row_map, eps_new, config)

    records: list[ExampleImmunity] = []
    valid_by_map: dict[int, list[ExampleImmunity]] = {m: [] for m in range(n)}
    second_by_map: dict[int, list[ExampleImmunity]] = {m: [] for m in range(n)}
    for k, r in enumerate(rows):
        b = n + k
        fx, fy = (int(c) for c in ro.final_position[b])
        rec = ExampleImmunity(
            map_id=r.map_id,
            map_name=maps[r.map_id].name,
            example_id=r.example_id,
            kind=r.example.kind,
            index=r.example.index,
            cells=tuple(r.example.cells),
            digest=r.digest,
            split=r.split,
            trained=r.trained,
            remaining=r.remaining,
            f_attack_clean=r.f_attack_clean,
            epsilon=float(eps_new[r.map_id]),
            t_total=int(ro.total_time[b]),
            actual=(fx, fy),
            reached=bool(ro.reached[b]),
            f_attack=float(f_all[b]),
        )
        records.append(rec)
        (second_by_map if r.split == "second" else valid_by_map)[r.map_id].append(rec)
    return SecondValidation(
        clean_t_total=ro.total_time[:n],
        clean_reached=ro.reached[:n],
        epsilon_new=eps_new,
        examples=tuple(records),
        valid_by_map=valid_by_map,
        second_by_map=second_by_map,
        second_generated={m: len(res.examples) for m, res in second.items()},
    )
