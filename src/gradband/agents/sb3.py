"""Stable-Baselines3 models as gradband agents, loaded without unpickling anything.

:func:`load_sb3` reads a model SB3 saved (``model.save("model.zip")``) and returns an
:class:`SB3Agent`: ``predict(obs, deterministic=True)`` through the policy's own ``predict``, and
``predict_values(obs)``: the critic (``policy.predict_values``) for PPO and A2C, ``max_a Q(obs,
a)`` for DQN.

An SB3 zip holds ``data`` (JSON; every value that is not plain JSON is a base64 cloudpickle under
``":serialized:"``, with its first-level attributes written beside it as JSON or as ``str()``),
``policy.pth`` (the policy's state dict, a ``torch.save`` file) and a few other files. SB3's
own loader unpickles ``data``'s serialized values, which can run any code. Without
``trusted=True`` this module instead:

1. reads the file with :func:`gradband.files.read_file_bytes` (a regular file, at most
   :data:`ZIP_LIMIT` bytes) and opens it with :mod:`zipfile`; ``data`` (at most
   :data:`DATA_LIMIT` bytes) and ``policy.pth`` (at most :data:`POLICY_LIMIT`) are read with
   their sizes checked while they are decompressed; no other entry is read;
2. parses ``data`` as JSON (:func:`gradband.files.parse_json`) and never unpickles a
   ``":serialized:"`` value. It reads the plain fields SB3 writes beside them: the observation
   and action spaces' ``":type:"``, ``nvec``, ``_shape``, ``dtype``, ``low`` / ``high`` ... (as
   ``str()`` of the arrays), ``policy_kwargs`` (plain JSON, or the ``str()`` of each entry:
   ``activation_fn`` is ``"<class 'torch.nn.modules.activation.ReLU'>"``). Only the policy
   class, which SB3 writes as nothing but a pickle, is read from its pickle's opcodes with
   :func:`pickletools.genops` (a parser; nothing is executed) and accepted only when the pickle
   is a plain reference ``module.Class`` to the algorithm's default policy;
3. refuses, before anything else is read, observation and action spaces other than those of
   :class:`gradband.world.env.GridPathEnv` under the stated ``EnvConfig`` on maps of the stated
   size (the message names both spaces);
4. reads ``policy.pth`` with ``torch.load(..., weights_only=True)`` (tensors and plain
   containers only; a file that needs unpickling is refused) and checks it is a state dict of
   finite floating-point tensors;
5. infers the architecture from the tensors' names and shapes -- PPO / A2C:
   ``mlp_extractor.policy_net.{0,2,..}`` and ``mlp_extractor.value_net.{0,2,..}`` (SB3 >= 1.8
   has no shared layers: ``net_arch=dict(pi=[...], vf=[...])``), ``action_net``, ``value_net``;
   DQN: ``q_net.q_net.{0,2,..}`` and the target ``q_net_target.q_net.*``; the features extractor
   of a MultiDiscrete or Box observation is SB3's ``FlattenExtractor`` (no parameters) -- builds
   the stated algorithm's default policy (``ActorCriticPolicy`` / ``DQNPolicy``) with it and
   loads the state dict strictly (the same names and shapes).

The activation is not in the state dict: SB3 keeps ``activation_fn`` only in the pickled
``policy_kwargs`` (with its ``str()`` beside it). ``activation=None`` (default) takes it from that
``str()`` when it names ``torch.nn.Tanh`` or ``torch.nn.ReLU``, else, when the model was created
without one, SB3's default for the algorithm (PPO / A2C ``Tanh``, DQN ``ReLU``); an explicit
``activation`` that contradicts the stored one is refused.

Refused without ``trusted=True`` (one line naming the file and saying to pass ``trusted=True``
only for a file one trusts): a policy class other than the default ``MlpPolicy`` (a subclass, a
CNN, a class pickled by value), a features extractor other than ``FlattenExtractor``, an
activation other than Tanh / ReLU, ``policy_kwargs`` keys the default policy does not take,
tensors that are not the default policy's (an unknown layer). ``trusted=True`` loads with SB3's
own ``ALGO.load`` (cloudpickle: the file can run code) from the bytes read in step 1, after the
same checks of the observation and action spaces.

Every failure is a one-line :class:`~gradband.errors.ConfigError` naming the file. Importing this
module needs no Stable-Baselines3; :func:`load_sb3` without it is a ConfigError saying
``pip install 'gradband[sb3]'``.
"""

from __future__ import annotations

import base64
import binascii
import io
import os
import pickle
import pickletools
import re
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

import numpy as np
import torch
from numpy.typing import NDArray

from gradband.agents.adapters import check_actions, check_observations, check_values
from gradband.errors import ConfigError, GradbandError, MapError
from gradband.files import MiB, parse_json, read_file_bytes

if TYPE_CHECKING:
    from gymnasium import spaces

    from gradband.world.env import EnvConfig

__all__ = ["DATA_LIMIT", "HYPER_FIELDS", "POLICY_LIMIT", "ZIP_LIMIT", "SB3Agent", "load_sb3", "retrain_sb3"]

Algo = Literal["ppo", "a2c", "dqn"]
Activation = Literal["tanh", "relu"]

#: Cap on an SB3 model file (an MLP policy of a few hundred thousand parameters is a few MiB).
ZIP_LIMIT = 256 * MiB
#: Cap on its ``data`` entry (JSON, decompressed).
DATA_LIMIT = 16 * MiB
#: Cap on its ``policy.pth`` entry (decompressed).
POLICY_LIMIT = 256 * MiB
#: Cap on the one pickle that is parsed (not unpickled): the policy class reference.
_CLASS_PICKLE_LIMIT = 4096

_ALGO_NAMES = {"ppo": "PPO", "a2c": "A2C", "dqn": "DQN"}
#: The default MlpPolicy of each algorithm, as (module, qualified name).
_DEFAULT_POLICY = {
    "ppo": ("stable_baselines3.common.policies", "ActorCriticPolicy"),
    "a2c": ("stable_baselines3.common.policies", "ActorCriticPolicy"),
    "dqn": ("stable_baselines3.dqn.policies", "DQNPolicy"),
}
_DEFAULT_ACTIVATION: dict[str, Activation] = {"ppo": "tanh", "a2c": "tanh", "dqn": "relu"}
_ACTIVATION_REPRS: dict[str, Activation] = {
    "<class 'torch.nn.modules.activation.Tanh'>": "tanh",
    "<class 'torch.nn.modules.activation.ReLU'>": "relu",
}
_FLATTEN_REPR = "<class 'stable_baselines3.common.torch_layers.FlattenExtractor'>"
#: policy_kwargs the default policies take (others would need a custom class).
_POLICY_KWARGS = {
    "actor_critic": {
        "net_arch",
        "activation_fn",
        "ortho_init",
        "use_sde",
        "log_std_init",
        "full_std",
        "use_expln",
        "squash_output",
        "features_extractor_class",
        "features_extractor_kwargs",
        "share_features_extractor",
        "normalize_images",
        "optimizer_class",
        "optimizer_kwargs",
    },
    "dqn": {
        "net_arch",
        "activation_fn",
        "features_extractor_class",
        "features_extractor_kwargs",
        "normalize_images",
        "optimizer_class",
        "optimizer_kwargs",
    },
}
_NEWLINES = re.compile(r"\s*\n\s*")  # messages are one line (numpy wraps long arrays)
_LAYER = re.compile(r"^(?P<net>.+)\.(?P<index>\d+)\.(?P<kind>weight|bias)$")


def _fail(path: Path, problem: str) -> ConfigError:
    return ConfigError(f"{path}: {_NEWLINES.sub(' ', problem.strip())}")


def _untrusted(path: Path, problem: str) -> ConfigError:
    return _fail(
        path,
        f"{problem}; gradband loads only SB3's default MlpPolicy from its weights alone -- pass trusted=True "
        "(--trusted) to use SB3's own loader (cloudpickle, which can run code) only for a file you trust",
    )


def _require_sb3() -> Any:
    try:
        import stable_baselines3
    except ImportError:
        raise ConfigError(
            "Stable-Baselines3 agents need the stable-baselines3 package: pip install 'gradband[sb3]'"
        ) from None
    return stable_baselines3


# -- the zip ---------------------------------------------------------------------------------
def _read_entry(archive: zipfile.ZipFile, name: str, limit: int, path: Path) -> bytes | None:
    """Entry ``name`` (at most ``limit`` bytes once decompressed), None when absent."""
    try:
        info = archive.getinfo(name)
    except KeyError:
        return None
    if info.is_dir():
        raise _fail(path, f"entry {name!r} is a directory, not a file")
    if info.file_size > limit:
        raise _fail(path, f"entry {name!r} is {info.file_size:,} bytes, more than the limit of {limit:,}")
    try:
        with archive.open(info) as f:
            data = f.read(limit + 1)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError, RuntimeError, ValueError) as exc:
        raise _fail(path, f"cannot read entry {name!r} ({type(exc).__name__}: {exc})") from None
    if len(data) > limit:
        raise _fail(path, f"entry {name!r} decompresses to more than the limit of {limit:,} bytes")
    return data


class _Zip:
    """The parts of an SB3 zip gradband reads: the file's bytes, ``data`` parsed, and the archive."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.raw = read_file_bytes(path, limit=ZIP_LIMIT, error=ConfigError, what="a Stable-Baselines3 model (.zip)")
        try:
            self.archive = zipfile.ZipFile(io.BytesIO(self.raw))
        except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as exc:
            raise _fail(path, f"not a Stable-Baselines3 model: not a zip file ({exc})") from None
        data = _read_entry(self.archive, "data", DATA_LIMIT, path)
        if data is None:
            raise _fail(path, "not a Stable-Baselines3 model: the zip has no 'data' entry")
        doc = parse_json(data, f"{path} (entry 'data')", error=ConfigError)
        if not isinstance(doc, dict):
            raise _fail(path, f"entry 'data' is JSON {type(doc).__name__}, not an object")
        self.data: dict[str, Any] = doc

    def policy_state(self) -> dict[str, torch.Tensor]:
        """``policy.pth`` read with ``weights_only=True``, checked to be a state dict of finite
        floating-point tensors."""
        path = self.path
        raw = _read_entry(self.archive, "policy.pth", POLICY_LIMIT, path)
        if raw is None:
            raise _fail(path, "not a Stable-Baselines3 model: the zip has no 'policy.pth' (the policy's weights)")
        try:
            state = torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
        except pickle.UnpicklingError as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise _untrusted(
                path, f"policy.pth needs unpickling beyond tensors (weights_only=True refuses it: {first[:200]})"
            ) from None
        except Exception as exc:  # a corrupt torch file: any error of the reader is one line
            detail = " ".join(str(exc).split())[:200]
            raise _fail(path, f"policy.pth is not a readable PyTorch file ({type(exc).__name__}: {detail})") from None
        if not isinstance(state, Mapping):
            raise _fail(path, f"policy.pth holds a {type(state).__name__}, not a state dict")
        for name, tensor in state.items():
            if not isinstance(name, str) or not isinstance(tensor, torch.Tensor):
                raise _fail(path, f"policy.pth is not a state dict of tensors (entry {name!r})")
            if not tensor.is_floating_point():
                raise _fail(path, f"policy.pth: tensor {name!r} is {tensor.dtype}, not floating point")
            if not bool(torch.isfinite(tensor).all()):
                raise _fail(path, f"policy.pth: tensor {name!r} holds NaN or infinities")
        return dict(state)


# -- the plain fields of data ----------------------------------------------------------------
def _plain_fields(obj: Any) -> dict[str, Any]:
    """What SB3's ``data_to_json`` writes beside a pickled object: its first-level attributes,
    as JSON where they are JSON, else their ``str()``."""
    import json

    out: dict[str, Any] = {":type:": str(type(obj))}
    for key, value in vars(obj).items():
        try:
            out[key] = json.loads(json.dumps(value))  # as it reads back: tuples become lists
        except (TypeError, ValueError):
            out[key] = str(value)
    return out


_SPACE_KEYS = ("nvec", "n", "_shape", "low", "high")  # at least one must be there to compare
# The type is compared first; the RNG is state, and Box's low_repr / high_repr are derived from
# low / high (and are None on some copies of a space).
_NOT_COMPARED = (":type:", "_np_random", "low_repr", "high_repr")


def _space_differs(stored: dict[str, Any], expected: dict[str, Any]) -> bool:
    if stored.get(":type:") != expected[":type:"]:
        return True
    shared = [k for k in expected if k in stored and k not in _NOT_COMPARED]
    if not any(k in shared for k in _SPACE_KEYS):
        return True
    return any(stored[k] != expected[k] for k in shared)


def _show_stored_space(stored: Any) -> str:
    """The stored space as gymnasium's repr would show it, from its plain fields."""
    if not isinstance(stored, dict):
        return f"{stored!r}"[:200]
    kind = str(stored.get(":type:", "?"))
    match = re.search(r"\.(\w+)'>$", kind)
    name = match.group(1) if match else kind
    if name == "MultiDiscrete" and "nvec" in stored:
        return f"MultiDiscrete({stored['nvec']})"
    if name == "Discrete" and "n" in stored:
        start = stored.get("start", "0")
        return f"Discrete({stored['n']})" if str(start) == "0" else f"Discrete({stored['n']}, start={start})"
    if name == "Box" and "_shape" in stored:
        shape = tuple(stored["_shape"]) if isinstance(stored["_shape"], list) else stored["_shape"]
        low = stored.get("low_repr") if isinstance(stored.get("low_repr"), str) else stored.get("low")
        high = stored.get("high_repr") if isinstance(stored.get("high_repr"), str) else stored.get("high")
        return f"Box({low}, {high}, {shape}, {stored.get('dtype')})"
    fields = ", ".join(f"{k}={v}" for k, v in stored.items() if not k.startswith(":") and k != "_np_random")
    return f"{name}({fields})"[:300]


def _show_env(env_config: EnvConfig) -> str:
    """The EnvConfig fields that shape the observation and action spaces."""
    parts = [f"observation={env_config.observation!r}"]
    if env_config.observation not in ("perceptive", "blind") and hasattr(env_config, "view_radius"):
        parts.append(f"view_radius={env_config.view_radius!r}")
    parts.append(f"connectivity={env_config.connectivity!r}")
    return f"EnvConfig({', '.join(parts)}, ...)"


def _expected_spaces(env_config: EnvConfig, width: int, height: int) -> tuple[spaces.Space, spaces.Space]:
    """The observation and action spaces of GridPathEnv under ``env_config`` on a width x height map."""
    from gradband.world.env import GridPathEnv
    from gradband.world.maps import GridMap

    goal = (width - 1, height - 1)
    try:
        gm = GridMap(np.zeros((height, width), dtype=np.bool_), (0, 0), goal, name="empty")
    except MapError as exc:
        raise ConfigError(f"width x height = {width} x {height}: {exc}") from None
    env = GridPathEnv(gm=gm, config=env_config)
    return env.observation_space, env.action_space


def _check_spaces(zf: _Zip, env_config: EnvConfig, width: int, height: int) -> tuple[spaces.Space, spaces.Space]:
    obs_space, act_space = _expected_spaces(env_config, width, height)
    where = f"{_show_env(env_config)} on {width} x {height} maps"
    for key, expected in (("observation_space", obs_space), ("action_space", act_space)):
        stored = zf.data.get(key)
        if stored is None:
            raise _fail(zf.path, f"entry 'data' has no {key}")
        if not isinstance(stored, dict) or _space_differs(stored, _plain_fields(expected)):
            what = key.replace("_", " ")
            raise _fail(zf.path, f"{what} {_show_stored_space(stored)} does not match {where}: {expected!r}")
    return obs_space, act_space


def _pickled_global(path: Path, what: str, entry: Any) -> tuple[str, str] | None:
    """(module, name) when ``entry``'s pickle is a plain reference to a class, else None
    (parsed with pickletools, never unpickled)."""
    if not isinstance(entry, dict) or not isinstance(entry.get(":serialized:"), str):
        return None
    text = entry[":serialized:"]
    if len(text) > _CLASS_PICKLE_LIMIT:
        return None
    try:
        raw = base64.b64decode(text, validate=True)
        ops = list(pickletools.genops(raw))
    except (binascii.Error, ValueError, EOFError) as exc:
        raise _fail(path, f"the pickle of {what} in 'data' is malformed ({exc})") from None
    strings: list[str] = []
    found: tuple[str, str] | None = None
    for op, arg, _ in ops:
        if op.name in ("PROTO", "FRAME", "MEMOIZE", "PUT", "BINPUT", "LONG_BINPUT", "STOP"):
            continue
        if op.name in ("SHORT_BINUNICODE", "BINUNICODE", "UNICODE") and isinstance(arg, str):
            strings.append(arg)
        elif op.name == "STACK_GLOBAL" and found is None and len(strings) == 2:
            found = (strings[0], strings[1])
        elif op.name == "GLOBAL" and found is None and isinstance(arg, str) and not strings:
            module, _, name = arg.partition(" ")
            found = (module, name)
        else:
            return None
    return found


def _policy_kwargs(zf: _Zip) -> dict[str, Any]:
    """``policy_kwargs`` as plain fields (JSON values, or the ``str()`` SB3 wrote of the others)."""
    pk = zf.data.get("policy_kwargs")
    if pk is None:
        return {}
    if not isinstance(pk, dict):
        raise _fail(zf.path, f"policy_kwargs in 'data' is {type(pk).__name__}, not an object")
    return {k: v for k, v in pk.items() if not k.startswith(":")}


def _check_algo(zf: _Zip, algo: Algo) -> None:
    """The policy class is the algorithm's default MlpPolicy; PPO and A2C told apart by their fields."""
    path = zf.path
    entry = zf.data.get("policy_class")
    ref = _pickled_global(path, "policy_class", entry)
    if ref is None:
        shown = entry.get(":type:", "?") if isinstance(entry, dict) else type(entry).__name__
        raise _untrusted(path, f"its policy class is not a plain reference to an SB3 class ({shown}; a custom class)")
    want = _DEFAULT_POLICY[algo]
    if ref != want:
        others = [a for a, cls in _DEFAULT_POLICY.items() if cls == ref]
        if others:
            raise _fail(
                path,
                f"holds a {' or '.join(_ALGO_NAMES[a] for a in others)} model (policy {ref[0]}.{ref[1]}), "
                f"not {_ALGO_NAMES[algo]}; state the algorithm it was trained with",
            )
        raise _untrusted(
            path, f"its policy is {ref[0]}.{ref[1]}, not {_ALGO_NAMES[algo]}'s default MlpPolicy ({want[1]})"
        )
    if algo in ("ppo", "a2c"):
        is_ppo = "clip_range" in zf.data
        if is_ppo != (algo == "ppo"):
            actual = "PPO" if is_ppo else "A2C"
            raise _fail(
                path, f"holds a {actual} model, not {_ALGO_NAMES[algo]}; state the algorithm it was trained with"
            )


def _activation(zf: _Zip, algo: Algo, given: Activation | None, pk: dict[str, Any]) -> Activation:
    stored_repr = pk.get("activation_fn")
    stored: Activation | None = None
    if stored_repr is not None:
        stored = _ACTIVATION_REPRS.get(str(stored_repr))
        if stored is None:
            raise _untrusted(
                zf.path, f"its activation_fn is {str(stored_repr)[:120]}, not torch.nn.Tanh or torch.nn.ReLU"
            )
    if given is not None:
        if given not in get_args(Activation):
            raise ConfigError(f"activation must be 'tanh' or 'relu', got {given!r}")
        if stored is not None and stored != given:
            raise _fail(zf.path, f"activation {given!r} contradicts the model's activation_fn ({stored_repr})")
        return given
    return stored if stored is not None else _DEFAULT_ACTIVATION[algo]


def _check_policy_kwargs(zf: _Zip, algo: Algo, pk: dict[str, Any]) -> None:
    allowed = _POLICY_KWARGS["dqn" if algo == "dqn" else "actor_critic"]
    unknown = sorted(set(pk) - allowed)
    if unknown:
        raise _untrusted(
            zf.path, f"its policy_kwargs hold {', '.join(map(repr, unknown))}, which the default policy does not take"
        )
    fe = pk.get("features_extractor_class")
    if fe is not None and str(fe) != _FLATTEN_REPR:
        raise _untrusted(zf.path, f"its features extractor is {str(fe)[:120]}, not SB3's FlattenExtractor")
    if pk.get("features_extractor_kwargs"):
        raise _untrusted(
            zf.path, "its policy_kwargs give features_extractor_kwargs, which FlattenExtractor does not take"
        )


def _layers(state: Mapping[str, torch.Tensor], prefix: str) -> list[int] | None:
    """Out-features of the Linear layers ``prefix.0``, ``prefix.2``, ... (Linear, activation,
    Linear, ...), or None when the names are not that pattern."""
    found: dict[int, dict[str, torch.Tensor]] = {}
    for name, tensor in state.items():
        if not name.startswith(prefix + "."):
            continue
        m = _LAYER.match(name)
        if m is None or m.group("net") != prefix:
            return None
        found.setdefault(int(m.group("index")), {})[m.group("kind")] = tensor
    indices = sorted(found)
    if indices != list(range(0, 2 * len(indices), 2)):
        return None
    sizes = []
    for i in indices:
        w = found[i].get("weight")
        if w is None or w.ndim != 2:
            return None
        sizes.append(int(w.shape[0]))
    return sizes


def _build_policy(
    zf: _Zip,
    algo: Algo,
    state: Mapping[str, torch.Tensor],
    obs_space: spaces.Space,
    act_space: spaces.Space,
    activation: Activation,
) -> Any:
    from torch import nn

    path = zf.path
    act_fn = nn.Tanh if activation == "tanh" else nn.ReLU
    lr = _zero_schedule
    if algo == "dqn":
        from stable_baselines3.dqn.policies import DQNPolicy

        layers = _layers(state, "q_net.q_net")
        if not layers:
            raise _untrusted(path, "its weights are not a DQN MlpPolicy's (no q_net.q_net.0, 2, ... layers)")
        policy = DQNPolicy(obs_space, act_space, lr, net_arch=layers[:-1], activation_fn=act_fn)
    else:
        from stable_baselines3.common.policies import ActorCriticPolicy

        pi = _layers(state, "mlp_extractor.policy_net")
        vf = _layers(state, "mlp_extractor.value_net")
        if pi is None or vf is None or "action_net.weight" not in state or "value_net.weight" not in state:
            raise _untrusted(
                path,
                f"its weights are not a {_ALGO_NAMES[algo]} MlpPolicy's (mlp_extractor.policy_net / value_net, "
                "action_net, value_net)",
            )
        policy = ActorCriticPolicy(
            obs_space, act_space, lr, net_arch=dict(pi=pi, vf=vf), activation_fn=act_fn, ortho_init=False
        )
    want = policy.state_dict()
    extra = sorted(set(state) - set(want))
    if extra:
        raise _untrusted(
            path, f"policy.pth holds tensor {extra[0]!r}, which the default policy has not (an unknown layer)"
        )
    missing = sorted(set(want) - set(state))
    if missing:
        raise _fail(path, f"policy.pth lacks tensor {missing[0]!r} of the default policy")
    for name, tensor in want.items():
        if tuple(state[name].shape) != tuple(tensor.shape):
            raise _fail(
                path,
                f"policy.pth: tensor {name!r} has shape {tuple(state[name].shape)}, the policy for these spaces "
                f"needs {tuple(tensor.shape)}",
            )
    policy.load_state_dict({k: v.to(want[k].dtype) for k, v in state.items()}, strict=True)
    return policy


def _zero_schedule(_progress: float) -> float:
    return 0.0


# -- the agent -------------------------------------------------------------------------------
class SB3Agent:
    """A Stable-Baselines3 policy as a gradband agent (module docstring).

    Attributes:
        policy: the SB3 policy (on the CPU, in eval mode).
        algo: ``"ppo"``, ``"a2c"`` or ``"dqn"``.
        path: the file it was loaded from (None when built from a policy).
        has_critic: True (PPO / A2C: the critic; DQN: max Q).
    """

    has_critic = True

    def __init__(
        self,
        policy: Any,
        algo: Algo,
        env_config: EnvConfig,
        *,
        path: Path | None = None,
        hyper: Mapping[str, float | int] | None = None,
    ) -> None:
        if algo not in _ALGO_NAMES:
            raise ConfigError(f"algo must be one of {', '.join(_ALGO_NAMES)}, got {algo!r}")
        self.policy = policy
        self.algo: Algo = algo
        self.path = path
        self.hyper: dict[str, float | int] = dict(hyper or {})
        """The training hyper-parameters found in the model's file as plain values (:data:`HYPER_FIELDS`); what :func:`retrain_sb3` uses."""
        self._env_config = env_config
        self._who = f"{path}" if path is not None else f"SB3 {_ALGO_NAMES[algo]} policy"
        policy.set_training_mode(False)

    @property
    def env_config(self) -> EnvConfig:
        return self._env_config

    def __repr__(self) -> str:
        return f"SB3Agent({_ALGO_NAMES[self.algo]}, {self._who})"

    def predict(self, obs: NDArray[Any], deterministic: bool = True) -> NDArray[np.int64]:
        """Actions ``(B,)`` by ``policy.predict`` (greedy when ``deterministic``; a DQN policy is
        always greedy, its epsilon-greedy exploration belongs to the training algorithm)."""
        arr = check_observations(obs, self._env_config, self._who)
        with torch.no_grad():
            actions, _ = self.policy.predict(arr, deterministic=deterministic)
        return check_actions(np.asarray(actions).reshape(len(arr)), len(arr), self._env_config.n_actions, self._who)

    def predict_values(self, obs: NDArray[Any]) -> NDArray[np.float32]:
        """State values ``(B,)``: the critic (PPO / A2C), or max over the actions of Q (DQN)."""
        arr = check_observations(obs, self._env_config, self._who)
        with torch.no_grad():
            x, _ = self.policy.obs_to_tensor(arr)
            if self.algo == "dqn":
                v = self.policy.q_net(x).max(dim=1).values
            else:
                v = self.policy.predict_values(x).reshape(-1)
        return check_values(v, len(arr), self._who)


def _check_size(name: str, value: Any) -> int:
    from gradband.world.maps import MAX_SIZE

    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 1 <= value <= MAX_SIZE:
        raise ConfigError(f"{name} must be the maps' {name} in cells, an integer in 1..{MAX_SIZE}, got {value!r}")
    return int(value)


def load_sb3(
    path: str | os.PathLike[str],
    algo: Algo,
    env_config: EnvConfig,
    *,
    width: int,
    height: int,
    activation: Activation | None = None,
    trusted: bool = False,
) -> SB3Agent:
    """A Stable-Baselines3 model saved with ``model.save(path)`` as an :class:`SB3Agent`.

    Args:
        path: the ``.zip`` SB3 wrote.
        algo: the algorithm it was trained with, ``"ppo"``, ``"a2c"`` or ``"dqn"``.
        env_config: the environment settings whose observations it reads.
        width, height: the size of the maps it plays (the observation space depends on it).
        activation: ``"tanh"`` or ``"relu"``; None: the model's own when it names one of these,
            else SB3's default for the algorithm (module docstring: SB3 stores activation_fn
            only pickled, with its ``str()`` beside it).
        trusted: load with SB3's own ``ALGO.load`` (cloudpickle, which can run code in the file):
            only for a file you trust, for policies the weights-only loader refuses.

    Raises:
        ConfigError: one line naming the file (module docstring), before any work for
            observation or action spaces that do not match.
    """
    from gradband.world.env import EnvConfig

    if algo not in _ALGO_NAMES:
        raise ConfigError(f"algo must be one of {', '.join(repr(a) for a in _ALGO_NAMES)}, got {algo!r}")
    if not isinstance(env_config, EnvConfig):
        raise ConfigError(f"env_config must be an EnvConfig, got {type(env_config).__name__}")
    width, height = _check_size("width", width), _check_size("height", height)
    if not isinstance(trusted, bool):
        raise ConfigError(f"trusted must be True or False, got {trusted!r}")
    if activation is not None and activation not in get_args(Activation):
        raise ConfigError(f"activation must be 'tanh', 'relu' or None, got {activation!r}")
    sb3 = _require_sb3()
    path = Path(path)
    zf = _Zip(path)
    obs_space, act_space = _check_spaces(zf, env_config, width, height)
    if trusted:
        return _load_trusted(zf, sb3, algo, env_config, obs_space)
    _check_algo(zf, algo)
    pk = _policy_kwargs(zf)
    _check_policy_kwargs(zf, algo, pk)
    act = _activation(zf, algo, activation, pk)
    state = zf.policy_state()
    policy = _build_policy(zf, algo, state, obs_space, act_space, act)
    return SB3Agent(policy, algo, env_config, path=path, hyper=_hyper(zf.data, algo))


def _load_trusted(zf: _Zip, sb3: Any, algo: Algo, env_config: EnvConfig, obs_space: spaces.Space) -> SB3Agent:
    cls = getattr(sb3, _ALGO_NAMES[algo])
    try:
        model = cls.load(io.BytesIO(zf.raw), device="cpu")
    except GradbandError:
        raise
    except Exception as exc:  # SB3's loader on the user's (trusted) file: one line
        detail = " ".join(str(exc).split())[:300]
        raise _fail(
            zf.path, f"Stable-Baselines3 could not load it as {_ALGO_NAMES[algo]} ({type(exc).__name__}: {detail})"
        ) from None
    if model.observation_space != obs_space:
        raise _fail(zf.path, f"observation space {model.observation_space} does not match {obs_space!r}")
    hyper = _hyper({k: getattr(model, k) for k in HYPER_FIELDS[algo] if hasattr(model, k)}, algo)
    return SB3Agent(model.policy, algo, env_config, path=zf.path, hyper=hyper)


# -- retraining ------------------------------------------------------------------------------
#: The SB3 constructor arguments :func:`retrain_sb3` takes from the model's file (or the trusted
#: model), with their ranges; each is used only where the file holds it as a plain finite number
#: in range (schedules are pickled, and never read: SB3's default then applies).
HYPER_FIELDS: dict[str, dict[str, tuple[type, float, float]]] = {
    "ppo": {
        "learning_rate": (float, 0.0, 1.0),
        "n_steps": (int, 1, 1 << 16),
        "batch_size": (int, 1, 1 << 20),
        "n_epochs": (int, 1, 1000),
        "gamma": (float, 0.0, 1.0),
        "gae_lambda": (float, 0.0, 1.0),
        "ent_coef": (float, 0.0, 1e3),
        "vf_coef": (float, 0.0, 1e3),
        "max_grad_norm": (float, 0.0, 1e6),
        "n_envs": (int, 1, 4096),
    },
    "a2c": {
        "learning_rate": (float, 0.0, 1.0),
        "n_steps": (int, 1, 1 << 16),
        "gamma": (float, 0.0, 1.0),
        "gae_lambda": (float, 0.0, 1.0),
        "ent_coef": (float, 0.0, 1e3),
        "vf_coef": (float, 0.0, 1e3),
        "max_grad_norm": (float, 0.0, 1e6),
        "n_envs": (int, 1, 4096),
    },
    "dqn": {
        "learning_rate": (float, 0.0, 1.0),
        "buffer_size": (int, 1, 1 << 24),
        "learning_starts": (int, 0, 1 << 24),
        "batch_size": (int, 1, 1 << 20),
        "tau": (float, 0.0, 1.0),
        "gamma": (float, 0.0, 1.0),
        "gradient_steps": (int, 1, 1 << 16),
        "target_update_interval": (int, 1, 1 << 24),
        "exploration_final_eps": (float, 0.0, 1.0),
        "max_grad_norm": (float, 0.0, 1e6),
        "n_envs": (int, 1, 4096),
    },
}


def _hyper(data: Mapping[str, Any], algo: Algo) -> dict[str, float | int]:
    """The fields of :data:`HYPER_FIELDS` that ``data`` holds as plain numbers in range."""
    out: dict[str, float | int] = {}
    for name, (kind, lo, hi) in HYPER_FIELDS[algo].items():
        value = data.get(name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if kind is int and (not float(value).is_integer()):
            continue
        v = float(value)
        if not (np.isfinite(v) and lo <= v <= hi) or (name == "learning_rate" and v <= 0):
            continue
        out[name] = int(v) if kind is int else v
    return out


def retrain_sb3(agent: SB3Agent, maps: Any, budget: Any) -> tuple[SB3Agent, float, int, int, float]:
    """``agent`` trained further by SB3's own ``learn`` on ``maps`` (a new agent; ``agent`` is unchanged).

    The algorithm's class is built with the default ``MlpPolicy`` of the agent's architecture
    (``net_arch``, ``activation_fn`` of its policy), the hyper-parameters of ``agent.hyper``
    (else SB3's defaults) and the agent's weights, on a ``DummyVecEnv`` of
    :class:`~gradband.world.env.GridPathEnv` with ``budget.n_envs`` (else the model's own
    ``n_envs``, else 8) environments spread evenly over ``maps``. Deviations a fixed, small task
    needs, each for the reason given: PPO's ``batch_size`` becomes the rollout's size where it
    does not divide it (SB3 would warn and drop a truncated minibatch); DQN keeps exploring at
    its final epsilon (``exploration_initial_eps = exploration_final_eps``: re-exploring from 1.0
    would first unlearn the policy) and starts learning after one rollout. Every
    ``budget.eval_every`` rollouts the greedy policy plays every map (the stop rule of
    :class:`gradband.agents.retraining.RetrainBudget`); training stops when it solves all of
    them, or at ``budget.max_updates`` rollouts or ``budget.max_seconds``. Returns the agent
    with the best policy on the maps, its share of the maps solved, the rollouts, the
    environment steps and the seconds (what :func:`gradband.agents.retraining.retrain` reports).
    """
    import copy
    import time

    sb3 = _require_sb3()
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    from gradband.agents.evaluate import rollout
    from gradband.world.env import GridPathEnv

    maps = list(maps)
    env_config = agent.env_config
    hyper = dict(agent.hyper)
    own_envs = int(hyper.pop("n_envs", 8))
    n_envs = budget.n_envs if budget.n_envs is not None else own_envs
    per = -(-n_envs // len(maps))
    layout = [maps[j % len(maps)] for j in range(per * len(maps))]

    def make(gm: Any) -> Any:
        return lambda: GridPathEnv(gm, config=env_config)

    venv = DummyVecEnv([make(gm) for gm in layout])
    policy = agent.policy
    policy_kwargs: dict[str, Any] = {"net_arch": policy.net_arch, "activation_fn": policy.activation_fn}
    if agent.algo == "dqn":
        eps = float(hyper.get("exploration_final_eps", 0.05))
        hyper.update(exploration_initial_eps=eps, exploration_final_eps=eps)
        hyper.setdefault("learning_starts", 0)
        hyper["learning_starts"] = min(int(hyper["learning_starts"]), len(layout))
        steps_per_update = 4 * len(layout)  # SB3's default train_freq: 4 steps of every environment
    else:
        n_steps = int(hyper.get("n_steps", 2048 if agent.algo == "ppo" else 5))
        hyper["n_steps"] = n_steps
        steps_per_update = n_steps * len(layout)
        if agent.algo == "ppo":
            batch = int(hyper.get("batch_size", 64))
            if batch > steps_per_update or steps_per_update % batch:
                batch = steps_per_update  # not in SB3: one minibatch rather than a ragged last one
            hyper["batch_size"] = batch
    cls = getattr(sb3, _ALGO_NAMES[agent.algo])
    model = cls("MlpPolicy", venv, policy_kwargs=policy_kwargs, seed=budget.seed, device="cpu", verbose=0, **hyper)
    model.policy.load_state_dict(policy.state_dict())
    shortest = np.array([gm.shortest_path_length(env_config.connectivity) for gm in maps])

    def score() -> float:
        res = rollout(SB3Agent(model.policy, agent.algo, env_config), maps, env_config)
        return float(np.mean(res.reached & (res.total_time <= budget.path_ratio * shortest)))

    t0 = time.perf_counter()
    state: dict[str, Any] = {
        "best": -1.0 if budget.min_updates else score(),  # with min_updates the start is never returned
        "updates": 0,
        "stop": False,
        "best_state": copy.deepcopy(model.policy.state_dict()),
    }

    def keep_best() -> float:
        """Score the current policy; keep its weights when it is the best so far."""
        s = score()
        if s > state["best"]:
            state["best"], state["best_state"] = s, copy.deepcopy(model.policy.state_dict())
        return s

    class _Stop(BaseCallback):  # type: ignore[misc]
        """Counts rollouts, checks the stop rule every eval_every of them, and the wall clock."""

        def _on_step(self) -> bool:
            return not state["stop"] and time.perf_counter() - t0 < budget.max_seconds

        def _on_rollout_end(self) -> None:
            state["updates"] += 1

        def _on_rollout_start(self) -> None:
            n = state["updates"]
            if n and n >= budget.min_updates and (n % budget.eval_every == 0 or n == budget.min_updates):
                state["stop"] = keep_best() >= 1.0
            state["stop"] = state["stop"] or n >= budget.max_updates

    if state["best"] < 1.0:  # always with min_updates (best -1)
        model.learn(total_timesteps=(budget.max_updates + 1) * steps_per_update, callback=_Stop())
        keep_best()
    seconds = time.perf_counter() - t0
    out = copy.deepcopy(policy)
    out.load_state_dict(state["best_state"])
    new = SB3Agent(out, agent.algo, env_config, hyper=agent.hyper)
    return new, max(float(state["best"]), 0.0), int(state["updates"]), int(model.num_timesteps), seconds
