"""``VecGridEnv``: B path-finding environments over M maps of one size, stepped in one array call.

Each environment ``b`` walks on map ``map_index[b]`` (by default ``b // (B // M)``: B/M
environments per map). The transitions are exactly those of :class:`gradband.world.env.GridPathEnv`
with the same :class:`~gradband.world.env.EnvConfig` (tested), computed on flat cell indices
``c = y * W + x`` by one compiled loop over the environments (:func:`gradband.world.env_kernels.env_step`;
it replaced whole-array NumPy operations, about 40 calls per step, BENCHMARKS.md):

- per map and cell, a ``uint8`` of blocked-direction bits (obstacle or border), so a move is legal
  when its bit is clear, and the perceptive observation is that byte unpacked;
- per map and cell, the shaping potential ``Phi``.

Auto-reset ("same-step"): when an environment terminates or is truncated, ``step`` returns the
observation of its fresh start state; the observation it reached is in ``final_obs`` (used to
bootstrap the value of truncated episodes).

Maps are swapped in with :meth:`set_maps` into the preallocated arrays (no reallocation); the
environments on a swapped map restart.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gradband.errors import ConfigError
from gradband.world.env import EnvConfig, blocked_bits, potential, potential_from_distance
from gradband.world.maps import GridMap, moves_for


@dataclass
class VecStep:
    """What one :meth:`VecGridEnv.step` returns; arrays are views into reused buffers."""

    obs: NDArray[np.int32]
    """(B, obs_dim) observations after auto-reset."""
    reward: NDArray[np.float32]
    """(B,) rewards."""
    terminated: NDArray[np.bool_]
    """(B,) destination reached (or collision, with collision='terminate')."""
    truncated: NDArray[np.bool_]
    """(B,) T_max reached."""
    reached: NDArray[np.bool_]
    """(B,) the destination was reached this step."""
    final_obs: NDArray[np.int32]
    """(B, obs_dim) observations before auto-reset (equal to obs where not done)."""
    steps: NDArray[np.int32]
    """(B,) episode length so far (the ended episodes' lengths where done)."""


class VecGridEnv:
    """B environments over M maps of one size (spec: :mod:`gradband.world.env`).

    Args:
        maps: M maps, all of the same (height, width).
        envs_per_map: environments per map (B = M * envs_per_map), or use ``map_index``.
        config: the environment settings, shared by all.
        map_index: optional (B,) map of each environment (overrides ``envs_per_map``).
        rewards: compute rewards; False skips the shaping potential's BFS per map (rollouts that
            only need positions and times, e.g. validation), and ``reward`` is then all zero.
        distances: optionally the maps' BFS distance fields (M, H, W) (as
            :meth:`GridMap.distance_field` gives them), so the shaping potential does not
            search them again.
    """

    def __init__(
        self,
        maps: Sequence[GridMap],
        envs_per_map: int = 1,
        config: EnvConfig | None = None,
        map_index: NDArray[np.integer] | None = None,
        rewards: bool = True,
        distances: NDArray[np.integer] | None = None,
    ) -> None:
        self.rewards = rewards
        if not maps:
            raise ConfigError("VecGridEnv needs at least one map")
        self.config = config if config is not None else EnvConfig()
        shapes = {gm.shape for gm in maps}
        if len(shapes) != 1:
            raise ConfigError(f"all maps of a VecGridEnv must have one size, got {sorted(shapes)}")
        self.height, self.width = maps[0].shape
        self.n_maps = len(maps)
        if map_index is None:
            if envs_per_map < 1:
                raise ConfigError(f"envs_per_map must be at least 1, got {envs_per_map}")
            map_index = np.repeat(np.arange(self.n_maps), envs_per_map)
        self.map_index = np.asarray(map_index, dtype=np.int64).copy()
        if self.map_index.ndim != 1 or self.map_index.min() < 0 or self.map_index.max() >= self.n_maps:
            raise ConfigError("map_index must be a 1-D array of indices into maps")
        self.num_envs = int(self.map_index.shape[0])
        cfg = self.config
        self.max_steps = cfg.t_max(self.height, self.width)
        self.n_actions = self.config.n_actions
        self.obs_dim = self.config.obs_dim()
        hw = self.height * self.width
        moves = moves_for(self.config.connectivity)
        self._offsets = np.array([dy * self.width + dx for dx, dy in moves], dtype=np.int64)
        # Per-map tables, flattened to (M * H * W,), filled by set_maps.
        self._bits = np.zeros(self.n_maps * hw, dtype=np.uint8)
        self._phi = np.zeros(self.n_maps * hw, dtype=np.float32)
        self._start = np.zeros(self.n_maps, dtype=np.int64)
        self._goal = np.zeros(self.n_maps, dtype=np.int64)
        self.maps: list[GridMap] = list(maps)
        if distances is not None and distances.shape != (self.n_maps, self.height, self.width):
            raise ConfigError(
                f"distances of shape {distances.shape} for {self.n_maps} maps of {self.width} x {self.height}"
            )
        self.set_maps(range(self.n_maps), maps, distances)
        # Per-env state and output buffers.
        b = self.num_envs
        self._base = self.map_index * hw
        self.cell = self._start[self.map_index].copy()
        self.steps = np.zeros(b, dtype=np.int32)
        self._obs = np.zeros((b, self.obs_dim), dtype=np.int32)
        self._final = np.zeros((b, self.obs_dim), dtype=np.int32)
        self._final_cell = np.zeros(b, dtype=np.int64)
        self._reward = np.zeros(b, dtype=np.float32)
        self._flags = np.zeros((4, b), dtype=np.bool_)  # terminated, truncated, reached, done
        self._ended = np.zeros(b, dtype=np.int32)
        self._n_flags = self.n_actions if self.config.observation == "perceptive" else 0
        self._env_start, self._env_goal = self._start[self.map_index], self._goal[self.map_index]
        self._costs = np.array(
            [cfg.step_cost, cfg.collision_penalty, cfg.goal_reward, cfg.shaping_gamma], dtype=np.float32
        )

    # -- maps ----------------------------------------------------------------------------------
    def set_maps(
        self, indices: Sequence[int] | range, maps: Sequence[GridMap], distances: NDArray[np.integer] | None = None
    ) -> None:
        """Put ``maps[i]`` in slot ``indices[i]`` (same size); environments on it restart.
        ``distances``: optionally their BFS distance fields (len(maps), H, W)."""
        hw = self.height * self.width
        touched = []
        for i, (slot, gm) in enumerate(zip(indices, maps, strict=True)):
            if gm.shape != (self.height, self.width):
                raise ConfigError(f"map {gm!r} is not {self.width} x {self.height}")
            sl = slice(slot * hw, (slot + 1) * hw)
            self._bits[sl] = blocked_bits(gm, self.config.connectivity).ravel()
            if self.rewards and self.config.shaping:
                phi = (
                    potential(gm, self.config)
                    if distances is None
                    else potential_from_distance(distances[i], self.config)
                )
                self._phi[sl] = phi.ravel()
            self._start[slot] = gm.start[1] * self.width + gm.start[0]
            self._goal[slot] = gm.goal[1] * self.width + gm.goal[0]
            self.maps[slot] = gm
            touched.append(slot)
        if hasattr(self, "cell"):
            self._env_start, self._env_goal = self._start[self.map_index], self._goal[self.map_index]
            restart = np.isin(self.map_index, touched)
            self.cell[restart] = self._env_start[restart]
            self.steps[restart] = 0

    # -- observations --------------------------------------------------------------------------
    def _observe(self, cell: NDArray[np.int64], out: NDArray[np.int32]) -> NDArray[np.int32]:
        from gradband.world import env_kernels  # imported on use: processes that never step a VecGridEnv skip numba

        cell = np.ascontiguousarray(cell, dtype=np.int64)
        env_kernels.write_observations(cell, self._base, self._bits, self.width, self._n_flags, out)
        return out

    def observe(self) -> NDArray[np.int32]:
        """Current observations (B, obs_dim)."""
        return self._observe(self.cell, self._obs)

    def blocked(self) -> NDArray[np.uint8]:
        """(B,) blocked-direction bits at each environment's cell."""
        return self._bits[self._base + self.cell]

    def reset(self, seed: int | None = None) -> NDArray[np.int32]:
        """Put every environment at its map's start (the dynamics are deterministic; ``seed`` is
        accepted for API symmetry)."""
        del seed
        self.cell[:] = self._start[self.map_index]
        self.steps[:] = 0
        return self.observe()

    # -- dynamics ------------------------------------------------------------------------------
    def step(self, actions: NDArray[np.integer]) -> VecStep:
        """Advance every environment by one action; see the module docstring for auto-reset."""
        cfg = self.config
        a = np.ascontiguousarray(actions, dtype=np.int64)
        if a.shape != (self.num_envs,) or (a.size and (a.min() < 0 or a.max() >= self.n_actions)):
            got = f"shape {a.shape}" + (f", values {a.min()}..{a.max()}" if a.size else "")
            raise ConfigError(f"step needs {self.num_envs} actions in 0..{self.n_actions - 1}, got {got}")
        if self.cell.dtype != np.int64 or not self.cell.flags.c_contiguous:
            self.cell = np.ascontiguousarray(self.cell, dtype=np.int64)
        from gradband.world import env_kernels

        term, trunc, reached, done = self._flags
        env_kernels.env_step(
            self.cell,
            self.steps,
            a,
            self._base,
            self._env_start,
            self._env_goal,
            self._bits,
            self._phi,
            self._offsets,
            self.max_steps,
            cfg.collision == "terminate",
            self.rewards,
            cfg.shaping,
            self._costs,
            self._final_cell,
            self._reward,
            term,
            trunc,
            reached,
            self._ended,
        )
        np.logical_or(term, trunc, out=done)
        final = self._observe(self._final_cell, self._final)
        if done.any():
            obs = self._observe(self.cell, self._obs)
        else:
            obs = self._obs
            obs[...] = final
        return VecStep(obs, self._reward, term, trunc, reached, final, self._ended)


def warm_up() -> None:
    """Compile (or load from the disk cache) the step kernels (:func:`gradband.world.env_kernels.env_step`,
    :func:`gradband.world.env_kernels.write_observations`) for both presets."""
    gm = GridMap(np.zeros((2, 2), dtype=np.bool_), (0, 0), (1, 1))
    for observation in ("perceptive", "blind"):
        venv = VecGridEnv([gm], 1, EnvConfig(observation=observation))  # type: ignore[arg-type]
        venv.step(np.zeros(1, dtype=np.int64))
