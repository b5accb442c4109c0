"""Tests of gradband.world.env: Gymnasium compliance, registration, determinism and the documented spec.

Small maps are written as ASCII rows (``.`` free, ``#`` obstacle, ``S`` start, ``G`` goal).
Actions follow ``MOVES_4`` / ``MOVES_8``: 0 up, 1 right, 2 down, 3 left, then up-right,
down-right, down-left, up-left (y grows downwards).
"""

from __future__ import annotations

import itertools
import warnings
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given, reject, settings
from hypothesis import strategies as st

from gradband.errors import ConfigError, MapError
from gradband.world.env import ENV_ID, EnvConfig, GridPathEnv, blocked_bits, potential, register_envs
from gradband.world.maps import GridMap, generate_random_map, moves_for, parse_rows

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
UP_RIGHT, DOWN_RIGHT, DOWN_LEFT, UP_LEFT = 4, 5, 6, 7

SMALL = parse_rows(
    [
        "S.#",
        "...",
        "#.G",
    ]
)
#: A shortest path on SMALL (4 moves) and its actions.
SMALL_PATH_ACTIONS = [RIGHT, DOWN, DOWN, RIGHT]

#: Config without shaping: rewards are the plain step / collision / goal terms.
PLAIN = EnvConfig(shaping=False)

ALL_VARIANTS = list(itertools.product(("perceptive", "blind"), ("block", "terminate"), (4, 8)))


def variant_id(v: tuple[str, str, int]) -> str:
    return f"{v[0]}-{v[1]}-{v[2]}moves"


# ---------------------------------------------------------------------------------------------
# Gymnasium compliance
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("variant", ALL_VARIANTS, ids=variant_id)
def test_check_env_no_warning(variant: tuple[str, str, int]) -> None:
    observation, collision, connectivity = variant
    config = EnvConfig(observation=observation, collision=collision, connectivity=connectivity)  # type: ignore[arg-type]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        # Through gymnasium.make, so the env has a spec and check_env also tests render modes.
        env = gymnasium.make("gradband.world.registration:gradband/GridPath-v0", config=config, size=8)
        check_env(env.unwrapped)
        env.close()
        # And built directly on a hand-made map.
        check_env(GridPathEnv(SMALL, config), skip_render_check=True)


def test_gymnasium_make_with_size() -> None:
    env = gymnasium.make("gradband.world.registration:gradband/GridPath-v0", size=10)
    assert ENV_ID in gymnasium.registry
    inner = env.unwrapped
    assert isinstance(inner, GridPathEnv)
    assert inner.map.shape == (10, 10)
    assert inner.map == generate_random_map(10, 0.1, 0)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["position"] == (0, 0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs in env.observation_space and isinstance(reward, float)
    env.close()


def test_gymnasium_make_with_map_and_register_idempotent() -> None:
    register_envs()
    register_envs()
    env = gymnasium.make(ENV_ID, gm=SMALL, config=PLAIN, render_mode="ansi")
    env.reset()
    assert env.unwrapped.map == SMALL
    assert env.render() == SMALL.to_text()
    env.close()


def test_same_seed_same_rollout() -> None:
    def rollout() -> list[tuple[Any, ...]]:
        env = GridPathEnv(size=12, density=0.25, map_seed=5)
        rng = np.random.default_rng(123)
        obs, info = env.reset(seed=7)
        out: list[tuple[Any, ...]] = [(obs.tolist(), info)]
        for _ in range(50):
            obs, r, term, trunc, info = env.step(int(rng.integers(env.action_space.n)))
            out.append((obs.tolist(), r, term, trunc, info))
            if term or trunc:
                obs, info = env.reset()
                out.append((obs.tolist(), info))
        return out

    a, b = rollout(), rollout()
    assert a == b
    assert len(a) >= 51
    assert GridPathEnv(size=12, density=0.25, map_seed=6).map != GridPathEnv(size=12, density=0.25, map_seed=5).map


# ---------------------------------------------------------------------------------------------
# Observation layout
# ---------------------------------------------------------------------------------------------
def test_observation_layout_perceptive_4() -> None:
    env = GridPathEnv(SMALL, PLAIN)
    obs, _ = env.reset()
    # At (0, 0): up off-map, right free, down free, left off-map.
    assert obs.dtype == np.int64
    assert obs.tolist() == [0, 0, 1, 0, 0, 1]
    obs, *_ = env.step(RIGHT)  # (1, 0): up off-map, right '#', down free, left free
    assert obs.tolist() == [1, 0, 1, 1, 0, 0]
    obs, *_ = env.step(DOWN)  # (1, 1): all four neighbours free
    assert obs.tolist() == [1, 1, 0, 0, 0, 0]
    assert env.observation_space == gymnasium.spaces.MultiDiscrete([3, 3, 2, 2, 2, 2])


def test_observation_layout_perceptive_8() -> None:
    env = GridPathEnv(SMALL, PLAIN.with_(connectivity=8))
    obs, _ = env.reset()
    # (0, 0): up, right, down, left, up-right, down-right, down-left, up-left
    assert obs.tolist() == [0, 0, 1, 0, 0, 1, 1, 0, 1, 1]
    obs, *_ = env.step(DOWN_RIGHT)  # (1, 1): only the diagonals (2, 0) and (0, 2) are '#'
    assert obs.tolist() == [1, 1, 0, 0, 0, 0, 1, 0, 1, 0]
    assert env.action_space.n == 8
    assert env.observation_space == gymnasium.spaces.MultiDiscrete([3, 3] + [2] * 8)


def test_observation_layout_blind_and_rectangular() -> None:
    gm = parse_rows(["S...", "..#G"])  # width 4, height 2
    env = GridPathEnv(gm, PLAIN.with_(observation="blind"))
    obs, _ = env.reset()
    assert obs.tolist() == [0, 0]
    assert env.observation_space == gymnasium.spaces.MultiDiscrete([4, 2])  # [x < W, y < H]
    obs, *_ = env.step(RIGHT)
    assert obs.tolist() == [1, 0]
    obs, *_ = env.step(DOWN)
    assert obs.tolist() == [1, 1]


@pytest.mark.parametrize("connectivity", [4, 8])
def test_blocked_flags_match_map_on_random_walk(connectivity: int) -> None:
    gm = generate_random_map((9, 13), 0.3, seed=2, connectivity=connectivity)
    env = GridPathEnv(gm, EnvConfig(connectivity=connectivity, max_steps=10_000))
    moves = moves_for(connectivity)
    rng = np.random.default_rng(0)
    obs, _ = env.reset()
    for _ in range(300):
        x, y = int(obs[0]), int(obs[1])
        for i, (dx, dy) in enumerate(moves):
            nx, ny = x + dx, y + dy
            blocked = not (0 <= nx < gm.width and 0 <= ny < gm.height) or bool(gm.obstacles[ny, nx])
            assert obs[2 + i] == int(blocked)
            assert (int(blocked_bits(gm, connectivity)[y, x]) >> i) & 1 == int(blocked)
        obs, _, term, trunc, _ = env.step(int(rng.integers(connectivity)))
        if term or trunc:
            obs, _ = env.reset()


# ---------------------------------------------------------------------------------------------
# Collisions, goal, truncation, info
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("action", [UP, LEFT])
def test_collision_block_stays_with_penalty(action: int) -> None:
    env = GridPathEnv(SMALL, PLAIN)
    env.reset()
    obs, reward, terminated, truncated, info = env.step(action)  # off the map
    assert obs.tolist()[:2] == [0, 0]
    assert reward == pytest.approx(-(PLAIN.step_cost + PLAIN.collision_penalty))
    assert not terminated and not truncated
    assert info == {"position": (0, 0), "steps": 1, "reached": False, "collided": True}
    env.step(RIGHT)
    obs, reward, terminated, _, info = env.step(RIGHT)  # into the '#' at (2, 0)
    assert info["position"] == (1, 0) and info["collided"] and not terminated
    assert reward == pytest.approx(-0.06)
    obs, reward, _, _, info = env.step(DOWN)  # a free move: no penalty
    assert info == {"position": (1, 1), "steps": 4, "reached": False, "collided": False}
    assert reward == pytest.approx(-0.01)


def test_collision_block_with_shaping_costs_the_potential_difference() -> None:
    cfg = EnvConfig()  # shaping on, gamma 0.99, scale 0.1
    env = GridPathEnv(SMALL, cfg)
    env.reset()
    _, reward, *_ = env.step(UP)
    phi = -0.1 * 4  # BFS distance 4 from the start
    assert reward == pytest.approx(-0.06 + 0.99 * phi - phi)


def test_collision_terminate_ends_episode() -> None:
    env = GridPathEnv(SMALL, PLAIN.with_(collision="terminate"))
    env.reset()
    obs, reward, terminated, truncated, info = env.step(UP)
    assert terminated and not truncated
    assert obs.tolist()[:2] == [0, 0]  # stays where it was
    assert reward == pytest.approx(-0.06)
    assert info == {"position": (0, 0), "steps": 1, "reached": False, "collided": True}
    # With shaping the terminal potential is 0: the step returns -Phi(start) on top.
    env = GridPathEnv(SMALL, EnvConfig(collision="terminate"))
    env.reset()
    _, reward, terminated, _, _ = env.step(LEFT)
    assert terminated and reward == pytest.approx(-0.06 + 0.4)


def test_goal_reward_and_termination() -> None:
    env = GridPathEnv(SMALL, PLAIN)
    env.reset()
    results = [env.step(a) for a in SMALL_PATH_ACTIONS]
    rewards = [r[1] for r in results]
    assert rewards == pytest.approx([-0.01, -0.01, -0.01, 1.0 - 0.01])
    assert [r[2] for r in results] == [False, False, False, True]
    assert not any(r[3] for r in results)
    obs, _, _, _, info = results[-1]
    assert obs.tolist()[:2] == [2, 2]
    assert info == {"position": (2, 2), "steps": 4, "reached": True, "collided": False}
    assert env.trajectory == [(0, 0), (1, 0), (1, 1), (1, 2), (2, 2)]


def test_goal_reward_with_shaping() -> None:
    env = GridPathEnv(SMALL, EnvConfig())
    env.reset()
    _, r1, *_ = env.step(RIGHT)  # distance 4 -> 3
    assert r1 == pytest.approx(-0.01 + 0.99 * -0.3 + 0.4)
    env.step(DOWN)
    env.step(DOWN)  # at (1, 2), distance 1
    _, r4, term, _, _ = env.step(RIGHT)
    assert term and r4 == pytest.approx(-0.01 + 1.0 + 0.0 + 0.1)


def test_custom_rewards() -> None:
    cfg = EnvConfig(step_cost=0.5, collision_penalty=2.0, goal_reward=10.0, shaping=False)
    env = GridPathEnv(SMALL, cfg)
    env.reset()
    assert env.step(UP)[1] == pytest.approx(-2.5)
    rewards = [env.step(a)[1] for a in SMALL_PATH_ACTIONS]
    assert rewards == pytest.approx([-0.5, -0.5, -0.5, 9.5])


def test_truncation_default_t_max() -> None:
    env = GridPathEnv(SMALL, PLAIN)
    assert env.max_steps == 4 * (3 + 3) == 24
    env.reset()
    for t in range(1, 25):
        _, _, terminated, truncated, info = env.step(UP)  # blocked forever
        assert not terminated
        assert truncated == (t == 24)
        assert info["steps"] == t
    assert GridPathEnv(size=20).max_steps == 160
    assert GridPathEnv(parse_rows(["S....", "....G"])).max_steps == 4 * (2 + 5)
    assert EnvConfig().t_max(20, 20) == 160 and EnvConfig(max_steps=7).t_max(20, 20) == 7


def test_truncation_custom_and_goal_on_last_step() -> None:
    env = GridPathEnv(SMALL, PLAIN.with_(max_steps=4))
    env.reset()
    out = [env.step(a) for a in SMALL_PATH_ACTIONS]
    # Reaching the destination on the last allowed step is a termination, not a truncation.
    assert out[-1][2] and not out[-1][3]
    env.reset()
    out = [env.step(a) for a in [RIGHT, DOWN, DOWN, LEFT]]
    assert [o[3] for o in out] == [False, False, False, True]
    assert not any(o[2] for o in out)


def test_reset_info_and_restart() -> None:
    env = GridPathEnv(SMALL, PLAIN)
    obs, info = env.reset(seed=1)
    assert info == {"position": (0, 0), "steps": 0, "reached": False, "collided": False}
    for a in SMALL_PATH_ACTIONS:
        env.step(a)
    obs2, info2 = env.reset()
    assert np.array_equal(obs, obs2) and info2 == info
    assert env.trajectory == [(0, 0)]


def test_invalid_action() -> None:
    env = GridPathEnv(SMALL, PLAIN)
    env.reset()
    for bad in (-1, 4):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    assert env.step(np.int64(RIGHT))[4]["position"] == (1, 0)


def test_reset_with_other_map() -> None:
    env = GridPathEnv(SMALL, PLAIN)
    env.reset()
    env.step(RIGHT)
    other = parse_rows(["..S", "G.."])  # 3 x 2, start (2, 0), goal (0, 1)
    obs, info = env.reset(options={"map": other})
    assert env.map is other
    assert obs.tolist() == [2, 0, 1, 1, 0, 0]
    assert info["position"] == (2, 0) and info["steps"] == 0
    assert env.max_steps == 4 * (2 + 3)
    assert env.observation_space == gymnasium.spaces.MultiDiscrete([3, 2, 2, 2, 2, 2])
    out = [env.step(a) for a in (LEFT, LEFT, DOWN)]
    assert out[-1][2] and out[-1][4]["reached"] and out[-1][4]["position"] == (0, 1)
    obs, _ = env.reset()  # the swapped-in map stays
    assert env.map is other and obs.tolist()[:2] == [2, 0]
    obs, _ = env.reset(options={"map": None})  # None keeps the map
    assert env.map is other


# ---------------------------------------------------------------------------------------------
# Potential-based shaping telescopes to -Phi(start)
# ---------------------------------------------------------------------------------------------
def _walk_to_terminal(gm: GridMap, cfg: EnvConfig, seed: int) -> tuple[list[float], list[float], bool]:
    """Run a shaped and an unshaped env in lockstep with a noisy greedy policy until a terminal
    state; returns the shaped rewards, the unshaped rewards and whether the goal was reached."""
    shaped = GridPathEnv(gm, cfg)
    plain = GridPathEnv(gm, cfg.with_(shaping=False))
    dist = gm.distance_field(cfg.connectivity)
    moves = moves_for(cfg.connectivity)
    rng = np.random.default_rng(seed)
    obs, _ = shaped.reset()
    plain.reset()
    rs, rp = [], []
    for _ in range(cfg.max_steps or 10_000):
        x, y = int(obs[0]), int(obs[1])
        if rng.random() < 0.6:  # greedy: a free neighbour one step closer to the goal
            best = [
                i
                for i, (dx, dy) in enumerate(moves)
                if 0 <= x + dx < gm.width and 0 <= y + dy < gm.height and dist[y + dy, x + dx] == dist[y, x] - 1
            ]
            a = int(rng.choice(best))
        else:
            a = int(rng.integers(len(moves)))
        obs, r1, term, trunc, info = shaped.step(a)
        _, r2, term2, trunc2, _ = plain.step(a)
        assert (term, trunc) == (term2, trunc2)
        assert not trunc
        rs.append(r1)
        rp.append(r2)
        if term:
            return rs, rp, bool(info["reached"])
    raise AssertionError("no terminal state reached")


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    gamma=st.sampled_from([1.0, 0.99, 0.9, 0.5]),
    connectivity=st.sampled_from([4, 8]),
    collision=st.sampled_from(["block", "terminate"]),
    scale=st.sampled_from([0.1, 1.0]),
)
def test_shaping_telescopes_to_minus_phi_start(
    seed: int, gamma: float, connectivity: int, collision: str, scale: float
) -> None:
    try:
        gm = generate_random_map((7, 9), 0.25, seed, connectivity=connectivity)
    except MapError:
        reject()
    cfg = EnvConfig(
        connectivity=connectivity,
        collision=collision,  # type: ignore[arg-type]
        shaping_gamma=gamma,
        shaping_scale=scale,
        max_steps=10_000,
    )
    rs, rp, reached = _walk_to_terminal(gm, cfg, seed)
    if collision == "block":
        assert reached
    shaping_terms = np.array(rs) - np.array(rp)  # F_t = gamma * Phi(s_{t+1}) - Phi(s_t)
    phi_start = -scale * gm.shortest_path_length(connectivity)
    assert phi_start == pytest.approx(potential(gm, cfg)[gm.start[1], gm.start[0]])
    discounts = gamma ** np.arange(len(rs))
    # sum_t gamma^t F_t = gamma^T Phi(s_T) - Phi(s_0) = -Phi(start), since Phi(terminal) = 0.
    assert float(np.sum(discounts * shaping_terms)) == pytest.approx(-phi_start, abs=1e-9)
    if gamma == 1.0:
        assert float(np.sum(shaping_terms)) == pytest.approx(-phi_start, abs=1e-9)


def test_shaping_hand_computed_sum() -> None:
    # gamma = 1 on SMALL with a detour: the shaped return minus the plain one is 0.1 * 4.
    cfg = EnvConfig(shaping_gamma=1.0)
    actions = [RIGHT, RIGHT, DOWN, LEFT, LEFT, RIGHT, DOWN, UP, DOWN, RIGHT]
    shaped, plain = GridPathEnv(SMALL, cfg), GridPathEnv(SMALL, cfg.with_(shaping=False))
    shaped.reset()
    plain.reset()
    total = 0.0
    for a in actions:
        _, r1, term, *_ = shaped.step(a)
        _, r2, *_ = plain.step(a)
        total += r1 - r2
    assert term
    assert total == pytest.approx(0.4)


def test_potential_of_cut_off_cells() -> None:
    # (3, 0) is free but walled in; the farthest reachable cell is the start, 5 steps away.
    gm = parse_rows(["S.#.", "..##", "...G"])
    phi = potential(gm, EnvConfig(shaping_scale=1.0))
    assert phi[2, 3] == 0.0 and phi[0, 0] == -5.0 and phi[1, 1] == -3.0
    assert phi[0, 3] == -6.0


# ---------------------------------------------------------------------------------------------
# Config validation
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"observation": "pixels"}, "observation"),
        ({"connectivity": 6}, "connectivity"),
        ({"connectivity": "4"}, "connectivity"),
        ({"collision": "bounce"}, "collision"),
        ({"max_steps": 0}, "max_steps"),
        ({"max_steps": -5}, "max_steps"),
        ({"shaping_gamma": 0.0}, "shaping_gamma"),
        ({"shaping_gamma": 1.5}, "shaping_gamma"),
        ({"shaping_gamma": float("nan")}, "shaping_gamma"),
    ],
)
def test_env_config_validation(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        EnvConfig(**kwargs)


def test_env_config_helpers_and_render_mode() -> None:
    cfg = EnvConfig()
    assert (cfg.observation, cfg.connectivity, cfg.collision, cfg.shaping) == ("perceptive", 4, "block", True)
    assert cfg.n_actions == 4 and cfg.obs_dim() == 6
    assert EnvConfig(connectivity=8).obs_dim() == 10 and EnvConfig(observation="blind").obs_dim() == 2
    assert cfg.with_(collision="terminate").collision == "terminate" and cfg.collision == "block"
    with pytest.raises(ConfigError, match="collision"):
        cfg.with_(collision="x")
    with pytest.raises(ConfigError, match="render_mode"):
        GridPathEnv(SMALL, render_mode="human")
    assert GridPathEnv(SMALL).render() is None
