"""docs/paper.md names real modules and settings, and its F_attack reading holds."""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import re
from pathlib import Path

import pytest

import gradband

DOC = Path(__file__).resolve().parent.parent / "docs" / "paper.md"
TEXT = DOC.read_text(encoding="utf-8")


def test_every_module_named_exists() -> None:
    names = set(re.findall(r"`(gradband(?:\.\w+)+)`", TEXT))
    assert len(names) > 20
    for name in sorted(names):
        importlib.import_module(name)


def open_points_rows() -> list[list[str]]:
    table = TEXT[TEXT.index("## What the paper leaves open") : TEXT.index("## Where each step lives")]
    rows = [ln.split("|")[1:-1] for ln in table.splitlines() if ln.startswith("| ")]
    assert rows[0][0].strip() == "open point"
    return rows[1:]


def test_every_setting_named_exists() -> None:
    """``Cls.field`` and the bare names after it in a row's setting cell are fields of ``Cls``;
    ``fn(arg=...)`` names a parameter of ``gradband.fn``."""
    rows = open_points_rows()
    assert len(rows) > 20
    checked = 0
    for row in rows:
        setting = row[2]
        cls = None
        for token in re.findall(r"`([^`]+)`", setting):
            if m := re.fullmatch(r"(\w+)\.(\w+)", token):
                cls = m.group(1)
                name = m.group(2)
            elif re.fullmatch(r"\w+", token) and cls is not None:
                name = token
            elif m := re.fullmatch(r"(\w+)\((?:\.\.\., )?(\w+)=.*\)", token):
                assert m.group(2) in inspect.signature(getattr(gradband, m.group(1))).parameters, token
                checked += 1
                continue
            elif re.fullmatch(r'"\w+"', token):
                continue  # a value of the setting before it
            else:
                raise AssertionError(f"unparsed setting {token!r} in row {row[0].strip()!r}")
            assert name in {f.name for f in dataclasses.fields(getattr(gradband, cls))}, f"{cls}.{name}"
            checked += 1
    assert checked > 30


def test_front_door_names_exist() -> None:
    table = TEXT[TEXT.index("## Where each step lives") :]
    for row in table.splitlines()[4:]:
        cells = row.split("|")
        if len(cells) > 3:
            for name in re.findall(r"`(\w+)`", cells[3]):
                assert name in gradband.__all__, name


def test_attack_effect_rows_where_the_agent_arrives() -> None:
    """w1 = 0.25, w2 = 0.75, eps = 30 reproduce the paper's four arrived rows (20 x 20, D = (19, 19))."""
    for steps, expected in ((94, 16.00), (109, 19.75), (85, 13.75), (8, 0.00)):
        assert gradband.f_attack((19, 19), (19, 19), steps, epsilon=30) == pytest.approx(expected)
        assert f"{steps} -> " in TEXT or f"{steps} steps -> " in TEXT


def test_attack_effect_rows_at_t_max_fit_no_single_t_max() -> None:
    """The twelve T_max rows: time term F - 0.75 d over w1 = 0.25 is T_max - eps."""
    rows = [
        ((1, 2), 25.07), ((14, 15), 9.80), ((8, 9), 16.18), ((6, 6), 18.79), ((15, 3), 17.37), ((17, 9), 12.65),
        ((15, 2), 18.10), ((13, 8), 14.40), ((16, 16), 8.18), ((6, 1), 21.65), ((6, 0), 17.27), ((19, 11), 6.00),
    ]  # fmt: skip
    terms = [round((f - gradband.f_attack(cell, (19, 19), 0, epsilon=30)) / 0.25) for cell, f in rows]
    assert sorted(terms) == [0, 0] + [20] * 9 + [26]
