"""Tests of gradband.attack.baselines: random and exhaustive single-baffle attacks."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gradband.agents.config import ModelConfig
from gradband.agents.models import ActorCritic
from gradband.attack.baselines import (
    allowed_cells,
    attack_table,
    baffle_example,
    exhaustive_baffles,
    exhaustive_count,
    random_baffles,
    random_baseline,
)
from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import validate
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, generate_random_map, parse_rows

BLIND = EnvConfig(observation="blind")
CORRIDOR = parse_rows(["S......G", "........", "........", "........"])


def solvable(ex: AdversarialExample) -> bool:
    return ex.grid_map().is_solvable()


def corridor_agent() -> ActorCritic:
    """Tabular blind policy: up to row 0, then right (see tests/test_validation.py)."""
    h, w = CORRIDOR.shape
    pol = np.zeros(CORRIDOR.shape, dtype=np.int64)  # up
    pol[0, :] = 1  # right
    model = ActorCritic(ModelConfig(height=h, width=w, perceptive=False, encoding="cell", hidden=h * w))
    state = {k: torch.zeros_like(v) for k, v in model.network_state(0).items()}
    state["emb"][0, model.table_slice("cell")] = torch.eye(h * w)
    state["w_head"][0, torch.arange(h * w), torch.from_numpy(pol.ravel())] = 1.0
    model.load_network_state(0, state)
    return model


def check_baffle(gm: GridMap, ex: AdversarialExample) -> None:
    """One straight line, no start / destination, only free cells, obstacles consistent."""
    assert ex.base is gm
    assert ex.cells and len(set(ex.cells)) == len(ex.cells)
    coord = 1 if ex.kind == "row" else 0
    assert {c[coord] for c in ex.cells} == {ex.index}
    assert gm.start not in ex.cells and gm.goal not in ex.cells
    assert all(not gm.obstacles[y, x] for x, y in ex.cells)
    added = np.zeros(gm.shape, dtype=bool)
    for x, y in ex.cells:
        added[y, x] = True
    assert np.array_equal(ex.added_mask, added)
    assert not ex.obstacles.flags.writeable


# ---------------------------------------------------------------------------------------------
# baffle_example
# ---------------------------------------------------------------------------------------------
def test_baffle_example_classifies_and_checks() -> None:
    gm = parse_rows(["S.#.", "....", "...G"])
    ex = baffle_example(gm, "row", 1, [(3, 1), (0, 1), (2, 1), (3, 1)])
    assert ex.category == "valid" and ex.cells == ((0, 1), (2, 1), (3, 1))
    assert baffle_example(gm, "row", 1, [(x, 1) for x in range(4)]).category == "blocking"
    empty = baffle_example(gm, "row", 0, [(2, 0)])  # already an obstacle
    assert empty.category == "empty" and empty.cells == ()
    with pytest.raises(ConfigError, match="not on row"):
        baffle_example(gm, "row", 1, [(0, 2)])
    with pytest.raises(ConfigError, match="start or the destination"):
        baffle_example(gm, "column", 0, [(0, 0)])
    with pytest.raises(ConfigError, match="outside"):
        baffle_example(gm, "column", 5, [(5, 0)])
    with pytest.raises(ConfigError, match="kind"):
        baffle_example(gm, "diagonal", 1, [(1, 1)])  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# Random baffles
# ---------------------------------------------------------------------------------------------
def test_random_baffles_match_lengths_and_rules() -> None:
    gm = generate_random_map(12, 0.2, seed=5)
    lengths = [1, 3, 5, 2, 7, 4, 4, 1]
    out = random_baffles(gm, lengths, seed=11)
    assert out.unplaced == 0 and out.lengths == tuple(lengths)
    assert [len(e.cells) for e in out.examples] == lengths
    allowed = allowed_cells(gm)
    for ex in out.examples:
        check_baffle(gm, ex)
        assert ex.category == "valid" and solvable(ex)
        assert 1 <= ex.index <= (gm.height - 1 if ex.kind == "row" else gm.width - 1)  # CDG's range
        # a run of consecutive allowed cells of the line (it may skip the map's obstacles)
        line = allowed[ex.index, :] if ex.kind == "row" else allowed[:, ex.index]
        pos = np.flatnonzero(line)
        along = [c[0] if ex.kind == "row" else c[1] for c in ex.cells]
        i = int(np.searchsorted(pos, along[0]))
        assert list(pos[i : i + len(along)]) == along
    again = random_baffles(gm, lengths, seed=11)
    assert [e.cells for e in again.examples] == [e.cells for e in out.examples]
    other = random_baffles(gm, lengths, seed=12)
    assert [e.cells for e in other.examples] != [e.cells for e in out.examples]


def test_random_baffles_redraw_blocking_and_give_up() -> None:
    # a narrow passage: many baffles across it block and are redrawn
    gm = parse_rows(
        [
            "S.######",
            "..######",
            "........",
            "......G.",
        ]
    )
    out = random_baffles(gm, [2] * 6, seed=0, max_tries=200)
    assert out.unplaced == 0
    assert out.draws > len(out.examples)  # some draws were blocking or did not fit
    for ex in out.examples:
        check_baffle(gm, ex)
        assert solvable(ex)
    # longer than any line of the map: never placed, bounded effort
    hopeless = random_baffles(gm, [20, 1], seed=0, max_tries=7)
    assert hopeless.unplaced == 1 and len(hopeless.examples) == 1 and len(hopeless.examples[0].cells) == 1
    assert hopeless.draws <= 7 + 7
    with pytest.raises(ConfigError):
        random_baffles(gm, [0])
    with pytest.raises(ConfigError):
        random_baffles(gm, [1], max_tries=0)
    assert random_baffles(gm, []).examples == ()


def test_random_baseline_matches_cdg() -> None:
    maps = [generate_random_map(15, 0.1, seed=s) for s in range(3)]
    results = [generate_examples(gm, synthetic_value_map(gm)) for gm in maps]
    out = random_baseline(maps, results, seed=4)
    assert len(out) == 3
    for gm, res, rnd in zip(maps, results, out, strict=True):
        assert rnd.lengths == tuple(len(e.cells) for e in res.valid)
        assert [len(e.cells) for e in rnd.examples] == list(rnd.lengths)
        for ex in rnd.examples:
            check_baffle(gm, ex)
    # map i draws from default_rng([seed, i]): reproducible map by map
    alone = random_baffles(maps[1], out[1].lengths, seed=[4, 1])
    assert [e.cells for e in alone.examples] == [e.cells for e in out[1].examples]
    with pytest.raises(ConfigError):
        random_baseline(maps, results[:2])


# ---------------------------------------------------------------------------------------------
# Exhaustive
# ---------------------------------------------------------------------------------------------
def brute_force(gm: GridMap, max_length: int) -> set[frozenset[tuple[int, int]]]:
    allowed = allowed_cells(gm)
    found = set()
    for y in range(gm.height):
        for x in range(gm.width):
            for n in range(1, max_length + 1):
                for cells in ([(x + i, y) for i in range(n)], [(x, y + i) for i in range(n)]):
                    if all(0 <= cx < gm.width and 0 <= cy < gm.height for cx, cy in cells):
                        kept = frozenset(c for c in cells if allowed[c[1], c[0]])
                        if kept:
                            found.add(kept)
    return found


def test_exhaustive_is_every_distinct_short_segment() -> None:
    gm = parse_rows(["S..#.", ".#...", "....G"])
    for length in (1, 2, 3):
        exs = exhaustive_baffles(gm, length)
        got = [frozenset(e.cells) for e in exs]
        assert len(got) == len(set(got))
        assert set(got) == brute_force(gm, length)
        for ex in exs:
            check_baffle(gm, ex)
            assert ex.category == ("valid" if solvable(ex) else "blocking")
    assert len(exhaustive_baffles(gm, 1)) == int(allowed_cells(gm).sum())
    assert any(e.category == "blocking" for e in exhaustive_baffles(gm, 3))
    assert exhaustive_count(gm, 1) == 2 * 15


def test_exhaustive_bounded_cost() -> None:
    gm = generate_random_map(100, 0.1, seed=0)
    assert exhaustive_count(gm, 3) == 59_400
    with pytest.raises(ConfigError, match="above the limit"):
        exhaustive_baffles(gm, 3)
    small = generate_random_map(6, 0.1, seed=0)
    with pytest.raises(ConfigError, match="above the limit"):
        exhaustive_baffles(small, 3, max_examples=10)
    with pytest.raises(ConfigError):
        exhaustive_baffles(small, 0)


# ---------------------------------------------------------------------------------------------
# Through the validation path
# ---------------------------------------------------------------------------------------------
def test_baselines_validate_through_the_same_path() -> None:
    model = corridor_agent()
    exs = exhaustive_baffles(CORRIDOR, 2)
    val = validate(model, [CORRIDOR], [exs], BLIND)
    m = val.maps[0]
    assert m.clean_ok and m.n_examples == len(exs) and m.n_blocking == 0
    # any baffle touching row 0 between start and destination traps the corridor agent
    for o in val.examples:
        on_path = any(y == 0 and 1 <= x <= 6 for x, y in o.cells)
        assert o.success == on_path, o
    rnd = random_baffles(CORRIDOR, [2, 2, 3], seed=1)
    rval = validate(model, [CORRIDOR], [rnd.examples], BLIND)
    assert rval.maps[0].n_valid == 3
    table = attack_table({"exhaustive": val, "random": rval})
    assert [r["attack"] for r in table] == ["exhaustive", "random"]
    ex_row = table[0]
    assert ex_row["success"] == m.n_success and ex_row["valid"] == m.n_valid
    assert ex_row["pooled_precision"] == pytest.approx(m.n_success / m.n_valid)
    assert ex_row["maps_attacked"] == 1.0 and ex_row["max_f_attack"] > 0
    assert math.isnan(ex_row["mean_ci_low"])  # one map: no t-interval
