"""Iterated gradient-band training (ours, not in the paper): the paper's 1:N training repeated.

The paper's adversarial training module (Section 4.3) retrains the clean agent ONCE, on one
example of the valid sample space ``V``, and claims the immunity generalises to the other
examples of the gradient band. :func:`iterated_gradient_band` asks what more rounds of the same
step buy, for up to ``DefenceConfig.iterated_rounds`` rounds:

- round 1 is exactly ``"gb"`` (:func:`gradband.defence.defend.defend`): the same split of ``V``
  (:mod:`gradband.defence.split`), the same draw of ONE example from the train split, the same
  retraining of the clean agent;
- round ``r > 1`` takes the CURRENT agent (the one after round ``r - 1``), whose second validation
  rolled it out on every example of ``V``; of the train split's examples that still succeed
  (``F_attack > 0``, same eps and weights as the second validation), ONE is drawn (seeded by
  ``DefenceConfig.seed``, the map's digest and ``r``) and the current agent is retrained on it
  alone, as GB retrains (:func:`gradband.defence.defend.defend_plans`: the clean agent's trainer,
  its stop rule, ``DefenceConfig.max_updates`` per round; the trainer's seed is
  ``DefenceConfig.seed + r - 1``);
- a map stops once no train-split example succeeds against its agent (its train split is
  immune); the loop ends when every map has stopped, i.e. at the first round that finds no
  successful train example on any map, or after ``iterated_rounds`` rounds.

The held-out test split is never trained on in any round, so the fair immune precision of every
round is judged on examples no round saw. After each round every defended map has a
:class:`~gradband.defence.records.MapRound`: immune precision on the test split, retention (the
agent still well trained on the clean map), the train-split examples still succeeding, the
paper-protocol precision over the examples of ``V`` not trained on so far, and the second-round
CDG attack on the agent's own value map. A map that has stopped keeps its agent, and its record
is repeated (``retrained`` False), so every round averages the same maps.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from gradband.agents.a2c import ProgressFn
from gradband.agents.config import MAX_SEED, TrainConfig
from gradband.agents.evaluate import network_index
from gradband.agents.models import ActorCritic, agent_env_config
from gradband.attack.cdg import CDGResult
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import ValidationResult
from gradband.defence.config import DefenceConfig
from gradband.defence.defend import defend, defend_plans, plan_map
from gradband.defence.records import DefenceResult, ExampleImmunity, MapDefence, MapRound
from gradband.defence.split import MapPlan, examples_by_digest, valid_space
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

__all__ = ["RoundCallback", "iterated_gradient_band", "round_record", "still_succeeding"]

RoundCallback = Callable[[int, Sequence[MapRound]], None]
"""Called after each round with the round's number and its records (one per defended map)."""


def still_succeeding(train: Sequence[str], records: Sequence[ExampleImmunity]) -> list[str]:
    """Digests of the train split (in the split's order) with an example that still succeeds.

    Args:
        train: the map's train-split digests (:attr:`MapPlan.train`).
        records: the map's records of ``V`` against the current agent (its last second validation).
    """
    failing = {r.digest for r in records if r.split == "train" and not r.immune}
    return [d for d in train if d in failing]


def round_record(md: MapDefence, records: Sequence[ExampleImmunity], rnd: int, trained_id: str) -> MapRound:
    """The :class:`MapRound` of a map retrained in round ``rnd`` on example ``trained_id``."""
    return MapRound(
        map_id=md.map_id,
        map_name=md.map_name,
        round=rnd,
        retrained=True,
        trained_id=trained_id,
        n_train=len(md.train_ids),
        n_train_success=sum(1 for r in records if r.split == "train" and not r.immune),
        n_test=md.n_test,
        n_test_immune=md.n_test_immune,
        n_remaining=md.n_remaining,
        n_remaining_immune=md.n_remaining_immune,
        retention=md.retention,
        second_valid=md.second_valid,
        second_immune=md.second_immune,
        well_trained=md.well_trained,
        updates=md.updates,
        seconds=md.seconds,
    )


def _round_seed(seed: int, rnd: int) -> int:
    """The trainer's seed of round ``rnd``: ``seed + rnd - 1``, wrapped into TrainConfig's range."""
    return (seed + rnd - 1) % (MAX_SEED + 1)


def _draw(seed: int, gm: GridMap, rnd: int, digests: Sequence[str]) -> str:
    """One of ``digests``, drawn by a generator of ``seed``, the map's digest and the round."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(gm.digest()[:15], 16), rnd])
    return digests[int(rng.integers(len(digests)))]


def iterated_gradient_band(
    model: ActorCritic,
    maps: Sequence[GridMap],
    examples: Sequence[CDGResult | Sequence[AdversarialExample]],
    env_config: EnvConfig | None = None,
    config: DefenceConfig | None = None,
    *,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
    clean_train_config: TrainConfig | None = None,
    validation: ValidationResult | None = None,
    first_round: DefenceResult | None = None,
    progress: ProgressFn | None = None,
    on_round: RoundCallback | None = None,
) -> DefenceResult:
    """Iterated gradient-band training of every map, each round one batched job (module docstring).

    Args:
        model, maps, examples, env_config, net, clean_train_config, validation: as
            :func:`gradband.defence.defend.defend`.
        config: the defence (its ``method`` is ignored; ``iterated_rounds`` bounds the rounds);
            default ``DefenceConfig(method="gb-iterated")``.
        first_round: GB's result on exactly these agents, maps, examples and settings, to reuse
            as round 1 (:func:`gradband.defence.compare.compare_defences` passes it); None: run it.
        progress: the trainer's progress callback of every round; its records carry ``"round"``.
        on_round: called after each round (:data:`RoundCallback`).

    Returns:
        The agents after the last round as a :class:`~gradband.defence.records.DefenceResult` of
        method ``"gb-iterated"``: per map the record of its last retraining (updates and seconds
        summed over its rounds, ``trained_ids`` every example trained on), ``job_seconds`` summed
        over the rounds, ``report`` the first round's, and :attr:`~DefenceResult.rounds`.
    """
    cfg = replace(config if config is not None else DefenceConfig(), method="gb-iterated")
    gb_cfg = replace(cfg, method="gb")
    env = agent_env_config(model, env_config)
    maps = list(maps)
    map_net = network_index(net, len(maps), model)

    def round_progress(rnd: int) -> ProgressFn | None:
        return None if progress is None else (lambda rec: progress({**rec, "round": float(rnd)}))

    # Round 1: the paper's 1:N training.
    if first_round is None:
        first = defend(
            model,
            maps,
            examples,
            env,
            gb_cfg,
            net=map_net,
            clean_train_config=clean_train_config,
            validation=validation,
            progress=round_progress(1),
        )
    elif first_round.method != "gb" or first_round.maps != tuple(maps) or first_round.config != gb_cfg:
        raise ConfigError("first_round must be the 'gb' result of the same maps and settings")
    else:
        first = first_round
    validation = first.clean_validation
    plans: list[MapPlan] = []
    for m, gm in enumerate(maps):
        valid = valid_space(validation, m)
        defended = validation.maps[m].clean_ok and bool(valid)
        plans.append(plan_map("gb", gm, valid, gb_cfg, defended))  # the same split and draw as round 1
    defended_maps = [m for m, p in enumerate(plans) if p.training]
    if any(plans[m].ids_of(plans[m].trained_digests) != first.per_map[m].trained_ids for m in defended_maps):
        raise ConfigError("first_round was made with other settings (its draw differs from this config's)")

    per_map: list[MapDefence] = list(first.per_map)
    records: dict[int, list[ExampleImmunity]] = {m: [] for m in range(len(maps))}
    for e in first.examples:
        records[e.map_id].append(e)
    updates = {m: per_map[m].updates for m in defended_maps}
    seconds = {m: per_map[m].seconds for m in defended_maps}
    walked: dict[int, list[GridMap]] = {m: list(first.training_maps[m]) for m in range(len(maps))}
    current, job_seconds = first.model, first.job_seconds
    latest = {m: round_record(per_map[m], records[m], 1, per_map[m].trained_ids[0]) for m in defended_maps}
    rounds: list[MapRound] = [latest[m] for m in defended_maps]
    if on_round is not None:
        on_round(1, [latest[m] for m in defended_maps])

    for rnd in range(2, cfg.iterated_rounds + 1):
        chosen: dict[int, str] = {}
        for m in defended_maps:
            left = still_succeeding(plans[m].train, records[m])
            if left:
                chosen[m] = _draw(cfg.seed, maps[m], rnd, left)
        if not chosen:
            break  # no map has a successful train example: every train split is immune
        step: list[MapPlan] = []
        for m, p in enumerate(plans):
            if m in chosen:
                example = examples_by_digest(p.valid)[chosen[m]]
                p = replace(p, training=[example.grid_map()], trained_digests=p.trained_digests | {chosen[m]})
                plans[m] = p
            step.append(replace(p, training=p.training if m in chosen else []))
        res = defend_plans(
            current,
            maps,
            step,
            validation,
            env,
            replace(gb_cfg, seed=_round_seed(cfg.seed, rnd)),
            networks=map_net,
            clean_train_config=clean_train_config,
            progress=round_progress(rnd),
        )
        current, job_seconds = res.model, job_seconds + res.job_seconds
        for m in chosen:
            per_map[m] = res.per_map[m]
            records[m] = [e for e in res.examples if e.map_id == m]
            updates[m] += res.per_map[m].updates
            seconds[m] += res.per_map[m].seconds
            walked[m] += res.training_maps[m]
            trained_id = plans[m].ids_of({chosen[m]})[0]
            latest[m] = round_record(per_map[m], records[m], rnd, trained_id)
        for m in defended_maps:
            if m not in chosen:  # stopped: same agent, same record
                latest[m] = replace(latest[m], round=rnd, retrained=False, trained_id="", updates=0, seconds=math.nan)
        this_round = [latest[m] for m in defended_maps]
        rounds += this_round
        if on_round is not None:
            on_round(rnd, this_round)

    final = [
        replace(md, updates=updates[m], seconds=seconds[m]) if m in updates else md for m, md in enumerate(per_map)
    ]
    return DefenceResult(
        method="gb-iterated",
        config=cfg,
        model=current,
        maps=tuple(maps),
        per_map=tuple(final),
        examples=tuple(e for m in range(len(maps)) for e in records[m]),
        clean_validation=validation,
        train_config=first.train_config,
        report=first.report,
        job_seconds=job_seconds,
        training_maps=tuple(tuple(walked[m]) for m in range(len(maps))),
        defended_maps=first.defended_maps,
        rounds=tuple(rounds),
    )
