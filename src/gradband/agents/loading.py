"""Loading an agent from a command line's ``--agent`` (ours): :func:`load_agent`.

Three forms:

``PATH`` (anything without one of the prefixes below)
    a gradband checkpoint directory, loaded by
    :func:`gradband.agents.checkpoint.load_checkpoint` (never unpickles); the agent is its model,
    the :class:`~gradband.agents.models.ActorCritic` stack (one network per map) carrying its
    ``env_config``. A directory holding ``generalist.json`` is a generalist's checkpoint
    (:func:`gradband.agents.generalist.load_generalist`, never unpickles either): the agent is
    the :class:`~gradband.agents.generalist.GeneralistAgent`, told the maps' ``width`` and
    ``height`` where they are given (default: the size it was trained on).
``sb3:PATH.zip``
    a Stable-Baselines3 model, loaded by :func:`gradband.agents.sb3.load_sb3` with ``algo``
    (required), ``env_config``, ``width`` and ``height`` (required: the observation space
    depends on them) and ``trusted``.
``py:package.module:factory``
    ``importlib.import_module("package.module")``, then ``factory`` (a name, or a dotted path of
    attributes) is called with those of ``env_config=``, ``width=`` and ``height=`` (the maps'
    size) that are given and that its signature names (all of them for ``**kwargs``), else with
    no arguments; so ``py:gradband.agents.planner:LocalPlanner`` is the local planner.
    What it returns is wrapped: an object meeting :class:`gradband.agents.interface.Agent`
    (``env_config`` and ``predict``) is returned as it is, and its ``env_config`` must be set or
    given (a given one must equal its own: :func:`gradband.agents.interface.agent_config`); a
    ``torch.nn.Module`` becomes a :class:`~gradband.agents.adapters.TorchModuleAgent`, any other
    callable a :class:`~gradband.agents.adapters.CallableAgent` (both need ``env_config``). This
    form runs the user's code: it is for the user's own modules.

Every failure is one line naming the spec (:class:`~gradband.errors.ConfigError`, or a
:class:`~gradband.errors.CheckpointError` from the checkpoint loader).
"""

from __future__ import annotations

import importlib
import inspect
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from gradband.agents.interface import Agent, agent_config
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig

__all__ = ["AGENT_FORMS", "AgentOptions", "agent_label", "load_agent", "load_with_options"]

#: The three forms of an agent spec, for messages.
AGENT_FORMS = "a gradband checkpoint directory, sb3:PATH.zip (with --algo ppo|a2c|dqn) or py:package.module:factory"

_PREFIX = re.compile(r"^([A-Za-z][A-Za-z0-9_+.-]*):")
_DOTTED = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())[:300]
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _factory_kwargs(factory: Any, given: dict[str, Any]) -> dict[str, Any]:
    """The entries of ``given`` (not None) that ``factory``'s signature takes by name (all of them
    for a ``**kwargs``)."""
    try:
        params = list(inspect.signature(factory).parameters.values())
    except (TypeError, ValueError):
        return {}
    if any(p.kind == p.VAR_KEYWORD for p in params):
        return {k: v for k, v in given.items() if v is not None}
    names = {p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)}
    return {k: v for k, v in given.items() if v is not None and k in names}


def _load_py(
    spec: str, target: str, env_config: EnvConfig | None, width: int | None = None, height: int | None = None
) -> Agent:
    from gradband.agents.adapters import CallableAgent, TorchModuleAgent

    module_name, sep, attr = target.partition(":")
    if not sep or not _DOTTED.match(module_name) or not _DOTTED.match(attr):
        raise ConfigError(f"--agent {spec!r}: expected py:package.module:factory (dotted names), got {target!r}")
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # the user's module: ImportError, or anything its import raises
        raise ConfigError(f"--agent {spec!r}: cannot import module {module_name!r} ({_one_line(exc)})") from None
    factory: Any = module
    for part in attr.split("."):
        try:
            factory = getattr(factory, part)
        except AttributeError:
            raise ConfigError(f"--agent {spec!r}: module {module_name!r} has no attribute {attr!r}") from None
    if not callable(factory):
        raise ConfigError(f"--agent {spec!r}: {attr!r} is a {type(factory).__name__}, not a callable factory")
    kwargs = _factory_kwargs(factory, {"env_config": env_config, "width": width, "height": height})
    try:
        made = factory(**kwargs)
    except Exception as exc:  # the user's factory: anything it raises is one line
        raise ConfigError(f"--agent {spec!r}: the factory raised {_one_line(exc)}") from None
    import torch

    if isinstance(made, Agent):
        try:
            agent_config(made, env_config)
        except ConfigError as exc:
            raise ConfigError(f"--agent {spec!r}: {exc}") from None
        return made
    if env_config is None:
        raise ConfigError(
            f"--agent {spec!r}: the factory returned a {type(made).__name__}, which states no env_config; "
            "give the EnvConfig it observes"
        )
    if isinstance(made, torch.nn.Module):
        try:
            return TorchModuleAgent(made, env_config)
        except ConfigError as exc:
            raise ConfigError(f"--agent {spec!r}: {exc}") from None
    if callable(made):
        return CallableAgent(made, env_config)
    raise ConfigError(
        f"--agent {spec!r}: the factory returned a {type(made).__name__}: neither an agent (env_config and "
        "predict), a torch.nn.Module nor a callable"
    )


def load_agent(
    spec: str,
    *,
    algo: str | None = None,
    env_config: EnvConfig | None = None,
    width: int | None = None,
    height: int | None = None,
    trusted: bool = False,
) -> Agent:
    """The agent named by ``spec`` (module docstring: a checkpoint directory, ``sb3:PATH.zip``
    or ``py:package.module:factory``).

    Args:
        spec: the ``--agent`` argument.
        algo: for ``sb3:`` only (required there): ``"ppo"``, ``"a2c"`` or ``"dqn"``.
        env_config: the environment settings; required for ``sb3:`` and for a ``py:`` factory
            whose agent states none; for a checkpoint it must equal the saved ones.
        width, height: the maps' size; required for ``sb3:``; for a checkpoint they must be its
            networks' size when given; a generalist walks maps of that size.
        trusted: for ``sb3:`` only: load with SB3's own (pickle-based) loader.

    Raises:
        ConfigError: one line naming the spec or the file.
    """
    if not isinstance(spec, str) or not spec:
        raise ConfigError(f"--agent must be {AGENT_FORMS}, got {spec!r}")
    if env_config is not None and not isinstance(env_config, EnvConfig):
        raise ConfigError(f"env_config must be an EnvConfig or None, got {type(env_config).__name__}")
    prefix = _PREFIX.match(spec)
    kind = prefix.group(1) if prefix else None
    if kind != "sb3":
        for name, value in (("--algo", algo), ("--trusted", trusted or None)):
            if value is not None:
                raise ConfigError(f"{name} applies only to sb3:PATH.zip agents, not --agent {spec!r}")
    if kind == "sb3":
        from gradband.agents.sb3 import load_sb3

        target = spec[len("sb3:") :]
        if not target:
            raise ConfigError(f"--agent {spec!r}: give the model file, sb3:PATH.zip")
        if algo is None:
            raise ConfigError(f"--agent {spec!r}: give the algorithm the model was trained with, --algo ppo|a2c|dqn")
        if env_config is None or width is None or height is None:
            raise ConfigError(
                f"--agent {spec!r}: an SB3 model needs the EnvConfig it observes and the maps' width and height"
            )
        return load_sb3(target, algo, env_config, width=width, height=height, trusted=trusted)  # type: ignore[arg-type]
    if kind == "py":
        return _load_py(spec, spec[len("py:") :], env_config, width, height)
    path = Path(spec)
    if kind is not None and not path.exists():
        raise ConfigError(f"--agent {spec!r}: unknown form {kind + ':'!r}; --agent takes {AGENT_FORMS}")
    if not path.exists():
        raise ConfigError(f"--agent {spec!r}: no such checkpoint directory; --agent takes {AGENT_FORMS}")
    if not path.is_dir():
        hint = f" (an SB3 model? use sb3:{spec})" if path.suffix == ".zip" else ""
        raise ConfigError(f"--agent {spec!r}: not a checkpoint directory{hint}; --agent takes {AGENT_FORMS}")
    from gradband.agents.generalist import is_generalist_dir

    if is_generalist_dir(path):
        from gradband.agents.checkpoint import META_FILE
        from gradband.agents.generalist import load_generalist

        if (path / META_FILE).exists():
            raise ConfigError(
                f"--agent {spec!r}: holds both a generalist and a per-map checkpoint ({META_FILE}); keep one"
            )
        return load_generalist(path, env_config=env_config, width=width, height=height).agent
    from gradband.agents.checkpoint import load_checkpoint

    model = load_checkpoint(path, env_config=env_config).model
    size = (model.config.width, model.config.height)
    if (width is not None and width != size[0]) or (height is not None and height != size[1]):
        raise ConfigError(f"--agent {spec!r}: its networks are for {size[0]} x {size[1]} maps, not {width} x {height}")
    return model


@dataclass(frozen=True)
class AgentOptions:
    """How a sweep's ``agents`` (ours) are loaded where the spec does not state it (``[agent]``).

    A gradband checkpoint or generalist directory states its own settings (these are then not
    used); an ``sb3:`` model and a ``py:`` factory observe the sweep's ``[env]`` with this
    observation (and view radius), and an ``sb3:`` model needs its algorithm.
    """

    algo: Literal["", "ppo", "a2c", "dqn"] = ""
    """The algorithm of the sb3: models ("" for none: then no sb3: agent may be listed)."""
    trusted: bool = False
    """Load sb3: models with SB3's own loader (cloudpickle, which can run code): only files you trust."""
    observation: Literal["perceptive", "blind", "local"] = "local"
    """What the sb3: and py: agents observe."""
    view_radius: int = 2
    """Radius of their local view's (2r+1) x (2r+1) window (observation 'local')."""

    def __post_init__(self) -> None:
        if self.algo not in ("", "ppo", "a2c", "dqn"):
            raise ConfigError(f"algo must be '', 'ppo', 'a2c' or 'dqn', got {self.algo!r}")
        if not isinstance(self.trusted, bool):
            raise ConfigError(f"trusted must be true or false, got {self.trusted!r}")
        if self.observation not in ("perceptive", "blind", "local"):
            raise ConfigError(f"observation must be 'perceptive', 'blind' or 'local', got {self.observation!r}")
        if (
            isinstance(self.view_radius, bool)
            or not isinstance(self.view_radius, int)
            or not 1 <= self.view_radius <= 10
        ):
            raise ConfigError(f"view_radius must be an integer in 1..10, got {self.view_radius!r}")


def agent_label(spec: str) -> str:
    """A short name of an agent spec for job ids and the store's ``preset`` column: the file's
    or directory's name without ``.zip`` (the factory's name for ``py:``), characters other than
    letters, digits, ``.``, ``_`` and ``-`` replaced by ``-``."""
    body = spec.split(":", 1)[1] if _PREFIX.match(spec) and not Path(spec).exists() else spec
    if spec.startswith("py:"):
        body = body.rsplit(":", 1)[-1]
    name = Path(body.rstrip("/")).name.removesuffix(".zip") or "agent"
    return re.sub(r"[^A-Za-z0-9._-]", "-", name)


def load_with_options(spec: str, options: AgentOptions, env: EnvConfig, width: int, height: int) -> Agent:
    """The agent of ``spec`` for ``width`` x ``height`` maps, a sweep's way (:class:`AgentOptions`):
    ``sb3:`` and ``py:`` specs observe ``env`` with the options' observation and view radius."""
    from dataclasses import replace

    kind = _PREFIX.match(spec)
    if kind is None or Path(spec).exists():
        return load_agent(spec, width=width, height=height)
    env_config = replace(env, observation=options.observation, view_radius=options.view_radius)
    if kind.group(1) == "sb3":
        if not options.algo:
            raise ConfigError(f"agent {spec!r}: an SB3 model needs [agent] algo = 'ppo' | 'a2c' | 'dqn'")
        return load_agent(
            spec, algo=options.algo, env_config=env_config, width=width, height=height, trusted=options.trusted
        )
    return load_agent(spec, env_config=env_config, width=width, height=height)
