"""MovingAI benchmark maps (``.map``) and scenarios (``.scen``).

The grid-pathfinding benchmarks of the Moving AI Lab (Sturtevant 2012, "Benchmarks for
grid-based pathfinding", IEEE TCIAIG 4(2)) store a map as::

    type octile
    height H
    width W
    map
    <H rows of W characters>

``.`` and ``G`` are passable terrain, ``S`` is swamp (passable); ``@`` and ``O`` are out of
bounds, ``T`` trees and ``W`` water, all impassable here (water is passable only for
non-ground units in the benchmark games). (0, 0) is the top-left corner, ``x`` the column and
``y`` the row, as in :mod:`gradband.world.maps`. Note that the header gives the *height* first: the
Dragon Age level ``den312d`` is ``height 81``, ``width 65``, i.e. 65 columns x 81 rows (a
:class:`~gradband.world.maps.GridMap` of ``shape == (81, 65)``). Rectangular maps are supported; each
side is limited to :data:`gradband.world.maps.MAX_SIZE` cells.

Start and destination are not part of the format. :func:`load_movingai` takes them

1. from the ``start`` / ``goal`` arguments (``(x, y)``; if only one is given, the other is the
   farthest cell from it by BFS, lowest ``(y, x)`` on ties);
2. else from row ``scen_row`` (0-based, after the ``version`` line) of a MovingAI ``.scen``
   file (``bucket map width height start_x start_y goal_x goal_y optimal_length``);
3. else by a documented rule (:func:`choose_endpoints`):

   - ``"farthest"`` (default): two free cells far apart inside the largest 4-connected
     component of free cells, by double-sweep BFS: from the component's first cell (lowest
     ``(y, x)``), the farthest cell ``a``; from ``a``, the farthest cell ``b``; start ``a``,
     destination ``b``. Ties go to the lowest ``(y, x)``. (Exact diameter on trees, a lower
     bound in general; deterministic either way.)
   - ``"corners"``: the paper's convention of a start near (0, 0) and a destination near
     (W-1, H-1): the cells of the largest component closest (Manhattan distance) to the
     top-left and to the bottom-right corner.

The choice is recorded in :attr:`GridMap.name`: ``"<stem>:farthest"``, ``"<stem>:corners"``,
``"<stem>:scen<row>"`` or ``"<stem>:given"``.

Several start / destination pairs per map (:func:`endpoint_pairs`, :func:`map_pair`; a sweep's
``pairs_per_map``): pair 0 is the map's own (the file's start and destination; for a ``.map``
the rule above); pair ``k >= 1`` is drawn, in order ``k = 1, 2, ...``, from one random stream
seeded by the obstacle grid alone (:func:`grid_seed`: SHA-256 of ``"<W>x<H>;"`` and the packed
grid), so it is the same in every sweep, seed and preset:

1. ``D`` = the double-sweep distance of the largest 4- (or 8-) connected component of free
   cells (the ``"farthest"`` rule's pair; the diameter on trees, a lower bound in general);
2. the start is a uniform cell of that component; the destination a uniform cell of the
   component whose BFS distance from the start is at least ``ceil(D / 2)`` (there always is
   one: ``D <= d(a, s) + d(s, b)``);
3. a pair equal to an earlier one (pair 0 included) is drawn again; after 1,000 draws in a row
   without a new pair, :class:`~gradband.errors.MapError` (the component is too small).

The map is named ``"<stem>:pair<k>"``.

Map kinds (:func:`map_kind`, the report's "per map kind"): the file name's stem up to its first
``-``, lower-cased -- the MovingAI naming ``random-32-32-10``, ``maze-32-32-2``,
``room-32-32-4``, ``empty-32-32`` -- if it is one of :data:`MAP_KINDS` (``random``, ``maze``,
``room``, ``empty``), else ``"other"`` (``den312d``, a game level, is ``other``).

:func:`to_movingai_text` writes a map back (``.`` free, ``@`` blocked); the passable / blocked
grid round-trips exactly, start and destination are lost (the format has no place for them).

Nine benchmark maps ship with the toolkit (:data:`BENCHMARK_DIR`, its ``README.md`` gives their
source and citation): ``random-32-32-10/20``, ``random-64-64-10/20``, ``maze-32-32-2/4``,
``room-32-32-4``, ``empty-32-32`` and ``den312d``; :func:`benchmark_map` loads one by its stem,
and a sweep takes the folder as ``map_files`` (``gradband sweep --maps`` with
``python -c "import gradband.world.movingai as m; print(m.BENCHMARK_DIR)"``).

Every problem raises :class:`~gradband.errors.MapError` with a one-line message naming the file
and, where it applies, the line.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from gradband.errors import MapError
from gradband.files import MiB, decimal_float, decimal_int, read_map_text
from gradband.world.maps import MAX_SIZE, Cell, GridMap, bfs_distance

#: Cap on a ``.scen`` file: a MovingAI scenario row is about 60 bytes, so this holds some
#: 250,000 problems (the benchmark's largest files hold a few thousand). ``.map`` files are
#: capped by :data:`gradband.files.MAP_TEXT_LIMIT` (a 1024 x 1024 map is about 1 MiB).
SCEN_LIMIT = 16 * MiB
#: The folder of the nine MovingAI benchmark maps shipped inside the package (package data).
BENCHMARK_DIR = Path(__file__).resolve().parents[1] / "data" / "movingai"

#: Characters of passable terrain.
PASSABLE = frozenset(".GS")
#: Characters of impassable terrain.
BLOCKED = frozenset("@OTW")
#: Start / destination rules of :func:`choose_endpoints`.
RULES = ("farthest", "corners")

_CONNECTIVITY_STRUCTURE = {
    4: np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], dtype=bool),
    8: np.ones((3, 3), dtype=bool),
}


# ---------------------------------------------------------------------------------------------
# Parsing the grid
# ---------------------------------------------------------------------------------------------
def _header_value(line: str, key: str, source: str, lineno: int) -> str:
    parts = line.split()
    if len(parts) != 2 or parts[0].lower() != key:
        shown = line.strip()[:40]
        raise MapError(f"{source}:{lineno}: expected '{key} <value>' in the MovingAI header, got {shown!r}")
    return parts[1]


def _positive_int(value: str, key: str, source: str, lineno: int) -> int:
    try:
        n = decimal_int(value)
    except ValueError:
        raise MapError(f"{source}:{lineno}: {key} must be an integer, got {value[:40]!r}") from None
    if n < 1:
        raise MapError(f"{source}:{lineno}: {key} must be positive, got {n}")
    if n > MAX_SIZE:
        raise MapError(f"{source}:{lineno}: {key} {n} is above the limit {MAX_SIZE}")
    return n


def parse_movingai(text: str, source: str = "<string>") -> NDArray[np.bool_]:
    """The obstacle grid (H, W), True where blocked, of a MovingAI map's text.

    Raises MapError naming ``source`` and the line for a wrong or missing header, a height or
    width that does not match the rows, an unknown character, or a side above ``MAX_SIZE``.
    """
    lines = text.splitlines()
    if not lines or not any(ln.strip() for ln in lines):
        raise MapError(f"{source}: empty file, expected a MovingAI header 'type octile'")
    # Line 1: type.
    kind = _header_value(lines[0], "type", source, 1)
    if kind.lower() != "octile":
        raise MapError(f"{source}:1: map type {kind!r} is not supported (expected 'type octile')")
    # Lines 2-3: height and width (either order), then 'map'.
    dims: dict[str, int] = {}
    for lineno in (2, 3):
        if lineno > len(lines):
            raise MapError(f"{source}: header ends at line {len(lines)}; expected 'height', 'width' and 'map'")
        line = lines[lineno - 1]
        key = line.split()[0].lower() if line.split() else ""
        if key not in ("height", "width") or key in dims:
            missing = " or ".join(repr(k) for k in ("height", "width") if k not in dims)
            raise MapError(f"{source}:{lineno}: expected {missing} in the MovingAI header, got {line.strip()[:40]!r}")
        dims[key] = _positive_int(_header_value(line, key, source, lineno), key, source, lineno)
    if len(lines) < 4 or lines[3].strip().lower() != "map":
        got = repr(lines[3].strip()[:40]) if len(lines) >= 4 else "the end of the file"
        raise MapError(f"{source}:4: expected 'map' after the MovingAI header, got {got}")
    h, w = dims["height"], dims["width"]
    rows = [ln.rstrip("\r\n") for ln in lines[4:]]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != h:
        raise MapError(f"{source}: header says height {h} but {len(rows)} map row(s) follow line 4")
    obs = np.zeros((h, w), dtype=np.bool_)
    for y, row in enumerate(rows):
        lineno = 5 + y
        if len(row) != w:
            raise MapError(f"{source}:{lineno}: row has {len(row)} characters, header says width {w}")
        for x, ch in enumerate(row):
            if ch in BLOCKED:
                obs[y, x] = True
            elif ch not in PASSABLE:
                raise MapError(
                    f"{source}:{lineno}: unknown character {ch!r} at column {x + 1} (expected one of . G S @ O T W)"
                )
    return obs


# ---------------------------------------------------------------------------------------------
# Scenarios
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ScenEntry:
    """One problem of a MovingAI ``.scen`` file."""

    bucket: int
    map: str
    width: int
    height: int
    start: Cell
    goal: Cell
    optimal: float
    """Optimal octile path length (diagonal moves cost sqrt 2); not our 4-move BFS length."""


def load_scen(path: str | os.PathLike[str]) -> list[ScenEntry]:
    """Parse a MovingAI ``.scen`` file: ``version 1`` then rows ``bucket map width height sx sy
    gx gy optimal`` (tab-separated; whitespace-separated is accepted too)."""
    path = Path(path)
    lines = read_map_text(path, limit=SCEN_LIMIT).splitlines()
    source = str(path)
    if not lines or not lines[0].split() or lines[0].split()[0].lower() != "version":
        first = repr(lines[0].strip()[:40]) if lines else "an empty file"
        raise MapError(f"{source}:1: expected 'version 1' at the start of a MovingAI .scen file, got {first}")
    parts = lines[0].split()
    if len(parts) != 2:
        raise MapError(f"{source}:1: expected 'version <number>', got {lines[0].strip()[:40]!r}")
    try:
        decimal_float(parts[1])
    except ValueError:
        raise MapError(f"{source}:1: version must be a number, got {parts[1]!r}") from None
    entries: list[ScenEntry] = []
    for lineno, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        fields = [f.strip() for f in line.strip().split("\t")] if "\t" in line else line.split()
        if len(fields) != 9:
            raise MapError(
                f"{source}:{lineno}: expected 9 fields (bucket map width height start_x start_y "
                f"goal_x goal_y optimal), got {len(fields)}"
            )
        try:
            bucket, width, height, sx, sy, gx, gy = (decimal_int(fields[i]) for i in (0, 2, 3, 4, 5, 6, 7))
            optimal = decimal_float(fields[8])
        except ValueError:
            raise MapError(
                f"{source}:{lineno}: bucket, sizes and coordinates must be integers, optimal a number"
            ) from None
        if not np.isfinite(optimal):
            raise MapError(f"{source}:{lineno}: optimal must be a finite number, got {fields[8][:40]!r}")
        entries.append(ScenEntry(bucket, fields[1], width, height, (sx, sy), (gx, gy), optimal))
    return entries


# ---------------------------------------------------------------------------------------------
# Start and destination
# ---------------------------------------------------------------------------------------------
def _first_max(values: NDArray[np.integer]) -> tuple[int, int]:
    """(x, y) of the maximum of a (H, W) array; ties go to the lowest (y, x) (row-major)."""
    y, x = np.unravel_index(int(np.argmax(values)), values.shape)
    return (int(x), int(y))


def largest_component(obstacles: NDArray[np.bool_], connectivity: int = 4) -> NDArray[np.bool_]:
    """Mask of the largest connected component of free cells (ties: the component holding the
    lowest (y, x) cell). All False when there is no free cell."""
    free = ~np.asarray(obstacles, dtype=np.bool_)
    if connectivity not in _CONNECTIVITY_STRUCTURE:
        raise MapError(f"connectivity must be 4 or 8, got {connectivity!r}")
    labels, n = ndimage.label(free, structure=_CONNECTIVITY_STRUCTURE[connectivity])
    if n == 0:
        return np.zeros(free.shape, dtype=np.bool_)
    # Labels are assigned in raster order, so argmax's first maximum is the component that
    # comes first in (y, x) order among the largest.
    sizes = np.bincount(labels.ravel())[1:]
    return labels == int(np.argmax(sizes)) + 1


def farthest_cell(obstacles: NDArray[np.bool_], source: Cell, connectivity: int = 4) -> Cell:
    """The free cell farthest from ``source`` by BFS (ties: lowest (y, x))."""
    dist = bfs_distance(~np.asarray(obstacles, dtype=np.bool_), source, connectivity)
    return _first_max(dist)


def choose_endpoints(obstacles: NDArray[np.bool_], rule: str = "farthest", connectivity: int = 4) -> tuple[Cell, Cell]:
    """Start and destination ``((x, y), (x, y))`` for an obstacle grid, by ``rule``
    (``"farthest"`` or ``"corners"``, module docstring). Raises MapError if the largest
    component of free cells has fewer than two cells, or for an unknown rule."""
    if rule not in RULES:
        raise MapError(f"unknown start/destination rule {rule!r} (use {' or '.join(map(repr, RULES))})")
    obstacles = np.asarray(obstacles, dtype=np.bool_)
    comp = largest_component(obstacles, connectivity)
    if comp.sum() < 2:
        raise MapError("no two connected free cells to place a start and a destination")
    if rule == "farthest":
        seed = _first_max(comp.astype(np.int8))  # first cell of the component
        a = farthest_cell(obstacles, seed, connectivity)
        b = farthest_cell(obstacles, a, connectivity)
        return a, b
    h, w = obstacles.shape
    ys, xs = np.mgrid[0:h, 0:w]
    big = np.iinfo(np.int64).max
    to_start = np.where(comp, xs + ys, big)
    to_goal = np.where(comp, (w - 1 - xs) + (h - 1 - ys), big)
    return _first_max(-to_start), _first_max(-to_goal)


# ---------------------------------------------------------------------------------------------
# Loading and writing
# ---------------------------------------------------------------------------------------------
def _cell(value: object, label: str, source: str) -> Cell:
    try:
        x, y = (int(c) for c in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise MapError(f"{source}: {label} must be a pair (x, y), got {value!r}") from None
    return (x, y)


def load_movingai(
    path: str | os.PathLike[str],
    *,
    start: Cell | None = None,
    goal: Cell | None = None,
    scen: str | os.PathLike[str] | None = None,
    scen_row: int = 0,
    rule: str = "farthest",
    connectivity: int = 4,
) -> GridMap:
    """Load a MovingAI ``.map`` file as a :class:`GridMap` (start / destination: module doc).

    Args:
        path: the ``.map`` file.
        start, goal: explicit cells ``(x, y)``; win over ``scen`` and ``rule``.
        scen: a MovingAI ``.scen`` file; its row ``scen_row`` (0-based) gives both cells.
        scen_row: which problem of ``scen``.
        rule: ``"farthest"`` (default) or ``"corners"``, when neither cells nor scen are given.
        connectivity: 4 or 8, for the components and BFS of the rule and the solvability check.

    Raises MapError (one line, naming the file) for a malformed file, a start or destination
    outside the map, on an obstacle or equal to each other, a destination unreachable from
    the start, or a scenario row that does not exist or is for a map of another size.
    """
    path = Path(path)
    source = str(path)
    obs = parse_movingai(read_map_text(path), source)
    h, w = obs.shape
    if rule not in RULES:
        raise MapError(f"{source}: unknown start/destination rule {rule!r} (use {' or '.join(map(repr, RULES))})")
    if start is not None or goal is not None:
        label = "given"
        s = _cell(start, "start", source) if start is not None else None
        g = _cell(goal, "goal", source) if goal is not None else None
        for what, cell in (("start", s), ("goal", g)):
            if cell is not None and not (0 <= cell[0] < w and 0 <= cell[1] < h):
                raise MapError(f"{source}: {what} {cell} outside the {w} x {h} map")
            if cell is not None and obs[cell[1], cell[0]]:
                raise MapError(f"{source}: {what} {cell} is on an obstacle")
        if s is None:
            assert g is not None
            s = farthest_cell(obs, g, connectivity)
        if g is None:
            g = farthest_cell(obs, s, connectivity)
    elif scen is not None:
        entries = load_scen(scen)
        if not 0 <= scen_row < len(entries):
            raise MapError(f"{scen}: no scenario row {scen_row} (the file has {len(entries)}, counted from 0)")
        entry = entries[scen_row]
        if (entry.width, entry.height) != (w, h):
            raise MapError(
                f"{scen}: scenario row {scen_row} is for a {entry.width} x {entry.height} map, {path.name} is {w} x {h}"
            )
        label = f"scen{scen_row}"
        s, g = entry.start, entry.goal
    else:
        label = rule
        try:
            s, g = choose_endpoints(obs, rule, connectivity)
        except MapError as exc:
            raise MapError(f"{source}: {exc}") from None
    try:
        gm = GridMap(obs, s, g, name=f"{path.stem}:{label}")
    except MapError as exc:
        raise MapError(f"{source}: {exc}") from None
    if gm.shortest_path_length(connectivity) < 0:
        raise MapError(f"{source}: destination {gm.goal} is unreachable from start {gm.start}")
    return gm


# ---------------------------------------------------------------------------------------------
# Map kinds and several start / destination pairs per map
# ---------------------------------------------------------------------------------------------
#: Kinds :func:`map_kind` recognises; anything else is ``"other"``.
MAP_KINDS = ("random", "maze", "room", "empty")
#: Kinds the report calls structured (corridors and walls rather than scattered obstacles).
STRUCTURED_KINDS = ("maze", "room")
#: Consecutive draws without a new pair before :func:`endpoint_pairs` gives up.
MAX_PAIR_DRAWS = 1000


def map_kind(path: str | os.PathLike[str]) -> str:
    """The kind of a map file, from its name (module docstring): ``random``, ``maze``, ``room``,
    ``empty`` or ``other``."""
    prefix = Path(path).stem.split("-", 1)[0].strip().lower()
    return prefix if prefix in MAP_KINDS else "other"


def grid_seed(obstacles: NDArray[np.bool_]) -> int:
    """Seed of the random pairs of a grid: the first 8 bytes of SHA-256 of ``"<W>x<H>;"`` and the
    packed grid (so the pairs depend on the obstacles only)."""
    import hashlib

    obs = np.asarray(obstacles, dtype=np.bool_)
    h, w = obs.shape
    digest = hashlib.sha256(f"{w}x{h};".encode() + np.packbits(obs, axis=None).tobytes()).digest()
    return int.from_bytes(digest[:8], "little")


def endpoint_pairs(
    obstacles: NDArray[np.bool_],
    n: int,
    first: tuple[Cell, Cell] | None = None,
    connectivity: int = 4,
) -> list[tuple[Cell, Cell]]:
    """``n`` distinct (start, destination) pairs ``((x, y), (x, y))`` of a grid (module
    docstring): pair 0 is ``first`` (default: the ``"farthest"`` rule), pairs 1.. are drawn.

    Raises MapError if the largest component has fewer than two cells or holds fewer than ``n``
    distinct pairs that are far enough apart.
    """
    if n < 1:
        raise MapError(f"need at least one start/destination pair, got {n}")
    obs = np.asarray(obstacles, dtype=np.bool_)
    comp = largest_component(obs, connectivity)
    if comp.sum() < 2:
        raise MapError("no two connected free cells to place a start and a destination")
    a, b = choose_endpoints(obs, "farthest", connectivity)
    free = ~obs
    diameter = int(bfs_distance(free, a, connectivity)[b[1], b[0]])
    need = (diameter + 1) // 2  # ceil(D / 2)
    pairs: list[tuple[Cell, Cell]] = [first if first is not None else (a, b)]
    seen = set(pairs)
    cells = np.flatnonzero(comp.ravel())
    w = obs.shape[1]
    rng = np.random.default_rng(grid_seed(obs))
    while len(pairs) < n:
        for _ in range(MAX_PAIR_DRAWS):
            si = int(cells[rng.integers(cells.size)])
            s = (si % w, si // w)
            dist = bfs_distance(free, s, connectivity)
            far = np.flatnonzero((comp & (dist >= need)).ravel())
            gi = int(far[rng.integers(far.size)])
            pair = (s, (gi % w, gi // w))
            if pair not in seen:
                break
        else:
            raise MapError(
                f"cannot find {n} distinct start/destination pairs at least {need} steps apart "
                f"(found {len(pairs)}; the largest component has {cells.size} cells)"
            )
        pairs.append(pair)
        seen.add(pair)
    return pairs


def map_pair(gm: GridMap, k: int, connectivity: int = 4, stem: str | None = None) -> GridMap:
    """``gm`` with start / destination pair ``k`` of :func:`endpoint_pairs` (pair 0, the map's
    own, is ``gm`` itself), named ``"<stem>:pair<k>"`` (``stem``: default ``gm.name`` up to its
    first ``:``)."""
    if k < 0:
        raise MapError(f"pair index must be >= 0, got {k}")
    if k == 0:
        return gm
    s, g = endpoint_pairs(gm.obstacles, k + 1, (gm.start, gm.goal), connectivity)[k]
    base = stem if stem is not None else gm.name.split(":", 1)[0]
    return GridMap(gm.obstacles, s, g, name=f"{base}:pair{k}")


def to_movingai_text(gm: GridMap) -> str:
    """The map in MovingAI format (``.`` free, ``@`` blocked); start and destination are not
    stored (the format has no place for them)."""
    rows = ["".join("@" if b else "." for b in row) for row in gm.obstacles]
    return f"type octile\nheight {gm.height}\nwidth {gm.width}\nmap\n" + "\n".join(rows) + "\n"


def benchmark_names() -> list[str]:
    """The stems of the shipped benchmark maps (:data:`BENCHMARK_DIR`), sorted."""
    return sorted(p.stem for p in BENCHMARK_DIR.glob("*.map"))


def benchmark_map(name: str, **kwargs: object) -> GridMap:
    """The shipped benchmark map ``name`` (a stem of :func:`benchmark_names`, e.g.
    ``"maze-32-32-2"``), loaded by :func:`load_movingai` (``kwargs``: its start / destination
    choice)."""
    names = benchmark_names()
    if name not in names:
        raise MapError(f"{name!r}: not a shipped benchmark map; choose one of {', '.join(names)}")
    return load_movingai(BENCHMARK_DIR / f"{name}.map", **kwargs)  # type: ignore[arg-type]


__all__ = [
    "BENCHMARK_DIR",
    "BLOCKED",
    "MAP_KINDS",
    "PASSABLE",
    "RULES",
    "SCEN_LIMIT",
    "STRUCTURED_KINDS",
    "ScenEntry",
    "benchmark_map",
    "benchmark_names",
    "choose_endpoints",
    "endpoint_pairs",
    "farthest_cell",
    "grid_seed",
    "largest_component",
    "load_movingai",
    "load_scen",
    "map_kind",
    "map_pair",
    "parse_movingai",
    "to_movingai_text",
]
