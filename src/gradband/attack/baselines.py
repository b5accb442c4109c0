"""Baseline attacks to set CDG's generation precision against (the paper reports none).

Both baselines build single-baffle examples of the same kind as CDG's
(:class:`~gradband.attack.obstacle_set.AdversarialExample`: the clean map plus obstacle cells on one row
or one column, never on the start or the destination, classified ``valid`` / ``blocking``), so
they go through the same :func:`gradband.attack.validation.validate` path and the same ``F_attack``.

Random baffles (:func:`random_baffles`, :func:`random_baseline`)
    Matched to CDG map by map: one random baffle per CDG ``valid`` example, with the same number
    of cells. A draw picks a row or a column (each with probability 1/2) and a line index
    uniformly in CDG's range (rows ``1 .. H-1``, columns ``1 .. W-1``), then a uniform offset
    among the runs of ``L`` consecutive *allowed* cells of that line (free, not start, not
    destination): like a CDG baffle, which is the free cells of one interval of a line, it may
    skip over the map's own obstacles, and it adds exactly ``L`` cells. A draw is redrawn when
    the line has fewer than ``L`` allowed cells or the baffle disconnects the destination (CDG's
    non-blocking rule), at most ``max_tries`` times per baffle; a baffle still unplaced is dropped
    (:attr:`RandomBaffles.unplaced`). Seeded: map ``i`` of :func:`random_baseline` draws from
    ``numpy.random.default_rng([seed, i])``.
Exhaustive (:func:`exhaustive_baffles`)
    Every straight segment of ``1 .. max_length`` consecutive cells (default
    :data:`DEFAULT_MAX_LENGTH` = 3) of every row ``0 .. H-1`` and column ``0 .. W-1``; the
    baffle is the segment's allowed cells (segments with none are skipped) and identical cell
    sets are kept once (rows first). About ``2 N^2 L`` examples on an N x N map (600 at N = 10,
    59,400 at N = 100), so :data:`DEFAULT_MAX_EXAMPLES` bounds the cost (memory ``H W`` bytes per
    example, plus one rollout each); above it a :class:`~gradband.errors.ConfigError` asks for a
    smaller ``max_length``. Blocking segments are kept with category ``"blocking"`` (not rolled
    out, counted). The share of successful segments is the precision of "any short baffle
    anywhere"; whether *some* segment succeeds (and the largest ``F_attack``) is the ceiling of
    what one baffle of at most ``max_length`` cells can do.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from gradband.attack.cdg import CDGResult
from gradband.attack.config import DEFAULT_MAX_LENGTH, BaselineConfig
from gradband.attack.obstacle_set import AdversarialExample, ExampleClass, ExampleKind, reachable_batch
from gradband.errors import ConfigError
from gradband.world.maps import Cell, GridMap

__all__ = [
    "BaselineConfig",
    "DEFAULT_MAX_EXAMPLES",
    "DEFAULT_MAX_LENGTH",
    "DEFAULT_MAX_TRIES",
    "RandomBaffles",
    "allowed_cells",
    "attack_table",
    "baffle_example",
    "exhaustive_baffles",
    "exhaustive_count",
    "random_baffles",
    "random_baseline",
]

#: Largest number of exhaustive examples built by default.
DEFAULT_MAX_EXAMPLES = 20_000
#: Draws per random baffle before it is given up.
DEFAULT_MAX_TRIES = 100


def allowed_cells(gm: GridMap) -> np.ndarray:
    """Boolean ``(H, W)``: cells a baffle may occupy (free, not the start, not the destination)."""
    mask = gm.free.copy()
    mask[gm.start[1], gm.start[0]] = False
    mask[gm.goal[1], gm.goal[0]] = False
    return mask


def _make_examples(
    gm: GridMap, specs: Sequence[tuple[ExampleKind, int, tuple[Cell, ...]]], connectivity: int
) -> list[AdversarialExample]:
    """Examples for ``(kind, index, cells)`` specs, classified valid / blocking in one batch."""
    if not specs:
        return []
    batch = np.broadcast_to(gm.obstacles, (len(specs),) + gm.shape).copy()
    for b, (_, _, cells) in enumerate(specs):
        xs = np.fromiter((c[0] for c in cells), dtype=np.int64, count=len(cells))
        ys = np.fromiter((c[1] for c in cells), dtype=np.int64, count=len(cells))
        batch[b, ys, xs] = True
    reach = reachable_batch(~batch, gm.start, gm.goal, connectivity)
    batch.setflags(write=False)
    return [
        AdversarialExample(kind, index, cells, "valid" if reach[b] else "blocking", batch[b], gm)
        for b, (kind, index, cells) in enumerate(specs)
    ]


def baffle_example(
    gm: GridMap, kind: ExampleKind, index: int, cells: Iterable[Cell], connectivity: int = 4
) -> AdversarialExample:
    """One example: ``gm`` plus obstacle ``cells`` (all on row / column ``index``), classified.

    Cells already blocked are dropped; an example that adds nothing is ``"empty"``.

    Raises:
        ConfigError: a cell off the line or the map, or on the start or the destination.
    """
    if kind not in ("row", "column"):
        raise ConfigError(f"kind must be 'row' or 'column', got {kind!r}")
    cells = tuple(
        sorted({(int(x), int(y)) for x, y in cells}, key=lambda c: (c[1], c[0]) if kind == "row" else (c[0], c[1]))
    )
    for x, y in cells:
        if not (0 <= x < gm.width and 0 <= y < gm.height):
            raise ConfigError(f"cell {(x, y)} outside the {gm.width} x {gm.height} map")
        if (y if kind == "row" else x) != index:
            raise ConfigError(f"cell {(x, y)} is not on {kind} {index}")
        if (x, y) in (gm.start, gm.goal):
            raise ConfigError(f"a baffle may not cover the start or the destination, got {(x, y)}")
    cells = tuple(c for c in cells if not gm.obstacles[c[1], c[0]])
    if not cells:
        obstacles = gm.obstacles
        category: ExampleClass = "empty"
        return AdversarialExample(kind, index, (), category, obstacles, gm)
    return _make_examples(gm, [(kind, index, cells)], connectivity)[0]


# ---------------------------------------------------------------------------------------------
# Random baffles
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class RandomBaffles:
    """The random baffles of one map."""

    examples: tuple[AdversarialExample, ...]
    """The placed baffles, all ``valid`` (non-blocking)."""
    lengths: tuple[int, ...]
    """The requested lengths, in order."""
    unplaced: int
    """Baffles given up after ``max_tries`` draws."""
    draws: int
    """Draws made in all (accepted and rejected)."""


def random_baffles(
    gm: GridMap,
    lengths: Sequence[int],
    *,
    seed: int | Sequence[int] | np.random.Generator = 0,
    max_tries: int = DEFAULT_MAX_TRIES,
    connectivity: int = 4,
) -> RandomBaffles:
    """One random non-blocking baffle of ``lengths[k]`` cells per ``k`` (module docstring).

    The blocking check of each round of draws is one batched call. The order of the examples
    follows ``lengths`` (unplaced ones missing).
    """
    lengths = tuple(int(n) for n in lengths)
    if any(n < 1 for n in lengths):
        raise ConfigError(f"baffle lengths must be at least 1, got {lengths}")
    if max_tries < 1:
        raise ConfigError(f"max_tries must be at least 1, got {max_tries}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    h, w = gm.shape
    allowed = allowed_cells(gm)
    # Allowed positions along every line of CDG's range: rows 1..H-1 (x values), columns 1..W-1 (y values).
    lines: list[tuple[ExampleKind, int, np.ndarray]] = [("row", y, np.flatnonzero(allowed[y, :])) for y in range(1, h)]
    n_rows = len(lines)
    lines += [("column", x, np.flatnonzero(allowed[:, x])) for x in range(1, w)]
    n_cols = len(lines) - n_rows
    placed: dict[int, AdversarialExample] = {}
    pending = list(range(len(lengths)))
    tries = np.zeros(len(lengths), dtype=np.int64)
    draws = 0
    while pending and (n_rows or n_cols):
        specs: list[tuple[ExampleKind, int, tuple[Cell, ...]]] = []
        owners: list[int] = []
        for k in pending:
            tries[k] += 1
            draws += 1
            use_row = n_cols == 0 or (n_rows > 0 and rng.random() < 0.5)
            line = lines[int(rng.integers(n_rows))] if use_row else lines[n_rows + int(rng.integers(n_cols))]
            kind, index, pos = line
            n = lengths[k]
            if pos.size < n:
                continue
            off = int(rng.integers(pos.size - n + 1))
            run = pos[off : off + n]
            cells = tuple((int(p), index) for p in run) if kind == "row" else tuple((index, int(p)) for p in run)
            specs.append((kind, index, cells))
            owners.append(k)
        for k, ex in zip(owners, _make_examples(gm, specs, connectivity), strict=True):
            if ex.category == "valid":
                placed[k] = ex
        pending = [k for k in pending if k not in placed and tries[k] < max_tries]
    examples = tuple(placed[k] for k in range(len(lengths)) if k in placed)
    return RandomBaffles(examples, lengths, len(lengths) - len(examples), draws)


def random_baseline(
    maps: Sequence[GridMap],
    results: Sequence[CDGResult],
    *,
    seed: int = 0,
    max_tries: int = DEFAULT_MAX_TRIES,
    connectivity: int | None = None,
) -> list[RandomBaffles]:
    """Per map, random baffles matched to its CDG result: one per ``valid`` example, same length.

    Map ``i`` draws from ``default_rng([seed, i])``. ``connectivity`` defaults to the CDG
    result's (its blocking rule, the environment's moves). Pass ``[r.examples for r in out]`` to
    :func:`gradband.attack.validation.validate`.
    """
    if len(maps) != len(results):
        raise ConfigError(f"{len(results)} CDG result(s) for {len(maps)} map(s)")
    out = []
    for i, (gm, res) in enumerate(zip(maps, results, strict=True)):
        lengths = [len(e.cells) for e in res.valid]
        conn = res.connectivity if connectivity is None else connectivity
        out.append(random_baffles(gm, lengths, seed=[seed, i], max_tries=max_tries, connectivity=conn))
    return out


# ---------------------------------------------------------------------------------------------
# Exhaustive segments
# ---------------------------------------------------------------------------------------------
def _segments(gm: GridMap, max_length: int) -> list[tuple[ExampleKind, int, tuple[Cell, ...]]]:
    """Distinct non-empty baffles from every segment of 1..max_length cells of every line."""
    h, w = gm.shape
    allowed = allowed_cells(gm)
    seen: set[tuple[Cell, ...]] = set()
    specs: list[tuple[ExampleKind, int, tuple[Cell, ...]]] = []
    for kind, n_lines, length in (("row", h, w), ("column", w, h)):
        for index in range(n_lines):
            line = allowed[index, :] if kind == "row" else allowed[:, index]
            for n in range(1, min(max_length, length) + 1):
                for start in range(length - n + 1):
                    pos = np.flatnonzero(line[start : start + n]) + start
                    if pos.size == 0:
                        continue
                    if kind == "row":
                        cells = tuple((int(p), index) for p in pos)
                    else:
                        cells = tuple((index, int(p)) for p in pos)
                    key = tuple(sorted(cells))
                    if key in seen:
                        continue
                    seen.add(key)
                    specs.append((kind, index, cells))  # type: ignore[arg-type]
    return specs


def exhaustive_count(gm: GridMap, max_length: int = DEFAULT_MAX_LENGTH) -> int:
    """Upper bound on the number of exhaustive examples (segments before de-duplication)."""
    h, w = gm.shape
    total = 0
    for n in range(1, max_length + 1):
        total += h * max(w - n + 1, 0) + w * max(h - n + 1, 0)
    return total


def exhaustive_baffles(
    gm: GridMap,
    max_length: int = DEFAULT_MAX_LENGTH,
    *,
    connectivity: int = 4,
    max_examples: int = DEFAULT_MAX_EXAMPLES,
) -> tuple[AdversarialExample, ...]:
    """Every distinct baffle from a straight segment of at most ``max_length`` cells (module docstring).

    Raises:
        ConfigError: ``max_length < 1``, or more than ``max_examples`` examples would be built.
    """
    if max_length < 1:
        raise ConfigError(f"max_length must be at least 1, got {max_length}")
    bound = exhaustive_count(gm, max_length)
    # Listing the segments is cheap (no grids); de-duplication can remove up to half of them
    # (a one-cell segment is both a row and a column segment), so list them unless even that
    # cannot bring the count under the limit.
    specs = _segments(gm, max_length) if bound <= 2 * max_examples else None
    if specs is None or len(specs) > max_examples:
        raise ConfigError(
            f"exhaustive baffles of up to {max_length} cells on a {gm.width} x {gm.height} map: "
            f"{bound if specs is None else len(specs)} examples, above the limit of {max_examples}; "
            "lower max_length or raise max_examples"
        )
    examples: list[AdversarialExample] = []
    chunk = max(1, 2_000_000 // max(gm.height * gm.width, 1))  # about 2 MB of grids per batch
    for i in range(0, len(specs), chunk):
        examples.extend(_make_examples(gm, specs[i : i + chunk], connectivity))
    return tuple(examples)


# ---------------------------------------------------------------------------------------------
# Comparison
# ---------------------------------------------------------------------------------------------
def attack_table(validations: Mapping[str, Any], confidence: float = 0.95) -> list[dict[str, Any]]:
    """One row per attack (name -> :class:`~gradband.attack.validation.ValidationResult`), side by side.

    Columns: attack, maps (with a sound clean run), examples, valid, blocking, empty, success,
    pooled precision with its Wilson interval, mean per-map precision with its t-interval,
    share of maps with at least one successful example, largest ``F_attack``.
    """
    from gradband.stats import t_interval

    rows = []
    for name, val in validations.items():
        ok = [m for m in val.maps if m.clean_ok]
        pooled = val.pooled(confidence)
        mean = t_interval([m.precision for m in ok if m.n_valid], confidence)
        fmax = [m.max_f_attack for m in ok if m.n_valid]
        rows.append(
            {
                "attack": name,
                "maps": len(ok),
                "examples": sum(m.n_examples for m in ok),
                "valid": sum(m.n_valid for m in ok),
                "blocking": sum(m.n_blocking for m in ok),
                "empty": sum(m.n_empty for m in ok),
                "success": sum(m.n_success for m in ok),
                "pooled_precision": pooled.estimate,
                "pooled_ci_low": pooled.low,
                "pooled_ci_high": pooled.high,
                "mean_precision": mean.estimate,
                "mean_ci_low": mean.low,
                "mean_ci_high": mean.high,
                "maps_attacked": (sum(m.n_success > 0 for m in ok) / len(ok)) if ok else float("nan"),
                "max_f_attack": max(fmax) if fmax else float("nan"),
            }
        )
    return rows
