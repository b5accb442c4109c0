"""Adapters (ours): other people's agents behind gradband's agent protocol.

:mod:`gradband.agents.interface` asks an agent for ``env_config`` and ``predict(obs,
deterministic=True)`` (and, for CDG, ``predict_values(obs)``). The adapters here wrap what users
have:

:class:`TorchModuleAgent`
    any ``torch.nn.Module`` mapping a float32 observation tensor ``(B, obs_dim)`` to policy
    logits ``(B, A)``, or to a pair ``(logits, values)`` with values ``(B,)`` or ``(B, 1)``.
    ``predict`` is the argmax of the logits (``deterministic``) or a sample of
    ``Categorical(logits=...)`` (PyTorch's global generator); ``predict_values`` is the module's
    values, when it returns them (``has_critic`` says whether it does).
:class:`CallableAgent`
    any Python callable mapping an observation array ``(B, obs_dim)`` to actions ``(B,)``; it has
    no critic and its ``deterministic`` flag is not passed on (the callable decides).

Stable-Baselines3 models are loaded by :func:`gradband.agents.sb3.load_sb3` (weights only, no
unpickling), and a command line's ``--agent`` by :func:`gradband.agents.loading.load_agent`.

Observations reach the wrapped object as gradband's environments emit them (int64 for the
``"perceptive"`` and ``"blind"`` presets; float arrays are accepted as they are); a module gets
them as float32. Every output is checked -- actions of shape ``(B,)``, integers in ``0 .. A-1``
(``A = env_config.n_actions``), logits of shape ``(B, A)`` without NaN, finite values of shape
``(B,)`` -- and anything else is a one-line :class:`~gradband.errors.ConfigError` naming the
adapted object.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from gradband.errors import ConfigError
from gradband.world.env import EnvConfig

__all__ = ["CallableAgent", "TorchModuleAgent", "check_actions", "check_observations", "check_values"]


def _label(obj: object) -> str:
    name = getattr(obj, "__qualname__", None) or type(obj).__qualname__
    module = getattr(obj, "__module__", None) or type(obj).__module__
    return f"{module}.{name}" if module and module != "builtins" else str(name)


def _require_env_config(env_config: object, who: str) -> EnvConfig:
    if not isinstance(env_config, EnvConfig):
        raise ConfigError(
            f"{who}: env_config must be the EnvConfig whose observations the agent reads, got {type(env_config).__name__}"
        )
    return env_config


def check_observations(obs: Any, env_config: EnvConfig, who: str) -> NDArray[Any]:
    """``obs`` as an array of shape ``(B, env_config.obs_dim())``, or a ConfigError naming ``who``."""
    arr = np.asarray(obs)
    want = env_config.obs_dim()
    if arr.ndim != 2 or arr.shape[1] != want:
        raise ConfigError(f"{who}: observations must have shape (B, {want}), got {arr.shape}")
    if arr.dtype.kind not in "biuf":
        raise ConfigError(f"{who}: observations must be numbers, got dtype {arr.dtype}")
    return arr


def check_actions(actions: Any, batch: int, n_actions: int, who: str) -> NDArray[np.int64]:
    """``actions`` as int64 of shape ``(batch,)`` in ``0 .. n_actions-1``, or a ConfigError naming ``who``."""
    if isinstance(actions, torch.Tensor):
        actions = actions.detach().cpu().numpy()
    try:
        arr = np.asarray(actions)
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"{who}: actions must be an array of integers, got {type(actions).__name__} ({exc})"
        ) from None
    if arr.shape != (batch,):
        raise ConfigError(f"{who}: actions must have shape ({batch},) for {batch} observations, got {arr.shape}")
    if arr.dtype.kind not in "iu":
        raise ConfigError(f"{who}: actions must be integers, got dtype {arr.dtype}")
    if batch and (int(arr.min()) < 0 or int(arr.max()) >= n_actions):
        bad = arr[(arr < 0) | (arr >= n_actions)][0]
        raise ConfigError(f"{who}: action {int(bad)} outside 0..{n_actions - 1}")
    return arr.astype(np.int64, copy=False)


def check_values(values: Any, batch: int, who: str) -> NDArray[np.float32]:
    """``values`` as float32 of shape ``(batch,)`` (``(batch, 1)`` is flattened), all finite, or
    a ConfigError naming ``who``."""
    if isinstance(values, torch.Tensor):
        values = values.detach().cpu().numpy()
    arr = np.asarray(values)
    if arr.shape == (batch, 1):
        arr = arr[:, 0]
    if arr.shape != (batch,):
        raise ConfigError(f"{who}: values must have shape ({batch},) for {batch} observations, got {arr.shape}")
    if arr.dtype.kind not in "iuf":
        raise ConfigError(f"{who}: values must be numbers, got dtype {arr.dtype}")
    arr = arr.astype(np.float32)
    if not np.isfinite(arr).all():
        raise ConfigError(f"{who}: values must be finite, got {arr[~np.isfinite(arr)][0]}")
    return arr


class TorchModuleAgent:
    """A ``torch.nn.Module`` as an agent (module docstring).

    Args:
        module: maps a float32 tensor ``(B, obs_dim)`` to logits ``(B, A)`` or to ``(logits,
            values)``. It is put in eval mode; it runs on the device of its first parameter (the
            CPU when it has none) under ``torch.no_grad()``.
        env_config: the environment settings whose observations it reads.
        values: whether the module returns ``(logits, values)``; None (default) finds out by
            running it once on a zero observation ``(1, obs_dim)``, which also checks the shape of
            its logits before any work. With ``values=False`` a pair's values are ignored. The
            zero observation runs in every case, so a module of the wrong output form is refused
            here.

    Raises:
        ConfigError: ``module`` not a module, ``env_config`` not an EnvConfig, or the probe's
            output not of the stated form.
    """

    def __init__(self, module: torch.nn.Module, env_config: EnvConfig, *, values: bool | None = None) -> None:
        if not isinstance(module, torch.nn.Module):
            raise ConfigError(f"TorchModuleAgent needs a torch.nn.Module, got {type(module).__name__}")
        self._who = _label(module)
        self._env_config = _require_env_config(env_config, self._who)
        if values is not None and not isinstance(values, bool):
            raise ConfigError(f"{self._who}: values must be True, False or None, got {values!r}")
        self.module = module.eval()
        param = next(iter(module.parameters()), None)
        self._device = param.device if param is not None else torch.device("cpu")
        self._values = values
        out = self._forward(np.zeros((1, env_config.obs_dim()), dtype=np.float32))
        if values is None:
            self._values = isinstance(out, tuple | list)
        self._split(out, 1)  # the output's form, checked before any work
        self.has_critic: bool = bool(self._values)
        """Whether the module returns values (``gradband.agents.interface.has_values``)."""

    @property
    def env_config(self) -> EnvConfig:
        return self._env_config

    def __repr__(self) -> str:
        return f"TorchModuleAgent({self._who}, has_critic={self.has_critic})"

    def _forward(self, obs: NDArray[Any]) -> Any:
        x = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=self._device)
        with torch.no_grad():
            try:
                return self.module(x)
            except Exception as exc:  # the user's module: any failure is one line naming it
                detail = " ".join(str(exc).split())[:300]
                raise ConfigError(
                    f"{self._who}: failed on observations of shape {tuple(x.shape)}: {type(exc).__name__}: {detail}"
                ) from None

    def _split(self, out: Any, batch: int) -> tuple[torch.Tensor, Any]:
        """(logits, values or None) of one output, checked."""
        values = None
        if isinstance(out, tuple | list):
            if len(out) != 2:
                raise ConfigError(f"{self._who}: must return logits or (logits, values), got a sequence of {len(out)}")
            out, values = out
            if not self._values:
                values = None
        elif self._values:
            raise ConfigError(f"{self._who}: was said to return (logits, values), returned {type(out).__name__}")
        if not isinstance(out, torch.Tensor):
            raise ConfigError(f"{self._who}: logits must be a tensor, got {type(out).__name__}")
        n = self._env_config.n_actions
        if tuple(out.shape) != (batch, n):
            raise ConfigError(f"{self._who}: logits must have shape ({batch}, {n}), got {tuple(out.shape)}")
        if not out.is_floating_point():
            raise ConfigError(f"{self._who}: logits must be floating point, got {out.dtype}")
        if bool(torch.isnan(out).any()) or bool(torch.isposinf(out).any()):
            raise ConfigError(f"{self._who}: logits hold NaN or +inf")
        if values is not None:
            values = check_values(values, batch, self._who)
        return out, values

    def logits(self, obs: NDArray[Any]) -> torch.Tensor:
        """The module's logits ``(B, A)`` (on its device) for observations ``(B, obs_dim)``."""
        arr = check_observations(obs, self._env_config, self._who)
        return self._split(self._forward(arr), len(arr))[0]

    def predict(self, obs: NDArray[Any], deterministic: bool = True) -> NDArray[np.int64]:
        """Actions ``(B,)``: the argmax of the logits, or a sample from them."""
        logits = self.logits(obs)
        if deterministic:
            actions = logits.argmax(-1)
        else:
            actions = torch.distributions.Categorical(logits=logits.float()).sample()
        return actions.cpu().numpy().astype(np.int64)

    def predict_values(self, obs: NDArray[Any]) -> NDArray[np.float32]:
        """The module's values ``(B,)``; a ConfigError when it returns none."""
        if not self.has_critic:
            raise ConfigError(f"{self._who}: returns no values (logits only), so it has no critic")
        arr = check_observations(obs, self._env_config, self._who)
        return self._split(self._forward(arr), len(arr))[1]


class CallableAgent:
    """A Python callable ``fn(obs) -> actions`` as an agent without a critic (module docstring).

    ``fn`` gets the observation array ``(B, obs_dim)`` and returns ``(B,)`` integer actions (an
    array, a list or a tensor); ``predict``'s ``deterministic`` is not passed on.
    """

    has_critic = False

    def __init__(self, fn: Callable[[NDArray[Any]], Any], env_config: EnvConfig) -> None:
        if not callable(fn):
            raise ConfigError(f"CallableAgent needs a callable, got {type(fn).__name__}")
        self.fn = fn
        self._who = _label(fn)
        self._env_config = _require_env_config(env_config, self._who)

    @property
    def env_config(self) -> EnvConfig:
        return self._env_config

    def __repr__(self) -> str:
        return f"CallableAgent({self._who})"

    def predict(self, obs: NDArray[Any], deterministic: bool = True) -> NDArray[np.int64]:
        """``fn(obs)``, checked: shape ``(B,)``, integers in ``0 .. A-1``."""
        arr = check_observations(obs, self._env_config, self._who)
        try:
            out = self.fn(arr)
        except Exception as exc:  # the user's callable: any failure is one line naming it
            detail = " ".join(str(exc).split())[:300]
            raise ConfigError(
                f"{self._who}: failed on observations of shape {arr.shape}: {type(exc).__name__}: {detail}"
            ) from None
        return check_actions(out, len(arr), self._env_config.n_actions, self._who)
