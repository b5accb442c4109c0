"""Tests of the sweep's Ray backend (gradband.experiments.sweep, ``--backend ray``): joining a
cluster or starting a local instance, a cluster that does not answer, retries in sweep.log.

They run where Ray is installed (``pip install 'gradband[ray]'``) and skip otherwise. Each test
starts from no Ray connection in this process and ends with none (``ray.shutdown``), and sets
``RAY_TMPDIR`` to a directory of its own, so that neither a cluster another test (or anyone on
the machine) started nor its address file changes what the test sees.
"""

from __future__ import annotations

import dataclasses
import re
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

import fake_jobs
from gradband.cli.main import main
from gradband.experiments.sweep import run_sweep, sweep_summary
from gradband.experiments.sweep_config import Execution
from test_sweep import SMALL, env_with_tests, snapshot

ray = pytest.importorskip("ray")

CapSys = pytest.CaptureFixture[str]


@pytest.fixture(autouse=True)
def ray_tmpdir(monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """No Ray connection before or after the test; Ray's files (sessions, the address file of
    ``ray start``) in a short directory of the test's own (Ray's socket paths are length-bound)."""
    ray.shutdown()
    top = Path(tempfile.mkdtemp(prefix="gbray", dir="/tmp"))
    monkeypatch.setenv("RAY_TMPDIR", str(top))
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    monkeypatch.setenv("PYTHONPATH", env_with_tests()["PYTHONPATH"])  # Ray workers import fake_jobs
    try:
        yield top
    finally:
        ray.shutdown()
        subprocess.run(["rm", "-rf", str(top)], check=False)


def dead_address() -> str:
    """A ``host:port`` where nothing listens (a port just freed)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"127.0.0.1:{port}"


def write_address_file(ray_tmpdir: Path, address: str) -> None:
    """What ``ray start`` leaves behind: ``$RAY_TMPDIR/ray/ray_current_cluster``."""
    (ray_tmpdir / "ray").mkdir(exist_ok=True)
    (ray_tmpdir / "ray" / "ray_current_cluster").write_text(address + "\n")


def files_state(root: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``root``: its bytes and modification time."""
    return {str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()}


def sweep_args(run: Path, *extra: str) -> list[str]:
    return ["sweep", "--quick", "--out", str(run), "--no-progress", "--job-fn", "fake_jobs:fake_job", *extra]


def test_ray_backend(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Failed jobs, resume, the same rows as the local backend, and retries of a task whose
    worker died, each one logged in sweep.log -- on one Ray instance this process started
    (``ray.is_initialized()``: the sweep uses it and leaves it open)."""
    markers = tmp_path / "markers"
    markers.mkdir()
    monkeypatch.setenv("GRADBAND_FAKE_MARKERS", str(markers))  # before ray.init: the workers inherit it
    ray.init(address="local", num_cpus=2, include_dashboard=False)
    local = dataclasses.replace(SMALL, sizes=(10,))  # 4 jobs: 2 chunks x 2 presets
    config = dataclasses.replace(local, execution=Execution(backend="ray", workers=2, max_retries=1))
    run_sweep(config, tmp_path / "ray", job_fn=fake_jobs.failing_job, progress=False)
    summary = sweep_summary(tmp_path / "ray")
    assert (summary.done, summary.failed) == (2, 2)
    run_sweep(config, tmp_path / "ray", resume=True, job_fn=fake_jobs.fake_job, progress=False)
    run_sweep(local, tmp_path / "local", job_fn=fake_jobs.fake_job, progress=False)
    assert snapshot(tmp_path / "ray") == snapshot(tmp_path / "local")
    # A task whose worker dies is rerun (max_retries), and the rerun is in sweep.log.
    run_sweep(config, tmp_path / "dying", job_fn=fake_jobs.dying_job, progress=False)
    assert len(list(markers.iterdir())) == 2
    assert snapshot(tmp_path / "dying") == snapshot(tmp_path / "local")
    text = (tmp_path / "dying" / "sweep.log").read_text()
    retried = re.findall(
        r" WARNING job (\S+): Ray task lost its worker \(WorkerCrashedError: .*; rerunning it \(1 of 1\)$", text, re.M
    )
    assert sorted(retried) == sorted(p.name for p in markers.iterdir())
    # Dying every time: retried max_retries times, then failed with Ray's reason.
    run_sweep(config, tmp_path / "always", job_fn=fake_jobs.always_dying_job, progress=False)
    summary = sweep_summary(tmp_path / "always")
    assert (summary.done, summary.failed) == (2, 2)
    text = (tmp_path / "always" / "sweep.log").read_text()
    assert text.count("rerunning it (1 of 1)") == 2
    assert text.count("Ray task failed after 1 retry(ies): WorkerCrashedError") == 2
    assert ray.is_initialized()  # this process's connection is left open


def test_without_address_a_stale_cluster_file_is_ignored(tmp_path: Path, ray_tmpdir: Path, capsys: CapSys) -> None:
    """No --address where ``ray start`` left its address file (here of a cluster long gone):
    a bare ``ray.init(num_cpus=...)`` would join it and refuse num_cpus; the sweep starts its
    own local instance of --workers CPUs, and disconnects at the end."""
    write_address_file(ray_tmpdir, dead_address())
    run = tmp_path / "run"
    assert main(sweep_args(run, "--backend", "ray", "--workers", "2")) == 0
    summary = sweep_summary(run)
    assert (summary.done, summary.failed) == (summary.total, 0)
    assert ", 2 CPU(s), " in (run / "sweep.log").read_text()
    assert not ray.is_initialized()
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize("how", ["stale file, auto", "explicit", "RAY_ADDRESS"])
def test_a_cluster_that_does_not_answer_is_one_line(
    how: str, tmp_path: Path, ray_tmpdir: Path, monkeypatch: pytest.MonkeyPatch, capsys: CapSys
) -> None:
    """--address auto with a stale address file, a host:port where nothing listens, RAY_ADDRESS
    naming one: one line, exit 2, within seconds (ray.init would wait minutes), and no run
    directory."""
    address = dead_address()
    extra = ["--address", address]
    if how == "stale file, auto":
        write_address_file(ray_tmpdir, address)
        extra = ["--address", "auto"]
    elif how == "RAY_ADDRESS":
        monkeypatch.setenv("RAY_ADDRESS", address)
        extra = []
    run = tmp_path / "parent" / "run"
    start = time.monotonic()
    assert main(sweep_args(run, "--backend", "ray", *extra)) == 2
    assert time.monotonic() - start < 30
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("gradband: error: Ray address ")
    assert "no Ray cluster answers there" in err
    assert not (tmp_path / "parent").exists()
    assert not ray.is_initialized()


def test_resume_on_a_cluster_that_does_not_answer_leaves_the_run_untouched(tmp_path: Path, capsys: CapSys) -> None:
    run = tmp_path / "run"
    assert main([*sweep_args(run), "--workers", "1"]) == 0
    before = files_state(run)
    assert main([*sweep_args(run, "--backend", "ray", "--address", dead_address()), "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no Ray cluster answers there" in err
    assert files_state(run) == before


def test_auto_without_any_cluster_is_one_line(tmp_path: Path, capsys: CapSys) -> None:
    """--address auto, no address file, no Ray process on this machine: Ray's own message, one line."""
    from ray._private.services import find_gcs_addresses

    if find_gcs_addresses():
        pytest.skip("a Ray cluster runs on this machine")
    run = tmp_path / "run"
    assert main(sweep_args(run, "--backend", "ray", "--address", "auto")) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Could not find any running Ray instance" in err
    assert not run.exists()


@pytest.fixture
def running_cluster(ray_tmpdir: Path) -> Iterator[str]:
    """A Ray cluster of 1 CPU run by a child process (ended by its pid's stdin closing), its
    address in the file ``ray start`` writes; yields its address."""
    code = (
        "import sys, ray\n"
        "ray.init(address='local', num_cpus=1, include_dashboard=False)\n"
        "print(ray.get_runtime_context().gcs_address, flush=True)\n"
        "sys.stdin.read()\n"
        "ray.shutdown()\n"
    )
    child = subprocess.Popen(
        [sys.executable, "-c", code],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env_with_tests(),
    )
    assert child.stdin is not None and child.stdout is not None
    try:
        address = child.stdout.readline().strip()
        assert address, "the child's Ray cluster did not start"
        write_address_file(ray_tmpdir, address)
        yield address
    finally:
        child.stdin.close()
        try:
            child.wait(timeout=60)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
        child.stdout.close()


def test_auto_joins_the_running_cluster(tmp_path: Path, running_cluster: str, capsys: CapSys) -> None:
    """--address auto joins the cluster running here (no num_cpus given: Ray refuses it there),
    its size being the cluster's; the jobs run on its workers; the sweep disconnects at the end."""
    run = tmp_path / "run"
    assert main(sweep_args(run, "--backend", "ray", "--address", "auto", "--workers", "2")) == 0
    summary = sweep_summary(run)
    assert (summary.done, summary.failed) == (summary.total, 0)
    text = (run / "sweep.log").read_text()
    port = running_cluster.rpartition(":")[2]
    assert f":{port}, 1 CPU(s), 2 task(s) in flight at most" in text
    assert not ray.is_initialized()
    assert "Traceback" not in capsys.readouterr().err
