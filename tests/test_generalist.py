"""The generalist (gradband.agents.generalist): one network for all maps, its PPO trainer, its
checkpoints, ``load_agent`` and ``gradband train --generalist`` / ``gradband eval --size``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cli_helpers import CapSys, assert_one_line_error, run
from generalist_helpers import TINY
from gradband.agents import generalist as G
from gradband.agents.evaluate import rollout, value_map
from gradband.agents.interface import Agent, ValueAgent, has_values
from gradband.agents.loading import load_agent
from gradband.errors import CheckpointError, ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, generate_maps
from gradband.world.vec_env import VecGridEnv

LOCAL = EnvConfig(observation="local")


def _obs(n: int = 7, size: int = 8, config: EnvConfig = LOCAL) -> np.ndarray:
    maps = generate_maps(size, n, density=0.2, seed=1)
    venv = VecGridEnv(maps, 1, config, rewards=False)
    venv.cell[:] = np.arange(n) + size  # a few cells of the second row
    return venv.observe().copy()


@pytest.fixture(scope="module")
def trained() -> tuple[G.GeneralistAgent, G.GeneralistReport]:
    return G.train_generalist(TINY, LOCAL)


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory, trained: tuple[G.GeneralistAgent, G.GeneralistReport]) -> Path:
    path = tmp_path_factory.mktemp("gen") / "ckpt"
    G.save_generalist(trained[0], path, trained[1])
    return path


# -- the agent --------------------------------------------------------------------------------
def test_agent_meets_the_protocol() -> None:
    agent = G.make_agent(G.GeneralistConfig(size=8), LOCAL)
    assert isinstance(agent, Agent) and isinstance(agent, ValueAgent) and has_values(agent)
    assert agent.env_config is LOCAL
    obs = _obs()
    act = agent.predict(obs)
    assert act.shape == (7,) and act.dtype == np.int64 and ((0 <= act) & (act < 4)).all()
    values = agent.predict_values(obs)
    assert values.shape == (7,) and values.dtype == np.float32 and np.isfinite(values).all()
    assert agent.predict(obs[0]).shape == (1,)
    torch.manual_seed(0)
    assert agent.predict(obs, deterministic=False).shape == (7,)
    with pytest.raises(ConfigError, match=r"shape \(B, 27\)"):
        agent.predict(np.zeros((2, 5), dtype=np.float32))
    with pytest.raises(ConfigError, match="'local' observation"):
        G.make_agent(G.GeneralistConfig(size=8), EnvConfig())
    # the generic paths of gradband take it: rollouts and the value map
    maps = generate_maps(8, 3, density=0.1, seed=2)
    assert rollout(agent, maps).total_time.shape == (3,)
    assert value_map(agent, maps).shape == (3, 8, 8)


def test_features_do_not_depend_on_the_map_size() -> None:
    """The same cell offset on a 10 x 10 and a 40 x 40 map gives the same features."""
    n = 25
    small = torch.zeros((1, n + 2))
    small[0, n:] = torch.tensor([3 / 10, 4 / 10])
    large = torch.zeros((1, n + 2))
    large[0, n:] = torch.tensor([3 / 40, 4 / 40])
    a, b = G.features(small, 2, 10, 10), G.features(large, 2, 40, 40)
    assert torch.allclose(a, b)
    assert torch.allclose(a[0, n : n + 2], torch.tensor([0.6, 0.8]))  # the direction
    assert torch.allclose(a[0, n + 2 : n + 4], torch.tensor([1.0, 1.0]))  # the near offset, saturated at r + 1


def test_config_is_validated() -> None:
    for bad in ({"hidden": ()}, {"hidden": (0,)}, {"lr": 0.0}, {"gamma": 1.5}, {"n_envs": 0}, {"max_seconds": -1.0}):
        with pytest.raises(ConfigError):
            G.GeneralistConfig(**bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="refresh_maps"):
        G.GeneralistConfig(n_envs=4, refresh_maps=8)
    cfg = G.GeneralistConfig(max_seconds=float("inf"), hidden=(8,))
    assert G.GeneralistConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ConfigError, match="shaping_gamma"):  # the shaping must keep the optimal policy
        G.train_generalist(G.GeneralistConfig(gamma=0.95), LOCAL)
    with pytest.raises(ConfigError, match="'local' observation"):
        G.train_generalist(G.GeneralistConfig(), EnvConfig())


def test_training_maps_never_are_held_out_maps() -> None:
    """Training and validation map seeds are at least 2**32; stream_map's (gradband eval's) are below."""
    cfg = G.GeneralistConfig(size=8, eval_maps=3)
    seeds = {G._map_seed(cfg.seed, tag, i) for tag in (G.TRAIN_TAG, G.VALID_TAG) for i in range(50)}
    assert len(seeds) == 100 and min(seeds) >= 2**32
    held = {gm.digest() for gm in generate_maps(8, 50, density=0.1, seed=0)}
    train = {G.training_map(cfg, i).digest() for i in range(50)}
    assert not held & train and not held & {gm.digest() for gm in G.validation_maps(cfg)}


# -- training ---------------------------------------------------------------------------------
def test_a_tiny_generalist_learns_open_maps(trained: tuple[G.GeneralistAgent, G.GeneralistReport]) -> None:
    agent, report = trained
    assert report.best_success == 1.0 and report.stopped == "target", report.summary()
    assert report.updates <= TINY.max_updates and report.seconds < 30
    empty = GridMap(np.zeros((6, 6), dtype=np.bool_), (0, 0), (5, 5))
    res = rollout(agent, [empty])
    assert res.reached[0] and res.total_time[0] <= 1.25 * 10
    assert report.history[0]["update"] == 0 and report.history[-1]["success"] == 1.0


def test_same_seed_same_weights() -> None:
    cfg = G.GeneralistConfig(size=6, hidden=(16,), n_envs=8, n_steps=8, refresh_maps=2, eval_maps=2, max_updates=3)
    a, ra = G.train_generalist(cfg, LOCAL)
    b, rb = G.train_generalist(cfg, LOCAL)
    c, _ = G.train_generalist(G.GeneralistConfig.from_dict({**cfg.to_dict(), "seed": 1}), LOCAL)
    for name, p in a.net.state_dict().items():
        assert torch.equal(p, b.net.state_dict()[name]), name
    assert any(not torch.equal(p, c.net.state_dict()[k]) for k, p in a.net.state_dict().items())
    # the training itself (its losses at the last update), not only the returned best network
    last_a, last_b = ({k: v for k, v in r.history[-1].items() if k != "seconds"} for r in (ra, rb))
    assert last_a == last_b and ra.updates == rb.updates == 3 and np.isfinite(last_a["loss_value"])


def test_save_best_leaves_a_checkpoint(tmp_path: Path) -> None:
    cfg = G.GeneralistConfig(
        size=6, hidden=(16,), n_envs=8, n_steps=8, refresh_maps=2, eval_maps=2, eval_every=1, max_updates=2
    )
    agent, report = G.train_generalist(cfg, LOCAL, save_best=tmp_path / "best")
    loaded = G.load_generalist(tmp_path / "best")
    assert loaded.report is not None and loaded.report["best_update"] == report.best_update
    obs = _obs(size=6)
    assert np.array_equal(loaded.agent.predict(obs), agent.predict(obs))


# -- checkpoints ------------------------------------------------------------------------------
def test_round_trip_gives_identical_predictions(
    saved: Path, trained: tuple[G.GeneralistAgent, G.GeneralistReport]
) -> None:
    agent = trained[0]
    assert sorted(p.name for p in saved.iterdir()) == [G.META_FILE, G.WEIGHTS_FILE]
    loaded = G.load_generalist(saved)
    obs = _obs(size=6)
    assert np.array_equal(loaded.agent.predict(obs), agent.predict(obs))
    assert np.array_equal(loaded.agent.predict_values(obs), agent.predict_values(obs))
    assert loaded.agent.config == agent.config and loaded.agent.env_config == agent.env_config
    assert loaded.report is not None and loaded.report["best_success"] == 1.0
    # load_agent recognises the directory; width / height tell it the maps' size
    via = load_agent(str(saved), width=12, height=12)
    assert isinstance(via, G.GeneralistAgent) and (via.width, via.height) == (12, 12)
    with pytest.raises(ConfigError, match="view_radius"):
        load_agent(str(saved), env_config=LOCAL.with_(view_radius=3))
    # saving again replaces the checkpoint, byte for byte the same
    before = {p.name: p.read_bytes() for p in saved.iterdir()}
    G.save_generalist(loaded.agent, saved, loaded.report)
    assert {p.name: p.read_bytes() for p in saved.iterdir()} == before


def _copy(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for p in src.iterdir():
        (dst / p.name).write_bytes(p.read_bytes())
    return dst


def _edit(path: Path, change: object) -> None:
    doc = json.loads((path / G.META_FILE).read_text())
    change(doc)  # type: ignore[operator]
    (path / G.META_FILE).write_text(json.dumps(doc))


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda d: d.update(format="other"), "format"),
        (lambda d: d.update(format_version=2), "format version"),
        (lambda d: d.update(surprise=1), "unknown key"),
        (lambda d: d.pop("weights_sha256"), "missing key"),
        (lambda d: d["config"].update(hidden=[64, 32]), "tensors do not match"),
        (lambda d: d["config"].update(lr=-1.0), "invalid config"),
        (lambda d: d["config"].update(bogus=3), "unknown key"),
        (lambda d: d["config"].update(n_envs="many"), "wrong type"),
        (lambda d: d["env_config"].update(observation="perceptive"), "'local' observation"),
        (lambda d: d["env_config"].update(step_cost=1e300), "outside"),
        (lambda d: d["tensors"].update({"policy.weight": [4, 99]}), "tensors do not match"),
        (lambda d: d.update(width=0), "width"),
        (lambda d: d.update(weights_sha256="0" * 64), "SHA-256 mismatch"),
    ],
)
def test_tampered_metadata_is_refused(saved: Path, tmp_path: Path, change: object, match: str) -> None:
    bad = _copy(saved, tmp_path / "bad")
    _edit(bad, change)
    with pytest.raises(CheckpointError, match=match) as info:
        G.load_generalist(bad)
    assert "\n" not in str(info.value) and str(bad) in str(info.value)


def test_wrong_weights_are_refused(saved: Path, tmp_path: Path) -> None:
    from gradband.agents.checkpoint import _write_weights

    # weights of another shape, the SHA-256 recomputed: refused by the shapes, before reading them
    bad = _copy(saved, tmp_path / "shape")
    (bad / G.WEIGHTS_FILE).unlink()
    agent = G.load_generalist(saved).agent
    tensors = {k: v.clone() for k, v in agent.net.state_dict().items()}
    tensors["value.weight"] = torch.zeros((1, 7))
    _write_weights(tensors, bad / G.WEIGHTS_FILE, {"format": G.FORMAT_NAME})
    import hashlib

    sha = hashlib.sha256((bad / G.WEIGHTS_FILE).read_bytes()).hexdigest()
    _edit(bad, lambda d: d.update(weights_sha256=sha))
    with pytest.raises(CheckpointError, match=r"generalist.safetensors: tensors do not match"):
        G.load_generalist(bad)
    # a flipped byte: the SHA-256
    flipped = _copy(saved, tmp_path / "flip")
    data = bytearray((flipped / G.WEIGHTS_FILE).read_bytes())
    data[-1] ^= 0xFF
    (flipped / G.WEIGHTS_FILE).write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="SHA-256 mismatch"):
        G.load_generalist(flipped)
    # a huge metadata file is refused before it is parsed
    huge = _copy(saved, tmp_path / "huge")
    (huge / G.META_FILE).write_bytes(b" " * (G.META_LIMIT + 1))
    with pytest.raises(CheckpointError, match="generalist.json"):
        G.load_generalist(huge)
    # missing files, a file instead of a directory, another directory in the way of a save
    missing = _copy(saved, tmp_path / "missing")
    (missing / G.WEIGHTS_FILE).unlink()
    with pytest.raises(CheckpointError, match="missing weights file"):
        G.load_generalist(missing)
    with pytest.raises(CheckpointError, match="not a generalist checkpoint directory"):
        G.load_generalist(saved / G.META_FILE)
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(CheckpointError, match="not replacing it"):
        G.save_generalist(agent, other)


# -- the command line -------------------------------------------------------------------------
def test_cli_train_and_eval_round_trip(capsys: CapSys, tmp_path: Path) -> None:
    out = tmp_path / "gen"
    args = ["train", "--generalist", "--size", "6", "--density", "0", "--max-updates", "4", "--quiet", "--out", out]
    code, stdout, err = run(capsys, *args, "--json")
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc["generalist"] is True and doc["updates"] <= 4 and doc["config"]["size"] == 6
    assert sorted(p.name for p in out.iterdir()) == [G.META_FILE, G.WEIGHTS_FILE]
    code, stdout, err = run(capsys, "eval", "--agent", out, "--size", "6", "--maps", "8", "--seed", "3", "--json")
    assert code == 0, err
    res = json.loads(stdout)
    assert res["total"] == 8 and res["observation"] == "local" and 0 <= res["success"] <= 8
    code, stdout, err = run(capsys, "eval", "--agent", out, "--size", "9", "--maps", "4", "--seed", "3")
    assert code == 0 and "held-out 9 x 9 maps" in stdout, err
    # a non-empty --out is refused without --force, and --force replaces it
    code, _, err = run(capsys, *args)
    assert_one_line_error(code, err, "not empty", "--force")
    code, _, err = run(capsys, *args, "--force")
    assert code == 0, err


def test_cli_errors(capsys: CapSys, tmp_path: Path) -> None:
    out = tmp_path / "x"
    code, _, err = run(capsys, "train", "--generalist", "--out", out)
    assert_one_line_error(code, err, "--generalist needs --size")
    code, _, err = run(capsys, "train", "--generalist", "--size", "6", "--maps", "3", "--out", out)
    assert_one_line_error(code, err, "--maps", "not for --generalist")
    code, _, err = run(capsys, "train", "--generalist", "--size", "6", "--view-radius", "11", "--out", out)
    assert_one_line_error(code, err, "view_radius must be an integer in 1..10")
    code, _, err = run(capsys, "train", "--size", "6", "--view-radius", "3", "--out", out)
    assert_one_line_error(code, err, "--view-radius applies to --generalist")
    assert not out.exists()
