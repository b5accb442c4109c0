"""Compiled step kernels (Numba) of the vectorised environment :class:`gradband.world.vec_env.VecGridEnv`.

:func:`env_step` advances every environment by one action (the same transitions and float32
rewards as :class:`gradband.world.env.GridPathEnv`, tested against it), and
:func:`write_observations` writes their observations. :mod:`gradband.world.vec_env` imports this
module where it first steps, so a process that never steps a VecGridEnv does not import Numba.
Compiled on first use and cached on disk (``cache=True``); :func:`gradband.world.vec_env.warm_up`
compiles both for both presets.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True)
def write_observations(
    cell: NDArray[np.int64],
    base: NDArray[np.int64],
    bits: NDArray[np.uint8],
    width: int,
    flags: int,
    out: NDArray[np.int32],
) -> None:
    """Observations ``[x, y, flag_0 .. flag_{flags-1}]`` of the environments at ``cell``
    (flag a: bit a of the cell's blocked-direction byte; ``flags`` 0 for the blind preset)."""
    for i in range(cell.shape[0]):
        c = cell[i]
        out[i, 0] = c % width
        out[i, 1] = c // width
        if flags:
            b = bits[base[i] + c]
            for a in range(flags):
                out[i, 2 + a] = (b >> a) & 1


@numba.njit(cache=True)
def env_step(
    cell: NDArray[np.int64],
    steps: NDArray[np.int32],
    actions: NDArray[np.int64],
    base: NDArray[np.int64],
    start: NDArray[np.int64],
    goal: NDArray[np.int64],
    bits: NDArray[np.uint8],
    phi: NDArray[np.float32],
    offsets: NDArray[np.int64],
    max_steps: int,
    collision_terminates: bool,
    rewards: bool,
    shaping: bool,
    costs: NDArray[np.float32],
    final_cell: NDArray[np.int64],
    reward: NDArray[np.float32],
    terminated: NDArray[np.bool_],
    truncated: NDArray[np.bool_],
    reached: NDArray[np.bool_],
    ended_steps: NDArray[np.int32],
) -> None:
    """One step of every environment of :class:`gradband.world.vec_env.VecGridEnv`, in place on
    ``cell`` and ``steps`` (auto-reset), the outputs into the last six arrays. ``costs`` =
    [step cost, collision penalty, goal reward, shaping gamma] (float32: the rewards are float32
    sums in the order GridPathEnv adds them)."""
    step_cost, penalty, goal_reward, gamma = costs[0], costs[1], costs[2], costs[3]
    for i in range(cell.shape[0]):
        here = base[i] + cell[i]
        a = actions[i]
        collided = (bits[here] >> a) & 1 == 1
        new = cell[i] if collided else cell[i] + offsets[a]
        steps[i] += 1
        hit = new == goal[i]
        term = hit or (collided and collision_terminates)
        trunc = (not term) and steps[i] >= max_steps
        r = np.float32(0.0)
        if rewards:
            r = -step_cost
            if collided:
                r = r - penalty
            if hit:
                r = r + goal_reward
            if shaping:
                phi_next = np.float32(0.0) if term else phi[base[i] + new]
                r = r + (gamma * phi_next - phi[here])
        final_cell[i] = new
        reward[i], terminated[i], truncated[i], reached[i] = r, term, trunc, hit
        ended_steps[i] = steps[i]
        if term or trunc:
            cell[i] = start[i]
            steps[i] = 0
        else:
            cell[i] = new
