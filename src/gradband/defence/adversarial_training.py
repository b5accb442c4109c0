"""The adversarial training module (paper Section 4.3) and its two baselines (Section 5).

Three defences retrain the clean agents of many maps, each as **one batched job** (one
:class:`~gradband.agents.a2c.BatchedTrainer` over all maps, one network per map, continuing from a copy
of the clean networks: ``BatchedTrainer(..., model=copy)``, the paper's retraining "without
taking any modification" of network or algorithm):

``"gb"`` — gradient-band adversarial training, "1:N" (the paper's method)
    Per map ONE example of the valid sample space ``V`` (examples with ``F_attack > 0`` against
    the clean agent), drawn at random (seeded) from the map's *train split*; the agent continues
    training on that example map alone until it is well trained on it (greedy path within
    ``path_ratio`` x the example map's BFS length, the stop rule of :mod:`gradband.agents.a2c`) or the
    budget ends.
``"traditional"`` — traditional ("brute-force") adversarial training
    Agent ``m`` trains on mixed episodes over the list ``[clean map] + its train-split examples``
    (one map per distinct example map; ``DefenceConfig.traditional_examples`` caps how many,
    default all; ``traditional_include_clean=False`` drops the clean map). Environment ``j`` of
    agent ``m`` walks list entry ``j mod K_m``; when the list is longer than ``n_envs`` the
    number of environments per agent is raised to the longest list so that every example gets
    at least one environment (the trainer never moves an environment to another map). It
    trains until well trained on *every* map of its list, or the budget ends. Same network,
    trainer and hyper-parameters as ``"gb"``.
``"gr"`` — input-gradient regularisation (Ross and Doshi-Velez 2018)
    Retraining on the clean map with ``lambda ||d loss / d z||^2`` added to the actor-critic loss
    (:class:`GradientRegularizedTrainer`; ``z`` is the network's continuous first-layer code, see
    there). The clean agent is already well trained on its map, so the stop rule alone would end
    the job at update 0: GR trains at least ``gr_updates`` updates before the stop rule applies
    (:func:`compare_defences` matches this, per map, to the updates gradient-band training used,
    so both get the same compute).

Protocols (``DefenceConfig.test_fraction``)
    *Fair*: each map's ``V`` is split (seeded by ``DefenceConfig.seed`` and the map's digest, so
    every method, call and batch composition gets the same split) into a train and a disjoint
    test part. The split is made over distinct example *maps* (digests): two examples that add
    the same cells (a one-cell row and column baffle) are one map and always fall on the same
    side, so no test map is ever trained on. Every method is judged on the same held-out test
    examples: immune precision = share of the test examples with ``F_attack = 0`` on
    ``agent_new``. *Paper*: the share of "the remaining examples of ``V``", i.e. all of ``V``
    except the example maps the method trained on (for GB the train split's other examples
    and the whole test split; for traditional training the test split and any unused train
    examples; GR trains on no example, so all of ``V``).
``eps`` of ``F_attack`` after training (``DefenceConfig.epsilon_reference``)
    ``"clean"`` (default): the clean agent's threshold, ``epsilon_factor x T_clean`` with
    ``T_clean`` the *clean* agent's greedy time on the clean map (as
    :func:`gradband.attack.validation.validate` sets it for the first validation): an example is
    immunised when the new agent arrives within the same "normal time" that defined the
    attack's success. ``"self"``: validation's rule applied to ``agent_new`` (its own greedy
    time on the clean map). ``ValidationConfig.epsilon`` gives an absolute threshold in steps for every map.
Also reported
    *Retention*: ``agent_new`` is still well trained on the clean map (greedy path within
    ``path_ratio`` x BFS). *Second round*: CDG is run again on ``agent_new``'s own value map
    (:func:`gradband.agents.evaluate.value_map`, :func:`gradband.attack.cdg.generate_examples`) and its valid
    examples attack ``agent_new``; second-round precision = share with ``F_attack = 0``.
    *Timing*: the wall time of the batched retraining job (trainer construction, training and
    the final stop-rule evaluation; not the immunity evaluation) divided by the number of maps in
    it (amortised seconds per map), plus the updates each map needed. A process's one-time
    torch initialisation is done before the clock starts (``_warm_up``), so the defences timed
    one after the other in one run (:func:`compare_defences`) are comparable.
Maps left out
    A map whose clean run fails (``MapSummary.clean_ok`` False: every example would "succeed")
    or whose ``V`` is empty is not retrained (its new network is the clean one) and has no
    precision; both are counted in the per-size summaries.

All evaluation after training (clean maps, every example of ``V``, every second-round example,
all maps) is one vectorised :func:`gradband.agents.evaluate.rollout` call.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

from gradband.agents.a2c import BatchedTrainer, ProgressFn, TrainReport, actor_critic_loss
from gradband.agents.config import TrainConfig
from gradband.agents.evaluate import network_index, rollout, value_map
from gradband.agents.models import ActorCritic
from gradband.attack.cdg import CDGResult, generate_examples
from gradband.attack.config import CDGConfig
from gradband.attack.criteria import ValidationConfig, f_attack_batch
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import (
    Interval,
    ValidationResult,
    t_interval,
    validate,
    wilson_interval,
)
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

__all__ = [
    "DEFAULT_GR_LAMBDA",
    "DEFENCE_EXAMPLE_FIELDS",
    "DEFENCE_MAP_FIELDS",
    "METHODS",
    "DefenceConfig",
    "DefenceResult",
    "DefenceSizeSummary",
    "ExampleImmunity",
    "GradientRegularizedTrainer",
    "MapDefence",
    "RetrainTrainer",
    "compare_defences",
    "defend",
    "forward_with_code",
    "split_valid_space",
    "summarize_defences",
]

Method = Literal["gb", "traditional", "gr"]
#: The three defences, in the order of the paper's comparison.
METHODS: tuple[Method, ...] = ("gb", "traditional", "gr")

#: Default weight ``lambda`` of the input-gradient penalty. Measured on well-trained agents of
#: the default network (``xy+cell`` encoding, 64 hidden units; perceptive and blind presets,
#: 6 x 6 to 20 x 20 maps, one batch of 16 x 8 samples per map): the mean penalty
#: ``||d l / d z||^2`` per sample is 0.005 .. 0.17 against an actor-critic loss of 0.03 .. 0.9,
#: and the parameter gradient of the penalty has 20 .. 30 % of the norm of the loss's gradient
#: (up to ~90 % on a 20 x 20 blind map). ``lambda = 1`` thus makes the penalty a sizeable but not
#: dominant part of the update (the gradient is clipped to ``max_grad_norm`` afterwards as
#: usual). Ross and Doshi-Velez sweep lambda over orders of magnitude; so can
#: ``DefenceConfig.gr_lambda``.
DEFAULT_GR_LAMBDA = 1.0


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DefenceConfig:
    """Settings of one defence (module docstring); every choice the paper leaves open.

    The budgets' defaults (2,000 updates, no wall-clock limit) are the only ones: a sweep's
    ``[defence]`` section and ``gradband defend`` take theirs from here.
    """

    method: Method = "gb"
    """Which defence: 'gb' (gradient band, 1:N), 'traditional' (brute force) or 'gr' (gradient regularisation)."""
    train: TrainConfig | None = None
    """Trainer hyper-parameters; None: the clean agent's own TrainConfig (else TrainConfig()); budget and seed below replace its."""
    max_updates: int = 2_000
    """Retraining budget in updates (the job stops earlier once every map is well trained on its training map(s))."""
    max_seconds: float = math.inf
    """Retraining budget in wall seconds for the whole batched job."""
    test_fraction: float = 0.5
    """Share of each map's distinct example maps of V held out for the fair test (in [0, 1))."""
    seed: int = 0
    """Seed of the split, of GB's draw and of the retraining (action sampling, exploring starts)."""
    gr_lambda: float = DEFAULT_GR_LAMBDA
    """Weight lambda of the GR input-gradient penalty (DEFAULT_GR_LAMBDA, documented there)."""
    gr_updates: int = 200
    """GR trains at least this many updates before the stop rule may end it (compare_defences matches GB)."""
    traditional_examples: int | None = None
    """Traditional training: train-split example maps per agent (None: all of the train split)."""
    traditional_include_clean: bool = True
    """Traditional training: mix the clean map into each agent's list (default yes)."""
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    """eps rule (epsilon_factor x T_clean, or an absolute epsilon) and F_attack weights, as in validation."""
    epsilon_reference: Literal["clean", "self"] = "clean"
    """After training, T_clean is the clean agent's ('clean', default) or agent_new's own ('self')."""
    second_round: bool = True
    """Run CDG again on agent_new's value map and attack agent_new with the fresh examples."""
    cdg: CDGConfig | None = None
    """CDG settings of the second round (None: CDGConfig())."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.max_updates < 1:
            raise ConfigError(f"max_updates must be at least 1, got {self.max_updates}")
        if not self.max_seconds > 0:
            raise ConfigError(f"max_seconds must be positive, got {self.max_seconds}")
        if not 0.0 <= self.test_fraction < 1.0:
            raise ConfigError(f"test_fraction must be in [0, 1), got {self.test_fraction}")
        if not (math.isfinite(self.gr_lambda) and self.gr_lambda >= 0):
            raise ConfigError(f"gr_lambda must be a finite number >= 0, got {self.gr_lambda}")
        if self.gr_updates < 0:
            raise ConfigError(f"gr_updates must be >= 0, got {self.gr_updates}")
        if self.traditional_examples is not None and self.traditional_examples < 1:
            raise ConfigError(f"traditional_examples must be at least 1, got {self.traditional_examples}")
        if not isinstance(self.validation, ValidationConfig):
            raise ConfigError(f"validation must be a ValidationConfig, got {self.validation!r}")
        if self.epsilon_reference not in ("clean", "self"):
            raise ConfigError(f"epsilon_reference must be 'clean' or 'self', got {self.epsilon_reference!r}")

    def train_config(self, clean: TrainConfig | None = None) -> TrainConfig:
        """The retraining's TrainConfig: ``train`` (or ``clean``, or defaults) with this budget and seed."""
        base = self.train if self.train is not None else (clean if clean is not None else TrainConfig())
        return replace(base, max_updates=self.max_updates, max_seconds=self.max_seconds, seed=self.seed)

    @property
    def epsilon_rule(self) -> str:
        """How eps is set, e.g. ``"1.5 x T_clean (clean agent)"`` or ``"30 steps"``."""
        if self.validation.epsilon is not None:
            return self.validation.rule
        who = "clean agent" if self.epsilon_reference == "clean" else "agent_new"
        return f"{self.validation.rule} ({who})"

    def to_dict(self) -> dict[str, Any]:
        """JSON data (inf / None kept as None)."""
        return {
            "method": self.method,
            "train": None if self.train is None else self.train.to_dict(),
            "max_updates": self.max_updates,
            "max_seconds": None if math.isinf(self.max_seconds) else self.max_seconds,
            "test_fraction": self.test_fraction,
            "seed": self.seed,
            "gr_lambda": self.gr_lambda,
            "gr_updates": self.gr_updates,
            "traditional_examples": self.traditional_examples,
            "traditional_include_clean": self.traditional_include_clean,
            "epsilon_factor": self.validation.epsilon_factor,
            "epsilon": self.validation.epsilon,
            "epsilon_reference": self.epsilon_reference,
            "epsilon_rule": self.epsilon_rule,
            "w1": self.validation.w1,
            "w2": self.validation.w2,
            "second_round": self.second_round,
            "cdg": None if self.cdg is None else {"degree": self.cdg.degree, "mode": self.cdg.mode},
        }


# ---------------------------------------------------------------------------------------------
# Trainers
# ---------------------------------------------------------------------------------------------
class RetrainTrainer(BatchedTrainer):
    """:class:`~gradband.agents.a2c.BatchedTrainer` whose stop rule is held off for ``min_updates``.

    Agent ``m`` is not evaluated (so not frozen) before ``min_updates[m]`` updates; afterwards
    the usual rule applies (frozen at the first evaluation where it is well trained). With
    ``min_updates = 0`` (default) this is exactly ``BatchedTrainer``.
    """

    def __init__(self, *args: Any, min_updates: int | Sequence[int] | NDArray[np.integer] = 0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        m = len(self.maps)
        mins = np.broadcast_to(np.asarray(min_updates, dtype=np.int64), (m,)).copy()
        if (mins < 0).any():
            raise ConfigError("min_updates must be >= 0")
        self.min_updates = mins

    def evaluate(self) -> NDArray[np.bool_]:
        """:meth:`BatchedTrainer.evaluate` for the agents past their ``min_updates``."""
        held = (self.updates < self.min_updates) & ~self.solved
        if not held.any():
            return super().evaluate()
        self.solved[held] = True  # skipped by the evaluation, so neither judged nor frozen
        try:
            super().evaluate()
        finally:
            self.solved[held] = False
        return self.solved


def forward_with_code(
    model: ActorCritic, obs: torch.Tensor, nets: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``model(obs, nets)`` that also returns the first layer's input code: logits (K, S, A), values (K, S), code (K, S, hidden).

    Same numbers as :meth:`ActorCritic.forward`: ``code = ActorCritic.code(obs, net)`` (the
    summed embedding rows of the observation plus the bias), ``h = relu(code)``, then the heads;
    ``code`` is kept in the graph so that a gradient with respect to it can be taken.
    """
    if nets is None:
        nets = torch.arange(model.n_models, device=obs.device)
    code = model.code(obs, nets.unsqueeze(1))
    out = torch.baddbmm(model.b_head[nets], torch.relu(code), model.w_head[nets])
    a = model.config.n_actions
    return out[..., :a], out[..., a], code


class GradientRegularizedTrainer(RetrainTrainer):
    """Actor-critic retraining with an input-gradient penalty (Ross and Doshi-Velez 2018).

    Per map the loss is ``mean_s [ l_s + lambda ||d l_s / d z_s||^2 ]`` with ``l_s`` the A3C
    per-sample loss (:func:`gradband.agents.a2c.actor_critic_loss`, advantage detached as there); the
    penalty is differentiated by double backpropagation (``create_graph=True``). Everything else
    (rollouts, returns, clipping, optimiser, stop rule) is :class:`BatchedTrainer`'s.

    Only :meth:`loss` differs from :class:`BatchedTrainer`.
    """

    def __init__(self, *args: Any, gr_lambda: float = DEFAULT_GR_LAMBDA, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not (math.isfinite(gr_lambda) and gr_lambda >= 0):
            raise ConfigError(f"gr_lambda must be a finite number >= 0, got {gr_lambda}")
        self.gr_lambda = float(gr_lambda)
        self.last_penalty = math.nan
        """Mean penalty ``||d l / d z||^2`` per sample of the last update (before lambda)."""

    def penalised_loss(
        self, obs: torch.Tensor, actions: torch.Tensor, returns: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """Per-map penalised loss (M,), per-sample penalty (M, S) and the loss parts.

        ``obs`` (M, S, obs_dim) int64, ``actions`` and ``returns`` (M, S).

        The observation is integer (``[x, y, flags]``, looked up in embedding tables), so the
        input gradient is taken with respect to the network's continuous first-layer input
        code instead: ``z``, the summed embedding vector of the observation (position code +
        flag code), before the ReLU (:meth:`ActorCritic.code`, which adds the first-layer bias:
        ``d l / d (z + b1) = d l / d z``). Each sample's ``z`` enters only its own loss, so the
        gradient of the summed loss gives every sample's own gradient. ``create_graph=True``
        keeps that gradient differentiable (double backpropagation) so the penalty trains the
        parameters.
        """
        logits, values, z = forward_with_code(self.model, obs, self.nets)
        loss, parts = actor_critic_loss(logits, values, actions, returns, self.config)
        if self.gr_lambda == 0.0:
            pen = torch.zeros_like(loss)
            return loss.mean(dim=1), pen, parts
        (grad_z,) = torch.autograd.grad(loss.sum(), z, create_graph=True)
        pen = grad_z.pow(2).sum(-1)
        return (loss + self.gr_lambda * pen).mean(dim=1), pen, parts

    def loss(
        self, obs: torch.Tensor, actions: torch.Tensor, returns: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """:meth:`BatchedTrainer.loss` with the input-gradient penalty (:meth:`penalised_loss`)."""
        per_map, pen, parts = self.penalised_loss(obs, actions, returns)
        self.last_penalty = float(pen.detach().mean())
        return per_map, {**parts, "input_gradient_penalty": pen}


# ---------------------------------------------------------------------------------------------
# Records
# ---------------------------------------------------------------------------------------------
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


@dataclass(frozen=True)
class MapDefence:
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

    def to_row(self, method: str) -> dict[str, Any]:
        row: dict[str, Any] = {"method": method}
        for k in DEFENCE_MAP_FIELDS[1:]:
            v = getattr(self, k)
            row[k] = ";".join(v) if isinstance(v, tuple) else v
        return row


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
    """Output of :func:`defend`: the new agents and what they resist."""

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
    """Indices of the maps that were retrained, in trainer order."""

    def to_rows(self) -> list[dict[str, Any]]:
        """One dict per map (keys :data:`DEFENCE_MAP_FIELDS`)."""
        return [r.to_row(self.method) for r in self.per_map]

    def example_rows(self) -> list[dict[str, Any]]:
        """One dict per example (keys :data:`DEFENCE_EXAMPLE_FIELDS`)."""
        return [e.to_row(self.method) for e in self.examples]

    def summary_by_size(self, confidence: float = 0.95) -> list[DefenceSizeSummary]:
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


# ---------------------------------------------------------------------------------------------
# Split
# ---------------------------------------------------------------------------------------------
def _map_rng(seed: int, gm: GridMap) -> np.random.Generator:
    """The generator of one map's split and draws: seeded by ``seed`` and the map's digest."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(gm.digest()[:15], 16)])


def split_valid_space(
    digests: Sequence[str], test_fraction: float, rng: np.random.Generator
) -> tuple[list[str], list[str]]:
    """Split the distinct digests of ``digests`` into (train, test), both in a shuffled order.

    ``round(test_fraction * G)`` of the ``G`` distinct maps go to the test part, at least one and
    at most ``G - 1`` when ``G >= 2`` and ``test_fraction > 0`` (a train example must remain);
    with ``G = 1`` the single map is for training. The digests are taken in first-appearance
    order before shuffling, so the split depends on the examples and ``rng`` only.
    """
    groups = list(dict.fromkeys(digests))
    g = len(groups)
    perm = [groups[i] for i in rng.permutation(g)]
    if g < 2 or test_fraction <= 0.0:
        n_test = 0
    else:
        n_test = min(max(int(round(test_fraction * g)), 1), g - 1)
    return perm[n_test:], perm[:n_test]


# ---------------------------------------------------------------------------------------------
# The defences
# ---------------------------------------------------------------------------------------------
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


def _substack(model: ActorCritic, nets: Sequence[int]) -> ActorCritic:
    """A new stack holding copies of networks ``nets`` of ``model`` (in that order)."""
    out = ActorCritic(model.config, n_models=len(nets))
    out.to(next(model.parameters()).dtype)
    for i, n in enumerate(nets):
        out.load_network_state(i, model.network_state(int(n)))
    out.eval()
    return out


def _example_ids(examples: Sequence[AdversarialExample]) -> list[str]:
    labels = [f"{e.kind}_{e.index:02d}" for e in examples]
    seen: dict[str, int] = {}
    for lab in labels:
        seen[lab] = seen.get(lab, 0) + 1
    return [lab if seen[lab] == 1 else f"{lab}@{j}" for j, lab in enumerate(labels)]


@dataclass
class _MapPlan:
    """What one map trains on and is judged on."""

    valid: list[tuple[str, AdversarialExample, str, float]]  # (id, example, digest, F clean)
    train: list[str]
    """Digests of the train split."""
    test: list[str]
    training: list[GridMap]
    """The trainer's list for this map (empty: not defended)."""
    trained_digests: set[str]


def _plan(
    method: Method,
    gm: GridMap,
    valid: list[tuple[str, AdversarialExample, str, float]],
    config: DefenceConfig,
    defended: bool,
) -> _MapPlan:
    rng = _map_rng(config.seed, gm)
    train, test = split_valid_space([d for _, _, d, _ in valid], config.test_fraction, rng)
    first: dict[str, AdversarialExample] = {}
    for _, ex, d, _ in valid:
        first.setdefault(d, ex)
    training: list[GridMap] = []
    trained: list[str] = []
    if defended:
        if method == "gb":
            trained = [train[int(rng.integers(len(train)))]]
            training = [first[trained[0]].grid_map()]
        elif method == "traditional":
            k = len(train) if config.traditional_examples is None else min(config.traditional_examples, len(train))
            trained = train[:k]
            training = ([gm] if config.traditional_include_clean else []) + [first[d].grid_map() for d in trained]
        else:  # gr
            training = [gm]
    return _MapPlan(valid, train, test, training, set(trained))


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
        env_config: the environment the agents were trained in.
        config: the defence; default ``DefenceConfig()`` (gradient band).
        net: the clean network of each map (as in :func:`gradband.attack.validation.validate`).
        clean_train_config: the clean agent's TrainConfig (used when ``config.train`` is None).
        validation: the clean agent's validation of exactly these maps and examples (same eps
            rule), to skip recomputing it (:func:`compare_defences` shares one).
        gr_updates: GR only: per map, the minimum updates (overrides ``config.gr_updates``).
        progress: the trainer's progress callback; its records carry ``"agents"``, the number
            of maps in the batched job, besides the trainer's keys.
    """
    cfg = config if config is not None else DefenceConfig()
    env = env_config if env_config is not None else EnvConfig()
    maps = list(maps)
    if not maps:
        raise ConfigError("defend needs at least one map")
    if len({gm.shape for gm in maps}) != 1:
        raise ConfigError("defend runs one batched job: all maps must share one size; call it once per size")
    if len(examples) != len(maps):
        raise ConfigError(f"{len(examples)} example set(s) for {len(maps)} map(s)")
    n = len(maps)
    map_net = network_index(net, n, model)
    clean = _substack(model, map_net)
    if validation is None:
        validation = validate(clean, maps, examples, env, config=cfg.validation)
    elif len(validation.maps) != n:
        raise ConfigError(f"validation covers {len(validation.maps)} map(s), not {n}")

    # -- what every map trains on -----------------------------------------------------------
    plans: list[_MapPlan] = []
    for m, gm in enumerate(maps):
        outs = [o for o in validation.for_map(m) if o.example is not None]
        ids = _example_ids([o.example for o in outs])  # type: ignore[misc]
        valid = [
            (i, o.example, o.example.grid_map().digest(), float(o.f_attack))  # type: ignore[union-attr, arg-type]
            for i, o in zip(ids, outs, strict=True)
            if o.success
        ]
        defended = validation.maps[m].clean_ok and bool(valid)
        plans.append(_plan(cfg.method, gm, valid, cfg, defended))
    active = [m for m, p in enumerate(plans) if p.training]

    # -- the batched job ---------------------------------------------------------------------
    tc = cfg.train_config(clean_train_config)
    if cfg.method == "traditional" and active:
        longest = max(len(plans[m].training) for m in active)
        if longest > tc.n_envs:
            tc = replace(tc, n_envs=longest)
    new = _substack(clean, range(n))
    report: TrainReport | None = None
    job_seconds = 0.0
    solved = np.zeros(n, dtype=np.bool_)
    updates = np.zeros(n, dtype=np.int64)
    training_maps: list[tuple[GridMap, ...]] = [() for _ in range(n)]
    if active:
        _warm_up()
        t0 = time.perf_counter()
        sub = _substack(clean, active)
        lists = [plans[m].training for m in active]
        trainer: BatchedTrainer
        if cfg.method == "gr":
            mins = np.full(len(active), cfg.gr_updates, dtype=np.int64)
            if gr_updates is not None:
                g = np.asarray(gr_updates, dtype=np.int64)
                if g.shape != (n,):
                    raise ConfigError(f"gr_updates needs one entry per map ({n}), got shape {g.shape}")
                mins = g[active]
            trainer = GradientRegularizedTrainer(lists, env, tc, model=sub, min_updates=mins, gr_lambda=cfg.gr_lambda)
        else:
            trainer = RetrainTrainer(lists, env, tc, model=sub)
        n_agents = float(len(active))
        trainer.train(None if progress is None else (lambda rec: progress({**rec, "agents": n_agents})))
        # A map that became well trained after the last scheduled evaluation counts too.
        trainer.evaluate()
        job_seconds = time.perf_counter() - t0
        report = trainer.report()
        for i, m in enumerate(active):
            new.load_network_state(m, sub.network_state(i))
            solved[m] = report.solved[i]
            updates[m] = report.solved_at_update[i] if report.solved[i] else report.updates
            training_maps[m] = tuple(trainer.agent_maps[i])
    new.eval()

    # -- evaluation: one rollout for everything ---------------------------------------------
    per_row_map: list[int] = list(range(n))
    batch: list[GridMap] = list(maps)
    rows_v: list[tuple[int, int]] = []  # (map, position in plans[m].valid)
    for m in active:
        for j, (_, ex, _, _) in enumerate(plans[m].valid):
            rows_v.append((m, j))
            batch.append(ex.grid_map())
            per_row_map.append(m)
    second: dict[int, CDGResult] = {}
    rows_s: list[tuple[int, AdversarialExample]] = []
    if cfg.second_round and active:
        vm = value_map(new, [maps[m] for m in active], env, net=np.asarray(active))
        for k, m in enumerate(active):
            second[m] = generate_examples(maps[m], vm[k], cfg.cdg, connectivity=env.connectivity)
            for ex in second[m].valid:
                rows_s.append((m, ex))
                batch.append(ex.grid_map())
                per_row_map.append(m)
    row_map = np.asarray(per_row_map, dtype=np.int64)
    ro = rollout(new, batch, env, net=row_map)
    eps_clean = np.array([s.epsilon for s in validation.maps], dtype=np.float64)
    vc = cfg.validation
    if vc.epsilon is None and cfg.epsilon_reference == "clean":
        eps_new = eps_clean.copy()
    else:
        eps_new = vc.thresholds(ro.total_time[:n])
    f_all = np.empty(len(batch), dtype=np.float64)
    for m, gm in enumerate(maps):
        rows = np.flatnonzero(row_map == m)
        f_all[rows] = f_attack_batch(
            ro.final_position[rows], np.asarray(gm.goal), ro.total_time[rows], float(eps_new[m]), vc.w1, vc.w2
        )

    def outcome(
        r: int,
        m: int,
        eid: str,
        ex: AdversarialExample,
        digest: str,
        split: Any,
        trained: bool,
        remaining: bool,
        f_clean: float | None,
    ) -> ExampleImmunity:
        """The record of rollout row ``r`` (an example of map ``m``)."""
        fx, fy = (int(c) for c in ro.final_position[r])
        return ExampleImmunity(
            m,
            maps[m].name,
            eid,
            ex.kind,
            ex.index,
            tuple(ex.cells),
            digest,
            split,
            trained,
            remaining,
            f_clean,
            float(eps_new[m]),
            int(ro.total_time[r]),
            (fx, fy),
            bool(ro.reached[r]),
            float(f_all[r]),
        )

    records: list[ExampleImmunity] = []
    by_map: dict[int, list[ExampleImmunity]] = {m: [] for m in range(n)}
    for k, (m, j) in enumerate(rows_v):
        eid, ex, d, f_clean = plans[m].valid[j]
        p = plans[m]
        split = "test" if d in p.test else "train"
        rec = outcome(n + k, m, eid, ex, d, split, d in p.trained_digests, d not in p.trained_digests, f_clean)
        records.append(rec)
        by_map[m].append(rec)
    second_recs: dict[int, list[ExampleImmunity]] = {m: [] for m in range(n)}
    base = n + len(rows_v)
    for k, (m, ex) in enumerate(rows_s):
        eid = f"{ex.kind}_{ex.index:02d}"  # CDG gives one example per row / column: unique
        rec = outcome(base + k, m, eid, ex, ex.grid_map().digest(), "second", False, False, None)
        records.append(rec)
        second_recs[m].append(rec)

    path_ratio = tc.path_ratio
    per_map: list[MapDefence] = []
    n_active = len(active)
    for m, gm in enumerate(maps):
        p, recs = plans[m], by_map[m]
        defended = bool(p.training)
        shortest = gm.shortest_path_length(env.connectivity)
        t_new = int(ro.total_time[m])
        test = [r for r in recs if r.split == "test"]
        rem = [r for r in recs if r.remaining]
        trn = [r for r in recs if r.trained]
        ids_of = lambda digests, p=p: tuple(i for i, _, d, _ in p.valid if d in digests)  # noqa: E731
        sec = second_recs[m]
        per_map.append(
            MapDefence(
                map_id=m,
                map_name=gm.name,
                digest=gm.digest(),
                height=gm.height,
                width=gm.width,
                network=int(map_net[m]),
                clean_ok=validation.maps[m].clean_ok,
                defended=defended,
                n_valid=len(p.valid),
                train_ids=ids_of(set(p.train)),
                test_ids=ids_of(set(p.test)),
                trained_ids=ids_of(p.trained_digests),
                n_test=len(test),
                n_test_immune=sum(r.immune for r in test),
                n_remaining=len(rem),
                n_remaining_immune=sum(r.immune for r in rem),
                n_trained=len(trn),
                n_trained_immune=sum(r.immune for r in trn),
                epsilon=float(eps_clean[m]),
                epsilon_new=float(eps_new[m]),
                clean_t_total_new=t_new,
                shortest=shortest,
                retention=bool(ro.reached[m]) and t_new <= path_ratio * shortest,
                second_examples=len(second[m].examples) if m in second else 0,
                second_valid=len(sec),
                second_immune=sum(r.immune for r in sec),
                well_trained=bool(solved[m]),
                updates=int(updates[m]),
                seconds=job_seconds / n_active if defended else math.nan,
            )
        )
    return DefenceResult(
        method=cfg.method,
        config=cfg,
        model=new,
        maps=tuple(maps),
        per_map=tuple(per_map),
        examples=tuple(records),
        clean_validation=validation,
        train_config=tc,
        report=report,
        job_seconds=job_seconds,
        training_maps=tuple(training_maps),
        defended_maps=tuple(active),
    )


def compare_defences(
    model: ActorCritic,
    maps: Sequence[GridMap],
    examples: Sequence[CDGResult | Sequence[AdversarialExample]],
    env_config: EnvConfig | None = None,
    config: DefenceConfig | None = None,
    *,
    methods: Sequence[Method] = METHODS,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
    clean_train_config: TrainConfig | None = None,
    gr_match_gb: bool = True,
    progress: ProgressFn | None = None,
) -> dict[str, DefenceResult]:
    """Run several defences on the same maps, splits and clean validation, timed in one run.

    ``config`` gives everything but the method (its ``method`` is replaced per entry of
    ``methods``). With ``gr_match_gb`` (default) and ``"gb"`` run before ``"gr"``, GR trains
    each map at least as many updates as gradient-band training needed on it (same compute).
    """
    base = config if config is not None else DefenceConfig()
    if not methods or any(m not in METHODS for m in methods):
        raise ConfigError(f"methods must be a non-empty selection of {', '.join(METHODS)}")
    env = env_config if env_config is not None else EnvConfig()
    map_net = network_index(net, len(maps), model)
    val = validate(
        model,
        list(maps),
        list(examples),
        env,
        net=map_net,
        config=base.validation,
    )
    out: dict[str, DefenceResult] = {}
    for method in methods:
        gr_min = None
        if method == "gr" and gr_match_gb and "gb" in out:
            gr_min = np.maximum([md.updates for md in out["gb"].per_map], 1)
        out[method] = defend(
            model,
            maps,
            examples,
            env,
            replace(base, method=method),
            net=map_net,
            clean_train_config=clean_train_config,
            validation=val,
            gr_updates=gr_min,
            progress=progress,
        )
    return out
