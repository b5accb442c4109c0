"""``--tensorboard DIR`` (ours): one subdirectory per run (issue 30)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest


def test_each_run_logs_into_a_subdirectory_of_its_own(tmp_path: Path) -> None:
    """A rerun into the same --tensorboard DIR is a run of its own, not steps mixed into the first's."""
    pytest.importorskip("tensorboard", reason="tensorboard is not installed (pip install 'gradband[tensorboard]')")
    from cli_helpers import tensorboard_scalars
    from gradband.progress import ScalarLog, run_name

    assert re.fullmatch(r"\d{8}-\d{6}-\d+", run_name())
    for run, value in (("first", 1.0), ("second", 2.0)):
        log = ScalarLog(str(tmp_path), run=run)
        log.scalars({"charts/x": value}, 5)
        log.close()
        assert log.run_dir == tmp_path / run
    assert sorted(p.name for p in tmp_path.iterdir()) == ["first", "second"]
    assert tensorboard_scalars(tmp_path / "first")["charts/x"] == [(5, 1.0)]
    assert tensorboard_scalars(tmp_path / "second")["charts/x"] == [(5, 2.0)]
    default = ScalarLog(str(tmp_path / "tb"))
    default.close()
    assert [p.name for p in (tmp_path / "tb").iterdir()] == [default.run_dir.name]
