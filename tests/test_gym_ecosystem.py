"""The environment as the Gymnasium ecosystem uses it: ``gymnasium.make`` with flat keyword
arguments, ``rgb_array`` / ``ansi`` rendering, ``max_episode_steps``, the procedural id
``gradband/GridPathRandom-v0``, ``gymnasium.make_vec`` and Stable-Baselines3's ``make_vec_env``
(skipped when Stable-Baselines3 is not installed).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from matplotlib.colors import to_rgb

from gradband.errors import ConfigError
from gradband.world.env import (
    ENV_ID,
    RANDOM_ENV_ID,
    EnvConfig,
    GridPathEnv,
    GridPathRandomEnv,
    frame_cell_px,
)
from gradband.world.maps import generate_random_map, parse_rows
from gradband.world.render import GOAL_COLOR, OBSTACLE_COLOR, ROBOT_COLOR, START_COLOR

IDS = [ENV_ID, RANDOM_ENV_ID]
UP, RIGHT, DOWN = 0, 1, 2

LINE = parse_rows(["S...G"])


def rgb8(color: str) -> list[int]:
    return [round(c * 255) for c in to_rgb(color)]


def episode_length(env: gymnasium.Env[Any, Any], action: int = UP) -> tuple[int, bool, bool]:
    """Steps until the episode ends playing ``action`` (UP from the start (0, 0) always collides)."""
    env.reset(seed=0)
    n = 0
    while True:
        _, _, terminated, truncated, _ = env.step(action)
        n += 1
        if terminated or truncated:
            return n, terminated, truncated


# ---------------------------------------------------------------------------------------------
# Flat keyword arguments
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_flat_config_kwargs(env_id: str) -> None:
    env = gymnasium.make(env_id, size=8, observation="blind", connectivity=8, collision="terminate", step_cost=0.02)
    inner = env.unwrapped
    assert inner.config == EnvConfig(observation="blind", connectivity=8, collision="terminate", step_cost=0.02)
    assert env.action_space == gymnasium.spaces.Discrete(8)
    obs, _ = env.reset(seed=3)
    assert obs.shape == (2,) and obs.tolist() == [0, 0]
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_config_object_still_works(env_id: str) -> None:
    cfg = EnvConfig(observation="blind", shaping=False)
    env = gymnasium.make(env_id, size=6, config=cfg)
    assert env.unwrapped.config == cfg
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_bad_kwargs_are_config_errors(env_id: str) -> None:
    with pytest.raises(ConfigError, match="'bogus'"):
        gymnasium.make(env_id, size=6, bogus=1)
    with pytest.raises(ConfigError, match="not both"):
        gymnasium.make(env_id, size=6, config=EnvConfig(), connectivity=8)
    with pytest.raises(ConfigError, match="connectivity"):
        gymnasium.make(env_id, size=6, connectivity=6)


def test_seed_names_the_map_seed_of_the_fixed_map() -> None:
    assert GridPathEnv(size=9, seed=4).map == generate_random_map(9, 0.1, 4) == GridPathEnv(size=9, map_seed=4).map
    assert GridPathEnv(size=9, seed=4).map != GridPathEnv(size=9).map
    with pytest.raises(ConfigError, match="seed and map_seed"):
        GridPathEnv(size=9, seed=4, map_seed=4)


# ---------------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("mode", [None, "rgb_array", "ansi"])
def test_check_env_with_each_render_mode(env_id: str, mode: str | None) -> None:
    # check_env also makes the env again through its spec in every mode of metadata.
    env = gymnasium.make(env_id, size=7, density=0.2, render_mode=mode)
    check_env(env.unwrapped)
    env.close()


def test_metadata_declares_the_modes() -> None:
    assert GridPathEnv.metadata["render_modes"] == ["rgb_array", "ansi"]
    assert GridPathEnv.metadata["render_fps"] > 0
    with pytest.raises(ConfigError, match="render_mode"):
        GridPathEnv(LINE, render_mode="human")
    with pytest.raises(ConfigError, match="render_mode"):
        GridPathRandomEnv(size=5, render_mode="rgb")
    env = GridPathEnv(LINE)
    env.reset()
    assert env.render() is None


def test_rgb_array_frame() -> None:
    gm = parse_rows(["S.#", "...", "#.G"])
    env = GridPathEnv(gm, render_mode="rgb_array")
    env.reset()
    env.step(RIGHT)  # robot to (1, 0)
    frame = env.render()
    px = frame_cell_px(gm)
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape == (3 * px, 3 * px, 3)

    def centre(x: int, y: int) -> list[int]:
        return frame[y * px + px // 2, x * px + px // 2].tolist()

    def corner(x: int, y: int) -> list[int]:
        return frame[y * px, x * px].tolist()

    assert centre(1, 0) == rgb8(ROBOT_COLOR)
    assert corner(1, 0) != rgb8(ROBOT_COLOR)  # the robot is a square inside its cell
    assert centre(0, 0) == rgb8(START_COLOR)
    assert centre(2, 2) == rgb8(GOAL_COLOR)
    assert centre(2, 0) == rgb8(OBSTACLE_COLOR) and centre(0, 2) == rgb8(OBSTACLE_COLOR)
    assert centre(1, 1) == [255, 255, 255]
    env.step(DOWN)
    assert env.render()[1 * px + px // 2, 1 * px + px // 2].tolist() == rgb8(ROBOT_COLOR)


def test_rgb_array_frame_size_is_capped() -> None:
    assert frame_cell_px(generate_random_map(20, 0.1, 0)) == 16
    env = GridPathEnv(size=200, density=0.0, render_mode="rgb_array")
    env.reset()
    frame = env.render()
    assert frame.shape == (1000, 1000, 3)


def test_ansi_frame_shows_the_robot() -> None:
    env = GridPathEnv(LINE, render_mode="ansi")
    env.reset()
    assert env.render() == "S...G\n"  # on the start the S stays
    env.step(RIGHT)
    env.step(RIGHT)
    assert env.render() == "S*@.G\n"


# ---------------------------------------------------------------------------------------------
# max_episode_steps
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_max_episode_steps_is_honoured(env_id: str) -> None:
    default = gymnasium.make(env_id, size=10)
    assert default.spec is not None and default.spec.max_episode_steps is None
    assert episode_length(default) == (80, False, True)  # the env's own T_max = 4 (H + W)
    longer = gymnasium.make(env_id, size=10, max_episode_steps=200)
    assert longer.spec is not None and longer.spec.max_episode_steps == 200
    assert longer.unwrapped.max_steps == 200
    assert episode_length(longer) == (200, False, True)
    # max_episode_steps wins over EnvConfig.max_steps, both ways.
    assert episode_length(gymnasium.make(env_id, size=10, max_steps=50, max_episode_steps=120)) == (120, False, True)
    assert episode_length(gymnasium.make(env_id, size=10, max_steps=50, max_episode_steps=7)) == (7, False, True)
    assert episode_length(gymnasium.make(env_id, size=10, max_steps=50)) == (50, False, True)
    # -1: no TimeLimit; the env keeps its own limit.
    assert episode_length(gymnasium.make(env_id, size=10, max_episode_steps=-1)) == (80, False, True)


def test_max_episode_steps_survives_a_second_episode_and_spec_make() -> None:
    env = gymnasium.make(RANDOM_ENV_ID, size=6, max_episode_steps=30)
    assert episode_length(env) == (30, False, True)
    env.reset()  # a new map: the limit stays
    assert env.unwrapped.max_steps == 30
    again = env.spec.make()
    assert episode_length(again) == (30, False, True)


# ---------------------------------------------------------------------------------------------
# The procedural id
# ---------------------------------------------------------------------------------------------
def test_random_env_map_per_seed() -> None:
    env = gymnasium.make(RANDOM_ENV_ID, size=9, density=0.25, connectivity=8)
    maps = {}
    for s in (0, 1, 2, 0):
        _, info = env.reset(seed=s)
        assert info["map_seed"] == s
        assert env.unwrapped.map == generate_random_map(9, 0.25, s, connectivity=8)
        maps.setdefault(s, env.unwrapped.map)
    assert len({m.to_text() for m in maps.values()}) == 3


def test_random_env_new_map_without_seed_reproducible_after_a_seed() -> None:
    def sequence(env: gymnasium.Env[Any, Any]) -> list[str]:
        env.reset(seed=11)
        out = [env.unwrapped.map.to_text()]
        for _ in range(4):
            _, info = env.reset()
            assert isinstance(info["map_seed"], int)
            out.append(env.unwrapped.map.to_text())
        return out

    a = sequence(gymnasium.make(RANDOM_ENV_ID, size=8, density=0.3))
    b = sequence(gymnasium.make(RANDOM_ENV_ID, size=8, density=0.3))
    assert a == b
    assert len(set(a)) == 5  # a new layout at every reset


def test_random_env_constructor_seed() -> None:
    env = GridPathRandomEnv(size=8, density=0.3, seed=5)
    _, info = env.reset()
    assert info["map_seed"] == 5 and env.map == generate_random_map(8, 0.3, 5)
    _, info = env.reset()
    second = env.map
    assert second != generate_random_map(8, 0.3, 5)
    other = GridPathRandomEnv(size=8, density=0.3, seed=5)
    other.reset()
    other.reset()
    assert other.map == second


def test_random_env_plays_a_given_map() -> None:
    env = GridPathRandomEnv(size=5)
    _, info = env.reset(seed=0, options={"map": parse_rows(["S...G", ".....", ".....", ".....", "....."])})
    assert info["map_seed"] is None and env.map.goal == (4, 0)


# ---------------------------------------------------------------------------------------------
# Vector environments
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_make_vec(env_id: str) -> None:
    envs = gymnasium.make_vec(env_id, num_envs=4, vectorization_mode="sync", size=8, density=0.2)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (4, 6) and obs[:, :2].tolist() == [[0, 0]] * 4
    texts = [e.unwrapped.map.to_text() for e in envs.envs]
    if env_id == RANDOM_ENV_ID:
        assert info["map_seed"].tolist() == [0, 1, 2, 3]
        assert texts == [generate_random_map(8, 0.2, s).to_text() for s in range(4)]
        assert len(set(texts)) == 4
    else:
        assert len(set(texts)) == 1
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs, reward, terminated, truncated, info = envs.step(rng.integers(4, size=4))
        assert obs in envs.observation_space and reward.shape == (4,)
    envs.close()


# ---------------------------------------------------------------------------------------------
# Stable-Baselines3 (optional extra; skipped without it)
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", IDS + ["gradband.world.registration:" + RANDOM_ENV_ID])
def test_sb3_make_vec_env(env_id: str) -> None:
    sb3_env_util = pytest.importorskip("stable_baselines3.common.env_util")
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    venv = sb3_env_util.make_vec_env(env_id, n_envs=3, seed=0, env_kwargs={"size": 8, "density": 0.2})
    assert venv.render_mode == "rgb_array"  # make_vec_env asks for it
    obs = venv.reset()
    assert obs.shape == (3, 6)
    texts = [m.to_text() for m in venv.get_attr("map")]
    assert len(set(texts)) == (3 if "Random" in env_id else 1)
    for _ in range(50):
        obs, reward, done, infos = venv.step(np.array([venv.action_space.sample() for _ in range(3)]))
        assert obs.shape == (3, 6) and reward.shape == (3,)
    frames = venv.get_images()
    assert all(f.dtype == np.uint8 and f.shape == (128, 128, 3) for f in frames)
    venv.close()
    sb3_check_env(gymnasium.make(env_id, size=8).unwrapped)


def test_both_ids_registered_with_string_entry_points() -> None:
    from gradband.world.registration import ENTRY_POINT, LIMIT_WRAPPER, RANDOM_ENTRY_POINT

    for env_id, entry_point in ((ENV_ID, ENTRY_POINT), (RANDOM_ENV_ID, RANDOM_ENTRY_POINT)):
        spec = gymnasium.registry[env_id]
        assert spec.entry_point == entry_point and isinstance(entry_point, str)
        assert [w.entry_point for w in spec.additional_wrappers] == [LIMIT_WRAPPER]
        assert spec.max_episode_steps is None
