"""Tests of ``gradband defend`` (gradband.cli.defend)."""

from __future__ import annotations

import csv
import importlib.util
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch

from cli_helpers import CapSys, run, tensorboard_scalars
from cli_helpers import assert_one_line_error as _assert_one_line_error
from gradband.agents.a2c import train_agents
from gradband.agents.checkpoint import load_checkpoint, save_checkpoint
from gradband.agents.config import TrainConfig
from gradband.agents.evaluate import rollout
from gradband.agents.models import ActorCritic
from gradband.cli.defend import _rule_to_epsilon
from gradband.cli.main import build_parser, main
from gradband.world.env import EnvConfig
from gradband.world.map_files import save_map
from gradband.world.maps import generate_random_map, parse_rows

BLIND = EnvConfig(observation="blind")
# A small map with a few obstacles (so the gradient band, and so the baffles, are partial). The
# blind agent (position only) is stopped for good by a baffle on its path, so most of CDG's
# examples succeed against it and V has a train and a test part.
CLEAN = parse_rows(["S.#...", "...#..", "....#.", "......", "....#.", ".#...G"])


@pytest.fixture(scope="module", autouse=True)
def _one_thread() -> Iterator[None]:
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def attacked(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A clean blind agent on CLEAN, a two-network copy, a foreign agent and their attack outputs."""
    root = tmp_path_factory.mktemp("defend")
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model, report = train_agents([CLEAN], BLIND, TrainConfig(seed=0, max_seconds=30))
        assert report.solved.all()
        save_checkpoint(root / "agent", model, [CLEAN], BLIND, TrainConfig(seed=0))
        net = model.unstack()[0]
        save_checkpoint(root / "two", ActorCritic.stack([net, net]), [CLEAN, CLEAN], BLIND, TrainConfig(seed=0))
        other = generate_random_map(6, 0.1, seed=7)
        save_checkpoint(root / "foreign", ActorCritic(model.config, n_models=1), [other], BLIND)
        save_map(CLEAN, root / "m.txt")
        for args in (
            ("--agent", root / "agent", "--out", root / "att"),
            ("--agent", root / "two", "--index", "0", "--out", root / "att0"),
            ("--agent", root / "two", "--index", "1", "--out", root / "att1", "--epsilon-factor", "2"),
        ):
            code = main([str(a) for a in ("attack", "--map", root / "m.txt", "--no-figures", *args)])
            assert code == 0
    finally:
        torch.set_num_threads(n)
    rows = read_csv(root / "att" / "examples.csv")
    assert sum(r["success"] == "true" for r in rows) >= 3  # V holds a train and a test part
    return {
        "root": root,
        "agent": root / "agent",
        "two": root / "two",
        "foreign": root / "foreign",
        "att": root / "att",
        "att0": root / "att0",
        "att1": root / "att1",
    }


def test_registered() -> None:
    assert "defend" in build_parser().format_help()


@pytest.mark.parametrize("method", ["gb", "traditional", "gr", "gb-iterated"])
def test_defend_writes_everything_and_the_checkpoint_loads_back(
    capsys: CapSys, attacked: dict[str, Path], tmp_path: Path, method: str
) -> None:
    out = tmp_path / method
    code, stdout, err = run(
        capsys,
        "defend",
        "--method",
        method,
        "--agent",
        attacked["agent"],
        "--examples",
        attacked["att"],
        "--out",
        out,
        "--max-updates",
        "400",
        "--gr-updates",
        "20",
        "--rounds",
        "3",
    )
    assert code == 0, err
    assert "maps well trained" in err  # the progress bar
    if method == "gb-iterated":  # ours: one line and one rounds.csv row per round
        rounds = read_csv(out / "rounds.csv")
        assert [int(r["round"]) for r in rounds] == list(range(1, len(rounds) + 1)) and len(rounds) <= 3
        assert "round 1: retrained 1/1 map(s)" in err
        assert all(f"round {r['round']}:" in err for r in rounds)
        assert len(rounds) == 3 or rounds[-1]["n_train_success"] == "0"
    else:
        assert not (out / "rounds.csv").exists()
    ck = load_checkpoint(out / "agent", expect_maps=[CLEAN])
    assert ck.extra["defence"]["method"] == method and ck.train_config is not None
    rows = read_csv(out / "immune.csv")
    assert rows and {r["split"] for r in rows} >= {"train", "test"}
    assert all(r["method"] == method for r in rows)
    # the loaded agent predicts exactly what was measured in memory
    maps = [CLEAN.with_obstacles([tuple(int(v) for v in c.split(":")) for c in r["cells"].split(";")]) for r in rows]
    ro = rollout(ck.model, maps, BLIND)
    assert ro.total_time.tolist() == [int(r["t_total"]) for r in rows]
    assert ro.final_position.tolist() == [[int(r["actual_x"]), int(r["actual_y"])] for r in rows]
    for r in rows:
        assert (r["immune"] == "true") == (float(r["f_attack"]) == 0.0)
        if r["split"] != "second":
            assert float(r["f_attack_clean"]) > 0
    test_digests = {r["digest"] for r in rows if r["split"] == "test"}
    assert not test_digests & {r["digest"] for r in rows if r["trained"] == "true"}
    (mrow,) = read_csv(out / "maps.csv")
    assert mrow["defended"] == "true" and int(mrow["n_test"]) == sum(r["split"] == "test" for r in rows)
    doc = json.loads((out / "summary.json").read_text())
    assert doc["method"] == method and doc["valid_space_mismatches"] == 0
    assert doc["epsilon_rule"] == "1.5 x T_clean (clean agent)"  # taken from the attack's summary
    assert doc["summary"]["n_defended"] == 1 and doc["totals"]["seconds_per_map"] > 0
    assert "immune precision, fair" in stdout and "paper protocol" in stdout and "second-round" in stdout
    assert not list(out.rglob("*.tmp"))


def test_several_maps_in_one_job(capsys: CapSys, attacked: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "two"
    code, stdout, err = run(
        capsys,
        "defend",
        "--method",
        "gb",
        "--agent",
        attacked["two"],
        "--examples",
        attacked["att1"],
        "--examples",
        attacked["att0"],
        "--out",
        out,
        "--epsilon-factor",
        "1.5",
        "--no-second-round",
        "--quiet",
    )
    assert code == 0, err
    assert err == ""  # --quiet
    ck = load_checkpoint(out / "agent")
    assert ck.model.n_models == 2 and ck.extra["defence"]["networks"] == [1, 0]
    doc = json.loads((out / "summary.json").read_text())
    assert doc["totals"]["defended"] == 2 and "second-round" not in stdout
    # the two attack outputs used different eps rules: without an explicit one, refused
    code, _, err = run(
        capsys,
        "defend",
        "--method",
        "gb",
        "--agent",
        attacked["two"],
        "--examples",
        attacked["att1"],
        "--examples",
        attacked["att0"],
        "--out",
        tmp_path / "x",
    )
    assert_one_line_error(code, err, "eps rules")


def test_bad_input(capsys: CapSys, attacked: dict[str, Path], tmp_path: Path) -> None:
    base = ("defend", "--method", "gb", "--agent", attacked["agent"], "--out", tmp_path / "o")
    code, _, err = run(capsys, *base, "--examples", tmp_path / "missing")
    assert_one_line_error(code, err, "not a directory")
    (tmp_path / "empty").mkdir()
    code, _, err = run(capsys, *base, "--examples", tmp_path / "empty")
    assert_one_line_error(code, err, "summary.json")
    code, _, err = run(
        capsys,
        "defend",
        "--method",
        "gb",
        "--agent",
        attacked["foreign"],
        "--examples",
        attacked["att"],
        "--out",
        tmp_path / "o",
    )
    assert_one_line_error(code, err, "no network trained on the attacked map")
    code, _, err = run(capsys, *base, "--examples", attacked["att"], "--test-fraction", "1.5")
    assert_one_line_error(code, err, "test_fraction")
    code, _, err = run(capsys, *base, "--examples", attacked["att"], "--epsilon", "30", "--epsilon-factor", "2")
    assert_one_line_error(code, err, "not both")
    code, _, err = run(capsys, *base, "--examples", attacked["att"], "--examples", attacked["att"])
    assert_one_line_error(code, err, "same network")
    code, _, err = run(capsys, *base, "--examples", attacked["att"], "--max-updates", "0")
    assert_one_line_error(code, err, "--max-updates")
    code, _, err = run(
        capsys,
        "defend",
        "--method",
        "gb",
        "--agent",
        tmp_path / "nope",
        "--examples",
        attacked["att"],
        "--out",
        tmp_path / "o",
    )
    assert_one_line_error(code, err, "nope")
    code, _, err = run(
        capsys,
        "defend",
        "--method",
        "bogus",
        "--agent",
        attacked["agent"],
        "--examples",
        attacked["att"],
        "--out",
        tmp_path / "o",
    )
    assert code == 2 and "invalid choice" in err
    (tmp_path / "afile").write_text("x")
    code, _, err = run(
        capsys,
        "defend",
        "--method",
        "gb",
        "--agent",
        attacked["agent"],
        "--examples",
        attacked["att"],
        "--out",
        tmp_path / "afile",
    )
    assert_one_line_error(code, err, "not a directory")

    # a damaged attack directory: a missing column, a tampered example map
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(attacked["att"], bad)
    rows = read_csv(bad / "examples.csv")
    with (bad / "examples.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, [k for k in rows[0] if k != "cells"], extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    code, _, err = run(capsys, *base, "--examples", bad)
    assert_one_line_error(code, err, "missing column", "cells")
    shutil.rmtree(bad)
    shutil.copytree(attacked["att"], bad)
    row = next(r for r in rows if r["category"] == "valid" and r["file"])
    text = (bad / row["file"]).read_text().splitlines()
    # one more obstacle that keeps the map solvable (so only the digest check can catch it)
    from gradband.errors import MapError
    from gradband.world.maps import parse_rows

    def tampered(x: int, y: int) -> list[str]:
        return text[:y] + [text[y][:x] + "#" + text[y][x + 1 :]] + text[y + 1 :]

    def solvable(rows: list[str]) -> bool:
        try:
            return parse_rows(rows).is_solvable()
        except MapError:  # parse_rows refuses unsolvable maps
            return False

    x, y = next(
        (x, y) for y, line in enumerate(text) for x, ch in enumerate(line) if ch == "." and solvable(tampered(x, y))
    )
    text = tampered(x, y)
    (bad / row["file"]).write_text("\n".join(text) + "\n")
    code, _, err = run(capsys, *base, "--examples", bad)
    assert_one_line_error(code, err, "differs from the example")
    assert not (tmp_path / "o" / "agent").exists()


def test_rule_to_epsilon() -> None:
    assert _rule_to_epsilon("1.5 x T_clean") == (1.5, None)
    assert _rule_to_epsilon("2 x T_clean") == (2.0, None)
    assert _rule_to_epsilon("30 steps") == (None, 30.0)
    assert _rule_to_epsilon("something else") == (None, None) == _rule_to_epsilon(None)
    assert np.isfinite(_rule_to_epsilon("1e1 steps")[1])  # type: ignore[arg-type]


def assert_one_line_error(code: int, err: str, *fragments: str) -> None:
    """One error line; blank lines left by the closed progress bar do not count."""
    _assert_one_line_error(code, err, *fragments, ignore_blank_lines=True)


def test_out_is_checked_before_the_retraining(
    capsys: CapSys, attacked: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An --out that cannot be created stops the command before any retraining (one line, exit 2)."""
    import importlib

    def no_defence(*args: object, **kwargs: object) -> None:
        raise AssertionError("the retraining started")

    monkeypatch.setattr(importlib.import_module("gradband.defence.defend"), "defend", no_defence)
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / "out"
    code, _, err = run(
        capsys, "defend", "--method", "gb", "--agent", attacked["agent"], "--examples", attacked["att"], "--out", out
    )
    assert_one_line_error(code, err, f"{out}: cannot create the output directory")


def test_json_summary_and_force(capsys: CapSys, attacked: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "out"
    argv = ("defend", "--method", "gb", "--agent", attacked["agent"], "--examples", attacked["att0"], "--out", out)
    code, stdout, err = run(capsys, *argv, "--no-second-round", "--quiet", "--json")
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc == {"command": "defend", "out": str(out), **json.loads((out / "summary.json").read_text())}
    assert "immune precision, fair" in err
    code, stdout, err = run(capsys, *argv, "--no-second-round", "--quiet")
    _assert_one_line_error(code, err, str(out), "not empty", "--force")
    (out / "agent" / "stale.txt").write_text("old")
    code, stdout, err = run(capsys, *argv, "--no-second-round", "--quiet", "--force")
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["agent", "immune.csv", "maps.csv", "summary.json"]
    assert not (out / "agent" / "stale.txt").exists()


@pytest.mark.skipif(importlib.util.find_spec("tensorboard") is None, reason="tensorboard is not installed")
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_tensorboard_logs_the_retraining_and_its_results(
    capsys: CapSys, attacked: dict[str, Path], tmp_path: Path
) -> None:
    tb = tmp_path / "tb"
    argv = ("defend", "--method", "gb", "--agent", attacked["agent"], "--examples", attacked["att0"])
    code, _, err = run(capsys, *argv, "--out", tmp_path / "out", "--quiet", "--json", "--tensorboard", tb)
    assert code == 0, err
    scalars = tensorboard_scalars(tb)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())["summary"]
    fair = scalars["defence/gb/results/immune_fair"]
    assert len(fair) == 1 and fair[0][1] == pytest.approx(summary["immune_fair"], abs=1e-6)
    assert "defence/gb/losses/policy" in scalars and "defence/gb/results/retention" in scalars
