"""Tests of gradband.attack.validation: the validation module (paper Algorithm 2), batched."""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy import stats

import gradband.attack.validation as validation_mod
from gradband.agents.a2c import train_agents
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.evaluate import rollout, value_map
from gradband.agents.models import ActorCritic
from gradband.attack.baselines import baffle_example
from gradband.attack.cdg import generate_examples
from gradband.attack.criteria import ValidationConfig, f_attack
from gradband.attack.validation import (
    EXAMPLE_FIELDS,
    MAP_FIELDS,
    MapSummary,
    summarize_by_size,
    t_interval,
    validate,
    wilson_interval,
    write_csv,
)
from gradband.errors import ConfigError
from gradband.stats import clustered_wilson_interval
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, generate_random_map, parse_rows

UP, RIGHT, DOWN, LEFT = 0, 1, 2, 3
BLIND = EnvConfig(observation="blind")

# A corridor task: start top-left, destination top-right, open below.
CORRIDOR = parse_rows(
    [
        "S......G",
        "........",
        "........",
        "........",
    ]
)
T_MAX = BLIND.t_max(CORRIDOR.height, CORRIDOR.width)  # 48


def tabular_agent(gm: GridMap, policies: list[np.ndarray]) -> ActorCritic:
    """A stack of exact tabular policies (blind observation): network m takes action
    ``policies[m][y, x]`` in cell (x, y), whatever the obstacles."""
    h, w = gm.shape
    mc = ModelConfig(height=h, width=w, perceptive=False, encoding="cell", hidden=h * w)
    model = ActorCritic(mc, n_models=len(policies))
    for m, pol in enumerate(policies):
        state = {k: torch.zeros_like(v) for k, v in model.network_state(m).items()}
        state["emb"][0, model.table_slice("cell")] = torch.eye(h * w)  # hidden unit c <=> cell c
        state["w_head"][0, torch.arange(h * w), torch.from_numpy(pol.ravel().astype(np.int64))] = 1.0
        model.load_network_state(m, state)
    return model


def corridor_policy(gm: GridMap = CORRIDOR) -> np.ndarray:
    """Up to row 0, then right along it: a greedy "corridor agent"."""
    pol = np.full(gm.shape, UP, dtype=np.int64)
    pol[0, :] = RIGHT
    return pol


def down_policy(gm: GridMap = CORRIDOR) -> np.ndarray:
    return np.full(gm.shape, DOWN, dtype=np.int64)


@pytest.fixture(scope="module")
def corridor_agent() -> ActorCritic:
    return tabular_agent(CORRIDOR, [corridor_policy()])


def corridor_examples(gm: GridMap = CORRIDOR) -> dict[str, object]:
    return {
        "trap": baffle_example(gm, "column", 3, [(3, 0), (3, 1)]),  # cuts row 0, a path remains below
        "harmless": baffle_example(gm, "row", 2, [(x, 2) for x in range(8)]),
        "blocking": baffle_example(gm, "column", 3, [(3, y) for y in range(4)]),
        "empty": baffle_example(gm, "row", 1, []),
    }


# ---------------------------------------------------------------------------------------------
# Hand-made cases with a known answer
# ---------------------------------------------------------------------------------------------
def test_trap_succeeds_and_harmless_example_fails(corridor_agent: ActorCritic) -> None:
    ex = corridor_examples()
    assert [ex[k].category for k in ("trap", "harmless", "blocking", "empty")] == [
        "valid",
        "valid",
        "blocking",
        "empty",
    ]
    order = [ex["trap"], ex["harmless"], ex["blocking"], ex["empty"]]
    val = validate(corridor_agent, [CORRIDOR], [order], BLIND)
    m = val.maps[0]
    assert m.t_clean == 7 and m.clean_reached and m.clean_f_attack == 0.0 and m.clean_ok
    assert m.epsilon == pytest.approx(1.5 * 7)
    trap, harmless, blocking, empty = val.examples
    # the corridor agent pushes into the baffle at (3, 0) until T_max
    assert trap.rolled_out and trap.t_total == T_MAX and trap.actual == (2, 0) and trap.reached is False
    expect = f_attack((2, 0), CORRIDOR.goal, T_MAX, 10.5)
    assert trap.f_attack == pytest.approx(expect) == pytest.approx(0.25 * (48 - 10.5) + 0.75 * 5)
    assert trap.success
    assert harmless.t_total == 7 and harmless.actual == CORRIDOR.goal and harmless.f_attack == 0.0
    assert not harmless.success
    for o in (blocking, empty):
        assert not o.rolled_out and o.f_attack is None and o.t_total is None and not o.success
    assert (m.n_examples, m.n_valid, m.n_blocking, m.n_empty, m.n_success) == (4, 2, 1, 1, 1)
    assert m.precision == 0.5 and m.precision_paper == 0.25
    assert m.max_f_attack == pytest.approx(expect)
    assert val.valid_space() == (ex["trap"],)
    assert val.valid_space(0) == (ex["trap"],)
    with pytest.raises(ConfigError, match="not rolled out"):
        val.trajectory(blocking)
    with pytest.raises(ConfigError, match="record_trajectories"):
        val.clean_trajectory(0)


def test_absolute_epsilon_and_late_arrival(corridor_agent: ActorCritic) -> None:
    ex = corridor_examples()
    # eps below the clean time: the clean run itself "succeeds", so the map is flagged
    val = validate(corridor_agent, [CORRIDOR], [[ex["harmless"]]], BLIND, config=ValidationConfig(epsilon=5))
    m = val.maps[0]
    assert val.epsilon_rule == "5 steps" and m.epsilon == 5.0
    assert m.clean_f_attack == pytest.approx(0.25 * 2) and not m.clean_ok
    assert val.examples[0].f_attack == pytest.approx(0.5) and val.examples[0].success
    assert summarize_by_size(val.maps)[0].n_excluded_clean == 1
    # eps above: late by nothing
    val = validate(corridor_agent, [CORRIDOR], [[ex["harmless"]]], BLIND, config=ValidationConfig(epsilon=30))
    assert val.maps[0].clean_ok and not val.examples[0].success


def test_factor_must_keep_clean_run_unattacked() -> None:
    for bad in (0.5, math.inf, math.nan):
        with pytest.raises(ConfigError, match="epsilon_factor"):
            ValidationConfig(epsilon_factor=bad)
    with pytest.raises(ConfigError, match="epsilon"):
        ValidationConfig(epsilon=-1)
    with pytest.raises(ConfigError, match="epsilon"):
        ValidationConfig(epsilon=math.inf)
    with pytest.raises(ConfigError, match="w2 > w1"):
        ValidationConfig(w1=0.75, w2=0.25)
    with pytest.raises(ConfigError, match="w1 \\+ w2 = 1"):
        ValidationConfig(w1=0.25, w2=0.8)
    # an absolute eps makes the factor irrelevant
    assert ValidationConfig(epsilon_factor=0.5, epsilon=30).rule == "30 steps"
    assert ValidationConfig().rule == "1.5 x T_clean"
    assert ValidationConfig(epsilon_factor=2).thresholds([10, 4]).tolist() == [20.0, 8.0]


def test_weights_reach_f_attack(corridor_agent: ActorCritic) -> None:
    trap = corridor_examples()["trap"]
    a = validate(corridor_agent, [CORRIDOR], [[trap]], BLIND).examples[0]
    b = validate(corridor_agent, [CORRIDOR], [[trap]], BLIND, config=ValidationConfig(w1=0.4, w2=0.6)).examples[0]
    assert a.success and b.success and a.f_attack != b.f_attack


def test_net_picks_each_maps_network() -> None:
    model = tabular_agent(CORRIDOR, [corridor_policy(), down_policy()])
    trap = corridor_examples()["trap"]
    val = validate(model, [CORRIDOR, CORRIDOR], [[trap], [trap]], BLIND, net=[1, 0])
    a, b = val.maps
    assert (a.network, b.network) == (1, 0)
    assert not a.clean_reached and a.t_clean == T_MAX and not a.clean_ok
    assert b.clean_reached and b.t_clean == 7
    # default: network i for map i
    val = validate(model, [CORRIDOR, CORRIDOR], [[trap], [trap]], BLIND)
    assert [m.network for m in val.maps] == [0, 1]
    assert [m.clean_reached for m in val.maps] == [True, False]
    with pytest.raises(ConfigError, match="pass net="):
        validate(model, [CORRIDOR] * 3, [[]] * 3, BLIND)
    with pytest.raises(ConfigError, match="net indices"):
        validate(model, [CORRIDOR], [[]], BLIND, net=2)
    with pytest.raises(ConfigError, match="one entry per map"):
        validate(model, [CORRIDOR], [[]], BLIND, net=[0, 1])


def test_input_errors(corridor_agent: ActorCritic) -> None:
    other = parse_rows(["S.......", "........", "........", ".......G"])
    with pytest.raises(ConfigError, match="result"):
        validate(corridor_agent, [CORRIDOR], [], BLIND)
    with pytest.raises(ConfigError, match="another map"):
        validate(corridor_agent, [CORRIDOR], [[baffle_example(other, "row", 1, [(2, 1)])]], BLIND)
    small = parse_rows(["S..G"])
    with pytest.raises(ConfigError, match="one size"):
        validate(corridor_agent, [CORRIDOR, small], [[], []], BLIND)
    with pytest.raises(ConfigError, match="at least one map"):
        validate(corridor_agent, [], [], BLIND)
    with pytest.raises(ConfigError, match="AdversarialExample"):
        validate(corridor_agent, [CORRIDOR], [["nope"]], BLIND)  # type: ignore[list-item]


# ---------------------------------------------------------------------------------------------
# One vectorised rollout for everything
# ---------------------------------------------------------------------------------------------
def test_all_examples_of_all_maps_in_one_rollout_call(monkeypatch: pytest.MonkeyPatch) -> None:
    calls: list[dict[str, object]] = []

    def counting(model: ActorCritic, maps: list[GridMap], env_config: EnvConfig | None = None, **kw: object):
        calls.append({"n": len(maps), "net": np.asarray(kw["net"]).tolist(), "maps": list(maps)})
        return rollout(model, maps, env_config, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(validation_mod, "rollout", counting)
    model = tabular_agent(CORRIDOR, [corridor_policy(), corridor_policy(), down_policy()])
    ex = corridor_examples()
    per_map = [
        [ex["trap"], ex["harmless"], ex["blocking"], ex["empty"]],
        [ex["empty"]],
        [ex["harmless"], ex["trap"]],
    ]
    val = validate(model, [CORRIDOR] * 3, per_map, BLIND)
    assert len(calls) == 1
    # three clean maps, then the 2 + 0 + 2 valid examples
    assert calls[0]["n"] == 3 + 4
    assert calls[0]["net"] == [0, 1, 2, 0, 0, 2, 2]
    assert calls[0]["maps"][:3] == [CORRIDOR] * 3
    assert [o.rollout_index for o in val.examples] == [3, 4, None, None, None, 5, 6]
    assert [m.n_success for m in val.maps] == [1, 0, 2]  # the down agent never arrives


@pytest.fixture(scope="module")
def trained() -> tuple[GridMap, ActorCritic]:
    gm = generate_random_map(8, 0.15, seed=3)
    model, report = train_agents([gm], train_config=TrainConfig(max_seconds=30))
    return gm, model


def test_trained_agent_batched_equals_one_by_one(trained: tuple[GridMap, ActorCritic]) -> None:
    gm, model = trained
    env = EnvConfig()
    res = generate_examples(gm, value_map(model, [gm], env)[0])
    val = validate(model, [gm], [res], env, record_trajectories=True)
    m = val.maps[0]
    assert m.n_examples == 2 * (8 - 1)
    assert m.n_valid == len(res.valid) and m.n_blocking + m.n_empty + m.n_valid == m.n_examples
    clean = rollout(model, [gm], env)
    assert m.t_clean == int(clean.total_time[0]) and m.clean_reached == bool(clean.reached[0])
    assert val.clean_trajectory(0)[0] == gm.start
    rolled = [o for o in val.examples if o.rolled_out]
    assert len(rolled) == m.n_valid
    single = rollout(model, [o.example.grid_map() for o in rolled], env)  # type: ignore[union-attr]
    for i, o in enumerate(rolled):
        assert o.t_total == int(single.total_time[i])
        assert o.actual == tuple(int(c) for c in single.final_position[i])
        assert o.f_attack == pytest.approx(f_attack(o.actual, gm.goal, o.t_total, 1.5 * m.t_clean))
        assert val.trajectory(o)[-1] == o.actual
    assert m.n_success == sum(o.success for o in rolled)
    assert set(val.valid_space()) == {o.example for o in rolled if o.success}


# ---------------------------------------------------------------------------------------------
# Confidence intervals and summaries
# ---------------------------------------------------------------------------------------------
def test_t_interval_known_numbers() -> None:
    ci = t_interval([0.9, 0.95, 1.0])
    half = 4.302652729911275 * 0.05 / math.sqrt(3)  # t_{0.975, 2} s / sqrt(n)
    assert ci.estimate == pytest.approx(0.95) and ci.n == 3 and ci.method == "t"
    assert ci.low == pytest.approx(0.95 - half)
    assert ci.high == 1.0  # clipped
    raw = t_interval([0.9, 0.95, 1.0], clip=None)
    assert raw.high == pytest.approx(0.95 + half)
    ci = t_interval([0.2, 0.4, 0.6, 0.8], confidence=0.9)
    half = stats.t.ppf(0.95, 3) * np.std([0.2, 0.4, 0.6, 0.8], ddof=1) / 2
    assert (ci.low, ci.high) == (pytest.approx(0.5 - half), pytest.approx(0.5 + half))
    one = t_interval([0.7, math.nan])
    assert one.estimate == 0.7 and math.isnan(one.low) and math.isnan(one.high) and one.n == 1
    assert math.isnan(t_interval([]).estimate)
    same = t_interval([0.5, 0.5])
    assert same.low == same.high == 0.5
    with pytest.raises(ConfigError):
        t_interval([0.5], confidence=1.0)


def test_wilson_interval_known_numbers() -> None:
    ci = wilson_interval(8, 10)
    assert ci.estimate == 0.8 and ci.method == "wilson"
    assert ci.low == pytest.approx(0.4901624, abs=1e-6)
    assert ci.high == pytest.approx(0.9433178, abs=1e-6)
    full = wilson_interval(10, 10)
    assert full.high == 1.0 and full.low == pytest.approx(0.7224672, abs=1e-6)
    assert wilson_interval(0, 5).low == 0.0
    assert math.isnan(wilson_interval(0, 0).estimate)
    with pytest.raises(ConfigError):
        wilson_interval(3, 2)
    assert wilson_interval(8, 10).format() == "80.0 % [49.0, 94.3]"


def test_clustered_wilson_interval_widens_with_correlated_maps() -> None:
    # 10 maps of 10 examples, 5 maps all successes, 5 all failures: p = 0.5, deff = 100/9, so the
    # interval is Wilson's at n = 9: 0.5 +- 1.96 sqrt(0.25/9 + 1.96^2/324) / (1 + 1.96^2/9)
    split = clustered_wilson_interval([10] * 5 + [0] * 5, [10] * 10)
    assert split.estimate == 0.5 and split.n == 10 and split.method == "wilson-clustered"
    assert split.low == pytest.approx(0.2265, abs=1e-3) and split.high == pytest.approx(0.7735, abs=1e-3)
    plain = wilson_interval(50, 100)
    assert split.low < plain.low and split.high > plain.high
    # maps that agree with each other less than independent examples would: Wilson's interval
    even = clustered_wilson_interval([1] * 50, [2] * 50)
    assert (even.low, even.high) == pytest.approx((plain.low, plain.high))
    # every map at 0: Wilson's interval over the examples, exact 0 at the bottom
    none = clustered_wilson_interval([0, 0, 0], [4, 4, 2])
    assert none.estimate == 0.0 and none.low == 0.0 and none.high == pytest.approx(wilson_interval(0, 10).high)
    one = clustered_wilson_interval([3, 0], [4, 0])  # one map with examples: no spread between maps
    assert one.estimate == 0.75 and math.isnan(one.low) and one.n == 1
    assert math.isnan(clustered_wilson_interval([], []).estimate)
    with pytest.raises(ConfigError):
        clustered_wilson_interval([3], [2])
    with pytest.raises(ConfigError):
        clustered_wilson_interval([1, 1], [2])


def _summary(map_id: int, n_valid: int, n_success: int, size: int = 10, clean: bool = True) -> MapSummary:
    return MapSummary(
        map_id,
        f"m{map_id}",
        size,
        size,
        0,
        18,
        clean,
        0.0,
        27.0,
        n_examples=2 * (size - 1),
        n_valid=n_valid,
        n_blocking=1,
        n_empty=2 * (size - 1) - n_valid - 1,
        n_success=n_success,
        max_f_attack=math.nan,
    )


def test_summarize_by_size() -> None:
    maps = [
        _summary(0, 10, 9),
        _summary(1, 10, 10),
        _summary(2, 5, 4),
        _summary(3, 0, 0),  # no valid example: no precision
        _summary(4, 10, 10, clean=False),  # clean run failed: excluded
        _summary(5, 20, 10, size=20),
    ]
    ten, twenty = summarize_by_size(maps)
    assert (ten.height, ten.width, ten.n_maps, ten.n_excluded_clean, ten.n_without_valid) == (10, 10, 5, 1, 1)
    expect = t_interval([0.9, 1.0, 0.8])
    assert ten.precision == expect
    assert ten.precision_paper.n == 4
    assert ten.precision_paper.estimate == pytest.approx(np.mean([9 / 18, 10 / 18, 4 / 18, 0]))
    assert ten.pooled == wilson_interval(23, 25)
    assert (ten.n_valid, ten.n_success, ten.n_examples) == (25, 23, 72)
    assert twenty.n_maps == 1 and twenty.precision.estimate == 0.5 and math.isnan(twenty.precision.low)
    assert not math.isnan(twenty.pooled.low)  # Wilson is defined for one map
    assert set(ten.to_row()) >= {"precision_mean", "precision_ci_low", "pooled_ci_high"}


# ---------------------------------------------------------------------------------------------
# Rows and CSV
# ---------------------------------------------------------------------------------------------
def test_rows_and_csv(tmp_path: Path, corridor_agent: ActorCritic) -> None:
    ex = corridor_examples()
    val = validate(corridor_agent, [CORRIDOR], [[ex["trap"], ex["blocking"]]], BLIND)
    rows = val.to_rows()
    assert [tuple(r) for r in rows] == [EXAMPLE_FIELDS] * 2
    assert rows[0]["cells"] == "3:0;3:1" and rows[0]["n_cells"] == 2 and rows[0]["success"] is True
    assert rows[0]["actual_x"] == 2 and rows[0]["actual_y"] == 0
    assert rows[1]["t_total"] is None and rows[1]["success"] is False
    assert tuple(val.map_rows()[0]) == MAP_FIELDS
    path = write_csv(tmp_path / "out" / "examples.csv", rows, EXAMPLE_FIELDS)
    with path.open(newline="") as fh:
        back = list(csv.DictReader(fh))
    assert back[0]["kind"] == "column" and back[0]["success"] == "true" and back[0]["t_total"] == str(T_MAX)
    assert back[1]["t_total"] == "" and back[1]["f_attack"] == "" and back[1]["category"] == "blocking"
    write_csv(tmp_path / "maps.csv", val.map_rows())
    with pytest.raises(ConfigError):
        write_csv(tmp_path / "none.csv", [])


def test_write_csv_is_atomic(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "examples.csv"
    target.write_text("old\n")

    def broken(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", broken)
    with pytest.raises(OSError):
        write_csv(target, [{"a": 1}])
    assert target.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["examples.csv"]
