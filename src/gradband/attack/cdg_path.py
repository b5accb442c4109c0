"""CDG-path: the gradient function fitted to the clean agent's greedy path (ours, beyond the paper).

The paper's CDG (Algorithm 1, :mod:`gradband.attack.cdg`) reads only the critic's value map: it
fits its "gradient function" to the steepest *descent* of ``V_new = V_max - V`` from the start.
On a 4-connected grid a well-trained value surface rises along the whole start -> destination
diagonal, the exact line search jumps along it, and the fitted curve lies near that line, while
the agent's own greedy path is one of many equally short staircases; a valid example succeeds
almost exactly when its baffle covers a cell of that path (the report's "Does the baffle cross
the clean agent's path?"). CDG-path is therefore a *white-box
policy* attack: it rolls the clean agent out greedily on the clean map and fits the same
polynomial to what it finds there; everything after the fit is the paper's, unchanged -- the
gradient band (:func:`gradband.attack.gradient_band.gradient_band`, Section 4.1.2) and the
obstacle function set, one baffle per row and per column cross-section
(:func:`gradband.attack.obstacle_set.obstacle_function_set`, Section 4.1.3), with the same
:class:`~gradband.attack.config.CDGConfig` (degree, frame, cross-section, blocking check) and the
agent's own moves (``connectivity``, as in CDG: an 8-move agent walks a diagonal gap).

Two ways to get the fit points (``CDGConfig.path_fit``):

- ``"trajectory"``: the cells of the greedy path, in the order of their first visit (a
  well-trained agent visits each cell once, so these are exactly its path; an agent that bumps
  into an obstacle or loops contributes each cell once).
- ``"ridge"``: the value ridge along the path. Each path cell is moved across the
  start -> destination axis (the perpendicular through the cell), within ``CDGConfig.ridge_radius``
  cells, to the highest point of the critic's interpolated value surface (the same
  :class:`~gradband.attack.gradient_function.ValueSurface` and interpolation as CDG's descent),
  sampled :data:`RIDGE_SAMPLES_PER_CELL` times per cell; ties keep the point nearest the cell.
  It keeps the path's course and lets the critic pull it onto its ridge, where the agent's
  policy and value agree.

Both append the destination when the path does not end there (``CDGConfig.include_destination``,
the same rule as CDG's :func:`~gradband.attack.gradient_function.fit_points`); neither densifies
the points (``sample_step`` applies to CDG's descent polyline only: the path's cells are already
one cell apart, diagonal moves sqrt(2)). Measured on the same 32 random 20 x 20 agents per
preset (``python benchmarks/bench_cdg_path.py --size 20 --maps 32``; BENCHMARKS.md, "CDG-path"),
generation precision is 15.3 % (CDG), 57.5 % (trajectory), 50.4 % (ridge) for blind agents and
22.1 / 47.2 / 41.1 % for perceptive ones, so ``"trajectory"`` is the default.

The result is a :class:`~gradband.attack.cdg.CDGResult`, so validation, the random baseline of the
same lengths and the figures take it as they take CDG's; its ``gradient.descent`` records the
fit points as a path (``stop_reason`` ``"greedy_path"`` or ``"value_ridge"``, ``n_iter`` 0, values
``V_new`` at the points, not necessarily decreasing) since no descent ran.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gradband.attack.cdg import CDGResult, checked_inputs
from gradband.attack.config import CDGConfig
from gradband.attack.gradient_band import gradient_band
from gradband.attack.gradient_function import (
    DescentPath,
    Frame,
    GradientFunction,
    ValueSurface,
    choose_frame,
    fit_polynomial,
    preprocess,
)
from gradband.attack.obstacle_set import obstacle_function_set
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

if TYPE_CHECKING:
    from gradband.agents.interface import Agent

__all__ = ["RIDGE_SAMPLES_PER_CELL", "generate_path_examples", "greedy_paths", "path_cells", "path_fit_points"]

Cell = tuple[int, int]

#: Samples per cell of the ridge search across the start -> destination axis ("ridge").
RIDGE_SAMPLES_PER_CELL = 8


def greedy_paths(
    model: Agent,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    *,
    net: int | Sequence[int] | None = None,
) -> list[list[Cell]]:
    """The clean agents' greedy trajectories on their clean maps (one batched rollout), start included.

    ``net`` as in :func:`gradband.agents.evaluate.rollout`. The rollout is greedy (argmax) whatever
    the validation's sampling: CDG-path reads the policy as a white box.
    """
    from gradband.agents.evaluate import rollout

    clean = rollout(model, maps, env_config, net=net, record_trajectories=True)
    return [clean.trajectory(i) for i in range(len(maps))]


def path_cells(path: Sequence[Sequence[int]]) -> list[Cell]:
    """The cells of ``path`` in the order of their first visit (repeats dropped)."""
    seen: set[Cell] = set()
    out: list[Cell] = []
    for c in path:
        cell = (int(c[0]), int(c[1]))
        if cell not in seen:
            seen.add(cell)
            out.append(cell)
    return out


def _ridge_points(
    surface: ValueSurface, cells: Sequence[Cell], normal: tuple[float, float], radius: float
) -> NDArray[np.float64]:
    """Each cell moved along ``normal``, within ``radius`` cells, to the lowest point of ``surface``
    (``V_new``, so the highest value); ties keep the offset nearest 0 (module docstring)."""
    n = max(int(np.ceil(radius * RIDGE_SAMPLES_PER_CELL)), 0)
    t = np.linspace(-radius, radius, 2 * n + 1) if n else np.zeros(1)
    order = np.argsort(np.abs(t), kind="stable")  # nearest offset first, so argmin breaks ties there
    t = t[order]
    out = np.empty((len(cells), 2))
    for i, (x, y) in enumerate(cells):
        px, py = x + t * normal[0], y + t * normal[1]
        # Clamp into the rectangle of cell centres, as the descent does (ValueSurface.clamp).
        px = np.clip(px, 0.0, surface.x_max)
        py = np.clip(py, 0.0, surface.y_max)
        k = int(np.argmin(surface.values(px, py)))
        out[i] = (px[k], py[k])
    return out


def path_fit_points(
    gm: GridMap, value_map: ArrayLike, path: Sequence[Sequence[int]], config: CDGConfig | None = None
) -> NDArray[np.float64]:
    """The ``(n, 2)`` map points CDG-path fits its polynomial to (``config.path_fit``, module docstring)."""
    cfg = config or CDGConfig()
    cells = path_cells(path)
    if not cells:
        raise ValueError("CDG-path needs a non-empty greedy path (the start at least)")
    if cfg.path_fit == "trajectory":
        pts = np.asarray(cells, dtype=np.float64)
    else:
        surface = ValueSurface(preprocess(value_map), cfg.interpolation)
        ax = Frame.axis(gm.start, gm.goal)
        pts = _ridge_points(surface, cells, ax.v_axis, float(cfg.ridge_radius))
    if cfg.include_destination:
        dest = np.asarray(gm.goal, dtype=np.float64).reshape(1, 2)
        if np.hypot(*(pts[-1] - dest[0])) > 1e-9:
            pts = np.vstack([pts, dest])
    return pts


def generate_path_examples(
    gm: GridMap,
    value_map: ArrayLike,
    path: Sequence[Sequence[int]],
    config: CDGConfig | None = None,
    *,
    connectivity: int | None = None,
) -> CDGResult:
    """CDG-path (ours) on ``gm``: the gradient function fitted to the clean agent's greedy path,
    then the paper's band and obstacle function set (module docstring).

    Args:
        gm: the clean map.
        value_map: ``V`` of shape ``(H, W)``, ``V[y, x]`` (as :func:`gradband.attack.cdg.generate_examples`;
            the ``"ridge"`` fit reads it, and the descent record keeps ``V_new`` at the fit points).
        path: the clean agent's greedy trajectory, cells ``(x, y)`` from the start
            (:func:`greedy_paths`).
        config: :class:`CDGConfig`; defaults if ``None``. ``path_fit`` and ``ridge_radius`` are
            CDG-path's; degree, frame, cross-section and blocking check are shared with CDG.
        connectivity: the environment's moves, 4 or 8, for the blocking check; None: ``EnvConfig``'s default.

    Raises:
        ValueError: the value map's shape differs from the map's or has NaN/inf values; the path is empty.
    """
    cfg = config or CDGConfig()
    values, conn = checked_inputs(gm, value_map, connectivity)
    v_new = preprocess(values)
    pts = path_fit_points(gm, values, path, cfg)
    frame = choose_frame(
        pts, gm.start, gm.goal, cfg.frame, min_spread=cfg.auto_min_spread, max_slope=cfg.auto_max_slope
    )
    u, v = frame.to_frame(pts[:, 0], pts[:, 1])
    coefficients = fit_polynomial(u, v, cfg.degree)
    # No descent ran: the record holds the fit points as a path (module docstring).
    surface = ValueSurface(v_new, cfg.interpolation)
    record = DescentPath(
        pts.copy(),
        surface.values(pts[:, 0], pts[:, 1]),
        0,
        "greedy_path" if cfg.path_fit == "trajectory" else "value_ridge",
        cfg.mode,
    )
    grad = GradientFunction(coefficients, frame, pts, record, v_new)
    band = gradient_band(gm, grad)
    examples = obstacle_function_set(gm, band, conn, cfg.reachability, cfg.cross_section)
    return CDGResult(cfg, grad, band, tuple(examples), conn)
