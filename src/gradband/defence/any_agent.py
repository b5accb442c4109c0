"""The adversarial training module for any agent (ours): defending agents gradband did not train per map.

The paper's module (Section 4.3) retrains the attacked agent on adversarial examples and attacks
the new agent again. :mod:`gradband.defence.defend` does it for gradband's per-map networks, one
batched job over many maps. An agent of the field -- one network for all maps, a gradband
generalist or a Stable-Baselines3 model -- is one network: retraining it for one map changes it
on every map. :func:`defend_agent` therefore defends each map on its own copy of the agent and
judges each copy twice:

1. *first validation* (Algorithm 2, :func:`gradband.attack.validation.validate`): the clean
   agent against each map's examples gives the map's valid sample space ``V``; the split of
   ``V`` and what the method trains on are the per-map defence's (:func:`gradband.defence.defend.plan_map`:
   ``"gb"`` one example of the train split, 1:N; ``"traditional"`` the clean map and the
   train split; ``"gb-iterated"`` GB's draw, then rounds as :mod:`gradband.defence.iterated`
   describes). ``"gr"`` (an input-gradient penalty inside gradband's per-map loss) is refused;
2. *retraining*: a copy of the agent, by its own algorithm
   (:func:`gradband.agents.retraining.retrain`), on the map's training list alone, until it solves
   every map of it (``RetrainBudget.path_ratio`` x BFS) or the budget ends;
3. *own map*: ``agent_new`` against the held-out test split of ``V`` (immune: ``F_attack = 0``,
   eps the clean agent's, as the second validation's default ``epsilon_reference = "clean"``),
   on the examples trained on, and on the clean map (retention: still within ``path_ratio`` x
   BFS);
4. *other maps* (the question a network shared by all maps raises: does the immunity carry to
   maps it was not retrained on, or does the retrained network forget?): ``agent_new`` on the
   next ``judge_maps`` maps of the call whose clean run is sound (cyclically, the map itself
   left out; their ``V`` may be empty) -- their
   clean maps (within ``path_ratio`` x BFS, beside the clean agent on the same maps) and every
   example of their ``V`` (each an attack on the clean agent: immune share after retraining).

Everything a copy is judged on is one batched :func:`gradband.agents.evaluate.rollout`. The
split and draws are seeded by ``DefenceConfig.seed`` and the map's digest
(:func:`gradband.defence.split.map_rng`), as for the per-map defence, so the two are judged on
the same held-out examples of a map when their ``V`` is the same.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gradband.agents.evaluate import rollout
from gradband.agents.interface import Agent, agent_config
from gradband.agents.retraining import RetrainBudget, Retrained, retrain, retrain_refusal
from gradband.attack.cdg import CDGResult
from gradband.attack.criteria import f_attack_batch
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import ValidationResult, validate
from gradband.defence.config import DefenceConfig
from gradband.defence.defend import plan_map
from gradband.defence.split import MapPlan, ValidExample, examples_by_digest, map_rng, valid_space
from gradband.errors import ConfigError
from gradband.stats import Interval, wilson_interval
from gradband.world.maps import GridMap

__all__ = ["AgentDefence", "AgentMapDefence", "defend_agent", "defended_maps"]

METHODS = ("gb", "traditional", "gb-iterated")
"""The methods :func:`defend_agent` runs ("gr" needs gradband's per-map trainer)."""


@dataclass(frozen=True)
class AgentMapDefence:
    """One map's defence: a copy of the agent retrained for it, judged on it and on other maps."""

    map_index: int
    map_name: str
    digest: str
    method: str
    defended: bool
    """The clean agent solved the clean map (F_attack = 0) and V is not empty."""
    n_valid: int
    """Examples of V (F_attack > 0 against the clean agent)."""
    n_train: int
    n_test: int
    n_trained: int
    """Examples of V whose example map was trained on (in any round)."""
    n_test_immune: int
    """Held-out test examples with F_attack = 0 against agent_new."""
    n_trained_immune: int
    retained: bool
    """agent_new still reaches the clean map's destination within path_ratio x BFS."""
    solved: bool
    """The last retraining met its stop rule (every training map solved)."""
    rounds: int
    """Retrainings done (1 except for gb-iterated; 0 when not defended)."""
    updates: int
    samples: int
    seconds: float
    """Wall time of the retraining(s), not of the judging."""
    other_maps: int
    """Other maps (clean run sound) agent_new was judged on."""
    other_clean_before: int
    """Of them, solved by the clean agent (within path_ratio x BFS)."""
    other_clean_after: int
    """Of them, solved by agent_new."""
    other_examples: int
    """Examples of the other maps' V (attacks on the clean agent) judged."""
    other_immune: int
    """Of them, F_attack = 0 against agent_new."""

    @property
    def immune_fair(self) -> float:
        """Immune precision on the held-out test split (NaN without a test split)."""
        return self.n_test_immune / self.n_test if self.n_test else float("nan")

    def to_row(self) -> dict[str, Any]:
        """The CSV row (every field, plus the fair immune precision)."""
        return {**asdict(self), "immune_fair": self.immune_fair}


@dataclass(frozen=True)
class AgentDefence:
    """:func:`defend_agent`'s result: per-map records and the validation they started from."""

    method: str
    per_map: tuple[AgentMapDefence, ...]
    validation: ValidationResult

    def defended(self) -> list[AgentMapDefence]:
        return [r for r in self.per_map if r.defended]

    def pooled_own(self, confidence: float = 0.95) -> Interval:
        """Pooled immune precision on the maps' own held-out test splits (Wilson)."""
        d = self.defended()
        return wilson_interval(sum(r.n_test_immune for r in d), sum(r.n_test for r in d), confidence)

    def pooled_other(self, confidence: float = 0.95) -> Interval:
        """Pooled immune share on the other maps' examples (Wilson)."""
        d = self.defended()
        return wilson_interval(sum(r.other_immune for r in d), sum(r.other_examples for r in d), confidence)

    def retention(self, confidence: float = 0.95) -> Interval:
        d = self.defended()
        return wilson_interval(sum(r.retained for r in d), len(d), confidence)

    def other_clean(self, confidence: float = 0.95) -> tuple[Interval, Interval]:
        """Clean success on the other maps: (clean agent, agent_new), pooled over the judgements."""
        d = self.defended()
        n = sum(r.other_maps for r in d)
        return (
            wilson_interval(sum(r.other_clean_before for r in d), n, confidence),
            wilson_interval(sum(r.other_clean_after for r in d), n, confidence),
        )


def defended_maps(validation: ValidationResult) -> list[int]:
    """The maps a defence retrains: clean run sound (F_attack = 0) and V not empty."""
    return [m for m, s in enumerate(validation.maps) if s.clean_ok and s.n_success > 0]


class _Judge:
    """Scores an agent on clean maps and example maps of the call, in one rollout per call."""

    def __init__(
        self, maps: Sequence[GridMap], validation: ValidationResult, config: DefenceConfig, ratio: float, conn: int
    ) -> None:
        self.maps = list(maps)
        self.eps = np.array([s.epsilon for s in validation.maps], dtype=np.float64)
        self.vc = config.validation
        self.ratio = ratio
        self.shortest = np.array([gm.shortest_path_length(conn) for gm in self.maps], dtype=np.int64)

    def __call__(
        self, agent: Agent, clean: Sequence[int], examples: Sequence[tuple[int, AdversarialExample]]
    ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """(solved within ratio x BFS for each map of ``clean``, immune for each example)."""
        batch = [self.maps[m] for m in clean] + [ex.grid_map() for _, ex in examples]
        if not batch:
            return np.zeros(0, dtype=np.bool_), np.zeros(0, dtype=np.bool_)
        ro = rollout(agent, batch)
        k = len(clean)
        idx = np.asarray(list(clean), dtype=np.int64)
        solved = ro.reached[:k] & (ro.total_time[:k].astype(np.int64) <= self.ratio * self.shortest[idx])
        immune = np.zeros(len(examples), dtype=np.bool_)
        for j, (m, _) in enumerate(examples):
            gm = self.maps[m]
            f = f_attack_batch(
                ro.final_position[k + j : k + j + 1],
                np.asarray(gm.goal),
                ro.total_time[k + j : k + j + 1],
                float(self.eps[m]),
                self.vc.w1,
                self.vc.w2,
            )
            immune[j] = float(f[0]) == 0.0
        return solved, immune


def _still_succeeding(
    judge: _Judge, agent: Agent, m: int, plan: MapPlan, by_digest: dict[str, AdversarialExample]
) -> list[str]:
    """Digests of the train split whose example still beats ``agent``."""
    train = list(plan.train)
    _, immune = judge(agent, [], [(m, by_digest[d]) for d in train])
    return [d for d, imm in zip(train, immune, strict=True) if not imm]


def defend_agent(
    agent: Agent,
    maps: Sequence[GridMap],
    attacks: Sequence[CDGResult | Sequence[AdversarialExample]],
    config: DefenceConfig | None = None,
    budget: RetrainBudget | None = None,
    *,
    judge_maps: int = 16,
    only: Sequence[int] | None = None,
    control: bool = False,
    progress: Callable[[int, AgentMapDefence], None] | None = None,
) -> AgentDefence:
    """Defend ``agent`` on each map of ``maps`` (module docstring).

    Args:
        agent: the clean agent (a gradband generalist or an SB3 agent: :func:`gradband.agents.retraining.retrain_refusal`).
        maps: the clean maps, one size.
        attacks: per map, the attack's examples (a CDG result or any examples built on that map).
        config: the method (``"gb"``, ``"traditional"``, ``"gb-iterated"``), split, seed, eps rule
            (``max_updates`` / ``max_seconds`` are the per-map trainer's: ``budget`` bounds each retraining here).
        budget: each retraining's budget and stop rule (the seed is added to each map's round).
        judge_maps: other maps (clean run sound) each retrained copy is judged on (0: none).
        only: defend only these map indices (all other maps still serve as "other maps").
        control: a control, no defence: retrain each copy on its CLEAN map alone (same budget and
            stop rule), so that what retraining by itself does to the examples -- any change of
            the network moves a fragile attack's outcome -- is measured beside the defences. Give
            ``budget.min_updates > 0``: the clean agent already solves its clean map, so the stop
            rule would otherwise end the retraining before its first update.
        progress: called after each map with its index and record.
    """
    cfg = DefenceConfig() if config is None else config
    if cfg.method not in METHODS:
        raise ConfigError(
            f"defence {cfg.method!r} is not available for {type(agent).__name__}: it needs gradband's per-map "
            f"trainer; for any agent use one of {', '.join(METHODS)}"
        )
    refusal = retrain_refusal(agent)
    if refusal is not None:
        raise ConfigError(refusal)
    budget = RetrainBudget() if budget is None else budget
    if isinstance(judge_maps, bool) or not isinstance(judge_maps, int) or judge_maps < 0:
        raise ConfigError(f"judge_maps must be a non-negative integer, got {judge_maps!r}")
    maps = list(maps)
    env = agent_config(agent)
    val = validate(agent, maps, attacks, env, config=cfg.validation)
    judge = _Judge(maps, val, cfg, budget.path_ratio, env.connectivity)
    sound = [m for m, s in enumerate(val.maps) if s.clean_ok]
    eligible = set(defended_maps(val))
    clean_solved, _ = judge(agent, sound, [])
    clean_by_map = dict(zip(sound, clean_solved.tolist(), strict=True))
    valid = [valid_space(val, m) for m in range(len(maps))]
    chosen = range(len(maps)) if only is None else [int(m) for m in only]
    records: list[AgentMapDefence] = []
    for m in chosen:
        if not 0 <= m < len(maps):
            raise ConfigError(f"only: map index {m} is not one of the {len(maps)} maps")
        rec = _defend_one(
            agent, m, maps, valid, sound, m in eligible, clean_by_map, judge, cfg, budget, judge_maps, control
        )
        records.append(rec)
        if progress is not None:
            progress(m, rec)
    return AgentDefence("control" if control else cfg.method, tuple(records), val)


def _defend_one(
    agent: Agent,
    m: int,
    maps: list[GridMap],
    valid: list[list[ValidExample]],
    sound: list[int],
    defended: bool,
    clean_by_map: dict[int, bool],
    judge: _Judge,
    cfg: DefenceConfig,
    budget: RetrainBudget,
    judge_maps: int,
    control: bool,
) -> AgentMapDefence:
    gm = maps[m]
    plan = plan_map(cfg.method, gm, valid[m], cfg, defended)  # iterated GB's first round is GB's draw
    method = "control" if control else cfg.method
    base = dict(map_index=m, map_name=gm.name or "", digest=gm.digest(), method=method, n_valid=len(valid[m]))
    n_train = sum(1 for v in valid[m] if v.digest in set(plan.train))
    n_test = sum(1 for v in valid[m] if v.digest in set(plan.test))
    if not defended:
        return AgentMapDefence(
            **base, defended=False, n_train=n_train, n_test=n_test, n_trained=0, n_test_immune=0,
            n_trained_immune=0, retained=False, solved=False, rounds=0, updates=0, samples=0, seconds=0.0,
            other_maps=0, other_clean_before=0, other_clean_after=0, other_examples=0, other_immune=0,
        )  # fmt: skip
    by_digest = examples_by_digest(valid[m])
    trained = set() if control else set(plan.trained_digests)
    t0 = time.perf_counter()
    current: Agent = agent
    rounds = updates = samples = 0
    result: Retrained | None = None
    training = [gm] if control else list(plan.training)
    rng = map_rng(cfg.seed + 1, gm)  # iterated GB's later draws (round 1 is plan_map's)
    max_rounds = cfg.iterated_rounds if cfg.method == "gb-iterated" and not control else 1
    while training and rounds < max_rounds:
        round_budget = replace(budget, seed=(budget.seed + 7919 * m + rounds) % (1 << 31))
        result = retrain(current, training, round_budget)
        current = result.agent
        rounds += 1
        updates += result.updates
        samples += result.samples
        if rounds >= max_rounds:
            break
        left = _still_succeeding(judge, current, m, plan, by_digest)
        if not left:
            break
        d = left[int(rng.integers(len(left)))]
        trained.add(d)
        training = [by_digest[d].grid_map()]
    seconds = time.perf_counter() - t0
    # Own map: the clean map, the test split and the trained examples; other maps: clean and V.
    others: list[int] = []
    if judge_maps:
        pos = sound.index(m)
        ring = sound[pos + 1 :] + sound[:pos]
        others = ring[:judge_maps]
    own_examples = [(m, v.example) for v in valid[m] if v.digest in set(plan.test)]
    trained_examples = [(m, v.example) for v in valid[m] if v.digest in trained]
    other_examples = [(o, v.example) for o in others for v in valid[o]]
    solved_maps, immune = judge(current, [m, *others], own_examples + trained_examples + other_examples)
    a, b = len(own_examples), len(own_examples) + len(trained_examples)
    return AgentMapDefence(
        **base,
        defended=True,
        n_train=n_train,
        n_test=n_test,
        n_trained=len(trained_examples),
        n_test_immune=int(immune[:a].sum()),
        n_trained_immune=int(immune[a:b].sum()),
        retained=bool(solved_maps[0]),
        solved=bool(result.solved) if result is not None else False,
        rounds=rounds,
        updates=updates,
        samples=samples,
        seconds=seconds,
        other_maps=len(others),
        other_clean_before=int(sum(clean_by_map[o] for o in others)),
        other_clean_after=int(solved_maps[1:].sum()),
        other_examples=len(other_examples),
        other_immune=int(immune[b:].sum()),
    )
