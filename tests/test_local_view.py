"""The ``"local"`` observation (window of blocked flags + destination offset) and the local planner.

Spec (gradband.world.env's docstring): the (2r+1) x (2r+1) window row-major (dy outer, dx
inner), 1.0 blocked (obstacle or outside the map), then ``(goal - pos) / (W, H)``; float32, a
``Box`` space; VecGridEnv gives exactly GridPathEnv's observations; :class:`LocalPlanner` reads
only the observation.
"""

from __future__ import annotations

import itertools
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from gradband.agents.config import ModelConfig
from gradband.agents.models import ActorCritic, agent_env_config, model_env_mismatch
from gradband.agents.planner import LocalPlanner
from gradband.errors import ConfigError
from gradband.world.env import MAX_VIEW_RADIUS, EnvConfig, GridPathEnv, GridPathRandomEnv
from gradband.world.maps import GridMap, generate_maps, generate_random_map, parse_rows
from gradband.world.vec_env import VecGridEnv
from test_vec_env import REWARD_ATOL, REWARD_RTOL, Reference

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
LOCAL = EnvConfig(observation="local")  # r = 2 by default

#: 4 x 3, start (0, 0), destination (3, 2).
SMALL = parse_rows(
    [
        "S.#.",
        "....",
        "#..G",
    ]
)


def window(obs: np.ndarray, radius: int) -> np.ndarray:
    side = 2 * radius + 1
    return obs[: side * side].reshape(side, side)


# ---------------------------------------------------------------------------------------------
# The settings
# ---------------------------------------------------------------------------------------------
def test_config_and_obs_dim() -> None:
    assert LOCAL.view_radius == 2 and LOCAL.obs_dim() == 27
    assert EnvConfig(observation="local", view_radius=3).obs_dim() == 51
    assert EnvConfig(observation="local", view_radius=1).obs_dim() == 11
    assert EnvConfig(view_radius=3).obs_dim() == 6  # unused by the other presets


@pytest.mark.parametrize("bad", [0, -1, MAX_VIEW_RADIUS + 1, 2.0, True, "2"])
def test_view_radius_is_validated(bad: object) -> None:
    with pytest.raises(ConfigError, match="view_radius must be an integer in 1..10"):
        EnvConfig(observation="local", view_radius=bad)  # type: ignore[arg-type]


def test_unknown_observation_names_local() -> None:
    with pytest.raises(ConfigError, match="'perceptive', 'blind' or 'local'"):
        EnvConfig(observation="egocentric")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# The observation (GridPathEnv)
# ---------------------------------------------------------------------------------------------
def test_spec_at_the_start_outside_is_blocked() -> None:
    env = GridPathEnv(SMALL, LOCAL)
    obs, _ = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (27,) and obs in env.observation_space
    # Robot at (0, 0): rows y = -2 .. 2, columns x = -2 .. 2; outside the map is blocked.
    want = np.array(
        [
            [1, 1, 1, 1, 1],  # y = -2
            [1, 1, 1, 1, 1],  # y = -1
            [1, 1, 0, 0, 1],  # y = 0: x = 0 (the robot), x = 1 free, x = 2 obstacle
            [1, 1, 0, 0, 0],  # y = 1
            [1, 1, 1, 0, 0],  # y = 2: (0, 2) obstacle
        ],
        dtype=np.float32,
    )
    np.testing.assert_array_equal(window(obs, 2), want)
    assert obs[-2] == np.float32(3 / 4) and obs[-1] == np.float32(2 / 3)  # (goal - pos) / (W, H)


def test_spec_after_moves_row_major_and_destination_free() -> None:
    env = GridPathEnv(SMALL, EnvConfig(observation="local", view_radius=1))
    env.reset()
    for a in (DOWN, RIGHT, RIGHT):  # to (2, 1)
        obs, *_ = env.step(a)
    assert obs.shape == (11,)
    # Entry (dy + 1) * 3 + (dx + 1) is cell (2 + dx, 1 + dy).
    want = np.array([[0, 1, 0], [0, 0, 0], [0, 0, 0]], dtype=np.float32)  # (2, 0) obstacle; (3, 2) is G
    np.testing.assert_array_equal(window(obs, 1), want)
    assert obs[4] == 0.0  # the centre: the robot's own cell
    np.testing.assert_array_equal(obs[-2:], np.array([1 / 4, 1 / 3], dtype=np.float32))
    obs, _, terminated, *_ = env.step(RIGHT)
    assert not terminated
    obs, _, terminated, *_ = env.step(DOWN)  # the destination
    assert terminated and obs[-2] == 0.0 and obs[-1] == 0.0


def test_offsets_are_negative_left_and_above_the_destination() -> None:
    gm = parse_rows(["G....", ".....", "....S"])  # start (4, 2), goal (0, 0)
    obs, _ = GridPathEnv(gm, LOCAL).reset()
    assert obs[-2] == np.float32(-4 / 5) and obs[-1] == np.float32(-2 / 3)
    # Right of and below the robot is outside the map.
    w = window(obs, 2)
    assert w[:, 3:].all() and w[3:, :].all() and not w[:3, :3].any()


def test_window_matches_the_map_cell_by_cell() -> None:
    gm = generate_random_map(9, 0.35, seed=3)
    r = 3
    env = GridPathEnv(gm, EnvConfig(observation="local", view_radius=r))
    env.reset()
    rng = np.random.default_rng(0)
    for _ in range(40):
        obs, _, term, trunc, info = env.step(int(rng.integers(4)))
        if term or trunc:
            obs, info = env.reset()
        x, y = info["position"]
        w = window(obs, r)
        for dy, dx in itertools.product(range(-r, r + 1), repeat=2):
            cx, cy = x + dx, y + dy
            blocked = not (0 <= cx < 9 and 0 <= cy < 9) or bool(gm.obstacles[cy, cx])
            assert w[dy + r, dx + r] == float(blocked)


def test_observation_space_box() -> None:
    env = GridPathEnv(SMALL, EnvConfig(observation="local", view_radius=3))
    space = env.observation_space
    assert isinstance(space, gymnasium.spaces.Box) and space.dtype == np.float32 and space.shape == (51,)
    assert (space.low[:49] == 0).all() and (space.high[:49] == 1).all()
    assert (space.low[49:] == -1).all() and (space.high[49:] == 1).all()


@pytest.mark.parametrize(("connectivity", "collision"), [(4, "block"), (8, "terminate")])
def test_check_env(connectivity: int, collision: str) -> None:
    config = EnvConfig(observation="local", connectivity=connectivity, collision=collision)  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make("gradband.world.registration:gradband/GridPath-v0", config=config, size=8)
        check_env(env.unwrapped)
        env.close()
        check_env(GridPathEnv(SMALL, config), skip_render_check=True)
        check_env(GridPathRandomEnv(config, size=7, density=0.2, seed=1), skip_render_check=True)


def test_seeded_determinism_random_maps() -> None:
    def episode(seed: int) -> list[np.ndarray]:
        env = GridPathRandomEnv(LOCAL, size=8, density=0.25)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        rng = np.random.default_rng(seed)
        for _ in range(30):
            obs, _, term, trunc, _ = env.step(int(rng.integers(4)))
            out.append(obs)
            if term or trunc:
                obs, _ = env.reset()
                out.append(obs)
        return out

    a, b, c = episode(4), episode(4), episode(5)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


# ---------------------------------------------------------------------------------------------
# VecGridEnv
# ---------------------------------------------------------------------------------------------
def _compare(vec: VecGridEnv, ref: Reference, rng: np.random.Generator, n_steps: int) -> int:
    """Step both with the same random actions; the number of episodes that ended."""
    ended = 0
    for _ in range(n_steps):
        actions = rng.integers(0, vec.n_actions, vec.num_envs)
        got = vec.step(actions)
        want = ref.step(actions)
        assert got.obs.dtype == np.float32 and got.final_obs.dtype == np.float32
        np.testing.assert_array_equal(got.final_obs, want["final"])
        np.testing.assert_array_equal(got.obs, want["obs"])
        np.testing.assert_array_equal(got.terminated, want["term"])
        np.testing.assert_array_equal(got.truncated, want["trunc"])
        np.testing.assert_array_equal(got.steps, want["steps"])
        np.testing.assert_allclose(got.reward, want["reward"], rtol=REWARD_RTOL, atol=REWARD_ATOL)
        np.testing.assert_array_equal(vec.observe(), want["obs"])
        ended += int(want["term"].sum() + want["trunc"].sum())
    return ended


@pytest.mark.parametrize(
    ("radius", "connectivity", "collision"),
    [(1, 4, "block"), (2, 8, "terminate"), (3, 4, "block"), (4, 4, "block"), (MAX_VIEW_RADIUS, 8, "block")],
)
def test_vec_env_matches_single_env_random_maps(radius: int, connectivity: int, collision: str) -> None:
    """r <= 3: the uint64 window masks; r >= 4: the gather from the padded grid."""
    config = EnvConfig(observation="local", view_radius=radius, connectivity=connectivity, collision=collision)  # type: ignore[arg-type]
    maps = generate_maps((5, 7), 3, density=0.25, seed=2, connectivity=connectivity)
    vec = VecGridEnv(maps, envs_per_map=4, config=config)
    assert vec.obs_dim == config.obs_dim()
    ref = Reference(maps, vec.map_index, config)
    np.testing.assert_array_equal(vec.reset(), ref.obs)
    assert _compare(vec, ref, np.random.default_rng(radius), 120) > 0


def test_vec_env_matches_single_env_ascii_maps_and_map_swap() -> None:
    maps = [SMALL, parse_rows(["S#..", "..#.", "#..G"])]
    config = EnvConfig(observation="local", view_radius=2, shaping=False)
    vec = VecGridEnv(maps, envs_per_map=3, config=config)
    ref = Reference(maps, vec.map_index, config)
    rng = np.random.default_rng(0)
    assert _compare(vec, ref, rng, 60) > 0
    other = parse_rows(["..S.", ".#..", "G..."])
    vec.set_maps([1], [other])  # the environments on slot 1 restart on the new map
    for b in np.flatnonzero(vec.map_index == 1):
        ref.restart(int(b), other)
    np.testing.assert_array_equal(vec.observe(), ref.obs)
    _compare(vec, ref, rng, 40)


@pytest.mark.parametrize("observation", ["perceptive", "blind", "local"])
def test_final_cell_is_the_cell_reached(observation: str) -> None:
    config = EnvConfig(observation=observation, max_steps=9)  # type: ignore[arg-type]
    maps = generate_maps(5, 2, density=0.2, seed=7)
    vec = VecGridEnv(maps, envs_per_map=3, config=config)
    envs = [GridPathEnv(maps[int(m)], config) for m in vec.map_index]
    for env in envs:
        env.reset()
    rng = np.random.default_rng(1)
    for _ in range(40):
        actions = rng.integers(0, 4, vec.num_envs)
        got = vec.step(actions)
        assert got.final_cell.dtype == np.int64 and got.final_cell.shape == (vec.num_envs,)
        for b, (env, a) in enumerate(zip(envs, actions)):
            _, _, term, trunc, info = env.step(int(a))
            x, y = info["position"]
            assert got.final_cell[b] == y * vec.width + x
            if term or trunc:
                env.reset()


def test_observation_dtypes_of_the_other_presets_unchanged() -> None:
    vec = VecGridEnv([SMALL], 2, EnvConfig())
    assert vec.reset().dtype == np.int32 and vec.step(np.zeros(2, dtype=np.int64)).final_obs.dtype == np.int32


# ---------------------------------------------------------------------------------------------
# The local planner
# ---------------------------------------------------------------------------------------------
def _episode(gm: GridMap, config: EnvConfig) -> tuple[bool, int]:
    planner = LocalPlanner(config, gm.width, gm.height)
    env = GridPathEnv(gm, config)
    obs, _ = env.reset()
    for _ in range(env.max_steps):
        obs, _, term, trunc, info = env.step(int(planner.predict(obs[None])[0]))
        if term or trunc:
            return bool(info["reached"]), int(info["steps"])
    raise AssertionError("the episode did not end")


@pytest.mark.parametrize(("radius", "connectivity"), [(1, 4), (2, 4), (3, 8)])
def test_planner_open_map_shortest_path(radius: int, connectivity: int) -> None:
    gm = GridMap(np.zeros((9, 12), dtype=np.bool_), (0, 0), (11, 8))
    config = EnvConfig(observation="local", view_radius=radius, connectivity=connectivity)  # type: ignore[arg-type]
    reached, steps = _episode(gm, config)
    assert reached and steps == gm.shortest_path_length(connectivity)


def test_planner_walks_around_a_wall() -> None:
    gm = parse_rows(
        [
            "S......",
            ".......",
            "######.",
            ".......",
            "......G",
        ]
    )
    config = EnvConfig(observation="local", view_radius=3)
    reached, steps = _episode(gm, config)
    assert reached and steps == gm.shortest_path_length(4) == 10


def test_planner_first_move_and_destination_in_view() -> None:
    env = GridPathEnv(parse_rows(["S.#", "..G"]), LOCAL)
    obs, _ = env.reset()
    planner = LocalPlanner(LOCAL, 3, 2)
    # (2, 1) is visible and reachable by (0, 0) -> (1, 0) -> (1, 1) -> (2, 1) or down first; the
    # planner goes to the destination, the first move of the lowest index among shortest paths.
    assert planner.predict(obs).tolist() == [RIGHT]
    assert planner.predict(np.stack([obs, obs])).dtype == np.int64


def test_planner_is_an_agent_and_refuses_other_presets() -> None:
    from gradband.agents.interface import Agent, has_values

    planner = LocalPlanner(LOCAL, 5, 5)
    assert isinstance(planner, Agent) and planner.env_config == LOCAL and not has_values(planner)
    with pytest.raises(ConfigError, match="'local' observation"):
        LocalPlanner(EnvConfig(), 5, 5)
    with pytest.raises(ConfigError, match="width"):
        LocalPlanner(LOCAL, 0, 5)
    with pytest.raises(ConfigError, match=r"shape \(B, 27\)"):
        planner.predict(np.zeros((2, 6), dtype=np.float32))


def test_planner_on_random_maps_through_vec_env() -> None:
    """The batched rollout of the benchmark on a few maps: the same actions as one map at a time."""
    maps = [generate_random_map(12, 0.1, seed=i) for i in range(6)]
    config = EnvConfig(observation="local", view_radius=2)
    planner = LocalPlanner(config, 12, 12)
    vec = VecGridEnv(maps, 1, config, rewards=False)
    obs = vec.reset()
    singles = [GridPathEnv(gm, config) for gm in maps]
    single_obs = np.stack([env.reset()[0] for env in singles])
    for _ in range(60):
        actions = planner.predict(obs)
        assert actions.tolist() == [int(planner.predict(o)[0]) for o in single_obs]
        obs = vec.step(actions).obs
        for b, (env, a) in enumerate(zip(singles, actions)):
            single_obs[b], _, term, trunc, _ = env.step(int(a))
            if term or trunc:
                single_obs[b] = env.reset()[0]
        np.testing.assert_array_equal(obs, single_obs)


# ---------------------------------------------------------------------------------------------
# gradband's per-map networks read positions: they refuse the local preset
# ---------------------------------------------------------------------------------------------
def test_per_map_network_refuses_local() -> None:
    mc = ModelConfig(height=5, width=5, perceptive=False)
    assert "env_config.observation = 'local'" in (model_env_mismatch(mc, LOCAL) or "")
    model = ActorCritic(mc, n_models=1, seed=0)
    with pytest.raises(ConfigError, match="env_config.observation = 'local' does not fit gradband's per-map"):
        model.env_config = LOCAL
    with pytest.raises(ConfigError, match="env_config.observation = 'local'"):
        agent_env_config(model, LOCAL)


def test_trainer_refuses_local() -> None:
    from gradband.agents.a2c import BatchedTrainer

    with pytest.raises(ConfigError, match="env_config.observation = 'local'"):
        BatchedTrainer([generate_random_map(5, 0.1, seed=0)], LOCAL)


def test_sweep_refuses_local_preset() -> None:
    from gradband.experiments.sweep_config import SweepConfig

    with pytest.raises(ConfigError, match="'local' observation preset cannot be swept"):
        SweepConfig(presets=("perceptive", "local"))
