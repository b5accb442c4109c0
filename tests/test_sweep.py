"""Tests of the sweep: configuration (gradband.experiments.sweep_config), driver and backends
(gradband.experiments.sweep), command line (gradband.cli.sweep). The per-job science is replaced by the
fake job functions of tests/fake_jobs.py."""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest

import fake_jobs
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.attack.config import BaselineConfig, CDGConfig, CertifyConfig
from gradband.attack.criteria import ValidationConfig
from gradband.cli.main import main
from gradband.defence.config import DefenceConfig
from gradband.errors import ConfigError
from gradband.experiments.store import RESULT_TABLES, SCHEMA, TIMING_COLUMNS, ResultStore
from gradband.experiments.sweep import SweepError, run_sweep, sweep_summary
from gradband.experiments.sweep_config import (
    DEMO,
    DERIVED,
    QUICK,
    Execution,
    JobSpec,
    SweepConfig,
    config_diff,
    config_to_dict,
    expand_jobs,
    load_sweep_config,
    map_uid,
    to_toml,
)
from gradband.settings import field_default, settable_fields
from gradband.world.env import EnvConfig

TESTS = Path(__file__).parent
CapSys = pytest.CaptureFixture[str]

#: A small sweep: 2 sizes x 2 chunks x 2 presets = 8 jobs of 2 maps.
SMALL = SweepConfig(
    sizes=(10, 20),
    maps_per_size=4,
    maps_per_job=2,
    defences=("gb", "gr"),
    execution=Execution(workers=2, max_retries=1),
)


def env_with_tests(**extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), *filter(None, [env.get("PYTHONPATH")])])
    env.update(extra)
    return env


def snapshot(run_dir: Path) -> dict[str, list[tuple[Any, ...]]]:
    """Every row of the jobs and result tables, sorted, without the timing columns."""
    out = {}
    with ResultStore(run_dir / "results.sqlite") as s:
        for table in ("jobs", *RESULT_TABLES):
            keep = [n for n, _ in SCHEMA[table] if n not in TIMING_COLUMNS.get(table, ())]
            out[table] = sorted(tuple(r[n] for n in keep) for r in s.table_rows(table))
    return out


def expected_counts(job: JobSpec, config: SweepConfig) -> dict[str, int]:
    return {t: len(rows) for t, rows in fake_jobs.fake_job(job, config).items()}


def job_row_counts(run_dir: Path) -> dict[str, dict[str, int]]:
    with ResultStore(run_dir / "results.sqlite") as s:
        counts: dict[str, dict[str, int]] = {}
        for table in RESULT_TABLES:
            for r in s.query(f"SELECT job_id, COUNT(*) FROM {table} GROUP BY job_id"):
                counts.setdefault(r[0], {})[table] = r[1]
    return counts


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------
def test_defaults_are_the_papers() -> None:
    c = SweepConfig()
    assert c.sizes == (10, 20, 30, 40, 50, 60, 70, 80, 90, 100)
    assert c.maps_per_size == 1000 and c.seeds == (0,) and c.densities == (0.1,)
    assert c.presets == ("perceptive", "blind")
    assert c.defences == ("gb", "traditional", "gr") and c.baselines == ("random", "exhaustive")
    assert c.map_files == () and c.execution.backend == "local"
    assert c.execution.workers == (os.cpu_count() or 1)
    for preset in (QUICK, DEMO):
        assert preset.sizes == (10, 20) and preset.maps_per_size == 16
        assert preset.presets == ("perceptive", "blind")
    assert DEMO.train.max_seconds < QUICK.train.max_seconds


@pytest.mark.parametrize(
    "config",
    [
        SweepConfig(),
        QUICK,
        DEMO,
        SweepConfig(
            map_files=('dir "x"/*.map', "tab\there\\ü", "~/maps/**/*.txt"),
            densities=(0.1, 0.25, 1 / 3),
            train=TrainConfig(max_seconds=math.inf, max_updates=7),
            execution=Execution(backend="ray", workers=3, ray_address="ray://h:10001", max_retries=0),
        ),
    ],
)
def test_toml_round_trip(config: SweepConfig, tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(to_toml(config), encoding="utf-8")
    assert load_sweep_config(path) == config


def test_config_file_and_overrides(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(
        "sizes = [10, 30]\nmaps_per_size = 5\ndensities = [0, 0.2]\n[train]\nmax_seconds = 10\n"
        "[execution]\nworkers = 3\n"
    )
    c = load_sweep_config(path, {"maps_per_size": 7, "workers": 1, "train.max_updates": 9})
    assert c.sizes == (10, 30) and c.maps_per_size == 7 and c.densities == (0.0, 0.2)
    assert c.train == TrainConfig(max_seconds=10.0, max_updates=9)
    assert c.execution.workers == 1
    # Layers: base < file < overrides.
    c = load_sweep_config(None, {"sizes": [12]}, base=QUICK)
    assert c.sizes == (12,) and c.maps_per_size == 16


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("sizes = [2, 10]", "key 'sizes': expected a list of integers >= 4, got [2, 10]"),
        ("sizes = 10", "key 'sizes': expected a list of integers >= 4"),
        ("sizes = [10.5]", "key 'sizes': expected a list of integers >= 4"),
        ("sizes = [10, 10]", "key 'sizes'"),
        ("maps_per_size = 0", "key 'maps_per_size': expected an integer >= 1"),
        ('maps_per_size = "many"', "key 'maps_per_size'"),
        ("maps_per_job = true", "key 'maps_per_job'"),
        ("seeds = [-1]", "key 'seeds'"),
        ('presets = ["deaf"]', "key 'presets'"),
        ("presets = []", "key 'presets'"),
        ("densities = [1.0]", "key 'densities': expected a list of numbers in [0, 1)"),
        ("[validation]\nepsilon_factor = -1", "key 'validation.epsilon_factor'"),
        ('defences = ["gb", "gb"]', "key 'defences'"),
        ('baselines = ["oracle"]', "key 'baselines'"),
        ('attacks = ["cdg", "fgsm"]', "key 'attacks': expected a list of 'cdg' / 'cdg-path' / 'certify'"),
        ("[certify]\nmax_length = 0", "key 'certify.max_length'"),
        (
            'sizes = [4, 10]\nattacks = ["cdg", "certify"]\n[certify]\nmax_length = 5',
            "key 'certify.max_length': 5 cells",
        ),
        ('attacks = ["cdg-path"]', "key 'attacks': must include 'cdg'"),
        ('[cdg]\npath_fit = "descent"', "key 'cdg.path_fit'"),
        ('map_files = "maps/*.map"', "key 'map_files'"),
        ("bogus = 1", "unknown key 'bogus'"),
        ("train = 3", "key 'train': expected a table"),
        ("[train]\nmax_secs = 3", "unknown key 'train.max_secs'"),
        ("[train]\nmax_seconds = 0", "key 'train.max_seconds'"),
        ("[train]\nmax_seconds = nan", "key 'train.max_seconds'"),
        ("[train]\nmax_updates = 1.5", "key 'train.max_updates'"),
        ('[execution]\nbackend = "spark"', "key 'execution.backend': expected 'local' or 'ray'"),
        ("[execution]\nworkers = 0", "key 'execution.workers'"),
        ("[execution]\nmax_retries = -1", "key 'execution.max_retries'"),
        ("sizes = [", "not valid TOML"),
    ],
)
def test_bad_config_names_the_key(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError) as info:
        load_sweep_config(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_certification_is_opt_in(tmp_path: Path) -> None:
    """Certification (ours) runs when ``attacks`` lists "certify"; ``[certify]`` is CertifyConfig's fields."""
    assert "certify" not in SweepConfig().attacks and SweepConfig().certify == CertifyConfig()
    path = tmp_path / "sweep.toml"
    path.write_text('sizes = [4, 10]\nattacks = ["cdg", "certify"]\n[certify]\nmax_length = 4\nbatch_size = 64\n')
    c = load_sweep_config(path)
    assert c.attacks == ("cdg", "certify") and c.certify == CertifyConfig(max_length=4, batch_size=64)
    assert load_sweep_config(None, {"certify.shortcut": False}).certify.shortcut is False


def test_bad_overrides_name_their_source() -> None:
    with pytest.raises(ConfigError, match=r"^command line: key 'sizes': expected a list of integers >= 4"):
        load_sweep_config(None, {"sizes": [3]}, overrides_source="command line")
    with pytest.raises(ConfigError, match=r"^overrides: unknown key 'nope'"):
        load_sweep_config(None, {"nope": 1})
    with pytest.raises(ConfigError, match="key 'presets'"):
        load_sweep_config(None, {"presets": []})


def test_config_built_in_code_is_checked() -> None:
    with pytest.raises(ConfigError, match="SweepConfig: key 'sizes'"):
        SweepConfig(sizes=(2,))
    with pytest.raises(ConfigError, match="Execution: key 'workers'"):
        Execution(workers=0)
    c = SweepConfig(sizes=[10, 20])  # type: ignore[arg-type]
    assert c.sizes == (10, 20)  # lists become tuples: the config is hashable
    hash(c)


def test_config_diff() -> None:
    assert config_diff(SMALL, SMALL) is None
    assert config_diff(SMALL, dataclasses.replace(SMALL, maps_per_size=5)) == "maps_per_size"
    other = dataclasses.replace(SMALL, train=TrainConfig(max_updates=3))
    assert config_diff(SMALL, other) == "train.max_updates"
    faster = dataclasses.replace(SMALL, execution=Execution(workers=7, backend="ray"))
    assert config_diff(SMALL, faster) is None  # [execution] is how, not what


# ---------------------------------------------------------------------------------------------
# Jobs
# ---------------------------------------------------------------------------------------------
def test_expand_jobs_is_deterministic_and_covers_every_map() -> None:
    config = SweepConfig(sizes=(10, 20), maps_per_size=10, maps_per_job=4, seeds=(0, 3), densities=(0.1, 0.25))
    jobs = expand_jobs(config)
    assert jobs == expand_jobs(config)
    assert len(jobs) == 2 * 2 * 2 * 3 * 2  # seeds x densities x sizes x chunks x presets
    assert len({j.job_id for j in jobs}) == len(jobs)
    assert jobs[0] == JobSpec("n10-perceptive-d0.1-s0-c000", 10, "perceptive", 0.1, 0, 0, (0, 1, 2, 3))
    assert jobs[1].job_id == "n10-blind-d0.1-s0-c000"
    assert jobs[5].job_id == "n10-blind-d0.1-s0-c002" and jobs[5].map_indices == (8, 9)
    for seed in (0, 3):
        for density in (0.1, 0.25):
            for size in (10, 20):
                for preset in ("perceptive", "blind"):
                    covered = [
                        i
                        for j in jobs
                        if (j.seed, j.density, j.size, j.preset) == (seed, density, size, preset)
                        for i in j.map_indices
                    ]
                    assert covered == list(range(10))
    assert map_uid(jobs[5], 1) == "n10-d0.1-s0-m0009"
    assert map_uid(jobs[4], 0) == map_uid(jobs[5], 0)  # both presets' jobs name the same map


def test_first_map_pieces_are_the_whole_sweeps_jobs() -> None:
    whole = SweepConfig(sizes=(10,), maps_per_size=10, maps_per_job=4, presets=("blind",))
    first = dataclasses.replace(whole, maps_per_size=8)
    rest = dataclasses.replace(whole, first_map=8, maps_per_size=2)
    assert expand_jobs(first) + expand_jobs(rest) == expand_jobs(whole)
    assert [j.job_id for j in expand_jobs(rest)] == ["n10-blind-d0.1-s0-c002"]
    assert expand_jobs(rest)[0].map_indices == (8, 9) and map_uid(expand_jobs(rest)[0], 1) == "n10-d0.1-s0-m0009"
    middle = dataclasses.replace(whole, first_map=4, maps_per_size=3)  # a piece may end anywhere
    assert [j.map_indices for j in expand_jobs(middle)] == [(4, 5, 6)]
    with pytest.raises(ConfigError, match=r"key 'first_map': 6 is not a multiple of maps_per_job \(4\)"):
        dataclasses.replace(whole, first_map=6)
    with pytest.raises(ConfigError, match=r"key 'first_map': 2 applies to random maps only"):
        SweepConfig(map_files=("maps/*.map",), first_map=2, maps_per_job=1)
    with pytest.raises(ConfigError, match=r"key 'first_map': expected an integer >= 0"):
        load_sweep_config(None, {"first_map": -4})


def test_first_map_option_refuses_a_misaligned_piece(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    run = tmp_path / "run"
    args = ["sweep", "--out", str(run), "--sizes", "10", "--maps-per-job", "4", "--first-map", "6", "--quiet"]
    assert main([*args, "--job-fn", "fake_jobs:fake_job"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "key 'first_map': 6 is not a multiple of maps_per_job (4)" in err[0]
    assert not run.exists()


def test_pieces_by_first_map_merge_into_the_whole_runs_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from gradband.experiments.merge import merge_sources

    whole = dataclasses.replace(SMALL, sizes=(10,), execution=Execution(workers=1, max_retries=0))
    run_sweep(whole, tmp_path / "whole", job_fn=fake_jobs.fake_job, progress=False)
    for name, first in (("a", 0), ("b", 2)):
        piece = dataclasses.replace(whole, first_map=first, maps_per_size=2)
        run_sweep(piece, tmp_path / name, job_fn=fake_jobs.fake_job, progress=False)
    merge_sources([tmp_path / "b", tmp_path / "a"], tmp_path / "merged.sqlite")

    def rows(db: Path, table: str) -> list[tuple[Any, ...]]:
        con = sqlite3.connect(db)
        try:
            cols = [
                c for (_, c, *_) in con.execute(f"PRAGMA table_info({table})") if c not in TIMING_COLUMNS.get(table, ())
            ]
            return sorted(con.execute(f"SELECT {', '.join(cols)} FROM {table}").fetchall(), key=repr)
        finally:
            con.close()

    for table in ("jobs", "maps", "agents", "examples", "defences"):
        expected = rows(tmp_path / "whole" / "results.sqlite", table)
        assert expected and rows(tmp_path / "merged.sqlite", table) == expected, table
    # the report's tables (numbers) are the whole run's
    assert main(["report", str(tmp_path / "whole")]) == 0
    assert main(["report", str(tmp_path / "a"), str(tmp_path / "b"), "--out", str(tmp_path / "m")]) == 0
    capsys.readouterr()
    csvs = sorted(p.name for p in (tmp_path / "whole" / "report").glob("*.csv"))
    assert csvs and csvs == sorted(p.name for p in (tmp_path / "m" / "report").glob("*.csv"))

    def numbers(path: Path) -> list[list[str]]:  # the table without its timing columns (seconds)
        lines = [line.split(",") for line in path.read_text().splitlines()]
        keep = [i for i, column in enumerate(lines[0]) if "seconds" not in column]
        return [[line[i] for i in keep] for line in lines]

    for name in csvs:
        assert numbers(tmp_path / "m" / "report" / name) == numbers(tmp_path / "whole" / "report" / name), name


def test_expand_jobs_over_map_files(tmp_path: Path) -> None:
    for name in ("b.map", "a.map", "d.map"):
        (tmp_path / name).write_text("type octile\nheight 2\nwidth 2\nmap\n..\n..\n")
    (tmp_path / "c.txt").write_text("S.\n.G\n")
    config = SweepConfig(map_files=(str(tmp_path / "*.map"), str(tmp_path / "a.*")), maps_per_job=2, presets=("blind",))
    jobs = expand_jobs(config)
    assert [j.job_id for j in jobs] == ["files-h2w2-blind-s0-c000", "files-h2w2-blind-s0-c001"]
    assert jobs[0].map_files == (str(tmp_path / "a.map"), str(tmp_path / "b.map"))
    assert jobs[1].map_files == (str(tmp_path / "d.map"),) and jobs[1].map_indices == (2,)
    assert (jobs[0].size, jobs[0].density) == (0, 0.0)
    assert map_uid(jobs[1], 0) == "file-d-m0002"
    bad = SweepConfig(map_files=(str(tmp_path / "*.nothing"),))
    with pytest.raises(ConfigError, match="key 'map_files': pattern .* matches no file"):
        expand_jobs(bad)


# ---------------------------------------------------------------------------------------------
# Sweeps (local backend, fake job functions)
# ---------------------------------------------------------------------------------------------
def test_local_sweep_end_to_end(tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert run_sweep(SMALL, run, job_fn=fake_jobs.fake_job, progress=False) == run
    jobs = expand_jobs(SMALL)
    assert load_sweep_config(run / "config.toml") == SMALL
    with ResultStore(run / "results.sqlite") as s:
        assert s.done_jobs() == {j.job_id for j in jobs}
        info = s.run_info()
        assert info["config"] == (run / "config.toml").read_text()
        assert {"version", "created", "jobs"} <= set(info)
        statuses = s.query("SELECT status, n_maps, seconds FROM jobs")
        assert all(r["status"] == "done" and r["n_maps"] == 2 and r["seconds"] > 0 for r in statuses)
        assert s.query("SELECT COUNT(*) FROM defences")[0][0] == 8 * 2 * 2
    counts = job_row_counts(run)
    for job in jobs:
        assert counts[job.job_id] == expected_counts(job, SMALL)
    assert sweep_summary(run) == sweep_summary(run).__class__(total=8, done=8, failed=0)
    log = (run / "sweep.log").read_text()
    assert "8 job(s), 0 done, 8 to run" in log and "finished: 8 job(s) done" in log
    # Same configuration, another run: identical rows (timings aside).
    run_sweep(SMALL, tmp_path / "again", job_fn="fake_jobs:fake_job", progress=False)
    assert snapshot(run) == snapshot(tmp_path / "again")


def test_progress_on_stderr(tmp_path: Path, capsys: CapSys) -> None:
    run_sweep(SMALL, tmp_path / "run", job_fn=fake_jobs.fake_job, progress=True)
    err = capsys.readouterr().err
    assert "jobs" in err and "8/8" in err and "maps/s" in err
    assert "10 x 10" in err and "20 x 20" in err and "train 70%" in err


def test_failing_job_is_recorded_and_the_sweep_goes_on(tmp_path: Path, capsys: CapSys) -> None:
    run = tmp_path / "run"
    run_sweep(SMALL, run, job_fn=fake_jobs.failing_job, progress=False)
    summary = sweep_summary(run)
    assert (summary.total, summary.done, summary.failed, summary.pending) == (8, 4, 4, 0)
    with ResultStore(run / "results.sqlite") as s:
        failed = s.query("SELECT job_id, error FROM jobs WHERE status = 'failed'")
        assert {r["job_id"] for r in failed} == {j.job_id for j in expand_jobs(SMALL) if j.chunk == 1}
        assert all("RuntimeError: boom in" in r["error"] for r in failed)
    counts = job_row_counts(run)
    assert all(job_id not in counts for job_id in (r["job_id"] for r in failed))
    log = (run / "sweep.log").read_text()
    assert "Traceback (most recent call last)" in log and "failing_job" in log
    # The CLI reports the failures with exit status 1; a resume reruns them.
    code = main(["sweep", "--out", str(run), "--resume", "--job-fn", "fake_jobs:failing_job", "--quiet"])
    assert code == 1
    assert "4 job(s) failed" in capsys.readouterr().err
    code = main(["sweep", "--out", str(run), "--resume", "--job-fn", "fake_jobs:fake_job", "--quiet"])
    assert code == 0
    assert "8 of 8 job(s) done, 0 failed" in capsys.readouterr().out
    run_sweep(SMALL, tmp_path / "clean", job_fn=fake_jobs.fake_job, progress=False)
    assert snapshot(run) == snapshot(tmp_path / "clean")


def test_rows_refused_by_the_store_fail_the_job(tmp_path: Path) -> None:
    run = tmp_path / "run"
    run_sweep(SMALL, run, job_fn=fake_jobs.bad_rows_job, progress=False)
    with ResultStore(run / "results.sqlite") as s:
        errors = [r[0] for r in s.query("SELECT error FROM jobs WHERE status = 'failed'")]
    assert len(errors) == 4 and all("unknown column 'no_such_column'" in e for e in errors)
    assert sweep_summary(run).done == 4


def test_dead_worker_is_replaced_and_its_job_rerun(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    markers = tmp_path / "markers"
    markers.mkdir()
    monkeypatch.setenv("GRADBAND_FAKE_MARKERS", str(markers))
    run = tmp_path / "run"
    run_sweep(SMALL, run, job_fn=fake_jobs.dying_job, progress=False)
    assert sweep_summary(run).done == 8
    assert len(list(markers.iterdir())) == 4  # each chunk-0 job killed its worker once
    assert (run / "sweep.log").read_text().count("worker process died") == 4
    run_sweep(SMALL, tmp_path / "clean", job_fn=fake_jobs.fake_job, progress=False)
    assert snapshot(run) == snapshot(tmp_path / "clean")
    # A job whose worker always dies fails after max_retries reruns.
    run_sweep(SMALL, tmp_path / "dying", job_fn=fake_jobs.always_dying_job, progress=False)
    summary = sweep_summary(tmp_path / "dying")
    assert (summary.done, summary.failed) == (4, 4)
    with ResultStore(tmp_path / "dying" / "results.sqlite") as s:
        errors = {r[0] for r in s.query("SELECT error FROM jobs WHERE status = 'failed'")}
    assert errors == {"worker process died (exit code 9) 2 time(s)"}


def test_bad_job_functions_are_refused_before_any_work(tmp_path: Path) -> None:
    with pytest.raises(SweepError, match="cannot be sent to worker processes"):
        run_sweep(SMALL, tmp_path / "a", job_fn=lambda job, config: {}, progress=False)
    with pytest.raises(SweepError, match="no module named 'no_such_module'"):
        run_sweep(SMALL, tmp_path / "b", job_fn="no_such_module:f", progress=False)
    with pytest.raises(SweepError, match="expected MODULE:FUNCTION"):
        run_sweep(SMALL, tmp_path / "c", job_fn="fake_jobs", progress=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    # Importable module, missing function: the workers say so; the sweep stops at once.
    with pytest.raises(SweepError, match="does not load in the workers.*no_such_function"):
        run_sweep(SMALL, tmp_path / "d", job_fn="fake_jobs:no_such_function", progress=False)
    assert sweep_summary(tmp_path / "d").done == 0


def test_bad_config_is_rejected_before_any_work(tmp_path: Path, capsys: CapSys) -> None:
    bad = tmp_path / "sweep.toml"
    bad.write_text("sizes = [10, 2]\n")
    run = tmp_path / "run"
    assert main(["sweep", "--config", str(bad), "--out", str(run)]) == 2
    err = capsys.readouterr().err
    assert err == f"gradband: error: {bad}: key 'sizes': expected a list of integers >= 4, got [10, 2]\n"
    assert not run.exists()
    assert main(["sweep", "--out", str(run), "--sizes", "10,x"]) == 2
    assert "--sizes: expected comma-separated integers" in capsys.readouterr().err
    assert main(["sweep", "--out", str(run), "--quick", "--maps-per-size", "0"]) == 2
    assert "command line: key 'maps_per_size'" in capsys.readouterr().err
    assert main(["sweep", "--out", str(run), "--quick", "--maps", "3"]) == 2
    assert "use --maps-per-size N" in capsys.readouterr().err
    assert main(["sweep", "--out", str(run), "--maps-glob", str(tmp_path / "none" / "*.map")]) == 2
    assert "key 'map_files': pattern" in capsys.readouterr().err
    assert not run.exists()
    # An existing, empty directory stays empty.
    run.mkdir()
    with pytest.raises(ConfigError):
        run_sweep(dataclasses.replace(SMALL, map_files=(str(tmp_path / "*.none"),)), run, progress=False)
    assert list(run.iterdir()) == []


def test_run_directory_rules(tmp_path: Path, capsys: CapSys) -> None:
    run = tmp_path / "run"
    run_sweep(SMALL, run, job_fn=fake_jobs.fake_job, progress=False)
    with pytest.raises(SweepError, match="run directory is not empty; pass --resume"):
        run_sweep(SMALL, run, job_fn=fake_jobs.fake_job, progress=False)
    other = dataclasses.replace(SMALL, maps_per_size=6)
    with pytest.raises(SweepError, match=r"differs from the saved run at key 'maps_per_size' \(saved 4, given 6\)"):
        run_sweep(other, run, resume=True, job_fn=fake_jobs.fake_job, progress=False)
    # [execution] may change on resume; nothing is left to do.
    faster = dataclasses.replace(SMALL, execution=Execution(workers=1))
    run_sweep(faster, run, resume=True, job_fn=fake_jobs.fake_job, progress=False)
    assert "8 done, 0 to run" in (run / "sweep.log").read_text()
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "x").write_text("x")
    with pytest.raises(SweepError, match="not a sweep run directory"):
        run_sweep(SMALL, tmp_path / "junk", resume=True, job_fn=fake_jobs.fake_job, progress=False)
    # CLI: --resume without --config continues with the saved configuration.
    assert main(["sweep", "--out", str(run), "--resume", "--job-fn", "fake_jobs:fake_job", "--quiet"]) == 0
    assert "8 of 8 job(s) done" in capsys.readouterr().out
    assert main(["sweep", "--out", str(run), "--job-fn", "fake_jobs:fake_job"]) == 2
    assert "run directory is not empty" in capsys.readouterr().err
    assert main(["sweep", "--out", str(run), "--resume", "--sizes", "10", "--job-fn", "fake_jobs:fake_job"]) == 2
    assert "at key 'sizes'" in capsys.readouterr().err


def test_resume_refuses_a_changed_file_list(tmp_path: Path) -> None:
    maps = tmp_path / "maps"
    maps.mkdir()
    for i in range(3):
        (maps / f"m{i}.txt").write_text("S.\n.G\n")
    config = dataclasses.replace(SMALL, map_files=(str(maps / "*.txt"),))
    run = tmp_path / "run"
    run_sweep(config, run, job_fn=fake_jobs.fake_job, progress=False)
    assert sweep_summary(run).done == 2 * 2  # 2 chunks x 2 presets
    (maps / "m3.txt").write_text("S.\n.G\n")
    with pytest.raises(SweepError, match="job list differs"):
        run_sweep(config, run, resume=True, job_fn=fake_jobs.fake_job, progress=False)


def _done_count(db: Path) -> int:
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            return int(con.execute("SELECT COUNT(*) FROM jobs WHERE status = 'done'").fetchone()[0])
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def _start_sweep_subprocess(run: Path, config: SweepConfig, sleep: float) -> subprocess.Popen[str]:
    script = textwrap.dedent(
        f"""
        import tomllib
        from gradband.experiments.sweep import run_sweep
        from gradband.experiments.sweep_config import config_from_dict
        import fake_jobs
        config = config_from_dict(tomllib.loads({to_toml(config)!r}))
        run_sweep(config, {str(run)!r}, job_fn=fake_jobs.fake_job, progress=False)
        """
    )
    return subprocess.Popen(
        [sys.executable, "-c", script],
        env=env_with_tests(GRADBAND_FAKE_SLEEP=str(sleep)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group: the driver and its workers
    )


def _wait_for_done(proc: subprocess.Popen[str], db: Path, n: int, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        done = _done_count(db)
        if done >= n:
            return done
        if proc.poll() is not None:
            _, err = proc.communicate()
            pytest.fail(f"sweep exited early ({proc.returncode}): {err}")
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate()
    pytest.fail(f"fewer than {n} jobs done after {timeout} s")


CONFIG_16 = dataclasses.replace(SMALL, maps_per_size=8)  # 2 sizes x 4 chunks x 2 presets


def test_resume_after_sigkill_gives_the_uninterrupted_rows(tmp_path: Path) -> None:
    run = tmp_path / "killed"
    jobs = expand_jobs(CONFIG_16)
    assert len(jobs) == 16
    proc = _start_sweep_subprocess(run, CONFIG_16, sleep=0.3)
    try:
        _wait_for_done(proc, run / "results.sqlite", 4)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    # Killed mid-sweep: only whole jobs are in the store, and not all of them.
    with ResultStore(run / "results.sqlite") as s:
        done = s.done_jobs()
        assert set(s.job_status().values()) == {"done"}
    assert 4 <= len(done) < 16
    counts = job_row_counts(run)
    assert set(counts) == done
    by_id = {j.job_id: j for j in jobs}
    for job_id in done:
        assert counts[job_id] == expected_counts(by_id[job_id], CONFIG_16)
    # Resume (the CLI, saved configuration) and compare with an uninterrupted run.
    code = main(["sweep", "--out", str(run), "--resume", "--job-fn", "fake_jobs:fake_job", "--quiet"])
    assert code == 0
    assert f"{len(done)} done, {16 - len(done)} to run" in (run / "sweep.log").read_text()
    run_sweep(CONFIG_16, tmp_path / "whole", job_fn=fake_jobs.fake_job, progress=False)
    assert snapshot(run) == snapshot(tmp_path / "whole")


def test_sigterm_stops_cleanly_and_resume_finishes(tmp_path: Path) -> None:
    run = tmp_path / "run"
    proc = _start_sweep_subprocess(run, CONFIG_16, sleep=0.4)
    try:
        _wait_for_done(proc, run / "results.sqlite", 1)
        proc.send_signal(signal.SIGTERM)  # the driver only: it lets the running jobs finish
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert proc.returncode == 0, err
    summary = sweep_summary(run)
    assert summary.failed == 0 and 1 <= summary.done < 16
    log = (run / "sweep.log").read_text()
    assert "SIGTERM: starting no new job" in log and "stopped:" in log
    counts = job_row_counts(run)
    by_id = {j.job_id: j for j in expand_jobs(CONFIG_16)}
    assert all(counts[j] == expected_counts(by_id[j], CONFIG_16) for j in counts)
    run_sweep(CONFIG_16, run, resume=True, job_fn=fake_jobs.fake_job, progress=False)
    assert sweep_summary(run).done == 16


def test_export_cli(tmp_path: Path, capsys: CapSys) -> None:
    run = tmp_path / "run"
    run_sweep(SMALL, run, job_fn=fake_jobs.fake_job, progress=False)
    assert main(["export", str(run), "--format", "csv"]) == 0
    assert f"wrote {len(SCHEMA)} csv file(s)" in capsys.readouterr().out  # one per table
    assert sorted(p.name for p in (run / "csv").iterdir()) == sorted(f"{t}.csv" for t in SCHEMA)
    lines = (run / "csv" / "maps.csv").read_text().splitlines()
    assert len(lines) == 1 + 8 * 2
    assert main(["export", str(tmp_path / "nothing")]) == 2
    assert "not a sweep run directory" in capsys.readouterr().err
    try:
        import pyarrow  # noqa: F401
    except ImportError:
        assert main(["export", str(run), "--format", "parquet"]) == 2
        assert "pip install 'gradband[parquet]'" in capsys.readouterr().err
    else:
        assert main(["export", str(run), "--format", "parquet", "--out", str(tmp_path / "pq")]) == 0
        assert (tmp_path / "pq" / "examples.parquet").is_file()


def test_ray_backend_missing_is_one_line(tmp_path: Path, capsys: CapSys) -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        pass
    else:
        pytest.skip("ray is installed")
    run = tmp_path / "run"
    assert main(["sweep", "--out", str(run), "--quick", "--backend", "ray"]) == 2
    assert capsys.readouterr().err == "gradband: error: the ray backend needs Ray: pip install 'gradband[ray]'\n"
    assert not run.exists()


# ---------------------------------------------------------------------------------------------
# Sections: the settings dataclasses
# ---------------------------------------------------------------------------------------------
def test_empty_config_gives_the_dataclasses_defaults(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text("")
    c = load_sweep_config(path)
    assert c == SweepConfig()
    assert c.env == EnvConfig()
    assert c.train == TrainConfig()
    assert c.cdg == CDGConfig()
    assert c.validation == ValidationConfig()
    assert c.defence == DefenceConfig()
    assert c.baseline == BaselineConfig()
    # ModelConfig has no default shape: the job sets height, width, n_actions and perceptive
    for name in settable_fields(ModelConfig, exclude=DERIVED["model"]):
        assert getattr(c.model, name) == field_default(ModelConfig, name)
    # the budgets have one default each, the dataclasses'
    assert (c.train.max_updates, c.train.max_seconds) == (20_000, math.inf)
    assert (c.defence.max_updates, c.defence.max_seconds) == (2_000, math.inf)


def test_sections_are_exactly_the_dataclass_fields() -> None:
    data = config_to_dict(SweepConfig())
    for section, cls in (
        ("env", EnvConfig),
        ("train", TrainConfig),
        ("model", ModelConfig),
        ("cdg", CDGConfig),
        ("validation", ValidationConfig),
        ("defence", DefenceConfig),
        ("baseline", BaselineConfig),
    ):
        fields = [f.name for f in dataclasses.fields(cls)]
        assert list(data[section]) == [f for f in fields if f not in DERIVED.get(section, {})]
        assert set(DERIVED.get(section, {})) <= set(fields)
    assert "connectivity" not in {f.name for f in dataclasses.fields(CDGConfig)}  # the env's


def test_every_field_round_trips_including_none(tmp_path: Path) -> None:
    config = SweepConfig(
        record_spatial=True,
        env=EnvConfig(connectivity=8, collision="terminate", shaping=False, max_steps=77),
        train=TrainConfig(n_envs=3, area_per_env_block=None, episode_horizon=None, tail_max_envs=64, kernels="torch"),
        model=dataclasses.replace(SweepConfig().model, encoding="fourier", hidden=17, value_scale=2.5),
        cdg=CDGConfig(degree=2, mode="joint", interpolation="linear", frame="xy", cross_section="segment"),
        validation=ValidationConfig(epsilon=30.0, w1=0.4, w2=0.6),
        defence=DefenceConfig(max_seconds=5.0, traditional_examples=3, epsilon_reference="self"),
        baseline=BaselineConfig(exhaustive_max_length=2, exhaustive_sample=9),
    )
    path = tmp_path / "sweep.toml"
    path.write_text(to_toml(config), encoding="utf-8")
    assert load_sweep_config(path) == config
    text = path.read_text()
    assert 'area_per_env_block = "none"' in text and "max_steps = 77" in text
    back = load_sweep_config(None, {"env.max_steps": "none", "train.tail_max_envs": "none"}, base=config)
    assert back.env.max_steps is None and back.train.tail_max_envs is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[train]\nfoo = 1", "unknown key 'train.foo' (known: train.n_envs, "),
        ("[cdg]\nconnectivity = 8", "unknown key 'cdg.connectivity' (known: cdg.degree, "),
        ("[attack]\nconnectivity = 8", "unknown key 'attack'"),
        ("epsilon_factor = 1.5", "unknown key 'epsilon_factor'"),
        (
            '[env]\nobservation = "blind"',
            "key 'env.observation' is not a setting of a sweep: each job sets it from 'presets'",
        ),
        ("[train]\nseed = 3", "key 'train.seed' is not a setting of a sweep: each job sets it from 'seeds'"),
        (
            "[model]\nheight = 10",
            "key 'model.height' is not a setting of a sweep: each job sets it from its maps' shape",
        ),
        ("[model]\nn_actions = 8", "key 'model.n_actions' is not a setting of a sweep"),
        ('[defence]\nmethod = "gr"', "key 'defence.method' is not a setting of a sweep"),
        ("[env]\nconnectivity = 6", "key 'env.connectivity': expected one of 4, 8, got 6"),
        ('[env]\nmax_steps = "never"', "key 'env.max_steps': expected an integer or \"none\", got 'never'"),
        ("[env]\nmax_steps = 0", "key 'env.max_steps': max_steps must be at least 1, got 0"),
        (
            '[model]\nencoding = "onehot"',
            "key 'model.encoding': expected one of 'onehot_xy', 'cell', 'xy+cell', 'fourier'",
        ),
        ("[model]\nhidden = 0", "key 'model.hidden': height, width and hidden must be positive"),
        ("[train]\nlr = 0", "key 'train.lr': lr must be positive, got 0.0"),
        ('[train]\nlr = "fast"', "key 'train.lr': expected a number, got 'fast'"),
        ("[cdg]\ndegree = -1", "key 'cdg.degree': degree must be a non-negative integer"),
        (
            "[validation]\nepsilon_factor = 0.5",
            "key 'validation.epsilon_factor': epsilon_factor must be a finite number >= 1",
        ),
        ("[validation]\nw1 = 0.4", "key 'validation.w1': the paper requires w1 + w2 = 1"),
        ("[validation]\nw1 = 0.4\nw2 = 0.5", "keys 'validation.w1', 'validation.w2': the paper requires w1 + w2 = 1"),
        ("[defence]\ntest_fraction = 1.0", "key 'defence.test_fraction': test_fraction must be in [0, 1)"),
        (
            "[baseline]\nexhaustive_sample = 0",
            "key 'baseline.exhaustive_sample': exhaustive_sample must be an integer >= 1",
        ),
        ("baselines = []\n[baselines]\nx = 1", "not valid TOML"),
    ],
)
def test_bad_section_names_file_key_and_problem(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError) as info:
        load_sweep_config(path)
    assert str(info.value).startswith(f"{path}: ")
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_validation_weights_checked_together(tmp_path: Path) -> None:
    path = tmp_path / "sweep.toml"
    path.write_text("[validation]\nw1 = 0.4\nw2 = 0.6\n")
    c = load_sweep_config(path)
    assert (c.validation.w1, c.validation.w2) == (0.4, 0.6)  # no intermediate state is refused


def test_derived_fields_cannot_be_set_in_code() -> None:
    with pytest.raises(ConfigError, match="key 'env.observation' is not a setting of a sweep"):
        SweepConfig(env=EnvConfig(observation="blind"))
    with pytest.raises(ConfigError, match="key 'defence.cdg'"):
        SweepConfig(defence=DefenceConfig(cdg=CDGConfig(degree=2)))


@pytest.mark.parametrize("path", sorted((TESTS.parent / "results").glob("*/config.toml")), ids=lambda p: p.parent.name)
def test_committed_configs_load(path: Path) -> None:
    config = load_sweep_config(path)
    assert to_toml(config) == path.read_text(encoding="utf-8")  # written by to_toml, every key


def test_committed_configs_exist() -> None:
    assert len(list((TESTS.parent / "results").glob("*/config.toml"))) >= 3


def test_on_job_sees_every_job_once(tmp_path: Path) -> None:
    seen: list[tuple[str, bool, bool]] = []
    run_sweep(
        SMALL,
        tmp_path / "run",
        job_fn=fake_jobs.failing_job,
        progress=False,
        on_job=lambda job, ok, tables: seen.append((job.job_id, ok, tables is not None)),
    )
    assert sorted(j for j, _, _ in seen) == sorted(j.job_id for j in expand_jobs(SMALL))
    assert all(ok == has_rows for _, ok, has_rows in seen) and sum(ok for _, ok, _ in seen) == 4


@pytest.mark.skipif(importlib.util.find_spec("tensorboard") is None, reason="tensorboard is not installed")
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_sweep_tensorboard(tmp_path: Path, capsys: CapSys) -> None:
    from cli_helpers import tensorboard_scalars

    config = tmp_path / "sweep.toml"
    config.write_text(to_toml(SMALL))
    tb = tmp_path / "tb"
    argv = ["sweep", "--config", str(config), "--out", str(tmp_path / "run"), "--quiet", "--tensorboard", str(tb)]
    assert main([*argv, "--job-fn", "fake_jobs:fake_job"]) == 0
    capsys.readouterr()
    scalars = tensorboard_scalars(tb)
    assert [int(v) for _, v in scalars["sweep/jobs_done"]] == list(range(1, 9))
    assert len(scalars["sweep/precision_cdg"]) == 8 and all(0 <= v <= 1 for _, v in scalars["sweep/precision_cdg"])
    assert len(scalars["sweep/immune_fair_gb"]) == 8


def test_record_spatial_is_written_only_when_on(tmp_path: Path) -> None:
    """record_spatial (ours) is off by default and then absent from to_toml's text (a committed
    config.toml reads as before the key existed); on, it round-trips; a non-boolean is refused."""
    assert SweepConfig().record_spatial is False
    assert "record_spatial" not in to_toml(SweepConfig())
    assert "record_spatial = true" in to_toml(SweepConfig(record_spatial=True))
    path = tmp_path / "sweep.toml"
    path.write_text("record_spatial = 1\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="key 'record_spatial': expected true or false, got 1"):
        load_sweep_config(path)
