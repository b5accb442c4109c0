"""``VecGridEnv``: B path-finding environments over M maps of one size, stepped in one array call.

Each environment ``b`` walks on map ``map_index[b]`` (by default ``b // (B // M)``: B/M
environments per map). The transitions are exactly those of :class:`gradband.world.env.GridPathEnv`
with the same :class:`~gradband.world.env.EnvConfig` (tested), computed on flat cell indices
``c = y * W + x`` by one compiled loop over the environments (:func:`gradband.world.env_kernels.env_step`;
it replaced whole-array NumPy operations, about 40 calls per step, BENCHMARKS.md):

- per map and cell, a ``uint8`` of blocked-direction bits (obstacle or border), so a move is legal
  when its bit is clear, and the perceptive observation is that byte unpacked;
- per map and cell, the shaping potential ``Phi``;
- for the ``"local"`` preset, per map the padded blocked grid (:func:`gradband.world.env.padded_blocked`,
  (H + 2r) x (W + 2r) uint8) that the window kernels of :mod:`gradband.world.local_view` read
  (for r <= 3, per cell its window as one uint64 built from it, the faster path); the
  observations are then float32 (int32 for the other presets).

Auto-reset ("same-step"): when an environment terminates or is truncated, ``step`` returns the
observation of its fresh start state; the observation it reached is in ``final_obs`` (used to
bootstrap the value of truncated episodes), and the flat cell ``y * W + x`` it reached in
``final_cell`` (every preset), so callers need not decode positions from observations.

Maps are swapped in with :meth:`set_maps` into the preallocated arrays (no reallocation); the
environments on a swapped map restart.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gradband.errors import ConfigError
from gradband.world.env import EnvConfig, blocked_bits, padded_blocked, potential, potential_from_distance
from gradband.world.maps import GridMap, moves_for


@dataclass
class VecStep:
    """What one :meth:`VecGridEnv.step` returns; arrays are views into reused buffers."""

    obs: NDArray[Any]
    """(B, obs_dim) observations after auto-reset (int32; float32 for the 'local' preset)."""
    reward: NDArray[np.float32]
    """(B,) rewards."""
    terminated: NDArray[np.bool_]
    """(B,) destination reached (or collision, with collision='terminate')."""
    truncated: NDArray[np.bool_]
    """(B,) T_max reached."""
    reached: NDArray[np.bool_]
    """(B,) the destination was reached this step."""
    final_obs: NDArray[Any]
    """(B, obs_dim) observations before auto-reset (equal to obs where not done)."""
    steps: NDArray[np.int32]
    """(B,) episode length so far (the ended episodes' lengths where done)."""
    final_cell: NDArray[np.int64]
    """(B,) flat cell ``y * W + x`` each environment reached this step, before auto-reset."""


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
        self._local = cfg.observation == "local"
        r = cfg.view_radius
        self._pad_hw = (self.height + 2 * r) * (self.width + 2 * r) if self._local else 0
        self._pad = np.ones(self.n_maps * self._pad_hw, dtype=np.uint8)  # local: the padded grids
        # local with r <= 3: each cell's window as one uint64 (gradband.world.local_view.window_masks)
        self._masked = self._local and (2 * r + 1) ** 2 <= 64
        self._masks = np.zeros(self.n_maps * hw if self._masked else 0, dtype=np.uint64)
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
        self._pad_base = self.map_index * self._pad_hw
        obs_dtype = np.float32 if self._local else np.int32
        self._obs = np.zeros((b, self.obs_dim), dtype=obs_dtype)
        self._final = np.zeros((b, self.obs_dim), dtype=obs_dtype)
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
            if self._local:
                pad = padded_blocked(gm, self.config.view_radius)
                self._pad[slot * self._pad_hw : (slot + 1) * self._pad_hw] = pad.ravel()
                if self._masked:
                    from gradband.world.local_view import window_masks

                    self._masks[sl] = window_masks(pad, self.config.view_radius).ravel()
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
    def _observe(self, cell: NDArray[np.int64], out: NDArray[Any]) -> NDArray[Any]:
        cell = np.ascontiguousarray(cell, dtype=np.int64)
        if self._masked:
            from gradband.world import local_view

            local_view.write_masked(
                cell, self._base, self._env_goal, self._masks, self.width, self.height, self.obs_dim - 2, out
            )
            return out
        if self._local:
            from gradband.world import local_view

            local_view.write_local(
                cell,
                self._pad_base,
                self._env_goal,
                self._pad,
                self.width,
                self.height,
                self.config.view_radius,
                out,
            )
            return out
        from gradband.world import env_kernels  # imported on use: processes that never step a VecGridEnv skip numba

        env_kernels.write_observations(cell, self._base, self._bits, self.width, self._n_flags, out)
        return out

    def observe(self) -> NDArray[Any]:
        """Current observations (B, obs_dim)."""
        return self._observe(self.cell, self._obs)

    def blocked(self) -> NDArray[np.uint8]:
        """(B,) blocked-direction bits at each environment's cell."""
        return self._bits[self._base + self.cell]

    def reset(self, seed: int | None = None) -> NDArray[Any]:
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
        if self._masked:
            from gradband.world import local_view

            local_view.write_masked_step(
                self._final_cell,
                self.cell,
                done,
                self._base,
                self._env_goal,
                self._masks,
                self.width,
                self.height,
                self.obs_dim - 2,
                self._final,
                self._obs,
            )
            return VecStep(self._obs, self._reward, term, trunc, reached, self._final, self._ended, self._final_cell)
        if self._local:
            from gradband.world import local_view

            local_view.write_local_step(
                self._final_cell,
                self.cell,
                done,
                self._pad_base,
                self._env_goal,
                self._pad,
                self.width,
                self.height,
                cfg.view_radius,
                self._final,
                self._obs,
            )
            return VecStep(self._obs, self._reward, term, trunc, reached, self._final, self._ended, self._final_cell)
        final = self._observe(self._final_cell, self._final)
        if done.any():
            obs = self._observe(self.cell, self._obs)
        else:
            obs = self._obs
            obs[...] = final
        return VecStep(obs, self._reward, term, trunc, reached, final, self._ended, self._final_cell)


def warm_up() -> None:
    """Compile (or load from the disk cache) the step kernels (:func:`gradband.world.env_kernels.env_step`,
    :func:`gradband.world.env_kernels.write_observations`) for both presets the trainers use (the
    'local' preset's kernels, :mod:`gradband.world.local_view`, compile on first use)."""
    gm = GridMap(np.zeros((2, 2), dtype=np.bool_), (0, 0), (1, 1))
    for observation in ("perceptive", "blind"):
        venv = VecGridEnv([gm], 1, EnvConfig(observation=observation))  # type: ignore[arg-type]
        venv.step(np.zeros(1, dtype=np.int64))
