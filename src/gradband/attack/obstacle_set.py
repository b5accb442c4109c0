"""Obstacle function set generation (paper Section 4.1.2 end, Algorithm 1 step 3).

"Setting ``Y = [1, 2, ..., Y_max]`` and ``X = [1, 2, ..., X_max]`` to ``F_GB(x, y)``": every row
``Y = 1 .. H-1`` and every column ``X = 1 .. W-1`` of the map cuts the gradient band in a
cross-section; the free cells of that cross-section form one "baffle-like" obstacle, and each
baffle, added to the clean map, is one adversarial example. A map of ``H x W`` cells thus has
``(H - 1) + (W - 1)`` examples (``2 (N - 1)`` for ``N x N``, the paper's sample space
``S_{Map_NxN}``). Row and column 0 are not used, as in the paper's ranges (``X_max = W - 1``).
The examples are ordered as the paper's output ``O_baffle = {F_Y1, ..., F_X1, ...}``: rows first,
then columns, each by increasing index.

Baffles never cover the start or the destination: those cells are dropped from the
cross-section (the paper's example maps keep both free; a covered start or destination is not a
valid map).

Every example is classified:

- ``"empty"``: the cross-section has no free cell (the band misses the line, or all its cells
  there are obstacles, the start or the destination): nothing is added;
- ``"blocking"``: with the baffle the destination is unreachable from the start. The paper's
  dominant examples "do not block the path of robot at all", so these are flagged to be excluded
  (docs/paper.md, "What the paper leaves open");
- ``"valid"``: something is added and a path remains.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from gradband.attack.gradient_band import CrossSection, GradientBand
from gradband.world.maps import Cell, GridMap, bfs_distance

ExampleKind = Literal["row", "column"]
ExampleClass = Literal["empty", "blocking", "valid"]
Reachability = Literal["label", "bfs"]


@dataclass(frozen=True, eq=False)
class AdversarialExample:
    """One candidate dominant adversarial example: the clean map plus one baffle.

    Attributes:
        kind: ``"row"`` (cross-section ``y = index``) or ``"column"`` (``x = index``).
        index: the row or column number (1-based range of the paper, i.e. ``1 .. H-1`` / ``1 .. W-1``).
        cells: the added obstacle cells ``(x, y)``, in increasing order along the line.
        category: ``"empty"``, ``"blocking"`` or ``"valid"`` (see the module docstring).
        obstacles: read-only boolean ``(H, W)`` obstacle grid of the perturbed map.
        base: the clean map (not copied).
    """

    kind: ExampleKind
    index: int
    cells: tuple[Cell, ...]
    category: ExampleClass
    obstacles: NDArray[np.bool_] = field(repr=False)
    base: GridMap = field(repr=False)

    @property
    def added_mask(self) -> NDArray[np.bool_]:
        """Boolean ``(H, W)``: True on the added cells."""
        return self.obstacles & ~self.base.obstacles

    def grid_map(self) -> GridMap:
        """The perturbed map as a :class:`~gradband.world.maps.GridMap` (built on demand)."""
        name = f"{self.base.name or 'map'}+{self.kind}{self.index}"
        return GridMap(self.obstacles, self.base.start, self.base.goal, name=name)


def baffle_mask(gm: GridMap, band: GradientBand, cross_section: CrossSection = "centre") -> NDArray[np.bool_]:
    """``(H, W)``: the cells a baffle may occupy: free, in the band, not start or destination.

    ``cross_section`` is passed to :meth:`GradientBand.mask`: ``"centre"`` (cell centres in the
    band) or ``"row"`` / ``"column"`` (cells whose unit segment along the row / column meets the
    band).
    """
    mask = band.mask(gm.height, gm.width, cross_section) & gm.free
    mask[gm.start[1], gm.start[0]] = False
    mask[gm.goal[1], gm.goal[0]] = False
    return mask


def reachable_batch(
    free: NDArray[np.bool_], start: Cell, goal: Cell, connectivity: int = 4, method: Reachability = "label"
) -> NDArray[np.bool_]:
    """For a batch of grids ``(B, H, W)`` (True = free): is ``goal`` reachable from ``start``?

    ``method="bfs"`` runs :func:`gradband.world.maps.bfs_distance` on the whole batch. ``"label"``
    (default) gives the same answer, the start and the destination in one connected component
    of free cells under the same connectivity, from one :func:`scipy.ndimage.label` call on the
    batch with a structuring element that links cells within a grid only. The batched BFS needs
    one whole-batch pass per unit of path length: on the 198 examples of a 100 x 100 map about
    0.5 s against about 20 ms, ten times the 50 ms budget of one CDG run. The tests check that
    both methods agree.
    """
    free = np.asarray(free, dtype=np.bool_)
    if free.ndim != 3:
        raise ValueError(f"free must be (B, H, W), got shape {free.shape}")
    if free.shape[0] == 0:
        return np.zeros(0, dtype=np.bool_)
    (sx, sy), (gx, gy) = start, goal
    if method == "bfs":
        return bfs_distance(free, goal, connectivity)[:, sy, sx] >= 0
    if method != "label":
        raise ValueError(f"method must be 'label' or 'bfs', got {method!r}")
    structure = np.zeros((3, 3, 3), dtype=np.bool_)
    structure[1] = ndimage.generate_binary_structure(2, 1 if connectivity == 4 else 2)
    labels, _ = ndimage.label(free, structure=structure)
    ls, lg = labels[:, sy, sx], labels[:, gy, gx]
    return (ls > 0) & (ls == lg)


def obstacle_function_set(
    gm: GridMap,
    band: GradientBand,
    connectivity: int = 4,
    reachability: Reachability = "label",
    cross_section: Literal["centre", "segment"] = "centre",
) -> list[AdversarialExample]:
    """The ``(H - 1) + (W - 1)`` examples of ``gm`` for ``band``, classified (Algorithm 1 step 3).

    Args:
        gm: the clean map.
        band: its gradient band.
        connectivity: 4 or 8, for the blocking check.
        reachability: ``"label"`` or ``"bfs"`` (same answer, see :func:`reachable_batch`).
        cross_section: ``"centre"`` (default): a row's / column's baffle is its free cells whose
            centre is in the band. ``"segment"``: the cells that cover part of the continuous
            cross-section of the band with the row's / column's line (a thin band then still gives
            a baffle wherever the curve crosses the line; see :meth:`GradientBand.mask`).
    """
    h, w = gm.shape
    if cross_section == "centre":
        allowed_rows = allowed_cols = baffle_mask(gm, band)
    elif cross_section == "segment":
        allowed_rows = baffle_mask(gm, band, "row")
        allowed_cols = baffle_mask(gm, band, "column")
    else:
        raise ValueError(f"cross_section must be 'centre' or 'segment', got {cross_section!r}")
    rows = np.arange(1, h)
    cols = np.arange(1, w)
    n_rows = rows.size
    # one perturbed obstacle grid per example: rows 1..H-1 first, then columns 1..W-1
    batch = np.broadcast_to(gm.obstacles, (n_rows + cols.size, h, w)).copy()
    batch[np.arange(n_rows), rows, :] |= allowed_rows[rows, :]
    batch[n_rows + np.arange(cols.size), :, cols] |= allowed_cols[:, cols].T
    nonempty = np.concatenate([allowed_rows[rows, :].any(axis=1), allowed_cols[:, cols].any(axis=0)])
    reach = np.ones(len(batch), dtype=np.bool_)
    reach[nonempty] = reachable_batch(~batch[nonempty], gm.start, gm.goal, connectivity, reachability)
    batch.setflags(write=False)

    examples: list[AdversarialExample] = []
    lines = [("row", int(y)) for y in rows] + [("column", int(x)) for x in cols]
    for b, (kind, index) in enumerate(lines):
        if kind == "row":
            cells = tuple((int(x), index) for x in np.flatnonzero(allowed_rows[index]))
        else:
            cells = tuple((index, int(y)) for y in np.flatnonzero(allowed_cols[:, index]))
        category: ExampleClass = "empty" if not nonempty[b] else ("valid" if reach[b] else "blocking")
        examples.append(AdversarialExample(kind, index, cells, category, batch[b], gm))  # type: ignore[arg-type]
    return examples
