"""Hostile input to ``gradband sweep``: sweep configurations, run directories and result
databases, each through the command line (``gradband sweep --config F --out D``): exit status 2,
one ``gradband: error:`` line naming the file, no traceback, nothing half-written, bounded time.
The cases that used to exhaust memory or run for minutes (a huge ``maps_per_size``, a 200,000-part
dotted key) also run in a subprocess under an address-space limit. Two real sweeps on one run
directory: the second is refused while the first runs. Then property-based fuzzing of
:func:`~gradband.experiments.sweep_config.load_sweep_config`: a configuration or ConfigError,
never another exception.

Tests run as root here, where permission bits do not stop writes: a read-only directory or
database is made with ``chattr +i`` (immutable; refused even to root), and a full disk with a
small tmpfs mount; each test is skipped where that is not possible. The disk-full case also runs
everywhere with SQLite's own page limit (``PRAGMA max_page_count``) standing in for the disk: that
is a simulation (the store is opened with the limit by a patched constructor), labelled so.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cli_helpers import CapSys, assert_one_line_error, run
from gradband.agents.config import _MAX_AREA, MAX_SEED, ModelConfig, TrainConfig
from gradband.errors import ConfigError
from gradband.experiments import store as store_module
from gradband.experiments.store import ResultStore, StoreError
from gradband.experiments.sweep import LOCK_FILE, SweepError, _RunLock, run_sweep, sweep_summary
from gradband.experiments.sweep_config import (
    CONFIG_LIMIT,
    MAX_AGENTS,
    MAX_CONFIG_LINES,
    MAX_JOBS,
    MAX_KEY_PARTS,
    MAX_LIST,
    MAX_NESTING,
    Execution,
    SweepConfig,
    expand_jobs,
    job_count,
    load_sweep_config,
    parse_sweep_toml,
)
from gradband.limits import MAX_MAGNITUDE, MAX_STEPS
from gradband.world.env import EnvConfig
from gradband.world.maps import MAX_SIZE
from limited_run import run_limited
from limited_run import subprocess_env as env_with_tests

TESTS = Path(__file__).parent
SECONDS = 1.0  # every refusal of a configuration takes milliseconds; the bugs took 15 s, or minutes
STORE_SECONDS = 5.0  # a refusal by the store: the run's setup (its code revision, from git) first
FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
FAKE = ("--job-fn", "fake_jobs:fake_job", "--quiet")

#: A tiny sweep: 1 size x 4 maps, 1 map per job, one preset: 4 jobs.
TINY = SweepConfig(
    sizes=(10,), maps_per_size=4, maps_per_job=1, presets=("blind",), defences=("gb",), execution=Execution(workers=1)
)


def timed_run(capsys: CapSys, *argv: str | Path, seconds: float = SECONDS) -> tuple[int, str, str]:
    start = time.perf_counter()
    result = run(capsys, *argv)
    assert time.perf_counter() - start < seconds, argv
    return result


def write_config(tmp_path: Path, content: str | bytes, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content, encoding="utf-8")
    return path


def digest_tree(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest() for p in root.rglob("*") if p.is_file()
    }


# ---------------------------------------------------------------------------------------------
# 1. The configuration file: size, encoding, structure, counts (one line, exit 2, fast)
# ---------------------------------------------------------------------------------------------
ALL_SIZES = ", ".join(str(n) for n in range(4, MAX_SIZE + 1))

CONFIG_CASES: dict[str, tuple[str | bytes, str]] = {
    "maps_per_size 10^20": ("maps_per_size = 99999999999999999999", "key 'maps_per_size': expected at most 1,000,000"),
    "agents over the cap": (
        "sizes = [10, 20, 30]\nmaps_per_size = 1000000\n",
        f"is 6,000,000 agents to train, more than the limit of {MAX_AGENTS:,}",
    ),
    # maps_per_size keeps its default: the file's 'sizes' is named as where the product came from
    "every size x default maps": (f"sizes = [{ALL_SIZES}]", "key 'maps_per_size': 1,000 maps x 1021 size(s)"),
    "jobs over the cap": (
        "sizes = [10]\nmaps_per_size = 100000\nmaps_per_job = 1\n",
        f"key 'maps_per_job': 1 map(s) per job gives 200,000 jobs, more than the limit of {MAX_JOBS:,}",
    ),
    "seeds list too long": (
        f"seeds = [{', '.join(map(str, range(MAX_LIST + 1)))}]",
        f"key 'seeds': expected a list of at most {MAX_LIST:,} items, got 10,001 items",
    ),
    "seed beyond 2**63": ("seeds = [9223372036854775808]", "key 'seeds': expected items of at most"),
    "negative seed": ("seeds = [-1]", "key 'seeds': expected a list of integers >= 0, got [-1]"),
    "size beyond the largest map": ("sizes = [10, 2000]", "key 'sizes': expected items of at most 1,024, got 2000"),
    "workers 10^5": ("[execution]\nworkers = 100000", "key 'execution.workers': expected at most 1,024"),
    "dotted key of 200,000 parts": ("a" + ".a" * 200_000 + " = 1\n", ":1: a dotted key of more than 16 parts"),
    "quoted dotted key": ("x = 1\n" + '"a".' * 50 + '"b" = 1\n', ":2: a dotted key of more than 16 parts"),
    "table header of 1,000 parts": ("[" + ".".join(["t"] * 1000) + "]\n", ":1: a dotted key of more than 16 parts"),
    "array nested 100,000 deep": (
        "sizes = " + "[" * 100_000 + "]" * 100_000,
        ":1: arrays or tables nested more than 32",
    ),
    "inline tables nested deeply": ("a = " + "{b = " * 5000 + "1" + "}" * 5000, "nested more than 32 deep"),
    "nested across lines": ("x = 1\nsizes = [\n" + "[\n" * 40 + "]\n" * 40 + "]\n", ":34: arrays or tables nested"),
    "5,000-digit integer": ("maps_per_size = " + "9" * 5000, ":1: a bare key or number of more than 256 characters"),
    "too many lines": ("\n" * (MAX_CONFIG_LINES + 5), f":{MAX_CONFIG_LINES + 1}: more than 10,000 lines"),
    "too many strings": ("x = [" + '"a",' * 200_000 + "]", ":1: more than 100,000 strings"),
    "too many items": ("x = [" + "1," * 200_000 + "]", ":1: more than 100,000 list items"),
    "too many arrays": ("x = [" + "[]," * 150_000 + "]", ":1: more than 100,000 arrays and tables"),
    "UTF-16": ("sizes = [10]\n".encode("utf-16"), "not a UTF-8 text file (invalid byte at offset 0)"),
    "binary": (bytes(range(256)) * 16, "not a UTF-8 text file (invalid byte at offset 128)"),
    "NUL bytes": (b"sizes = [10]\x00\n", "not valid TOML"),
    "too big": (
        b"#" * (CONFIG_LIMIT + 1),
        "more than the limit of 1,048,576 bytes (1.0 MiB) for a sweep configuration",
    ),
    "invalid TOML": ("sizes = [10,", "not valid TOML"),
    "unterminated string then depth": ('x = """abc\n' + "[" * 5000, "not valid TOML"),
    "huge unknown key": ('"' + "k" * 100_000 + '" = 1', "unknown key 'kkkkkkkk"),
    "date value": ("maps_per_size = 1979-05-27", "key 'maps_per_size': expected an integer >= 1, got datetime.date"),
    "section not a table": ("train = 3", "key 'train': expected a table [train]"),
}


@pytest.mark.parametrize("name", list(CONFIG_CASES))
def test_bad_config_files_are_one_line(name: str, tmp_path: Path, capsys: CapSys) -> None:
    content, fragment = CONFIG_CASES[name]
    path = write_config(tmp_path, content)
    out = tmp_path / "run"
    code, stdout, err = timed_run(capsys, "sweep", "--config", path, "--out", out, *FAKE)
    assert_one_line_error(code, err, str(path), fragment)
    assert len(err) < 600  # one readable line, not a repr of the input
    assert stdout == ""
    assert not out.exists()


def test_config_that_is_not_a_regular_file(tmp_path: Path, capsys: CapSys) -> None:
    cases = {tmp_path / "dir.toml": "is a directory", tmp_path / "missing.toml": "no such file"}
    (tmp_path / "dir.toml").mkdir()
    if os.path.exists("/dev/zero"):
        (tmp_path / "zero.toml").symlink_to("/dev/zero")
        cases[tmp_path / "zero.toml"] = "character device"
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "fifo.toml")
        cases[tmp_path / "fifo.toml"] = "named pipe"
    for path, fragment in cases.items():
        code, _, err = timed_run(capsys, "sweep", "--config", path, "--out", tmp_path / "run", *FAKE)
        assert_one_line_error(code, err, str(path), fragment)
    assert not (tmp_path / "run").exists()


def test_limits_allow_every_real_configuration(tmp_path: Path) -> None:
    """The bounds refuse only what no sweep needs: the committed configurations, the paper's
    sweep, long list and many-line files, quoted keys with dots, nested but shallow values."""
    for path in sorted((TESTS.parent / "results").rglob("config.toml")) + sorted(
        (TESTS.parent / "configs").glob("*.toml")
    ):
        load_sweep_config(path)
    text = "\n".join(
        [
            "# " + "comment with [[[ brackets ]]] and a.b.c.d.e.f.g.h.i.j.k.l.m.n.o.p.q.r.s" * 3,
            f"seeds = [{', '.join(map(str, range(MAX_LIST)))}]",
            "densities = [0.1, 0.2, 1.5e-1, 0.000001]",
            'map_files = ["a.b.c.d.e.f.g.h.i.j.k.l.m.n.o.p.q.r.s.t/*.map"]',
            "",
            "[execution]",
            'ray_address = """multi',
            "line [[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[[ string",
            '"""',
            "# " + "x" * 5000,
        ]
        + ["#"] * (MAX_CONFIG_LINES - 20)
    )
    config = load_sweep_config(write_config(tmp_path, text), {"sizes": [10], "maps_per_size": 1})
    assert len(config.seeds) == MAX_LIST and config.execution.ray_address.startswith("multi\nline [[[")
    paper = SweepConfig()
    assert job_count(paper) == len(expand_jobs(paper)) == 640
    # Nesting up to the bound parses (and is then refused as a value, by its key).
    deep = "x = " + "[" * MAX_NESTING + "]" * MAX_NESTING
    assert parse_sweep_toml(deep, "t")["x"] is not None
    key = ".".join(["k"] * MAX_KEY_PARTS) + " = 1"
    assert parse_sweep_toml(key, "t")
    with pytest.raises(ConfigError, match="nested more than 32"):
        parse_sweep_toml("x = " + "[" * (MAX_NESTING + 1) + "]" * (MAX_NESTING + 1), "t")


@pytest.mark.parametrize(
    "config",
    [
        TINY,
        SweepConfig(sizes=(10, 20, 30), maps_per_size=10, maps_per_job=3, seeds=(0, 5), densities=(0.1, 0.2)),
        SweepConfig(sizes=(8,), maps_per_size=7, maps_per_job=7, presets=("perceptive",)),
        SweepConfig(sizes=(8,), maps_per_size=7, maps_per_job=100),
    ],
)
def test_job_count_is_the_length_of_the_job_list(config: SweepConfig) -> None:
    assert job_count(config) == len(expand_jobs(config))


def test_map_file_job_count_and_caps(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    maps = tmp_path / "maps"
    maps.mkdir()
    for i, rows in enumerate(["S.\n.G\n", "S..\n..G\n", "S.\n.G\n", "S.\n.G\n"]):
        (maps / f"m{i}.txt").write_text(rows)
    config = dataclasses.replace(TINY, sizes=(10,), map_files=(str(maps),), pairs_per_map=1, maps_per_job=2)
    jobs = expand_jobs(config)
    assert job_count(config, {(2, 2): 3, (3, 3): 1}) == len(jobs) == 3
    from gradband.experiments import sweep_config

    monkeypatch.setattr(sweep_config, "MAX_MAP_FILES", 3)
    with pytest.raises(ConfigError, match="key 'map_files': .* gives more than 3 map files"):
        expand_jobs(config)
    monkeypatch.setattr(sweep_config, "MAX_MAP_FILES", 100)
    monkeypatch.setattr(sweep_config, "MAX_JOBS", 2)
    with pytest.raises(ConfigError, match="key 'maps_per_job': 2 map\\(s\\) per job gives 3 jobs"):
        expand_jobs(config)


# ---------------------------------------------------------------------------------------------
# 4. Settings that used to crash later: refused by the dataclasses, attributed to the key
# ---------------------------------------------------------------------------------------------
SETTING_CASES: dict[str, tuple[str, str]] = {
    "env.max_steps 10^12": ("[env]\nmax_steps = 1000000000000", "max_steps must be at most 1,000,000"),
    "env.step_cost nan": ("[env]\nstep_cost = nan", "step_cost must be a finite number"),
    "env.goal_reward inf": ("[env]\ngoal_reward = inf", "goal_reward must be a finite number"),
    "env.collision_penalty -inf": ("[env]\ncollision_penalty = -inf", "collision_penalty must be a finite number"),
    "env.shaping_scale 1e300": ("[env]\nshaping_scale = 1e300", "shaping_scale must be a finite number"),
    "env.shaping_gamma nan": ("[env]\nshaping_gamma = nan", "shaping_gamma must be in (0, 1]"),
    "train.lr nan": ("[train]\nlr = nan", "lr must be a finite number in (0, 1,000,000]"),
    "train.lr inf": ("[train]\nlr = inf", "lr must be a finite number"),
    "train.entropy_coef -1": ("[train]\nentropy_coef = -1.0", "entropy_coef must be a finite number in [0,"),
    "train.entropy_coef nan": ("[train]\nentropy_coef = nan", "entropy_coef must be a finite number"),
    "train.value_coef -0.5": ("[train]\nvalue_coef = -0.5", "value_coef must be a finite number in [0,"),
    "train.value_coef inf": ("[train]\nvalue_coef = inf", "value_coef must be a finite number"),
    "train.max_grad_norm 0": ("[train]\nmax_grad_norm = 0", "max_grad_norm must be a finite number in (0,"),
    "train.max_grad_norm nan": ("[train]\nmax_grad_norm = nan", "max_grad_norm must be a finite number"),
    "train.path_ratio inf": ("[train]\npath_ratio = inf", "path_ratio must be a finite number in [1,"),
    "train.path_ratio nan": ("[train]\npath_ratio = nan", "path_ratio must"),
    "train.gamma nan": ("[train]\ngamma = nan", "gamma must be in (0, 1]"),
    "train.n_envs 10^9": ("[train]\nn_envs = 1000000000", "n_envs must be at most 1,048,576"),
    "train.n_steps 10^6": ("[train]\nn_steps = 1000000", "n_steps must be at most 4,096"),
    "train.episode_horizon 10^9": (
        "[train]\nepisode_horizon = 1000000000",
        "episode_horizon must be at most 1,000,000",
    ),
    "train.tail_max_envs 10^9": ("[train]\ntail_max_envs = 1000000000", "tail_max_envs must be at most 1,048,576"),
    "train.max_updates 10^12": ("[train]\nmax_updates = 1000000000000", "max_updates must be at most"),
    "train.eval_every 10^12": ("[train]\neval_every = 1000000000000", "eval_every must be at most"),
    "train.area_per_env_block 10^9": ("[train]\narea_per_env_block = 1000000000", "area_per_env_block must be at most"),
    "train.max_seconds nan": ("[train]\nmax_seconds = nan", "max_seconds must be a positive number"),
    "model.value_scale inf": ("[model]\nvalue_scale = inf", "value_scale must be a finite number"),
    "model.value_scale nan": ("[model]\nvalue_scale = nan", "value_scale must be positive"),
    "model.hidden 10^8": ("[model]\nhidden = 100000000", "hidden must be at most 4096"),
    "model.fourier_features 10^6": ("[model]\nfourier_features = 1000000", "fourier_features must be in 1..1024"),
    "model.fourier_features 0": ("[model]\nfourier_features = 0", "fourier_features must be in 1..1024"),
}


@pytest.mark.parametrize("name", list(SETTING_CASES))
def test_bad_settings_are_refused_naming_the_key(name: str, tmp_path: Path, capsys: CapSys) -> None:
    content, fragment = SETTING_CASES[name]
    path = write_config(tmp_path, content)
    code, _, err = timed_run(capsys, "sweep", "--config", path, "--out", tmp_path / "run", *FAKE)
    assert_one_line_error(code, err, f"{path}: key '{name.split()[0]}': {fragment}")
    assert not (tmp_path / "run").exists()


def test_dataclass_bounds_in_code() -> None:
    """Built in code the dataclasses refuse the same values (checked in __post_init__), with the
    fields the sweep derives (model.n_actions, train.seed) included; the bounds are the ones a
    checkpoint's metadata is checked against."""
    bad: list[tuple[type, dict[str, Any], str]] = [
        (EnvConfig, {"max_steps": MAX_STEPS + 1}, "max_steps must be at most"),
        (EnvConfig, {"step_cost": math.nan}, "step_cost"),
        (EnvConfig, {"goal_reward": MAX_MAGNITUDE * 2}, "goal_reward"),
        (TrainConfig, {"seed": -1}, "seed must be an integer in 0..9223372036854775807"),
        (TrainConfig, {"seed": MAX_SEED + 1}, "seed must be an integer in"),
        (TrainConfig, {"lr": -1.0}, "lr must be positive"),
        (TrainConfig, {"max_grad_norm": -1.0}, "max_grad_norm"),
        (ModelConfig, {"height": 4, "width": 4, "n_actions": 5}, "n_actions must be 4 or 8, got 5"),
        (ModelConfig, {"height": 4, "width": 4, "n_actions": 0}, "n_actions must be 4 or 8"),
        (ModelConfig, {"height": 4, "width": 4, "value_scale": math.inf}, "value_scale"),
        (ModelConfig, {"height": 4, "width": 4, "hidden": 4097}, "hidden must be at most 4096"),
    ]
    for cls, kwargs, message in bad:
        with pytest.raises(ConfigError, match=message):
            cls(**kwargs)
    # The largest legal values are accepted.
    EnvConfig(max_steps=MAX_STEPS, step_cost=-MAX_MAGNITUDE, goal_reward=MAX_MAGNITUDE)
    TrainConfig(seed=MAX_SEED, n_steps=4096, entropy_coef=0.0, value_coef=0.0, path_ratio=MAX_MAGNITUDE)
    ModelConfig(4, 4, n_actions=8, hidden=4096, fourier_features=1024, value_scale=MAX_MAGNITUDE)
    assert _MAX_AREA == MAX_SIZE * MAX_SIZE
    from gradband.agents import checkpoint

    assert checkpoint._RANGES[("env_config", "max_steps")][1] == MAX_STEPS
    assert checkpoint._RANGES[("model_config", "hidden")][1] == 4096


# ---------------------------------------------------------------------------------------------
# Memory: the cases that built the job list first, under an address-space limit
# ---------------------------------------------------------------------------------------------
def test_huge_sweeps_are_refused_under_a_memory_limit(tmp_path: Path) -> None:
    texts = {
        "maps_per_size 10^20": "maps_per_size = 99999999999999999999",
        "maps_per_size 10^6 x every size": f"sizes = [{ALL_SIZES}]\nmaps_per_size = 1000000\nmaps_per_job = 1000000",
        "dotted key 200,000": "a" + ".a" * 200_000 + " = 1\n",
        "nested 100,000": "sizes = " + "[" * 100_000 + "]" * 100_000,
    }
    cases = {}
    for i, (name, text) in enumerate(texts.items()):
        path = write_config(tmp_path, text, f"c{i}.toml")
        cases[name] = ["sweep", "--config", str(path), "--out", str(tmp_path / f"run{i}"), *FAKE]
    if not os.path.exists("/proc/self/status"):
        pytest.skip("needs /proc/self/status")
    limit = 512 << 20  # headroom above what the imports use
    results = run_limited(
        cases,
        limit,
        env_with_tests(),
        relative=True,
        preload=("gradband.cli.sweep", "gradband.experiments.sweep"),
        timeout=120,
    )
    for name, result in results.items():
        assert result["code"] == 2, (name, result)
        lines = result["err"].splitlines()
        assert len(lines) == 1 and lines[0].startswith("gradband: error: "), (name, result["err"])
        assert result["seconds"] < SECONDS, (name, result["seconds"])
    assert not any((tmp_path / f"run{i}").exists() for i in range(len(texts)))


# ---------------------------------------------------------------------------------------------
# 2. One sweep per run directory
# ---------------------------------------------------------------------------------------------
def _start_cli_sweep(run_dir: Path, config: Path, sleep: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "gradband", "sweep", "--config", str(config), "--out", str(run_dir), *FAKE],
        env=env_with_tests(GRADBAND_FAKE_SLEEP=str(sleep)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the driver and its workers
    )


def _wait_for(predicate: Any, proc: subprocess.Popen[str], timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return
        if proc.poll() is not None:
            _, err = proc.communicate()
            pytest.fail(f"sweep exited early ({proc.returncode}): {err}")
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()
    pytest.fail("timed out")


def _locked_by(run_dir: Path, pid: int) -> bool:
    try:
        return (run_dir / LOCK_FILE).read_text().strip() == str(pid) and (run_dir / "results.sqlite").exists()
    except OSError:
        return False


def _done(db: Path) -> int:
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            return int(con.execute("SELECT COUNT(*) FROM jobs WHERE status = 'done'").fetchone()[0])
        finally:
            con.close()
    except sqlite3.Error:
        return 0


@contextlib.contextmanager
def _reaped(proc: subprocess.Popen[str]) -> Iterator[subprocess.Popen[str]]:
    try:
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()


def test_a_second_sweep_on_a_running_directory_is_refused(tmp_path: Path, capsys: CapSys) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(
        "sizes = [10]\nmaps_per_size = 4\nmaps_per_job = 1\npresets = ['blind']\n[execution]\nworkers = 1\n"
    )
    run_dir = tmp_path / "run"
    with _reaped(_start_cli_sweep(run_dir, config, sleep=1.0)) as first:
        _wait_for(lambda: _locked_by(run_dir, first.pid), first)
        for extra in (("--resume",), ()):
            code, _, err = timed_run(capsys, "sweep", "--config", config, "--out", run_dir, *extra, *FAKE)
            assert_one_line_error(code, err, str(run_dir), f"another sweep (pid {first.pid}) is running")
        code, _, err = timed_run(capsys, "sweep", "--out", run_dir, "--resume", *FAKE)  # the saved configuration
        assert_one_line_error(code, err, f"pid {first.pid}")
        _, err = first.communicate(timeout=120)
        assert first.returncode == 0, err
    # Every job ran once, by the first sweep; the lock is gone with it, so a resume goes ahead.
    with ResultStore(run_dir / "results.sqlite") as s:
        assert s.query("SELECT COUNT(*) FROM jobs")[0][0] == 4
        assert s.query("SELECT COUNT(*) FROM maps")[0][0] == 4
    assert (run_dir / "sweep.log").read_text().count(" done in ") == 4
    assert not (run_dir / LOCK_FILE).exists()
    code, out, _ = run(capsys, "sweep", "--out", run_dir, "--resume", *FAKE)
    assert code == 0 and "4 of 4 job(s) done" in out


def test_a_killed_sweep_leaves_no_lock(tmp_path: Path, capsys: CapSys) -> None:
    config = tmp_path / "tiny.toml"
    config.write_text(
        "sizes = [10]\nmaps_per_size = 4\nmaps_per_job = 1\npresets = ['blind']\n[execution]\nworkers = 1\n"
    )
    run_dir = tmp_path / "run"
    with _reaped(_start_cli_sweep(run_dir, config, sleep=0.5)) as first:
        _wait_for(lambda: _done(run_dir / "results.sqlite") >= 1, first)
        os.killpg(first.pid, signal.SIGKILL)
        first.communicate()
    assert (run_dir / LOCK_FILE).exists()  # the file stays; the OS let go of its lock
    code, out, err = run(capsys, "sweep", "--out", run_dir, "--resume", *FAKE)
    assert code == 0, err
    assert "4 of 4 job(s) done" in out


def test_run_lock_in_process(tmp_path: Path) -> None:
    """Two locks on one directory exclude each other within one process too (flock locks an
    open file description); the file holds the holder's pid and goes with the release."""
    tmp_path.joinpath("run").mkdir()
    first = _RunLock(tmp_path / "run")
    first.acquire()
    assert (tmp_path / "run" / LOCK_FILE).read_text() == f"{os.getpid()}\n"
    with pytest.raises(SweepError, match=f"another sweep \\(pid {os.getpid()}\\) is running"):
        _RunLock(tmp_path / "run").acquire()
    first.release()
    first.release()  # idempotent
    assert not (tmp_path / "run" / LOCK_FILE).exists()
    second = _RunLock(tmp_path / "run")
    second.acquire()
    second.release()


# ---------------------------------------------------------------------------------------------
# 3. Run directories and databases that cannot be written
# ---------------------------------------------------------------------------------------------
def _chattr(flag: str, path: Path) -> bool:
    try:
        done = subprocess.run(["chattr", flag, str(path)], capture_output=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return False
    return done.returncode == 0


@contextlib.contextmanager
def immutable(path: Path) -> Iterator[None]:
    """``path`` made immutable (``chattr +i``: no write, even by root); skip where impossible."""
    if not _chattr("+i", path):
        pytest.skip("chattr +i is not available here")
    try:
        probe = path / ".probe" if path.is_dir() else path
        try:
            if path.is_dir():
                probe.write_text("x")
            else:
                with open(path, "ab"):
                    pass
        except OSError:
            pass
        else:
            pytest.skip("chattr +i does not stop writes here")
        yield
    finally:
        _chattr("-i", path)


def test_read_only_out_directory(tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "out"
    out.mkdir()
    with immutable(out):
        code, _, err = timed_run(capsys, "sweep", "--quick", "--out", out, *FAKE)
        assert_one_line_error(code, err, str(out), "the run directory is not writable", "Operation not permitted")
        code, _, err = timed_run(capsys, "sweep", "--quick", "--out", out / "sub" / "run", *FAKE)
        assert_one_line_error(code, err, str(out / "sub" / "run"), "cannot create the run directory")
    assert list(out.iterdir()) == []


def test_read_only_database_before_resume(tmp_path: Path, capsys: CapSys) -> None:
    run_dir = tmp_path / "run"
    run_sweep(TINY, run_dir, job_fn="fake_jobs:fake_job", progress=False)
    db = run_dir / "results.sqlite"
    before = hashlib.sha256(db.read_bytes()).hexdigest()
    with immutable(db):
        code, _, err = timed_run(capsys, "sweep", "--out", run_dir, "--resume", *FAKE, seconds=STORE_SECONDS)
        assert_one_line_error(code, err, str(db), "the database is read-only")
    assert hashlib.sha256(db.read_bytes()).hexdigest() == before
    assert not (run_dir / LOCK_FILE).exists()
    code, _, _ = run(capsys, "sweep", "--out", run_dir, "--resume", *FAKE)
    assert code == 0


def test_database_not_a_database_or_locked(tmp_path: Path, capsys: CapSys, monkeypatch: pytest.MonkeyPatch) -> None:
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "results.sqlite").write_bytes(bytes(range(256)) * 64)
    before = digest_tree(junk)
    code, _, err = timed_run(capsys, "sweep", "--quick", "--out", junk, "--resume", *FAKE, seconds=STORE_SECONDS)
    assert_one_line_error(code, err, str(junk / "results.sqlite"), "not an SQLite database")
    assert digest_tree(junk) == before and not (junk / LOCK_FILE).exists()
    # Another process (here: another connection) holds the database's write lock.
    run_dir = tmp_path / "run"
    run_sweep(TINY, run_dir, job_fn="fake_jobs:fake_job", progress=False)
    monkeypatch.setattr(store_module, "BUSY_TIMEOUT", 0.2)  # the lock is real; only the wait is shortened
    con = sqlite3.connect(run_dir / "results.sqlite", isolation_level=None)
    try:
        con.execute("BEGIN EXCLUSIVE")
        code, _, err = timed_run(capsys, "sweep", "--out", run_dir, "--resume", *FAKE, seconds=STORE_SECONDS)
        assert_one_line_error(code, err, str(run_dir / "results.sqlite"), "the database is locked by another process")
    finally:
        con.close()


def test_store_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(StoreError, match=f"^{tmp_path / 'nodir'}/x.sqlite: cannot open the database"):
        ResultStore(tmp_path / "nodir" / "x.sqlite")
    (tmp_path / "bad.sqlite").write_bytes(b"SQLite format 3\x00" + bytes(4000))
    with pytest.raises(StoreError, match="bad.sqlite: "):
        ResultStore(tmp_path / "bad.sqlite")
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "results.sqlite").write_bytes(b"not a database")
    with pytest.raises(StoreError, match="not an SQLite database"):
        sweep_summary(tmp_path / "run")


@contextlib.contextmanager
def small_disk(tmp_path: Path, free: int) -> Iterator[Path]:
    """A tmpfs of 2 MiB with about ``free`` bytes left; skip where it cannot be mounted."""
    mnt = tmp_path / "disk"
    mnt.mkdir()
    try:
        done = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(mnt)], capture_output=True, timeout=10, check=False
        )
    except (OSError, subprocess.SubprocessError):
        pytest.skip("cannot mount a tmpfs here")
    if done.returncode != 0:
        pytest.skip("cannot mount a tmpfs here")
    try:
        fd = os.open(mnt / "filler", os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(fd, bytes(1 << 16))
        except OSError:
            pass
        try:
            while True:
                os.write(fd, bytes(4096))
        except OSError:
            pass
        os.close(fd)
        os.truncate(mnt / "filler", max(0, os.path.getsize(mnt / "filler") - free))
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True, timeout=30, check=False)


def test_disk_full_before_the_first_job(tmp_path: Path, capsys: CapSys) -> None:
    with small_disk(tmp_path, free=40 << 10) as disk:
        out = disk / "run"
        code, _, err = timed_run(capsys, "sweep", "--quick", "--out", out, *FAKE, seconds=STORE_SECONDS)
        assert_one_line_error(code, err, str(out / "results.sqlite"), "the disk is full")
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]  # nothing half-written


def test_disk_full_during_the_sweep(tmp_path: Path, capsys: CapSys) -> None:
    with small_disk(tmp_path, free=400 << 10) as disk:
        out = disk / "run"
        code, _, err = run(
            capsys, "sweep", "--out", out, "--sizes", "10", "--maps-per-size", "60", "--maps-per-job", "1",
            "--presets", "blind", "--workers", "1", *FAKE,
        )  # fmt: skip
        assert_one_line_error(code, err, str(out / "results.sqlite"), "the disk is full", "while writing job")
        with ResultStore(out / "results.sqlite") as s:  # whole jobs only, and not all of them
            done = s.done_jobs()
            assert 0 < len(done) < 60
            assert s.query("SELECT COUNT(DISTINCT job_id) FROM maps")[0][0] == len(done)


def test_disk_full_simulated_by_sqlite_page_limit(
    tmp_path: Path, capsys: CapSys, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Simulation (runs everywhere): SQLite's own page limit makes it report SQLITE_FULL, as a
    full disk does; the store is opened with that limit by a patched constructor."""
    original = ResultStore.__init__

    def limited(self: ResultStore, path: str | os.PathLike[str]) -> None:
        original(self, path)
        pages = self.query("PRAGMA page_count")[0][0]
        self.query(f"PRAGMA max_page_count = {pages + 6}")

    monkeypatch.setattr(ResultStore, "__init__", limited)
    out = tmp_path / "run"
    code, _, err = run(capsys, "sweep", "--out", out, "--sizes", "10", "--maps-per-size", "40", "--maps-per-job", "1",
                       "--presets", "blind", "--workers", "1", *FAKE)  # fmt: skip
    assert_one_line_error(code, err, str(out / "results.sqlite"), "the disk is full", "while writing job")
    monkeypatch.setattr(ResultStore, "__init__", original)
    with ResultStore(out / "results.sqlite") as s:
        done = s.done_jobs()
        assert 0 < len(done) < 40
        assert s.query("SELECT COUNT(DISTINCT job_id) FROM maps")[0][0] == len(done)


def test_run_directory_deleted_mid_sweep(tmp_path: Path) -> None:
    config = tmp_path / "c.toml"
    config.write_text(
        "sizes = [10]\nmaps_per_size = 12\nmaps_per_job = 1\npresets = ['blind']\n[execution]\nworkers = 1\n"
    )
    run_dir = tmp_path / "run"
    with _reaped(_start_cli_sweep(run_dir, config, sleep=0.5)) as proc:
        _wait_for(lambda: _done(run_dir / "results.sqlite") >= 1, proc)
        shutil.rmtree(run_dir)
        deleted = time.monotonic()
        _, err = proc.communicate(timeout=60)
        stopped = time.monotonic() - deleted
    # It stops at the next job that ends (0.5 s each), not after the 10 or so left (5 s).
    assert stopped < 3.0, stopped
    assert proc.returncode == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert (
        lines[0]
        == f"gradband: error: {run_dir}: the run directory was deleted or moved during the sweep (results.sqlite is gone); stopping"
    )
    assert not run_dir.exists()


# ---------------------------------------------------------------------------------------------
# Fuzzing: load_sweep_config returns a configuration or raises ConfigError, quickly
# ---------------------------------------------------------------------------------------------
_KEYS = [
    "sizes", "maps_per_size", "seeds", "presets", "densities", "maps_per_job", "defences", "baselines",
    "map_files", "pairs_per_map", "env.max_steps", "env.step_cost", "env.connectivity", "env.collision",
    "train.lr", "train.n_envs", "train.n_steps", "train.max_seconds", "train.episode_horizon",
    "train.tail_max_envs", "train.max_grad_norm", "model.hidden", "model.encoding", "model.value_scale",
    "cdg.degree", "cdg.mode", "validation.epsilon", "validation.w1", "validation.epsilon_factor",
    "defence.max_updates", "defence.test_fraction", "baseline.exhaustive_sample", "execution.workers",
    "execution.backend", "train.seed", "model.n_actions", "no.such", "a.b.c",
]  # fmt: skip
_VALUES = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["nan", "inf", "-inf", "true", "false", '"none"', '"blind"', '"fused"', "1979-05-27", "{}", "[]"]),
    st.text(max_size=20).map(json.dumps),
    st.lists(st.integers(min_value=-5, max_value=2000), max_size=6).map(str),
    st.lists(st.floats(allow_nan=True), max_size=4).map(lambda v: "[" + ", ".join(map(repr, v)) + "]"),
    st.integers(min_value=0, max_value=60).map(lambda n: "[" * n + "]" * n),
)
_LINES = st.one_of(
    st.tuples(st.sampled_from(_KEYS), _VALUES).map(lambda kv: f"{kv[0]} = {kv[1]}"),
    st.sampled_from(["[env]", "[train]", "[model]", "[execution]", "[[x]]", "# comment", "", '"""', "'''", "["]),
    st.text(max_size=30),
)


def _check_load(path: Path) -> None:
    start = time.perf_counter()
    try:
        config = load_sweep_config(path)
    except ConfigError as exc:
        assert "\n" not in str(exc) and len(str(exc)) < 2000
    else:
        assert isinstance(config, SweepConfig)
        assert config.map_files or job_count(config) <= MAX_JOBS
    assert time.perf_counter() - start < SECONDS


@FUZZ
@given(lines=st.lists(_LINES, max_size=12))
def test_fuzz_toml_ish_configs(tmp_path_factory: pytest.TempPathFactory, lines: list[str]) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "sweep.toml"
    path.write_text("\n".join(lines), encoding="utf-8", errors="surrogatepass")
    _check_load(path)


@FUZZ
@given(data=st.binary(max_size=2000))
def test_fuzz_random_bytes(tmp_path_factory: pytest.TempPathFactory, data: bytes) -> None:
    path = tmp_path_factory.mktemp("fuzz") / "sweep.toml"
    path.write_bytes(data)
    _check_load(path)


@FUZZ
@given(text=st.text(alphabet=st.sampled_from(list("[]{}=.,\"'#\n \\ab1_-")), max_size=400))
def test_fuzz_structure_characters(tmp_path_factory: pytest.TempPathFactory, text: str) -> None:
    """Text made of TOML's structural characters: the pre-scan and the parser never disagree
    into an exception (strings, escapes, comments and brackets in every order)."""
    path = tmp_path_factory.mktemp("fuzz") / "sweep.toml"
    path.write_text(text, encoding="utf-8")
    _check_load(path)
