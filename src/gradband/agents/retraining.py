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

:func:`distil` ``(agent, observations, actions) -> (agent, agreement)`` (ours) fits a copy of the
agent's greedy policy to a table of moves by supervised learning (cross-entropy of its logits):
gradband's per-map networks, generalists and SB3 policies; certified training
(:mod:`gradband.defence.certified`) distils an immune policy the oracle found.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gradband.agents.config import MAX_SEED, MAX_UPDATES
from gradband.agents.interface import Agent
from gradband.errors import ConfigError
from gradband.world.maps import GridMap

__all__ = ["RetrainBudget", "Retrained", "distil", "retrain", "retrain_refusal"]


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


# ---------------------------------------------------------------------------------------------
# Distillation: fitting the agent's greedy policy to a table (ours)
# ---------------------------------------------------------------------------------------------
def _fit(params: list[Any], logits_of: Callable[[], Any], target: Any, steps: int) -> float:
    """Full-batch Adam on the cross-entropy of ``logits_of()`` to ``target`` until every argmax
    agrees or ``steps`` end; returns the share that agrees."""
    import torch

    opt = torch.optim.Adam(params, lr=1e-2)
    agree = 0.0
    for _ in range(steps):
        logits = logits_of()
        agree = float((logits.argmax(-1) == target).float().mean())
        if agree == 1.0:
            break
        loss = torch.nn.functional.cross_entropy(logits, target)
        opt.zero_grad()
        loss.backward()
        opt.step()
    else:
        with torch.no_grad():
            agree = float((logits_of().argmax(-1) == target).float().mean())
    return agree


def distil(
    agent: Agent, observations: NDArray[Any], actions: NDArray[np.int64], *, net: int = 0, steps: int = 3000
) -> tuple[Agent, float]:
    """A copy of ``agent`` whose greedy policy picks ``actions[i]`` at ``observations[i]`` (ours;
    :mod:`gradband.defence.certified` fits an immune policy of the oracle into the agent).

    Supervised: the cross-entropy of the policy's logits (a DQN's Q values) to the table's moves,
    full-batch Adam (lr 0.01) on all parameters of a copy until every argmax agrees or ``steps``
    end. For a per-map stack, network ``net`` is fitted and returned as a one-network stack.

    Returns:
        The copy and the share of the observations where its argmax is the table's move.

    Raises:
        ConfigError: an agent whose network gradband cannot reach (a callable, the planner).
    """
    import torch

    from gradband.agents.generalist import GeneralistAgent
    from gradband.agents.models import ActorCritic
    from gradband.agents.sb3 import SB3Agent

    target = torch.as_tensor(np.asarray(actions, dtype=np.int64))
    with torch.enable_grad():
        if isinstance(agent, ActorCritic):
            one = ActorCritic(agent.config, n_models=1, env_config=agent.env_config)
            one.to(next(agent.parameters()).dtype)
            one.load_network_state(0, agent.network_state(int(net)))
            x = torch.as_tensor(np.asarray(observations), dtype=torch.int64)
            zero = torch.zeros(len(x), dtype=torch.int64)
            agree = _fit(list(one.parameters()), lambda: one.forward_indexed(x, zero)[0], target, steps)
            one.eval()
            return one, agree
        if isinstance(agent, GeneralistAgent):
            new = GeneralistAgent(copy.deepcopy(agent.net), agent.config, agent.env_config, agent.width, agent.height)
            x = new._input(observations)
            agree = _fit(list(new.net.parameters()), lambda: new.net(x)[0], target, steps)
            return new, agree
        if isinstance(agent, SB3Agent):
            policy = copy.deepcopy(agent.policy)
            policy.set_training_mode(True)
            x, _ = policy.obs_to_tensor(np.asarray(observations))
            if agent.algo == "dqn":
                logits_of = lambda: policy.q_net(x)  # noqa: E731
            else:
                logits_of = lambda: policy.get_distribution(x).distribution.logits  # noqa: E731
            agree = _fit(list(policy.parameters()), logits_of, target, steps)
            policy.set_training_mode(False)
            return SB3Agent(policy, agent.algo, agent.env_config, path=None, hyper=agent.hyper), agree
    raise ConfigError(
        f"gradband cannot distil into {type(agent).__name__}: it fits gradband's networks, generalists and SB3 policies"
    )
