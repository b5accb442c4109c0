"""Can any agent be immune on this map? An exact oracle over memoryless policies (ours, not in the paper).

The paper promises "generalized attack immunity". Before retraining an agent towards it, a user
should know whether it exists at all. :func:`immunity_oracle` decides, for one map, one
observation (``EnvConfig.observation``: blind, perceptive or the local view of radius r) and a
baffle length ``L``, whether ANY deterministic memoryless policy -- a table from the observations
an agent can meet to moves, which is what a greedy network of gradband, a generalist or an SB3
policy is -- passes validation's success rule on the clean map and on every non-blocking straight
baffle of 1 .. L cells at once.

Specification
-------------
Maps
    The clean map and, for every straight baffle of :func:`gradband.attack.certify.enumerate_baffles`
    (every cell free, neither start nor destination) that leaves the destination reachable with the
    agent's moves, the clean map plus the baffle. Blocking baffles are not attacks (the paper's
    baffles "do not block the path") and are left out, as certification leaves them out.
Policy
    One action per distinct observation vector the environment emits at a free cell of any of
    these maps (:class:`gradband.world.vec_env.VecGridEnv`'s own observations, so two cells or
    maps that look the same to the agent share their action). Moves are the environment's own
    (one :meth:`VecGridEnv.step` per cell and action gives each successor): a move into an
    obstacle or off the map either keeps the agent in place (``collision = "block"``), and a
    memoryless deterministic agent that stays where it is sees the same thing again and stays for
    ever, or ends the episode (``"terminate"``): either way the walk fails, so such a move is
    forbidden wherever the walk passes.
Success (validation's rule, :class:`gradband.attack.criteria.ValidationConfig`)
    The clean walk reaches the destination in ``T_clean <= T_max`` steps, and
    ``T_clean <= clean_ratio x BFS`` when ``clean_ratio`` is set (default 1.25: the agent is "well
    trained", the bar for certification); every baffle walk reaches it in
    ``T <= eps = epsilon_factor x T_clean`` steps (or ``T <= epsilon`` for an absolute eps), which is
    ``F_attack = 0``.
Encoding (CP-SAT, OR-Tools)
    Booleans ``x[o, a]`` (exactly one action per observation). Per map ``p``: booleans ``on[p, c]``
    (cell ``c`` lies on the walk before it ends) and integers ``d[p, c]`` in ``0 .. T_max`` (its step
    index); ``on[p, start]``, ``d[p, start] = 0``; for every free cell ``c`` but the destination and
    every action ``a``: ``on[p, c] and x[o(p, c), a]`` implies ``on[p, next(c, a)]`` and
    ``d[p, next] = d[p, c] + 1`` -- or is forbidden when the move fails. The walk of a deterministic
    policy in a functional graph is unique; these constraints force it to be on, with its step
    indices, and a walk that cycles gets two indices at one cell, so it is infeasible: exactly the
    walks that reach the destination are allowed, and ``d[p, destination]`` is their length. The
    baffle maps' constraints are enforced by one literal each, passed as assumptions, so an
    infeasible answer comes with a subset of baffles that already admits no policy (the solver's
    core, then shrunk by deletion while the time allows: :attr:`OracleResult.core`).
Answers
    ``"feasible"``: the policy found (:class:`OraclePolicy`, an agent of
    :mod:`gradband.agents.interface`, which ``gradband certify`` can certify independently);
    ``"infeasible"``: no memoryless policy on this observation is immune, proved, with the core;
    ``"unknown"``: the time limit ended the search.

Install with ``pip install 'gradband[oracle]'`` (OR-Tools); without it :func:`immunity_oracle` is a
one-line :class:`~gradband.errors.ConfigError` saying so.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from gradband.attack.certify import enumerate_baffles
from gradband.attack.criteria import ValidationConfig
from gradband.attack.obstacle_set import reachable_batch
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import Cell, GridMap

__all__ = ["OracleConfig", "OraclePolicy", "OracleResult", "immunity_oracle"]

Status = Literal["feasible", "infeasible", "unknown"]

#: Most maps (clean + baffles) x cells the encoding takes (10 x 10 with L = 3: about 44,000).
MAX_CELLS = 1_000_000


@dataclass(frozen=True)
class OracleConfig:
    """Settings of :func:`immunity_oracle`."""

    max_length: int = 2
    """L: every non-blocking straight baffle of 1 .. L cells must be survived."""
    validation: ValidationConfig = ValidationConfig()
    """The success rule: eps (epsilon_factor x T_clean, or an absolute epsilon); greedy only."""
    clean_ratio: float | None = 1.25
    """The clean walk must reach the destination within this many times the BFS length (None: within T_max)."""
    max_seconds: float = 60.0
    """Time limit of the search (the core's shrinking gets what is left of it)."""
    workers: int = 1
    """CP-SAT search workers (threads)."""
    seed: int = 0
    """CP-SAT's random seed."""
    shrink_core: bool = True
    """Shrink an infeasible core by deletion (each step one solve) within the time left."""
    core_seconds: float = 10.0
    """Most seconds the core's extraction and shrinking may take after the answer (within max_seconds)."""
    lazy_share: float = 0.25
    """Share of max_seconds the lazy search may take before every baffle map is added at once."""

    def __post_init__(self) -> None:
        if isinstance(self.max_length, bool) or not isinstance(self.max_length, int) or self.max_length < 1:
            raise ConfigError(f"max_length must be an integer >= 1, got {self.max_length!r}")
        if not isinstance(self.validation, ValidationConfig):
            raise ConfigError("validation must be a ValidationConfig")
        if not self.validation.greedy:
            raise ConfigError("the oracle decides deterministic (greedy) policies: validation.greedy must be true")
        if self.clean_ratio is not None and not (
            isinstance(self.clean_ratio, (int, float)) and math.isfinite(self.clean_ratio) and self.clean_ratio >= 1
        ):
            raise ConfigError(f"clean_ratio must be None or a finite number >= 1, got {self.clean_ratio!r}")
        if not (
            isinstance(self.max_seconds, (int, float)) and self.max_seconds > 0 and math.isfinite(self.max_seconds)
        ):
            raise ConfigError(f"max_seconds must be a positive number, got {self.max_seconds!r}")
        if not (isinstance(self.core_seconds, (int, float)) and self.core_seconds > 0):
            raise ConfigError(f"core_seconds must be a positive number, got {self.core_seconds!r}")
        if not (isinstance(self.lazy_share, (int, float)) and 0.0 <= self.lazy_share <= 1.0):
            raise ConfigError(f"lazy_share must be a number in [0, 1], got {self.lazy_share!r}")
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or not 1 <= self.workers <= 64:
            raise ConfigError(f"workers must be an integer in 1..64, got {self.workers!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not 0 <= self.seed < 2**31:
            raise ConfigError(f"seed must be an integer in 0..2^31 - 1, got {self.seed!r}")


class OraclePolicy:
    """The policy the oracle found: a table from observation vectors to actions (an agent).

    ``predict`` looks each observation up (its bytes, in the environment's dtype); an observation
    the table has not seen -- one the clean map and its baffles of 1 .. L cells never show -- gets
    ``default`` (0). No values: CDG cannot read it; ``gradband certify`` and validation can.
    """

    def __init__(self, env_config: EnvConfig, table: dict[bytes, int], dtype: Any, default: int = 0) -> None:
        self._env_config = env_config
        self.table = dict(table)
        self._dtype = np.dtype(dtype)
        self.default = int(default)

    @property
    def env_config(self) -> EnvConfig:
        return self._env_config

    def predict(self, obs: NDArray[Any], deterministic: bool = True) -> NDArray[np.int64]:
        rows = np.ascontiguousarray(np.asarray(obs).reshape(len(obs), -1), dtype=self._dtype)
        return np.array([self.table.get(r.tobytes(), self.default) for r in rows], dtype=np.int64)

    def observations(self) -> tuple[NDArray[Any], NDArray[np.int64]]:
        """The table as arrays: observations (n, obs_dim) in the environment's dtype and their moves (n,)."""
        keys = list(self.table)
        obs = np.stack([np.frombuffer(k, dtype=self._dtype) for k in keys]) if keys else np.zeros((0, 0), self._dtype)
        return obs, np.array([self.table[k] for k in keys], dtype=np.int64)

    def __repr__(self) -> str:
        return f"OraclePolicy({self._env_config.observation}, {len(self.table)} observations)"


@dataclass(frozen=True)
class OracleResult:
    """What :func:`immunity_oracle` decided for one map."""

    status: Status
    max_length: int
    observation: str
    n_baffles: int
    """Non-blocking baffles of 1 .. L cells (the maps besides the clean one)."""
    n_blocking: int
    """Blocking baffles left out."""
    n_observations: int
    """Distinct observations, one action variable set each."""
    seconds: float
    """Wall time, the core's extraction included."""
    decide_seconds: float
    """Wall time until the answer was known (NaN: unknown)."""
    policy: OraclePolicy | None
    """The immune policy (feasible only)."""
    clean_steps: int | None
    """Its clean walk's length (feasible only)."""
    core: tuple[tuple[Cell, ...], ...]
    """Infeasible: baffles (their cells) that together admit no policy; () otherwise."""
    core_minimal: bool
    """Whether the core was shrunk until no single baffle can be dropped (within the time limit)."""

    def to_row(self) -> dict[str, Any]:
        return {
            "status": self.status,
            "max_length": self.max_length,
            "observation": self.observation,
            "n_baffles": self.n_baffles,
            "n_blocking": self.n_blocking,
            "n_observations": self.n_observations,
            "seconds": self.seconds,
            "decide_seconds": self.decide_seconds,
            "clean_steps": self.clean_steps,
            "core_size": len(self.core),
            "core_minimal": self.core_minimal,
            "core": ";".join("|".join(f"{x}:{y}" for x, y in cells) for cells in self.core),
        }


def _require_ortools() -> Any:
    try:
        from ortools.sat.python import cp_model
    except ImportError:
        raise ConfigError("the immunity oracle needs OR-Tools: pip install 'gradband[oracle]'") from None
    return cp_model


def _perturbed_maps(
    gm: GridMap, max_length: int, connectivity: int
) -> tuple[list[GridMap], list[tuple[Cell, ...]], int]:
    """The clean map, then every non-blocking baffle map; the baffles' cells; the blocking count."""
    baffles = enumerate_baffles(gm, max_length)
    n = len(baffles)
    if n == 0:
        return [gm], [], 0
    masks = baffles.masks(np.arange(n), gm.shape)
    grids = masks | gm.obstacles[None]
    open_ = reachable_batch(~grids, gm.start, gm.goal, connectivity)
    maps = [gm]
    cells: list[tuple[Cell, ...]] = []
    for i in np.flatnonzero(open_):
        maps.append(GridMap(grids[i], gm.start, gm.goal, name=f"{gm.name or 'map'}+baffle{i}"))
        cells.append(baffles.cells(int(i)))
    return maps, cells, int(n - open_.sum())


def _transitions(maps: Sequence[GridMap], env: EnvConfig) -> tuple[NDArray[Any], NDArray[np.int64]]:
    """Observations (P, HW, obs_dim) at every cell of every map, and successors (P, HW, A): the
    cell each action leads to, -1 where the move fails (into an obstacle, off the map, or an
    episode ended without reaching the destination)."""
    from gradband.world.vec_env import VecGridEnv

    h, w = maps[0].shape
    hw = h * w
    venv = VecGridEnv(list(maps), hw, env, rewards=False)
    cells = np.tile(np.arange(hw, dtype=np.int64), len(maps))
    venv.cell[:] = cells
    venv.steps[:] = 0
    obs = venv.observe().copy().reshape(len(maps), hw, -1)
    goal = np.array([gm.goal[1] * w + gm.goal[0] for gm in maps], dtype=np.int64)
    nxt = np.empty((len(maps), hw, env.n_actions), dtype=np.int64)
    for a in range(env.n_actions):
        venv.cell[:] = cells
        venv.steps[:] = 0
        res = venv.step(np.full(venv.num_envs, a, dtype=np.int64))
        dest = res.final_cell.copy().reshape(len(maps), hw)
        ended = (res.terminated | res.truncated).reshape(len(maps), hw)
        reached = res.reached.reshape(len(maps), hw)
        fail = (dest == cells.reshape(len(maps), hw)) | (ended & ~reached)
        dest[fail] = -1
        dest[reached] = goal[:, None].repeat(hw, axis=1)[reached]
        nxt[:, :, a] = dest
    return obs, nxt


def _distances(nxt: NDArray[np.int64], source: int, reverse: bool) -> NDArray[np.int64]:
    """Shortest move counts from ``source`` (or, ``reverse``, to it) over the successor table
    ``nxt`` (HW, A) of one map; -1 where unreachable."""
    hw = nxt.shape[0]
    dist = np.full(hw, -1, dtype=np.int64)
    dist[source] = 0
    if reverse:
        preds: list[list[int]] = [[] for _ in range(hw)]
        for c, n in zip(*np.nonzero(nxt >= 0), strict=True):
            preds[int(nxt[c, n])].append(int(c))
    frontier = [source]
    while frontier:
        nxt_frontier = []
        for c in frontier:
            around = preds[c] if reverse else [int(v) for v in nxt[c] if v >= 0]
            for v in around:
                if dist[v] < 0:
                    dist[v] = dist[c] + 1
                    nxt_frontier.append(v)
        frontier = nxt_frontier
    return dist


@dataclass
class _Problem:
    """Everything the encoding of one map needs, computed once."""

    maps: list[GridMap]
    baffle_cells: list[tuple[Cell, ...]]
    n_blocking: int
    obs_id: NDArray[np.int64]
    keys: NDArray[Any]
    dtype: Any
    nxt: NDArray[np.int64]
    bound: NDArray[np.int64]
    """Most steps each map's walk may take (clean: the clean bound; baffles: eps of that bound)."""
    fails_everywhere: NDArray[np.bool_]
    """(observations, actions): the action fails at every free cell showing the observation."""
    start: int
    goal: int
    n_act: int


def _walk(problem: _Problem, table: NDArray[np.int64], maps: NDArray[np.int64]) -> NDArray[np.int64]:
    """Steps the policy ``table`` (action per observation id) takes to the destination on each of
    ``maps`` (indices), -1 where it fails within the map's bound; all maps at once."""
    cell = np.full(len(maps), problem.start, dtype=np.int64)
    steps = np.full(len(maps), -1, dtype=np.int64)
    alive = np.ones(len(maps), dtype=np.bool_)
    bound = problem.bound[maps]
    for t in range(int(bound.max(initial=0)) + 1):
        at_goal = alive & (cell == problem.goal)
        steps[at_goal] = t
        alive &= ~at_goal & (t < bound)
        if not alive.any():
            break
        idx = np.flatnonzero(alive)
        a = table[problem.obs_id[maps[idx], cell[idx]]]
        n = problem.nxt[maps[idx], cell[idx], a]
        alive[idx[n < 0]] = False
        cell[idx] = np.where(n < 0, cell[idx], n)
    return steps


class _Encoding:
    """The CP-SAT model, maps added on demand (module docstring, "Encoding")."""

    def __init__(self, problem: _Problem, cfg: OracleConfig, cp_model: Any) -> None:
        self.pb, self.cfg, self.cp = problem, cfg, cp_model
        self.model = cp_model.CpModel()
        self.x: dict[int, list[Any]] = {}
        self.steps: dict[int, Any] = {}
        self.enforce: dict[int, Any] = {}

    def action_vars(self, o: int) -> list[Any]:
        if o not in self.x:
            self.x[o] = [self.model.NewBoolVar(f"x{o}_{a}") for a in range(self.pb.n_act)]
            self.model.AddExactlyOne(self.x[o])
            fails = self.pb.fails_everywhere[o]
            if not fails.all():  # an action that fails wherever o is seen is never taken on a walk
                for a in np.flatnonzero(fails).tolist():
                    self.model.Add(self.x[o][a] == 0)
        return self.x[o]

    def hint(self, table: NDArray[np.int64]) -> None:
        """Start the next search from the policy ``table`` (CP-SAT solution hints)."""
        self.model.ClearHints()
        for o, lits in self.x.items():
            for a, lit in enumerate(lits):
                self.model.AddHint(lit, int(table[o]) == a)

    def policy(self, solver: Any) -> NDArray[np.int64]:
        table = np.zeros(len(self.pb.keys), dtype=np.int64)
        for o, lits in self.x.items():
            table[o] = next(k for k, lit in enumerate(lits) if solver.BooleanValue(lit))
        return table

    def add(self, p: int, assumption: bool = False) -> None:
        """Map ``p``'s walk constraints (with an enforcement literal when ``assumption``)."""
        pb, model = self.pb, self.model
        lits: list[Any] = []
        if assumption:
            self.enforce[p] = model.NewBoolVar(f"e{p}")
            lits = [self.enforce[p]]
        nxt = pb.nxt[p]
        ds = _distances(nxt, pb.start, reverse=False)
        dg = _distances(nxt, pb.goal, reverse=True)
        ub = int(pb.bound[p])
        possible = (ds >= 0) & (dg >= 0) & (ds + dg <= ub)
        on = {int(c): model.NewBoolVar(f"on{p}_{c}") for c in np.flatnonzero(possible)}
        d = {c: model.NewIntVar(int(ds[c]), ub - int(dg[c]), f"d{p}_{c}") for c in on}
        if pb.start not in on:  # no walk fits the bound at all
            model.AddBoolOr([]).OnlyEnforceIf(lits)
            self.steps[p] = None
            return
        model.Add(on[pb.start] == 1).OnlyEnforceIf(lits)
        model.Add(d[pb.start] == 0).OnlyEnforceIf(lits)
        for c in on:
            if c == pb.goal:
                continue
            xo = self.action_vars(int(pb.obs_id[p, c]))
            for a in range(pb.n_act):
                n = int(nxt[c, a])
                if n < 0 or n not in on:  # the move fails, or leads where no walk fits the bound
                    model.AddBoolOr([on[c].Not(), xo[a].Not()]).OnlyEnforceIf(lits)
                else:
                    model.AddImplication(on[c], on[n]).OnlyEnforceIf([xo[a], *lits])
                    model.Add(d[n] == d[c] + 1).OnlyEnforceIf([on[c], xo[a], *lits])
        self.steps[p] = d[pb.goal]
        if p == 0:
            return
        vc, clean = self.cfg.validation, self.steps[0]
        if vc.epsilon is None:  # T <= f x T_clean, f as an exact fraction
            f = Fraction(vc.epsilon_factor).limit_denominator(10**6)
            model.Add(f.denominator * d[pb.goal] <= f.numerator * clean).OnlyEnforceIf(lits)

    def solve(self, seconds: float, assumptions: Sequence[int] | None = None) -> tuple[int, Any]:
        model = self.model
        model.ClearAssumptions()
        if assumptions is not None:
            model.AddAssumptions([self.enforce[p] for p in assumptions])
        solver = self.cp.CpSolver()
        solver.parameters.num_search_workers = self.cfg.workers
        solver.parameters.random_seed = self.cfg.seed
        solver.parameters.max_time_in_seconds = max(0.01, seconds)
        return solver.Solve(model), solver


def _problem(gm: GridMap, env: EnvConfig, cfg: OracleConfig, shortest: int) -> _Problem:
    maps, baffle_cells, n_blocking = _perturbed_maps(gm, cfg.max_length, env.connectivity)
    h, w = gm.shape
    hw = h * w
    if len(maps) * hw > MAX_CELLS:
        raise ConfigError(
            f"{len(maps):,} maps x {hw:,} cells is more than the oracle's limit of {MAX_CELLS:,}: a smaller map or L"
        )
    obs, nxt = _transitions(maps, env)
    flat = np.ascontiguousarray(obs.reshape(len(maps) * hw, -1))
    keys, inverse = np.unique(flat.view(np.dtype((np.void, flat.dtype.itemsize * flat.shape[1]))), return_inverse=True)
    t_max = env.t_max(h, w)
    clean_bound = t_max if cfg.clean_ratio is None else min(t_max, math.floor(cfg.clean_ratio * shortest + 1e-9))
    vc = cfg.validation
    if vc.epsilon is not None:
        baffle_bound = min(t_max, math.floor(vc.epsilon))
    else:
        baffle_bound = min(t_max, math.floor(vc.epsilon_factor * clean_bound + 1e-9))
    bound = np.full(len(maps), baffle_bound, dtype=np.int64)
    bound[0] = clean_bound
    free = ~np.stack([m.obstacles.reshape(-1) for m in maps])
    occ = inverse.reshape(len(maps), hw)[free]
    failing = nxt[free] < 0
    n_occ = np.bincount(occ, minlength=len(keys))
    n_fail = np.stack([np.bincount(occ, weights=failing[:, a], minlength=len(keys)) for a in range(env.n_actions)], 1)
    return _Problem(
        fails_everywhere=(n_fail >= n_occ[:, None]) & (n_occ[:, None] > 0),
        maps=maps,
        baffle_cells=baffle_cells,
        n_blocking=n_blocking,
        obs_id=inverse.reshape(len(maps), hw).astype(np.int64),
        keys=keys,
        dtype=flat.dtype,
        nxt=nxt,
        bound=bound,
        start=gm.start[1] * w + gm.start[0],
        goal=gm.goal[1] * w + gm.goal[0],
        n_act=env.n_actions,
    )


def immunity_oracle(
    gm: GridMap, env_config: EnvConfig | None = None, config: OracleConfig | None = None
) -> OracleResult:
    """Decide whether any memoryless policy on ``env_config``'s observation is immune on ``gm``
    against every non-blocking straight baffle of 1 .. ``config.max_length`` cells (module docstring).

    Two phases. *Lazy* (counterexample-guided; at most ``lazy_share`` of the time and half the
    baffles): solve with the maps added so far, walk the policy found on every baffle map (one
    vectorised walk), add the baffles it fails on (at most 16 a round, the next search started
    from that policy), until a policy passes all of them (feasible) or the maps added so far admit
    none (infeasible: those maps, shrunk, are the core); this proves infeasibility fast, where a
    few baffles already conflict. *Full*: every baffle map at once, started from the last lazy
    policy; this finds the policies of the local view, where most baffles matter. Every answer is
    exact; only the time limit can leave it unknown. An action that fails wherever its
    observation is seen is excluded up front (it can only be taken off every walk).

    Raises:
        ConfigError: OR-Tools missing, ``max_length`` longer than the map, a destination the start
            cannot reach, or a problem too large (:data:`MAX_CELLS`).
    """
    cp_model = _require_ortools()
    t0 = time.perf_counter()
    env = env_config if env_config is not None else EnvConfig()
    cfg = config if config is not None else OracleConfig()
    if not isinstance(gm, GridMap):
        raise ConfigError(f"immunity_oracle needs a GridMap, got {type(gm).__name__}")
    h, w = gm.shape
    if cfg.max_length > max(h, w):
        raise ConfigError(f"max_length {cfg.max_length} is longer than the {w} x {h} map")
    shortest = gm.shortest_path_length(env.connectivity)
    if shortest < 0:
        raise ConfigError(f"{gm.name or 'the map'}: the destination cannot be reached from the start")
    pb = _problem(gm, env, cfg, shortest)
    baffles = np.arange(1, len(pb.maps), dtype=np.int64)

    def left() -> float:
        return cfg.max_seconds - (time.perf_counter() - t0)

    def solution(enc: _Encoding, solver: Any) -> tuple[NDArray[np.int64], int, NDArray[np.int64]]:
        """The solver's policy table, its clean steps, and the baffle maps it fails on (walked);
        a clean walk that is not the model's is a bug of the encoding, never an answer."""
        table = enc.policy(solver)
        t_clean = int(solver.Value(enc.steps[0]))
        if _walk(pb, table, np.zeros(1, dtype=np.int64))[0] != t_clean:
            raise AssertionError("immunity_oracle: the model's clean walk is not the policy's")
        walked = _walk(pb, table, baffles)
        ok = walked >= 0
        if cfg.validation.epsilon is None:
            ok &= walked <= cfg.validation.epsilon_factor * t_clean + 1e-9
        return table, t_clean, baffles[~ok]

    def agent(enc: _Encoding, table: NDArray[np.int64]) -> OraclePolicy:
        return OraclePolicy(env, {pb.keys[o].tobytes(): int(table[o]) for o in enc.x}, pb.dtype)

    def core_clock(total_left: Any) -> Any:
        """Seconds left for the core: at most core_seconds from now, within max_seconds."""
        until = time.perf_counter() + cfg.core_seconds
        return lambda: min(total_left(), until - time.perf_counter())

    status: Status = "unknown"
    policy, clean_steps = None, None
    core: tuple[tuple[Cell, ...], ...] = ()
    minimal = False
    decided = math.nan
    table: NDArray[np.int64] | None = None
    # Phase 1, lazy: the maps the policies found so far fail on, 16 a round, each search started
    # from the last policy; quick to prove "infeasible" (a few baffles suffice), slow when most
    # baffles end up added, so it gets at most lazy_share of the time and half the baffles.
    enc = _Encoding(pb, cfg, cp_model)
    enc.add(0)
    added: list[int] = []
    lazy_end = time.perf_counter() + cfg.lazy_share * cfg.max_seconds
    while left() > 0 and len(added) <= len(baffles) // 2:
        code, solver = enc.solve(min(left(), max(0.05, lazy_end - time.perf_counter())))
        if code == cp_model.INFEASIBLE:
            status, decided = "infeasible", time.perf_counter() - t0
            idx, minimal = _core(pb, cfg, cp_model, added, core_clock(left))
            core = tuple(pb.baffle_cells[p - 1] for p in idx)
            break
        if code not in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            break
        table, t_clean, failing = solution(enc, solver)
        if not len(failing):
            status, decided = "feasible", time.perf_counter() - t0
            policy, clean_steps = agent(enc, table), t_clean
            break
        for p in failing[:16].tolist():
            enc.add(int(p))
            added.append(int(p))
        enc.hint(table)
        if time.perf_counter() >= lazy_end:
            break
    if status == "unknown" and left() > 0:
        # Phase 2, every baffle map at once, from the last lazy policy.
        enc = _Encoding(pb, cfg, cp_model)
        for p in range(len(pb.maps)):
            enc.add(p)
        if table is not None:
            enc.hint(table)
        code, solver = enc.solve(left())
        if code == cp_model.INFEASIBLE:
            status, decided = "infeasible", time.perf_counter() - t0
            idx, minimal = _core(pb, cfg, cp_model, baffles.tolist(), core_clock(left))
            core = tuple(pb.baffle_cells[p - 1] for p in idx)
        elif code in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            table, t_clean, failing = solution(enc, solver)
            if len(failing):  # the encoding and the walk disagree: a bug, never an answer
                raise AssertionError("immunity_oracle: a policy of the full model fails a baffle map")
            status, decided = "feasible", time.perf_counter() - t0
            policy, clean_steps = agent(enc, table), t_clean
    return OracleResult(
        status=status,
        max_length=cfg.max_length,
        observation=env.observation,
        n_baffles=len(pb.maps) - 1,
        n_blocking=pb.n_blocking,
        n_observations=len(enc.x),
        seconds=time.perf_counter() - t0,
        decide_seconds=decided,
        policy=policy,
        clean_steps=clean_steps,
        core=core,
        core_minimal=minimal,
    )


def _core(pb: _Problem, cfg: OracleConfig, cp_model: Any, added: list[int], left: Any) -> tuple[list[int], bool]:
    """A conflicting subset of the baffle maps ``added`` (with the clean map): the solver's
    sufficient assumptions, then (``shrink_core``) deletion of one baffle at a time while the rest
    stays infeasible, within the time left (the core is then minimal: no single baffle can go)."""
    enc = _Encoding(pb, cfg, cp_model)
    enc.add(0)
    for p in added:
        enc.add(p, assumption=True)
    code, solver = enc.solve(left(), added)
    if code != cp_model.INFEASIBLE:  # out of time: the lazily added set itself is a core
        return sorted(added), False
    index = {lit.Index(): p for p, lit in enc.enforce.items()}
    kept = sorted(index[i] for i in solver.SufficientAssumptionsForInfeasibility() if i in index)
    if not cfg.shrink_core:
        return kept, False
    i = 0
    while i < len(kept):
        if left() <= 0.05:
            return kept, False
        trial = kept[:i] + kept[i + 1 :]
        code, _ = enc.solve(left(), trial)
        if code == cp_model.INFEASIBLE:
            kept = trial
        elif code in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            i += 1
        else:
            return kept, False
    return kept, True
