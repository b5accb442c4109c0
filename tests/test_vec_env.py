"""VecGridEnv against GridPathEnv: the same transitions, auto-reset, map swaps in place.

Observations, terminated and truncated flags must be exactly equal. Rewards are compared to
float32 precision only: VecGridEnv computes them in float32 (float32 potential table), the
single environment in float64.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from gradband.errors import ConfigError
from gradband.world.env import EnvConfig, GridPathEnv
from gradband.world.maps import GridMap, generate_maps, generate_random_map, parse_rows
from gradband.world.vec_env import VecGridEnv

#: Reward tolerance: a few float32 ulps at the rewards' magnitude (|r| < ~3 on these maps).
REWARD_RTOL = 1e-6
REWARD_ATOL = 4 * float(np.finfo(np.float32).eps)

ALL_VARIANTS = list(itertools.product(("perceptive", "blind"), ("block", "terminate"), (4, 8)))


def variant_id(v: tuple[str, str, int]) -> str:
    return f"{v[0]}-{v[1]}-{v[2]}moves"


class Reference:
    """One GridPathEnv per vectorised environment, reset by hand when done (same-step)."""

    def __init__(self, maps: list[GridMap], map_index: np.ndarray, config: EnvConfig) -> None:
        self.envs = [GridPathEnv(maps[int(m)], config) for m in map_index]
        self.obs = np.stack([env.reset()[0] for env in self.envs])

    def restart(self, b: int, gm: GridMap) -> None:
        self.obs[b] = self.envs[b].reset(options={"map": gm})[0]

    def step(self, actions: np.ndarray) -> dict[str, np.ndarray]:
        out: dict[str, list[object]] = {k: [] for k in ("final", "obs", "reward", "term", "trunc", "reached", "steps")}
        for b, (env, a) in enumerate(zip(self.envs, actions, strict=True)):
            obs, reward, term, trunc, info = env.step(int(a))
            out["final"].append(obs)
            out["reward"].append(reward)
            out["term"].append(term)
            out["trunc"].append(trunc)
            out["reached"].append(info["reached"])
            out["steps"].append(info["steps"])
            if term or trunc:
                obs, _ = env.reset()
            out["obs"].append(obs)
            self.obs[b] = obs
        return {k: np.asarray(v) for k, v in out.items()}


def assert_same_step(vec: VecGridEnv, ref: Reference, actions: np.ndarray) -> dict[str, np.ndarray]:
    got = vec.step(actions)
    want = ref.step(actions)
    assert got.obs.dtype == np.int32 and got.obs.shape == (vec.num_envs, vec.obs_dim)
    np.testing.assert_array_equal(got.final_obs, want["final"])  # the observation reached
    np.testing.assert_array_equal(got.obs, want["obs"])  # the start state where done
    np.testing.assert_array_equal(got.terminated, want["term"])
    np.testing.assert_array_equal(got.truncated, want["trunc"])
    np.testing.assert_array_equal(got.reached, want["reached"])
    np.testing.assert_array_equal(got.steps, want["steps"])
    assert got.reward.dtype == np.float32
    # float32 (VecGridEnv) against float64 (GridPathEnv): equal to float32 precision.
    np.testing.assert_allclose(got.reward, want["reward"], rtol=REWARD_RTOL, atol=REWARD_ATOL)
    np.testing.assert_array_equal(vec.observe(), want["obs"])
    return want


def _run(vec: VecGridEnv, ref: Reference, rng: np.random.Generator, n_steps: int) -> dict[str, int]:
    counts = {"term": 0, "trunc": 0, "reached": 0}
    for _ in range(n_steps):
        actions = rng.integers(0, vec.n_actions, vec.num_envs)
        want = assert_same_step(vec, ref, actions)
        for k in counts:
            counts[k] += int(want[k].sum())
    return counts


@pytest.mark.parametrize("variant", ALL_VARIANTS, ids=variant_id)
def test_matches_single_env(variant: tuple[str, str, int]) -> None:
    observation, collision, connectivity = variant
    config = EnvConfig(observation=observation, collision=collision, connectivity=connectivity)  # type: ignore[arg-type]
    maps = generate_maps((4, 5), 3, density=0.2, seed=9, connectivity=connectivity)
    vec = VecGridEnv(maps, envs_per_map=4, config=config)
    assert vec.num_envs == 12 and vec.max_steps == 4 * (4 + 5)
    ref = Reference(maps, vec.map_index, config)
    np.testing.assert_array_equal(vec.reset(), ref.obs)
    counts = _run(vec, ref, np.random.default_rng(1), 150)
    # The run went through every kind of episode end the rule allows.
    assert counts["reached"] > 0
    if collision == "block":
        assert counts["trunc"] > 0
    else:
        assert counts["term"] > counts["reached"]  # collisions ended episodes too


def test_matches_single_env_custom_map_index_and_rewards() -> None:
    config = EnvConfig(
        step_cost=0.1, collision_penalty=0.3, goal_reward=5.0, shaping_gamma=0.9, shaping_scale=0.5, max_steps=7
    )
    maps = generate_maps(6, 3, density=0.25, seed=4)
    map_index = np.array([2, 0, 0, 1, 2])
    vec = VecGridEnv(maps, config=config, map_index=map_index)
    assert vec.num_envs == 5 and vec.max_steps == 7
    ref = Reference(maps, map_index, config)
    counts = _run(vec, ref, np.random.default_rng(3), 60)
    assert counts["trunc"] > 0


def test_matches_single_env_without_shaping() -> None:
    config = EnvConfig(shaping=False)
    maps = [parse_rows(["S.#", "...", "#.G"]), parse_rows(["S..", ".#.", "..G"])]
    vec = VecGridEnv(maps, envs_per_map=3, config=config)
    ref = Reference(maps, vec.map_index, config)
    counts = _run(vec, ref, np.random.default_rng(0), 100)
    assert counts["reached"] > 0 and counts["trunc"] > 0


def test_auto_reset_semantics() -> None:
    config = EnvConfig(shaping=False)
    gm = parse_rows(["S.#", "...", "#.G"])
    vec = VecGridEnv([gm], envs_per_map=2, config=config)
    vec.reset()
    right, down = 1, 2
    for a in (right, down, down):
        step = vec.step(np.array([a, 0]))
        assert not step.terminated.any()
    step = vec.step(np.array([right, 0]))  # env 0 reaches the goal, env 1 bumps into the top
    assert step.terminated.tolist() == [True, False] and step.reached.tolist() == [True, False]
    assert step.final_obs[0, :2].tolist() == [2, 2]  # where it arrived
    assert step.obs[0, :2].tolist() == [0, 0]  # already restarted at the start
    assert step.steps.tolist() == [4, 4]  # the ended episode's length
    assert np.array_equal(step.final_obs[1], step.obs[1])
    assert step.reward[0] == pytest.approx(0.99) and step.reward[1] == pytest.approx(-0.06)
    assert vec.steps.tolist() == [0, 4]
    step = vec.step(np.array([right, 0]))
    assert step.steps.tolist() == [1, 5] and step.final_obs[0, :2].tolist() == [1, 0]


def test_set_maps_in_place_and_restart() -> None:
    config = EnvConfig()
    maps = generate_maps(7, 3, density=0.2, seed=21)
    vec = VecGridEnv(maps, envs_per_map=3, config=config)
    ref = Reference(maps, vec.map_index, config)
    rng = np.random.default_rng(5)
    _run(vec, ref, rng, 5)
    arrays = {name: getattr(vec, name) for name in ("_bits", "_phi", "_start", "_goal", "_obs", "_final")}
    ids = {name: id(arr) for name, arr in arrays.items()}
    cells_before = vec.cell.copy()
    steps_before = vec.steps.copy()

    new = generate_random_map(7, 0.3, seed=99, start=(3, 3), goal=(6, 0))
    vec.set_maps([1], [new])
    for name, arr in arrays.items():
        assert id(getattr(vec, name)) == ids[name], name
        assert np.shares_memory(getattr(vec, name), arr), name
    assert vec.maps[1] is new and vec.maps[0] is maps[0]
    # Environments 3, 4, 5 (map slot 1) restart on the new map; the others carry on.
    on_new = vec.map_index == 1
    assert on_new.tolist() == [False] * 3 + [True] * 3 + [False] * 3
    assert (vec.cell[on_new] == 3 * 7 + 3).all() and (vec.steps[on_new] == 0).all()
    np.testing.assert_array_equal(vec.cell[~on_new], cells_before[~on_new])
    np.testing.assert_array_equal(vec.steps[~on_new], steps_before[~on_new])
    for b in np.flatnonzero(on_new):
        ref.restart(int(b), new)
    np.testing.assert_array_equal(vec.observe(), ref.obs)
    counts = _run(vec, ref, rng, 120)
    assert counts["term"] + counts["trunc"] > 0

    # Swap all slots at once; still the same buffers, still the same transitions.
    fresh = generate_maps(7, 3, density=0.15, seed=22)
    vec.set_maps(range(3), fresh)
    for name, arr in arrays.items():
        assert getattr(vec, name) is arr, name
    for b in range(vec.num_envs):
        ref.restart(b, fresh[int(vec.map_index[b])])
    np.testing.assert_array_equal(vec.observe(), ref.obs)
    _run(vec, ref, rng, 60)


def test_mismatched_sizes_raise() -> None:
    a = generate_random_map(6, 0.1, seed=1)
    b = generate_random_map((6, 7), 0.1, seed=1)
    with pytest.raises(ConfigError, match="one size"):
        VecGridEnv([a, b])
    vec = VecGridEnv([a, a], envs_per_map=2)
    bits = vec._bits.copy()
    with pytest.raises(ConfigError, match="is not 6 x 6"):
        vec.set_maps([0], [b])
    np.testing.assert_array_equal(vec._bits, bits)  # nothing written
    assert vec.maps[0] is a


def test_bad_construction_raises() -> None:
    gm = generate_random_map(5, 0.1, seed=0)
    with pytest.raises(ConfigError, match="at least one map"):
        VecGridEnv([])
    with pytest.raises(ConfigError, match="envs_per_map"):
        VecGridEnv([gm], envs_per_map=0)
    for bad in (np.array([0, 1]), np.array([-1]), np.array([[0]])):
        with pytest.raises(ConfigError, match="map_index"):
            VecGridEnv([gm], map_index=bad)


def test_given_distances_give_the_same_potential() -> None:
    maps = generate_maps(7, 3, density=0.3, seed=5)
    dist = np.stack([gm.distance_field() for gm in maps])
    searched, given = VecGridEnv(maps, 2), VecGridEnv(maps, 2, distances=dist)
    assert np.array_equal(searched._phi, given._phi)
    with pytest.raises(ConfigError, match="distances of shape"):
        VecGridEnv(maps, 2, distances=dist[:2])


def test_bad_actions_raise() -> None:
    vec = VecGridEnv([generate_random_map(5, 0.1, seed=0)], envs_per_map=3)
    for bad in (np.array([0, 1]), np.array([0, 1, 4]), np.array([-1, 0, 0])):
        with pytest.raises(ConfigError, match="3 actions in 0..3"):
            vec.step(bad)
    assert (vec.steps == 0).all()  # nothing stepped
