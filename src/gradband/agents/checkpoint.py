"""Agent checkpoints: safetensors weights plus JSON metadata, never pickle.

A checkpoint is a directory holding a stack of ``n >= 1`` independent networks (one
:class:`~gradband.agents.models.ActorCritic` with ``n_models = n``) and the ``n`` maps they were
trained on (network ``i`` belongs to map ``i``)::

    ckpt/
      weights.safetensors   the stacked parameters (safetensors.torch.save_file), with a small
                            string metadata dict (format name and version, n_models)
      checkpoint.json       format name and version, gradband / torch versions, the model,
                            environment and training configs, the maps (name, digest, start,
                            goal, rows), the SHA-256 of weights.safetensors, an optional report
                            and an optional ``extra`` dict

The loaded model carries its settings: ``model.config`` (ModelConfig) and ``model.env_config``
(EnvConfig), so that the calls it is given to use them by default
(:func:`gradband.agents.models.agent_env_config`); :func:`save_checkpoint` writes the model's own
``env_config`` unless given one (which must then agree). Both configs are required keys of
``checkpoint.json`` since the format's first version; a ``checkpoint.json`` without
``env_config`` (written by other code) loads only with the settings given explicitly
(``load_checkpoint(..., env_config=...)``): the model_config fixes the observation preset and
the moves, not the rewards, shaping or T_max.

Nothing is ever unpickled: the weights are read with ``safetensors.torch.load`` and the
metadata with :func:`json.loads`, so loading a checkpoint from an untrusted source cannot run
code. Every problem found while loading raises :class:`~gradband.errors.CheckpointError` with a
one-line message naming the file and the problem: missing files, invalid JSON, another format or
version, a truncated or corrupted weights file, a SHA-256 mismatch (weights changed after the
save), tensors missing, extra or of the wrong shape for the model config, unknown config keys, a
map whose rows do not reproduce its digest, or (with ``expect_maps``) maps other than those
expected.

Loading is also safe against hostile files (a tampered checkpoint with a recomputed SHA-256):
both files are read by :func:`gradband.files.read_file_bytes` (regular files only, never a
device or a pipe; ``checkpoint.json`` at most :data:`META_LIMIT` bytes, nested at most
:data:`gradband.files.JSON_MAX_DEPTH` deep, no NaN / Infinity); every number of the model,
environment and training configs is checked to be finite and in range (``_RANGES``: e.g. at
most :data:`MAX_HIDDEN` hidden units, ``max_steps`` at most :data:`MAX_STEPS`) before a config is
built; the parameter shapes the model config needs are computed on PyTorch's ``meta`` device
(no memory) and the weights file is read with a cap of what they need; its safetensors header
(at most :data:`WEIGHTS_HEADER_LIMIT` bytes) is checked -- dtypes :data:`WEIGHT_DTYPES` only,
offsets matching the shapes -- and its names and shapes compared with the model's before any
tensor is read or any model built; tensors holding NaN or infinities are refused.

The bytes written depend only on the tensors and the metadata: the safetensors header and
``checkpoint.json`` have sorted keys. The directory and both files get the permissions of any
directory or file the user creates (the umask applies).

Saving is atomic: both files are written (and fsynced) into a temporary sibling directory,
which then takes the place of the target. An existing checkpoint at the target is replaced only
once the new one is complete — by an atomic directory exchange (Linux ``renameat2``
``RENAME_EXCHANGE``) where available, otherwise by moving the old checkpoint aside, moving the
new one in and deleting the old. A process killed during a save may leave a ``.NAME.tmp-*``
sibling behind but never a half-written checkpoint at the target path.
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import json
import math
import os
import secrets
import shutil
import sys
import tempfile
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Union

import numpy as np
import safetensors
import safetensors.torch
import torch

from gradband.agents.config import (
    MAX_ENVS_PER_MAP,
    MAX_FOURIER_FEATURES,
    MAX_HIDDEN,
    MAX_ROLLOUT_STEPS,
    MAX_SEED,
    MAX_UPDATES,
    ModelConfig,
)
from gradband.agents.models import ActorCritic, agent_env_config, env_conflict, model_env_mismatch
from gradband.atomic import naming
from gradband.errors import CheckpointError, ConfigError, MapError
from gradband.files import MiB, parse_json, read_file_bytes, read_json
from gradband.limits import MAX_MAGNITUDE, MAX_STEPS
from gradband.world.env import EnvConfig
from gradband.world.maps import FREE, GOAL, MAX_SIZE, OBSTACLE, START, GridMap

if TYPE_CHECKING:
    from gradband.agents.config import TrainConfig

FORMAT_NAME = "gradband-checkpoint"
FORMAT_VERSION = 1
WEIGHTS_FILE = "weights.safetensors"
META_FILE = "checkpoint.json"

#: Cap on ``checkpoint.json`` (its maps' rows are most of it: a 100 x 100 map is about 10 KiB,
#: a 1024 x 1024 one about 1 MiB).
META_LIMIT = 64 * MiB
#: Cap on the JSON header of ``weights.safetensors`` (the toolkit's are under 1 KiB).
WEIGHTS_HEADER_LIMIT = 1 * MiB
#: The weights file is capped at what the model_config and n_models in ``checkpoint.json`` need:
#: 8 + WEIGHTS_HEADER_LIMIT + (number of parameters) x (the largest dtype's size, 8 bytes).
#: Tensor dtypes a checkpoint may hold (safetensors codes): what the toolkit writes.
WEIGHT_DTYPES: dict[str, torch.dtype] = {"F32": torch.float32, "F64": torch.float64}
_DTYPE_CODES = {dtype: code for code, dtype in WEIGHT_DTYPES.items()}
_DTYPE_SIZE = {"F32": 4, "F64": 8}

# The bounds are the settings dataclasses' own (their __post_init__ checks the same ranges):
# gradband.limits (MAX_STEPS, MAX_MAGNITUDE) and gradband.agents.config (MAX_HIDDEN, ...).
_INF = math.inf
# (section, key) -> (low, high, low_open, high_open) for the numbers of a checkpoint's configs,
# checked on the JSON values before a config is built. None passes where the type allows it.
_RANGES: dict[tuple[str, str], tuple[float, float, bool, bool]] = {
    ("model_config", "height"): (1, MAX_SIZE, False, False),
    ("model_config", "width"): (1, MAX_SIZE, False, False),
    ("model_config", "n_actions"): (4, 8, False, False),
    ("model_config", "hidden"): (1, MAX_HIDDEN, False, False),
    ("model_config", "fourier_features"): (1, MAX_FOURIER_FEATURES, False, False),
    ("model_config", "value_scale"): (0.0, MAX_MAGNITUDE, True, False),
    ("env_config", "step_cost"): (-MAX_MAGNITUDE, MAX_MAGNITUDE, False, False),
    ("env_config", "collision_penalty"): (-MAX_MAGNITUDE, MAX_MAGNITUDE, False, False),
    ("env_config", "goal_reward"): (-MAX_MAGNITUDE, MAX_MAGNITUDE, False, False),
    ("env_config", "shaping_scale"): (-MAX_MAGNITUDE, MAX_MAGNITUDE, False, False),
    ("env_config", "shaping_gamma"): (0.0, 1.0, True, False),
    ("env_config", "max_steps"): (1, MAX_STEPS, False, False),
    ("train_config", "n_envs"): (1, MAX_ENVS_PER_MAP, False, False),
    ("train_config", "area_per_env_block"): (1, MAX_SIZE * MAX_SIZE, False, False),
    ("train_config", "n_steps"): (1, MAX_ROLLOUT_STEPS, False, False),
    ("train_config", "gamma"): (0.0, 1.0, True, False),
    ("train_config", "lr"): (0.0, MAX_MAGNITUDE, True, False),
    ("train_config", "entropy_coef"): (0.0, MAX_MAGNITUDE, False, False),
    ("train_config", "value_coef"): (0.0, MAX_MAGNITUDE, False, False),
    ("train_config", "max_grad_norm"): (0.0, MAX_MAGNITUDE, True, False),
    ("train_config", "explore_start_prob"): (0.0, 1.0, False, False),
    ("train_config", "episode_horizon"): (1, MAX_STEPS, False, False),
    ("train_config", "tail_max_envs"): (1, MAX_ENVS_PER_MAP, False, False),
    ("train_config", "eval_every"): (1, MAX_UPDATES, False, False),
    ("train_config", "path_ratio"): (1.0, MAX_MAGNITUDE, False, False),
    ("train_config", "max_updates"): (1, MAX_UPDATES, False, False),
    ("train_config", "max_seconds"): (0.0, _INF, True, False),
    ("train_config", "seed"): (0, MAX_SEED, False, False),
}
_CHOICES: dict[tuple[str, str], tuple[int, ...]] = {
    ("model_config", "n_actions"): (4, 8),
    ("env_config", "connectivity"): (4, 8),
}

_TOP_KEYS = (
    "format",
    "format_version",
    "gradband_version",
    "torch_version",
    "n_models",
    "model_config",
    "env_config",
    "train_config",
    "maps",
    "weights_sha256",
    "report",
    "extra",
)
_MAP_KEYS = ("name", "digest", "height", "width", "start", "goal", "rows")


@dataclass
class Checkpoint:
    """A loaded checkpoint: the networks, the maps they were trained on, and the configs."""

    model: ActorCritic
    """The stack of ``len(maps)`` networks (on the CPU, in eval mode)."""
    maps: list[GridMap]
    """Map ``i`` is the map network ``i`` was trained on."""
    env_config: EnvConfig
    """The environment settings the networks were trained in (``model.env_config`` too)."""
    train_config: TrainConfig | None
    report: dict | None
    """What training reported (JSON data), if saved."""
    extra: dict
    """Free-form JSON data stored with the checkpoint."""
    path: Path
    """The checkpoint directory."""

    @property
    def model_config(self) -> ModelConfig:
        return self.model.config

    @property
    def digests(self) -> list[str]:
        """The maps' digests, in network order."""
        return [gm.digest() for gm in self.maps]


# ---------------------------------------------------------------------------------------------
# Saving
# ---------------------------------------------------------------------------------------------
def _json_default(obj: object) -> object:
    """JSON encoder hook: NumPy scalars and arrays, tuples of them, paths."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _to_json_data(value: object, label: str) -> Any:
    """``value`` as plain JSON data (a round trip through the encoder), or ConfigError."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    try:
        return json.loads(json.dumps(value, default=_json_default, allow_nan=False))
    except (TypeError, ValueError) as exc:
        raise ConfigError(
            f"checkpoint {label} must be JSON data with finite numbers (use null for inf / nan): {exc}"
        ) from None


def _check_consistent(mc: ModelConfig, n_models: int, maps: Sequence[GridMap], env: EnvConfig) -> str | None:
    """Why the model, maps and environment config do not fit together (None if they do)."""
    if len(maps) != n_models:
        return f"{len(maps)} map(s) for a stack of {n_models} network(s)"
    for i, gm in enumerate(maps):
        if gm.shape != (mc.height, mc.width):
            return (
                f"map {i} ({gm.name or gm.digest()[:12]}) is {gm.width} x {gm.height}, "
                f"the model {mc.width} x {mc.height}"
            )
    if mc.n_actions != env.n_actions:
        return f"model has {mc.n_actions} actions, env_config connectivity {env.connectivity}"
    if mc.perceptive != (env.observation == "perceptive"):
        return f"model perceptive={mc.perceptive} but env_config observation={env.observation!r}"
    return None


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _rename_exchange(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux renameat2); False where unsupported."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def _replace_dir(new: Path, target: Path) -> None:
    """Put the complete directory ``new`` at ``target``, replacing what is there."""
    if not target.exists():
        os.rename(new, target)
        return
    if _rename_exchange(new, target):
        shutil.rmtree(new)  # now holds the old checkpoint
        return
    # Fallback: move the old checkpoint aside, the new one in, then delete the old one. A kill
    # between the two renames leaves no checkpoint at the target (the old one is in .NAME.old-*),
    # never a half-written one.
    old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.old-"))
    os.rmdir(old)
    os.rename(target, old)
    try:
        os.rename(new, target)
    except BaseException:
        os.rename(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _make_temp_dir(parent: Path, prefix: str) -> Path:
    """A new, empty directory ``parent/prefix<random>`` with the permissions of any directory
    the user creates (0777 less the umask; ``tempfile.mkdtemp`` makes them 0700)."""
    for _ in range(100):
        path = parent / f"{prefix}{secrets.token_hex(6)}"
        try:
            os.mkdir(path, 0o777)
        except FileExistsError:
            continue
        return path
    raise FileExistsError(f"{parent}: no free temporary name {prefix}*")


def write_checkpoint_dir(
    target: Path,
    tensors: dict[str, torch.Tensor],
    st_meta: dict[str, str],
    weights_file: str,
    meta_file: str,
    document: Callable[[str], str],
) -> Path:
    """Write a checkpoint directory atomically: ``tensors`` as safetensors (header metadata
    ``st_meta``) to ``weights_file`` and ``document(sha256 of the weights)`` to ``meta_file``, in a
    temporary sibling directory, fsynced, then renamed onto ``target`` (nothing half-written
    stays on an error or a kill); returns ``target``. Used by :func:`save_checkpoint` and
    :func:`gradband.agents.generalist.save_generalist`."""
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = _make_temp_dir(target.parent, f".{target.name}.tmp-")
    try:
        weights = tmp / weights_file
        with naming(target / weights_file):
            _write_weights(tensors, weights, metadata=st_meta)
        text = document(hashlib.sha256(weights.read_bytes()).hexdigest())
        with naming(target / meta_file), open(tmp / meta_file, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        _fsync_dir(tmp)
        _replace_dir(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _fsync_dir(target.parent)
    return target


def _write_weights(
    tensors: Mapping[str, torch.Tensor], filename: str | os.PathLike[str], metadata: Mapping[str, str]
) -> None:
    """Write ``tensors`` (float32 / float64, on the CPU) as a safetensors file, byte for byte
    the same for the same tensors and metadata: the JSON header has sorted keys and no spaces
    (padded with spaces to a multiple of 8 bytes, as the format allows), the tensors follow in
    name order, little-endian. (``safetensors.torch.save_file`` writes its metadata in a
    different order in every process.) The file is created with the permissions of any file the
    user creates (0666 less the umask), written and fsynced."""
    header: dict[str, Any] = {"__metadata__": {str(k): str(v) for k, v in metadata.items()}}
    arrays = []
    offset = 0
    for name in sorted(tensors):
        t = tensors[name].detach().to("cpu").contiguous()
        arr = t.numpy()
        arr = np.ascontiguousarray(arr, dtype=arr.dtype.newbyteorder("<"))
        header[name] = {
            "dtype": _DTYPE_CODES[t.dtype],
            "shape": list(t.shape),
            "data_offsets": [offset, offset + arr.nbytes],
        }
        offset += arr.nbytes
        arrays.append(arr)
    head = json.dumps(header, sort_keys=True, separators=(",", ":")).encode("utf-8")
    head += b" " * (-len(head) % 8)
    fd = os.open(filename, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
    with os.fdopen(fd, "wb") as fh:
        fh.write(len(head).to_bytes(8, "little"))
        fh.write(head)
        for arr in arrays:
            fh.write(arr.tobytes())
        fh.flush()
        os.fsync(fh.fileno())


def save_checkpoint(
    directory: str | os.PathLike[str],
    model: ActorCritic,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    train_config: TrainConfig | None = None,
    report: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``model`` (a stack of ``len(maps)`` networks) and its maps atomically to ``directory``.

    Args:
        directory: the checkpoint directory; an existing checkpoint there is replaced (only
            after the new one is complete). Anything else there (a file, a non-empty directory
            without ``checkpoint.json``) is refused with CheckpointError.
        model: the networks; network ``i`` was trained on ``maps[i]``.
        maps: the maps, one per network, all of the model's size.
        env_config: the environment settings the networks were trained in; default (None) the
            ones the model carries (:attr:`ActorCritic.env_config`), required for a bare network;
            one that differs from the model's is refused (ConfigError naming the field).
        train_config: the training settings used (may be None).
        report: optional JSON data, e.g. per-map solved / path length; NumPy values are
            converted, a dataclass (such as a TrainReport) is stored as its fields.
        extra: optional free-form JSON data.

    Returns the checkpoint directory. Raises ConfigError when the arguments do not fit together
    (number of maps, map size, actions, observation preset) or are not JSON data.
    """
    from gradband._version import __version__

    target = Path(directory)
    maps = list(maps)
    if not isinstance(model, ActorCritic):
        raise ConfigError(f"model must be an ActorCritic, got {type(model).__name__}")
    if not maps:
        raise ConfigError("a checkpoint needs at least one map")
    if not all(isinstance(gm, GridMap) for gm in maps):
        raise ConfigError("maps must be GridMap objects")
    if len(maps) != model.n_models:
        raise ConfigError(f"{len(maps)} map(s) for a stack of {model.n_models} network(s)")
    if env_config is None and model.env_config is None:
        raise ConfigError("the model carries no environment settings (a bare network): pass env_config")
    env_config = agent_env_config(model, env_config)
    problem = _check_consistent(model.config, model.n_models, maps, env_config)
    if problem:
        raise ConfigError(problem)
    if target.exists():
        if not target.is_dir():
            raise CheckpointError(f"{target}: exists and is not a directory; not replacing it")
        if any(target.iterdir()) and not (target / META_FILE).is_file():
            raise CheckpointError(f"{target}: exists, is not empty and holds no {META_FILE}; not replacing it")

    tensors = {name: p.detach().to("cpu").contiguous().clone() for name, p in model.named_parameters()}
    bad_dtypes = sorted({str(t.dtype) for t in tensors.values() if t.dtype not in _DTYPE_CODES})
    if bad_dtypes:
        raise ConfigError(f"checkpoint weights must be float32 or float64, the model has {', '.join(bad_dtypes)}")
    train_dict = None if train_config is None else _to_json_data(train_config.to_dict(), "train_config")
    report_data = None if report is None else _to_json_data(report, "report")
    if report_data is not None and not isinstance(report_data, dict):
        raise ConfigError(f"checkpoint report must be a dict, got {type(report).__name__}")
    extra_data = {} if extra is None else _to_json_data(extra, "extra")
    if not isinstance(extra_data, dict):
        raise ConfigError(f"checkpoint extra must be a dict, got {type(extra).__name__}")
    st_meta = {
        "format": FORMAT_NAME,
        "format_version": str(FORMAT_VERSION),
        "n_models": str(model.n_models),
        "gradband_version": __version__,
    }

    def document(sha: str) -> str:
        doc = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "gradband_version": __version__,
            "torch_version": torch.__version__,
            "n_models": model.n_models,
            "model_config": model.config.to_dict(),
            "env_config": dataclasses.asdict(env_config),
            "train_config": train_dict,
            "maps": [
                {
                    "name": gm.name,
                    "digest": gm.digest(),
                    "height": gm.height,
                    "width": gm.width,
                    "start": list(gm.start),
                    "goal": list(gm.goal),
                    "rows": gm.to_rows(),
                }
                for gm in maps
            ],
            "weights_sha256": sha,
            "report": report_data,
            "extra": extra_data,
        }
        return json.dumps(doc, indent=1, sort_keys=True, allow_nan=False, default=_json_default) + "\n"

    return write_checkpoint_dir(target, tensors, st_meta, WEIGHTS_FILE, META_FILE, document)


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------
def _one_line(text: object) -> str:
    return " ".join(str(text).split())


def _fail(path: Path, problem: str) -> CheckpointError:
    return CheckpointError(f"{path}: {_one_line(problem)}")


def _check_type(tp: Any, value: Any) -> tuple[bool, Any]:
    """Whether a JSON ``value`` fits the annotation ``tp``; the value converted (int -> float)."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return True, value
    if origin is Literal:
        args = typing.get_args(tp)
        return any(value == a and type(value) is type(a) for a in args), value
    if origin is Union or origin is types.UnionType:
        for arg in typing.get_args(tp):
            ok, conv = _check_type(arg, value)
            if ok:
                return True, conv
        return False, value
    if tp is type(None):
        return value is None, value
    if tp is bool:
        return isinstance(value, bool), value
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool), value
    if tp is float:
        if not isinstance(value, int | float) or isinstance(value, bool):
            return False, value
        try:
            return True, float(value)
        except OverflowError:  # an integer beyond the float range
            return False, value
    if tp is str:
        return isinstance(value, str), value
    return True, value


def _check_range(label: str, name: str, value: Any, path: Path) -> None:
    """Refuse a number of a checkpoint's config that is not finite or outside its range
    (``_RANGES``, ``_CHOICES``), before any config is built or used. Other types are left to
    the type check."""
    if not isinstance(value, int | float) or isinstance(value, bool):
        return
    where = f"{label}.{name}"
    if isinstance(value, float) and not math.isfinite(value):
        raise _fail(path, f"{where} must be a finite number, got {value!r}")
    choices = _CHOICES.get((label, name))
    if choices is not None and value not in choices:
        raise _fail(path, f"{where} must be one of {', '.join(map(str, choices))}, got {_shown(value)}")
    bounds = _RANGES.get((label, name))
    if bounds is None:
        return
    lo, hi, lo_open, hi_open = bounds
    below = value <= lo if lo_open else value < lo
    above = value >= hi if hi_open else value > hi
    if below or above:
        interval = f"{'(' if lo_open else '['}{_bound(lo)}, {_bound(hi)}{')' if hi_open else ']'}"
        raise _fail(path, f"{where} is {_shown(value)}, outside {interval}")


def _bound(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _shown(value: Any) -> str:
    """``repr(value)`` cut to a short one-line excerpt (a hostile value may be huge)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**30:
        return f"an integer of {len(str(abs(value)))} digits"
    text = " ".join(repr(value).split())
    return text if len(text) <= 60 else text[:57] + "..."


def _build_config(cls: type, data: Any, label: str, path: Path, special: Mapping[str, Any] | None = None) -> Any:
    """A config dataclass from its JSON dict: unknown keys and wrong types are errors; keys
    missing from the file take the dataclass default (None for a missing required one)."""
    if not isinstance(data, dict):
        raise _fail(path, f"{label} must be an object, got {type(data).__name__}")
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise _fail(path, f"unknown key(s) in {label}: {', '.join(map(repr, unknown))}")
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        _check_range(label, name, value, path)
        if special and name in special:
            value = special[name](value)
        ok, conv = _check_type(hints.get(name, Any), value)
        if not ok:
            raise _fail(path, f"{label}.{name} has the wrong type or value: {_shown(value)}")
        kwargs[name] = conv
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:  # ConfigError is a ValueError
        raise _fail(path, f"invalid {label}: {exc}") from None


def _rows_to_map(rows: list[str], name: str) -> GridMap:
    """A map from text rows, without parse_rows' solvability requirement (a trained-on map may
    be a perturbed one whose destination is cut off)."""
    if not rows or not rows[0]:
        raise MapError("empty map")
    width = len(rows[0])
    if len(rows) > MAX_SIZE or width > MAX_SIZE:
        raise MapError(f"map size {width} x {len(rows)} outside 1..{MAX_SIZE}")
    obs = np.zeros((len(rows), width), dtype=np.bool_)
    starts, goals = [], []
    for y, row in enumerate(rows):
        if len(row) != width:
            raise MapError(f"row {y} has {len(row)} characters, expected {width}")
        for x, ch in enumerate(row):
            if ch == OBSTACLE:
                obs[y, x] = True
            elif ch == START:
                starts.append((x, y))
            elif ch == GOAL:
                goals.append((x, y))
            elif ch != FREE:
                raise MapError(f"row {y}: unknown symbol {ch!r}")
    if len(starts) != 1 or len(goals) != 1:
        raise MapError(f"{len(starts)} start and {len(goals)} destination symbols; expected one each")
    return GridMap(obs, starts[0], goals[0], name=name)


def _load_map(entry: Any, i: int, path: Path) -> GridMap:
    if not isinstance(entry, dict):
        raise _fail(path, f"maps[{i}] must be an object")
    unknown = sorted(set(entry) - set(_MAP_KEYS))
    if unknown:
        raise _fail(path, f"unknown key(s) in maps[{i}]: {', '.join(map(repr, unknown))}")
    missing = [k for k in _MAP_KEYS if k not in entry]
    if missing:
        raise _fail(path, f"maps[{i}] lacks {', '.join(missing)}")
    rows, name, digest = entry["rows"], entry["name"], entry["digest"]
    if not isinstance(rows, list) or not all(isinstance(r, str) for r in rows):
        raise _fail(path, f"maps[{i}].rows must be a list of strings")
    if not isinstance(name, str) or not isinstance(digest, str):
        raise _fail(path, f"maps[{i}].name and .digest must be strings")
    try:
        gm = _rows_to_map(rows, name)
    except MapError as exc:
        raise _fail(path, f"maps[{i}] ({name}): {exc}") from None
    for key, expect in (
        ("height", gm.height),
        ("width", gm.width),
        ("start", list(gm.start)),
        ("goal", list(gm.goal)),
    ):
        if entry[key] != expect:
            raise _fail(path, f"maps[{i}] ({name}): {key} is {entry[key]!r} but the rows give {expect!r}")
    if gm.digest() != digest:
        raise _fail(
            path,
            f"maps[{i}] ({name}): rows do not reproduce the stored digest {digest[:12]}... "
            f"(they give {gm.digest()[:12]}...); the map was edited",
        )
    return gm


def _map_label(gm: GridMap | str) -> str:
    if isinstance(gm, str):
        return gm[:12]
    return f"{gm.name} ({gm.digest()[:12]})" if gm.name else gm.digest()[:12]


def _check_expected(maps: list[GridMap], expect: Any, path: Path) -> None:
    if isinstance(expect, GridMap | str):
        expect = [expect]
    expect = list(expect)
    if len(expect) != len(maps):
        raise _fail(path, f"checkpoint holds {len(maps)} map(s), expected {len(expect)}")
    for i, (have, want) in enumerate(zip(maps, expect, strict=True)):
        want_digest = want if isinstance(want, str) else want.digest()
        if have.digest() != want_digest:
            where = f" (network {i})" if len(maps) > 1 else ""
            raise _fail(path, f"checkpoint was trained on map {_map_label(have)}, not {_map_label(want)}{where}")


@dataclass(frozen=True)
class _TensorInfo:
    """One tensor entry of a safetensors header, checked."""

    dtype: str
    shape: tuple[int, ...]
    begin: int
    end: int


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


def _read_weights_header(data: bytes, path: Path) -> tuple[dict[str, _TensorInfo], dict[str, str]]:
    """The tensors and string metadata of the safetensors file ``data``, checked before any
    tensor is read: a header of at most WEIGHTS_HEADER_LIMIT bytes, JSON nested at most a few
    levels, entries of the form ``{"dtype", "shape", "data_offsets"}`` with a dtype of
    WEIGHT_DTYPES, offsets that match the shapes and tile the data exactly."""
    if len(data) < 8:
        raise _fail(path, f"truncated: {len(data)} bytes, shorter than the safetensors header")
    n = int.from_bytes(data[:8], "little")
    if n > WEIGHTS_HEADER_LIMIT:
        raise _fail(
            path,
            f"not a checkpoint's safetensors file: header of {n:,} bytes, more than the limit of "
            f"{WEIGHTS_HEADER_LIMIT:,}",
        )
    if 8 + n > len(data):
        raise _fail(path, f"truncated or not a safetensors file: header of {n} bytes in a {len(data)}-byte file")
    header = parse_json(data[8 : 8 + n], f"{path}: corrupted safetensors header", error=CheckpointError, max_depth=4)
    if not isinstance(header, dict):
        raise _fail(path, "corrupted safetensors header")
    meta = header.pop("__metadata__", None)
    meta = {} if meta is None else meta
    if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
        raise _fail(path, "corrupted safetensors metadata")
    infos: dict[str, _TensorInfo] = {}
    for name, entry in header.items():
        if not isinstance(entry, dict) or set(entry) != {"dtype", "shape", "data_offsets"}:
            raise _fail(path, f"corrupted safetensors header: entry {_shown(name)} is not a tensor description")
        dtype, shape, offsets = entry["dtype"], entry["shape"], entry["data_offsets"]
        if dtype not in WEIGHT_DTYPES:
            allowed = " or ".join(WEIGHT_DTYPES)
            raise _fail(path, f"tensor {_shown(name)} has dtype {_shown(dtype)}; checkpoint weights are {allowed}")
        if not isinstance(shape, list) or len(shape) > 8 or not all(_is_count(d) for d in shape):
            raise _fail(path, f"corrupted safetensors header: tensor {_shown(name)} has shape {_shown(shape)}")
        if not (isinstance(offsets, list) and len(offsets) == 2 and all(_is_count(o) for o in offsets)):
            raise _fail(path, f"corrupted safetensors header: tensor {_shown(name)} has offsets {_shown(offsets)}")
        begin, end = offsets
        if end - begin != math.prod(shape) * _DTYPE_SIZE[dtype]:
            raise _fail(path, f"corrupted safetensors header: tensor {_shown(name)}'s offsets do not match its shape")
        infos[name] = _TensorInfo(dtype, tuple(shape), begin, end)
    position = 0
    for info in sorted(infos.values(), key=lambda i: (i.begin, i.end)):
        if info.begin != position:
            raise _fail(path, "corrupted safetensors file: tensor data overlaps or leaves gaps")
        position = info.end
    if position != len(data) - 8 - n:
        raise _fail(
            path,
            f"truncated or corrupted safetensors file: the header describes {position:,} bytes of "
            f"tensor data, the file holds {len(data) - 8 - n:,}",
        )
    return infos, meta


@dataclass(frozen=True)
class _Contents:
    """What ``checkpoint.json`` holds besides the configs, checked."""

    n_models: int
    maps: list[GridMap]
    report: dict | None
    extra: dict
    weights_sha256: str


def _read_metadata(meta_path: Path) -> dict[str, Any]:
    """``checkpoint.json`` as a JSON object of this format and version, with no unknown and no
    missing top-level key (the values are checked by the functions below)."""
    if not os.path.lexists(meta_path):
        raise _fail(meta_path, "missing metadata file")
    doc = read_json(meta_path, limit=META_LIMIT, error=CheckpointError, what="a checkpoint metadata file")
    if not isinstance(doc, dict):
        raise _fail(meta_path, "expected a JSON object")
    if doc.get("format") != FORMAT_NAME:
        raise _fail(meta_path, f"format is {doc.get('format')!r}, expected {FORMAT_NAME!r}")
    version = doc.get("format_version")
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise _fail(meta_path, f"format version {version!r} is not supported (this gradband reads {FORMAT_VERSION})")
    unknown = sorted(set(doc) - set(_TOP_KEYS))
    if unknown:
        raise _fail(meta_path, f"unknown key(s): {', '.join(map(repr, unknown))}")
    # env_config may be missing (a checkpoint.json written by hand or by other code): the caller
    # then passes it (load_checkpoint's env_config).
    required = ("n_models", "model_config", "maps", "weights_sha256")
    missing = [k for k in required if k not in doc]
    if missing:
        raise _fail(meta_path, f"missing key(s): {', '.join(missing)}")
    return doc


def _build_configs(
    doc: Mapping[str, Any], meta_path: Path, given_env: EnvConfig | None = None
) -> tuple[ModelConfig, EnvConfig, TrainConfig | None]:
    """The model, environment and (if saved) training configs of the metadata ``doc``; the
    environment's is ``given_env`` where the file holds none (else it must agree with it)."""
    from gradband.agents.config import TrainConfig

    mc: ModelConfig = _build_config(ModelConfig, doc["model_config"], "model_config", meta_path)
    if "env_config" in doc:
        env: EnvConfig = _build_config(EnvConfig, doc["env_config"], "env_config", meta_path)
        problem = None if given_env is None else env_conflict(env, given_env)
    elif given_env is None:
        raise _fail(
            meta_path,
            "holds no env_config (the environment settings the networks were trained in); "
            "pass them (load_checkpoint(..., env_config=...))",
        )
    else:
        env = given_env
        problem = model_env_mismatch(mc, env)
    if problem:
        raise ConfigError(f"{meta_path}: {problem}")
    tc_data = doc.get("train_config")
    tc = None
    if tc_data is not None:
        tc = _build_config(
            TrainConfig,
            tc_data,
            "train_config",
            meta_path,
            special={"max_seconds": lambda v: math.inf if v is None else v},
        )
    return mc, env, tc


def _check_contents(
    doc: Mapping[str, Any],
    mc: ModelConfig,
    env: EnvConfig,
    meta_path: Path,
    expect_maps: Sequence[GridMap | str] | GridMap | None,
) -> _Contents:
    """The network count, maps (each reproducing its digest, fitting the configs and, if given,
    ``expect_maps``), report, extra data and weights digest of the metadata ``doc``."""
    n_models = doc["n_models"]
    if not isinstance(n_models, int) or isinstance(n_models, bool) or n_models < 1:
        raise _fail(meta_path, f"n_models must be a positive integer, got {n_models!r}")
    maps_data = doc["maps"]
    if not isinstance(maps_data, list):
        raise _fail(meta_path, "maps must be a list")
    maps = [_load_map(entry, i, meta_path) for i, entry in enumerate(maps_data)]
    problem = _check_consistent(mc, n_models, maps, env)
    if problem:
        raise _fail(meta_path, problem)
    report, extra = doc.get("report"), doc.get("extra", {})
    if report is not None and not isinstance(report, dict):
        raise _fail(meta_path, "report must be an object or null")
    if extra is None:
        extra = {}
    if not isinstance(extra, dict):
        raise _fail(meta_path, "extra must be an object")
    sha = doc["weights_sha256"]
    if not isinstance(sha, str):
        raise _fail(meta_path, "weights_sha256 must be a string")
    if expect_maps is not None:
        _check_expected(maps, expect_maps, meta_path)
    return _Contents(n_models=n_models, maps=maps, report=report, extra=extra, weights_sha256=sha)


def _expected_shapes(mc: ModelConfig, n_models: int, meta_path: Path) -> dict[str, tuple[int, ...]]:
    """The parameter shapes of a stack of ``n_models`` networks of config ``mc``, from the
    model's own constructor run on PyTorch's ``meta`` device (shapes only, no memory), so a
    huge config costs nothing before it is checked against the weights."""
    try:
        with torch.device("meta"):
            model = ActorCritic(mc, n_models=n_models)
    except (RuntimeError, ValueError, TypeError, NotImplementedError) as exc:
        raise _fail(meta_path, f"cannot build the model from model_config: {exc}") from None
    return {name: tuple(p.shape) for name, p in model.named_parameters()}


def _load_weights(
    weights_path: Path, sha: str, n_models: int, expected: Mapping[str, tuple[int, ...]]
) -> dict[str, torch.Tensor]:
    """The tensors of ``weights.safetensors``: read with a cap of what the ``expected``
    parameter shapes need, checked against the SHA-256 ``sha`` recorded in the metadata, the
    file's own safetensors metadata (format, ``n_models``), and its header (dtypes, offsets,
    exactly the ``expected`` names and shapes) before any tensor is read, then for finite
    values."""
    if not os.path.lexists(weights_path):
        raise _fail(weights_path, "missing weights file")
    n_params = sum(math.prod(shape) for shape in expected.values())
    limit = 8 + WEIGHTS_HEADER_LIMIT + n_params * max(_DTYPE_SIZE.values())
    data = read_file_bytes(weights_path, limit=limit, error=CheckpointError, what="this checkpoint's weights file")
    infos, st_meta = _read_weights_header(data, weights_path)
    actual = hashlib.sha256(data).hexdigest()
    if actual != sha.lower():
        raise _fail(
            weights_path,
            f"SHA-256 mismatch: file has {actual[:16]}..., {META_FILE} records {sha[:16]}...; "
            "the weights were modified after saving",
        )
    if st_meta.get("format") != FORMAT_NAME:
        raise _fail(weights_path, f"safetensors metadata format is {st_meta.get('format')!r}, expected {FORMAT_NAME!r}")
    if st_meta.get("n_models") not in (None, str(n_models)):
        raise _fail(weights_path, f"holds {st_meta.get('n_models')} network(s), {META_FILE} says {n_models}")
    missing_t = sorted(set(expected) - set(infos))
    extra_t = sorted(set(infos) - set(expected))
    if missing_t:
        raise _fail(weights_path, f"missing tensor(s) {', '.join(missing_t)} for the model_config in {META_FILE}")
    if extra_t:
        shown = ", ".join(_shown(t)[1:-1] for t in extra_t[:5]) + (", ..." if len(extra_t) > 5 else "")
        raise _fail(weights_path, f"unexpected tensor(s) {shown} for the model_config in {META_FILE}")
    dtypes = sorted({info.dtype for info in infos.values()})
    if len(dtypes) != 1:
        raise _fail(weights_path, f"tensors must share one floating dtype, got {dtypes}")
    for name, shape in expected.items():
        if infos[name].shape != shape:
            raise _fail(
                weights_path,
                f"tensor {name!r} has shape {infos[name].shape}, but the model_config in "
                f"{META_FILE} (n_models={n_models}) needs {shape}",
            )
    try:
        tensors = safetensors.torch.load(data)
    except Exception as exc:  # SafetensorError and whatever the deserialiser raises
        raise _fail(weights_path, f"truncated or corrupted safetensors file ({exc})") from None
    for name in sorted(tensors):
        bad = int((~torch.isfinite(tensors[name])).sum())
        if bad:
            raise _fail(weights_path, f"tensor {name!r} holds {bad} non-finite value(s) (NaN or infinity)")
    return tensors


def _build_model(
    mc: ModelConfig, n_models: int, tensors: Mapping[str, torch.Tensor], meta_path: Path, weights_path: Path
) -> ActorCritic:
    """The stack of ``n_models`` networks of config ``mc`` holding ``tensors`` (exactly its
    parameters, already checked by name, shape and dtype), on the CPU in eval mode."""
    try:
        model = ActorCritic(mc, n_models=n_models)
    except (RuntimeError, ValueError, TypeError) as exc:
        raise _fail(meta_path, f"cannot build the model from model_config: {exc}") from None
    params = dict(model.named_parameters())
    if set(params) != set(tensors) or any(tuple(tensors[k].shape) != tuple(p.shape) for k, p in params.items()):
        raise _fail(weights_path, f"tensors do not fit the model built from the model_config in {META_FILE}")
    dtype = next(iter(tensors.values())).dtype
    if dtype != next(iter(params.values())).dtype:
        model = model.to(dtype)
        params = dict(model.named_parameters())
    with torch.no_grad():
        for name, p in params.items():
            p.copy_(tensors[name])
    model.eval()
    return model


def load_checkpoint(
    directory: str | os.PathLike[str],
    *,
    expect_maps: Sequence[GridMap | str] | GridMap | None = None,
    env_config: EnvConfig | None = None,
) -> Checkpoint:
    """Load a checkpoint written by :func:`save_checkpoint`, checking everything (module doc).

    Args:
        directory: the checkpoint directory.
        expect_maps: if given, the maps (or their digests) the networks must have been trained
            on, in network order; a mismatch raises "checkpoint was trained on map X, not Y".
        env_config: the environment settings, needed only where ``checkpoint.json`` holds none
            (it must then fit the model_config); otherwise it must equal the saved ones
            (ConfigError naming the first field that differs).

    Returns a :class:`Checkpoint` whose model is on the CPU in eval mode. Raises
    CheckpointError (one line, naming the file) for anything wrong. The metadata is checked in
    full before the weights are read.
    """
    root = Path(directory)
    if not root.exists():
        raise _fail(root, "no such checkpoint directory")
    if not root.is_dir():
        raise _fail(root, "not a checkpoint directory (a checkpoint is a directory)")
    meta_path, weights_path = root / META_FILE, root / WEIGHTS_FILE
    doc = _read_metadata(meta_path)
    mc, env, tc = _build_configs(doc, meta_path, env_config)
    contents = _check_contents(doc, mc, env, meta_path, expect_maps)
    if tc is not None and tc.envs_for(mc.height, mc.width) > MAX_ENVS_PER_MAP:
        raise _fail(
            meta_path,
            f"train_config gives {tc.envs_for(mc.height, mc.width):,} environments per map, more than {MAX_ENVS_PER_MAP:,}",
        )
    expected = _expected_shapes(mc, contents.n_models, meta_path)
    tensors = _load_weights(weights_path, contents.weights_sha256, contents.n_models, expected)
    model = _build_model(mc, contents.n_models, tensors, meta_path, weights_path)
    model.env_config = env  # checked against the model_config above (_check_contents)
    return Checkpoint(
        model=model,
        maps=contents.maps,
        env_config=env,
        train_config=tc,
        report=contents.report,
        extra=contents.extra,
        path=root,
    )


__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "META_FILE",
    "WEIGHTS_FILE",
    "Checkpoint",
    "load_checkpoint",
    "save_checkpoint",
]
