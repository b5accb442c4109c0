"""Retraining any agent on given maps: the one call a defence makes of an agent it retrains (ours).

The paper's adversarial training module retrains the attacked agent on adversarial example maps
"without taking any modification" of network or algorithm (Section 4.3). For gradband's per-map
networks that is the batched A2C trainer (:mod:`gradband.defence.defend`, one batched job over
many maps). Every other agent is retrained by the algorithm that trained it, behind one function:

:func:`retrain` ``(agent, maps, budget) -> Retrained``
    a new agent (the given one is never changed) trained further on ``maps`` alone until its
    greedy policy reaches the destination of every one of them within ``budget.path_ratio`` x
    the BFS shortest path (the per-map trainer's "well trained"), or the budget ends;

- a gradband generalist (:class:`gradband.agents.generalist.GeneralistAgent`): gradband's PPO
  trainer, with the agent's own settings (:func:`gradband.agents.generalist.retrain_generalist`);
- a Stable-Baselines3 PPO, A2C or DQN agent (:class:`gradband.agents.sb3.SB3Agent`): SB3's own
  ``learn`` on a ``DummyVecEnv`` of :class:`gradband.world.env.GridPathEnv` over the maps, with
  the hyper-parameters read from the model's file where they are plain values there, else
  SB3's defaults (:func:`gradband.agents.sb3.retrain_sb3`);
- anything else (a bare ``torch.nn.Module``, a callable, the local planner): refused with one
  line saying why (:func:`retrain_refusal`): gradband does not know how it was trained.

:func:`retrain_refusal` answers before any work whether an agent can be retrained, so a defence
refuses at once rather than after its attacks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from gradband.agents.config import MAX_SEED, MAX_UPDATES
from gradband.agents.interface import Agent
from gradband.errors import ConfigError
from gradband.world.maps import GridMap

__all__ = ["RetrainBudget", "Retrained", "retrain", "retrain_refusal"]


@dataclass(frozen=True)
class RetrainBudget:
    """How long one retraining may run and when it stops."""

    max_updates: int = 300
    """Budget in updates (PPO / A2C: rollouts with their gradient steps; DQN: rollouts of train_freq steps)."""
    max_seconds: float = math.inf
    """Budget in wall seconds (inf allowed)."""
    seed: int = 0
    """Seed of the retraining (action sampling, minibatches)."""
    n_envs: int | None = None
    """Environments (spread evenly over the maps); None: 64 for a generalist, the model's own n_envs for SB3."""
    eval_every: int = 5
    """Updates between two checks of the stop rule."""
    path_ratio: float = 1.25
    """Stop rule: the greedy path reaches the destination within this many times the BFS shortest path on every map."""
    min_updates: int = 0
    """Updates before the stop rule may end the retraining (then the start itself is never returned)."""

    def __post_init__(self) -> None:
        limits = (
            ("max_updates", MAX_UPDATES),
            ("eval_every", MAX_UPDATES),
            ("seed", MAX_SEED),
            ("min_updates", MAX_UPDATES),
        )
        for name, hi in limits:
            value = getattr(self, name)
            lo = 0 if name in ("seed", "min_updates") else 1
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise ConfigError(f"{name} must be an integer in {lo}..{hi:,}, got {value!r}")
        if self.n_envs is not None and (
            isinstance(self.n_envs, bool) or not isinstance(self.n_envs, int) or not 1 <= self.n_envs <= 4096
        ):
            raise ConfigError(f"n_envs must be None or an integer in 1..4096, got {self.n_envs!r}")
        if self.min_updates > self.max_updates:
            raise ConfigError(f"min_updates ({self.min_updates}) must be at most max_updates ({self.max_updates})")
        ok = isinstance(self.max_seconds, (int, float)) and not isinstance(self.max_seconds, bool)
        if not ok or not self.max_seconds > 0:
            raise ConfigError(f"max_seconds must be a positive number (inf allowed), got {self.max_seconds!r}")
        ok = isinstance(self.path_ratio, (int, float)) and not isinstance(self.path_ratio, bool)
        if not ok or not math.isfinite(self.path_ratio) or self.path_ratio < 1:
            raise ConfigError(f"path_ratio must be a finite number >= 1, got {self.path_ratio!r}")


@dataclass(frozen=True)
class Retrained:
    """What one retraining gave."""

    agent: Agent
    """The retrained agent: the best network on the maps (the earlier on a tie)."""
    solved: bool
    """Whether it meets the stop rule on every map."""
    success: float
    """Share of the maps it solves (within path_ratio x BFS)."""
    updates: int
    """Updates done."""
    samples: int
    """Environment steps trained on."""
    seconds: float
    """Wall time of the retraining."""


def retrain_refusal(agent: Agent) -> str | None:
    """Why ``agent`` cannot be retrained by :func:`retrain` (None: it can)."""
    from gradband.agents.generalist import GeneralistAgent
    from gradband.agents.sb3 import SB3Agent

    if isinstance(agent, GeneralistAgent | SB3Agent):
        return None
    from gradband.agents.models import ActorCritic

    if isinstance(agent, ActorCritic):
        return (
            "gradband's per-map networks are retrained by the batched defence (gradband.defence.defend; "
            "gradband defend --agent CHECKPOINT)"
        )
    return (
        f"gradband cannot retrain {type(agent).__name__}: it retrains gradband generalists (its PPO trainer) "
        "and Stable-Baselines3 PPO / A2C / DQN agents (SB3's own learn); attack and certify work on any agent"
    )


def _check_maps(maps: Sequence[GridMap]) -> list[GridMap]:
    out = list(maps)
    if not out or not all(isinstance(gm, GridMap) for gm in out):
        raise ConfigError("retrain needs at least one GridMap to train on")
    if len({gm.shape for gm in out}) != 1:
        raise ConfigError("retrain: the maps must share one size")
    return out


def retrain(agent: Agent, maps: Sequence[GridMap], budget: RetrainBudget | None = None) -> Retrained:
    """``agent`` retrained on ``maps`` (module docstring); ``agent`` itself is unchanged.

    Raises:
        ConfigError: an agent gradband cannot retrain (:func:`retrain_refusal`), no maps, maps of
            several sizes.
    """
    budget = RetrainBudget() if budget is None else budget
    if not isinstance(budget, RetrainBudget):
        raise ConfigError(f"budget must be a RetrainBudget, got {type(budget).__name__}")
    refusal = retrain_refusal(agent)
    if refusal is not None:
        raise ConfigError(refusal)
    maps = _check_maps(maps)
    from gradband.agents.generalist import GeneralistAgent

    if isinstance(agent, GeneralistAgent):
        import dataclasses

        from gradband.agents.generalist import retrain_generalist

        start = agent
        if agent.config.path_ratio != budget.path_ratio:
            start = GeneralistAgent(
                agent.net,
                dataclasses.replace(agent.config, path_ratio=budget.path_ratio),
                agent.env_config,
                agent.width,
                agent.height,
            )
        new, report = retrain_generalist(
            start,
            maps,
            max_updates=budget.max_updates,
            max_seconds=budget.max_seconds,
            seed=budget.seed,
            n_envs=64 if budget.n_envs is None else budget.n_envs,
            eval_every=budget.eval_every,
            min_updates=budget.min_updates,
        )
        return Retrained(
            new, report.best_success >= 1.0, report.best_success, report.updates, report.samples, report.seconds
        )
    from gradband.agents.sb3 import retrain_sb3

    new_agent, success, updates, samples, seconds = retrain_sb3(agent, maps, budget)  # type: ignore[arg-type]
    return Retrained(new_agent, success >= 1.0, success, updates, samples, seconds)
