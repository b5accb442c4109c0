"""The shared progress bars (gradband.progress): what they show, that quiet shows nothing, and that\na stderr that is not a terminal gets plain complete lines, one per interval, never a cursor escape."""

from __future__ import annotations

import contextlib
import io
import os
import re
import select
import struct
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from gradband import progress
from gradband.progress import PLAIN_SECONDS, ProgressBar, TrainerProgress, write


def _rec(update: float, share: float, **extra: float) -> dict[str, float]:
    return {"update": update, "seconds": 2.0, "samples": 100.0, "charts/solved_share": share, **extra}


def test_trainer_progress_counts_solved_agents(capsys: pytest.CaptureFixture[str]) -> None:
    progress = TrainerProgress(4, desc="defend (gb)", counting="maps well trained")
    progress(_rec(10, 0.5))
    assert progress.solved == 2
    progress(_rec(20, 0.5, agents=2))  # the records' agent count wins
    assert progress.bar.total == 2 and progress.solved == 1
    progress.close(2)
    err = capsys.readouterr().err
    assert "defend (gb): 2/2 maps well trained" in err
    assert "update 20, 2.0 s" in err


def test_quiet_draws_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    progress = TrainerProgress(2, desc="training", counting="maps solved", enabled=False)
    progress(_rec(1, 1.0))
    progress.close()
    with ProgressBar(3, desc="jobs", unit="job", enabled=False) as bar:
        bar.advance(2)
        bar.set_postfix("fast")
        bar.set_count(3)
        assert bar.count == 3
    assert capsys.readouterr().err == ""
    write("a line", bars_shown=False)
    assert capsys.readouterr().err == "a line\n"


def test_bar_layout(capsys: pytest.CaptureFixture[str]) -> None:
    with ProgressBar(5, desc="  10 x 10", unit="map", initial=1) as bar:
        bar.advance(2)
        bar.set_postfix("1.00 maps/s")
        bar.set_count(3)  # unchanged count: redrawn with the new postfix
    err = capsys.readouterr().err
    assert "  10 x 10" in err and "3/5" in err and "1.00 maps/s" in err
    write("above the bars")
    assert "above the bars" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------------
# Where stderr is not a terminal: plain, complete lines, one per interval
# ---------------------------------------------------------------------------------------------
LINE = re.compile(
    r"^(?P<desc>[^:]+): (?P<n>\d+)/(?P<total>\d+) (?P<counting>[^(,]+) \(\d+ %\), (\d+:)?\d\d:\d\d elapsed(, .+)?$"
)


class _Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> _Clock:
    fake = _Clock()
    monkeypatch.setattr(progress, "_monotonic", fake)
    return fake


@contextlib.contextmanager
def redirected() -> Iterator[io.StringIO]:
    """stderr as a StringIO, as a file or a pipe would be: not a terminal (inside the test: pytest's
    capture sets sys.stderr again between a fixture and the test)."""
    stream = io.StringIO()
    with contextlib.redirect_stderr(stream):
        yield stream


def _lines(text: str) -> list[str]:
    assert "\r" not in text and "\x1b" not in text  # no carriage return, no escape sequence
    assert text == "" or text.endswith("\n")  # complete lines only
    return text.splitlines()


def test_plain_lines_one_per_interval(clock: _Clock) -> None:
    with redirected() as err:
        _one_per_interval(clock, err)


def _one_per_interval(clock: _Clock, redirected: io.StringIO) -> None:
    assert not progress.stderr_is_terminal()
    bar = ProgressBar(10, desc="jobs", unit="job")
    assert bar.plain
    clock.now += 1
    bar.advance()  # the first change: a line at once
    assert _lines(redirected.getvalue()) == ["jobs: 1/10 jobs (10 %), 00:01 elapsed"]
    for _ in range(3):  # within PLAIN_SECONDS of it: no line
        clock.now += 2
        bar.advance()
    assert len(_lines(redirected.getvalue())) == 1
    clock.now = 100 + 1 + PLAIN_SECONDS
    bar.set_postfix("0.50 maps/s, 1 failed")
    bar.advance()
    clock.now += 3
    bar.advance(2)
    clock.now += 600
    bar.close()  # the last state, once
    bar.close()
    lines = _lines(redirected.getvalue())
    assert lines == [
        "jobs: 1/10 jobs (10 %), 00:01 elapsed",
        "jobs: 5/10 jobs (50 %), 00:11 elapsed, 0.50 maps/s, 1 failed",
        "jobs: 7/10 jobs (70 %), 10:14 elapsed, 0.50 maps/s, 1 failed",
    ]
    assert all(LINE.match(line) for line in lines)


def test_plain_close_repeats_nothing(clock: _Clock) -> None:
    with redirected() as err, ProgressBar(3, desc="certify", unit="baffle", counting="baffles rolled out") as bar:
        bar.set_count(3)
        clock.now += 4000
        bar.set_count(3)  # unchanged: no new line at the close either
    assert _lines(err.getvalue()) == ["certify: 3/3 baffles rolled out (100 %), 00:00 elapsed"]


def test_trainer_progress_writes_a_line_per_interval(clock: _Clock) -> None:
    """Records every update (many a second): the first one, then one per PLAIN_SECONDS, then the end."""
    with redirected() as err:
        bar = TrainerProgress(8, desc="training", counting="maps solved")
        for update in range(1, 241):  # 30 s of records, 1/8 s apart
            clock.now += 0.125
            bar(_rec(update, update / 240))
        bar.close(8)
    lines = _lines(err.getvalue())
    assert 3 <= len(lines) <= 5, lines
    assert all(LINE.match(line) for line in lines), lines
    assert lines[0].startswith("training: 0/8 maps solved (0 %), 00:00 elapsed, update 1,")
    assert lines[-1].startswith("training: 8/8 maps solved (100 %), 00:30 elapsed, update ")


def test_write_is_plain_where_there_are_no_bars() -> None:
    with redirected() as err:
        write("gradband sweep: a line \x1b[31m")  # bars_shown, but stderr is no terminal
    assert err.getvalue() == "gradband sweep: a line \\x1b[31m\n"


def test_a_terminal_gets_a_tqdm_bar(monkeypatch: pytest.MonkeyPatch) -> None:
    """Where stderr is a terminal (a pseudo-terminal here), the bar is tqdm's, redrawn in place."""
    pty = pytest.importorskip("pty")
    fcntl = pytest.importorskip("fcntl")
    termios = pytest.importorskip("termios")
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))  # 80 columns
    stream = io.TextIOWrapper(io.FileIO(slave, "w"), write_through=True)
    monkeypatch.setattr(sys, "stderr", stream)
    try:
        assert progress.stderr_is_terminal()
        with ProgressBar(4, desc="jobs", unit="job") as bar:
            assert not bar.plain
            bar.advance(4)
        stream.flush()
        drawn = b""
        while select.select([master], [], [], 0.5)[0]:
            drawn += os.read(master, 65536)
    finally:
        monkeypatch.undo()
        stream.close()
        os.close(master)
    assert b"\r" in drawn and b"4/4" in drawn


def test_a_sweep_into_a_file_writes_complete_lines(tmp_path: Path) -> None:
    """``gradband sweep`` with stderr redirected to a file: the bars (jobs, maps per size) as
    complete lines, no cursor movement."""
    err = tmp_path / "stderr.txt"
    argv = [sys.executable, "-m", "gradband", "sweep", "--demo", "--sizes", "4,6", "--maps-per-size", "2"]
    argv += ["--presets", "blind", "--out", str(tmp_path / "run"), "--job-fn", "fake_jobs:fake_job", "--workers", "1"]
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).parent)}
    with err.open("w") as fh:
        done = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=fh, env=env, timeout=300, check=False)
    assert done.returncode == 0, err.read_text()
    lines = _lines(err.read_text())
    assert any(line.startswith("jobs: 2/2 jobs (100 %)") for line in lines), lines
    assert any(line.startswith("  4 x 4: 2/2 maps (100 %)") for line in lines), lines
    assert any(line.startswith("  6 x 6: 2/2 maps (100 %)") for line in lines), lines
    assert all(LINE.match(line) for line in lines), lines
