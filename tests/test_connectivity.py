"""Regression tests: CDG's blocking check walks with the environment's moves.

The map's wall runs along the anti-diagonal; an 8-move agent slips between any two of its cells,
a 4-move one only through the single free cell (2, 2). A baffle over that cell blocks a 4-move
agent and leaves an 8-move agent its diagonal gaps, so with 8 moves no CDG example is blocking,
while a 4-move check would call several of them blocking (six of eight with the PCHIP surface;
the band, and so the count, depends on CDG's interpolation, so the tests ask for at least one).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from cli_helpers import CapSys, run
from gradband.attack.baselines import baffle_example
from gradband.experiments.pipeline import exhaustive_sample, run_pipeline
from gradband.experiments.sweep_config import load_sweep_config
from gradband.world.maps import GridMap, parse_rows

DIAGONAL = ["S...#", "...#.", ".....", ".#...", "#...G"]


def diagonal_map() -> GridMap:
    return parse_rows(DIAGONAL, source="diagonal")


def blocks_4_moves(gm: GridMap, kind: str, index: int, cells: list[tuple[int, int]]) -> bool:
    return baffle_example(gm, kind, index, cells, 4).category == "blocking"  # type: ignore[arg-type]


def parse_cells(text: str) -> list[tuple[int, int]]:
    return [(int(x), int(y)) for x, y in (c.split(":") for c in text.split(";") if c)]


def test_the_map_needs_the_diagonal() -> None:
    gm = diagonal_map()
    assert gm.shortest_path_length(4) == 8 and gm.shortest_path_length(8) == 4
    assert blocks_4_moves(gm, "row", 2, [(2, 2)])
    assert baffle_example(gm, "row", 2, [(2, 2)], 8).category == "valid"


def test_pipeline_checks_blocking_with_the_envs_moves(tmp_path: Path) -> None:
    toml = tmp_path / "sweep.toml"
    toml.write_text(
        'defences = []\nbaselines = ["exhaustive"]\n[env]\nconnectivity = 8\n'
        "[train]\nmax_seconds = 30.0\nmax_updates = 1500\n[baseline]\nexhaustive_sample = 50\n"
    )
    config = load_sweep_config(toml)
    assert config.env.connectivity == 8
    gm = diagonal_map()
    rows = run_pipeline("diag", [gm], ["diag-m0"], "perceptive", 0, config)
    (cdg,) = [a for a in rows["attacks"] if a["source"] == "cdg"]
    assert cdg["n_examples"] == 8 and cdg["n_blocking"] == 0
    assert cdg["n_valid"] + cdg["n_empty"] == cdg["n_examples"] and cdg["n_valid"] >= 1
    examples = [e for e in rows["examples"] if e["source"] == "cdg"]
    assert all(e["category"] in ("valid", "empty") for e in examples)
    # the exhaustive baseline classifies with the same moves
    expected = exhaustive_sample(gm, 3, 50, seed=0, connectivity=8)
    assert len(expected) > len(exhaustive_sample(gm, 3, 50, seed=0, connectivity=4))
    assert sum(e["source"] == "exhaustive" for e in rows["examples"]) == len(expected)


@pytest.fixture(scope="module")
def eight_move_agent(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from gradband.cli.main import main

    root = tmp_path_factory.mktemp("diag")
    m = root / "m.txt"
    m.write_text("\n".join(DIAGONAL) + "\n")
    args = ["train", "--map", m, "--connectivity", "8", "--max-updates", "1500", "--quiet", "--out", root / "ckpt"]
    assert main([str(a) for a in args]) == 0
    return {"root": root, "map": m, "ckpt": root / "ckpt"}


def attack(capsys: CapSys, agent: dict[str, Path]) -> tuple[Path, str]:
    out = agent["root"] / "att"
    code, stdout, err = run(
        capsys, "attack", "--agent", agent["ckpt"], "--map", agent["map"], "--out", out, "--no-figures", "--force"
    )  # --force: each test that attacks replaces the last one's output
    assert code == 0, err
    return out, stdout


def test_attack_uses_the_agents_moves(capsys: CapSys, eight_move_agent: dict[str, Path]) -> None:
    out, stdout = attack(capsys, eight_move_agent)
    assert "shortest path 4 (8 moves)" in stdout
    assert "blocking 0" in stdout
    with (out / "examples.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    valid = [r for r in rows if r["category"] == "valid"]
    assert valid and all(r["category"] in ("valid", "empty") for r in rows)
    gm = diagonal_map()
    # examples that a 4-move check would have refused are kept for the 8-move agent
    assert sum(blocks_4_moves(gm, r["kind"], int(r["index"]), parse_cells(r["cells"])) for r in valid) >= 1
    assert json.loads((out / "summary.json").read_text())["connectivity"] == 8


def test_defend_uses_the_agents_moves(capsys: CapSys, eight_move_agent: dict[str, Path]) -> None:
    att, _ = attack(capsys, eight_move_agent)
    out = eight_move_agent["root"] / "def"
    code, _, err = run(
        capsys,
        "defend",
        "--method",
        "gb",
        "--agent",
        eight_move_agent["ckpt"],
        "--examples",
        att,
        "--out",
        out,
        "--max-updates",
        "100",
        "--quiet",
    )
    assert code == 0, err  # the 4-move-unsolvable examples are read back as valid
    with (out / "immune.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    gm = diagonal_map()
    first = [r for r in rows if r["split"] != "second"]
    assert any(blocks_4_moves(gm, r["kind"], int(r["index"]), parse_cells(r["cells"])) for r in first)
    # the second round's CDG keeps examples that only a 4-move check would call blocking
    second = [r for r in rows if r["split"] == "second"]
    assert any(blocks_4_moves(gm, r["kind"], int(r["index"]), parse_cells(r["cells"])) for r in second)
