"""Certified adversarial training (ours, not in the paper): retrain until no short baffle succeeds.

The paper's adversarial training module (Section 4.3) retrains on ONE example of the gradient
band and judges the agent on the others; :mod:`gradband.attack.certify` shows that such an agent
is still broken by some straight baffle of a few cells. :func:`certified_training` closes the
loop on the certificate itself, per map:

1. *oracle* (optional, ``CertifiedConfig.oracle_seconds``): :func:`gradband.defence.oracle.immunity_oracle`
   on the agent's observation and ``max_length``. ``"infeasible"``: no memoryless policy is
   immune on this map, so no retraining can certify the agent and none is tried (stop reason
   ``"impossible"``). For a blind agent the same answer comes at once from
   :func:`gradband.attack.certify.blind_trap_cells` (docs/paper.md, "What can be certified"),
   without the oracle;
2. *distillation* (optional, ``CertifiedConfig.distil``, where the oracle found a policy): the
   agent's policy head is fitted to the oracle's table (:func:`distil`) and certified; where
   that certifies it, it is the result (stop reason ``"distilled"``);
3. *rounds*: round 0 certifies the clean agent (:func:`gradband.attack.certify.certify`, every
   non-blocking straight baffle of 1 .. ``max_length`` cells, validation's ``F_attack``); each
   round ``r >= 1`` draws up to ``sample`` of the baffles that still succeed (uniformly without
   replacement, seeded by ``seed``, the map's digest and ``r``), adds them to the map's pool
   (at most ``pool`` baffle maps, the oldest dropped first), and retrains the current agent on
   the clean map plus the pool -- the clean map is always in the mix, one map slot among
   ``1 + len(pool)`` -- by its own trainer (gradband's batched A2C for per-map networks,
   :func:`gradband.agents.retraining.retrain` for any other agent) for at most ``max_updates``
   updates, then certifies it again. A round whose agent no longer solves the clean map within
   ``path_ratio`` x BFS is *rejected*: the agent of the round before is kept (so the result
   never loses the clean map), and the next round draws afresh. The loop ends when the agent
   is certified (``"certified"``), after ``rounds`` rounds (``"rounds"``) or when
   ``max_seconds`` is spent (``"seconds"``).

Per-map networks (a gradband :class:`~gradband.agents.models.ActorCritic` stack, network ``m``
for map ``m``) are retrained together, one batched job per round over the maps still going.
Every other agent (one network for all maps) is defended on its own copy per map, as
:mod:`gradband.defence.any_agent` does; ``judge`` maps then measure what the copy kept
elsewhere (its clean success on maps it was not retrained on).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from gradband.agents.config import MAX_SEED, TrainConfig
from gradband.agents.evaluate import network_index, rollout
from gradband.agents.interface import Agent, agent_config
from gradband.agents.models import ActorCritic
from gradband.agents.retraining import RetrainBudget, distil, retrain, retrain_refusal
from gradband.attack.certify import CertifyResult, UnsoundCleanRun, blind_immune_path, certify
from gradband.attack.config import CertifyConfig
from gradband.defence.config import CertifiedConfig
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

__all__ = [
    "CERTIFIED_MAP_FIELDS",
    "CERTIFIED_ROUND_FIELDS",
    "CertifiedConfig",
    "CertifiedMap",
    "CertifiedResult",
    "CertifiedRound",
    "certified_training",
]

StopReason = Literal["certified", "distilled", "impossible", "rounds", "seconds", "unsound"]


@dataclass(frozen=True)
class CertifiedRound:
    """One round of one map: the agent it ended with, certified again."""

    map_index: int
    round: int
    """0: the clean agent (no training); r >= 1: after the r-th retraining."""
    accepted: bool
    """The round's agent kept (False: it lost the clean map, the round before's agent kept)."""
    succeeded: int
    """Succeeding baffles against the round's agent (-1 when its clean run is unsound)."""
    examples: int
    """Non-blocking baffles of 1 .. L cells."""
    clean_ratio: float
    """The round's agent's clean path / BFS (inf where it fails the clean map)."""
    trained_maps: int
    """Maps of the training list (clean map included; 0 in round 0)."""
    updates: int
    solved: bool
    """The trainer solved its whole training list (within path_ratio x BFS)."""
    seconds: float
    """Wall time of the round's retraining and certification (this map's share of a batched job)."""

    def to_row(self) -> dict[str, Any]:
        return {
            "map_index": self.map_index,
            "round": self.round,
            "accepted": self.accepted,
            "succeeded": self.succeeded,
            "examples": self.examples,
            "clean_ratio": self.clean_ratio,
            "trained_maps": self.trained_maps,
            "updates": self.updates,
            "solved": self.solved,
            "seconds": self.seconds,
        }


@dataclass(frozen=True)
class CertifiedMap:
    """One map's certified training."""

    map_index: int
    map_name: str
    digest: str
    observation: str
    sound: bool
    """The clean agent solves the clean map (certification needs it)."""
    oracle: str
    """"feasible", "infeasible", "unknown" (the oracle), "feasible (blind)" / "infeasible (blind)" (the theorem), "not asked"."""
    oracle_seconds: float
    distilled: bool
    """Distillation was tried."""
    distil_agreement: float
    """Share of the oracle's observations where the distilled policy picks the table's move (NaN: not tried)."""
    certified: bool
    """The final agent is certified (no baffle of 1 .. L cells succeeds)."""
    stop: StopReason
    succeeded_before: int
    """Succeeding baffles against the clean agent (-1: unsound)."""
    succeeded_after: int
    """Against the final agent."""
    examples: int
    clean_ratio: float
    """The final agent's clean path / BFS."""
    retained: bool
    """The final agent solves the clean map within path_ratio x BFS."""
    rounds: int
    """Retraining rounds run (rejected ones included)."""
    best_round: int
    """The round whose agent is the result: the accepted one with the fewest succeeding baffles (-1: unsound)."""
    updates: int
    seconds: float
    judge_before: float
    """Clean success share of the clean agent on the judge maps (NaN without them)."""
    judge_after: float
    """Of the final agent on the judge maps (NaN without them)."""
    agent: Agent | None = field(default=None, repr=False, compare=False)
    """The final agent (any-agent path; None for per-map stacks, see CertifiedResult.model)."""

    def to_row(self) -> dict[str, Any]:
        return {
            "map_index": self.map_index,
            "map_name": self.map_name,
            "digest": self.digest,
            "observation": self.observation,
            "sound": self.sound,
            "oracle": self.oracle,
            "oracle_seconds": self.oracle_seconds,
            "distilled": self.distilled,
            "distil_agreement": self.distil_agreement,
            "certified": self.certified,
            "stop": self.stop,
            "succeeded_before": self.succeeded_before,
            "succeeded_after": self.succeeded_after,
            "examples": self.examples,
            "clean_ratio": self.clean_ratio,
            "retained": self.retained,
            "rounds": self.rounds,
            "best_round": self.best_round,
            "updates": self.updates,
            "seconds": self.seconds,
            "judge_before": self.judge_before,
            "judge_after": self.judge_after,
        }


#: Columns of a certified defence's ``rounds.csv`` (:meth:`CertifiedRound.to_row`).
CERTIFIED_ROUND_FIELDS = tuple(f for f in CertifiedRound.__dataclass_fields__)
#: Columns of its ``maps.csv`` (:meth:`CertifiedMap.to_row`; the agent itself is not a column).
CERTIFIED_MAP_FIELDS = tuple(f for f in CertifiedMap.__dataclass_fields__ if f != "agent")


@dataclass(frozen=True, eq=False)
class CertifiedResult:
    """What :func:`certified_training` gave for all maps of the call."""

    config: CertifiedConfig
    per_map: tuple[CertifiedMap, ...]
    rounds: tuple[CertifiedRound, ...]
    model: ActorCritic | None
    """Per-map stacks: the defended stack (network m for map m); None for other agents."""
    seconds: float

    def summary(self) -> dict[str, Any]:
        """Counts over the sound maps, JSON-ready."""
        sound = [m for m in self.per_map if m.sound]
        return {
            "config": self.config.to_dict(),
            "maps": len(self.per_map),
            "sound": len(sound),
            "certified_before": sum(1 for m in sound if m.succeeded_before == 0),
            "certified": sum(1 for m in sound if m.certified),
            "impossible": sum(1 for m in sound if m.stop == "impossible"),
            "oracle_feasible": sum(1 for m in sound if m.oracle.startswith("feasible")),
            "certified_of_feasible": sum(1 for m in sound if m.oracle.startswith("feasible") and m.certified),
            "distilled_certified": sum(1 for m in sound if m.stop == "distilled"),
            "retained": sum(1 for m in sound if m.retained),
            "succeeded_before": sum(max(m.succeeded_before, 0) for m in sound),
            "succeeded_after": sum(max(m.succeeded_after, 0) for m in sound),
            "seconds": self.seconds,
        }


# ---------------------------------------------------------------------------------------------
# The loop
# ---------------------------------------------------------------------------------------------
@dataclass
class _MapState:
    """One map's progress through the rounds."""

    m: int
    gm: GridMap
    shortest: int
    agent: Agent
    """The current agent (per-map stacks: the whole stack; network m walks map m)."""
    net: int
    pool: list[GridMap] = field(default_factory=list)
    last: CertifyResult | None = None
    oracle_policy: Any = None
    """The oracle's policy (feasible answers of immunity_oracle)."""
    succeeded_before: int = -1
    """Succeeding baffles against the clean agent (-1: unsound)."""
    best: tuple[CertifyResult, Any, int] | None = None
    """The accepted round with the fewest succeeding baffles (the earlier on a tie): its
    certification, its agent (per-map stacks: network m's state) and its number."""

    def keep_if_best(self, res: CertifyResult, agent: Agent, net: int, rnd: int) -> None:
        """Keep ``agent`` (network ``net`` of a stack) if ``res`` is the best certification so far."""
        if self.best is None or res.succeeded < self.best[0].succeeded:
            kept = agent.network_state(net) if isinstance(agent, ActorCritic) else agent
            self.best = (res, kept, rnd)

    stop: StopReason | None = None
    rounds: int = 0
    updates: int = 0
    seconds: float = 0.0


def _certify(agent: Agent, gm: GridMap, env: EnvConfig, cfg: CertifiedConfig, net: int) -> CertifyResult | None:
    """The certification of ``agent`` on ``gm``; None where its clean run is unsound."""
    try:
        return certify(agent, gm, env, CertifyConfig(max_length=cfg.max_length), cfg.validation, net=net)
    except UnsoundCleanRun:
        return None


def _clean_ratio(res: CertifyResult | None, shortest: int) -> float:
    """The certified agent's clean path / BFS (inf where its clean run is unsound)."""
    return math.inf if res is None else res.t_clean / shortest


def _draw(cfg: CertifiedConfig, st: _MapState, rnd: int) -> list[GridMap]:
    """Up to ``sample`` of the baffles that succeed against the current agent, as maps."""
    assert st.last is not None
    res = st.last
    idx = np.flatnonzero(res.success)
    rng = np.random.default_rng([cfg.seed & 0xFFFFFFFF, int(st.gm.digest()[:15], 16), rnd])
    pick = np.sort(rng.choice(idx, size=min(cfg.sample, idx.size), replace=False))
    masks = res.baffles.masks(pick, st.gm.shape) | st.gm.obstacles
    return [
        GridMap(g, st.gm.start, st.gm.goal, name=f"{st.gm.name or 'map'}+r{rnd}b{int(i)}")
        for g, i in zip(masks, pick, strict=True)
    ]


def _retrain_stack(
    stack: ActorCritic, states: Sequence[_MapState], lists: Sequence[list[GridMap]], env: EnvConfig, tc: TrainConfig
) -> tuple[ActorCritic, NDArray[np.int64], NDArray[np.bool_], float]:
    """Networks ``st.m`` of ``stack`` retrained on ``lists`` as one batched job: (sub-stack, updates, solved, seconds)."""
    from gradband.defence.retrain import RetrainTrainer, substack
    from gradband.defence.traditional import traditional_train_config

    t0 = time.perf_counter()
    sub = substack(stack, [st.m for st in states])
    trainer = RetrainTrainer(list(lists), env, traditional_train_config(tc, lists), model=sub)
    trainer.train()
    trainer.evaluate()
    report = trainer.report()
    updates = np.where(report.solved, report.solved_at_update, report.updates).astype(np.int64)
    sub.eval()
    return sub, updates, np.asarray(report.solved, dtype=np.bool_), time.perf_counter() - t0


def certified_training(
    agent: Agent,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    config: CertifiedConfig | None = None,
    *,
    train_config: TrainConfig | None = None,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
    judge: Sequence[GridMap] = (),
    progress: Callable[[str], None] | None = None,
) -> CertifiedResult:
    """Certified training of ``agent`` on each of ``maps`` (module docstring).

    Args:
        agent: a gradband per-map stack (network ``m`` for map ``m``, or one network for all),
            or any agent :func:`gradband.agents.retraining.retrain` can retrain.
        maps: the clean maps, one size.
        env_config: the agent's environment (default its own).
        config: :class:`CertifiedConfig`.
        train_config: per-map stacks: the clean agents' hyper-parameters (default ``TrainConfig()``);
            its budget and seed are replaced by the config's.
        net: per-map stacks: the network that walks each map (default: network m for map m, or
            network 0 of a one-network stack); the result's stack holds one per map.
        judge: other maps the copies of a one-network agent are judged on (clean success).
        progress: called with one line per map and round.

    Raises:
        ConfigError: no maps, maps of several sizes, an agent that cannot be retrained, ``net``
            that does not fit the stack.
    """

    t0 = time.perf_counter()
    cfg = config if config is not None else CertifiedConfig()
    if not isinstance(cfg, CertifiedConfig):
        raise ConfigError(f"config must be a CertifiedConfig, got {type(cfg).__name__}")
    maps = list(maps)
    if not maps or not all(isinstance(gm, GridMap) for gm in maps):
        raise ConfigError("certified_training needs at least one GridMap")
    if len({gm.shape for gm in maps} | {gm.shape for gm in judge}) != 1:
        raise ConfigError("certified_training: the maps (and judge maps) must share one size")
    env = agent_config(agent, env_config)
    stacked = isinstance(agent, ActorCritic)
    if stacked and judge:
        raise ConfigError("judge maps are for one agent for all maps; a per-map network walks its own map only")
    if stacked:
        from gradband.defence.retrain import substack

        # The defended stack: network m for map m (copies of the networks that walk the maps).
        current: ActorCritic | None = substack(agent, network_index(net, len(maps), agent).tolist())
        tc0 = train_config if train_config is not None else TrainConfig()
    else:
        refusal = retrain_refusal(agent)
        if refusal is not None:
            raise ConfigError(refusal)
        current = None
        tc0 = TrainConfig()

    def say(line: str) -> None:
        if progress is not None:
            progress(line)

    def out_of_time() -> bool:
        return time.perf_counter() - t0 >= cfg.max_seconds

    judge = list(judge)
    judge_shortest = [gm.shortest_path_length(env.connectivity) for gm in judge]

    def judged(a: Agent) -> float:
        if not judge:
            return math.nan
        ro = rollout(a, judge, env)
        ok = ro.reached & (ro.total_time <= cfg.path_ratio * np.asarray(judge_shortest))
        return float(ok.mean())

    states: list[_MapState] = []
    per_map: list[CertifiedMap | None] = [None] * len(maps)
    rounds: list[CertifiedRound] = []
    oracle_of: dict[int, tuple[str, float]] = {}
    distil_of: dict[int, float] = {}
    for m, gm in enumerate(maps):
        shortest = gm.shortest_path_length(env.connectivity)
        st = _MapState(m, gm, shortest, current if stacked else agent, m if stacked else 0)  # type: ignore[arg-type]
        t_map = time.perf_counter()
        st.last = _certify(st.agent, gm, env, cfg, st.net) if shortest > 0 else None
        if st.last is None:
            st.stop = "unsound"
        else:
            st.succeeded_before = st.last.succeeded
            st.keep_if_best(st.last, st.agent, st.net, 0)
            rounds.append(
                CertifiedRound(
                    m,
                    0,
                    True,
                    st.last.succeeded,
                    st.last.examples,
                    _clean_ratio(st.last, shortest),
                    0,
                    0,
                    True,
                    time.perf_counter() - t_map,
                )
            )
            if st.last.certified:
                st.stop = "certified"
        if st.stop is None:
            oracle_of[m] = _ask_oracle(st, env, cfg)
            if oracle_of[m][0].startswith("infeasible"):
                st.stop = "impossible"
            elif cfg.distil and oracle_of[m][0] == "feasible":
                _try_distil(st, env, cfg, distil_of)
        st.seconds += time.perf_counter() - t_map
        say(
            f"map {m}: {'unsound' if st.last is None else f'{st.last.succeeded} of {st.last.examples} baffles succeed'}"
            f"{'' if m not in oracle_of else f', oracle {oracle_of[m][0]}'}{'' if st.stop is None else f' -> {st.stop}'}"
        )
        states.append(st)
    judge_before = judged(agent) if not stacked and judge else math.nan

    for rnd in range(1, cfg.rounds + 1):
        going = [st for st in states if st.stop is None]
        if not going:
            break
        if out_of_time():
            for st in going:
                st.stop = "seconds"
            break
        lists = []
        for st in going:
            st.pool = (st.pool + _draw(cfg, st, rnd))[-cfg.pool :]
            lists.append([st.gm] + st.pool)
        seed = (cfg.seed + rnd) % (MAX_SEED + 1)
        if stacked:
            assert current is not None
            tc = replace(tc0, max_updates=cfg.max_updates, max_seconds=math.inf, seed=seed, path_ratio=cfg.path_ratio)
            sub, upd, solved, secs = _retrain_stack(current, going, lists, env, tc)
            trained = [(sub, i, int(upd[i]), bool(solved[i]), secs / len(going)) for i in range(len(going))]
        else:
            trained = []
            for st, lst in zip(going, lists, strict=True):
                r = retrain(
                    st.agent,
                    lst,
                    RetrainBudget(max_updates=cfg.max_updates, seed=seed, path_ratio=cfg.path_ratio),
                )
                trained.append((r.agent, 0, r.updates, r.solved, r.seconds))
        for st, (cand, net, upd_m, solved_m, secs_m), lst in zip(going, trained, lists, strict=True):
            t_c = time.perf_counter()
            res = _certify(cand, st.gm, env, cfg, net)
            ratio = _clean_ratio(res, st.shortest)
            accepted = ratio <= cfg.path_ratio  # the clean map kept (module docstring)
            if accepted:
                assert res is not None
                st.last = res
                st.keep_if_best(res, cand, net, rnd)
                if stacked:
                    assert current is not None and isinstance(cand, ActorCritic)
                    current.load_network_state(st.m, cand.network_state(net))
                else:
                    st.agent = cand
            st.rounds += 1
            st.updates += upd_m
            round_seconds = secs_m + time.perf_counter() - t_c
            st.seconds += round_seconds
            rounds.append(
                CertifiedRound(
                    st.m,
                    rnd,
                    accepted,
                    res.succeeded if accepted and res is not None else -1,
                    st.last.examples if st.last is not None else 0,
                    ratio,
                    len(lst),
                    upd_m,
                    solved_m,
                    round_seconds,
                )
            )
            assert st.last is not None
            if st.last.certified:
                st.stop = "certified"
            say(
                f"map {st.m} round {rnd}: {'rejected (clean map lost)' if not accepted else f'{st.last.succeeded} succeed'}"
            )
    for st in states:
        if st.stop is None:
            st.stop = "seconds" if out_of_time() else "rounds"

    for st in states:  # the result is each map's best accepted round
        best_round = -1
        if st.best is not None:
            st.last, kept, best_round = st.best
            if stacked:
                assert current is not None
                current.load_network_state(st.m, kept)
            else:
                st.agent = kept
        final_agent: Agent = current if stacked else st.agent  # type: ignore[assignment]
        sound = st.last is not None
        ratio = _clean_ratio(st.last, st.shortest)  # st.last: the kept agent's own certification
        oracle, o_secs = oracle_of.get(st.m, ("not asked", math.nan))
        per_map[st.m] = CertifiedMap(
            map_index=st.m,
            map_name=st.gm.name or f"map{st.m}",
            digest=st.gm.digest(),
            observation=env.observation,
            sound=sound,
            oracle=oracle,
            oracle_seconds=o_secs,
            distilled=st.m in distil_of,
            distil_agreement=distil_of.get(st.m, math.nan),
            certified=st.last is not None and st.last.certified,
            stop=st.stop if st.stop is not None else "rounds",
            succeeded_before=st.succeeded_before,
            succeeded_after=-1 if st.last is None else st.last.succeeded,
            examples=0 if st.last is None else st.last.examples,
            clean_ratio=ratio,
            retained=ratio <= cfg.path_ratio,
            rounds=st.rounds,
            best_round=best_round,
            updates=st.updates,
            seconds=st.seconds,
            judge_before=judge_before,
            judge_after=judged(final_agent) if not stacked and judge else math.nan,
            agent=None if stacked else st.agent,
        )
    return CertifiedResult(
        cfg, tuple(p for p in per_map if p is not None), tuple(rounds), current, time.perf_counter() - t0
    )


def _ask_oracle(st: _MapState, env: EnvConfig, cfg: CertifiedConfig) -> tuple[str, float]:
    """The oracle's answer for the map; without the oracle, a blind agent's from the theorem
    (:func:`gradband.attack.certify.blind_immune_path`, exact and instant)."""
    t0 = time.perf_counter()
    if cfg.oracle_seconds is None:
        if env.observation == "blind" and env.collision == "block":
            found = blind_immune_path(st.gm, env.connectivity) is not None
            return ("feasible (blind)" if found else "infeasible (blind)"), time.perf_counter() - t0
        return "not asked", math.nan
    from gradband.defence.oracle import OracleConfig, immunity_oracle

    res = immunity_oracle(
        st.gm,
        env,
        OracleConfig(
            max_length=cfg.max_length,
            validation=cfg.validation,
            clean_ratio=cfg.path_ratio,
            max_seconds=cfg.oracle_seconds,
        ),
    )
    st.oracle_policy = res.policy
    return res.status, res.seconds


def _try_distil(st: _MapState, env: EnvConfig, cfg: CertifiedConfig, distil_of: dict[int, float]) -> None:
    """Distil the oracle's policy into the map's agent; keep it (as the best round) where it certifies."""
    policy = st.oracle_policy
    if policy is None:
        return
    obs, actions = policy.observations()
    new, agree = distil(st.agent, obs, actions, net=st.net, steps=cfg.distil_steps)
    distil_of[st.m] = agree
    res = _certify(new, st.gm, env, cfg, 0)
    if res is not None and res.certified and _clean_ratio(res, st.shortest) <= cfg.path_ratio:
        st.last = res
        st.stop = "distilled"
        st.best = None
        st.keep_if_best(res, new, 0, 0)  # the result (loaded into a stack at the end)
