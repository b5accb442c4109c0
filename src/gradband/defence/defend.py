"""One defence for many maps, as one batched job: the paper's adversarial training module (Section 4.3).

:func:`defend` runs, for the maps of one size:

1. *prepare*: the clean networks of the maps (:func:`gradband.defence.retrain.substack`) and
   their first validation (:func:`gradband.attack.validation.validate`, Algorithm 2), which gives
   each map's valid sample space ``V``;
2. *plan*: per map, the split of ``V`` (:mod:`gradband.defence.split`) and what the method trains
   on -- ONE example drawn from the train split for ``"gb"``
   (:mod:`gradband.defence.gradient_band`), the clean map and the train split for
   ``"traditional"`` (:mod:`gradband.defence.traditional`), the clean map for ``"gr"``
   (:mod:`gradband.defence.gradient_regularisation`);
3. *retrain*: one :class:`~gradband.agents.a2c.BatchedTrainer` (a
   :class:`~gradband.defence.retrain.RetrainTrainer`, or GR's subclass) over every map with
   something to train on, continuing from copies of the clean networks;
4. *second validation*: ``agent_new`` attacked with ``V`` and a second CDG round, one rollout
   (:mod:`gradband.defence.second_validation`);
5. *assemble*: per-map records and the :class:`~gradband.defence.records.DefenceResult`
   (:mod:`gradband.defence.records`).

Timing (not in the paper, which reports seconds per map of a paced maze): the wall time of the
batched retraining job (trainer construction, training and the final stop-rule evaluation; not
the immunity evaluation) divided by the number of maps in it. A process's one-time torch
initialisation is done before the clock starts (:func:`_warm_up`), so the defences timed one
after the other in one run (:func:`gradband.defence.compare.compare_defences`) are comparable.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gradband.agents.a2c import BatchedTrainer, ProgressFn, TrainReport
from gradband.agents.config import TrainConfig
from gradband.agents.evaluate import network_index
from gradband.agents.models import ActorCritic, agent_env_config
from gradband.attack.cdg import CDGResult
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import ValidationResult, validate
from gradband.defence.config import DefenceConfig, Method
from gradband.defence.gradient_band import gradient_band_training
from gradband.defence.gradient_regularisation import (
    GradientRegularizedTrainer,
    gr_min_updates,
    gradient_regularisation_training,
)
from gradband.defence.records import DefenceResult, MapDefence
from gradband.defence.retrain import RetrainTrainer, substack
from gradband.defence.second_validation import SecondValidation, second_validation
from gradband.defence.split import MapPlan, ValidExample, examples_by_digest, map_rng, split_valid_space, valid_space
from gradband.defence.traditional import traditional_train_config, traditional_training
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

__all__ = ["defend", "defend_plans", "plan_map"]

_WARM = False


def _warm_up() -> None:
    """One-time per-process initialisation, done before any defence's clock starts.

    The first optimiser step and backward pass of a process pay for lazy imports
    and kernel set-up (about 1 s here), which would otherwise be charged to whichever defence
    runs first in a comparison: two updates of each trainer on a throw-away 1 x 3 map.
    """
    global _WARM
    if _WARM:
        return
    tiny = GridMap(np.zeros((1, 3), dtype=np.bool_), (0, 0), (2, 0))
    cfg = TrainConfig(n_envs=2, n_steps=2, max_updates=2, eval_every=1)
    for cls in (RetrainTrainer, GradientRegularizedTrainer):
        trainer = cls([tiny], EnvConfig(), cfg, min_updates=2)
        trainer.train()
    _WARM = True


# ---------------------------------------------------------------------------------------------
# 1. prepare
# ---------------------------------------------------------------------------------------------
def _check_inputs(maps: Sequence[GridMap], examples: Sequence[object]) -> None:
    """One batched job needs at least one map, all of one size, and one example set per map."""
    if not maps:
        raise ConfigError("defend needs at least one map")
    if len({gm.shape for gm in maps}) != 1:
        raise ConfigError("defend runs one batched job: all maps must share one size; call it once per size")
    if len(examples) != len(maps):
        raise ConfigError(f"{len(examples)} example set(s) for {len(maps)} map(s)")


# ---------------------------------------------------------------------------------------------
# 2. plan
# ---------------------------------------------------------------------------------------------
def plan_map(method: Method, gm: GridMap, valid: list[ValidExample], config: DefenceConfig, defended: bool) -> MapPlan:
    """Split ``V`` of map ``gm`` and choose what ``method`` trains on (nothing when not ``defended``).

    The map's generator (:func:`gradband.defence.split.map_rng`) draws the split first and then
    gradient-band training's one example, so every method gets the same split of a map.
    """
    rng = map_rng(config.seed, gm)
    train, test = split_valid_space([v.digest for v in valid], config.test_fraction, rng)
    training: list[GridMap] = []
    trained: list[str] = []
    if defended:
        by_digest = examples_by_digest(valid)
        if method in ("gb", "gb-iterated"):  # iterated GB's first round is GB's draw
            training, trained = gradient_band_training(train, by_digest, rng)
        elif method == "traditional":
            training, trained = traditional_training(gm, train, by_digest, config)
        else:
            training, trained = gradient_regularisation_training(gm)
    return MapPlan(valid, train, test, training, set(trained))


def _plans(maps: Sequence[GridMap], validation: ValidationResult, config: DefenceConfig) -> list[MapPlan]:
    """Every map's plan; a map is defended when its clean run was sound and its ``V`` is not empty."""
    plans = []
    for m, gm in enumerate(maps):
        valid = valid_space(validation, m)
        defended = validation.maps[m].clean_ok and bool(valid)
        plans.append(plan_map(config.method, gm, valid, config, defended))
    return plans


# ---------------------------------------------------------------------------------------------
# 3. retrain
# ---------------------------------------------------------------------------------------------
@dataclass
class _Retraining:
    """The batched job's outcome, per map of the call (not only the retrained ones)."""

    model: ActorCritic
    """agent_new: network ``m`` for map ``m`` (the clean copy where not retrained)."""
    report: TrainReport | None
    seconds: float
    solved: NDArray[np.bool_]
    updates: NDArray[np.int64]
    training_maps: list[tuple[GridMap, ...]]


def _train_config(
    config: DefenceConfig, clean_train_config: TrainConfig | None, plans: Sequence[MapPlan], active: Sequence[int]
) -> TrainConfig:
    """The retraining's TrainConfig (traditional training may need more environments per agent)."""
    tc = config.train_config(clean_train_config)
    if config.method == "traditional" and active:
        tc = traditional_train_config(tc, [plans[m].training for m in active])
    return tc


def _trainer(
    config: DefenceConfig,
    lists: list[list[GridMap]],
    env: EnvConfig,
    tc: TrainConfig,
    model: ActorCritic,
    active: Sequence[int],
    n_maps: int,
    gr_updates: Sequence[int] | NDArray[np.integer] | None,
) -> BatchedTrainer:
    """The method's trainer over the retrained maps' lists, continuing from ``model``."""
    if config.method == "gr":
        mins = gr_min_updates(config, active, n_maps, gr_updates)
        return GradientRegularizedTrainer(lists, env, tc, model=model, min_updates=mins, gr_lambda=config.gr_lambda)
    return RetrainTrainer(lists, env, tc, model=model)


def _retrain(
    config: DefenceConfig,
    clean: ActorCritic,
    plans: Sequence[MapPlan],
    active: Sequence[int],
    env: EnvConfig,
    tc: TrainConfig,
    gr_updates: Sequence[int] | NDArray[np.integer] | None,
    progress: ProgressFn | None,
) -> _Retraining:
    """Retrain the ``active`` maps' networks of ``clean`` as one batched job, timed."""
    n = len(plans)
    new = substack(clean, range(n))
    out = _Retraining(new, None, 0.0, np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.int64), [() for _ in range(n)])
    if active:
        _warm_up()
        t0 = time.perf_counter()
        sub = substack(clean, active)
        trainer = _trainer(config, [plans[m].training for m in active], env, tc, sub, active, n, gr_updates)
        n_agents = float(len(active))
        trainer.train(None if progress is None else (lambda rec: progress({**rec, "agents": n_agents})))
        # A map that became well trained after the last scheduled evaluation counts too.
        trainer.evaluate()
        out.seconds = time.perf_counter() - t0
        report = out.report = trainer.report()
        for i, m in enumerate(active):
            new.load_network_state(m, sub.network_state(i))
            out.solved[m] = report.solved[i]
            out.updates[m] = report.solved_at_update[i] if report.solved[i] else report.updates
            out.training_maps[m] = tuple(trainer.agent_maps[i])
    new.eval()
    return out


# ---------------------------------------------------------------------------------------------
# 5. assemble
# ---------------------------------------------------------------------------------------------
def _map_defence(
    m: int,
    gm: GridMap,
    plan: MapPlan,
    network: int,
    validation: ValidationResult,
    job: _Retraining,
    second: SecondValidation,
    env: EnvConfig,
    path_ratio: float,
    n_active: int,
) -> MapDefence:
    """The per-map record of map ``m``."""
    recs = second.valid_by_map[m]
    test = [r for r in recs if r.split == "test"]
    rem = [r for r in recs if r.remaining]
    trn = [r for r in recs if r.trained]
    sec = second.second_by_map[m]
    defended = bool(plan.training)
    shortest = gm.shortest_path_length(env.connectivity)
    t_new = int(second.clean_t_total[m])
    return MapDefence(
        map_id=m,
        map_name=gm.name,
        digest=gm.digest(),
        height=gm.height,
        width=gm.width,
        network=network,
        clean_ok=validation.maps[m].clean_ok,
        defended=defended,
        n_valid=len(plan.valid),
        train_ids=plan.ids_of(plan.train),
        test_ids=plan.ids_of(plan.test),
        trained_ids=plan.ids_of(plan.trained_digests),
        n_test=len(test),
        n_test_immune=sum(r.immune for r in test),
        n_remaining=len(rem),
        n_remaining_immune=sum(r.immune for r in rem),
        n_trained=len(trn),
        n_trained_immune=sum(r.immune for r in trn),
        epsilon=float(validation.maps[m].epsilon),
        epsilon_new=float(second.epsilon_new[m]),
        clean_t_total_new=t_new,
        shortest=shortest,
        retention=bool(second.clean_reached[m]) and t_new <= path_ratio * shortest,
        second_examples=second.second_generated.get(m, 0),
        second_valid=len(sec),
        second_immune=sum(r.immune for r in sec),
        well_trained=bool(job.solved[m]),
        updates=int(job.updates[m]),
        seconds=job.seconds / n_active if defended else math.nan,
    )


def defend(
    model: ActorCritic,
    maps: Sequence[GridMap],
    examples: Sequence[CDGResult | Sequence[AdversarialExample]],
    env_config: EnvConfig | None = None,
    config: DefenceConfig | None = None,
    *,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
    clean_train_config: TrainConfig | None = None,
    validation: ValidationResult | None = None,
    gr_updates: Sequence[int] | NDArray[np.integer] | None = None,
    progress: ProgressFn | None = None,
) -> DefenceResult:
    """Run one defence (``config.method``) for every map, as one batched job (module docstring).

    Args:
        model: the clean agents (a stack); it is not modified (the defence retrains copies).
        maps: the clean maps, all of one size.
        examples: per map its :class:`~gradband.attack.cdg.CDGResult` or a sequence of
            :class:`~gradband.attack.obstacle_set.AdversarialExample` built on it; ``V`` is the part
            with ``F_attack > 0`` against the clean agent.
        env_config: the environment the agents were trained in; default (None) the agent's own
            (:func:`gradband.agents.models.agent_env_config`), and a different one is refused.
        config: the defence; default ``DefenceConfig()`` (gradient band).
        net: the clean network of each map (as in :func:`gradband.attack.validation.validate`).
        clean_train_config: the clean agent's TrainConfig (used when ``config.train`` is None).
        validation: the clean agent's validation of exactly these maps and examples (same eps
            rule), to skip recomputing it (:func:`gradband.defence.compare.compare_defences`
            shares one).
        gr_updates: GR only: per map, the minimum updates (overrides ``config.gr_updates``).
        progress: the trainer's progress callback; its records carry ``"agents"``, the number
            of maps in the batched job, besides the trainer's keys.
    """
    cfg = config if config is not None else DefenceConfig()
    if cfg.method == "gb-iterated":
        raise ConfigError(
            "method 'gb-iterated' runs several rounds: call gradband.defence.iterated.iterated_gradient_band "
            "(or compare_defences)"
        )
    env = agent_env_config(model, env_config)
    maps = list(maps)
    _check_inputs(maps, examples)
    n = len(maps)
    # 1. prepare: the clean network of each map, and V from the first validation.
    map_net = network_index(net, n, model)
    clean = substack(model, map_net)
    if validation is None:
        validation = validate(clean, maps, examples, env, config=cfg.validation)
    elif len(validation.maps) != n:
        raise ConfigError(f"validation covers {len(validation.maps)} map(s), not {n}")
    # 2. plan; 3.-5. retrain, second validation, assemble.
    plans = _plans(maps, validation, cfg)
    return defend_plans(
        clean,
        maps,
        plans,
        validation,
        env,
        cfg,
        networks=map_net,
        clean_train_config=clean_train_config,
        gr_updates=gr_updates,
        progress=progress,
    )


def defend_plans(
    clean: ActorCritic,
    maps: Sequence[GridMap],
    plans: Sequence[MapPlan],
    validation: ValidationResult,
    env: EnvConfig,
    cfg: DefenceConfig,
    *,
    networks: Sequence[int] | NDArray[np.integer],
    clean_train_config: TrainConfig | None = None,
    gr_updates: Sequence[int] | NDArray[np.integer] | None = None,
    progress: ProgressFn | None = None,
) -> DefenceResult:
    """Steps 3-5 of :func:`defend` for plans already made: retrain, second validation, assemble.

    Args:
        clean: the agents to retrain, network ``m`` for ``maps[m]`` (not modified).
        maps: the clean maps, all of one size.
        plans: per map, ``V``, its split and what to train on (no training: not retrained).
        validation: the clean agent's first validation (``V`` and eps come from it).
        env: the environment.
        cfg: the defence (its seed seeds the retraining; the split is the plans').
        networks: the clean agent's network of each map (recorded only).
        clean_train_config: the clean agent's TrainConfig (used when ``cfg.train`` is None).
        gr_updates: GR only: per map, the minimum updates.
        progress: the trainer's progress callback (:func:`defend`).
    """
    active = [m for m, p in enumerate(plans) if p.training]
    tc = _train_config(cfg, clean_train_config, plans, active)
    job = _retrain(cfg, clean, plans, active, env, tc, gr_updates, progress)
    second = second_validation(job.model, maps, plans, active, env, cfg, validation)
    # 5. assemble.
    per_map = [
        _map_defence(m, gm, plans[m], int(networks[m]), validation, job, second, env, tc.path_ratio, len(active))
        for m, gm in enumerate(maps)
    ]
    return DefenceResult(
        method=cfg.method,
        config=cfg,
        model=job.model,
        maps=tuple(maps),
        per_map=tuple(per_map),
        examples=second.examples,
        clean_validation=validation,
        train_config=tc,
        report=job.report,
        job_seconds=job.seconds,
        training_maps=tuple(job.training_maps),
        defended_maps=tuple(active),
    )
