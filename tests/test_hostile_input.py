"""Hostile input: a corpus of bad maps and checkpoints, each through the command that reads it
(``gradband map check``, ``gradband eval --agent``, ``gradband attack --agent --map --out``):
exit status 2, one ``gradband: error:`` line naming the file, no traceback, nothing written,
bounded time. The cases that used to exhaust memory or hang (``/dev/zero``, named pipes, a
decompression bomb, a huge model config) run in a subprocess under an address-space limit and
a timeout, so a regression fails instead of eating the machine. Then property-based fuzzing of
the map parsers: a valid map or MapError, never another exception."""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import shutil
import socket
import stat
import struct
import subprocess
import sys
import tempfile
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import limited_run
from cli_helpers import CapSys, assert_one_line_error, run
from gradband.agents.checkpoint import (
    FORMAT_NAME,
    META_FILE,
    META_LIMIT,
    WEIGHTS_FILE,
    load_checkpoint,
    save_checkpoint,
)
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.models import ActorCritic
from gradband.errors import MapError
from gradband.files import MAP_TEXT_LIMIT, json_depth_exceeds, parse_json, read_file_bytes
from gradband.world.env import EnvConfig
from gradband.world.map_files import NPZ_LIMIT, load_json, load_npz, save_map
from gradband.world.maps import MAX_SIZE, GridMap, generate_random_map, parse_rows
from gradband.world.movingai import SCEN_LIMIT, load_movingai, load_scen, parse_movingai

SECONDS = 5.0  # every refusal here takes milliseconds; the bugs took 6 s or forever
HAS_DEV_ZERO = os.path.exists("/dev/zero") and hasattr(os, "mkfifo")
MiB = 1 << 20
FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


# ---------------------------------------------------------------------------------------------
# Fixtures and builders
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def agent(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """An (untrained) agent on an 8 x 8 map: the checkpoint ``ck`` and the map ``m.txt``."""
    root = tmp_path_factory.mktemp("hostile")
    gm = generate_random_map(8, 0.15, seed=3)
    model = ActorCritic(ModelConfig(8, 8), n_models=1, seed=0)
    save_checkpoint(root / "ck", model, [gm], EnvConfig(), TrainConfig())
    return {"root": root, "ck": root / "ck", "map": save_map(gm, root / "m.txt")}


def copy_agent(agent: dict[str, Path], dest: Path) -> Path:
    ck = dest / "ck"
    shutil.copytree(agent["ck"], ck)
    return ck


def read_meta(ck: Path) -> dict:  # type: ignore[type-arg]
    return json.loads((ck / META_FILE).read_text())


def write_meta(ck: Path, doc: dict, raw: dict[str, str] | None = None) -> None:  # type: ignore[type-arg]
    """Write ``doc`` as checkpoint.json; each ``"<marker>"`` string of ``raw`` is replaced by its
    raw JSON text (for what json.dumps cannot write: NaN at a chosen place, deep nesting)."""
    text = json.dumps(doc, indent=1)
    for marker, replacement in (raw or {}).items():
        text = text.replace(json.dumps(marker), replacement)
    (ck / META_FILE).write_text(text)


def edit_meta(fn: Callable[[dict], object], raw: dict[str, str] | None = None) -> Callable[[Path], None]:  # type: ignore[type-arg]
    def apply(ck: Path) -> None:
        doc = read_meta(ck)
        fn(doc)
        write_meta(ck, doc, raw)

    return apply


def put_weights(ck: Path, data: bytes) -> None:
    """Replace the weights by ``data`` and record its SHA-256 (a consistent, tampered checkpoint)."""
    (ck / WEIGHTS_FILE).write_bytes(data)
    doc = read_meta(ck)
    doc["weights_sha256"] = hashlib.sha256(data).hexdigest()
    write_meta(ck, doc)


def tensors_of(ck: Path) -> dict[str, torch.Tensor]:
    return safetensors.torch.load((ck / WEIGHTS_FILE).read_bytes())


ST_META = {"format": FORMAT_NAME, "n_models": "1"}


def st_bytes(header: dict, data: bytes = b"", tail: str = "") -> bytes:  # type: ignore[type-arg]
    """A safetensors file of ``header`` (raw JSON text ``tail`` inserted before its closing brace)."""
    text = json.dumps(header)
    if tail:
        text = text[:-1] + tail + "}"
    head = text.encode()
    return len(head).to_bytes(8, "little") + head + data


def weights_as(fn: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]]) -> Callable[[Path], None]:
    def apply(ck: Path) -> None:
        put_weights(ck, safetensors.torch.save(fn(tensors_of(ck)), metadata=ST_META))

    return apply


def _with_nan(tensors: dict[str, torch.Tensor], value: float) -> dict[str, torch.Tensor]:
    tensors["w_head"][0, 3, 1] = value
    return tensors


def _raw_weights(make: Callable[[dict[str, torch.Tensor]], bytes]) -> Callable[[Path], None]:
    def apply(ck: Path) -> None:
        put_weights(ck, make(tensors_of(ck)))

    return apply


def _header_of(tensors: dict[str, torch.Tensor]) -> tuple[dict, bytes]:  # type: ignore[type-arg]
    header: dict = {"__metadata__": ST_META}  # type: ignore[type-arg]
    blobs, offset = [], 0
    for name in sorted(tensors):
        raw = tensors[name].numpy().tobytes()
        header[name] = {"dtype": "F32", "shape": list(tensors[name].shape), "data_offsets": [offset, offset + len(raw)]}
        blobs.append(raw)
        offset += len(raw)
    return header, b"".join(blobs)


def _deep_header(tensors: dict[str, torch.Tensor]) -> bytes:
    header, data = _header_of(tensors)
    return st_bytes(header, data, tail=',"deep":' + "[" * 50_000 + "]" * 50_000)


def _overlapping(tensors: dict[str, torch.Tensor]) -> bytes:
    """Tensor 'emb' moved onto the bytes of 'b1' (both at offset 0)."""
    header, data = _header_of(tensors)
    begin, end = header["emb"]["data_offsets"]
    header["emb"]["data_offsets"] = [0, end - begin]
    return st_bytes(header, data)


def _sparse(path: Path, size: int) -> None:
    """``path`` as a file of ``size`` bytes that takes no disk space."""
    path.unlink(missing_ok=True)
    with path.open("wb") as fh:
        fh.truncate(size)


def _replace_by_directory(name: str) -> Callable[[Path], None]:
    def apply(ck: Path) -> None:
        (ck / name).unlink()
        (ck / name).mkdir()

    return apply


def _deflate(data: bytes) -> bytes:
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    return c.compress(data) + c.flush()


def zip_bytes(members: list[tuple[str, bytes, int, int]]) -> bytes:
    """A zip archive of already deflated members ``(name, deflated, crc32, size)``."""
    out, central = bytearray(), bytearray()
    for name, comp, crc, size in members:
        nm = name.encode()
        offset = len(out)
        out += struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, 0x21, crc, len(comp), size, len(nm), 0) + nm + comp
        central += struct.pack(
            "<IHHHHHHIIIHHHHHII",
            0x02014B50,
            20,
            20,
            0,
            8,
            0,
            0x21,
            crc,
            len(comp),
            size,
            len(nm),
            0,
            0,
            0,
            0,
            0,
            offset,
        )
        central += nm
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, len(members), len(members), len(central), len(out), 0)
    return bytes(out + central + end)


def npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, arr)
    return buf.getvalue()


def npz_member(name: str, data: bytes) -> tuple[str, bytes, int, int]:
    return (name, _deflate(data), zlib.crc32(data), len(data))


START_GOAL = [
    npz_member("start.npy", npy(np.array([0, 0], dtype=np.int64))),
    npz_member("goal.npy", npy(np.array([2, 2], dtype=np.int64))),
]


def decompression_bomb(side: int = 40_000) -> bytes:
    """A valid ~1.5 MB .npz whose obstacles are a ``side`` x ``side`` bool array of zeros
    (1.6 GB decompressed at the default side). Built from one deflated 4 MiB block of zeros
    repeated (a full flush resets the compressor, so every block deflates the same)."""
    hdr = io.BytesIO()
    np.lib.format.write_array_header_1_0(hdr, {"descr": "|b1", "fortran_order": False, "shape": (side, side)})
    header = hdr.getvalue()
    chunk = bytes(1 << 22)
    c = zlib.compressobj(9, zlib.DEFLATED, -15)
    parts = [c.compress(header) + c.flush(zlib.Z_FULL_FLUSH)]
    block = c.compress(chunk) + c.flush(zlib.Z_FULL_FLUSH)
    full, rest = divmod(side * side, len(chunk))
    parts.append(block * full)
    parts.append(c.compress(chunk[:rest]) + c.flush())
    crc = zlib.crc32(header)
    for _ in range(full):
        crc = zlib.crc32(chunk, crc)
    crc = zlib.crc32(chunk[:rest], crc)
    size = len(header) + side * side
    return zip_bytes([("obstacles.npy", b"".join(parts), crc, size), *START_GOAL])


def run_limited(cases: dict[str, list[str]], limit: int, timeout: float = 90) -> dict:  # type: ignore[type-arg]
    return limited_run.run_limited(cases, limit, limited_run.subprocess_env(), timeout=timeout)


def check_refused(name: str, result: dict, fragment: str, file: str) -> None:  # type: ignore[type-arg]
    assert result["code"] == 2, (name, result)
    lines = result["err"].splitlines()
    assert len(lines) == 1, (name, result["err"])
    assert lines[0].startswith("gradband: error: ") and "Traceback" not in result["err"]
    assert fragment in lines[0] and file in lines[0], (name, lines[0])
    assert result["out"] == ""
    assert result["seconds"] < SECONDS, (name, result["seconds"])


def timed_run(capsys: CapSys, *argv: str | Path) -> tuple[int, str, str]:
    start = time.perf_counter()
    result = run(capsys, *argv)
    assert time.perf_counter() - start < SECONDS
    return result


# ---------------------------------------------------------------------------------------------
# Memory and hangs: in a subprocess under RLIMIT_AS
# ---------------------------------------------------------------------------------------------
# What the commands need normally (VmPeak measured on the project's machine): `map check` about
# 150 MB (no torch), `eval` about 1.0 GB, `attack` about 1.25 GB (torch's address space).
MAP_LIMIT = 1 << 30
AGENT_LIMIT = 2 << 30


@pytest.mark.skipif(not HAS_DEV_ZERO, reason="needs /dev/zero and named pipes")
def test_maps_devices_pipes_and_bombs_under_memory_limit(tmp_path: Path) -> None:
    for suffix in (".txt", ".json", ".npz", ".map"):
        (tmp_path / f"zero{suffix}").symlink_to("/dev/zero")
    for suffix in (".txt", ".json"):
        os.mkfifo(tmp_path / f"fifo{suffix}")
    (tmp_path / "bomb.npz").write_bytes(decompression_bomb())
    cases = {
        **{f"zero{s}": ["map", "check", str(tmp_path / f"zero{s}")] for s in (".txt", ".json", ".npz", ".map")},
        **{f"fifo{s}": ["map", "check", str(tmp_path / f"fifo{s}")] for s in (".txt", ".json")},
        "bomb.npz": ["map", "check", str(tmp_path / "bomb.npz")],
    }
    results = run_limited(cases, MAP_LIMIT)
    for name, result in results.items():
        fragment = {"zero": "character device", "fifo": "named pipe", "bomb": "40000 x 40000 outside 1..1024"}
        check_refused(name, result, fragment[name[:4]], name)


def _huge_model_checkpoint(agent: dict[str, Path], dest: Path, **model: object) -> Path:
    """The agent's checkpoint whose model_config is edited to ``model`` (with a matching map)."""
    ck = copy_agent(agent, dest)
    doc = read_meta(ck)
    doc["model_config"].update(model)
    h, w = doc["model_config"]["height"], doc["model_config"]["width"]
    if (h, w) != (8, 8):
        gm = GridMap(np.zeros((h, w), dtype=np.bool_), (0, 0), (w - 1, h - 1), name="big")
        entry = {"name": gm.name, "digest": gm.digest(), "height": h, "width": w}
        doc["maps"] = [{**entry, "start": [0, 0], "goal": [w - 1, h - 1], "rows": gm.to_rows()}]
    write_meta(ck, doc)
    return ck


@pytest.mark.skipif(not HAS_DEV_ZERO, reason="needs /dev/zero and named pipes")
def test_checkpoints_devices_pipes_and_huge_models_under_memory_limit(agent: dict[str, Path], tmp_path: Path) -> None:
    dirs: dict[str, tuple[Path, str, str]] = {}
    for name in (META_FILE, WEIGHTS_FILE):
        for kind, make, fragment in (
            ("zero", lambda p: p.symlink_to("/dev/zero"), "character device"),
            ("fifo", os.mkfifo, "named pipe"),
        ):
            ck = copy_agent(agent, tmp_path / f"{kind}-{name}")
            (ck / name).unlink()
            make(ck / name)
            dirs[f"{kind} {name}"] = (ck, fragment, name)
    # 4.1 GB of hidden units; a legal-looking 1024 x 1024 'cell' model (17 GB) whose weights
    # hold a 8 x 8 one: both refused before any model is built.
    ck = _huge_model_checkpoint(agent, tmp_path / "hidden", hidden=100_000_000)
    dirs["hidden 10^8"] = (ck, "model_config.hidden is 100000000", META_FILE)
    ck = _huge_model_checkpoint(agent, tmp_path / "big", height=1024, width=1024, encoding="cell", hidden=4096)
    dirs["1024 cell 4096"] = (ck, "needs (1048592, 4096)", WEIGHTS_FILE)
    cases = {f"eval {k}": ["eval", "--agent", str(ck)] for k, (ck, _, _) in dirs.items()}
    outs = {k: tmp_path / f"out-{i}" for i, k in enumerate(dirs)}
    for k, (ck, _, _) in dirs.items():
        cases[f"attack {k}"] = ["attack", "--agent", str(ck), "--map", str(agent["map"]), "--out", str(outs[k])]
    results = run_limited(cases, AGENT_LIMIT)
    for k, (_ck, fragment, file) in dirs.items():
        check_refused(f"eval {k}", results[f"eval {k}"], fragment, file)
        if k != "1024 cell 4096":  # attack checks the map against the checkpoint's first
            check_refused(f"attack {k}", results[f"attack {k}"], fragment, file)
        assert not outs[k].exists()


# ---------------------------------------------------------------------------------------------
# Checkpoints: `gradband eval --agent` and `gradband attack --agent --map --out`
# ---------------------------------------------------------------------------------------------
def _set(section: str, key: str, value: object) -> Callable[[dict], None]:  # type: ignore[type-arg]
    return lambda d: d[section].__setitem__(key, value)


def _raw(section: str, key: str, text: str) -> Callable[[Path], None]:
    return edit_meta(_set(section, key, "@raw@"), raw={"@raw@": text})


CHECKPOINT_CASES: dict[str, tuple[Callable[[Path], None], str, str]] = {
    # checkpoint.json
    "meta nested deeply": (
        edit_meta(lambda d: d.__setitem__("extra", "@deep@"), raw={"@deep@": "[" * 100_000 + "]" * 100_000}),
        META_FILE,
        "nested more than 64 levels",
    ),
    "meta NaN step_cost": (_raw("env_config", "step_cost", "NaN"), META_FILE, "NaN is not a JSON number"),
    "meta Infinity goal_reward": (_raw("env_config", "goal_reward", "-Infinity"), META_FILE, "-Infinity"),
    "meta 1e999 shaping_scale": (_raw("env_config", "shaping_scale", "1e999"), META_FILE, "too large for a float"),
    "meta 5000-digit integer": (_raw("env_config", "max_steps", "9" * 5000), META_FILE, "invalid JSON"),
    "meta 400-digit float field": (_raw("env_config", "step_cost", "1" + "0" * 400), META_FILE, "step_cost"),
    "meta max_steps 10^12": (edit_meta(_set("env_config", "max_steps", 10**12)), META_FILE, "max_steps"),
    "meta collision_penalty 1e300": (
        edit_meta(_set("env_config", "collision_penalty", 1e300)),
        META_FILE,
        "collision_penalty",
    ),
    "meta n_actions 6": (edit_meta(_set("model_config", "n_actions", 6)), META_FILE, "n_actions"),
    "meta fourier_features 10^9": (
        edit_meta(_set("model_config", "fourier_features", 10**9)),
        META_FILE,
        "fourier_features",
    ),
    "meta n_envs 10^9": (edit_meta(_set("train_config", "n_envs", 10**9)), META_FILE, "n_envs"),
    "meta negative seed": (edit_meta(_set("train_config", "seed", -1)), META_FILE, "seed"),
    "meta lr 0": (edit_meta(_set("train_config", "lr", 0)), META_FILE, "lr"),
    "meta envs per map": (
        edit_meta(lambda d: d["train_config"].update(n_envs=1 << 20, area_per_env_block=1)),
        META_FILE,
        "environments per map",
    ),
    "meta map wider than the limit": (
        edit_meta(lambda d: d["maps"][0].__setitem__("rows", ["S" + "." * 2000 + "G"])),
        META_FILE,
        "outside 1..1024",
    ),
    "meta oversize": (lambda ck: _sparse(ck / META_FILE, META_LIMIT + 1), META_FILE, "more than the limit"),
    "meta directory": (_replace_by_directory(META_FILE), META_FILE, "is a directory"),
    "meta not UTF-8": (lambda ck: (ck / META_FILE).write_bytes(b'{"format": "\xff"}'), META_FILE, "UTF-8"),
    # weights.safetensors (with a recomputed SHA-256)
    "weights float16": (weights_as(lambda t: {k: v.half() for k, v in t.items()}), WEIGHTS_FILE, "dtype 'F16'"),
    "weights bfloat16": (
        weights_as(lambda t: {k: v.bfloat16() for k, v in t.items()}),
        WEIGHTS_FILE,
        "dtype 'BF16'",
    ),
    "weights int64": (weights_as(lambda t: {k: v.long() for k, v in t.items()}), WEIGHTS_FILE, "dtype 'I64'"),
    "weights NaN": (weights_as(lambda t: _with_nan(t, math.nan)), WEIGHTS_FILE, "non-finite"),
    "weights infinity": (weights_as(lambda t: _with_nan(t, -math.inf)), WEIGHTS_FILE, "non-finite"),
    "weights header nested deeply": (_raw_weights(_deep_header), WEIGHTS_FILE, "nested more than 4 levels"),
    "weights header of 2^40 bytes": (
        _raw_weights(lambda t: (1 << 40).to_bytes(8, "little") + b"{}"),
        WEIGHTS_FILE,
        "more than the limit",
    ),
    "weights header not an object": (_raw_weights(lambda t: st_bytes([])), WEIGHTS_FILE, "corrupted"),  # type: ignore[arg-type]
    "weights metadata not strings": (
        _raw_weights(lambda t: st_bytes({"__metadata__": {"format": 1}})),
        WEIGHTS_FILE,
        "metadata",
    ),
    "weights overlapping data": (_raw_weights(_overlapping), WEIGHTS_FILE, "overlaps"),
    "weights oversize": (lambda ck: _sparse(ck / WEIGHTS_FILE, 64 * MiB), WEIGHTS_FILE, "more than the limit"),
    "weights directory": (_replace_by_directory(WEIGHTS_FILE), WEIGHTS_FILE, "is a directory"),
}


@pytest.mark.parametrize("command", ["eval", "attack"])
@pytest.mark.parametrize("case", sorted(CHECKPOINT_CASES))
def test_bad_checkpoint(agent: dict[str, Path], tmp_path: Path, capsys: CapSys, case: str, command: str) -> None:
    make, file, fragment = CHECKPOINT_CASES[case]
    ck = copy_agent(agent, tmp_path)
    make(ck)
    out = tmp_path / "out"
    argv: list[str | Path] = ["eval", "--agent", ck]
    if command == "attack":
        argv = ["attack", "--agent", ck, "--map", agent["map"], "--out", out]
    code, stdout, err = timed_run(capsys, *argv)
    assert_one_line_error(code, err, fragment, str(ck / file))
    assert stdout == ""
    assert not out.exists()


def test_float64_weights_still_load(agent: dict[str, Path], tmp_path: Path, capsys: CapSys) -> None:
    """The checks refuse what the toolkit never writes, not its float64 option."""
    ck = copy_agent(agent, tmp_path)
    weights_as(lambda t: {k: v.double() for k, v in t.items()})(ck)
    assert load_checkpoint(ck).model.b1.dtype == torch.float64
    code, _, err = run(capsys, "eval", "--agent", ck)
    assert code == 0, err


def test_nan_weights_cannot_be_saved_by_mistake_as_half(tmp_path: Path) -> None:
    from gradband.errors import ConfigError

    model = ActorCritic(ModelConfig(8, 8), n_models=1).half()
    with pytest.raises(ConfigError, match="float32 or float64"):
        save_checkpoint(tmp_path / "ck", model, [generate_random_map(8, 0.1, seed=1)], EnvConfig())
    assert not (tmp_path / "ck").exists()


_SAVE_SCRIPT = """
import sys
from gradband.agents.a2c import TrainConfig
from gradband.agents.checkpoint import save_checkpoint
from gradband.agents.models import ActorCritic, ModelConfig
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_random_map
model = ActorCritic(ModelConfig(8, 8), n_models=2, seed=5)
maps = [generate_random_map(8, 0.15, seed=s) for s in (1, 2)]
save_checkpoint(sys.argv[1], model, maps, EnvConfig(), TrainConfig(seed=3), report={"b": 1, "a": [1, 2]}, extra={"z": 0, "y": 1})
"""


def test_checkpoint_bytes_are_deterministic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Two processes saving the same tensors and metadata write the same bytes (the safetensors
    library writes its metadata in a per-process hash order)."""
    monkeypatch.setattr(sys, "argv", ["save", str(tmp_path / "a")])
    exec(compile(_SAVE_SCRIPT, "<save>", "exec"), {"__name__": "save"})
    subprocess.run(
        [sys.executable, "-c", _SAVE_SCRIPT, str(tmp_path / "b")],
        check=True,
        env=limited_run.subprocess_env(),
        timeout=120,
    )
    for name in (META_FILE, WEIGHTS_FILE):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    data = (tmp_path / "a" / WEIGHTS_FILE).read_bytes()
    head = data[8 : 8 + int.from_bytes(data[:8], "little")].decode().rstrip(" ")
    header = json.loads(head)
    assert list(header) == sorted(header) and list(header["__metadata__"]) == sorted(header["__metadata__"])
    assert head == json.dumps(header, sort_keys=True, separators=(",", ":"))
    text = (tmp_path / "a" / META_FILE).read_text()
    assert text == json.dumps(json.loads(text), indent=1, sort_keys=True) + "\n"


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o077])
def test_checkpoint_modes_follow_the_umask(tmp_path: Path, umask: int) -> None:
    model = ActorCritic(ModelConfig(8, 8), n_models=1)
    old = os.umask(umask)
    try:
        ck = save_checkpoint(tmp_path / "ck", model, [generate_random_map(8, 0.1, seed=1)], EnvConfig())
        save_checkpoint(ck, model, [generate_random_map(8, 0.1, seed=1)], EnvConfig())  # replacing one too
    finally:
        os.umask(old)
    assert stat.S_IMODE(ck.stat().st_mode) == 0o777 & ~umask
    for name in (META_FILE, WEIGHTS_FILE):
        assert stat.S_IMODE((ck / name).stat().st_mode) == 0o666 & ~umask, name


# ---------------------------------------------------------------------------------------------
# Maps: `gradband map check FILE` and `gradband attack --map FILE`
# ---------------------------------------------------------------------------------------------
GOOD_ROWS = ["S..", ".#.", "..G"]


def _json_map(**over: object) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        doc: dict[str, object] = {"format": "gradband-map", "version": 1, "name": "m", "rows": GOOD_ROWS}
        doc.update(over)
        text = json.dumps(doc)
        text = text.replace('"@nan@"', "NaN").replace('"@big@"', "1e999").replace('"@digits@"', "7" * 5000)
        text = text.replace('"@deep@"', "[" * 100_000 + "]" * 100_000)
        path = tmp / "bad.json"
        path.write_text(text)
        return path

    return make


def _file(name: str, data: bytes) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        path = tmp / name
        path.write_bytes(data)
        return path

    return make


def _sparse_file(name: str, size: int) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        _sparse(tmp / name, size)
        return tmp / name

    return make


_NPY_LONG = npy(np.zeros((1, 2000), dtype=np.bool_))
_NPY_3 = npy(np.zeros((3, 3), dtype=np.bool_))

MAP_CASES: dict[str, tuple[Callable[[Path], Path], str]] = {
    "json nested deeply": (_json_map(rows="@deep@"), "nested more than 64 levels"),
    "json name is an object": (_json_map(name={"a": 1}), "'name' must be a string"),
    "json name is a number": (_json_map(name=7), "'name' must be a string"),
    "json name is null": (_json_map(name=None), "'name' must be a string"),
    "json NaN width": (_json_map(width="@nan@"), "NaN is not a JSON number"),
    "json 1e999 height": (_json_map(height="@big@"), "too large for a float"),
    "json 5000-digit width": (_json_map(width="@digits@"), "invalid JSON"),
    "json boolean width": (_json_map(rows=["SG"], width=True, height=1), "'width' is True"),
    "json version 2": (_json_map(version=2), "version 2"),
    "json oversize": (_sparse_file("big.json", MAP_TEXT_LIMIT + 1), "more than the limit"),
    "txt oversize": (_sparse_file("big.txt", MAP_TEXT_LIMIT + 1), "more than the limit"),
    "map oversize": (_sparse_file("big.map", MAP_TEXT_LIMIT + 1), "more than the limit"),
    "npz oversize": (_sparse_file("big.npz", NPZ_LIMIT + 1), "more than the limit"),
    "npz shape outside the limits": (
        _file("long.npz", zip_bytes([npz_member("obstacles.npy", _NPY_LONG), *START_GOAL])),
        "map size 2000 x 1 outside 1..1024",
    ),
    "npz member longer than its header": (
        _file("long.npz", zip_bytes([npz_member("obstacles.npy", _NPY_3 + b"\0" * 100), *START_GOAL])),
        "its header declares",
    ),
    "npz member shorter than its header": (
        _file("short.npz", zip_bytes([npz_member("obstacles.npy", _NPY_3[:-2]), *START_GOAL])),
        "its header declares",
    ),
    "npz member not .npy": (
        _file("text.npz", zip_bytes([npz_member("obstacles.npy", b"hello world"), *START_GOAL])),
        "not a .npy array",
    ),
    "npz bad CRC": (
        _file("crc.npz", zip_bytes([("obstacles.npy", _deflate(_NPY_3), 12345, len(_NPY_3)), *START_GOAL])),
        "not a readable .npz",
    ),
    "npz 3-D start": (
        _file(
            "s.npz",
            zip_bytes(
                [
                    npz_member("obstacles.npy", _NPY_3),
                    npz_member("start.npy", npy(np.zeros((2, 2, 2), np.int64))),
                    START_GOAL[1],
                ]
            ),
        ),
        "'start' must be 2 integers",
    ),
    "txt not UTF-8": (_file("bad.txt", b"S.\n.\xffG\n"), "not a UTF-8 text file"),
}


@pytest.mark.parametrize("command", ["map check", "attack"])
@pytest.mark.parametrize("case", sorted(MAP_CASES))
def test_bad_map(agent: dict[str, Path], tmp_path: Path, capsys: CapSys, case: str, command: str) -> None:
    make, fragment = MAP_CASES[case]
    path = make(tmp_path)
    out = tmp_path / "out"
    argv: list[str | Path] = ["map", "check", path]
    if command == "attack":
        argv = ["attack", "--agent", agent["ck"], "--map", path, "--out", out]
    code, stdout, err = timed_run(capsys, *argv)
    assert_one_line_error(code, err, fragment, path.name)
    assert stdout == ""
    assert not out.exists()


def test_socket_is_refused(capsys: CapSys) -> None:
    with tempfile.TemporaryDirectory(dir="/tmp" if os.path.isdir("/tmp") else None) as tmp:
        path = Path(tmp) / "s.txt"
        if len(str(path)) > 100 or not hasattr(socket, "AF_UNIX"):
            pytest.skip("no short path for a Unix socket")
        with socket.socket(socket.AF_UNIX) as sock:
            sock.bind(str(path))
            code, out, err = timed_run(capsys, "map", "check", path)
    assert_one_line_error(code, err, "is a socket", "s.txt")
    assert out == ""


def test_symlink_to_a_regular_file_is_followed(tmp_path: Path, capsys: CapSys) -> None:
    (tmp_path / "real.txt").write_text("S.\n.G\n")
    (tmp_path / "link.txt").symlink_to(tmp_path / "real.txt")
    code, out, err = run(capsys, "map", "check", tmp_path / "link.txt")
    assert code == 0, err
    assert out.startswith(f"OK {tmp_path / 'link.txt'}")


def test_brackets_inside_strings_do_not_count_as_nesting(tmp_path: Path, capsys: CapSys) -> None:
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"name": "[{" * 5000 + '\\"]', "rows": GOOD_ROWS}))
    code, _, err = run(capsys, "map", "check", path)
    assert code == 0, err
    assert not json_depth_exceeds(path.read_bytes(), 2)  # the object and its rows
    assert json_depth_exceeds(path.read_bytes(), 1)
    assert json_depth_exceeds(b'[[["x"]]]', 2) and not json_depth_exceeds(b'[[["x"]]]', 3)


def test_largest_legal_maps_fit_the_caps(tmp_path: Path) -> None:
    """A 1024 x 1024 map, the largest legal one, takes under half of each format's cap."""
    rng = np.random.default_rng(0)
    obstacles = rng.random((MAX_SIZE, MAX_SIZE)) < 0.05
    obstacles[0, :] = obstacles[:, -1] = False  # a free path along the top row and right column
    gm = GridMap(obstacles, (0, 0), (MAX_SIZE - 1, MAX_SIZE - 1), name="big")
    for suffix in (".txt", ".json", ".npz", ".map"):
        path = save_map(gm, tmp_path / f"big{suffix}")
        assert path.stat().st_size < (NPZ_LIMIT if suffix == ".npz" else MAP_TEXT_LIMIT) / 2
    for suffix in (".txt", ".json", ".map"):  # and the text is read whole
        assert len(read_file_bytes(tmp_path / f"big{suffix}", limit=MAP_TEXT_LIMIT)) > MAX_SIZE * MAX_SIZE
    assert load_npz(tmp_path / "big.npz") == gm  # its members' headers pass the shape check


def test_scen_files_are_capped_and_checked(tmp_path: Path) -> None:
    (tmp_path / "m.map").write_text("type octile\nheight 2\nwidth 2\nmap\n..\n..\n")
    scen = tmp_path / "m.scen"
    scen.write_text("version 1\n0\tm.map\t2\t2\t0\t0\t1\t1\tnan\n")
    with pytest.raises(MapError, match="optimal must be a finite number") as info:
        load_movingai(tmp_path / "m.map", scen=scen)
    assert str(scen) in str(info.value)
    _sparse(scen, SCEN_LIMIT + 1)
    with pytest.raises(MapError, match="more than the limit"):
        load_scen(scen)
    if HAS_DEV_ZERO:
        scen.unlink()
        scen.symlink_to("/dev/zero")
        with pytest.raises(MapError, match="character device"):
            load_scen(scen)


def test_reader_refuses_a_file_that_grows_past_the_cap(tmp_path: Path) -> None:
    """The size checked with fstat is not trusted: reading stops one byte past the cap."""
    path = tmp_path / "proc-like"
    path.write_bytes(b"x" * 100)
    with pytest.raises(MapError, match="more than the limit of 99 bytes"):
        read_file_bytes(path, limit=99, what="a map file")
    assert read_file_bytes(path, limit=100) == b"x" * 100
    if os.path.exists("/proc/self/status"):  # a regular file whose st_size is 0
        with pytest.raises(MapError, match="grew while being read"):
            read_file_bytes("/proc/self/status", limit=10)


# ---------------------------------------------------------------------------------------------
# Property-based fuzzing of the parsers: a valid map or MapError, never another exception
# ---------------------------------------------------------------------------------------------
def assert_valid(gm: object) -> None:
    assert isinstance(gm, GridMap)
    assert 1 <= gm.height <= MAX_SIZE and 1 <= gm.width <= MAX_SIZE
    assert gm.is_solvable()


MAP_ALPHABET = '.#SGx @T\t\r\n\\"[]{}\u00e9\x00'
rows_st = st.lists(st.text(alphabet=MAP_ALPHABET, max_size=10), max_size=10)


@FUZZ
@given(rows=st.one_of(rows_st, st.lists(st.text(max_size=6), max_size=6)))
def test_fuzz_parse_rows(rows: list[str]) -> None:
    try:
        gm = parse_rows(rows)
    except MapError:
        return
    assert_valid(gm)


json_leaf = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**20), 10**20),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(alphabet=MAP_ALPHABET, max_size=8),
    rows_st,
)
json_value = st.recursive(
    json_leaf,
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=4),
    max_leaves=12,
)
MAP_KEYS = ("format", "version", "name", "width", "height", "start", "goal", "rows")
json_doc = st.one_of(
    json_value,
    st.dictionaries(st.sampled_from(MAP_KEYS), json_value, max_size=8),
    st.fixed_dictionaries(
        {"rows": st.one_of(rows_st, st.just(GOOD_ROWS))},
        optional={
            k: st.one_of(json_value, st.just(v))
            for k, v in (
                ("name", "n"),
                ("width", 3),
                ("height", 3),
                ("start", [0, 0]),
                ("goal", [2, 2]),
                ("format", "gradband-map"),
                ("version", 1),
            )
        },
    ),
)


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


@FUZZ
@given(
    doc=json_doc,
    raw=st.one_of(
        st.none(), st.binary(max_size=64), st.text(alphabet='[]{}",:0123456789.eE-\\ ntrufalsNI', max_size=64)
    ),
)
def test_fuzz_json_maps(fuzz_dir: Path, doc: object, raw: bytes | str | None) -> None:
    path = fuzz_dir / "m.json"
    if raw is None:
        path.write_text(json.dumps(doc))
    else:
        path.write_bytes(raw if isinstance(raw, bytes) else raw.encode())
    try:
        gm = load_json(path)
    except MapError:
        return
    assert_valid(gm)


header_line = st.one_of(
    st.sampled_from(
        [
            "type octile",
            "type Octile",
            "type grid",
            "height 3",
            "width 3",
            "height 2",
            "width 99999",
            "map",
            "height -1",
            "width x",
            "",
        ]
    ),
    st.text(alphabet="typeoctilhwdm 0123456789-", max_size=14),
)
movingai_text = st.builds(
    lambda head, rows, tail: "\n".join([*head, *rows]) + tail,
    st.lists(header_line, min_size=0, max_size=5),
    st.lists(st.text(alphabet=".GS@OTW x\t", max_size=5), max_size=5),
    st.sampled_from(["", "\n", "\r\n", "\n\n"]),
)


@FUZZ
@given(text=st.one_of(movingai_text, st.text(max_size=40)))
def test_fuzz_movingai(fuzz_dir: Path, text: str) -> None:
    try:
        obs = parse_movingai(text, "fuzz.map")
    except MapError:
        obs = None
    if obs is not None:
        assert obs.dtype == np.bool_ and obs.ndim == 2 and 1 <= min(obs.shape) and max(obs.shape) <= MAX_SIZE
    path = fuzz_dir / "m.map"
    path.write_text(text)
    try:
        gm = load_movingai(path)
    except MapError:
        return
    assert_valid(gm)


@pytest.fixture(scope="module")
def npz_bytes(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = save_map(generate_random_map(6, 0.2, seed=2), tmp_path_factory.mktemp("npz") / "m.npz")
    return path.read_bytes()


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    flips=st.lists(st.tuples(st.integers(0, 10**6), st.integers(1, 255)), max_size=6),
    cut=st.one_of(st.none(), st.integers(0, 10**6)),
)
def test_fuzz_npz_bytes(fuzz_dir: Path, npz_bytes: bytes, flips: list[tuple[int, int]], cut: int | None) -> None:
    data = bytearray(npz_bytes)
    for at, xor in flips:
        data[at % len(data)] ^= xor
    if cut is not None:
        data = data[: cut % (len(data) + 1)]
    path = fuzz_dir / "m.npz"
    path.write_bytes(bytes(data))
    try:
        gm = load_npz(path)
    except MapError:
        return
    assert_valid(gm)


@settings(max_examples=60, deadline=None)
@given(doc=json_value)
def test_fuzz_parse_json_never_escapes(doc: object) -> None:
    """parse_json returns what json.loads would, or raises the caller's error class."""
    text = json.dumps(doc)
    try:
        value = parse_json(text, "x.json")
    except MapError:
        assert "NaN" in text or "Infinity" in text
        return
    assert json.dumps(value) == text
