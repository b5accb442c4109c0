"""Tests of ``gradband train`` and ``gradband eval`` (gradband.cli.train), with tiny maps and
budgets of a few seconds."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import math
from pathlib import Path

import pytest

from cli_helpers import CapSys, assert_one_line_error, run, tensorboard_scalars
from gradband.agents.checkpoint import load_checkpoint
from gradband.agents.config import TrainConfig
from gradband.cli import train as train_cli
from gradband.cli.main import build_parser, main
from gradband.world.map_files import load_map
from gradband.world.maps import generate_maps

#: A 5 x 5 snake: shortest path 16; an untrained greedy policy does not follow it.
SNAKE = "S....\n####.\n.....\n.####\n....G\n"
#: A small open map that trains in a second or two.
SMALL = "S....\n.##..\n...#.\n.#...\n....G\n"


def table_rows(out: str) -> list[list[str]]:
    """The data rows of the first table printed (after the header and the dashes line)."""
    lines = out.splitlines()
    assert lines[1].startswith("-")
    rows = []
    for line in lines[2:]:
        tokens = line.split()
        if not tokens or not tokens[0].isdigit():
            break
        rows.append(tokens)
    return rows


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int, str, str]:
    """``train --size 8 --maps 4 --max-seconds 10`` once for the module: (dir, code, out, err)."""
    out_dir = tmp_path_factory.mktemp("train") / "agents"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = main(["train", "--size", "8", "--maps", "4", "--max-seconds", "10", "--out", str(out_dir)])
    return out_dir, code, stdout.getvalue(), stderr.getvalue()


# ---------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------
def test_train_random_maps_writes_checkpoint(trained: tuple[Path, int, str, str]) -> None:
    out_dir, code, out, err = trained
    assert code == 0, err
    ckpt = load_checkpoint(out_dir)
    expected_maps = generate_maps(8, 4, density=0.1, seed=0)
    assert ckpt.maps == expected_maps and ckpt.model.n_models == 4
    assert ckpt.train_config is not None
    assert ckpt.train_config.max_seconds == 10 and ckpt.train_config.seed == 0
    report = ckpt.report
    assert report is not None
    entries = report["maps"]
    assert [e["index"] for e in entries] == [0, 1, 2, 3]  # all four, solved or not
    for e, gm in zip(entries, expected_maps, strict=True):
        assert e["name"] == gm.name and e["digest"] == gm.digest()
        assert e["shortest"] == gm.shortest_path_length()
        assert set(e) >= {"solved", "path_length", "shortest", "solved_at_update", "reached", "final_position"}
        if e["solved"]:
            assert 0 < e["path_length"] <= 1.25 * e["shortest"] and e["solved_at_update"] >= 0
            assert e["final_position"] == list(gm.goal)
        else:
            assert e["solved_at_update"] == -1
    totals = report["totals"]
    assert totals["maps"] == 4 and totals["solved"] == sum(e["solved"] for e in entries)
    assert totals["solved"] + totals["not_solved"] == 4
    assert totals["updates"] >= 1 and totals["samples"] > 0 and totals["seconds"] <= 10 + 5
    # The maps as text files, in network order.
    files = sorted((out_dir / "maps").iterdir())
    assert len(files) == 4 and files[0].name.startswith("000-random-8x8")
    assert [load_map(f) for f in files] == expected_maps
    # Report table: one row per map, then the summary line.
    rows = table_rows(out)
    assert [r[0] for r in rows] == ["0", "1", "2", "3"]
    for r, e in zip(rows, entries, strict=True):
        assert r[1] == e["name"] and r[2] == str(e["shortest"])
        assert ("yes" in r) == e["solved"] and ("NO" in r) == (not e["solved"])
    summary = out.splitlines()[2 + len(rows)]
    assert summary.startswith(f"{totals['solved']}/4 maps well trained")
    assert ("all maps well trained" in summary) == (totals["solved"] == 4)
    assert f"wrote {out_dir}" in out
    # The progress bar went to stderr.
    assert "maps solved" in err and "samples/s" in err


def test_train_text_map(tmp_path: Path, capsys: CapSys) -> None:
    m = tmp_path / "m.txt"
    m.write_text(SMALL)
    out_dir = tmp_path / "agent"
    code, out, err = run(
        capsys,
        "train",
        "--map",
        str(m),
        "--out",
        str(out_dir),
        "--max-seconds",
        "10",
        "--observation",
        "blind",
        "--hidden",
        "32",
        "--quiet",
    )
    assert code == 0, err
    assert err == ""  # --quiet: no progress bar
    ckpt = load_checkpoint(out_dir)
    assert ckpt.maps == [load_map(m)] and ckpt.maps[0].name == "m"
    assert ckpt.env_config.observation == "blind" and ckpt.model_config.hidden == 32
    assert not ckpt.model_config.perceptive
    assert ckpt.report is not None and len(ckpt.report["maps"]) == 1
    assert [r[1] for r in table_rows(out)] == ["m"]
    assert (out_dir / "maps" / "000-m.txt").read_text() == SMALL
    # eval on the agent's own map, and on the map file.
    code, out, err = run(capsys, "eval", "--agent", str(out_dir))
    assert code == 0, err
    rows = table_rows(out)
    assert len(rows) == 1 and rows[0][:2] == ["0", "m"]
    code, out2, _ = run(capsys, "eval", "--agent", str(out_dir), "--map", str(m))
    assert code == 0 and table_rows(out2) == rows


def test_train_not_well_trained_is_listed_and_exits_0(tmp_path: Path, capsys: CapSys) -> None:
    m = tmp_path / "snake.txt"
    m.write_text(SNAKE)
    out_dir = tmp_path / "agent"
    for force in ((), ("--force",)):  # the second run replaces the first checkpoint
        argv = ("train", "--map", str(m), "--out", str(out_dir), "--max-updates", "1", "--quiet", *force)
        code, out, err = run(capsys, *argv)
        assert code == 0, err
        rows = table_rows(out)
        assert len(rows) == 1 and "NO" in rows[0]
        assert "1 NOT well trained" in out and "maps 0" in out
    ckpt = load_checkpoint(out_dir)
    assert ckpt.report is not None and ckpt.report["maps"][0]["solved"] is False
    assert ckpt.report["totals"] == {**ckpt.report["totals"], "maps": 1, "solved": 0, "not_solved": 1, "updates": 1}
    assert [f.name for f in (out_dir / "maps").iterdir()] == ["000-snake.txt"]


def test_train_collision_and_encoding_options(tmp_path: Path, capsys: CapSys) -> None:
    out_dir = tmp_path / "agent"
    code, _, err = run(
        capsys,
        "train",
        "--size",
        "5",
        "--out",
        str(out_dir),
        "--max-updates",
        "2",
        "--quiet",
        "--collision",
        "terminate",
        "--encoding",
        "fourier",
        "--seed",
        "3",
    )
    assert code == 0, err
    ckpt = load_checkpoint(out_dir)
    assert ckpt.env_config.collision == "terminate" and ckpt.model_config.encoding == "fourier"
    assert ckpt.maps == generate_maps(5, 1, density=0.1, seed=3)


# ---------------------------------------------------------------------------------------------
# eval
# ---------------------------------------------------------------------------------------------
def test_eval_prints_per_map(trained: tuple[Path, int, str, str], capsys: CapSys) -> None:
    out_dir = trained[0]
    code, out, err = run(capsys, "eval", "--agent", str(out_dir))
    assert code == 0, err
    header = out.splitlines()[0]
    for column in ("T_total", "final position", "reached"):
        assert column in header
    rows = table_rows(out)
    assert [r[0] for r in rows] == ["0", "1", "2", "3"]
    report = load_checkpoint(out_dir).report
    assert report is not None
    for r, e in zip(rows, report["maps"], strict=True):
        # The greedy rollout is the one the training report recorded.
        reached = "yes" in r
        assert reached == e["reached"]
        if reached:
            assert r[2] == str(e["path_length"])
    n_reached = sum(e["reached"] for e in report["maps"])
    assert out.splitlines()[-1].startswith(f"{n_reached}/4 reached the destination (greedy")


def test_eval_sampled_is_reproducible(trained: tuple[Path, int, str, str], capsys: CapSys) -> None:
    out_dir = trained[0]
    first = run(capsys, "eval", "--agent", str(out_dir), "--sampled", "--seed", "3")
    assert first[0] == 0 and "sampled, seed 3" in first[1]
    assert run(capsys, "eval", "--agent", str(out_dir), "--sampled", "--seed", "3") == first


def test_eval_picks_network_of_map(trained: tuple[Path, int, str, str], capsys: CapSys) -> None:
    out_dir = trained[0]
    files = sorted((out_dir / "maps").iterdir())
    code, out, err = run(capsys, "eval", "--agent", str(out_dir), "--map", str(files[2]))
    assert code == 0, err
    rows = table_rows(out)
    assert len(rows) == 1 and rows[0][0] == "2"
    code, out, _ = run(capsys, "eval", "--agent", str(out_dir), "--net", "1")
    assert code == 0 and [r[0] for r in table_rows(out)] == ["1"]
    code, out, _ = run(
        capsys, "eval", "--agent", str(out_dir), "--map", str(files[2]), "--net", "0", "--max-steps", "3"
    )
    rows = table_rows(out)
    assert code == 0 and rows[0][0] == "0" and rows[0][2] == "3"


def test_eval_bad_input_with_agent(trained: tuple[Path, int, str, str], capsys: CapSys, tmp_path: Path) -> None:
    out_dir = trained[0]
    other = tmp_path / "other.txt"
    other.write_text(SMALL)
    assert_one_line_error(
        *_drop_out(run(capsys, "eval", "--agent", str(out_dir), "--map", str(other))), "5 x 5", "8 x 8"
    )
    same_size = tmp_path / "eight.txt"
    same_size.write_text("S" + "." * 7 + "\n" + ("." * 8 + "\n") * 6 + "." * 7 + "G\n")
    assert_one_line_error(*_drop_out(run(capsys, "eval", "--agent", str(out_dir), "--map", str(same_size))), "--net")
    assert_one_line_error(
        *_drop_out(run(capsys, "eval", "--agent", str(out_dir), "--net", "4")), "--net must be in 0..3"
    )
    assert_one_line_error(*_drop_out(run(capsys, "eval", "--agent", str(out_dir), "--seed", "1")), "--sampled")
    assert_one_line_error(*_drop_out(run(capsys, "eval", "--agent", str(out_dir), "--max-steps", "0")), "--max-steps")


def _drop_out(result: tuple[int, str, str]) -> tuple[int, str]:
    code, out, err = result
    assert out == ""
    return code, err


# ---------------------------------------------------------------------------------------------
# Bad input: exit 2, one line, nothing trained or written
# ---------------------------------------------------------------------------------------------
BAD_TRAIN: dict[str, tuple[list[str], str]] = {
    "no maps": ([], "give --map FILE"),
    "map and size": (["--size", "8", "--map", "{map}"], "not both"),
    "zero maps": (["--size", "8", "--maps", "0"], "--maps must be in 1..100,000"),
    "bad density": (["--size", "8", "--density", "1.5"], "density 1.5"),
    "bad size": (["--size", "0"], "--size must be in 2..1024"),
    "missing map file": (["--map", "{tmp}/missing.txt"], "no such file"),
    "bad map file": (["--map", "{tmp}/bad.txt"], "unknown symbol"),
    "bad movingai file": (["--map", "{tmp}/bad.map"], "bad.map:1"),
    "zero hidden": (["--size", "8", "--hidden", "0"], "--hidden must be at least 1"),
    "zero seconds": (["--size", "8", "--max-seconds", "0"], "--max-seconds"),
    "nan seconds": (["--size", "8", "--max-seconds", "nan"], "--max-seconds"),
    "zero updates": (["--size", "8", "--max-updates", "0"], "--max-updates"),
    "unknown encoding": (["--size", "8", "--encoding", "nope"], "unknown encoding 'nope'"),
    "start with random maps": (["--size", "8", "--start", "0", "0"], "--map FILE only"),
    "endpoints with text map": (["--map", "{map}", "--endpoints", "corners"], "MovingAI .map files only"),
    "scen row without scen": (["--map", "{tmp}/ok.map", "--scen-row", "2"], "--scen-row needs --scen"),
}


@pytest.mark.parametrize("case", sorted(BAD_TRAIN))
def test_train_bad_input(tmp_path: Path, capsys: CapSys, case: str) -> None:
    (tmp_path / "m.txt").write_text(SMALL)
    (tmp_path / "bad.txt").write_text("S.x\n..G\n")
    (tmp_path / "bad.map").write_text("not a map\n")
    (tmp_path / "ok.map").write_text("type octile\nheight 2\nwidth 3\nmap\n...\n...\n")
    argv, fragment = BAD_TRAIN[case]
    argv = [a.format(map=tmp_path / "m.txt", tmp=tmp_path) for a in argv]
    out_dir = tmp_path / "out"
    code, out, err = run(capsys, "train", *argv, "--out", str(out_dir), "--quiet")
    assert_one_line_error(code, err, fragment)
    assert out == ""
    assert not out_dir.exists()


def test_train_refuses_unusable_out_before_training(tmp_path: Path, capsys: CapSys) -> None:
    (tmp_path / "file").write_text("x")
    code, out, err = run(capsys, "train", "--size", "8", "--out", str(tmp_path / "file"))
    assert_one_line_error(code, err, "not a directory")
    full = tmp_path / "full"
    full.mkdir()
    (full / "keep.txt").write_text("precious")
    code, out, err = run(capsys, "train", "--size", "8", "--out", str(full))
    assert_one_line_error(code, err, str(full), "not empty", "--force")
    code, out, err = run(capsys, "train", "--size", "8", "--out", str(full), "--force")
    assert_one_line_error(code, err, str(full), "'keep.txt'", "does not write")  # not ours: not cleared
    assert (full / "keep.txt").read_text() == "precious" and out == ""


def test_eval_missing_agent(tmp_path: Path, capsys: CapSys) -> None:
    code, out, err = run(capsys, "eval", "--agent", str(tmp_path / "nothing"))
    assert_one_line_error(code, err, "no such checkpoint directory")
    assert out == ""


def test_tensorboard_missing_is_one_line(tmp_path: Path, capsys: CapSys, monkeypatch: pytest.MonkeyPatch) -> None:
    import gradband.progress

    monkeypatch.setattr(gradband.progress, "tensorboard_available", lambda: False)
    code, out, err = run(
        capsys, "train", "--size", "8", "--tensorboard", str(tmp_path / "tb"), "--out", str(tmp_path / "out")
    )
    assert_one_line_error(code, err, "pip install 'gradband[tensorboard]'")
    assert not (tmp_path / "out").exists()


@pytest.mark.skipif(importlib.util.find_spec("tensorboard") is None, reason="tensorboard is not installed")
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_tensorboard_logs_scalars(tmp_path: Path, capsys: CapSys) -> None:
    tb = tmp_path / "tb"
    code, _, err = run(
        capsys,
        "train",
        "--size",
        "5",
        "--max-updates",
        "20",
        "--quiet",
        "--tensorboard",
        str(tb),
        "--out",
        str(tmp_path / "out"),
    )
    assert code == 0, err
    assert any(p.name.startswith("events.out.tfevents") for p in tb.rglob("*"))
    scalars = tensorboard_scalars(tb)
    updates = len(scalars["losses/policy"])
    assert updates == int(scalars["charts/updates"][-1][1])  # every update logged (--log-every 1)
    assert {"charts/episodic_return", "charts/episodic_length", "charts/solved_share"} <= set(scalars)
    assert all(1 <= v <= 4 * (5 + 5) for _, v in scalars["charts/episodic_length"])  # T_max = 4 (H + W)


# ---------------------------------------------------------------------------------------------
# Pieces
# ---------------------------------------------------------------------------------------------
def test_budget_eta() -> None:
    progress = train_cli._TrainProgress(2, TrainConfig(max_seconds=100, max_updates=1000), True, None)
    assert progress.budget_left(10, 5.0) == pytest.approx(95.0)  # the wall-time budget ends first
    progress = train_cli._TrainProgress(2, TrainConfig(max_updates=20), True, None)
    assert progress.budget_left(10, 5.0) == pytest.approx(5.0)  # 10 more updates at 0.5 s
    assert progress.budget_left(0, 0.0) == math.inf
    progress({"update": 10.0, "samples": 100.0, "seconds": 1.0, "charts/solved_share": 0.5, "losses/value": 0.1})
    assert progress.solved == 1
    progress.close(2)
    assert train_cli._format_seconds(3725) == "1:02:05" and train_cli._format_seconds(65) == "01:05"


def test_parser_registers_train_and_eval(capsys: CapSys) -> None:
    parser = build_parser()
    for command in ("train", "eval"):
        with pytest.raises(SystemExit) as info:
            parser.parse_args([command, "--help"])
        assert info.value.code == 0
    help_text = capsys.readouterr().out
    for option in ("--tensorboard", "--observation", "--collision", "--encoding", "--max-seconds", "--sampled"):
        assert option in help_text
    code, _, err = run(capsys, "train", "--size", "8", "--observation", "sighted", "--out", "x")
    assert code == 2 and "invalid choice" in err


def test_report_json_is_plain(trained: tuple[Path, int, str, str]) -> None:
    doc = json.loads((trained[0] / "checkpoint.json").read_text())
    assert doc["report"]["criterion"]["path_ratio"] == 1.25
    assert len(doc["report"]["maps"]) == 4


def test_train_and_eval_json(tmp_path: Path, capsys: CapSys, trained: tuple[Path, int, str, str]) -> None:
    m = tmp_path / "snake.txt"
    m.write_text(SNAKE)
    out_dir = tmp_path / "agent"
    code, out, err = run(capsys, "train", "--map", m, "--out", out_dir, "--max-updates", "1", "--quiet", "--json")
    assert code == 0, err
    doc = json.loads(out)  # one JSON object and nothing else
    assert doc["command"] == "train" and doc["out"] == str(out_dir)
    assert doc["totals"] == load_checkpoint(out_dir).report["totals"]  # type: ignore[index]
    assert doc["maps"][0]["solved"] is False and len(doc["map_files"]) == 1
    assert "NOT well trained" in err  # the table and summary line went to stderr

    agents = trained[0]
    code, out, err = run(capsys, "eval", "--agent", agents, "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["command"] == "eval" and doc["mode"] == "greedy" and doc["total"] == 4
    assert doc["reached"] == sum(m["reached"] for m in doc["maps"])
    assert [m["net"] for m in doc["maps"]] == [0, 1, 2, 3]
    assert "reached the destination" in err
