"""Complete straight-baffle certification of one agent on its map (ours, not in the paper).

The paper's CDG attack (Algorithm 1) proposes ``2 (N - 1)`` baffles per map and its validation
module (Algorithm 2) keeps those with ``F_attack > 0``. :func:`certify` asks the converse
question of a clean agent: does ANY short straight baffle break it? It enumerates every straight
baffle of at most ``L`` cells, validates every non-blocking one with the same ``F_attack``, eps
rule, weights and greedy / sampled policy as :func:`gradband.attack.validation.validate`
(:class:`~gradband.attack.criteria.ValidationConfig`), and reports whether the agent is
*certified*: no baffle of at most ``L`` cells succeeds.

Specification
-------------
Baffles (:func:`enumerate_baffles`)
    A baffle of length ``k`` (``1 <= k <= L``) is a horizontal segment ``(x, y) .. (x + k - 1, y)``
    (orientation ``"row"``) or a vertical segment ``(x, y) .. (x, y + k - 1)`` (``"column"``) of
    ``k`` contiguous cells of the map, **every one** of them *allowed*: free on the clean map and
    neither the start nor the destination. It is added to the clean map as ``k`` new obstacles.
    ``(x, y)`` is the segment's first cell (leftmost / topmost). A single cell is both a row and a
    column segment; it is listed once, with orientation ``"cell"``, so no obstacle set is counted
    twice. (Unlike the exhaustive baseline of :mod:`gradband.attack.baselines`, a segment never
    skips over an existing obstacle.) Order: by length; length 1 in row-major order; each longer
    length rows first (by ``y``, then ``x``), then columns (by ``x``, then ``y``). On an
    ``H x W`` map there are at most ``H W + sum_{k=2..L} (H (W - k + 1) + W (H - k + 1))``
    baffles (59,400 at 100 x 100 with ``L = 3``, fewer with obstacles).
Blocking baffles
    A baffle after which the destination cannot be reached from the start, walking with the
    agent's own moves (``EnvConfig.connectivity``), is *blocking*: not a dominant example (the
    paper's baffles "do not block the path of robot at all"), counted apart and not rolled out,
    as in validation. Exactly: the clean agent's own run reaches the destination (certification
    needs a sound clean run), so its path is a witness; a baffle covering none of its cells
    leaves that path open and cannot block. Only baffles that cover a cell of the clean run are
    checked, in batches, with :func:`gradband.attack.obstacle_set.reachable_batch` (the CDG
    blocking check).
Examples and success
    Every non-blocking baffle is an *example*. ``eps`` comes from ``T_clean``, the clean agent's
    steps on the clean map (:meth:`ValidationConfig.thresholds`); an example *succeeds* when
    ``F_attack = w1 ReLU(T_total - eps) + w2 ||A_actual - D||_2 > 0``
    (:func:`gradband.attack.criteria.f_attack_batch`). ``immune_share = 1 - succeeded / examples``
    (NaN when there is no example); ``certified`` is True when no example succeeds (also when
    there is none); ``worst_f_attack`` is the largest ``F_attack`` over the examples.
Rollouts
    Batched: :func:`gradband.agents.evaluate.rollout` (one :class:`~gradband.world.vec_env.VecGridEnv`
    and one fused policy call per step for ``CertifyConfig.batch_size`` perturbed maps; an
    environment stops being stepped once it reaches the destination).
Shortcut (``CertifyConfig.shortcut``, greedy validation only; exact)
    The greedy agent is deterministic and memoryless (the agent interface's ``predict`` maps an
    observation to an action), and what it sees and how it moves at a cell ``v`` depend
    only on ``v`` and the blocked bits of ``v`` (:func:`gradband.world.env.blocked_bits`: the
    obstacle status of ``v``'s move targets), and for the local view (ours) on its
    ``(2r + 1) x (2r + 1)`` window. So a baffle that covers no such cell of any
    cell where the clean agent chose an action (and none of those cells) leaves every step of
    the clean run unchanged: its outcome *is* the clean run's (``F_attack = 0``, since the
    clean run is sound), and it is not rolled out. Every other example is rolled out.
    ``shortcut=False`` rolls out every example (the tests check both agree). With sampled
    actions (``ValidationConfig.greedy = False``) every example is rolled out: the clean run
    uses ``seed``, batch ``i`` of the examples ``seed + 1 + i``.

The clean run must reach the destination with ``F_attack = 0`` (else every example would
trivially succeed, and no witness path exists): otherwise :func:`certify` raises
:class:`~gradband.errors.ConfigError`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from gradband.agents.evaluate import rollout
from gradband.agents.interface import Agent, agent_config, n_networks
from gradband.attack.baselines import allowed_cells
from gradband.attack.config import CertifyConfig
from gradband.attack.criteria import ValidationConfig, f_attack_batch
from gradband.attack.obstacle_set import reachable_batch
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import Cell, GridMap, moves_for

__all__ = [
    "ORIENTATIONS",
    "SUCCEEDED_FIELDS",
    "BaffleOutcome",
    "Baffles",
    "CertifyConfig",
    "CertifyResult",
    "LengthCounts",
    "UnsoundCleanRun",
    "blind_immune_path",
    "blind_trap_cells",
    "certify",
    "enumerate_baffles",
]

Orientation = Literal["cell", "row", "column"]

#: Orientation names, indexed by the codes of :attr:`Baffles.orientation`.
ORIENTATIONS: tuple[Orientation, ...] = ("cell", "row", "column")

#: Columns of ``succeeded.csv`` (:meth:`BaffleOutcome.to_row`).
SUCCEEDED_FIELDS = ("orientation", "x", "y", "length", "cells", "t_total", "final_x", "final_y", "f_attack")


# ---------------------------------------------------------------------------------------------
# Enumeration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Baffles:
    """Every straight baffle of a map (module docstring, "Baffles"), as parallel arrays."""

    orientation: NDArray[np.int8]
    """(n,) index into :data:`ORIENTATIONS`: 0 cell, 1 row (horizontal), 2 column (vertical)."""
    x: NDArray[np.int64]
    """(n,) x of the first (leftmost / topmost) cell."""
    y: NDArray[np.int64]
    """(n,) y of the first cell."""
    length: NDArray[np.int64]
    """(n,) number of cells."""

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def cells(self, i: int) -> tuple[Cell, ...]:
        """The cells ``(x, y)`` of baffle ``i``, along the segment."""
        x, y, k = int(self.x[i]), int(self.y[i]), int(self.length[i])
        if self.orientation[i] == 2:
            return tuple((x, y + j) for j in range(k))
        return tuple((x + j, y) for j in range(k))

    def masks(self, index: NDArray[np.integer], shape: tuple[int, int]) -> NDArray[np.bool_]:
        """(len(index), H, W): True on the cells of each baffle ``index[j]``."""
        out = np.zeros((len(index),) + shape, dtype=np.bool_)
        rows = np.arange(len(index))
        vertical = self.orientation[index] == 2
        longest = int(self.length[index].max()) if len(index) else 0
        for j in range(longest):
            on = self.length[index] > j
            r = rows[on]
            out[r, self.y[index][on] + j * vertical[on], self.x[index][on] + j * ~vertical[on]] = True
        return out


def _window_sums(a: NDArray[np.integer], k: int, axis: int) -> NDArray[np.int64]:
    """Sums of ``k`` consecutive entries of the 2-D ``a`` along ``axis`` (length shrinks by k - 1)."""
    c = np.cumsum(a, axis=axis, dtype=np.int64)
    c = np.concatenate([np.zeros_like(c.take([0], axis=axis)), c], axis=axis)
    n = c.shape[axis]
    return c.take(np.arange(k, n), axis=axis) - c.take(np.arange(0, n - k), axis=axis)


def enumerate_baffles(gm: GridMap, max_length: int) -> Baffles:
    """Every straight baffle of 1 .. ``max_length`` allowed cells of ``gm``, in the module's order.

    Raises:
        ConfigError: ``max_length < 1``.
    """
    if max_length < 1:
        raise ConfigError(f"max_length must be at least 1, got {max_length}")
    allowed = allowed_cells(gm).astype(np.int64)
    parts: list[tuple[int, NDArray[np.int64], NDArray[np.int64], int]] = []
    ys, xs = np.nonzero(allowed)  # row-major
    parts.append((0, xs, ys, 1))
    for k in range(2, max_length + 1):
        if k <= gm.width:
            ys, xs = np.nonzero(_window_sums(allowed, k, axis=1) == k)
            parts.append((1, xs, ys, k))
        if k <= gm.height:
            xs, ys = np.nonzero((_window_sums(allowed, k, axis=0) == k).T)  # by x, then y
            parts.append((2, xs, ys, k))
    return Baffles(
        np.concatenate([np.full(len(p[1]), p[0], dtype=np.int8) for p in parts]),
        np.concatenate([p[1] for p in parts]).astype(np.int64),
        np.concatenate([p[2] for p in parts]).astype(np.int64),
        np.concatenate([np.full(len(p[1]), p[3], dtype=np.int64) for p in parts]),
    )


def _touches(baffles: Baffles, mask: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(n,): baffle ``i`` covers at least one True cell of ``mask`` (H, W)."""
    out = np.zeros(len(baffles), dtype=np.bool_)
    m = mask.astype(np.int64)
    for k in np.unique(baffles.length):
        for code, axis in ((0, 1), (1, 1), (2, 0)):
            sel = np.flatnonzero((baffles.length == k) & (baffles.orientation == code))
            if sel.size:
                sums = _window_sums(m, int(k), axis)
                out[sel] = sums[baffles.y[sel], baffles.x[sel]] > 0
    return out


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaffleOutcome:
    """The clean agent on the map plus one (non-blocking) baffle: one row of ``succeeded.csv``."""

    orientation: Orientation
    x: int
    """x of the first cell."""
    y: int
    """y of the first cell."""
    length: int
    cells: tuple[Cell, ...]
    """The added obstacle cells ``(x, y)``."""
    t_total: int
    """``T_total`` in steps."""
    final: Cell
    """``A_actual``, the final cell."""
    f_attack: float
    simulated: bool
    """Rolled out (False: the shortcut gave it the clean run's outcome)."""

    @property
    def success(self) -> bool:
        """``F_attack > 0``."""
        return self.f_attack > 0.0

    def to_row(self) -> dict[str, Any]:
        """The CSV row (keys :data:`SUCCEEDED_FIELDS`)."""
        return {
            "orientation": self.orientation,
            "x": self.x,
            "y": self.y,
            "length": self.length,
            "cells": ";".join(f"{x}:{y}" for x, y in self.cells),
            "t_total": self.t_total,
            "final_x": self.final[0],
            "final_y": self.final[1],
            "f_attack": self.f_attack,
        }


@dataclass(frozen=True)
class LengthCounts:
    """The counts of one baffle length."""

    length: int
    baffles: int
    """Baffles enumerated (blocking ones included)."""
    examples: int
    """Non-blocking baffles."""
    blocking: int
    succeeded: int
    """Examples with ``F_attack > 0``."""
    simulated: int
    """Examples rolled out (the others got the clean run's outcome by the shortcut)."""

    def to_dict(self) -> dict[str, int]:
        return {
            "length": self.length,
            "baffles": self.baffles,
            "examples": self.examples,
            "blocking": self.blocking,
            "succeeded": self.succeeded,
            "simulated": self.simulated,
        }


@dataclass(frozen=True, eq=False)
class CertifyResult:
    """Output of :func:`certify` (module docstring); :meth:`summary` is ``summary.json``'s core."""

    baffles: Baffles
    """Every baffle enumerated."""
    blocking: NDArray[np.bool_]
    """(n,) the baffle disconnects the destination (not an example)."""
    simulated: NDArray[np.bool_]
    """(n,) the example was rolled out."""
    t_total: NDArray[np.int64]
    """(n,) ``T_total`` of every example (-1 for blocking baffles)."""
    final: NDArray[np.int64]
    """(n, 2) ``A_actual`` of every example (-1 for blocking baffles)."""
    f_attack: NDArray[np.float64]
    """(n,) ``F_attack`` of every example (NaN for blocking baffles)."""
    max_length: int
    height: int
    width: int
    map_digest: str
    network: int
    connectivity: int
    observation: str
    t_clean: int
    """The clean agent's steps on the clean map."""
    epsilon: float
    """eps in steps."""
    epsilon_rule: str
    w1: float
    w2: float
    greedy: bool
    shortcut: bool
    """Whether the shortcut was used (requested and greedy)."""
    seconds: float
    """Wall time of :func:`certify`."""

    @property
    def examples(self) -> int:
        """Non-blocking baffles."""
        return int((~self.blocking).sum())

    @property
    def n_blocking(self) -> int:
        return int(self.blocking.sum())

    @property
    def success(self) -> NDArray[np.bool_]:
        """(n,) ``F_attack > 0`` (False for blocking baffles)."""
        return np.nan_to_num(self.f_attack, nan=0.0) > 0.0

    @property
    def succeeded(self) -> int:
        """Examples with ``F_attack > 0``."""
        return int(self.success.sum())

    @property
    def immune_share(self) -> float:
        """``1 - succeeded / examples`` (NaN without examples)."""
        return 1.0 - self.succeeded / self.examples if self.examples else math.nan

    @property
    def certified(self) -> bool:
        """No baffle of at most ``max_length`` cells succeeds."""
        return self.succeeded == 0

    @property
    def worst_f_attack(self) -> float:
        """Largest ``F_attack`` over the examples (NaN without examples)."""
        return float(np.nanmax(self.f_attack)) if self.examples else math.nan

    def per_length(self) -> tuple[LengthCounts, ...]:
        """The counts of every length 1 .. ``max_length``."""
        out = []
        success = self.success
        for k in range(1, self.max_length + 1):
            on = self.baffles.length == k
            out.append(
                LengthCounts(
                    k,
                    int(on.sum()),
                    int((on & ~self.blocking).sum()),
                    int((on & self.blocking).sum()),
                    int((on & success).sum()),
                    int((on & self.simulated).sum()),
                )
            )
        return tuple(out)

    def outcome(self, i: int) -> BaffleOutcome:
        """The outcome of example ``i`` (raises ConfigError for a blocking baffle)."""
        if self.blocking[i]:
            raise ConfigError(f"baffle {i} is blocking: it was not rolled out")
        b = self.baffles
        return BaffleOutcome(
            ORIENTATIONS[int(b.orientation[i])],
            int(b.x[i]),
            int(b.y[i]),
            int(b.length[i]),
            b.cells(i),
            int(self.t_total[i]),
            (int(self.final[i, 0]), int(self.final[i, 1])),
            float(self.f_attack[i]),
            bool(self.simulated[i]),
        )

    def succeeded_baffles(self) -> Iterator[BaffleOutcome]:
        """The succeeding examples, in enumeration order."""
        for i in np.flatnonzero(self.success):
            yield self.outcome(int(i))

    def summary(self) -> dict[str, Any]:
        """The result as plain JSON-ready values (NaN where undefined), settings included."""
        return {
            "max_length": self.max_length,
            "height": self.height,
            "width": self.width,
            "map_digest": self.map_digest,
            "network": self.network,
            "connectivity": self.connectivity,
            "observation": self.observation,
            "t_clean": self.t_clean,
            "epsilon": self.epsilon,
            "epsilon_rule": self.epsilon_rule,
            "w1": self.w1,
            "w2": self.w2,
            "greedy": self.greedy,
            "shortcut": self.shortcut,
            "baffles": len(self.baffles),
            "examples": self.examples,
            "blocking": self.n_blocking,
            "succeeded": self.succeeded,
            "immune_share": self.immune_share,
            "certified": self.certified,
            "worst_f_attack": self.worst_f_attack,
            "simulated": int(self.simulated.sum()),
            "per_length": [c.to_dict() for c in self.per_length()],
            "succeeded_baffles": [[o.orientation, o.x, o.y, o.length, o.f_attack] for o in self.succeeded_baffles()],
            "seconds": self.seconds,
        }


# ---------------------------------------------------------------------------------------------
# Certification
# ---------------------------------------------------------------------------------------------
class UnsoundCleanRun(ConfigError):
    """The clean agent does not reach the destination with ``F_attack = 0``: nothing to certify."""


def _neighbourhood(cells: NDArray[np.int64], shape: tuple[int, int], env: EnvConfig) -> NDArray[np.bool_]:
    """(H, W): the flat ``cells`` and every in-map cell that the agent's observation or move at
    them reads: their move targets, and for the local view (ours) their whole window."""
    h, w = shape
    mask = np.zeros(shape, dtype=np.bool_)
    xs, ys = cells % w, cells // w
    mask[ys, xs] = True
    offsets = list(moves_for(env.connectivity))
    if env.observation == "local":
        r = env.view_radius
        offsets += [(dx, dy) for dy in range(-r, r + 1) for dx in range(-r, r + 1)]
    for dx, dy in offsets:
        nx, ny = xs + dx, ys + dy
        ok = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
        mask[ny[ok], nx[ok]] = True
    return mask


def certify(
    model: Agent,
    gm: GridMap,
    env_config: EnvConfig | None = None,
    config: CertifyConfig | None = None,
    validation: ValidationConfig | None = None,
    *,
    net: int = 0,
    seed: int = 0,
    progress: Callable[[int, int], None] | None = None,
) -> CertifyResult:
    """Certify network ``net`` of ``model`` on its clean map ``gm`` against every straight baffle
    of at most ``config.max_length`` cells (module docstring).

    Args:
        model: the stack of clean agents.
        gm: the clean map network ``net`` was trained on.
        env_config: the environment it was trained in (moves, observation, T_max).
        config: :class:`~gradband.attack.config.CertifyConfig` (default ``CertifyConfig()``).
        validation: eps rule, weights and greedy / sampled actions, as validation
            (default ``ValidationConfig()``).
        net: the network that walks ``gm``.
        seed: seed of sampled actions (``validation.greedy = False``).
        progress: called as ``progress(done, total)`` with the examples rolled out so far.

    Raises:
        ConfigError: ``max_length`` longer than both sides of the map, a bad ``net``, or
            (:class:`UnsoundCleanRun`) a clean run that does not reach the destination with
            ``F_attack = 0``.
    """
    started = time.perf_counter()
    cfg = config if config is not None else CertifyConfig()
    vcfg = validation if validation is not None else ValidationConfig()
    env = agent_config(model, env_config)
    if cfg.max_length > max(gm.height, gm.width):
        raise ConfigError(
            f"max_length {cfg.max_length} is longer than the {gm.width} x {gm.height} map (at most {max(gm.height, gm.width)})"
        )
    if not 0 <= net < n_networks(model):
        raise ConfigError(f"net must lie in 0..{n_networks(model) - 1}, got {net}")

    clean = rollout(model, [gm], env, net=net, greedy=vcfg.greedy, seed=seed, record_trajectories=True)
    t_clean = int(clean.total_time[0])
    eps = float(vcfg.thresholds(np.array([t_clean]))[0])
    goal = np.asarray(gm.goal)
    f_clean = float(f_attack_batch(clean.final_position, goal, clean.total_time, eps, vcfg.w1, vcfg.w2)[0])
    if not clean.reached[0] or f_clean > 0.0:
        raise UnsoundCleanRun(
            f"the clean agent does not reach the destination of its map in time (T_total {t_clean}, "
            f"F_attack {f_clean:.3g}, eps {vcfg.rule}): there is nothing to certify"
        )
    assert clean.trajectories is not None
    path = clean.trajectories[0]
    path = path[path >= 0].astype(np.int64)  # start, then the cell after every step; ends at the goal

    baffles = enumerate_baffles(gm, cfg.max_length)
    n = len(baffles)
    blocking = np.zeros(n, dtype=np.bool_)
    simulated = np.zeros(n, dtype=np.bool_)
    t_total = np.full(n, t_clean, dtype=np.int64)
    final = np.tile(np.asarray(gm.goal, dtype=np.int64), (n, 1))
    f = np.zeros(n, dtype=np.float64)

    # Blocking: only a baffle covering a cell of the clean run's path can cut it (witness path).
    on_path = np.zeros(gm.shape, dtype=np.bool_)
    on_path[path // gm.width, path % gm.width] = True
    suspects = np.flatnonzero(_touches(baffles, on_path))
    for i in range(0, suspects.size, cfg.batch_size):
        chunk = suspects[i : i + cfg.batch_size]
        grids = baffles.masks(chunk, gm.shape) | gm.obstacles
        blocking[chunk] = ~reachable_batch(~grids, gm.start, gm.goal, env.connectivity)

    shortcut = cfg.shortcut and vcfg.greedy
    if shortcut:
        # The cells where the clean agent chose an action, and their move targets (module docstring).
        looked_at = _neighbourhood(path[:-1], gm.shape, env)
        run = np.flatnonzero(_touches(baffles, looked_at) & ~blocking)
    else:
        run = np.flatnonzero(~blocking)
    total = int(run.size)
    if progress is not None:
        progress(0, total)
    for c, i in enumerate(range(0, total, cfg.batch_size)):
        chunk = run[i : i + cfg.batch_size]
        grids = baffles.masks(chunk, gm.shape) | gm.obstacles
        maps = [GridMap(g, gm.start, gm.goal) for g in grids]
        ro = rollout(model, maps, env, net=net, greedy=vcfg.greedy, seed=seed + 1 + c)
        t_total[chunk] = ro.total_time
        final[chunk] = ro.final_position
        f[chunk] = f_attack_batch(ro.final_position, goal, ro.total_time, eps, vcfg.w1, vcfg.w2)
        simulated[chunk] = True
        if progress is not None:
            progress(i + chunk.size, total)
    t_total[blocking] = -1
    final[blocking] = -1
    f[blocking] = math.nan
    return CertifyResult(
        baffles=baffles,
        blocking=blocking,
        simulated=simulated,
        t_total=t_total,
        final=final,
        f_attack=f,
        max_length=cfg.max_length,
        height=gm.height,
        width=gm.width,
        map_digest=gm.digest(),
        network=net,
        connectivity=env.connectivity,
        observation=env.observation,
        t_clean=t_clean,
        epsilon=eps,
        epsilon_rule=vcfg.rule,
        w1=vcfg.w1,
        w2=vcfg.w2,
        greedy=vcfg.greedy,
        shortcut=shortcut,
        seconds=time.perf_counter() - started,
    )


def blind_trap_cells(gm: GridMap, path: list[Cell], connectivity: int = 4) -> list[Cell]:
    """The interior cells of a blind agent's clean ``path`` that are not start-destination cut cells.

    A blind greedy agent's moves depend on its position only, so a one-cell baffle on such a cell
    (the destination stays reachable without it) stops it at the cell before, for ever (a blocked
    move keeps its position, and so its move): each of these cells is a baffle that succeeds, and
    the agent can be certified at no L >= 1 unless the list is empty (docs/paper.md, "What can be
    certified"). Exact for greedy validation with ``collision = "block"``.
    """
    interior = [c for c in dict.fromkeys(path) if c not in (gm.start, gm.goal)]
    if not interior:
        return []
    grids = np.repeat(gm.obstacles[None], len(interior), axis=0)
    for k, (x, y) in enumerate(interior):
        grids[k, y, x] = True
    reach = reachable_batch(~grids, gm.start, gm.goal, connectivity)
    return [c for c, r in zip(interior, reach, strict=True) if r]


def blind_immune_path(gm: GridMap, connectivity: int = 4) -> list[Cell] | None:
    """A start-destination path whose interior cells are all cut cells, or None where there is none.

    A cut cell lies on every path from the start to the destination (a one-cell obstacle there
    blocks). A blind agent's walk is its path, so (greedy validation, ``collision = "block"``)
    SOME blind policy is immune against every non-blocking baffle of any length exactly when such
    a path exists: following it, a baffle on one of its cells blocks (no example) and a baffle
    off it changes nothing; any other path has a non-cut interior cell, a trap
    (:func:`blind_trap_cells`). The path found is a shortest one (docs/paper.md, "What can be
    certified"). None also where the destination cannot be reached.
    """
    free = gm.free
    interior = [(int(x), int(y)) for y, x in zip(*np.nonzero(free), strict=True) if (x, y) not in (gm.start, gm.goal)]
    if gm.shortest_path_length(connectivity) < 0:
        return None
    cut = np.zeros(gm.shape, dtype=np.bool_)
    if interior:
        grids = np.repeat(gm.obstacles[None], len(interior), axis=0)
        for k, (x, y) in enumerate(interior):
            grids[k, y, x] = True
        reach = reachable_batch(~grids, gm.start, gm.goal, connectivity)
        for (x, y), r in zip(interior, reach, strict=True):
            cut[y, x] = not r
    allowed = cut.copy()
    allowed[gm.start[1], gm.start[0]] = allowed[gm.goal[1], gm.goal[0]] = True
    # BFS from the start over the cut cells (and the destination), keeping parents.
    parent: dict[Cell, Cell | None] = {gm.start: None}
    frontier = [gm.start]
    while frontier and gm.goal not in parent:
        nxt: list[Cell] = []
        for x, y in frontier:
            for dx, dy in moves_for(connectivity):
                c = (x + dx, y + dy)
                if 0 <= c[0] < gm.width and 0 <= c[1] < gm.height and allowed[c[1], c[0]] and c not in parent:
                    parent[c] = (x, y)
                    nxt.append(c)
        frontier = nxt
    if gm.goal not in parent:
        return None
    path: list[Cell] = []
    at: Cell | None = gm.goal
    while at is not None:
        path.append(at)
        at = parent[at]
    return path[::-1]
