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
    ``"local"`` (ours, no position): an egocentric window of blocked flags and the destination's
    offset, as float32, length ``(2 r + 1)^2 + 2`` with ``r = EnvConfig.view_radius`` (1 ..
    :data:`MAX_VIEW_RADIUS`, default 2: 27 entries). First the window, row-major: ``dy`` from
    ``-r`` to ``r`` (outer), ``dx`` from ``-r`` to ``r`` (inner), entry ``(dy + r) (2 r + 1) +
    dx + r`` is cell ``(x + dx, y + dy)``: 1.0 when it is blocked (an obstacle or outside the
    map), 0.0 when free; the centre entry is the robot's own cell (always 0.0) and the
    destination shows as free. Then ``(goal_x - x) / W`` and ``(goal_y - y) / H``, in (-1, 1).
    Space: ``Box`` (float32; the window in [0, 1], the offsets in [-1, 1]). The observation
    does not depend on the map's size beyond the offsets' scale, so one network can read maps of
    any size; gradband's per-map networks (:class:`gradband.agents.models.ActorCritic`) read
    positions and refuse it.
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
    After ``T_max`` steps: ``EnvConfig.max_steps``, default ``4 (H + W)`` (160 on a 20 x 20 map,
    above the 109-step arrival in the paper's attack-effect table). Through ``gymnasium.make(...,
    max_episode_steps=K)`` the limit is ``K`` instead (``max_episode_steps`` wins over
    ``max_steps``; the ``TimeLimit`` wrapper and the environment then truncate at the same step).
    The registered specs have ``max_episode_steps=None`` because ``T_max`` depends on the map's size.
Info
    ``position`` (x, y), ``steps``, ``reached`` (bool), ``collided`` (this step); the procedural
    id adds ``map_seed`` (the seed of the episode's map).
Rendering (``render_mode``, ``metadata["render_modes"]``, ``render_fps`` 4)
    None (default): ``render()`` returns None. ``"rgb_array"``: an RGB uint8 array
    ``(H * p, W * p, 3)``, ``p`` = :func:`frame_cell_px` (16 pixels per cell, fewer beyond 64
    cells so a side is at most 1024 pixels): free cells white, obstacles dark, visited cells light
    green, start blue, destination red, the robot a yellow square
    (:func:`gradband.world.render.rgb_frame`, NumPy only). ``"ansi"``: the text map with the
    trajectory ``*`` and the robot ``@`` (:func:`gradband.world.render.ascii_frame`). Any other
    mode: :class:`~gradband.errors.ConfigError`.

Gymnasium ids (registered on ``import gradband``, :mod:`gradband.world.registration`)
    ``gradband/GridPath-v0`` (:class:`GridPathEnv`): one fixed map, ``gm=`` or
    ``generate_random_map(size, density, map_seed)`` (``seed=`` is another name of ``map_seed``);
    ``reset(seed=...)`` seeds the environment's RNG but keeps the map.
    ``gradband/GridPathRandom-v0`` (:class:`GridPathRandomEnv`): a new random map at every reset,
    ``generate_random_map(size, density, s, connectivity)`` with ``s`` the reset's seed, or drawn
    from the environment's RNG on a reset without a seed; so the envs of
    ``gymnasium.make_vec(..., num_envs=n)`` reset with ``seed=0`` play maps 0 .. n-1, and a seeded
    sequence of resets repeats its maps.
    Both take the :class:`EnvConfig` fields as keywords (``gymnasium.make(id, observation="blind",
    connectivity=8)``) or ``config=EnvConfig(...)``, not both; an unknown keyword is a
    ConfigError naming it.

The paper measures time in seconds of a paced maze; time here is counted in steps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from dataclasses import fields as dataclass_fields
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import RecordConstructorArgs, seeding
from numpy.typing import NDArray

from gradband.errors import ConfigError
from gradband.limits import MAX_MAGNITUDE, MAX_STEPS
from gradband.world.maps import GridMap, generate_random_map, moves_for
from gradband.world.registration import ENV_ID as ENV_ID  # re-exported: the ids live with the registration
from gradband.world.registration import RANDOM_ENV_ID as RANDOM_ENV_ID
from gradband.world.registration import register_envs as _register_envs

ObservationPreset = Literal["perceptive", "blind", "local"]
CollisionRule = Literal["block", "terminate"]
Connectivity = Literal[4, 8]

#: Largest ``EnvConfig.view_radius``: a 21 x 21 window (443 entries).
MAX_VIEW_RADIUS = 10


@dataclass(frozen=True)
class EnvConfig:
    """Environment settings the paper leaves open; defaults are documented in the module."""

    observation: ObservationPreset = "perceptive"
    """'perceptive': position plus blocked flags of the neighbours; 'blind': position only; 'local': window + goal offset."""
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
    view_radius: int = 2
    """Radius r of the 'local' observation's (2r+1) x (2r+1) window, 1..MAX_VIEW_RADIUS; unused by the others."""

    def __post_init__(self) -> None:
        if self.observation not in ("perceptive", "blind", "local"):
            raise ConfigError(f"observation must be 'perceptive', 'blind' or 'local', got {self.observation!r}")
        r = self.view_radius
        if isinstance(r, bool) or not isinstance(r, (int, np.integer)) or not 1 <= r <= MAX_VIEW_RADIUS:
            raise ConfigError(f"view_radius must be an integer in 1..{MAX_VIEW_RADIUS}, got {r!r}")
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
        if self.observation == "local":
            return (2 * self.view_radius + 1) ** 2 + 2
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


def padded_blocked(gm: GridMap, radius: int) -> NDArray[np.uint8]:
    """The map's obstacles framed by ``radius`` blocked cells, shape (H + 2 r, W + 2 r), uint8
    (1 blocked): the 'local' window of cell (x, y) is ``pad[y : y + 2 r + 1, x : x + 2 r + 1]``."""
    h, w = gm.shape
    pad = np.ones((h + 2 * radius, w + 2 * radius), dtype=np.uint8)
    pad[radius : radius + h, radius : radius + w] = gm.obstacles
    return pad


def local_observation_space(radius: int) -> spaces.Box:
    """The 'local' observation's space: the window in [0, 1], the two offsets in [-1, 1]."""
    n = (2 * radius + 1) ** 2
    low = np.concatenate([np.zeros(n, dtype=np.float32), np.full(2, -1.0, dtype=np.float32)])
    return spaces.Box(low=low, high=np.ones(n + 2, dtype=np.float32), dtype=np.float32)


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


def _config_from_kwargs(config: EnvConfig | None, fields: dict[str, Any]) -> EnvConfig:
    """``config``, or an :class:`EnvConfig` built from flat keyword arguments (never both)."""
    if not fields:
        return config if config is not None else EnvConfig()
    names = {f.name for f in dataclass_fields(EnvConfig)}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise ConfigError(
            f"unknown environment argument(s) {', '.join(map(repr, unknown))}; "
            f"expected EnvConfig fields ({', '.join(sorted(names))}) or the environment's own arguments"
        )
    if config is not None:
        raise ConfigError(
            f"give either config=EnvConfig(...) or EnvConfig fields as keywords ({', '.join(sorted(fields))}), not both"
        )
    return EnvConfig(**fields)


def _check_render_mode(render_mode: str | None, modes: list[str]) -> str | None:
    if render_mode is not None and render_mode not in modes:
        raise ConfigError(f"render_mode must be None or one of {', '.join(map(repr, modes))}, got {render_mode!r}")
    return render_mode


class GridPathEnv(gym.Env[NDArray[np.int64], np.int64]):
    """A robot walking from ``gm.start`` to ``gm.goal``; the full spec is in the module docstring.

    Args:
        gm: the map; if None, a random map is generated from ``size``, ``density`` and
            ``map_seed`` (``generate_random_map(size, density, map_seed)``).
        config: an :class:`EnvConfig`; or give its fields as keywords instead (``observation=
            "blind", connectivity=8, ...``), not both.
        size, density, map_seed: used only when ``gm`` is None (for ``gymnasium.make``);
            ``map_seed`` defaults to 0.
        seed: another name of ``map_seed`` (give at most one of them).
        render_mode: None, ``"rgb_array"`` or ``"ansi"`` (see the module docstring).

    Raises:
        ConfigError: an unknown keyword, ``config`` together with field keywords, both
            ``seed`` and ``map_seed``, a bad field value or render mode.

    ``reset(options={"map": other_map})`` swaps in another map of any size with the same config
    (the observation space follows the size, so keep the size when a model is attached).
    """

    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": 4}

    def __init__(
        self,
        gm: GridMap | None = None,
        config: EnvConfig | None = None,
        *,
        size: int = 20,
        density: float = 0.1,
        map_seed: int | None = None,
        seed: int | None = None,
        render_mode: str | None = None,
        **fields: Any,
    ) -> None:
        self.config = _config_from_kwargs(config, fields)
        self.render_mode = _check_render_mode(render_mode, self.metadata["render_modes"])
        if seed is not None and map_seed is not None:
            raise ConfigError(f"seed and map_seed name the same thing: give one, got seed={seed}, map_seed={map_seed}")
        self._episode_limit: int | None = None
        self._moves = np.asarray(moves_for(self.config.connectivity), dtype=np.int64)
        self.action_space = spaces.Discrete(self.config.n_actions)
        if gm is None:
            first = map_seed if map_seed is not None else seed if seed is not None else 0
            gm = generate_random_map(size, density, first)
        self._set_map(gm)
        self._pos = np.asarray(self.map.start, dtype=np.int64)
        self._steps = 0
        self._reached = False
        self._trajectory: list[tuple[int, int]] = [self.map.start]

    def _set_map(self, gm: GridMap) -> None:
        self.map = gm
        h, w = gm.shape
        self.max_steps = self._episode_limit if self._episode_limit is not None else self.config.t_max(h, w)
        self._bits = blocked_bits(gm, self.config.connectivity)
        self._phi = potential(gm, self.config)
        if self.config.observation == "local":
            self._pad = padded_blocked(gm, self.config.view_radius)
            self.observation_space = local_observation_space(self.config.view_radius)  # type: ignore[assignment]
            return
        nvec = [w, h] + ([2] * self.config.n_actions if self.config.observation == "perceptive" else [])
        self.observation_space = spaces.MultiDiscrete(np.asarray(nvec, dtype=np.int64))

    def set_episode_limit(self, limit: int | None) -> None:
        """Truncate after ``limit`` steps from now on (None: back to ``config.t_max`` of the map).

        :class:`EpisodeLimitFromSpec` calls this with ``gymnasium.make``'s ``max_episode_steps``.
        """
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1):
            raise ConfigError(f"episode limit must be a positive integer or None, got {limit!r}")
        self._episode_limit = None if limit is None else int(limit)
        h, w = self.map.shape
        self.max_steps = self._episode_limit if self._episode_limit is not None else self.config.t_max(h, w)

    def _obs(self) -> NDArray[np.int64]:
        x, y = int(self._pos[0]), int(self._pos[1])
        if self.config.observation == "local":  # float32 (module docstring)
            r, (gx, gy), (h, w) = self.config.view_radius, self.map.goal, self.map.shape
            out = np.empty(self.config.obs_dim(), dtype=np.float32)
            out[:-2] = self._pad[y : y + 2 * r + 1, x : x + 2 * r + 1].ravel()
            out[-2], out[-1] = (gx - x) / w, (gy - y) / h
            return out  # type: ignore[return-value]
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

    def _next_map(self, seed: int | None) -> GridMap | None:
        """The map of the episode a reset starts (None: keep the current one)."""
        return None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.int64], dict[str, Any]]:
        super().reset(seed=seed)
        if options and options.get("map") is not None:
            self._set_map(options["map"])
        else:
            gm = self._next_map(seed)
            if gm is not None:
                self._set_map(gm)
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

    def render(self) -> NDArray[np.uint8] | str | None:  # type: ignore[override]
        if self.render_mode is None:
            return None
        position = (int(self._pos[0]), int(self._pos[1]))
        if self.render_mode == "ansi":
            from gradband.world.render import ascii_frame

            return ascii_frame(self.map, position, self._trajectory)
        from gradband.world.render import rgb_frame

        return rgb_frame(self.map, position, self._trajectory, cell_px=frame_cell_px(self.map))


def frame_cell_px(gm: GridMap) -> int:
    """Pixels per cell of an ``rgb_array`` frame: 16, fewer on maps wider than 64 cells, so the
    longer side of a frame is at most 1024 pixels (one pixel per cell at least)."""
    return max(1, min(16, 1024 // max(gm.shape)))


class GridPathRandomEnv(GridPathEnv):
    """:class:`GridPathEnv` on a new random map at every reset (``gradband/GridPathRandom-v0``).

    The map of an episode is ``generate_random_map(size, density, s, connectivity=config.connectivity)``
    where ``s`` is the seed of ``reset(seed=s)``; a reset without a seed draws ``s`` from the
    environment's own RNG (``np_random``, seeded by the last seeded reset), so every episode has
    a new layout and a seeded sequence of resets repeats its maps. ``info["map_seed"]`` is ``s``.
    ``reset(options={"map": gm})`` still plays ``gm`` (``info["map_seed"]`` is then None).

    Args:
        config: an :class:`EnvConfig`, or its fields as keywords (not both).
        size: ``N`` of the N x N maps (or ``(height, width)``); fixed, so the observation space
            is the same for every episode.
        density: obstacle probability of the maps.
        seed: the seed of the first reset that gives none (``reset()`` then acts as
            ``reset(seed=seed)`` once); None: Gymnasium's fresh entropy.
        render_mode: as :class:`GridPathEnv`.
    """

    def __init__(
        self,
        config: EnvConfig | None = None,
        *,
        size: int | tuple[int, int] = 20,
        density: float = 0.1,
        seed: int | None = None,
        render_mode: str | None = None,
        **fields: Any,
    ) -> None:
        cfg = _config_from_kwargs(config, fields)
        self.size = size
        self.density = float(density)
        self._first_seed = seed
        first = generate_random_map(size, density, seed if seed is not None else 0, connectivity=cfg.connectivity)
        super().__init__(first, cfg, render_mode=render_mode)
        self.map_seed: int | None = None

    def _next_map(self, seed: int | None) -> GridMap | None:
        if seed is None and self._first_seed is not None:
            seed, self._first_seed = self._first_seed, None
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        elif seed is not None:
            self._first_seed = None
        s = int(seed) if seed is not None else int(self.np_random.integers(2**63 - 1))
        self.map_seed = s
        return generate_random_map(self.size, self.density, s, connectivity=self.config.connectivity)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.int64], dict[str, Any]]:
        self.map_seed = None
        obs, info = super().reset(seed=seed, options=options)
        info["map_seed"] = self.map_seed
        return obs, info

    def step(self, action: int | np.integer) -> tuple[NDArray[np.int64], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = super().step(action)
        info["map_seed"] = self.map_seed
        return obs, reward, terminated, truncated, info


class EpisodeLimitFromSpec(
    gym.Wrapper[NDArray[np.int64], np.int64, NDArray[np.int64], np.int64], RecordConstructorArgs
):
    """Hands ``gymnasium.make``'s ``max_episode_steps`` to the environment (a pass-through otherwise).

    Gymnasium applies ``max_episode_steps`` as a ``TimeLimit`` wrapper that the environment
    never sees, so the environment's own ``T_max`` (4 (H + W) by default) would end the episode
    first. Both registered ids list this wrapper in their spec's ``additional_wrappers``, which
    ``make`` applies outside the ``TimeLimit``: it reads the limit from ``env.spec`` and calls
    :meth:`GridPathEnv.set_episode_limit`, so ``max_episode_steps`` wins over
    ``EnvConfig.max_steps`` and both truncate at the same step.
    """

    def __init__(self, env: gym.Env[NDArray[np.int64], np.int64]) -> None:
        RecordConstructorArgs.__init__(self)
        gym.Wrapper.__init__(self, env)
        limit = env.spec.max_episode_steps if env.spec is not None else None
        inner = env.unwrapped
        if limit is not None and isinstance(inner, GridPathEnv):
            inner.set_episode_limit(limit)


def register_envs() -> None:
    """Register ``gradband/GridPath-v0`` with Gymnasium (idempotent).

    ``import gradband`` already did (through :mod:`gradband.world.registration`, which holds the
    registration); calling this again is harmless and never re-registers.
    """
    _register_envs()
