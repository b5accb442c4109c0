"""The committed certified-immunity study (results/certified/): its report is what its pieces give,
no certified agent sits on a map the oracle proved infeasible, the distilled policies certify, and
its generalists load as a user's would."""

from __future__ import annotations

import csv
import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

STUDY = Path(__file__).resolve().parents[1] / "results" / "certified"


def _report_module() -> ModuleType:
    spec = importlib.util.spec_from_file_location("certified_study_report", STUDY / "report.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _rows(name: str) -> list[dict[str, str]]:
    with open(STUDY / "pieces" / name, newline="") as f:
        return list(csv.DictReader(f))


def test_the_committed_report_is_what_the_pieces_give() -> None:
    # render_report raises where a certified agent (a witness) sits on a map proved infeasible
    assert _report_module().render_report() == (STUDY / "report.md").read_text()


def test_distilled_policies_certify_and_agree() -> None:
    pieces = sorted((STUDY / "pieces").glob("distil-*.csv"))
    assert pieces
    for piece in pieces:
        for r in _rows(piece.name):
            # the oracle's policy fitted exactly, then certified independently (gradband.attack.certify)
            assert r["stop"] == "agreement 1.0000" and r["certified"] == "True", (piece.name, r["map_index"])


def test_certified_training_never_loses_the_clean_map() -> None:
    for piece in sorted((STUDY / "pieces").glob("defend-*.csv")):
        rows = [r for r in _rows(piece.name) if r["method"] == "certified" and r["sound"] == "True"]
        assert rows and all(r["retained"] == "True" for r in rows), piece.name
        clean = {
            (r["max_length"], r["map_index"]): int(r["succeeded"]) for r in _rows(piece.name) if r["method"] == "clean"
        }
        for r in rows:  # the agent kept is never worse on the certificate than the clean one
            assert int(r["succeeded"]) <= clean[(r["max_length"], r["map_index"])]


@pytest.mark.parametrize("size", [8, 10])
def test_the_generalists_load(size: int) -> None:
    from gradband.agents.loading import load_agent

    agent = load_agent(str(STUDY / "agents" / f"gen-r2-n{size}"), width=size, height=size)
    assert agent.env_config.observation == "local" and agent.env_config.view_radius == 2
