"""``--agent`` of the commands that take one agent (ours): a gradband checkpoint, or an agent
gradband did not train.

``--agent`` takes the three forms of :func:`gradband.agents.loading.load_agent`: a gradband
checkpoint directory; ``sb3:PATH.zip`` (a Stable-Baselines3 model, with ``--algo ppo|a2c|dqn``;
its parameters are read without unpickling anything, and ``--trusted`` lets SB3's own,
pickle-based loader read a file the user trusts); ``py:package.module:factory`` (the user's
own Python code, which it runs). A gradband checkpoint carries its ``EnvConfig``; for the other
two the command says what the agent observes with ``--observation`` (``--view-radius`` for the
local view) and ``--connectivity``, and a model whose observation space does not match is refused
before any work, naming both.

:func:`add_external_agent_options` adds those options to a parser; :func:`load_external_agent`
loads such an agent for maps of one size; :func:`is_external` tells the forms apart.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from gradband.cli.options import add_field_option
from gradband.world.env import EnvConfig

if TYPE_CHECKING:
    from gradband.agents.interface import Agent

__all__ = [
    "ENV_OPTIONS",
    "AgentOnMap",
    "add_external_agent_options",
    "external_env_config",
    "is_external",
    "load_external_agent",
    "load_retrainable_agent",
    "refuse_external_options",
]

#: The prefixes of the agents gradband did not train.
EXTERNAL_PREFIXES: tuple[str, ...] = ("sb3:", "py:")


@dataclass(frozen=True)
class AgentOnMap:
    """An agent ready to walk one map: the agent, the settings it observes, its network there."""

    model: Agent
    env_config: EnvConfig
    index: int = 0
    """The network that walks the map (a gradband stack; 0 for any other agent)."""
    external: bool = False
    """``sb3:`` or ``py:`` (not a gradband checkpoint)."""


def is_external(spec: str) -> bool:
    """Whether ``spec`` names an agent gradband did not train (``sb3:`` or ``py:``)."""
    return spec.startswith(EXTERNAL_PREFIXES)


def add_external_agent_options(p: argparse.ArgumentParser, suffix: str = "") -> None:
    """``--algo``, ``--trusted``, ``--observation``, ``--view-radius``, ``--connectivity``: what
    an ``sb3:`` or ``py:`` agent is and observes (a gradband checkpoint states its own)."""
    g = p.add_argument_group("an agent gradband did not train (--agent sb3:PATH.zip or py:package.module:factory)")
    g.add_argument(
        "--algo", choices=("ppo", "a2c", "dqn"), default=None, help="the algorithm of an sb3: model" + suffix
    )
    g.add_argument(
        "--trusted",
        action="store_true",
        help="the sb3: file is trusted: let Stable-Baselines3's own loader (which unpickles) read it; without "
        "this flag only its parameters are read, and a file that needs unpickling is refused" + suffix,
    )
    unset = "EnvConfig's default"
    add_field_option(
        g,
        EnvConfig,
        "observation",
        "--observation",
        unset=unset,
        help="what an sb3: or py: agent observes" + suffix,
    )
    add_field_option(
        g,
        EnvConfig,
        "view_radius",
        "--view-radius",
        unset=unset,
        metavar="R",
        help="radius of the local view's (2R+1) x (2R+1) window (--observation local)" + suffix,
    )
    add_field_option(
        g, EnvConfig, "connectivity", "--connectivity", unset=unset, help="moves of an sb3: or py: agent" + suffix
    )


#: The options of :func:`add_external_agent_options` that describe the agent's environment.
ENV_OPTIONS: tuple[tuple[str, str], ...] = (
    ("observation", "--observation"),
    ("view_radius", "--view-radius"),
    ("connectivity", "--connectivity"),
)


def external_env_config(args: argparse.Namespace) -> EnvConfig:
    """The ``EnvConfig`` an ``sb3:`` or ``py:`` agent observes, from the options given; every
    other field takes its default (the settings of gradband's Gymnasium environments)."""
    given = {name: getattr(args, name) for name, _ in ENV_OPTIONS if getattr(args, name, None) is not None}
    return EnvConfig(**given)


def refuse_external_options(args: argparse.Namespace) -> None:
    """A gradband checkpoint states what it observes: ``--observation`` and the like, and
    ``--algo`` / ``--trusted``, are refused beside one (one line naming the option)."""
    from gradband.errors import ConfigError

    named = [flag for name, flag in ENV_OPTIONS if getattr(args, name, None) is not None]
    named += [flag for flag, on in (("--algo", args.algo is not None), ("--trusted", args.trusted)) if on]
    if named:
        raise ConfigError(
            f"{', '.join(named)}: only for an agent gradband did not train (--agent sb3:... or py:...); the "
            f"checkpoint {args.agent} states its own settings"
        )


def load_external_agent(args: argparse.Namespace, width: int, height: int) -> AgentOnMap:
    """The ``sb3:`` or ``py:`` agent of ``args.agent`` for ``width`` x ``height`` maps."""
    from gradband.agents.interface import agent_config
    from gradband.agents.loading import load_agent

    env = external_env_config(args)
    agent: Any = load_agent(
        args.agent,
        algo=args.algo,
        env_config=env,
        width=width,
        height=height,
        trusted=bool(args.trusted) if args.agent.startswith("sb3:") else False,
    )
    return AgentOnMap(agent, agent_config(agent, env), 0, external=True)


def load_retrainable_agent(args: argparse.Namespace, size: int) -> Agent:
    """The one agent for all maps of ``args.agent`` (a generalist directory, ``sb3:`` or ``py:``)
    for ``size`` x ``size`` maps, refused in one line where gradband cannot retrain it."""
    from gradband.agents.loading import load_agent
    from gradband.agents.retraining import retrain_refusal
    from gradband.errors import ConfigError

    if is_external(args.agent):
        agent: Any = load_external_agent(args, size, size).model
    else:
        refuse_external_options(args)
        agent = load_agent(args.agent, width=size, height=size)
    refusal = retrain_refusal(agent)
    if refusal is not None:
        raise ConfigError(f"{args.agent}: {refusal}")
    return agent
