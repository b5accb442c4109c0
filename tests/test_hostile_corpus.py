"""The second hostile corpus (issue 29, :mod:`hostile_corpus`): every case through a real
``python -m gradband`` process in an empty directory; refused as the README promises (exit 2,
one ``gradband: error:`` line naming what is wrong, no traceback, nothing written) or, where
the case is legitimate, done."""

from __future__ import annotations

from pathlib import Path

import pytest

from hostile_corpus import CASES, problems, run_case
from limited_run import subprocess_env


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_case(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    for key, value in subprocess_env().items():
        monkeypatch.setenv(key, value)
    case = CASES[name]
    outcome = run_case(name, case, tmp_path)
    assert problems(case, outcome) == [], (outcome["err"], outcome["written"])


def test_the_corpus_is_large_enough() -> None:
    assert len(CASES) >= 50
