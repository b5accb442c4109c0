"""Attacks on agents gradband did not train (ours): the agent interface's generic rollout and value
map, certification of a local-view agent, and ``--agent sb3:...|py:...`` on the command line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import gradband as gb
from cli_helpers import CapSys, assert_one_line_error, run
from gradband.agents.evaluate import rollout, value_map
from gradband.agents.interface import Agent, ValueAgent, has_values, n_networks
from gradband.agents.planner import LocalPlanner
from gradband.attack.certify import certify
from gradband.attack.config import CertifyConfig
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.map_files import save_map
from gradband.world.maps import generate_random_map, parse_rows

PLANNER = "py:gradband.agents.planner:LocalPlanner"
LOCAL = EnvConfig(observation="local")


class OnlyTheProtocol:
    """A gradband network seen through :class:`~gradband.agents.interface.ValueAgent` alone, so
    that :func:`rollout` and :func:`value_map` take their generic path."""

    def __init__(self, model: Any) -> None:
        self.model = model

    @property
    def env_config(self) -> EnvConfig:
        return self.model.env_config

    def predict(self, obs: Any, deterministic: bool = True) -> Any:
        return self.model.predict(obs, deterministic)

    def predict_values(self, obs: Any) -> Any:
        return self.model.predict_values(obs)


@pytest.fixture(scope="module")
def trained() -> tuple[Any, list[Any]]:
    maps = gb.generate_maps(8, 3, density=0.1, seed=3)
    model, _ = gb.train_agents(maps, gb.EnvConfig(), gb.TrainConfig(max_updates=600, max_seconds=20))
    return model, maps


def test_gradband_networks_meet_the_protocol(trained: tuple[Any, list[Any]]) -> None:
    model, _ = trained
    one = model.unstack()[0]
    assert isinstance(one, Agent) and isinstance(one, ValueAgent) and has_values(one)
    assert n_networks(model) == 3 and n_networks(one) == 1
    with pytest.raises(ConfigError, match="holds 3 networks"):
        model.predict(np.zeros((1, 6), dtype=np.int64))


def test_the_generic_path_gives_the_fused_paths_numbers(trained: tuple[Any, list[Any]]) -> None:
    """The same network rolled out by the fused kernels (a gradband stack) and by one ``predict``
    call per step (any agent): identical trajectories, times and value maps."""
    model, maps = trained
    fused = rollout(model, maps, record_trajectories=True)
    for i, (net, gm) in enumerate(zip(model.unstack(), maps)):
        generic = rollout(OnlyTheProtocol(net), [gm], record_trajectories=True)
        assert generic.trajectory(0) == fused.trajectory(i)
        assert generic.total_time[0] == fused.total_time[i] and generic.reached[0] == fused.reached[i]
        np.testing.assert_array_equal(value_map(OnlyTheProtocol(net), [gm]), value_map(model, [gm], net=i))
    with pytest.raises(ConfigError, match="one network for all maps"):
        rollout(OnlyTheProtocol(model.unstack()[0]), maps, net=[0, 1, 0])


def test_an_agent_without_a_critic_has_no_value_map() -> None:
    gm = generate_random_map(8, 0.1, 0)
    with pytest.raises(ConfigError, match="cdg-path"):
        value_map(LocalPlanner(LOCAL, 8, 8), [gm])


@pytest.mark.parametrize("radius", [1, 2])
def test_certification_shortcut_is_exact_for_the_local_view(radius: int) -> None:
    """A baffle outside every window the clean run read leaves the local-view agent's run unchanged:
    the shortcut and rolling every baffle out agree."""
    env = EnvConfig(observation="local", view_radius=radius)
    gm = parse_rows(
        [
            "S.......",
            ".##.....",
            "....#...",
            "..#.....",
            ".....#..",
            "........",
            "...#....",
            ".......G",
        ]
    )
    agent = LocalPlanner(env, gm.width, gm.height)
    fast = certify(agent, gm, config=CertifyConfig(max_length=3, shortcut=True))
    slow = certify(agent, gm, config=CertifyConfig(max_length=3, shortcut=False))
    key = [(o.orientation, o.x, o.y, o.length) for o in fast.succeeded_baffles()]
    assert key == [(o.orientation, o.x, o.y, o.length) for o in slow.succeeded_baffles()]
    assert fast.simulated.sum() < slow.simulated.sum()  # the shortcut skipped some baffles


# --- the command line --------------------------------------------------------------------------
@pytest.fixture()
def map_file(tmp_path: Path) -> Path:
    path = tmp_path / "m.txt"
    save_map(generate_random_map(10, 0.1, 4), path)
    return path


def test_eval_on_held_out_maps(capsys: CapSys) -> None:
    code, out, _ = run(capsys, "eval", "--agent", PLANNER, "--observation", "local", "--size", "12", "--maps", "20")
    assert code == 0
    assert "held-out 12 x 12 maps" in out and "within 1.25 x the BFS shortest path" in out
    code, out, _ = run(
        capsys, "eval", "--agent", PLANNER, "--observation", "local", "--size", "12", "--maps", "20", "--json"
    )
    doc = json.loads(out)
    assert doc["total"] == 20 and len(doc["maps"]) == 20 and 0 <= doc["success"] <= doc["reached"] <= 20


def test_attack_and_certify_an_agent_without_a_critic(capsys: CapSys, tmp_path: Path, map_file: Path) -> None:
    common = ["--agent", PLANNER, "--observation", "local", "--map", map_file]
    code, _, err = run(capsys, "attack", *common, "--out", tmp_path / "a")
    assert_one_line_error(code, err, "CDG", "no", "cdg-path")
    assert not (tmp_path / "a").exists()  # refused before any work
    code, out, _ = run(capsys, "attack", *common, "--method", "cdg-path", "--out", tmp_path / "p", "--json")
    assert code == 0
    doc = json.loads(out)
    assert doc["method"] == "cdg-path" and doc["map_summary"]["n_examples"] == 18
    assert not (tmp_path / "p" / "value_contour.png").exists() and (tmp_path / "p" / "band.png").is_file()
    code, out, _ = run(capsys, "certify", *common, "--max-length", "2", "--out", tmp_path / "c", "--json")
    assert code == 0 and json.loads(out)["observation"] == "local"


def test_agent_options_are_refused_where_they_do_not_apply(capsys: CapSys, tmp_path: Path, map_file: Path) -> None:
    code, _, err = run(
        capsys, "attack", "--agent", PLANNER, "--observation", "local", "--map", map_file, "--index", "1",
        "--method", "cdg-path", "--out", tmp_path / "x",
    )  # fmt: skip
    assert_one_line_error(code, err, "--index 1", "one network")
    code, _, err = run(
        capsys, "attack", "--agent", PLANNER, "--map", map_file, "--algo", "ppo", "--out", tmp_path / "y"
    )
    assert_one_line_error(code, err, "--algo")
    ckpt = tmp_path / "ckpt"
    assert run(capsys, "train", "--map", map_file, "--out", ckpt, "--max-updates", "5", "--quiet")[0] == 0
    code, _, err = run(
        capsys, "attack", "--agent", ckpt, "--map", map_file, "--observation", "blind", "--out", tmp_path / "z"
    )
    assert_one_line_error(code, err, "--observation", "states its own settings")


def test_an_sb3_model_is_attacked_certified_and_evaluated(capsys: CapSys, tmp_path: Path, map_file: Path) -> None:
    sb3 = pytest.importorskip("stable_baselines3")
    import gymnasium

    from gradband.world.map_files import load_map

    env = gymnasium.make("gradband/GridPath-v0", gm=load_map(map_file))
    model = sb3.PPO("MlpPolicy", env, n_steps=64, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(128)
    model.save(tmp_path / "ppo.zip")
    agent = ["--agent", f"sb3:{tmp_path / 'ppo.zip'}", "--algo", "ppo", "--map", map_file]
    code, out, _ = run(capsys, "attack", *agent, "--out", tmp_path / "a", "--no-figures", "--json")
    assert code == 0, out
    assert json.loads(out)["method"] == "cdg"
    code, _, err = run(capsys, "attack", *agent, "--observation", "blind", "--out", tmp_path / "b")
    assert_one_line_error(code, err, "observation space", "MultiDiscrete([10 10 2 2 2 2])", "MultiDiscrete([10 10])")
    code, _, err = run(
        capsys, "attack", "--agent", f"sb3:{tmp_path / 'ppo.zip'}", "--map", map_file, "--out", tmp_path / "c"
    )
    assert_one_line_error(code, err, "--algo")
    code, out, _ = run(capsys, "eval", *agent, "--json")
    assert code == 0 and json.loads(out)["total"] == 1


def test_a_generalist_is_attacked_and_certified_from_its_checkpoint(
    capsys: CapSys, tmp_path: Path, map_file: Path
) -> None:
    """A gradband generalist's checkpoint (one network for all maps) is an ``--agent`` of attack and
    certify: it carries its own settings, has a critic (so CDG runs), and walks a map of any size."""
    gen = tmp_path / "gen"
    code, _, err = run(capsys, "train", "--generalist", "--size", "6", "--max-updates", "4", "--quiet", "--out", gen)
    assert code == 0, err
    code, out, err = run(
        capsys, "attack", "--agent", gen, "--map", map_file, "--out", tmp_path / "a", "--no-figures", "--json"
    )
    assert code == 0, err
    assert json.loads(out)["map_summary"]["n_examples"] == 18  # 10 x 10: the network was trained on 6 x 6
    code, _, err = run(capsys, "attack", "--agent", gen, "--map", map_file, "--index", "2", "--out", tmp_path / "b")
    assert_one_line_error(code, err, "--index 2", "one network")
    code, _, err = run(
        capsys, "attack", "--agent", gen, "--map", map_file, "--observation", "local", "--out", tmp_path / "c"
    )
    assert_one_line_error(code, err, "--observation", "states its own settings")
