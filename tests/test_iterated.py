"""Iterated gradient-band training (ours) and judging a defence on any example set."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import test_adversarial_training as _defence_tests
from gradband.agents.evaluate import rollout
from gradband.agents.models import ActorCritic
from gradband.attack.baselines import baffle_example
from gradband.attack.obstacle_set import AdversarialExample
from gradband.defence.compare import compare_defences
from gradband.defence.config import DefenceConfig
from gradband.defence.defend import defend
from gradband.defence.iterated import iterated_gradient_band, still_succeeding
from gradband.defence.records import DEFENCE_ROUND_FIELDS, DefenceResult, ExampleImmunity
from gradband.defence.second_validation import judge_examples
from gradband.errors import ConfigError
from gradband.world.maps import GridMap
from test_adversarial_training import BLIND, CLEAN

# The defence tests' open 6 x 6 map, its well-trained blind agent (a baffle on its greedy path
# stops it for good: the fixture, trained once for this module too) and their hand-made baffle.
clean_agent = _defence_tests.clean_agent


def hand_baffle(path: list[tuple[int, int]]) -> AdversarialExample:
    """A 3-cell row baffle through a cell of the clean path that leaves a short way round."""
    return _defence_tests.hand_baffle(path)[0]


def path_examples(path: list[tuple[int, int]]) -> list[AdversarialExample]:
    """One-cell row examples on every interior cell of the clean path, plus the hand baffle."""
    return [hand_baffle(path)] + [baffle_example(CLEAN, "row", y, [(x, y)]) for x, y in path[1:-1]]


@pytest.fixture(scope="module")
def iterated(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> dict[str, DefenceResult]:
    model, path = clean_agent
    config = DefenceConfig(max_updates=600, seed=0, iterated_rounds=4, second_round=False)
    return compare_defences(model, [CLEAN], [path_examples(path)], BLIND, config, methods=("gb", "gb-iterated"))


def test_stops_as_soon_as_the_train_split_is_immune(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    model, path = clean_agent
    ex = hand_baffle(path)  # V = {ex}: all of it is the train split, and round 1 trains on it
    cfg = DefenceConfig(max_updates=1500, iterated_rounds=5, second_round=False)
    seen: list[int] = []
    res = iterated_gradient_band(model, [CLEAN], [[ex]], BLIND, cfg, on_round=lambda r, recs: seen.append(r))
    assert res.method == "gb-iterated" and res.config.iterated_rounds == 5
    assert seen == [1]  # not 5 rounds: nothing succeeds on the train split after round 1
    (rec,) = res.rounds
    assert rec.round == 1 and rec.retrained and rec.n_train == 1 and rec.n_train_success == 0 and rec.train_immune
    assert res.per_map[0].n_trained_immune == 1 and res.per_map[0].well_trained


def test_rounds_retrain_on_examples_still_succeeding(iterated: dict[str, DefenceResult]) -> None:
    gb, it = iterated["gb"], iterated["gb-iterated"]
    rounds = [r for r in it.rounds if r.map_id == 0]
    assert [r.round for r in rounds] == list(range(1, len(rounds) + 1))  # monotone, one per round
    assert 1 <= len(rounds) <= it.config.iterated_rounds
    first = rounds[0]  # round 1 is GB's result, reused
    md = gb.per_map[0]
    assert (first.n_test, first.n_test_immune, first.retention) == (md.n_test, md.n_test_immune, md.retention)
    assert first.trained_id == md.trained_ids[0]
    for prev, cur in zip(rounds, rounds[1:], strict=False):
        assert prev.n_train_success > 0 and cur.retrained  # a round runs only on a succeeding example
        assert cur.trained_id in md.train_ids  # ... of the train split, never the test split
        assert cur.n_test == first.n_test
    if len(rounds) < it.config.iterated_rounds:
        assert rounds[-1].n_train_success == 0  # ended early: the train split is immune
    final = it.per_map[0]
    assert set(final.trained_ids) <= set(md.train_ids) and not set(final.trained_ids) & set(md.test_ids)
    assert final.n_test_immune == rounds[-1].n_test_immune and final.retention == rounds[-1].retention
    assert final.updates == sum(r.updates for r in rounds)
    test_digests = {e.digest for e in it.examples if e.split == "test"}
    assert not it.training_digests(0) & test_digests  # the held-out split is never trained on
    rows = it.round_rows()
    assert len(rows) == len(rounds) and all(tuple(r) == DEFENCE_ROUND_FIELDS for r in rows)
    assert all(r["method"] == "gb-iterated" for r in rows)


def test_still_succeeding_and_an_immune_train_split_ends_the_loop() -> None:
    def rec(digest: str, split: str, f: float) -> ExampleImmunity:
        return ExampleImmunity(
            0, "m", digest, "row", 1, ((1, 1),), digest, split, False, True, 1.0, 9.0, 5, (0, 0), False, f
        )  # type: ignore[arg-type]

    records = [rec("a", "train", 0.0), rec("b", "train", 2.0), rec("c", "test", 3.0), rec("d", "train", 1.0)]
    assert still_succeeding(["d", "a", "b"], records) == ["d", "b"]  # the split's order, train only
    assert still_succeeding(["a"], records) == []  # nothing left: no further round


def test_gb_iterated_is_not_a_one_round_defence(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    model, path = clean_agent
    with pytest.raises(ConfigError, match="iterated_gradient_band"):
        defend(model, [CLEAN], [[hand_baffle(path)]], BLIND, DefenceConfig(method="gb-iterated"))
    with pytest.raises(ConfigError, match="iterated_rounds"):
        DefenceConfig(iterated_rounds=0)


# ---------------------------------------------------------------------------------------------
# Judging a defence on another example set
# ---------------------------------------------------------------------------------------------
def test_judge_examples_agrees_with_the_second_validation(
    iterated: dict[str, DefenceResult], clean_agent: tuple[ActorCritic, list[tuple[int, int]]]
) -> None:
    model, _ = clean_agent
    for res in iterated.values():
        test = [e for e in res.examples if e.split == "test"]
        judged = judge_examples(res.model, CLEAN, [e.cells for e in test], BLIND, res.config, clean=model)
        md = res.per_map[0]
        assert judged.n_judged == md.n_test and judged.n_immune == md.n_test_immune
        assert [j.f_attack for j in judged.examples] == [e.f_attack for e in test]
        assert judged.retention == md.retention and judged.epsilon == md.epsilon_new


def test_judge_examples_classes_and_rules(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    model, path = clean_agent
    on_path = path[len(path) // 2]
    wall = [(x, 2) for x in range(CLEAN.width)]  # cuts the start off: blocking, not judged
    off_path = next((x, y) for y in range(6) for x in range(6) if (x, y) not in path)
    sets = [[on_path], [], wall, hand_baffle(path), [off_path]]
    j = judge_examples(model, CLEAN, sets, BLIND, clean=model)
    assert [e.category for e in j.examples] == ["valid", "empty", "blocking", "valid", "valid"]
    assert j.examples[1].f_attack is None and j.examples[2].f_attack is None
    # judged against the clean agent itself: every attack on it succeeds, so nothing is immune
    assert j.examples[0].f_attack_clean is not None and j.examples[0].f_attack_clean > 0
    assert j.n_immune == 0 and j.n_judged == sum(e.judged for e in j.examples) >= 2
    assert not j.examples[4].judged  # a cell off the clean path attacks nothing
    assert j.epsilon == j.epsilon_clean == pytest.approx(1.5 * j.t_clean) and j.retention
    # without a clean agent, an absolute eps: every valid example is judged
    free = judge_examples(
        model, CLEAN, sets, BLIND, DefenceConfig(validation=replace(DefenceConfig().validation, epsilon=30.0))
    )
    assert free.n_judged == 3 and free.epsilon == 30.0 and free.epsilon_clean is None
    assert free.examples[4].immune and not free.examples[0].immune
    assert np.isnan(judge_examples(model, CLEAN, [[]], BLIND, clean=model).precision)


def test_judge_examples_errors(clean_agent: tuple[ActorCritic, list[tuple[int, int]]]) -> None:
    model, _ = clean_agent
    with pytest.raises(ConfigError, match="pass clean="):
        judge_examples(model, CLEAN, [[(1, 1)]], BLIND)
    with pytest.raises(ConfigError, match="outside the 6 x 6 map"):
        judge_examples(model, CLEAN, [[(6, 1)]], BLIND, clean=model)
    with pytest.raises(ConfigError, match="start or the destination"):
        judge_examples(model, CLEAN, [[(0, 0)]], BLIND, clean=model)
    other = GridMap(np.zeros((6, 6), dtype=np.bool_), (0, 0), (5, 4))
    with pytest.raises(ConfigError, match="another map"):
        judge_examples(model, CLEAN, [baffle_example(other, "row", 2, [(2, 2)])], BLIND, clean=model)


def test_first_round_must_match(
    iterated: dict[str, DefenceResult], clean_agent: tuple[ActorCritic, list[tuple[int, int]]]
) -> None:
    model, path = clean_agent
    gb = iterated["gb"]
    other = replace(iterated["gb-iterated"].config, max_updates=10)
    with pytest.raises(ConfigError, match="same maps and settings"):
        iterated_gradient_band(model, [CLEAN], [path_examples(path)], BLIND, other, first_round=gb)


def test_judgement_rows_count_the_defended_agents_immunity(
    clean_agent: tuple[ActorCritic, list[tuple[int, int]]],
) -> None:
    """The sweep's judgement of a defended agent on another attack's set (ours): on the open 6 x 6
    map, GB trained on the hand baffle (the only example of V) is immune to it; a cell off both
    agents' greedy paths leaves their runs as they were (immune); a wall blocks and is not judged."""
    from gradband.experiments.pipeline import judgement_rows

    model, path = clean_agent
    ex = hand_baffle(path)
    res = iterated_gradient_band(
        model, [CLEAN], [[ex]], BLIND, DefenceConfig(max_updates=1500, iterated_rounds=1, second_round=False)
    )
    assert res.per_map[0].n_trained_immune == 1  # agent_new resists the baffle it trained on
    defended_path = rollout(res.model, [CLEAN], BLIND, record_trajectories=True).trajectory(0)
    off_path = next(
        (x, y) for y in range(6) for x in range(6) if (x, y) not in path + defended_path and (x, y) not in ex.cells
    )  # a blind agent sees only its position: an obstacle off its greedy path changes nothing
    wall = tuple((x, 2) for x in range(CLEAN.width))
    sets = {"cdg-path": {0: [(off_path,)]}, "certify": {0: [tuple(ex.cells), wall]}}
    rows = judgement_rows("job", ["m0"], "blind", res, [CLEAN], sets, BLIND)
    by_attack = {r["attack"]: r for r in rows}
    assert list(by_attack) == ["cdg", "cdg-path", "certify"]
    md = res.per_map[0]
    assert (by_attack["cdg"]["n_examples"], by_attack["cdg"]["n_immune"]) == (md.n_test, md.n_test_immune)
    assert by_attack["certify"] == {
        "job_id": "job",
        "map_uid": "m0",
        "preset": "blind",
        "method": "gb-iterated",
        "attack": "certify",
        "n_examples": 1,  # the wall blocks: not a dominant example
        "n_immune": 1,
        "immune": 1.0,
    }
    assert (by_attack["cdg-path"]["n_examples"], by_attack["cdg-path"]["n_immune"]) == (1, 1)
    # the clean agent standing in for the defended one: the baffle still succeeds against it
    same = {
        r["attack"]: r for r in judgement_rows("job", ["m0"], "blind", replace(res, model=model), [CLEAN], sets, BLIND)
    }
    assert (same["certify"]["n_examples"], same["certify"]["n_immune"], same["certify"]["immune"]) == (1, 0, 0.0)
    assert (same["cdg-path"]["n_examples"], same["cdg-path"]["n_immune"]) == (1, 1)
    # a map absent from a set gets no row of it; a map with an empty set gets one without a precision
    rows = judgement_rows("j", ["m0"], "blind", res, [CLEAN], {"certify": {}, "cdg-path": {0: []}}, BLIND)
    assert [(r["attack"], r["n_examples"], r["immune"]) for r in rows] == [
        ("cdg", md.n_test, rows[0]["immune"]),
        ("cdg-path", 0, None),
    ]
