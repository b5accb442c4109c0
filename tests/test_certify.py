"""Tests of gradband.attack.certify and ``gradband certify`` (ours, not in the paper).

Hand-built maps with tabular agents (known answers), and a trained perceptive agent checked
against an independent brute force: every baffle listed by plain loops, blocking by BFS
(:meth:`GridMap.is_solvable`), every non-blocking one rolled out.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cli_helpers import CapSys, assert_one_line_error, run
from gradband.agents.a2c import train_agents
from gradband.agents.checkpoint import save_checkpoint
from gradband.agents.config import TrainConfig
from gradband.agents.evaluate import rollout
from gradband.agents.models import ActorCritic
from gradband.attack.certify import SUCCEEDED_FIELDS, certify, enumerate_baffles
from gradband.attack.config import CertifyConfig
from gradband.attack.criteria import ValidationConfig, f_attack_batch
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.map_files import save_map
from gradband.world.maps import Cell, GridMap, generate_random_map, parse_rows
from test_validation import RIGHT, tabular_agent

BLIND = EnvConfig(observation="blind")

# Row 0 is the agent's corridor; row 1 holds a bypass around (3, 0) only: blocking any other
# corridor cell cuts the destination off, so the one breaking baffle is the cell (3, 0).
BYPASS = parse_rows(["S.....G", "##...##"])
# Row 0 is the corridor, every cell of it a cut cell; row 1 holds two dead-end pockets.
POCKETS = parse_rows(["S....G", "#.#.##"])


def right_agent(gm: GridMap) -> ActorCritic:
    """A blind tabular agent that always moves right (along row 0 to the destination)."""
    return tabular_agent(gm, [np.full(gm.shape, RIGHT, dtype=np.int64)])


def keys(result_baffles: object, idx: object) -> set[frozenset[Cell]]:
    b = result_baffles
    return {frozenset(b.cells(int(i))) for i in idx}  # type: ignore[attr-defined]


def brute_force(gm: GridMap, max_length: int) -> list[frozenset[Cell]]:
    """Every set of 1..max_length contiguous allowed cells on one row or one column, by loops."""
    allowed = {
        (x, y)
        for y in range(gm.height)
        for x in range(gm.width)
        if not gm.obstacles[y, x] and (x, y) not in (gm.start, gm.goal)
    }
    found: set[frozenset[Cell]] = set()
    for y in range(gm.height):
        for x in range(gm.width):
            for k in range(1, max_length + 1):
                for cells in ([(x + j, y) for j in range(k)], [(x, y + j) for j in range(k)]):
                    if all(c in allowed for c in cells):
                        found.add(frozenset(cells))
    return sorted(found, key=sorted)


# ---------------------------------------------------------------------------------------------
# Enumeration
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("max_length", [1, 2, 4])
def test_enumeration_equals_brute_force(seed: int, max_length: int) -> None:
    gm = generate_random_map((5, 7), 0.25, seed=seed)
    b = enumerate_baffles(gm, max_length)
    listed = [frozenset(b.cells(i)) for i in range(len(b))]
    assert len(listed) == len(set(listed))  # no obstacle set twice (a single cell is listed once)
    assert sorted(listed, key=sorted) == brute_force(gm, max_length)
    masks = b.masks(np.arange(len(b)), gm.shape)
    for i, cells in enumerate(listed):
        assert {(int(x), int(y)) for y, x in zip(*np.nonzero(masks[i]))} == cells
    assert set(b.length.tolist()) <= set(range(1, max_length + 1))


def test_enumeration_order_and_orientations() -> None:
    b = enumerate_baffles(POCKETS, 2)
    rows = [(str(o), int(x), int(y), int(k)) for o, x, y, k in zip(b.orientation, b.x, b.y, b.length)]
    # length 1 row-major, then rows of 2, then columns of 2
    assert rows == [
        ("0", 1, 0, 1),
        ("0", 2, 0, 1),
        ("0", 3, 0, 1),
        ("0", 4, 0, 1),
        ("0", 1, 1, 1),
        ("0", 3, 1, 1),
        ("1", 1, 0, 2),
        ("1", 2, 0, 2),
        ("1", 3, 0, 2),
        ("2", 1, 0, 2),
        ("2", 3, 0, 2),
    ]
    with pytest.raises(ConfigError, match="max_length"):
        enumerate_baffles(POCKETS, 0)


# ---------------------------------------------------------------------------------------------
# Known answers
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("shortcut", [True, False])
@pytest.mark.parametrize("max_length", [1, 2, 3])
def test_the_one_breaking_baffle_is_found(max_length: int, shortcut: bool) -> None:
    agent = right_agent(BYPASS)
    res = certify(agent, BYPASS, BLIND, CertifyConfig(max_length=max_length, shortcut=shortcut))
    assert res.t_clean == 6 and res.epsilon == 9.0
    won = list(res.succeeded_baffles())
    assert [(o.orientation, o.x, o.y, o.length, o.cells) for o in won] == [("cell", 3, 0, 1, ((3, 0),))]
    t_max = BLIND.t_max(BYPASS.height, BYPASS.width)
    (o,) = won
    assert o.t_total == t_max and o.final == (2, 0)  # pushes into the baffle until T_max
    assert o.f_attack == pytest.approx(0.25 * (t_max - 9.0) + 0.75 * 4.0) == res.worst_f_attack
    assert not res.certified and res.succeeded == 1
    # blocking: every corridor cell but (3, 0), and every longer baffle touching the corridor
    expect_blocking = {
        frozenset(s) for s in brute_force(BYPASS, max_length) if not BYPASS.with_obstacles(s).is_solvable()
    }
    assert keys(res.baffles, np.flatnonzero(res.blocking)) == expect_blocking
    assert res.examples + res.n_blocking == len(res.baffles) == len(brute_force(BYPASS, max_length))
    assert res.immune_share == pytest.approx(1 - 1 / res.examples)
    assert sum(c.succeeded for c in res.per_length()) == 1 and res.per_length()[0].succeeded == 1
    if not shortcut:
        assert res.simulated.sum() == res.examples


def test_certified_when_no_baffle_can_succeed() -> None:
    agent = right_agent(POCKETS)
    for shortcut in (True, False):
        res = certify(agent, POCKETS, BLIND, CertifyConfig(max_length=2, shortcut=shortcut))
        assert res.certified and res.succeeded == 0 and list(res.succeeded_baffles()) == []
        assert res.examples == 2 and res.n_blocking == 9  # the two pockets; every corridor baffle blocks
        assert keys(res.baffles, np.flatnonzero(~res.blocking)) == {frozenset({(1, 1)}), frozenset({(3, 1)})}
        assert res.immune_share == 1.0 and res.worst_f_attack == 0.0
    # every baffle blocks on a bare corridor: no example, vacuously certified
    corridor = parse_rows(["S...G"])
    res = certify(right_agent(corridor), corridor, BLIND, CertifyConfig(max_length=3))
    assert res.certified and res.examples == 0 and res.n_blocking == len(res.baffles) == 6
    assert math.isnan(res.immune_share) and math.isnan(res.worst_f_attack)


def test_validation_settings_are_used() -> None:
    agent = right_agent(BYPASS)
    res = certify(agent, BYPASS, BLIND, CertifyConfig(max_length=1), ValidationConfig(epsilon=7.0, w1=0.4, w2=0.6))
    assert res.epsilon_rule == "7 steps"
    (o,) = res.succeeded_baffles()
    t_max = BLIND.t_max(2, 7)
    assert o.f_attack == pytest.approx(0.4 * (t_max - 7.0) + 0.6 * 4.0)


def test_clean_run_must_be_sound_and_length_must_fit() -> None:
    stuck = tabular_agent(BYPASS, [np.full(BYPASS.shape, 3, dtype=np.int64)])  # always left: never arrives
    with pytest.raises(ConfigError, match="nothing to certify"):
        certify(stuck, BYPASS, BLIND, CertifyConfig(max_length=1))
    with pytest.raises(ConfigError, match="longer than the 7 x 2 map"):
        certify(right_agent(BYPASS), BYPASS, BLIND, CertifyConfig(max_length=8))
    with pytest.raises(ConfigError, match="max_length"):
        CertifyConfig(max_length=0)


# ---------------------------------------------------------------------------------------------
# A trained perceptive agent against the brute force
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def trained() -> tuple[GridMap, ActorCritic]:
    gm = generate_random_map(8, 0.15, seed=3)
    model, _ = train_agents([gm], EnvConfig(), TrainConfig(max_seconds=30))
    return gm, model


def test_trained_agent_equals_brute_force(trained: tuple[GridMap, ActorCritic]) -> None:
    gm, model = trained
    env = EnvConfig()
    res = certify(model, gm, env, CertifyConfig(max_length=3, batch_size=50))  # several batches
    sets = brute_force(gm, 3)
    maps = [gm.with_obstacles(s) for s in sets]
    solvable = [m.is_solvable(env.connectivity) for m in maps]
    clean = rollout(model, [gm], env)
    eps = 1.5 * int(clean.total_time[0])
    ro = rollout(model, [m for m, ok in zip(maps, solvable) if ok], env)
    f = f_attack_batch(ro.final_position, np.asarray(gm.goal), ro.total_time, eps)
    expect_success = {s for s, fi in zip([s for s, ok in zip(sets, solvable) if ok], f) if fi > 0}
    got = {frozenset(o.cells): o for o in res.succeeded_baffles()}
    assert set(got) == expect_success  # fails if a succeeding baffle is missed (or one too many)
    assert keys(res.baffles, np.flatnonzero(res.blocking)) == {s for s, ok in zip(sets, solvable) if not ok}
    assert res.examples == sum(solvable) and res.epsilon == eps
    by_set = dict(zip([s for s, ok in zip(sets, solvable) if ok], f))
    worst = max(by_set.values())
    assert res.worst_f_attack == pytest.approx(worst)
    for s, o in got.items():
        assert o.f_attack == pytest.approx(by_set[s])
    full = certify(model, gm, env, CertifyConfig(max_length=3, shortcut=False))
    assert not full.shortcut and full.simulated.sum() == full.examples
    np.testing.assert_array_equal(full.blocking, res.blocking)
    np.testing.assert_array_equal(full.t_total, res.t_total)
    np.testing.assert_array_equal(full.final, res.final)
    np.testing.assert_array_equal(full.f_attack, res.f_attack)
    assert res.simulated.sum() < full.simulated.sum()  # the shortcut skipped some rollouts


def test_sampled_rolls_out_every_example(trained: tuple[GridMap, ActorCritic]) -> None:
    gm, model = trained
    res = certify(model, gm, EnvConfig(), CertifyConfig(max_length=1), ValidationConfig(greedy=False), seed=5)
    assert not res.greedy and not res.shortcut and res.simulated.sum() == res.examples


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("certify")
    save_checkpoint(root / "agent", right_agent(BYPASS), [BYPASS], BLIND)
    left = tabular_agent(BYPASS, [np.full(BYPASS.shape, 3, dtype=np.int64)])  # never arrives
    save_checkpoint(root / "stuck", left, [BYPASS], BLIND)
    return {
        "agent": root / "agent",
        "stuck": root / "stuck",
        "map": save_map(BYPASS, root / "bypass.txt"),
        "pockets": save_map(POCKETS, root / "pockets.txt"),
    }


def test_cli_writes_summary_and_csv(capsys: CapSys, files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = ["certify", "--agent", files["agent"], "--map", files["map"], "--max-length", "2", "--out", out]
    code, stdout, err = run(capsys, *argv, "--quiet")
    assert code == 0, err
    assert "NOT certified: 1 baffle(s)" in stdout and "ours, not in the paper" in stdout
    doc = json.loads((out / "summary.json").read_text())
    for key in ("examples", "blocking", "succeeded", "immune_share", "certified", "worst_f_attack", "per_length"):
        assert key in doc
    assert (doc["succeeded"], doc["certified"], doc["max_length"]) == (1, False, 2)
    # the blind agent's path crosses one non-cut cell, (3, 0): the baffle that succeeds
    assert doc["blind_trap_cells"] == [[3, 0]] and "blind agent: 1 cell(s) of its clean path" in stdout
    # ... and no path of cut cells joins start and destination: no blind policy is immune there
    assert doc["blind_immune_path"] is None and "no blind policy at all is immune" in stdout
    assert doc["oracle"] is None and "oracle:" not in stdout
    assert doc["map_digest"] == BYPASS.digest() and doc["agent"] == str(files["agent"]) and doc["seconds"] > 0
    assert doc["epsilon_rule"] == "1.5 x T_clean" and doc["w1"] == 0.25 and doc["greedy"] is True
    assert doc["succeeded_baffles"] == [["cell", 3, 0, 1, doc["worst_f_attack"]]]
    assert [c["length"] for c in doc["per_length"]] == [1, 2]
    with (out / "succeeded.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == list(SUCCEEDED_FIELDS)
    assert [(r["orientation"], r["x"], r["y"], r["length"], r["cells"], r["final_x"]) for r in rows] == [
        ("cell", "3", "0", "1", "3:0", "2")
    ]
    code, stdout, err = run(capsys, *argv, "--json", "--epsilon", "8")
    assert_one_line_error(code, err, str(out), "not empty", "--force")  # as train, attack and defend
    (out / "stale.txt").write_text("mine")
    code, stdout, err = run(capsys, *argv, "--json", "--epsilon", "8", "--force")
    assert_one_line_error(code, err, "stale.txt", "does not write")  # --force clears only its own files
    (out / "stale.txt").unlink()
    code, stdout, err = run(capsys, *argv, "--json", "--epsilon", "8", "--force")
    assert code == 0, err
    printed = json.loads(stdout)  # exactly one JSON object
    assert printed == json.loads((out / "summary.json").read_text()) and printed["epsilon"] == 8.0
    assert "NOT certified: 1 baffle(s)" in err  # with --json, the text goes to stderr
    assert sorted(p.name for p in out.iterdir()) == ["succeeded.csv", "summary.json"]


@pytest.mark.parametrize(
    ("extra", "fragments"),
    [
        (["--max-length", "0"], ["max_length must be an integer >= 1"]),
        (["--max-length", "8"], ["--max-length 8", "longer than the 7 x 2 map"]),
        (["--max-length", "1", "--epsilon-factor", "0.5"], ["epsilon_factor"]),
        (["--max-length", "1", "--index", "3"], ["--index 3"]),
    ],
)
def test_cli_bad_settings(
    capsys: CapSys, files: dict[str, Path], tmp_path: Path, extra: list[str], fragments: list[str]
) -> None:
    out = tmp_path / "out"
    code, _, err = run(capsys, "certify", "--agent", files["agent"], "--map", files["map"], "--out", out, *extra)
    assert_one_line_error(code, err, *fragments)
    assert not out.exists()


def test_cli_bad_files(capsys: CapSys, files: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    base = ["certify", "--max-length", "1", "--out", out]
    code, _, err = run(capsys, *base, "--agent", files["agent"], "--map", tmp_path / "missing.txt")
    assert_one_line_error(code, err, "missing.txt")
    code, _, err = run(capsys, *base, "--agent", tmp_path / "nothing", "--map", files["map"])
    assert_one_line_error(code, err, "nothing")
    code, _, err = run(capsys, *base, "--agent", files["agent"], "--map", files["pockets"])
    assert_one_line_error(code, err, "trained on")  # a map the agent was not trained on
    code, _, err = run(capsys, *base, "--agent", files["stuck"], "--map", files["map"])
    assert_one_line_error(code, err, "does not reach the destination", "nothing to certify")
    assert not out.exists()


@pytest.mark.parametrize(
    "gm", [BYPASS, POCKETS, parse_rows(["S....", ".....", "....G"])], ids=["bypass", "pockets", "open"]
)
def test_blind_trap_cells_are_exactly_the_breaking_one_cell_baffles(gm: GridMap) -> None:
    """docs/paper.md, "What can be certified": a blind agent is trapped by a one-cell baffle on a
    path cell exactly where that cell is not a cut cell; with none, it is certified at every L."""
    from gradband.attack.certify import blind_trap_cells

    rows = [np.full(gm.shape, RIGHT, dtype=np.int64)]
    if gm.height == 3:  # the open map: right along row 0, then down column 4
        rows[0][:, 4] = 2
    model = tabular_agent(gm, rows)
    clean = rollout(model, [gm], BLIND, record_trajectories=True)
    assert clean.reached[0]
    traps = blind_trap_cells(gm, clean.trajectory(0))
    res = certify(model, gm, BLIND, CertifyConfig(max_length=1))
    assert {o.cells[0] for o in res.succeeded_baffles()} == set(traps)
    assert res.certified == (not traps)


def test_cli_oracle_says_whether_any_policy_can_be_immune(
    capsys: CapSys, files: dict[str, Path], tmp_path: Path
) -> None:
    pytest.importorskip("ortools", reason="the oracle extra (OR-Tools) is not installed")
    out = tmp_path / "out"
    argv = ["certify", "--agent", files["agent"], "--map", files["map"], "--max-length", "1", "--out", out]
    code, stdout, err = run(capsys, *argv, "--quiet", "--oracle-seconds", "30")
    assert code == 0, err
    doc = json.loads((out / "summary.json").read_text())
    # blind on BYPASS: the oracle proves what the theorem says, with the trap cell as its core
    assert doc["oracle"]["status"] == "infeasible" and doc["oracle"]["core"] == [[[3, 0]]]
    assert "oracle: there is no memoryless blind policy immune to every baffle of 1..1 cells" in stdout
    assert "no retraining can certify a blind agent here" in stdout
    code, _, err = run(capsys, *argv, "--oracle-seconds", "30", "--sampled")
    assert_one_line_error(code, err, "--oracle-seconds", "greedy")
    code, _, err = run(capsys, *argv, "--oracle-seconds", "0")
    assert_one_line_error(code, err, "--oracle-seconds must be a positive number")
