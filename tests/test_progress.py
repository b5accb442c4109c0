"""The shared progress bars (gradband.progress): what they show, and that quiet shows nothing."""

from __future__ import annotations

import pytest

from gradband.progress import ProgressBar, TrainerProgress, write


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
