"""Tests of gradband.agents.checkpoint: safetensors + JSON checkpoints, integrity checks, atomic saves."""

from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch

import gradband
import gradband.agents.checkpoint as ckpt_mod
from gradband.agents.checkpoint import (
    FORMAT_NAME,
    FORMAT_VERSION,
    META_FILE,
    WEIGHTS_FILE,
    Checkpoint,
    load_checkpoint,
    save_checkpoint,
)
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.models import ActorCritic
from gradband.errors import CheckpointError, ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, generate_maps, parse_rows

H, W = 5, 6


def make_model(
    n: int = 1,
    encoding: str = "onehot_xy",
    perceptive: bool = True,
    n_actions: int = 4,
    seed: int = 7,
    hidden: int = 16,
) -> ActorCritic:
    """A stack with every parameter randomised (biases too), so a missed tensor shows."""
    mc = ModelConfig(
        height=H,
        width=W,
        n_actions=n_actions,
        perceptive=perceptive,
        encoding=encoding,
        hidden=hidden,  # type: ignore[arg-type]
    )
    model = ActorCritic(mc, n_models=n, seed=seed)
    gen = torch.Generator().manual_seed(seed + 100)
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(torch.randn(p.shape, generator=gen))
    return model


def make_maps(n: int, seed: int = 3) -> list[GridMap]:
    return generate_maps((H, W), n, density=0.2, seed=seed)


def env_for(model: ActorCritic) -> EnvConfig:
    mc = model.config
    return EnvConfig(observation="perceptive" if mc.perceptive else "blind", connectivity=mc.n_actions)


def all_obs(model: ActorCritic) -> torch.Tensor:
    """Every cell with several flag patterns, for every network: (M, S, obs_dim)."""
    mc = model.config
    ys, xs = np.meshgrid(np.arange(H), np.arange(W), indexing="ij")
    cells = np.stack([xs.ravel(), ys.ravel()], axis=1)
    if mc.perceptive:
        rng = np.random.default_rng(0)
        flags = rng.integers(0, 2, size=(cells.shape[0] * 3, mc.n_actions))
        cells = np.concatenate([np.repeat(cells, 3, axis=0), flags], axis=1)
    obs = torch.from_numpy(cells).to(torch.int64)
    return obs.unsqueeze(0).expand(model.n_models, -1, -1).contiguous()


def assert_same_predictions(a: ActorCritic, b: ActorCritic) -> None:
    obs = all_obs(a)
    with torch.no_grad():
        la, va = a(obs)
        lb, vb = b(obs)
        assert torch.equal(la, lb)
        assert torch.equal(va, vb)
        flat = obs.reshape(-1, obs.shape[-1])
        net = torch.arange(a.n_models).repeat_interleave(obs.shape[1])
        ia, iva = a.forward_indexed(flat, net)
        ib, ivb = b.forward_indexed(flat, net)
        assert torch.equal(ia, ib)
        assert torch.equal(iva, ivb)
    for (ka, pa), (kb, pb) in zip(a.named_parameters(), b.named_parameters(), strict=True):
        assert ka == kb
        assert torch.equal(pa, pb)


@pytest.fixture
def saved(tmp_path: Path) -> tuple[Path, ActorCritic, list[GridMap]]:
    model = make_model(3)
    maps = make_maps(3)
    path = save_checkpoint(tmp_path / "ck", model, maps, env_for(model), TrainConfig(max_updates=50))
    return path, model, maps


def edit_json(path: Path, fn) -> None:  # type: ignore[no-untyped-def]
    doc = json.loads((path / META_FILE).read_text())
    fn(doc)
    (path / META_FILE).write_text(json.dumps(doc))


def rewrite_weights(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    """Replace the weights and fix the recorded SHA-256 (a consistent but wrong checkpoint)."""
    safetensors.torch.save_file(tensors, str(path / WEIGHTS_FILE), metadata={"format": FORMAT_NAME})
    sha = hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest()
    edit_json(path, lambda d: d.__setitem__("weights_sha256", sha))


def raises_naming(file: Path, match: str | None = None):  # type: ignore[no-untyped-def]
    """pytest.raises(CheckpointError) whose one-line message names ``file``."""

    class _Ctx:
        def __enter__(self):  # type: ignore[no-untyped-def]
            self.cm = pytest.raises(CheckpointError, match=match)
            self.info = self.cm.__enter__()
            return self.info

        def __exit__(self, *exc):  # type: ignore[no-untyped-def]
            out = self.cm.__exit__(*exc)
            msg = str(self.info.value)
            assert str(file) in msg, msg
            assert "\n" not in msg
            return out

    return _Ctx()


# -- round trips -------------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("encoding", ["onehot_xy", "cell", "fourier"])
@pytest.mark.parametrize("perceptive", [True, False])
def test_round_trip_predictions_bit_equal(tmp_path: Path, n: int, encoding: str, perceptive: bool) -> None:
    model = make_model(n, encoding, perceptive)
    maps = make_maps(n)
    env = env_for(model)
    save_checkpoint(tmp_path / "ck", model, maps, env)
    ck = load_checkpoint(tmp_path / "ck", expect_maps=maps)
    assert isinstance(ck, Checkpoint)
    assert ck.model.config == model.config
    assert ck.model.n_models == n
    assert ck.model_config == model.config
    assert_same_predictions(model, ck.model)
    assert ck.maps == maps
    assert [m.name for m in ck.maps] == [m.name for m in maps]
    assert ck.env_config == env
    assert ck.train_config is None
    assert ck.report is None
    assert ck.extra == {}
    assert ck.path == tmp_path / "ck"


def test_round_trip_eight_moves(tmp_path: Path) -> None:
    model = make_model(2, "onehot_xy", True, n_actions=8)
    maps = make_maps(2)
    env = env_for(model)
    save_checkpoint(tmp_path / "ck", model, maps, env)
    ck = load_checkpoint(tmp_path / "ck")
    assert ck.env_config.connectivity == 8
    assert_same_predictions(model, ck.model)


def test_configs_maps_report_extra_round_trip(tmp_path: Path) -> None:
    model = make_model(3)
    maps = make_maps(3)
    env = EnvConfig(collision="terminate", step_cost=0.02, shaping=False, max_steps=77)
    for tc in (TrainConfig(), TrainConfig(max_seconds=12.5, lr=1e-3, seed=4, explore_start_prob=0.25)):
        report = {
            "solved": np.array([True, False, True]),
            "path_length": np.array([9, -1, 11], dtype=np.int64),
            "updates": np.int64(40),
            "seconds": 1.5,
        }
        extra = {"note": "hello", "nested": {"a": [1, 2.5, None]}}
        save_checkpoint(tmp_path / "ck", model, maps, env, tc, report=report, extra=extra)
        ck = load_checkpoint(tmp_path / "ck")
        assert ck.env_config == env
        assert ck.train_config == tc
        assert ck.report == {"solved": [True, False, True], "path_length": [9, -1, 11], "updates": 40, "seconds": 1.5}
        assert ck.extra == extra
        assert ck.maps == maps
        assert ck.digests == [m.digest() for m in maps]
    assert load_checkpoint(tmp_path / "ck").train_config.max_seconds == 12.5  # type: ignore[union-attr]
    save_checkpoint(tmp_path / "ck", model, maps, env, TrainConfig())
    assert math.isinf(load_checkpoint(tmp_path / "ck").train_config.max_seconds)  # type: ignore[union-attr]


def test_json_contents(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path, model, maps = saved
    doc = json.loads((path / META_FILE).read_text())
    assert doc["format"] == "gradband-checkpoint" == FORMAT_NAME
    assert doc["format_version"] == 1 == FORMAT_VERSION
    assert doc["gradband_version"] == gradband.__version__
    assert doc["torch_version"] == torch.__version__
    assert doc["model_config"] == model.config.to_dict()
    assert doc["env_config"]["observation"] == "perceptive"
    assert doc["train_config"]["max_seconds"] is None
    assert doc["train_config"]["max_updates"] == 50
    assert doc["weights_sha256"] == hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest()
    for entry, gm in zip(doc["maps"], maps, strict=True):
        assert entry["digest"] == gm.digest()
        assert entry["rows"] == gm.to_rows()
        assert entry["start"] == list(gm.start) and entry["goal"] == list(gm.goal)
        assert entry["name"] == gm.name
    assert sorted(os.listdir(path)) == [META_FILE, WEIGHTS_FILE]


def test_unsolvable_map_round_trips(tmp_path: Path) -> None:
    """A perturbed map whose destination is cut off is still a valid trained-on map."""
    gm = parse_rows(["S.#...", "..#...", ".##...", "......", ".....G"])
    cut = gm.with_obstacles([(0, 2)])
    assert not cut.is_solvable()
    model = make_model(2)
    save_checkpoint(tmp_path / "ck", model, [gm, cut], env_for(model))
    assert load_checkpoint(tmp_path / "ck").maps == [gm, cut]


# -- no pickle -----------------------------------------------------------------------------------
def test_weights_file_is_safetensors_not_pickle(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path, model, _ = saved
    data = (path / WEIGHTS_FILE).read_bytes()
    n = int.from_bytes(data[:8], "little")
    assert 8 + n <= len(data)
    header = json.loads(data[8 : 8 + n])
    assert header["__metadata__"]["format"] == FORMAT_NAME
    assert header["__metadata__"]["n_models"] == "3"
    assert {k for k in header if k != "__metadata__"} == {k for k, _ in model.named_parameters()}
    assert not data.startswith(b"PK")  # torch.save's zip container
    assert data[:1] != b"\x80"  # pickle protocol opcode
    with safetensors.safe_open(str(path / WEIGHTS_FILE), framework="pt") as fh:
        assert fh.metadata()["format"] == FORMAT_NAME


def test_load_uses_no_pickle(saved: tuple[Path, ActorCritic, list[GridMap]], monkeypatch: pytest.MonkeyPatch) -> None:
    path, model, maps = saved

    def forbidden(*args: object, **kwargs: object) -> None:
        raise AssertionError("pickle-based loading used")

    class NoUnpickler:
        def __init__(self, *args: object, **kwargs: object) -> None:
            forbidden()

    monkeypatch.setattr(pickle, "load", forbidden)
    monkeypatch.setattr(pickle, "loads", forbidden)
    monkeypatch.setattr(pickle, "Unpickler", NoUnpickler)
    monkeypatch.setattr(torch, "load", forbidden)
    monkeypatch.setattr(np, "load", forbidden)
    ck = load_checkpoint(path, expect_maps=maps)
    monkeypatch.undo()
    assert_same_predictions(model, ck.model)


# -- corrupted checkpoints -------------------------------------------------------------------------
def test_missing_directory(tmp_path: Path) -> None:
    with raises_naming(tmp_path / "nope", "no such checkpoint directory"):
        load_checkpoint(tmp_path / "nope")


def test_path_is_a_file(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with raises_naming(f, "not a checkpoint directory"):
        load_checkpoint(f)


@pytest.mark.parametrize("name", [META_FILE, WEIGHTS_FILE])
def test_missing_file(saved: tuple[Path, ActorCritic, list[GridMap]], name: str) -> None:
    path = saved[0]
    (path / name).unlink()
    with raises_naming(path / name, "missing"):
        load_checkpoint(path)


@pytest.mark.parametrize("keep", [0, 4, 8, 100, -1])
def test_truncated_weights(saved: tuple[Path, ActorCritic, list[GridMap]], keep: int) -> None:
    path = saved[0]
    data = (path / WEIGHTS_FILE).read_bytes()
    (path / WEIGHTS_FILE).write_bytes(data[:keep] if keep >= 0 else data[: len(data) // 2])
    with raises_naming(path / WEIGHTS_FILE, "truncated|corrupt|SHA-256"):
        load_checkpoint(path)


def test_flipped_byte_in_weights(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    data = bytearray((path / WEIGHTS_FILE).read_bytes())
    data[-5] ^= 0x01  # a tensor byte: still a valid safetensors file
    (path / WEIGHTS_FILE).write_bytes(bytes(data))
    with raises_naming(path / WEIGHTS_FILE, "SHA-256 mismatch"):
        load_checkpoint(path)


def test_flipped_byte_in_weights_header(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    data = bytearray((path / WEIGHTS_FILE).read_bytes())
    data[10] ^= 0xFF
    (path / WEIGHTS_FILE).write_bytes(bytes(data))
    with raises_naming(path / WEIGHTS_FILE):
        load_checkpoint(path)


def test_garbage_weights(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    (path / WEIGHTS_FILE).write_bytes(pickle.dumps({"a": 1}))
    with raises_naming(path / WEIGHTS_FILE):
        load_checkpoint(path)


def test_invalid_json(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    text = (path / META_FILE).read_text()
    (path / META_FILE).write_text(text[: len(text) // 2])
    with raises_naming(path / META_FILE, "invalid JSON"):
        load_checkpoint(path)


def test_json_not_an_object(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    (path / META_FILE).write_text("[1, 2]")
    with raises_naming(path / META_FILE, "JSON object"):
        load_checkpoint(path)


@pytest.mark.parametrize(
    ("key", "value", "match"),
    [
        ("format", "something-else", "format is"),
        ("format_version", 2, "format version 2"),
        ("format_version", "1", "format version"),
    ],
)
def test_wrong_format(saved: tuple[Path, ActorCritic, list[GridMap]], key: str, value: object, match: str) -> None:
    path = saved[0]
    edit_json(path, lambda d: d.__setitem__(key, value))
    with raises_naming(path / META_FILE, match):
        load_checkpoint(path)


def test_edited_hidden_size(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    edit_json(path, lambda d: d["model_config"].__setitem__("hidden", 32))
    with raises_naming(path / WEIGHTS_FILE, "shape") as info:
        load_checkpoint(path)
    assert META_FILE in str(info.value)


def test_edited_encoding(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    edit_json(path, lambda d: d["model_config"].__setitem__("encoding", "cell"))
    with raises_naming(path / WEIGHTS_FILE, "tensor"):
        load_checkpoint(path)


def test_edited_n_models(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    edit_json(path, lambda d: d.__setitem__("n_models", 2))
    with raises_naming(path / META_FILE, "3 map"):
        load_checkpoint(path)


@pytest.mark.parametrize("section", ["model_config", "env_config", "train_config"])
def test_unknown_config_key(saved: tuple[Path, ActorCritic, list[GridMap]], section: str) -> None:
    path = saved[0]
    edit_json(path, lambda d: d[section].__setitem__("bogus", 1))
    with raises_naming(path / META_FILE, f"unknown key.*{section}.*bogus"):
        load_checkpoint(path)


def test_unknown_top_level_key(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    edit_json(path, lambda d: d.__setitem__("surprise", 1))
    with raises_naming(path / META_FILE, "surprise"):
        load_checkpoint(path)


@pytest.mark.parametrize(
    ("section", "key", "value"),
    [
        ("model_config", "hidden", "16"),
        ("model_config", "perceptive", 1),
        ("model_config", "encoding", "conv"),
        ("env_config", "connectivity", 6),
        ("env_config", "observation", "x-ray"),
        ("train_config", "gamma", True),
        ("train_config", "n_envs", 0),
    ],
)
def test_bad_config_value(
    saved: tuple[Path, ActorCritic, list[GridMap]], section: str, key: str, value: object
) -> None:
    path = saved[0]
    edit_json(path, lambda d: d[section].__setitem__(key, value))
    with raises_naming(path / META_FILE, section):
        load_checkpoint(path)


def test_env_model_mismatch(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    edit_json(path, lambda d: d["env_config"].__setitem__("observation", "blind"))
    with raises_naming(path / META_FILE, "perceptive"):
        load_checkpoint(path)


def test_map_rows_do_not_reproduce_digest(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]

    def edit(d: dict) -> None:  # type: ignore[type-arg]
        rows = d["maps"][1]["rows"]
        y = 2
        row = list(rows[y])
        x = next(i for i, ch in enumerate(row) if ch in ".#")
        row[x] = "#" if row[x] == "." else "."
        rows[y] = "".join(row)

    edit_json(path, edit)
    with raises_naming(path / META_FILE, r"maps\[1\].*digest"):
        load_checkpoint(path)


def test_map_bad_rows(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path = saved[0]
    edit_json(path, lambda d: d["maps"][0].__setitem__("rows", ["S..", "..G", "."]))
    with raises_naming(path / META_FILE, r"maps\[0\]"):
        load_checkpoint(path)


def test_extra_tensor(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path, model, _ = saved
    tensors = {k: v.detach().clone() for k, v in model.named_parameters()}
    tensors["backdoor"] = torch.zeros(3)
    rewrite_weights(path, tensors)
    with raises_naming(path / WEIGHTS_FILE, "unexpected tensor.*backdoor"):
        load_checkpoint(path)


def test_missing_tensor(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path, model, _ = saved
    tensors = {k: v.detach().clone() for k, v in model.named_parameters() if k != "w_head"}
    rewrite_weights(path, tensors)
    with raises_naming(path / WEIGHTS_FILE, "missing tensor.*w_head"):
        load_checkpoint(path)


def test_wrong_shape_tensor(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path, model, _ = saved
    tensors = {k: v.detach().clone() for k, v in model.named_parameters()}
    tensors["b1"] = torch.zeros(2, 1, 16)
    rewrite_weights(path, tensors)
    with raises_naming(path / WEIGHTS_FILE, "'b1' has shape"):
        load_checkpoint(path)


def test_weights_from_another_format(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path, model, _ = saved
    tensors = {k: v.detach().clone() for k, v in model.named_parameters()}
    safetensors.torch.save_file(tensors, str(path / WEIGHTS_FILE))
    sha = hashlib.sha256((path / WEIGHTS_FILE).read_bytes()).hexdigest()
    edit_json(path, lambda d: d.__setitem__("weights_sha256", sha))
    with raises_naming(path / WEIGHTS_FILE, "metadata format"):
        load_checkpoint(path)


# -- expected maps ---------------------------------------------------------------------------------
def test_expect_maps(saved: tuple[Path, ActorCritic, list[GridMap]]) -> None:
    path, _, maps = saved
    load_checkpoint(path, expect_maps=maps)
    load_checkpoint(path, expect_maps=[m.digest() for m in maps])
    other = make_maps(3, seed=99)
    wrong = [maps[0], other[1], maps[2]]
    with raises_naming(path / META_FILE, "checkpoint was trained on map .*, not ") as info:
        load_checkpoint(path, expect_maps=wrong)
    msg = str(info.value)
    assert maps[1].digest()[:12] in msg and other[1].digest()[:12] in msg
    with raises_naming(path / META_FILE, "holds 3 map"):
        load_checkpoint(path, expect_maps=maps[:2])


def test_expect_single_map(tmp_path: Path) -> None:
    model = make_model(1)
    (gm,) = make_maps(1)
    save_checkpoint(tmp_path / "ck", model, [gm], env_for(model))
    load_checkpoint(tmp_path / "ck", expect_maps=gm)
    other = gm.with_obstacles([(2, 2)] if (2, 2) not in (gm.start, gm.goal) else [(3, 2)], name="other")
    with raises_naming(tmp_path / "ck" / META_FILE, f"trained on map {gm.name}.*, not other"):
        load_checkpoint(tmp_path / "ck", expect_maps=other)


# -- save arguments ----------------------------------------------------------------------------------
def test_save_checks_arguments(tmp_path: Path) -> None:
    model = make_model(3)
    env = env_for(model)
    with pytest.raises(ConfigError, match="2 map"):
        save_checkpoint(tmp_path / "a", model, make_maps(2), env)
    with pytest.raises(ConfigError, match="5 x 5"):
        save_checkpoint(tmp_path / "a", model, generate_maps(5, 3), env)
    with pytest.raises(ConfigError, match="perceptive"):
        save_checkpoint(tmp_path / "a", model, make_maps(3), EnvConfig(observation="blind"))
    with pytest.raises(ConfigError, match="actions"):
        save_checkpoint(tmp_path / "a", model, make_maps(3), EnvConfig(connectivity=8))
    with pytest.raises(ConfigError, match="JSON"):
        save_checkpoint(tmp_path / "a", model, make_maps(3), env, report={"ratio": math.inf})
    with pytest.raises(ConfigError, match="JSON"):
        save_checkpoint(tmp_path / "a", model, make_maps(3), env, extra={"obj": object()})
    assert list(tmp_path.iterdir()) == []


def test_save_refuses_to_replace_non_checkpoint(tmp_path: Path) -> None:
    model = make_model(1)
    maps = make_maps(1)
    (tmp_path / "data").mkdir()
    (tmp_path / "data" / "precious.txt").write_text("keep me")
    with raises_naming(tmp_path / "data", "not replacing"):
        save_checkpoint(tmp_path / "data", model, maps, env_for(model))
    assert (tmp_path / "data" / "precious.txt").read_text() == "keep me"
    (tmp_path / "file").write_text("x")
    with raises_naming(tmp_path / "file", "not a directory"):
        save_checkpoint(tmp_path / "file", model, maps, env_for(model))
    (tmp_path / "empty").mkdir()
    save_checkpoint(tmp_path / "empty", model, maps, env_for(model))
    assert_same_predictions(model, load_checkpoint(tmp_path / "empty").model)


# -- atomic saves --------------------------------------------------------------------------------
@pytest.mark.parametrize("exchange", [True, False])
def test_save_replaces_existing_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, exchange: bool) -> None:
    if not exchange:
        monkeypatch.setattr(ckpt_mod, "_rename_exchange", lambda a, b: False)
    maps = make_maps(2)
    old, new = make_model(2, seed=1), make_model(2, seed=2)
    path = tmp_path / "ck"
    save_checkpoint(path, old, maps, env_for(old), extra={"v": 1})
    save_checkpoint(path, new, maps, env_for(new), extra={"v": 2})
    ck = load_checkpoint(path)
    assert ck.extra == {"v": 2}
    assert_same_predictions(new, ck.model)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]


def test_failed_save_keeps_old_checkpoint(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    maps = make_maps(2)
    old, new = make_model(2, seed=1), make_model(2, seed=2)
    path = tmp_path / "ck"
    save_checkpoint(path, old, maps, env_for(old), extra={"v": 1})
    before = {p.name: p.read_bytes() for p in path.iterdir()}
    seen: list[Path] = []
    real_save = ckpt_mod._write_weights

    def failing_save(tensors, filename, metadata=None):  # type: ignore[no-untyped-def]
        target = Path(filename)
        assert target.parent.is_dir() and target.parent != path
        assert target.parent.parent == tmp_path
        seen.append(target.parent)
        real_save(tensors, filename, metadata=metadata)  # a complete file in the temp dir ...
        raise OSError("disk full")  # ... and then the failure

    monkeypatch.setattr(ckpt_mod, "_write_weights", failing_save)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(path, new, maps, env_for(new), extra={"v": 2})
    monkeypatch.undo()
    assert seen and not seen[0].exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ck"]  # no temp dir left
    assert {p.name: p.read_bytes() for p in path.iterdir()} == before
    ck = load_checkpoint(path)
    assert ck.extra == {"v": 1}
    assert_same_predictions(old, ck.model)


def test_failed_first_save_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    model = make_model(1)

    def failing_save(*args: object, **kwargs: object) -> None:
        raise RuntimeError("boom")

    monkeypatch.setattr(ckpt_mod, "_write_weights", failing_save)
    with pytest.raises(RuntimeError, match="boom"):
        save_checkpoint(tmp_path / "ck", model, make_maps(1), env_for(model))
    assert list(tmp_path.iterdir()) == []


def test_killed_save_keeps_old_checkpoint(tmp_path: Path) -> None:
    """A process killed (os._exit) in the middle of a save leaves the old checkpoint in place."""
    maps = make_maps(2)
    old = make_model(2, seed=1)
    path = tmp_path / "ck"
    save_checkpoint(path, old, maps, env_for(old), extra={"v": 1})
    script = textwrap.dedent(
        f"""
        import os
        import gradband.agents.checkpoint as ckpt_mod
        from gradband.agents.checkpoint import save_checkpoint, load_checkpoint
        ck = load_checkpoint({str(path)!r})
        with __import__("torch").no_grad():
            for p in ck.model.parameters():
                p.add_(1.0)
        real_save = ckpt_mod._write_weights
        def dying_save(*a, **k):
            real_save(*a, **k)
            os._exit(9)  # killed after the weights were written, before the JSON
        ckpt_mod._write_weights = dying_save
        save_checkpoint({str(path)!r}, ck.model, ck.maps, ck.env_config, extra={{"v": 2}})
        """
    )
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert res.returncode == 9, res.stderr
    ck = load_checkpoint(path)
    assert ck.extra == {"v": 1}
    assert_same_predictions(old, ck.model)
