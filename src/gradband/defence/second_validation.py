"""The second validation (paper Section 4.3): attack ``agent_new`` and score every example with F_attack.

The paper attacks ``agent_new`` with the remaining examples of ``V`` and counts those with
``F_attack = 0`` (immune). Here every example of ``V`` of every retrained map is rolled out
(each record says whether it was trained on, is in the train or test split, and counts as
"remaining"; :mod:`gradband.defence.split`), plus, beyond the paper, a *second round*: CDG run
again on ``agent_new``'s own value map (:func:`gradband.agents.evaluate.value_map`,
:func:`gradband.attack.cdg.generate_examples`), its valid examples attacking ``agent_new``.
The clean maps are rolled out too (retention, ``eps`` of ``"self"``). All of it -- clean maps,
every example of ``V``, every second-round example, all maps -- is one vectorised
:func:`gradband.agents.evaluate.rollout` call.

``eps`` of ``F_attack`` after training (``DefenceConfig.epsilon_reference``; the paper does not
say which agent's "normal time" applies after retraining):

``"clean"`` (default)
    the clean agent's threshold, ``epsilon_factor x T_clean`` with ``T_clean`` the *clean*
    agent's greedy time on the clean map (as :func:`gradband.attack.validation.validate` sets it
    for the first validation): an example is immunised when the new agent arrives within the
    same "normal time" that defined the attack's success.
``"self"``
    validation's rule applied to ``agent_new`` (its own greedy time on the clean map).

``ValidationConfig.epsilon`` gives an absolute threshold in steps for every map instead.

:func:`judge_examples` (ours) applies the same rules to any list of obstacle sets on one map --
another attack's examples, a certification set -- so a defended agent can be judged on examples
that no CDG run produced.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from gradband.agents.evaluate import Rollouts, rollout, value_map
from gradband.agents.interface import Agent
from gradband.attack.cdg import CDGResult, generate_examples
from gradband.attack.criteria import f_attack_batch
from gradband.attack.obstacle_set import AdversarialExample, ExampleClass, reachable_batch
from gradband.attack.validation import ValidationResult
from gradband.defence.config import DefenceConfig
from gradband.defence.records import ExampleImmunity
from gradband.defence.split import MapPlan
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import Cell, GridMap

__all__ = [
    "ExampleSetImmunity",
    "JudgedExample",
    "SecondValidation",
    "epsilon_after",
    "judge_examples",
    "second_round_examples",
    "second_validation",
]


@dataclass(frozen=True, eq=False)
class SecondValidation:
    """``agent_new`` on the clean maps, on ``V`` and on the second-round examples."""

    clean_t_total: NDArray[np.int32]
    """(n,) agent_new's greedy T_total on each clean map."""
    clean_reached: NDArray[np.bool_]
    """(n,) whether agent_new reached the destination of each clean map."""
    epsilon_new: NDArray[np.float64]
    """(n,) eps used against agent_new (:func:`epsilon_after`)."""
    examples: tuple[ExampleImmunity, ...]
    """Every example of V of every retrained map (maps in trainer order), then the second-round ones."""
    valid_by_map: dict[int, list[ExampleImmunity]]
    """Per map (all of them), its records of V."""
    second_by_map: dict[int, list[ExampleImmunity]]
    """Per map (all of them), its second-round records."""
    second_generated: dict[int, int]
    """Per retrained map, how many examples the second round's CDG generated (all classes); absent without a second round."""


@dataclass(frozen=True)
class _Row:
    """One example row of the rollout batch and what its record will say."""

    map_id: int
    example_id: str
    example: AdversarialExample
    digest: str
    split: Literal["train", "test", "second"]
    trained: bool
    remaining: bool
    f_attack_clean: float | None


def second_round_examples(
    model: Agent, maps: Sequence[GridMap], active: Sequence[int], env: EnvConfig, config: DefenceConfig
) -> dict[int, CDGResult]:
    """CDG on agent_new's own value map of each retrained map (``active``; network ``m`` for ``maps[m]``)."""
    if not config.second_round or not active:
        return {}
    unshaped = config.cdg is None or config.cdg.value == "unshaped"  # the value map the first round read
    vm = value_map(model, [maps[m] for m in active], env, net=np.asarray(active), unshaped=unshaped)
    return {
        m: generate_examples(maps[m], vm[k], config.cdg, connectivity=env.connectivity) for k, m in enumerate(active)
    }


def epsilon_after(
    config: DefenceConfig, validation: ValidationResult, t_clean_new: NDArray[np.integer]
) -> NDArray[np.float64]:
    """eps of each map against agent_new: the first validation's (``"clean"``) or the rule on ``t_clean_new`` (module docstring)."""
    vc = config.validation
    if vc.epsilon is None and config.epsilon_reference == "clean":
        return np.array([s.epsilon for s in validation.maps], dtype=np.float64)
    return vc.thresholds(t_clean_new)


def _example_rows(plans: Sequence[MapPlan], active: Sequence[int], second: dict[int, CDGResult]) -> list[_Row]:
    """The example rows of the batch: V of every retrained map, then every valid second-round example."""
    rows: list[_Row] = []
    for m in active:
        p = plans[m]
        for v in p.valid:
            trained = v.digest in p.trained_digests
            split = "test" if v.digest in p.test else "train"
            rows.append(_Row(m, v.example_id, v.example, v.digest, split, trained, not trained, v.f_attack_clean))
    for m in active:
        for ex in second[m].valid if m in second else ():
            eid = f"{ex.kind}_{ex.index:02d}"  # CDG gives one example per row / column: unique
            rows.append(_Row(m, eid, ex, ex.grid_map().digest(), "second", False, False, None))
    return rows


def _f_attack(
    ro: Rollouts, maps: Sequence[GridMap], row_map: NDArray[np.int64], eps: NDArray[np.float64], config: DefenceConfig
) -> NDArray[np.float64]:
    """F_attack of every rollout row, against its map's destination and eps."""
    vc = config.validation
    f_all = np.empty(len(row_map), dtype=np.float64)
    for m, gm in enumerate(maps):
        rows = np.flatnonzero(row_map == m)
        f_all[rows] = f_attack_batch(
            ro.final_position[rows], np.asarray(gm.goal), ro.total_time[rows], float(eps[m]), vc.w1, vc.w2
        )
    return f_all


def second_validation(
    model: Agent,
    maps: Sequence[GridMap],
    plans: Sequence[MapPlan],
    active: Sequence[int],
    env: EnvConfig,
    config: DefenceConfig,
    validation: ValidationResult,
) -> SecondValidation:
    """Roll agent_new (``model``, network ``m`` for ``maps[m]``) out on everything, in one call, and record it.

    Args:
        model: agent_new, one network per map.
        maps: the clean maps.
        plans: per map, V, its split and what was trained on.
        active: the retrained maps (trainer order); only their examples are rolled out.
        env: the environment.
        config: the defence (eps rule, F_attack weights, second round and its CDG settings).
        validation: the first validation (the clean agent's eps).
    """
    n = len(maps)
    second = second_round_examples(model, maps, active, env, config)
    rows = _example_rows(plans, active, second)
    # One batch: the n clean maps first (row m is maps[m]), then the example rows.
    batch = list(maps) + [r.example.grid_map() for r in rows]
    row_map = np.asarray(list(range(n)) + [r.map_id for r in rows], dtype=np.int64)
    ro = rollout(model, batch, env, net=row_map)
    eps_new = epsilon_after(config, validation, ro.total_time[:n])
    f_all = _f_attack(ro, maps, row_map, eps_new, config)

    records: list[ExampleImmunity] = []
    valid_by_map: dict[int, list[ExampleImmunity]] = {m: [] for m in range(n)}
    second_by_map: dict[int, list[ExampleImmunity]] = {m: [] for m in range(n)}
    for k, r in enumerate(rows):
        b = n + k
        fx, fy = (int(c) for c in ro.final_position[b])
        rec = ExampleImmunity(
            map_id=r.map_id,
            map_name=maps[r.map_id].name,
            example_id=r.example_id,
            kind=r.example.kind,
            index=r.example.index,
            cells=tuple(r.example.cells),
            digest=r.digest,
            split=r.split,
            trained=r.trained,
            remaining=r.remaining,
            f_attack_clean=r.f_attack_clean,
            epsilon=float(eps_new[r.map_id]),
            t_total=int(ro.total_time[b]),
            actual=(fx, fy),
            reached=bool(ro.reached[b]),
            f_attack=float(f_all[b]),
        )
        records.append(rec)
        (second_by_map if r.split == "second" else valid_by_map)[r.map_id].append(rec)
    return SecondValidation(
        clean_t_total=ro.total_time[:n],
        clean_reached=ro.reached[:n],
        epsilon_new=eps_new,
        examples=tuple(records),
        valid_by_map=valid_by_map,
        second_by_map=second_by_map,
        second_generated={m: len(res.examples) for m, res in second.items()},
    )


# ---------------------------------------------------------------------------------------------
# Judging on any example set (ours, beyond the paper)
# ---------------------------------------------------------------------------------------------
ObstacleSet = AdversarialExample | Iterable[Cell]
"""An example for :func:`judge_examples`: an :class:`AdversarialExample` or the cells ``(x, y)`` it adds."""


@dataclass(frozen=True, eq=False)
class JudgedExample:
    """One obstacle set of :func:`judge_examples`, rolled out (when valid) with the judged agent."""

    cells: tuple[Cell, ...]
    """The added cells (already-blocked cells dropped), in row-major order."""
    category: ExampleClass
    """``"empty"`` (adds nothing), ``"blocking"`` (cuts the start off: not a dominant example) or ``"valid"``."""
    f_attack_clean: float | None
    """F_attack against the clean agent (None: no clean agent given, or not valid)."""
    t_total: int | None
    """The judged agent's T_total (None: not valid, so not rolled out)."""
    actual: tuple[int, int] | None
    reached: bool | None
    f_attack: float | None
    """F_attack against the judged agent (None: not valid)."""

    @property
    def judged(self) -> bool:
        """Counts in the precision: valid and, with a clean agent, an attack on it (``F_attack > 0``: in its ``V``)."""
        return self.category == "valid" and (self.f_attack_clean is None or self.f_attack_clean > 0)

    @property
    def immune(self) -> bool:
        """Judged and ``F_attack = 0`` against the judged agent."""
        return self.judged and self.f_attack == 0.0


@dataclass(frozen=True, eq=False)
class ExampleSetImmunity:
    """What :func:`judge_examples` returns: the agent's immune precision on one map's example set."""

    examples: tuple[JudgedExample, ...]
    """One record per obstacle set, in the order given."""
    epsilon: float
    """eps of F_attack against the judged agent (the second validation's rule)."""
    epsilon_clean: float | None
    """eps of F_attack against the clean agent (the first validation's rule; None without one)."""
    t_clean: int
    """The judged agent's greedy T_total on the clean map."""
    retention: bool
    """The judged agent reaches the clean map's destination within ``path_ratio`` x its BFS length."""

    @property
    def n_examples(self) -> int:
        return len(self.examples)

    @property
    def n_valid(self) -> int:
        """Examples that add cells and leave a path."""
        return sum(e.category == "valid" for e in self.examples)

    @property
    def n_judged(self) -> int:
        """The precision's denominator ``N_success`` (:attr:`JudgedExample.judged`)."""
        return sum(e.judged for e in self.examples)

    @property
    def n_immune(self) -> int:
        """The precision's numerator ``I_success``."""
        return sum(e.immune for e in self.examples)

    @property
    def precision(self) -> float:
        """Immune precision ``I_success / N_success`` (NaN when nothing is judged)."""
        return self.n_immune / self.n_judged if self.n_judged else math.nan


def _example_grids(
    gm: GridMap, examples: Sequence[ObstacleSet], connectivity: int
) -> list[tuple[tuple[Cell, ...], ExampleClass, NDArray[np.bool_]]]:
    """Each obstacle set's added cells, class and obstacle grid (cells checked as :func:`gradband.attack.baselines.baffle_example` checks them)."""
    out = []
    grids = []
    for j, ex in enumerate(examples):
        if isinstance(ex, AdversarialExample):
            if ex.base is not gm and ex.base != gm:
                raise ConfigError(f"example {j} ({ex.kind} {ex.index}) was built on another map")
            raw: Iterable[Cell] = ex.cells
        else:
            raw = ex
        cells = set()
        for c in raw:
            x, y = (int(v) for v in c)
            if not (0 <= x < gm.width and 0 <= y < gm.height):
                raise ConfigError(f"example {j}: cell {(x, y)} outside the {gm.width} x {gm.height} map")
            if (x, y) in (gm.start, gm.goal):
                raise ConfigError(f"example {j}: an obstacle may not cover the start or the destination, got {(x, y)}")
            if not gm.obstacles[y, x]:
                cells.add((x, y))
        added = tuple(sorted(cells, key=lambda c: (c[1], c[0])))
        grid = gm.obstacles.copy()
        for x, y in added:
            grid[y, x] = True
        out.append(added)
        grids.append(grid)
    reach = reachable_batch(~np.asarray(grids, dtype=np.bool_).reshape(-1, *gm.shape), gm.start, gm.goal, connectivity)
    return [
        (added, "empty" if not added else ("valid" if reach[j] else "blocking"), grids[j])
        for j, added in enumerate(out)
    ]


def judge_examples(
    agent: Agent,
    gm: GridMap,
    examples: Sequence[ObstacleSet],
    env: EnvConfig | None = None,
    config: DefenceConfig | None = None,
    *,
    net: int = 0,
    clean: Agent | None = None,
    clean_net: int = 0,
    path_ratio: float | None = None,
) -> ExampleSetImmunity:
    """Immune precision of ``agent`` on map ``gm`` against an arbitrary example set, by the second validation's rules.

    Each obstacle set is added to the clean map ``gm`` (cells that are obstacles already are
    dropped; a cell off the map or on the start or the destination is a ConfigError) and
    classified as CDG classifies its examples: ``"empty"``, ``"blocking"`` (the start is cut off
    from the destination with ``env.connectivity`` moves: not a dominant example, not judged) or
    ``"valid"``. The valid ones are rolled out greedily with ``agent`` (network ``net``) and scored
    with ``F_attack`` (``config.validation``'s weights). Immune precision = examples with
    ``F_attack = 0`` / examples judged, where *judged* means valid and, when the ``clean`` agent
    is given, an attack on it (``F_attack > 0`` against the clean agent, as ``V`` is defined by
    the first validation); without ``clean`` every valid example is judged (the caller vouches
    that they are attacks).

    eps (:func:`epsilon_after`'s rule): ``config.validation.epsilon`` when set; else
    ``epsilon_factor x T_clean``, with ``T_clean`` the clean agent's greedy time on ``gm`` when
    ``config.epsilon_reference`` is ``"clean"`` (default; ``clean`` is then required) or
    ``agent``'s own when ``"self"``. Against the clean agent eps is always the clean agent's.

    Args:
        agent: the (defended) agent.
        gm: the clean map.
        examples: the obstacle sets (:data:`ObstacleSet`), e.g. another attack's examples.
        env: the environment the agents were trained in (default ``EnvConfig()``).
        config: the defence's eps rule and weights (default ``DefenceConfig()``).
        net: ``agent``'s network for ``gm``.
        clean: the clean agent (defines eps under ``"clean"`` and which examples are attacks).
        clean_net: ``clean``'s network for ``gm``.
        path_ratio: retention's bar (default the ``TrainConfig`` default).
    """
    from gradband.agents.config import TrainConfig

    cfg = config if config is not None else DefenceConfig()
    env = env if env is not None else EnvConfig()
    vc = cfg.validation
    need_clean = vc.epsilon is None and cfg.epsilon_reference == "clean"
    if need_clean and clean is None:
        raise ConfigError("judge_examples: eps is the clean agent's (epsilon_reference 'clean'): pass clean=")
    built = _example_grids(gm, examples, env.connectivity)
    rolled = [j for j, (_, cat, _) in enumerate(built) if cat == "valid"]
    batch = [gm] + [GridMap(built[j][2], gm.start, gm.goal, name=f"{gm.name or 'map'}+judged{j}") for j in rolled]
    ro = rollout(agent, batch, env, net=np.full(len(batch), net, dtype=np.int64))
    eps_clean: float | None = None
    f_clean = None
    if clean is not None:
        rc = rollout(clean, batch, env, net=np.full(len(batch), clean_net, dtype=np.int64))
        eps_clean = float(vc.thresholds([int(rc.total_time[0])])[0])
        f_clean = f_attack_batch(rc.final_position, np.asarray(gm.goal), rc.total_time, eps_clean, vc.w1, vc.w2)
    if vc.epsilon is not None:
        eps = float(vc.epsilon)
    elif cfg.epsilon_reference == "clean":
        eps = float(eps_clean)  # type: ignore[arg-type]
    else:
        eps = float(vc.thresholds([int(ro.total_time[0])])[0])
    f_new = f_attack_batch(ro.final_position, np.asarray(gm.goal), ro.total_time, eps, vc.w1, vc.w2)
    where = {j: 1 + k for k, j in enumerate(rolled)}
    records = []
    for j, (cells, cat, _) in enumerate(built):
        b = where.get(j)
        if b is None:
            records.append(JudgedExample(cells, cat, None, None, None, None, None))
            continue
        fx, fy = (int(c) for c in ro.final_position[b])
        records.append(
            JudgedExample(
                cells,
                cat,
                None if f_clean is None else float(f_clean[b]),
                int(ro.total_time[b]),
                (fx, fy),
                bool(ro.reached[b]),
                float(f_new[b]),
            )
        )
    ratio = TrainConfig().path_ratio if path_ratio is None else path_ratio
    t0 = int(ro.total_time[0])
    retained = bool(ro.reached[0]) and t0 <= ratio * gm.shortest_path_length(env.connectivity)
    return ExampleSetImmunity(tuple(records), eps, eps_clean, t0, retained)
