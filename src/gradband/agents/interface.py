"""The agent interface (ours): what attacks, certification, validation and defences ask of an agent.

The paper attacks one kind of agent, an A3C network trained on one map. gradband's attacks and
defences take any agent that meets this small protocol, as robustness benchmarks (RRLS,
Robust-Gymnasium) measure the user's own agent, and as small as Stable-Baselines3's
``predict(obs, deterministic=True)``:

:class:`Agent`
    ``env_config``: the :class:`~gradband.world.env.EnvConfig` whose observations the agent
    reads (observation preset, moves, T_max, ...); and ``predict(obs, deterministic=True)``: a
    batch of observations ``(B, obs_dim)`` as gradband's environments emit them
    (:mod:`gradband.world.env`) -> the actions ``(B,)`` as int64, greedy when ``deterministic``.
:class:`ValueAgent`
    an :class:`Agent` with a critic: ``predict_values(obs)`` -> ``(B,)`` float32 state values
    (for an actor-critic the critic; for a Q-network max over the actions of Q). CDG needs it
    (the paper's white-box value map); CDG-path, certification, the baselines and validation
    need only :class:`Agent`.

One network for all maps is the field's agent (one policy, many maps). gradband's own per-map
stacks (:class:`gradband.agents.models.ActorCritic`, one independent network per map) meet the
protocol too, one network at a time; what only they can do fast (the fused, batched rollouts over
many networks at once) stays behind :func:`gradband.agents.evaluate.rollout`, which picks that
path for them and the generic :meth:`Agent.predict` loop for every other agent.
:func:`n_networks` says how many networks an agent holds (1 for anything but a stack).

The adapters for other agents live in :mod:`gradband.agents.adapters` (a ``torch.nn.Module``, a
Python callable) and :mod:`gradband.agents.sb3` (Stable-Baselines3 PPO, A2C and DQN, read without
unpickling); :mod:`gradband.agents.planner` is an agent that needs no training (a memoryless
local-view planner); loading any of them from a command line's ``--agent`` is
:mod:`gradband.agents.loading`.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from gradband.errors import ConfigError
from gradband.world.env import EnvConfig

__all__ = ["Agent", "ValueAgent", "agent_config", "has_values", "n_networks", "require_values"]


@runtime_checkable
class Agent(Protocol):
    """Anything that acts on gradband's observations (module docstring)."""

    @property
    def env_config(self) -> EnvConfig | None:
        """The environment settings whose observations the agent reads (None: a bare gradband
        network whose settings are inferred, :func:`gradband.agents.models.agent_env_config`)."""
        ...

    def predict(self, obs: NDArray[Any], deterministic: bool = True) -> NDArray[np.int64]:
        """Actions ``(B,)`` for observations ``(B, obs_dim)``; greedy when ``deterministic``."""
        ...


@runtime_checkable
class ValueAgent(Agent, Protocol):
    """An :class:`Agent` with a critic (module docstring)."""

    def predict_values(self, obs: NDArray[Any]) -> NDArray[np.float32]:
        """State values ``(B,)`` for observations ``(B, obs_dim)``."""
        ...


def n_networks(agent: Agent) -> int:
    """How many independent networks ``agent`` holds: a gradband stack's ``n_models``, else 1."""
    n = getattr(agent, "n_models", 1)
    return int(n) if isinstance(n, (int, np.integer)) and n >= 1 else 1


def has_values(agent: Agent) -> bool:
    """Whether ``agent`` has a critic (:class:`ValueAgent`); an adapter may say it has none with
    ``has_critic = False`` although it has the method."""
    return callable(getattr(agent, "predict_values", None)) and bool(getattr(agent, "has_critic", True))


def require_values(agent: Agent, what: str) -> None:
    """Refuse, in one line, an agent without a critic for ``what`` (e.g. ``"CDG"``)."""
    if not has_values(agent):
        raise ConfigError(
            f"{what} needs the agent's value map (a critic, predict_values), and {type(agent).__name__} has none; "
            "use --method cdg-path or 'gradband certify', which need only actions"
        )


def agent_config(agent: Agent, env_config: EnvConfig | None = None) -> EnvConfig:
    """The environment settings to run ``agent`` in: its own, and a given ``env_config`` must
    equal them (gradband's networks: :func:`gradband.agents.models.agent_env_config`, which
    also infers a bare network's)."""
    from gradband.agents.models import ActorCritic, agent_env_config, env_conflict

    if isinstance(agent, ActorCritic):
        return agent_env_config(agent, env_config)
    own = agent.env_config
    if own is None:
        if env_config is None:
            raise ConfigError(f"{type(agent).__name__} states no env_config: give the EnvConfig it observes")
        return env_config
    if env_config is not None:
        if not isinstance(env_config, EnvConfig):
            raise ConfigError(f"env_config must be an EnvConfig or None, got {type(env_config).__name__}")
        problem = env_conflict(own, env_config)
        if problem:
            raise ConfigError(problem)
    return own
