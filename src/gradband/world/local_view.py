"""Compiled kernels (Numba) of the ``"local"`` observation in :class:`gradband.world.vec_env.VecGridEnv`.

The observation (spec: :mod:`gradband.world.env`) is a (2r+1) x (2r+1) window of blocked flags
around the robot, row-major, then the destination's offset scaled by the map's size. Per map
the vectorised environment keeps the map framed by ``r`` blocked cells,
:func:`gradband.world.env.padded_blocked` (uint8, (H + 2r) x (W + 2r), flattened into one array
for all maps), so the window of cell ``(x, y)`` is ``2r + 1`` contiguous runs of ``2r + 1`` bytes
starting at ``(y, x)`` of the padded grid: no bounds checks, no branches.

:func:`write_local` writes the observations of cells (``observe``); :func:`write_local_step`
writes, in one pass over the environments, the observation each reached (``final_obs``) and the
one it continues from (``obs``: a copy of that row, or the start state's where the episode
ended), which is what one :meth:`VecGridEnv.step` needs.

Windows of at most 64 cells (r <= 3, the radii the study reports) take a faster path: per map
and cell the whole window as one ``uint64`` (:func:`window_masks`, built from the padded grid),
unpacked by :func:`write_masked` / :func:`write_masked_step`; the gather from the padded grid
runs 2r + 1 short loops that the compiler does not vectorise, the unpacking one loop that it
does (kernel alone, 16,384 environments: about 4x faster at r = 2 and 3, 2-core AMD EPYC). Like
:mod:`gradband.world.env_kernels`, imported on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, inline="always")
def _window(
    cell: np.int64,
    pad_base: np.int64,
    goal: np.int64,
    pad: NDArray[np.uint8],
    width: int,
    height: int,
    radius: int,
    out: NDArray[np.float32],
    i: int,
) -> None:
    """The observation of one environment at flat ``cell`` into row ``i`` of ``out`` (indexed
    in two dimensions: a row view per environment costs about a fifth more)."""
    x = cell % width
    y = cell // width
    side = 2 * radius + 1
    stride = width + 2 * radius
    top = pad_base + y * stride + x
    for dy in range(side):
        src = top + dy * stride
        k = dy * side
        for dx in range(side):
            out[i, k + dx] = pad[src + dx]
    k = side * side
    # float64 division rounded once to float32: the same value as GridPathEnv's NumPy assignment.
    out[i, k] = np.float32((goal % width - x) / width)
    out[i, k + 1] = np.float32((goal // width - y) / height)


@numba.njit(cache=True)
def write_local(
    cell: NDArray[np.int64],
    pad_base: NDArray[np.int64],
    goal: NDArray[np.int64],
    pad: NDArray[np.uint8],
    width: int,
    height: int,
    radius: int,
    out: NDArray[np.float32],
) -> None:
    """Local observations (B, obs_dim) of the environments at flat cells ``cell`` (B,):
    environment ``i`` reads the padded grid from ``pad_base[i]`` and has its destination at
    flat cell ``goal[i]``."""
    for i in range(cell.shape[0]):
        _window(cell[i], pad_base[i], goal[i], pad, width, height, radius, out, i)


@numba.njit(cache=True)
def write_local_step(
    final_cell: NDArray[np.int64],
    cell: NDArray[np.int64],
    done: NDArray[np.bool_],
    pad_base: NDArray[np.int64],
    goal: NDArray[np.int64],
    pad: NDArray[np.uint8],
    width: int,
    height: int,
    radius: int,
    final_out: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    """After one step: ``final_out[i]`` the observation at ``final_cell[i]`` (the cell reached),
    ``out[i]`` the one at ``cell[i]`` (after auto-reset): a copy of ``final_out[i]`` unless
    ``done[i]``."""
    n = final_out.shape[1]
    for i in range(cell.shape[0]):
        _window(final_cell[i], pad_base[i], goal[i], pad, width, height, radius, final_out, i)
        if done[i]:
            _window(cell[i], pad_base[i], goal[i], pad, width, height, radius, out, i)
        else:
            for k in range(n):
                out[i, k] = final_out[i, k]


# -- windows of at most 64 cells (r <= 3): one uint64 per cell ---------------------------------
def window_masks(pad: NDArray[np.uint8], radius: int) -> NDArray[np.uint64]:
    """Per cell of the map, its whole window as one ``uint64`` (bit ``k`` = window entry ``k``),
    shape (H, W), from the padded grid ``pad`` (H + 2r, W + 2r); for ``(2r+1)^2 <= 64`` (r <= 3)."""
    side = 2 * radius + 1
    if side * side > 64:
        raise ValueError(f"a window of radius {radius} has {side * side} cells, more than 64 bits")
    h, w = pad.shape[0] - 2 * radius, pad.shape[1] - 2 * radius
    masks = np.zeros((h, w), dtype=np.uint64)
    for dy in range(side):
        for dx in range(side):
            masks |= pad[dy : dy + h, dx : dx + w].astype(np.uint64) << np.uint64(dy * side + dx)
    return masks


@numba.njit(cache=True, inline="always")
def _unpack(
    cell: np.int64,
    base: np.int64,
    goal: np.int64,
    masks: NDArray[np.uint64],
    width: int,
    height: int,
    nwin: int,
    out: NDArray[np.float32],
    i: int,
) -> None:
    """:func:`_window` from the cell's bit mask (a loop the compiler vectorises)."""
    m = masks[base + cell]
    for k in range(nwin):
        out[i, k] = np.float32((m >> np.uint64(k)) & np.uint64(1))
    x = cell % width
    y = cell // width
    out[i, nwin] = np.float32((goal % width - x) / width)
    out[i, nwin + 1] = np.float32((goal // width - y) / height)


@numba.njit(cache=True)
def write_masked(
    cell: NDArray[np.int64],
    base: NDArray[np.int64],
    goal: NDArray[np.int64],
    masks: NDArray[np.uint64],
    width: int,
    height: int,
    nwin: int,
    out: NDArray[np.float32],
) -> None:
    """:func:`write_local` from the window masks (:func:`window_masks`, flattened over maps;
    environment ``i``'s map starts at ``base[i]``)."""
    for i in range(cell.shape[0]):
        _unpack(cell[i], base[i], goal[i], masks, width, height, nwin, out, i)


@numba.njit(cache=True)
def write_masked_step(
    final_cell: NDArray[np.int64],
    cell: NDArray[np.int64],
    done: NDArray[np.bool_],
    base: NDArray[np.int64],
    goal: NDArray[np.int64],
    masks: NDArray[np.uint64],
    width: int,
    height: int,
    nwin: int,
    final_out: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    """:func:`write_local_step` from the window masks."""
    n = final_out.shape[1]
    for i in range(cell.shape[0]):
        _unpack(final_cell[i], base[i], goal[i], masks, width, height, nwin, final_out, i)
        if done[i]:
            _unpack(cell[i], base[i], goal[i], masks, width, height, nwin, out, i)
        else:
            for k in range(n):
                out[i, k] = final_out[i, k]
