"""Hostile command lines and environments (issue 29): one seed rule for every command, every
request for maps bounded before anything is allocated, a sweep whose maps cannot exist refused
up front, a full disk or ``ulimit -f`` naming the file, a closed stdout and a deleted working
directory refused, strict numbers in map files. Each case: exit status 2, ONE ``gradband:
error:`` line, no traceback, nothing written."""

from __future__ import annotations

import argparse
import errno
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from cli_helpers import CapSys, assert_one_line_error, leaf_parsers, run
from gradband.atomic import atomic_write_bytes, naming
from gradband.cli.main import error_message
from gradband.cli.options import is_seed_option, seed_type
from gradband.files import decimal_float, decimal_int
from gradband.limits import MAX_SEED, seed_problem
from limited_run import subprocess_env

GiB = 1 << 30


def _seed_options() -> list[tuple[tuple[str, ...], str]]:
    return [
        (path, action.option_strings[0])
        for path, parser in leaf_parsers().items()
        for action in parser._actions
        if action.option_strings and is_seed_option(action.dest)
    ]


# ---------------------------------------------------------------------------------------------
# One seed rule
# ---------------------------------------------------------------------------------------------
def test_every_seed_option_takes_the_one_seed_rule() -> None:
    found = _seed_options()
    # map generate, train, eval, attack, certify, defend (--seed, --map-seed), at least
    assert len(found) >= 7, found
    for path, parser in leaf_parsers().items():
        for action in parser._actions:
            if action.option_strings and is_seed_option(action.dest):
                assert action.type is seed_type, (path, action.option_strings)


@pytest.mark.parametrize("text", ["-1", str(MAX_SEED + 1), str(2**64), "1_0", "\u0663", " 1", "+1", "0x10", "1e3", ""])
@pytest.mark.parametrize(("command", "flag"), _seed_options())
def test_a_bad_seed_is_refused_at_parse_time(
    capsys: CapSys, tmp_path: Path, command: tuple[str, ...], flag: str, text: str
) -> None:
    code, out, err = run(capsys, *command, flag, text)
    assert_one_line_error(
        code, err, f"argument {flag}", "0..9223372036854775807", f"see gradband {' '.join(command)} --help"
    )
    assert out == "" and not any(tmp_path.iterdir())


def test_the_seed_rule_itself() -> None:
    assert seed_type("0") == 0 and seed_type(str(MAX_SEED)) == MAX_SEED
    for bad in ("-1", str(MAX_SEED + 1), "1_0", "\u0661", "", "00000000000000000000001"):
        with pytest.raises(argparse.ArgumentTypeError):
            seed_type(bad)
    assert seed_problem(0) is None and seed_problem(MAX_SEED) is None
    for bad in (-1, MAX_SEED + 1, 1.0, "3", True, None):
        assert seed_problem(bad) is not None


def test_map_generate_with_the_largest_seed_works(capsys: CapSys, tmp_path: Path) -> None:
    code, _, err = run(capsys, "map", "generate", "--size", "6", "--seed", str(MAX_SEED), "--out", tmp_path / "m.txt")
    assert code == 0, err
    assert (tmp_path / "m.txt").is_file()


def test_a_sampled_certification_refuses_a_negative_seed(capsys: CapSys, tmp_path: Path) -> None:
    code, _, err = run(capsys, "certify", "--agent", tmp_path, "--sampled", "--seed", "-1", "--out", tmp_path / "o")
    assert_one_line_error(code, err, "argument --seed")


def test_every_usage_error_is_one_line(capsys: CapSys) -> None:
    for argv in (["train", "--maps", "many"], ["sweep", "--nosuchflag"], ["report"], ["defend", "--method", "nope"]):
        code, _, err = run(capsys, *argv)
        assert_one_line_error(code, err, "--help")


# ---------------------------------------------------------------------------------------------
# Caps before allocation
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["train", "--size", "10", "--maps", "1000000000"], "--maps must be in 1..100,000"),
        (["train", "--size", "1025"], "--size must be in 2..1024"),
        (["train", "--size", "600", "--maps", "1000"], "cells, more than the limit"),
        (["train", "--size", "50", "--maps", "100000"], "GiB of memory, more than the"),
        (["eval", "--agent", "{tmp}", "--size", "1024", "--maps", "100000"], "cells, more than the limit"),
        (["eval", "--agent", "{tmp}", "--size", "8", "--maps", "0"], "--maps must be in 1.."),
    ],
)
def test_map_requests_are_bounded_before_any_work(
    capsys: CapSys, tmp_path: Path, argv: list[str], fragment: str
) -> None:
    out_dir = tmp_path / "out"
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    if argv[0] == "train":
        argv += ["--out", str(out_dir)]
    code, _, err = run(capsys, *argv)
    assert_one_line_error(code, err, fragment)
    assert not out_dir.exists()


def test_training_memory_is_checked_against_the_free_memory(
    capsys: CapSys, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import gradband.cli.train as train_cli

    monkeypatch.setattr(train_cli, "available_memory", lambda: 100 * (1 << 20))
    code, _, err = run(capsys, "train", "--size", "100", "--maps", "16", "--out", tmp_path / "o")
    assert_one_line_error(code, err, "--maps 16 of 100 x 100", "GiB of memory", "0.1 GiB free")
    assert not (tmp_path / "o").exists()
    monkeypatch.setattr(train_cli, "available_memory", lambda: None)  # unknown: only the fixed caps
    code, _, err = run(
        capsys, "train", "--size", "6", "--maps", "1", "--max-updates", "1", "--quiet", "--out", tmp_path / "o"
    )
    assert code == 0, err


def test_the_memory_estimate_counts_the_real_parameters() -> None:
    from gradband.agents.config import ModelConfig, TrainConfig, batched_training_bytes
    from gradband.agents.models import ActorCritic

    for encoding in ("onehot_xy", "cell", "xy+cell", "fourier"):
        for perceptive in (True, False):
            config = ModelConfig(7, 9, encoding=encoding, perceptive=perceptive, hidden=5)
            model = ActorCritic(config, n_models=3)
            assert sum(p.numel() for p in model.parameters()) == 3 * config.parameters_per_network()
    small, big = (batched_training_bytes(n, ModelConfig(1024, 1024), TrainConfig()) for n in (1, 16))
    assert big > 16 * GiB > small


def test_defend_bounds_its_judge_maps(capsys: CapSys, tmp_path: Path) -> None:
    for method in (["gb"], ["certified", "--max-length", "1"]):  # before the agent loads (there is none)
        code, _, err = run(
            capsys,
            *("defend", "--agent", "py:nosuch.module:make", "--method", *method, "--size", "8"),
            *("--judge-maps", "1000000", "--out", tmp_path / "o"),
        )
        assert_one_line_error(code, err, "--judge-maps must be in 0..4,096")


def test_a_pytorch_allocation_failure_is_out_of_memory() -> None:
    import torch

    try:
        torch.empty(1 << 50, dtype=torch.uint8)  # 1 PiB: no machine has it
    except RuntimeError as exc:
        assert error_message(exc) == "out of memory (PyTorch could not allocate a tensor)"
    else:  # pragma: no cover
        pytest.skip("this machine allocated 1 PiB")
    assert error_message(RuntimeError("some other failure")) is None  # still a bug


# ---------------------------------------------------------------------------------------------
# A sweep whose maps cannot exist
# ---------------------------------------------------------------------------------------------
def test_a_sweep_of_impossible_maps_is_refused_before_it_starts(capsys: CapSys, tmp_path: Path) -> None:
    config = tmp_path / "d.toml"
    config.write_text("sizes = [30]\ndensities = [0.1, 0.95]\nmaps_per_size = 4\n")
    code, _, err = run(capsys, "sweep", "--config", config, "--out", tmp_path / "run", "--quiet")
    assert_one_line_error(code, err, "sizes 30, densities 0.95, seeds 0", "cannot be generated", "every job")
    assert not (tmp_path / "run").exists()


def test_the_map_stream_check_passes_the_paper_sizes() -> None:
    from gradband.experiments.sweep import check_map_streams
    from gradband.experiments.sweep_config import SweepConfig, expand_jobs

    check_map_streams(expand_jobs(SweepConfig(sizes=(10, 50, 100), densities=(0.1, 0.3), maps_per_size=4)))


# ---------------------------------------------------------------------------------------------
# The file system refuses a write
# ---------------------------------------------------------------------------------------------
def test_ulimit_f_names_the_file_and_leaves_nothing(tmp_path: Path) -> None:
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192))

    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "gradband",
            "train",
            "--size",
            "10",
            "--maps",
            "2",
            "--max-updates",
            "2",
            "--quiet",
            "--out",
            "X",
        ],
        cwd=tmp_path,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        preexec_fn=limit,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == ["gradband: error: X/weights.safetensors: File too large"]
    assert list(tmp_path.iterdir()) == []


def test_a_full_disk_names_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as info:
        atomic_write_bytes(tmp_path / "r.csv", b"x")
    assert info.value.filename == str(tmp_path / "r.csv") and info.value.errno == errno.ENOSPC
    assert error_message(info.value) == f"{tmp_path / 'r.csv'}: No space left on device"
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(OSError) as info, naming("kept"):
        raise OSError(errno.EIO, "I/O error", "already-named")
    assert info.value.filename == "already-named"


# ---------------------------------------------------------------------------------------------
# The process's own environment
# ---------------------------------------------------------------------------------------------
def _gradband(tmp_path: Path, script: str) -> subprocess.CompletedProcess[str]:
    (tmp_path / "m.txt").write_text("S.\n.G\n")
    return subprocess.run(
        ["bash", "-c", script, "gradband-test", sys.executable],
        cwd=tmp_path,
        env=subprocess_env(),
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_a_closed_stdout_is_refused(tmp_path: Path) -> None:
    proc = _gradband(tmp_path, '"$1" -m gradband map show m.txt >&-')
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        "gradband: error: standard output is closed; redirect it (>/dev/null) instead of closing it"
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.txt"]


def test_a_deleted_working_directory_is_refused(tmp_path: Path) -> None:
    proc = _gradband(tmp_path, 'mkdir gone && cd gone && rmdir ../gone && "$1" -m gradband map check ../m.txt')
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.splitlines() == [
        "gradband: error: the working directory no longer exists; change to a directory that exists and run again"
    ]


# ---------------------------------------------------------------------------------------------
# Numbers in map files
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("height", ["1_0", "\u0661", "\uff11", "2.0", "0x2", "+2_"])
def test_movingai_headers_take_ascii_decimal_integers_only(capsys: CapSys, tmp_path: Path, height: str) -> None:
    path = tmp_path / "m.map"
    path.write_text(f"type octile\nheight {height}\nwidth 2\nmap\n..\n..\n", encoding="utf-8")
    code, _, err = run(capsys, "map", "check", path)
    assert_one_line_error(code, err, "m.map:2", "height")


def test_scenario_fields_take_ascii_decimals_only(tmp_path: Path) -> None:
    from gradband.errors import MapError
    from gradband.world.movingai import load_scen

    (tmp_path / "m.map").write_text("type octile\nheight 2\nwidth 2\nmap\n..\n..\n")
    scen = tmp_path / "m.scen"
    for fields in (
        "0\tm.map\t2\t2\t0\t0\t1_0\t1\t1.0",
        "0\tm.map\t2\t2\t0\t0\t1\t1\t1_0.5",
        "\u0660\tm.map\t2\t2\t0\t0\t1\t1\t1",
    ):
        scen.write_text(f"version 1\n{fields}\n", encoding="utf-8")
        with pytest.raises(MapError, match="m.scen:2"):
            load_scen(scen)


def test_decimal_numbers() -> None:
    assert decimal_int("12") == 12 and decimal_int("-3") == -3
    assert decimal_float("1e3") == 1000.0 and decimal_float(".5") == 0.5 and decimal_float("inf") == float("inf")
    for bad in ("1_0", "\u0661", " 1", "1 ", "", "0x1"):
        with pytest.raises(ValueError):
            decimal_int(bad)
    for bad in ("1_0.5", "\u0661.0", "1e", "--1", "1.0 "):
        with pytest.raises(ValueError):
            decimal_float(bad)


def test_a_json_map_with_nan_names_its_file_once(capsys: CapSys, tmp_path: Path) -> None:
    path = tmp_path / "n.json"
    path.write_text('{"rows": ["S.", ".G"], "start": [NaN, 0]}')
    code, _, err = run(capsys, "map", "check", path)
    assert_one_line_error(code, err, "NaN is not a JSON number")
    assert err.count("n.json") == 1, err


def test_an_atomic_write_never_replaces_a_pipe_or_a_directory(tmp_path: Path) -> None:
    import stat

    pipe = tmp_path / "p.csv"
    os.mkfifo(pipe)
    (tmp_path / "d.csv").mkdir()
    for target, kind in ((pipe, "not a regular file"), (tmp_path / "d.csv", "a directory")):
        with pytest.raises(FileExistsError) as info:
            atomic_write_bytes(target, b"x")
        assert info.value.filename == str(target) and kind in str(info.value.strerror)
    assert stat.S_ISFIFO(os.lstat(pipe).st_mode) and (tmp_path / "d.csv").is_dir()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.csv", "p.csv"]
    os.symlink(tmp_path / "elsewhere.csv", tmp_path / "link.csv")  # a link is replaced, not followed
    atomic_write_bytes(tmp_path / "link.csv", b"y")
    assert (tmp_path / "link.csv").read_bytes() == b"y" and not (tmp_path / "link.csv").is_symlink()
