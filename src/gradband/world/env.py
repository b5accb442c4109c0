"""The path-finding environment of the paper, as a Gymnasium environment.

``GridPathEnv`` — one robot on one :class:`~gradband.world.maps.GridMap`
===================================================================

The paper (Sections 3.1 and 5.1) has an A3C robot walk from a start to a destination on an N x N
grid with obstacles. It leaves the observation, the collision rule and the rewards open
(`docs/paper.md`); each is an :class:`EnvConfig` field here.

Observation (``EnvConfig.observation``)
    ``"perceptive"`` (default): ``[x, y, b_0, ..., b_{A-1}]`` as int64, where ``b_i`` is 1 when the
    neighbour in move direction ``i`` is blocked (obstacle or outside the map) — the paper's robot
    "perceives ... accessible status of all directions". ``"blind"``: ``[x, y]`` only, as in the
    coordinate-state maze demos that A3C path finding builds on. Space: ``MultiDiscrete``.
Actions
    ``Discrete(4)``: up, right, down, left (``gradband.world.maps.MOVES_4``: ``(dx, dy)`` = (0,-1), (1,0),
    (0,1), (-1,0); y grows downwards). ``connectivity=8`` adds the four diagonals (``MOVES_8``).
Rewards
    Every step ``-step_cost``. A move into an obstacle or off the map additionally costs
    ``-collision_penalty``. Reaching the destination gives ``+goal_reward``. With ``shaping=True``
    the potential-based term ``F = gamma * Phi(s') - Phi(s)``, ``Phi(s) = -shaping_scale * d(s)``
    (``d`` = BFS distance to the destination on the current map) is added; potential-based
    shaping leaves the optimal policy unchanged (Ng, Harada and Russell 1999, Theorem 1) when
    ``shaping_gamma`` equals the agent's discount. ``Phi`` is 0 in every terminal state.
Termination
    On reaching the destination; with ``collision="terminate"`` also on a collision (the robot
    stays where it was). With ``collision="block"`` (default) the robot stays in place.
Truncation
    After ``max_steps`` steps; default ``T_max = 4 (H + W)`` (160 on a 20 x 20 map, above the
    109-step arrival in the paper's attack-effect table).
Info
    ``position`` (x, y), ``steps``, ``reached`` (bool), ``collided`` (this step).

The paper measures time in seconds of a paced maze; time here is counted in steps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray

from gradband.errors import ConfigError
from gradband.limits import MAX_MAGNITUDE, MAX_STEPS
from gradband.world.maps import GridMap, generate_random_map, moves_for
from gradband.world.registration import ENV_ID as ENV_ID  # re-exported: the id lives with the registration
from gradband.world.registration import register_envs as _register_envs

ObservationPreset = Literal["perceptive", "blind"]
CollisionRule = Literal["block", "terminate"]
Connectivity = Literal[4, 8]


@dataclass(frozen=True)
class EnvConfig:
    """Environment settings the paper leaves open; defaults are documented in the module."""

    observation: ObservationPreset = "perceptive"
    """'perceptive': position plus blocked flags of the neighbours; 'blind': position only."""
    connectivity: Connectivity = 4
    """Number of moves: 4 (default) or 8 (adds diagonals); CDG's blocking check uses the same."""
    collision: CollisionRule = "block"
    """'block': stay in place with a penalty; 'terminate': the episode ends."""
    step_cost: float = 0.01
    """Cost of every step (reward -step_cost)."""
    collision_penalty: float = 0.05
    """Extra cost of a move into an obstacle or off the map."""
    goal_reward: float = 1.0
    """Reward for reaching the destination."""
    shaping: bool = True
    """Add potential-based shaping on the BFS distance to the destination."""
    shaping_scale: float = 0.1
    """Potential Phi(s) = -shaping_scale * BFS distance."""
    shaping_gamma: float = 0.99
    """Discount used in the shaping term; equal to the agent's gamma for policy invariance."""
    max_steps: int | None = None
    """Truncation limit T_max, at most :data:`gradband.limits.MAX_STEPS`; None means 4 * (height + width)."""

    def __post_init__(self) -> None:
        if self.observation not in ("perceptive", "blind"):
            raise ConfigError(f"observation must be 'perceptive' or 'blind', got {self.observation!r}")
        if self.connectivity not in (4, 8):
            raise ConfigError(f"connectivity must be 4 or 8, got {self.connectivity!r}")
        if self.collision not in ("block", "terminate"):
            raise ConfigError(f"collision must be 'block' or 'terminate', got {self.collision!r}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ConfigError(f"max_steps must be at least 1, got {self.max_steps}")
        if self.max_steps is not None and self.max_steps > MAX_STEPS:
            raise ConfigError(f"max_steps must be at most {MAX_STEPS:,} (or None for 4 (H + W)), got {self.max_steps}")
        for name in ("step_cost", "collision_penalty", "goal_reward", "shaping_scale"):
            value = getattr(self, name)
            if not -MAX_MAGNITUDE <= value <= MAX_MAGNITUDE:  # NaN fails too
                raise ConfigError(
                    f"{name} must be a finite number in [-{MAX_MAGNITUDE:,.0f}, {MAX_MAGNITUDE:,.0f}], got {value}"
                )
        if not 0.0 < self.shaping_gamma <= 1.0:
            raise ConfigError(f"shaping_gamma must be in (0, 1], got {self.shaping_gamma}")

    def t_max(self, height: int, width: int) -> int:
        """The truncation limit for a map of this size."""
        return self.max_steps if self.max_steps is not None else 4 * (height + width)

    @property
    def n_actions(self) -> int:
        return self.connectivity

    def obs_dim(self) -> int:
        """Length of one observation vector."""
        return 2 + (self.n_actions if self.observation == "perceptive" else 0)

    def with_(self, **changes: Any) -> EnvConfig:
        """A copy with some fields changed (configs are immutable)."""
        return replace(self, **changes)


def blocked_bits(gm: GridMap, connectivity: int = 4) -> NDArray[np.uint8]:
    """Per cell, bit ``i`` set when move ``i`` from that cell is blocked; shape (H, W), uint8."""
    h, w = gm.shape
    pad = np.ones((h + 2, w + 2), dtype=np.bool_)
    pad[1:-1, 1:-1] = gm.obstacles
    bits = np.zeros((h, w), dtype=np.uint8)
    for i, (dx, dy) in enumerate(moves_for(connectivity)):
        bits |= pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w].astype(np.uint8) << i
    return bits


def potential(gm: GridMap, config: EnvConfig) -> NDArray[np.float64]:
    """Shaping potential Phi per cell (H, W); cells cut off from the destination get the
    potential of the farthest reachable cell minus one step."""
    return potential_from_distance(gm.distance_field(config.connectivity), config)


def potential_from_distance(distance: NDArray[np.integer], config: EnvConfig) -> NDArray[np.float64]:
    """:func:`potential` of a map given its BFS distance field (H, W) (-1: unreachable)."""
    d = distance.astype(np.float64)
    far = d.max() + 1.0 if (d >= 0).any() else 1.0
    d[d < 0] = far
    return -config.shaping_scale * d


class GridPathEnv(gym.Env[NDArray[np.int64], np.int64]):
    """A robot walking from ``gm.start`` to ``gm.goal``; the full spec is in the module docstring.

    Args:
        gm: the map; if None, a random map is generated from ``size``, ``density``, ``map_seed``.
        config: an :class:`EnvConfig`.
        size, density, map_seed: used only when ``gm`` is None (for ``gymnasium.make``).
        render_mode: ``"ansi"`` (text) or None.

    ``reset(options={"map": other_map})`` swaps in another map of any size with the same config
    (the observation space follows the size, so keep the size when a model is attached).
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        gm: GridMap | None = None,
        config: EnvConfig | None = None,
        *,
        size: int = 20,
        density: float = 0.1,
        map_seed: int = 0,
        render_mode: str | None = None,
    ) -> None:
        self.config = config if config is not None else EnvConfig()
        if render_mode not in (None, "ansi"):
            raise ConfigError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        self.render_mode = render_mode
        self._moves = np.asarray(moves_for(self.config.connectivity), dtype=np.int64)
        self.action_space = spaces.Discrete(self.config.n_actions)
        self._set_map(gm if gm is not None else generate_random_map(size, density, map_seed))
        self._pos = np.asarray(self.map.start, dtype=np.int64)
        self._steps = 0
        self._reached = False
        self._trajectory: list[tuple[int, int]] = []

    def _set_map(self, gm: GridMap) -> None:
        self.map = gm
        h, w = gm.shape
        self.max_steps = self.config.t_max(h, w)
        self._bits = blocked_bits(gm, self.config.connectivity)
        self._phi = potential(gm, self.config)
        nvec = [w, h] + ([2] * self.config.n_actions if self.config.observation == "perceptive" else [])
        self.observation_space = spaces.MultiDiscrete(np.asarray(nvec, dtype=np.int64))

    def _obs(self) -> NDArray[np.int64]:
        x, y = int(self._pos[0]), int(self._pos[1])
        if self.config.observation == "blind":
            return np.array([x, y], dtype=np.int64)
        bits = int(self._bits[y, x])
        flags = [(bits >> i) & 1 for i in range(self.config.n_actions)]
        return np.array([x, y, *flags], dtype=np.int64)

    def _info(self, collided: bool = False) -> dict[str, Any]:
        return {
            "position": (int(self._pos[0]), int(self._pos[1])),
            "steps": self._steps,
            "reached": self._reached,
            "collided": collided,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.int64], dict[str, Any]]:
        super().reset(seed=seed)
        if options and options.get("map") is not None:
            self._set_map(options["map"])
        self._pos = np.asarray(self.map.start, dtype=np.int64)
        self._steps = 0
        self._reached = False
        self._trajectory = [self.map.start]
        return self._obs(), self._info()

    def step(self, action: int | np.integer) -> tuple[NDArray[np.int64], float, bool, bool, dict[str, Any]]:
        a = int(action)
        if not 0 <= a < self.config.n_actions:
            raise ValueError(f"action {action!r} outside 0..{self.config.n_actions - 1}")
        cfg = self.config
        x, y = int(self._pos[0]), int(self._pos[1])
        collided = bool((int(self._bits[y, x]) >> a) & 1)
        reward = -cfg.step_cost
        terminated = False
        if collided:
            reward -= cfg.collision_penalty
            terminated = cfg.collision == "terminate"
            nx, ny = x, y
        else:
            nx, ny = x + int(self._moves[a, 0]), y + int(self._moves[a, 1])
        self._pos = np.array([nx, ny], dtype=np.int64)
        self._steps += 1
        if (nx, ny) == self.map.goal:
            self._reached = True
            terminated = True
            reward += cfg.goal_reward
        if cfg.shaping:
            # Phi of a terminal state is 0 (Ng et al. 1999), so the shaped return telescopes to
            # -Phi(start) on every episode and the optimal policy is unchanged.
            phi_next = 0.0 if terminated else float(self._phi[ny, nx])
            reward += cfg.shaping_gamma * phi_next - float(self._phi[y, x])
        truncated = not terminated and self._steps >= self.max_steps
        self._trajectory.append((nx, ny))
        return self._obs(), float(reward), terminated, truncated, self._info(collided)

    @property
    def trajectory(self) -> list[tuple[int, int]]:
        """Cells visited since the last reset, start included."""
        return list(self._trajectory)

    def render(self) -> str | None:  # type: ignore[override]
        if self.render_mode != "ansi":
            return None
        from gradband.world.render import ascii_render

        return ascii_render(self.map, trajectory=self._trajectory)


def register_envs() -> None:
    """Register ``gradband/GridPath-v0`` with Gymnasium (idempotent).

    ``import gradband`` already did (through :mod:`gradband.world.registration`, which holds the
    registration); calling this again is harmless and never re-registers.
    """
    _register_envs()
