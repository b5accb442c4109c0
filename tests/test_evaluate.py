"""Tests of gradband.agents.evaluate: rollout and value_map with hand-built networks.

The networks are built by hand so that the policy and the critic are known exactly:

- a *constant* policy: every weight zero, one head bias set, so the argmax is always one move;
- a *table* policy: the ``cell`` encoding with ``hidden = A + 1`` units, unit ``a < A`` on in the
  cells whose move is ``a`` (the head copies it to logit ``a``), unit ``A`` carrying a value table
  (copied to the value output, minus an offset kept in the value bias).

Weights are written through :meth:`ActorCritic.network_state` / ``load_network_state`` (one
network's parameters as ``(1, ...)`` tensors), not through the stacked storage layout.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gradband.agents.config import ModelConfig
from gradband.agents.evaluate import rollout, value_map
from gradband.agents.models import ActorCritic
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig, GridPathEnv, blocked_bits, potential
from gradband.world.maps import GridMap, parse_rows

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3

OPEN = parse_rows(["S..G", "....", "...."])  # 4 x 3, destination 3 steps to the right
OPEN2 = parse_rows(["S...", "....", "G..."])  # destination 2 steps down
WALL = parse_rows(["S.#G", "....", "...."])  # a wall between start and destination
T_MAX = 4 * (3 + 4)  # the environment's default for a 4 x 3 map

BLIND = EnvConfig(observation="blind")


def zero_state(model: ActorCritic, i: int) -> dict[str, torch.Tensor]:
    return {k: torch.zeros_like(v) for k, v in model.network_state(i).items()}


def constant_model(actions: list[int], h: int = 3, w: int = 4, perceptive: bool = False) -> ActorCritic:
    """Network i always picks ``actions[i]`` (a head bias; everything else zero)."""
    model = ActorCritic(ModelConfig(h, w, perceptive=perceptive), n_models=len(actions), seed=1)
    for i, a in enumerate(actions):
        state = zero_state(model, i)
        state["b_head"][0, 0, a] = 5.0
        model.load_network_state(i, state)
    return model


def table_model(
    tables: list[tuple[np.ndarray, np.ndarray]], perceptive: bool = False, flag_value: float = 0.0
) -> ActorCritic:
    """Network i follows ``policy[y, x]`` and has critic ``value[y, x]`` (tables[i]), plus
    ``flag_value * code`` where ``code`` is the perceptive blocked-flags code of the cell."""
    h, w = tables[0][0].shape
    a_n = 4
    model = ActorCritic(
        ModelConfig(h, w, perceptive=perceptive, encoding="cell", hidden=a_n + 1), n_models=len(tables), seed=2
    )
    for i, (policy, value) in enumerate(tables):
        state = zero_state(model, i)
        emb = state["emb"][:, model.table_slice("cell")]
        assert emb.shape == (1, h * w, a_n + 1)
        offset = float(value.min())
        emb[0, np.arange(h * w), policy.ravel()] = 1.0
        emb[0, :, a_n] = torch.from_numpy((value - offset).ravel()).float()
        if perceptive:
            state["emb"][0, model.table_slice("flags"), a_n] = flag_value * torch.arange(2**a_n, dtype=torch.float32)
        for a in range(a_n):
            state["w_head"][0, a, a] = 10.0
        state["w_head"][0, a_n, a_n] = 1.0
        state["b_head"][0, 0, a_n] = offset
        model.load_network_state(i, state)
    return model


def policy_table(gm: GridMap, moves: dict[tuple[int, int], int], default: int = RIGHT) -> np.ndarray:
    table = np.full(gm.shape, default, dtype=np.int64)
    for (x, y), a in moves.items():
        table[y, x] = a
    return table


#: Detour around WALL's wall: right, down, right, right, up.
DETOUR = policy_table(WALL, {(1, 0): DOWN, (3, 1): UP})


def reference_rollout(gm: GridMap, policy: np.ndarray, config: EnvConfig) -> list[tuple[int, int]]:
    """The same table policy stepped in the single (Gymnasium) environment."""
    env = GridPathEnv(gm, config)
    obs, _ = env.reset()
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step(int(policy[obs[1], obs[0]]))
        done = term or trunc
    return env.trajectory


# ---------------------------------------------------------------------------------------------
# rollout
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("perceptive", [False, True])
def test_constant_right_reaches(perceptive: bool) -> None:
    cfg = EnvConfig(observation="perceptive" if perceptive else "blind")
    res = rollout(constant_model([RIGHT], perceptive=perceptive), [OPEN], cfg, record_trajectories=True)
    assert res.total_time.tolist() == [3]
    assert res.final_position.tolist() == [[3, 0]]
    assert res.reached.tolist() == [True]
    assert res.trajectory(0) == [(0, 0), (1, 0), (2, 0), (3, 0)]
    assert res.trajectories is not None and res.trajectories.shape == (1, T_MAX + 1)
    assert (res.trajectories[0, 4:] == -1).all()


def test_constant_right_blocked_by_wall() -> None:
    model = constant_model([RIGHT])
    res = rollout(model, [WALL], BLIND, record_trajectories=True)
    assert res.total_time.tolist() == [T_MAX]
    assert res.final_position.tolist() == [[1, 0]]
    assert res.reached.tolist() == [False]
    assert res.trajectory(0) == [(0, 0)] + [(1, 0)] * T_MAX
    # A shorter limit.
    res = rollout(model, [WALL], BLIND, max_steps=5, record_trajectories=True)
    assert res.total_time.tolist() == [5] and len(res.trajectory(0)) == 6
    # A limit above T_max is capped at T_max.
    assert rollout(model, [WALL], BLIND, max_steps=10 * T_MAX).total_time.tolist() == [T_MAX]
    # With collision='terminate' the episode ends at the first bump.
    res = rollout(model, [WALL], BLIND.with_(collision="terminate"), record_trajectories=True)
    assert res.total_time.tolist() == [2]
    assert res.final_position.tolist() == [[1, 0]] and not res.reached[0]
    assert res.trajectory(0) == [(0, 0), (1, 0), (1, 0)]


def test_table_policy_detour_matches_single_env() -> None:
    model = table_model([(DETOUR, np.zeros(WALL.shape))])
    res = rollout(model, [WALL], BLIND, record_trajectories=True)
    expected = [(0, 0), (1, 0), (1, 1), (2, 1), (3, 1), (3, 0)]
    assert res.trajectory(0) == expected == reference_rollout(WALL, DETOUR, BLIND)
    assert res.total_time.tolist() == [5] and res.reached.tolist() == [True]
    assert res.final_position.tolist() == [[3, 0]]


def test_trajectory_needs_recording() -> None:
    res = rollout(constant_model([RIGHT]), [OPEN], BLIND)
    assert res.trajectories is None
    with pytest.raises(ConfigError, match="record_trajectories"):
        res.trajectory(0)


def test_net_indexing_across_maps() -> None:
    model = constant_model([RIGHT, DOWN])  # network 0 always right, network 1 always down
    res = rollout(model, [OPEN, OPEN, OPEN2, OPEN2], BLIND, net=[0, 1, 0, 1], record_trajectories=True)
    assert res.total_time.tolist() == [3, T_MAX, T_MAX, 2]
    assert res.final_position.tolist() == [[3, 0], [0, 2], [3, 0], [0, 2]]
    assert res.reached.tolist() == [True, False, False, True]
    assert res.trajectory(3) == [(0, 0), (0, 1), (0, 2)]
    # Default with one network per map: network b walks map b.
    res = rollout(model, [OPEN2, OPEN2], BLIND)
    assert res.reached.tolist() == [False, True]
    # One integer: the same network on every map.
    assert rollout(model, [OPEN, OPEN2, OPEN], BLIND, net=1).total_time.tolist() == [T_MAX, 2, T_MAX]


def test_perturbed_copies_with_one_network() -> None:
    model = table_model([(DETOUR, np.zeros(WALL.shape))])
    copies = [
        WALL,
        WALL.with_obstacles([(2, 1)]),  # blocks the detour's step right at (1, 1)
        WALL.with_obstacles([(1, 1)]),  # blocks the step down at (1, 0)
        WALL.with_obstacles([(0, 2)]),  # off the path: no effect
    ]
    res = rollout(model, copies, BLIND, net=0)
    assert res.total_time.tolist() == [5, T_MAX, T_MAX, 5]
    assert res.final_position.tolist() == [[3, 0], [1, 1], [1, 0], [3, 0]]
    assert res.reached.tolist() == [True, False, False, True]
    # A single network is the default for any number of maps.
    again = rollout(model, copies, BLIND)
    assert again.total_time.tolist() == res.total_time.tolist()


def test_net_index_errors() -> None:
    two = constant_model([RIGHT, DOWN])
    with pytest.raises(ConfigError, match="pass net="):
        rollout(two, [OPEN, OPEN, OPEN], BLIND)
    with pytest.raises(ConfigError, match="one entry per map"):
        rollout(two, [OPEN, OPEN], BLIND, net=[0])
    with pytest.raises(ConfigError, match="0..1"):
        rollout(two, [OPEN], BLIND, net=2)
    with pytest.raises(ConfigError, match="0..1"):
        rollout(two, [OPEN, OPEN], BLIND, net=[0, -1])
    with pytest.raises(ConfigError, match="at least one map"):
        rollout(two, [], BLIND)


def test_sampled_rollouts_are_reproducible() -> None:
    open6 = parse_rows(["S.....", "......", "..#...", "......", ".....G"])
    maps = [open6] * 6
    uniform = ActorCritic(ModelConfig(5, 6, perceptive=False), n_models=1)
    uniform.load_network_state(0, zero_state(uniform, 0))  # all logits 0: a uniform policy

    def run(seed: int | None) -> tuple[list[list[int]], list[int], list[bool]]:
        r = rollout(uniform, maps, BLIND, greedy=False, seed=seed, record_trajectories=True)
        assert r.trajectories is not None
        return r.trajectories.tolist(), r.total_time.tolist(), r.reached.tolist()

    first = run(7)
    assert run(7) == first
    assert run(8) != first
    assert run(None) == run(0)
    trajs, _, _ = first
    # The six copies do not walk in lockstep, and every step is a legal move or a bump.
    assert len({tuple(t) for t in trajs}) > 1
    r = rollout(uniform, maps, BLIND, greedy=False, seed=7, record_trajectories=True)
    for b in range(len(maps)):
        cells = r.trajectory(b)
        assert len(cells) == r.total_time[b] + 1
        for (x0, y0), (x1, y1) in zip(cells, cells[1:], strict=False):
            assert abs(x1 - x0) + abs(y1 - y0) <= 1 and not open6.obstacles[y1, x1]
        assert (cells[-1] == open6.goal) == bool(r.reached[b])
        assert tuple(r.final_position[b]) == cells[-1]
    # Greedy rollouts ignore the seed.
    model = constant_model([RIGHT])
    a = rollout(model, [OPEN], BLIND, seed=1, record_trajectories=True).trajectories
    b = rollout(model, [OPEN], BLIND, seed=2, record_trajectories=True).trajectories
    assert np.array_equal(a, b)


# ---------------------------------------------------------------------------------------------
# value_map
# ---------------------------------------------------------------------------------------------
def xy_values(gm: GridMap, scale: float = 1.0) -> np.ndarray:
    h, w = gm.shape
    ys, xs = np.mgrid[0:h, 0:w]
    return (scale * (xs + 10 * ys) - 3.0).astype(np.float64)


def test_value_map_shape_indexing_and_obstacles() -> None:
    values = xy_values(WALL)
    model = table_model([(DETOUR, values)])
    cfg = BLIND.with_(shaping=False)
    vm = value_map(model, [WALL, OPEN], cfg, net=0)
    assert vm.shape == (2, 3, 4) and vm.dtype == np.float32
    np.testing.assert_allclose(vm[0], values, atol=1e-5)  # [b, y, x]: V(x, y) = x + 10 y - 3
    assert vm[0, 0, 2] == pytest.approx(values[0, 2])  # the obstacle cell (2, 0) is evaluated
    assert np.isfinite(vm).all()
    np.testing.assert_allclose(vm[1], values, atol=1e-5)  # a blind critic ignores the map


def test_value_map_unshaped_adds_potential() -> None:
    values = xy_values(WALL, 0.1)
    model = table_model([(DETOUR, values)])
    cfg = BLIND  # shaping on by default
    raw = value_map(model, [WALL], cfg, unshaped=False)
    np.testing.assert_allclose(raw[0], values, atol=1e-5)
    unshaped = value_map(model, [WALL], cfg)
    phi = potential(WALL, cfg)
    np.testing.assert_allclose(unshaped[0], values + phi, atol=1e-5)
    # Obstacles get the potential one step beyond the farthest reachable cell.
    far = WALL.distance_field().max() + 1
    assert unshaped[0, 0, 2] == pytest.approx(values[0, 2] - cfg.shaping_scale * far, abs=1e-5)
    # Without shaping there is nothing to add.
    off = BLIND.with_(shaping=False)
    np.testing.assert_allclose(value_map(model, [WALL], off), value_map(model, [WALL], off, unshaped=False))


def test_value_map_perceptive_sees_each_cells_flags() -> None:
    values = xy_values(WALL)
    model = table_model([(DETOUR, values)], perceptive=True, flag_value=0.01)
    cfg = EnvConfig(shaping=False)
    vm = value_map(model, [WALL], cfg)
    # The critic adds 0.01 x the blocked-direction code, which differs per cell: obstacle cells
    # are observed with their own neighbours' flags, as the environment would show them.
    expected = values + 0.01 * blocked_bits(WALL, 4).astype(np.float64)
    np.testing.assert_allclose(vm[0], expected, atol=1e-5)


def test_value_map_net_indexing_and_errors() -> None:
    a, b = xy_values(WALL), -xy_values(WALL)
    model = table_model([(DETOUR, a), (DETOUR, b)])
    cfg = BLIND.with_(shaping=False)
    vm = value_map(model, [WALL, WALL, OPEN], cfg, net=[1, 0, 1])
    np.testing.assert_allclose(vm[0], b, atol=1e-5)
    np.testing.assert_allclose(vm[1], a, atol=1e-5)
    np.testing.assert_allclose(vm[2], b, atol=1e-5)
    np.testing.assert_allclose(value_map(model, [WALL, WALL], cfg)[1], b, atol=1e-5)  # default: net b
    with pytest.raises(ConfigError, match="one size"):
        value_map(model, [WALL, parse_rows(["S.", ".G"])], cfg, net=0)
    with pytest.raises(ConfigError, match="at least one map"):
        value_map(model, [], cfg)
    with pytest.raises(ConfigError, match="pass net="):
        value_map(model, [WALL, WALL, WALL], cfg)


def test_value_map_matches_forward_on_env_observations() -> None:
    values = xy_values(WALL)
    model = table_model([(DETOUR, values)], perceptive=True, flag_value=0.02)
    cfg = EnvConfig(shaping=False)
    vm = value_map(model, [WALL], cfg)
    env = GridPathEnv(WALL, cfg)
    env.reset()
    for y in range(WALL.height):
        for x in range(WALL.width):
            env._pos = np.array([x, y])  # place the robot (obstacle cells too) and observe
            obs = torch.from_numpy(env._obs()).reshape(1, 1, -1)
            with torch.no_grad():
                _, v = model(obs)
            assert vm[0, y, x] == pytest.approx(float(v[0, 0]), abs=1e-5)
