"""Tests of ``gradband demo``: the whole pipeline on the embedded DEMO configuration (here
monkeypatched to a tiny one), the report, and a resume of the same run directory."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

import gradband.experiments.sweep_config
from gradband.agents.config import TrainConfig
from gradband.attack.config import BaselineConfig
from gradband.cli.main import main
from gradband.defence.config import DefenceConfig
from gradband.experiments.sweep import sweep_summary
from gradband.experiments.sweep_config import Execution, SweepConfig
from gradband.report.markdown import headline_for

CapSys = pytest.CaptureFixture[str]

TINY_DEMO = SweepConfig(
    sizes=(6,),
    maps_per_size=2,
    maps_per_job=2,
    presets=("blind",),
    train=TrainConfig(max_seconds=5.0, max_updates=800),
    defence=DefenceConfig(max_seconds=2.0, max_updates=60),
    baseline=BaselineConfig(exhaustive_sample=20),
    execution=Execution(workers=1, max_retries=0),
)


def finished(run_dir: Path) -> list[tuple[str, str, str]]:
    con = sqlite3.connect(run_dir / "results.sqlite")
    try:
        return [tuple(r) for r in con.execute("SELECT job_id, status, finished_at FROM jobs ORDER BY job_id")]
    finally:
        con.close()


def headline_block(stdout: str) -> str:
    """The printed headline table: the lines of stdout that are table rows."""
    return "\n".join(line for line in stdout.splitlines() if line.startswith("|"))


def test_demo_runs_then_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: CapSys) -> None:
    monkeypatch.setattr(gradband.experiments.sweep_config, "DEMO", TINY_DEMO)
    out = tmp_path / "demo"

    assert main(["demo", "--out", str(out), "--quiet"]) == 0
    first = capsys.readouterr()
    table = headline_block(first.out)
    assert table == headline_for(out)
    assert table.splitlines()[0].startswith("| N | preset | density |")
    assert len(table.splitlines()) == 3  # header, rule, one (size, preset, density) row
    assert table.splitlines()[2].startswith("| 6 | blind | 0.1 |")
    assert "1/1 jobs done, 0 failed" in first.out
    assert first.out.rstrip().endswith(f"report: {out / 'report.md'}")
    assert (out / "report.md").is_file()
    assert first.err == ""  # --quiet: no progress bars and no opening line on stderr
    jobs_before = finished(out)
    assert [(j, s) for j, s, _ in jobs_before] == [("n6-blind-d0.1-s0-c000", "done")]

    # Again, into the same directory (--workers only changes [execution]): a resume, no job reruns.
    assert main(["demo", "--out", str(out), "--workers", "1"]) == 0
    second = capsys.readouterr()
    assert "sizes [6], 2 maps each" in second.err and "(resuming)" in second.err
    assert "\r" not in second.err and "\x1b" not in second.err  # stderr is no terminal: plain lines
    assert headline_block(second.out) == table
    assert "1/1 jobs done, 0 failed" in second.out
    assert finished(out) == jobs_before  # same rows, same finish times: nothing re-ran
    summary = sweep_summary(out)
    assert (summary.total, summary.done, summary.failed, summary.pending) == (1, 1, 0, 0)
    log = (out / "sweep.log").read_text()
    assert log.count("done in") == 1
    assert "1 done, 0 to run" in log


def test_demo_refuses_other_run_directory(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: CapSys) -> None:
    """A directory that is not empty and not a run: one error line, exit 2, nothing written."""
    monkeypatch.setattr(gradband.experiments.sweep_config, "DEMO", TINY_DEMO)
    out = tmp_path / "busy"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    assert main(["demo", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("gradband: error:")
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
