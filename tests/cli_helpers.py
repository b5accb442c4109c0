"""Helpers shared by the CLI tests: run ``gradband`` in-process and check its one-line errors."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from gradband.cli.main import main

CapSys = pytest.CaptureFixture[str]


def run(capsys: CapSys, *argv: str | Path) -> tuple[int, str, str]:
    """``main(argv)`` with its exit status, stdout and stderr."""
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_one_line_error(code: int, err: str, *fragments: str, ignore_blank_lines: bool = False) -> None:
    """Exit status 2 and exactly one stderr line ``gradband: error: ...`` holding every fragment,
    no traceback. ``ignore_blank_lines``: blank lines (a closed progress bar) do not count."""
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()] if ignore_blank_lines else err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("gradband: error: ")
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


def tensorboard_scalars(log_dir: Path) -> dict[str, list[tuple[int, float]]]:
    """Every scalar series of the TensorBoard event files under ``log_dir``: tag -> [(step, value)]."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, list[tuple[int, float]]] = {}
    for events in sorted(log_dir.rglob("events.out.tfevents*")):
        acc = EventAccumulator(str(events), size_guidance={"scalars": 0})
        acc.Reload()
        for tag in acc.Tags()["scalars"]:
            out.setdefault(tag, []).extend((e.step, e.value) for e in acc.Scalars(tag))
    return out


def leaf_parsers() -> dict[tuple[str, ...], argparse.ArgumentParser]:
    """Every leaf command of ``gradband`` by its words (``("map", "generate")``) and its parser."""
    from gradband.cli.main import build_parser

    out: dict[tuple[str, ...], argparse.ArgumentParser] = {}

    def walk(parser: argparse.ArgumentParser, path: tuple[str, ...]) -> None:
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            out[path] = parser
        for action in subs:
            for name, sub in action.choices.items():
                walk(sub, (*path, name))

    walk(build_parser(), ())
    return out
