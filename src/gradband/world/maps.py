"""Grid maps: obstacles, start and destination; random generation, file formats, BFS distances.

Coordinates
-----------
A cell is ``(x, y)``: ``x`` is the column (0 at the left, growing to the right) and ``y`` the row
(0 at the top, growing downwards, i.e. the line number in a text map). Arrays are indexed
``[y, x]`` (NumPy image order), so ``obstacles.shape == (height, width)``. The paper's tables put
the start near (0, 0) and the destination at (N-1, N-1); those are the defaults here, i.e. the
top-left and bottom-right corners.

File formats (chosen by suffix in :func:`load_map` / :func:`save_map`)
----------------------------------------------------------------------
- ``.txt``: one row per line, ``.`` free, ``#`` obstacle, ``S`` start, ``G`` destination.
- ``.json``: ``{"format": "gradband-map", "version": 1, "rows": [...], ...}`` with the same rows.
- ``.npz``: arrays ``obstacles`` (bool, H x W), ``start`` and ``goal`` (int, length 2, ``(x, y)``).
  Loaded with ``allow_pickle=False``.
- ``.map``: the MovingAI benchmark format (see :mod:`gradband.world.movingai`).

Every malformed input raises :class:`~gradband.errors.MapError` naming the file (and the line, for
text) and the problem. Writes are atomic (temporary file, then rename): nothing half-written.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from gradband.errors import MapError

#: Largest accepted height or width. Above it a map is refused (memory and training time grow as
#: the square of the side; the paper's largest maps are 100 x 100).
MAX_SIZE = 1024

#: Number of fresh draws :func:`generate_random_map` makes before it gives up.
MAX_GENERATION_TRIES = 100

FREE, OBSTACLE, START, GOAL = ".", "#", "S", "G"

Cell = tuple[int, int]

#: Move offsets ``(dx, dy)``: the 4-neighbourhood first (up, right, down, left), then diagonals.
MOVES_4: tuple[Cell, ...] = ((0, -1), (1, 0), (0, 1), (-1, 0))
MOVES_8: tuple[Cell, ...] = MOVES_4 + ((1, -1), (1, 1), (-1, 1), (-1, -1))


def moves_for(connectivity: int) -> tuple[Cell, ...]:
    """Move offsets for 4- or 8-connectivity."""
    if connectivity == 4:
        return MOVES_4
    if connectivity == 8:
        return MOVES_8
    raise ValueError(f"connectivity must be 4 or 8, got {connectivity!r}")


@dataclass(frozen=True, eq=False)
class GridMap:
    """An obstacle grid with a start and a destination (the paper's ``Map_{N x N}``).

    Attributes:
        obstacles: boolean array of shape ``(height, width)``, True where a cell is blocked.
            Stored read-only; use :meth:`with_obstacles` to derive a perturbed map.
        start: start cell ``(x, y)``.
        goal: destination cell ``(x, y)`` (the paper's ``D_destination``).
        name: free-form label (file stem, generator seed, ...); not part of equality or hash.
    """

    obstacles: NDArray[np.bool_]
    start: Cell
    goal: Cell
    name: str = field(default="")

    def __post_init__(self) -> None:
        obs = np.asarray(self.obstacles)
        if obs.ndim != 2:
            raise MapError(f"obstacle grid must be 2-D, got shape {obs.shape}")
        h, w = obs.shape
        if not (1 <= h <= MAX_SIZE and 1 <= w <= MAX_SIZE):
            raise MapError(f"map size {w} x {h} outside 1..{MAX_SIZE}")
        if obs.dtype != np.bool_:
            raise MapError(f"obstacle grid must be boolean, got dtype {obs.dtype}")
        obs = np.array(obs, dtype=np.bool_, copy=True)
        obs.setflags(write=False)
        object.__setattr__(self, "obstacles", obs)
        for label in ("start", "goal"):
            cell = getattr(self, label)
            try:
                x, y = (int(c) for c in cell)
            except (TypeError, ValueError):
                raise MapError(f"{label} must be a pair (x, y), got {cell!r}") from None
            if not (0 <= x < w and 0 <= y < h):
                raise MapError(f"{label} {(x, y)} outside the {w} x {h} map")
            if obs[y, x]:
                raise MapError(f"{label} {(x, y)} is on an obstacle")
            object.__setattr__(self, label, (x, y))
        if self.start == self.goal:
            raise MapError(f"start and destination are the same cell {self.start}")

    # -- shape -------------------------------------------------------------------------------
    @property
    def height(self) -> int:
        return int(self.obstacles.shape[0])

    @property
    def width(self) -> int:
        return int(self.obstacles.shape[1])

    @property
    def shape(self) -> tuple[int, int]:
        """``(height, width)``, the shape of every per-cell array of this map."""
        return (self.height, self.width)

    @property
    def free(self) -> NDArray[np.bool_]:
        """Boolean ``(height, width)`` array, True on free cells."""
        return ~self.obstacles

    @property
    def density(self) -> float:
        """Share of blocked cells."""
        return float(self.obstacles.mean())

    # -- equality and identity ---------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GridMap):
            return NotImplemented
        return (
            self.start == other.start
            and self.goal == other.goal
            and self.shape == other.shape
            and bool(np.array_equal(self.obstacles, other.obstacles))
        )

    def __hash__(self) -> int:
        return hash(self.digest())

    def digest(self) -> str:
        """SHA-256 of the grid, start and destination (hex); identifies a map in checkpoints."""
        h = hashlib.sha256()
        h.update(f"{self.width}x{self.height};{self.start};{self.goal};".encode())
        h.update(np.packbits(self.obstacles, axis=None).tobytes())
        return h.hexdigest()

    # -- derived maps and fields -------------------------------------------------------------
    def with_obstacles(self, cells: Iterable[Cell] | NDArray[np.bool_], name: str = "") -> GridMap:
        """A copy with extra obstacles (a list of ``(x, y)`` cells or a boolean mask).

        Raises MapError if a new obstacle covers the start or the destination.
        """
        obs = np.array(self.obstacles, copy=True)
        if isinstance(cells, np.ndarray) and cells.dtype == np.bool_:
            if cells.shape != obs.shape:
                raise MapError(f"obstacle mask has shape {cells.shape}, the map {obs.shape}")
            obs |= cells
        else:
            for x, y in cells:
                if not (0 <= int(x) < self.width and 0 <= int(y) < self.height):
                    raise MapError(f"added obstacle {(int(x), int(y))} outside the {self.width} x {self.height} map")
                obs[int(y), int(x)] = True
        return GridMap(obs, self.start, self.goal, name=name or self.name)

    def distance_field(self, connectivity: int = 4) -> NDArray[np.int32]:
        """BFS shortest-path length from every cell to the destination; -1 where unreachable."""
        return bfs_distance(self.free, self.goal, connectivity)

    def shortest_path_length(self, connectivity: int = 4) -> int:
        """BFS distance from start to destination (-1 if unreachable)."""
        return int(self.distance_field(connectivity)[self.start[1], self.start[0]])

    def is_solvable(self, connectivity: int = 4) -> bool:
        return self.shortest_path_length(connectivity) >= 0

    # -- text --------------------------------------------------------------------------------
    def to_rows(self) -> list[str]:
        """The map as text rows (``.``, ``#``, ``S``, ``G``)."""
        chars = np.where(self.obstacles, OBSTACLE, FREE).astype("<U1")
        chars[self.start[1], self.start[0]] = START
        chars[self.goal[1], self.goal[0]] = GOAL
        return ["".join(r) for r in chars]

    def to_text(self) -> str:
        return "\n".join(self.to_rows()) + "\n"

    def __repr__(self) -> str:
        label = f" {self.name!r}" if self.name else ""
        return (
            f"GridMap{label}({self.width}x{self.height}, start={self.start}, goal={self.goal}, "
            f"density={self.density:.3f})"
        )


# ---------------------------------------------------------------------------------------------
# Shortest paths
# ---------------------------------------------------------------------------------------------
def bfs_distance(
    free: NDArray[np.bool_], source: Cell | NDArray[np.integer], connectivity: int = 4
) -> NDArray[np.int32]:
    """Breadth-first distance from ``source`` over free cells; -1 where unreachable.

    Args:
        free: boolean array ``(..., H, W)``: one or a batch of grids, True on free cells.
        source: ``(x, y)`` for all grids, or an int array ``(..., 2)`` with one source per grid.
        connectivity: 4 or 8 (diagonal moves cost 1, like the environment's 8-move option).

    Returns:
        int32 array of the same shape as ``free``.

    The frontier is expanded with whole-array shifts, so a batch of grids costs one pass of
    ``max distance`` iterations.
    """
    free = np.asarray(free, dtype=np.bool_)
    if free.ndim < 2:
        raise ValueError("free must have at least 2 dimensions (H, W)")
    batch = free.shape[:-2]
    h, w = free.shape[-2:]
    flat = free.reshape((-1, h, w))
    src = np.broadcast_to(np.asarray(source, dtype=np.int64), batch + (2,)).reshape(-1, 2)
    dist = np.full(flat.shape, -1, dtype=np.int32)
    idx = np.arange(flat.shape[0])
    ok = flat[idx, src[:, 1], src[:, 0]]
    frontier = np.zeros(flat.shape, dtype=np.bool_)
    frontier[idx[ok], src[ok, 1], src[ok, 0]] = True
    dist[frontier] = 0
    unvisited = flat & ~frontier
    offsets = moves_for(connectivity)
    d = 0
    while frontier.any():
        d += 1
        grown = np.zeros_like(frontier)
        for dx, dy in offsets:
            # grown[y, x] |= frontier[y - dy, x - dx]
            ys = slice(max(dy, 0), h + min(dy, 0))
            xs = slice(max(dx, 0), w + min(dx, 0))
            ys_src = slice(max(-dy, 0), h + min(-dy, 0))
            xs_src = slice(max(-dx, 0), w + min(-dx, 0))
            grown[:, ys, xs] |= frontier[:, ys_src, xs_src]
        frontier = grown & unvisited
        dist[frontier] = d
        unvisited &= ~frontier
    return dist.reshape(batch + (h, w))


# ---------------------------------------------------------------------------------------------
# Random generation
# ---------------------------------------------------------------------------------------------
def generate_random_map(
    size: int | tuple[int, int],
    density: float = 0.1,
    seed: int = 0,
    start: Cell | None = None,
    goal: Cell | None = None,
    connectivity: int = 4,
    max_tries: int = MAX_GENERATION_TRIES,
) -> GridMap:
    """A random map whose destination is reachable from the start.

    Every cell other than start and destination is an obstacle independently with probability
    ``density`` (the paper: "random obstacles"; its density is not given, 0.1 is our default).
    Draws repeat, from the same seeded stream, until BFS finds a path, at most ``max_tries``
    times. NumPy's PCG64 generator makes the same seed give the same map on every machine.

    Args:
        size: ``N`` for an N x N map, or ``(height, width)``.
        density: obstacle probability in [0, 1).
        seed: generator seed.
        start, goal: ``(x, y)``; default (0, 0) and (W-1, H-1).
        connectivity: 4 or 8, for the reachability check.
        max_tries: draws before giving up with a MapError.
    """
    h, w = (size, size) if isinstance(size, (int, np.integer)) else (int(size[0]), int(size[1]))
    if not (1 <= h <= MAX_SIZE and 1 <= w <= MAX_SIZE) or h * w < 2:
        raise MapError(f"map size {w} x {h}: each side must be in 1..{MAX_SIZE}, two cells at least")
    if not (0.0 <= density < 1.0):
        raise MapError(f"obstacle density {density} outside [0, 1)")
    if max_tries < 1:
        raise MapError(f"max_tries must be at least 1, got {max_tries}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MapError(f"map seed must be a non-negative integer, got {seed!r}")
    start = (0, 0) if start is None else (int(start[0]), int(start[1]))
    goal = (w - 1, h - 1) if goal is None else (int(goal[0]), int(goal[1]))
    for label, (x, y) in (("start", start), ("goal", goal)):
        if not (0 <= x < w and 0 <= y < h):
            raise MapError(f"{label} {(x, y)} outside the {w} x {h} map")
    if start == goal:
        raise MapError(f"start and destination are the same cell {start}")
    rng = np.random.default_rng(seed)
    for _ in range(max_tries):
        obs = rng.random((h, w)) < density
        obs[start[1], start[0]] = False
        obs[goal[1], goal[0]] = False
        if bfs_distance(~obs, goal, connectivity)[start[1], start[0]] >= 0:
            return GridMap(obs, start, goal, name=f"random-{w}x{h}-d{density:g}-s{seed}")
    raise MapError(
        f"no solvable {w} x {h} map at density {density} in {max_tries} tries (seed {seed}); lower the density"
    )


def stream_map(
    size: int | tuple[int, int], index: int, density: float = 0.1, seed: int = 0, **kwargs: object
) -> GridMap:
    """Map ``index`` of the random stream ``(size, density, seed)``: generated from the seed
    sequence spawned as child ``index`` of ``SeedSequence(seed)``, without the maps before it."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise MapError(f"map seed must be a non-negative integer, got {seed!r}")
    child = np.random.SeedSequence(seed, spawn_key=(int(index),))
    return generate_random_map(size, density, int(child.generate_state(1)[0]), **kwargs)  # type: ignore[arg-type]


def generate_maps(
    size: int | tuple[int, int], count: int, density: float = 0.1, seed: int = 0, **kwargs: object
) -> list[GridMap]:
    """``count`` random maps: maps ``0 .. count-1`` of the stream (:func:`stream_map`)."""
    return [stream_map(size, i, density, seed, **kwargs) for i in range(count)]


# ---------------------------------------------------------------------------------------------
# Parsing and file formats
# ---------------------------------------------------------------------------------------------
def parse_rows(rows: Sequence[str], source: str = "<string>", first_line: int = 1) -> GridMap:
    """Build a map from text rows; errors name ``source`` and the line number."""
    rows = [r.rstrip("\r\n") for r in rows]
    while rows and not rows[-1].strip():
        rows.pop()
    if not rows:
        raise MapError(f"{source}: empty map")
    if len(rows) > MAX_SIZE:
        raise MapError(f"{source}: {len(rows)} rows, more than the limit {MAX_SIZE}")
    width = len(rows[0])
    if width == 0:
        raise MapError(f"{source}:{first_line}: empty row")
    if width > MAX_SIZE:
        raise MapError(f"{source}:{first_line}: {width} columns, more than the limit {MAX_SIZE}")
    obs = np.zeros((len(rows), width), dtype=np.bool_)
    starts: list[tuple[int, Cell]] = []
    goals: list[tuple[int, Cell]] = []
    for y, row in enumerate(rows):
        line = first_line + y
        if len(row) != width:
            raise MapError(f"{source}:{line}: ragged row: {len(row)} characters, expected {width}")
        for x, ch in enumerate(row):
            if ch == OBSTACLE:
                obs[y, x] = True
            elif ch == START:
                starts.append((line, (x, y)))
            elif ch == GOAL:
                goals.append((line, (x, y)))
            elif ch != FREE:
                raise MapError(
                    f"{source}:{line}: unknown symbol {ch!r} at column {x + 1} (expected '.', '#', 'S' or 'G')"
                )
    for label, sym, found in (("start", START, starts), ("destination", GOAL, goals)):
        if not found:
            raise MapError(f"{source}: no {label} ({sym!r}) in the map")
        if len(found) > 1:
            lines = ", ".join(str(ln) for ln, _ in found)
            raise MapError(f"{source}: {len(found)} {label} symbols {sym!r} (lines {lines}); expected one")
    gm = GridMap(obs, starts[0][1], goals[0][1], name=Path(source).stem)
    require_solvable(gm, source)
    return gm


def require_solvable(gm: GridMap, source: str) -> None:
    """Raise MapError naming ``source`` when the destination is unreachable from the start."""
    if not gm.is_solvable():
        raise MapError(f"{source}: destination {gm.goal} is unreachable from start {gm.start}")
