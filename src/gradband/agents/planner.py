"""A memoryless local planner (ours): the baseline a learned agent on the ``"local"`` observation must beat.

:class:`LocalPlanner` reads only the ``"local"`` observation (:mod:`gradband.world.env`): the
(2r+1) x (2r+1) window of blocked flags around the robot and the destination's offset. It needs
no training and keeps no memory between steps. Per observation:

1. the destination's cell relative to the robot, ``(round(ox W), round(oy H))`` from the
   offsets ``(ox, oy)`` (hence the planner is built with the map's width and height);
2. breadth-first search inside the window from the centre (the robot), with the environment's
   moves (4 or 8; a move needs only its target cell free, as in the environment), through free
   window cells;
3. the target: among the cells the search reached other than the centre, the one nearest the
   destination by Euclidean distance in cells; ties go to the cell fewer moves away, then to
   the first in the window's row-major order. The destination itself, when it is in the window
   and reachable, is at distance 0, so the planner goes there;
4. the action: the first move of a shortest path to the target (the search tries the moves in
   action order, so among shortest paths the one whose first move has the lowest index).

The robot's own cell is never a target: at a local minimum (no reachable cell in the window is
nearer the destination than the robot) the planner still steps to the best cell around, which
may lead out of a shallow dead end or into a cycle. A robot boxed in on all sides takes action 0
(a collision). The planner is deterministic, and so is the environment, so an episode either
reaches the destination or cycles until ``T_max``.

``metric="manhattan"`` ranks the cells by |dx| + |dy| instead (for comparisons).

The batch is planned by one compiled loop (Numba, :func:`_plan`); it meets the agent protocol
(:class:`gradband.agents.interface.Agent`) without a critic.
"""

from __future__ import annotations

from typing import Any, Literal

import numba
import numpy as np
from numpy.typing import NDArray

from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import moves_for

__all__ = ["LocalPlanner"]

Metric = Literal["euclidean", "manhattan"]


@numba.njit(cache=True)
def _plan(
    obs: NDArray[np.float32],
    radius: int,
    moves: NDArray[np.int64],
    width: int,
    height: int,
    manhattan: bool,
    out: NDArray[np.int64],
) -> None:
    """Actions ``out`` (B,) of the local planner (module docstring) for observations ``obs``."""
    side = 2 * radius + 1
    n = side * side
    centre = radius * side + radius
    dist = np.empty(n, dtype=np.int64)
    first = np.empty(n, dtype=np.int64)
    queue = np.empty(n, dtype=np.int64)
    for i in range(obs.shape[0]):
        row = obs[i]
        gx = np.int64(np.rint(row[n] * width))
        gy = np.int64(np.rint(row[n + 1] * height))
        dist[:] = -1
        dist[centre] = 0
        first[centre] = 0
        queue[0] = centre
        head, tail = 0, 1
        best, best_key, best_d = -1, np.inf, 0
        while head < tail:
            c = queue[head]
            head += 1
            cx, cy = c % side, c // side
            for a in range(moves.shape[0]):
                nx, ny = cx + moves[a, 0], cy + moves[a, 1]
                if nx < 0 or nx >= side or ny < 0 or ny >= side:
                    continue
                nb = ny * side + nx
                if dist[nb] >= 0 or row[nb] > 0.5:
                    continue
                dist[nb] = dist[c] + 1
                first[nb] = a if c == centre else first[c]
                queue[tail] = nb
                tail += 1
                # BFS meets cells in order of distance, then discovery: ties on the key go to the
                # nearer cell; among equally near ones to the first in row-major order.
                ex, ey = nx - radius - gx, ny - radius - gy
                key = np.float64(abs(ex) + abs(ey)) if manhattan else np.float64(ex * ex + ey * ey)
                if key < best_key or (key == best_key and dist[nb] == best_d and nb < best):
                    best, best_key, best_d = nb, key, dist[nb]
        out[i] = first[best] if best >= 0 else 0


class LocalPlanner:
    """The memoryless local planner (module docstring) for the ``"local"`` observation.

    Args:
        env_config: the environment settings; ``observation`` must be ``"local"`` (the window's
            radius and the moves are read from it).
        width, height: the map's size, to turn the observation's offsets back into cells.
        metric: ``"euclidean"`` (default) or ``"manhattan"``: how "nearest the destination" is measured.

    Raises:
        ConfigError: another observation preset, a size outside 1 .. 10,000, an unknown metric.
    """

    has_critic = False

    def __init__(self, env_config: EnvConfig, width: int, height: int, metric: Metric = "euclidean") -> None:
        if not isinstance(env_config, EnvConfig):
            raise ConfigError(f"env_config must be an EnvConfig, got {type(env_config).__name__}")
        if env_config.observation != "local":
            raise ConfigError(
                f"LocalPlanner reads the 'local' observation, got env_config.observation = {env_config.observation!r}"
            )
        for name, value in (("width", width), ("height", height)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 1 <= value <= 10_000:
                raise ConfigError(f"{name} must be an integer in 1..10000, got {value!r}")
        if metric not in ("euclidean", "manhattan"):
            raise ConfigError(f"metric must be 'euclidean' or 'manhattan', got {metric!r}")
        self._env_config = env_config
        self.width, self.height = int(width), int(height)
        self.metric = metric
        self._moves = np.asarray(moves_for(env_config.connectivity), dtype=np.int64)

    @property
    def env_config(self) -> EnvConfig:
        """The environment settings whose observations the planner reads."""
        return self._env_config

    def predict(self, obs: NDArray[Any], deterministic: bool = True) -> NDArray[np.int64]:
        """Actions ``(B,)`` (int64) for ``"local"`` observations ``(B, obs_dim)`` (or one ``(obs_dim,)``,
        giving ``(1,)``); the planner is deterministic, so ``deterministic`` changes nothing."""
        del deterministic
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim == 1:
            x = x[None, :]
        dim = self._env_config.obs_dim()
        if x.ndim != 2 or x.shape[1] != dim:
            raise ConfigError(f"LocalPlanner needs observations of shape (B, {dim}), got {np.shape(obs)}")
        out = np.empty(x.shape[0], dtype=np.int64)
        _plan(
            np.ascontiguousarray(x),
            self._env_config.view_radius,
            self._moves,
            self.width,
            self.height,
            self.metric == "manhattan",
            out,
        )
        return out

    def __repr__(self) -> str:
        return (
            f"LocalPlanner(r={self._env_config.view_radius}, {self._env_config.connectivity} moves, "
            f"{self.width} x {self.height}, {self.metric})"
        )
