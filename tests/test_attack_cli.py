"""Tests of ``gradband attack`` (gradband.cli.attack)."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest

from cli_helpers import CapSys, assert_one_line_error, run
from gradband.agents.a2c import train_agents
from gradband.agents.checkpoint import save_checkpoint
from gradband.agents.config import TrainConfig
from gradband.agents.models import ActorCritic
from gradband.cli.main import build_parser
from gradband.world.env import EnvConfig
from gradband.world.map_files import load_map, save_map
from gradband.world.maps import generate_random_map, parse_rows

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FIGURES = ("value_contour.png", "value_surface.png", "band.png", "trajectories.png")


@pytest.fixture(scope="module")
def agent(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A briefly trained agent on an 8 x 8 map, a two-network checkpoint, and a foreign map."""
    root = tmp_path_factory.mktemp("attack")
    gm = generate_random_map(8, 0.15, seed=3)
    other = generate_random_map(8, 0.15, seed=4)
    env = EnvConfig()
    model, _ = train_agents([gm], env, TrainConfig(max_seconds=30))
    save_checkpoint(root / "ckpt", model, [gm], env)
    two = ActorCritic.stack([ActorCritic(model.config, n_models=1, seed=1), model.unstack()[0]])
    save_checkpoint(root / "two", two, [other, gm], env)
    return {
        "root": root,
        "map": save_map(gm, root / "m.txt"),
        "other": save_map(other, root / "other.txt"),
        "ckpt": root / "ckpt",
        "two": root / "two",
    }


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


def test_registered() -> None:
    help_text = build_parser().format_help()
    assert "attack" in help_text


def test_attack_writes_everything(capsys: CapSys, agent: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    code, stdout, err = run(capsys, "attack", "--agent", agent["ckpt"], "--map", agent["map"], "--out", out)
    assert code == 0, err
    gm = load_map(agent["map"])
    rows = read_csv(out / "examples.csv")
    assert len(rows) == (gm.height - 1) + (gm.width - 1)  # the paper's 2 (N - 1) examples
    assert list(rows[0]) == [
        "kind",
        "index",
        "n_cells",
        "cells",
        "category",
        "t_total",
        "actual_x",
        "actual_y",
        "reached",
        "epsilon",
        "f_attack",
        "success",
        "file",
    ]
    assert [r["kind"] for r in rows] == ["row"] * 7 + ["column"] * 7
    for r in rows:
        if r["category"] == "empty":
            assert r["file"] == "" and r["t_total"] == ""
            continue
        path = out / r["file"]
        assert path.name == f"{r['kind']}_{int(r['index']):02d}.txt"
        text = path.read_text().splitlines()
        cells = [tuple(int(v) for v in c.split(":")) for c in r["cells"].split(";")]
        assert len(cells) == int(r["n_cells"])
        assert all(text[y][x] == "#" and not gm.obstacles[y, x] for x, y in cells)
        if r["category"] == "valid":
            assert load_map(path).is_solvable()
            assert r["t_total"] != "" and r["success"] in ("true", "false")
            assert (float(r["f_attack"]) > 0) == (r["success"] == "true")
        else:
            assert r["category"] == "blocking" and r["t_total"] == ""
    for name in FIGURES:
        assert (out / name).read_bytes()[:8] == PNG_MAGIC
    doc = json.loads((out / "summary.json").read_text())
    ms = doc["map_summary"]
    assert ms["n_examples"] == len(rows)
    assert ms["n_valid"] == sum(r["category"] == "valid" for r in rows)
    assert ms["n_success"] == sum(r["success"] == "true" for r in rows)
    assert doc["epsilon_rule"] == "1.5 x T_clean" and doc["network"] == 0
    assert "generation precision" in stdout and "valid" in stdout and "blocking" in stdout
    assert not list(out.rglob("*.tmp"))


def test_attack_with_baselines_and_options(capsys: CapSys, agent: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "b"
    code, stdout, err = run(
        capsys,
        "attack",
        "--agent",
        agent["ckpt"],
        "--map",
        agent["map"],
        "--out",
        out,
        "--baselines",
        "--epsilon-factor",
        "2",
        "--no-figures",
        "--exhaustive-length",
        "2",
    )
    assert code == 0, err
    assert not any((out / name).exists() for name in FIGURES)
    doc = json.loads((out / "summary.json").read_text())
    assert [a["attack"] for a in doc["attacks"]] == ["CDG", "random", "exhaustive (<= 2 cells)"]
    assert doc["epsilon_rule"] == "2 x T_clean"
    rnd = read_csv(out / "baselines" / "random.csv")
    exh = read_csv(out / "baselines" / "exhaustive.csv")
    cdg = read_csv(out / "examples.csv")
    cdg_valid = sorted(int(r["n_cells"]) for r in cdg if r["category"] == "valid")
    rnd_lengths = sorted(int(r["n_cells"]) for r in rnd)
    if any("could not be placed" in note for note in doc["notes"]):
        assert len(rnd_lengths) < len(cdg_valid)
    else:
        assert rnd_lengths == cdg_valid  # one random baffle per valid CDG example, same length
    assert all(r["category"] == "valid" for r in rnd)
    assert exh and all(1 <= int(r["n_cells"]) <= 2 for r in exh)
    for name in ("CDG", "random", "exhaustive"):
        assert name in stdout
    # absolute epsilon; the exhaustive baseline skipped when over its limit
    code, stdout, err = run(
        capsys,
        "attack",
        "--agent",
        agent["ckpt"],
        "--map",
        agent["map"],
        "--out",
        tmp_path / "c",
        "--baselines",
        "--epsilon",
        "40",
        "--no-figures",
        "--max-exhaustive",
        "5",
    )
    assert code == 0, err
    assert "exhaustive: skipped" in stdout
    assert json.loads((tmp_path / "c" / "summary.json").read_text())["epsilon_rule"] == "40 steps"
    assert not (tmp_path / "c" / "baselines" / "exhaustive.csv").exists()


def test_network_index(capsys: CapSys, agent: dict[str, Path], tmp_path: Path) -> None:
    # Without --index: the network trained on --map, named on stderr (issue 30).
    code, _, err = run(
        capsys, "attack", "--agent", agent["two"], "--map", agent["map"], "--out", tmp_path / "x", "--no-figures"
    )
    assert code == 0, err
    assert f"network 1 of {agent['two']} was trained on it (of 2; --index picks another)" in err
    assert json.loads((tmp_path / "x" / "summary.json").read_text())["network"] == 1
    code, _, err = run(
        capsys, "attack", "--agent", agent["two"], "--map", agent["map"], "--out", tmp_path / "q", "--no-figures", "-q"
    )
    assert code == 0 and err == ""  # --quiet: no word on the network picked
    other = tmp_path / "other.txt"
    other.write_text("S....\n.....\n....G\n")
    code, _, err = run(capsys, "attack", "--agent", agent["two"], "--map", other, "--out", tmp_path / "w")
    assert_one_line_error(code, err, "none of its 2 networks was trained on", "maps holds them")
    assert not (tmp_path / "w").exists()
    code, _, err = run(
        capsys,
        "attack",
        "--agent",
        agent["two"],
        "--map",
        agent["map"],
        "--out",
        tmp_path / "y",
        "--index",
        "1",
        "--no-figures",
    )
    assert code == 0, err
    assert json.loads((tmp_path / "y" / "summary.json").read_text())["network"] == 1
    code, _, err = run(
        capsys,
        "attack",
        "--agent",
        agent["two"],
        "--map",
        agent["map"],
        "--out",
        tmp_path / "z",
        "--index",
        "0",
    )
    assert_one_line_error(code, err, "trained on map")
    code, _, err = run(
        capsys,
        "attack",
        "--agent",
        agent["two"],
        "--map",
        agent["map"],
        "--out",
        tmp_path / "z",
        "--index",
        "5",
    )
    assert_one_line_error(code, err, "holds 2 network")
    assert not (tmp_path / "z").exists()


def test_bad_inputs_exit_2_with_one_line(capsys: CapSys, agent: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = run(capsys, "attack", "--agent", empty, "--map", agent["map"], "--out", out)
    assert_one_line_error(code, err, "checkpoint.json")
    code, _, err = run(capsys, "attack", "--agent", tmp_path / "missing", "--map", agent["map"], "--out", out)
    assert_one_line_error(code, err, "no such checkpoint")
    code, _, err = run(capsys, "attack", "--agent", agent["ckpt"], "--map", agent["other"], "--out", out)
    assert_one_line_error(code, err, "trained on map")
    code, _, err = run(capsys, "attack", "--agent", agent["ckpt"], "--map", tmp_path / "nope.txt", "--out", out)
    assert_one_line_error(code, err, "no such file")
    code, _, err = run(
        capsys, "attack", "--agent", agent["ckpt"], "--map", agent["map"], "--out", out, "--epsilon-factor", "0.5"
    )
    assert_one_line_error(code, err, "epsilon_factor")
    small = save_map(parse_rows(["S..", "..G"]), tmp_path / "small.txt")
    code, _, err = run(capsys, "attack", "--agent", agent["ckpt"], "--map", small, "--out", out)
    assert_one_line_error(code, err, "trained on map")
    assert not out.exists()
    code, _, err = run(capsys, "attack", "--map", agent["map"], "--out", out)
    assert code == 2 and "--agent" in err


def test_failed_csv_write_leaves_no_partial_file(
    capsys: CapSys, agent: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = os.replace

    def failing(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> None:
        if str(dst).endswith("examples.csv"):
            raise OSError(28, "No space left on device", str(dst))
        real(src, dst)

    monkeypatch.setattr(os, "replace", failing)
    out = tmp_path / "out"
    code, _, err = run(capsys, "attack", "--agent", agent["ckpt"], "--map", agent["map"], "--out", out, "--no-figures")
    assert_one_line_error(code, err, "No space left on device")
    assert not (out / "examples.csv").exists()
    assert not list(out.rglob("*.tmp")) and not list(out.glob(".examples.csv*"))


def test_out_is_checked_before_the_attack(
    capsys: CapSys, agent: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An --out that cannot be created stops the command before CDG runs (one line, exit 2)."""
    import gradband.attack.cdg as cdg

    def no_cdg(*args: object, **kwargs: object) -> None:
        raise AssertionError("CDG ran")

    monkeypatch.setattr(cdg, "generate_examples", no_cdg)
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "out"
    code, _, err = run(capsys, "attack", "--agent", agent["ckpt"], "--map", agent["map"], "--out", out)
    assert_one_line_error(code, err, f"{out}: cannot create the output directory")


def attack(capsys: CapSys, agent: dict[str, Path], out: Path, *extra: str) -> tuple[int, str, str]:
    """``gradband attack`` of the fixture's agent on its map into ``out``, with ``extra`` options."""
    return run(capsys, "attack", "--agent", agent["ckpt"], "--map", agent["map"], "--out", out, *extra)


def test_attack_method_cdg_path_fits_the_greedy_path(capsys: CapSys, agent: dict[str, Path], tmp_path: Path) -> None:
    """``--method cdg-path`` (ours) fits the clean greedy path's cells, not CDG's descent: it must
    not fall back to CDG."""
    from gradband.agents.checkpoint import load_checkpoint
    from gradband.agents.evaluate import rollout
    from gradband.attack.cdg_path import path_cells

    code, _, err = attack(capsys, agent, tmp_path / "cdg", "--no-figures")
    assert code == 0, err
    code, stdout, err = attack(capsys, agent, tmp_path / "path", "--method", "cdg-path", "--baselines")
    assert code == 0, err
    cdg = json.loads((tmp_path / "cdg" / "summary.json").read_text())
    doc = json.loads((tmp_path / "path" / "summary.json").read_text())
    assert cdg["method"] == "cdg" and doc["method"] == "cdg-path"
    assert doc["cdg_config"]["path_fit"] == "trajectory"
    gm = load_map(agent["map"])
    ckpt = load_checkpoint(agent["ckpt"], expect_maps=gm)
    clean = rollout(ckpt.model, [gm], ckpt.env_config, record_trajectories=True)
    cells = [list(map(float, c)) for c in path_cells(clean.trajectory(0))]
    if tuple(gm.goal) not in {tuple(map(int, c)) for c in cells}:
        cells.append([float(gm.goal[0]), float(gm.goal[1])])  # include_destination
    assert doc["fit_points"] == cells
    assert cdg["fit_points"] != cells
    assert doc["attacks"][0]["attack"] == "CDG-path (ours)"
    assert "CDG-path (ours) examples:" in stdout
    for name in FIGURES:
        assert (tmp_path / "path" / name).read_bytes()[:8] == PNG_MAGIC


def test_attack_method_and_path_fit_options(capsys: CapSys, agent: dict[str, Path], tmp_path: Path) -> None:
    sub = next(a for a in build_parser()._subparsers._group_actions if a.choices)  # type: ignore[union-attr]
    text = sub.choices["attack"].format_help()
    assert "cdg-path" in text and "ours" in text and "--path-fit" in text
    code, _, err = attack(capsys, agent, tmp_path / "x", "--method", "cgd")
    assert code == 2 and "argument --method: invalid choice: 'cgd'" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
    code, _, err = attack(capsys, agent, tmp_path / "r", "--method", "cdg-path", "--path-fit", "ridge", "--no-figures")
    assert code == 0, err
    doc = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert doc["cdg_config"]["path_fit"] == "ridge" and doc["method"] == "cdg-path"


def test_json_summary_on_stdout_and_force_leaves_no_stale_files(
    capsys: CapSys, agent: dict[str, Path], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    argv = ("attack", "--agent", agent["ckpt"], "--map", agent["map"], "--out", out)
    code, stdout, err = run(capsys, *argv, "--baselines", "--exhaustive-length", "2", "--json")
    assert code == 0, err
    doc = json.loads(stdout)  # exactly one JSON object, nothing else on stdout
    assert doc == {
        **json.loads((out / "summary.json").read_text()),
        **{k: doc[k] for k in ("command", "out", "figures")},
    }
    assert doc["command"] == "attack" and doc["out"] == str(out) and len(doc["figures"]) == len(FIGURES)
    assert "generation precision" in err  # the human summary went to stderr
    assert (out / "baselines").is_dir() and all((out / f).is_file() for f in FIGURES)

    code, stdout, err = run(capsys, *argv, "--no-figures")
    assert_one_line_error(code, err, str(out), "not empty", "--force")
    assert stdout == "" and (out / "baselines").is_dir()  # refused: nothing touched

    code, stdout, err = run(capsys, *argv, "--no-figures", "--force")
    assert code == 0, err
    left = sorted(p.name for p in out.iterdir())
    assert left == ["examples", "examples.csv", "summary.json"]  # no old PNGs, no old baselines/
