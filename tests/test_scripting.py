"""Output users can script against: the shared ``--json``, ``--force`` and ``--quiet`` pieces of
:mod:`gradband.cli.options`, and the one quiet flag across the commands (the commands' own
``--json`` and ``--force`` runs are in their test files)."""

from __future__ import annotations

import argparse
import io
import json
import math
import os
from pathlib import Path

import pytest

from gradband.cli.main import build_parser
from gradband.cli.options import (
    add_json_option,
    add_quiet_option,
    emit_json,
    human_output,
    prepare_out_dir,
)
from gradband.errors import ConfigError

OWNED = ("summary.json", "examples.csv", "examples", "band.png")


def _filled(root: Path) -> Path:
    root.mkdir()
    (root / "summary.json").write_text("{}")
    (root / "examples").mkdir()
    (root / "examples" / "row_01.txt").write_text("..\n..\n")
    (root / ".examples.csv.abc123.tmp").write_text("half")  # an interrupted atomic write
    return root


def test_absent_and_empty_out_are_accepted(tmp_path: Path) -> None:
    assert prepare_out_dir(tmp_path / "new", force=False, owned=OWNED, command="gradband x") == tmp_path / "new"
    assert not (tmp_path / "new").exists()  # nothing created here
    (tmp_path / "empty").mkdir()
    prepare_out_dir(tmp_path / "empty", force=False, owned=OWNED, command="gradband x")


def test_non_empty_out_is_refused_without_force(tmp_path: Path) -> None:
    out = _filled(tmp_path / "out")
    with pytest.raises(ConfigError, match=r"out: the output directory is not empty; give --force"):
        prepare_out_dir(out, force=False, owned=OWNED, command="gradband x")
    assert (out / "summary.json").is_file()


def test_force_clears_only_a_directory_of_the_commands_own_output(tmp_path: Path) -> None:
    out = _filled(tmp_path / "out")
    prepare_out_dir(out, force=True, owned=OWNED, command="gradband x")
    assert list(out.iterdir()) == []
    mixed = _filled(tmp_path / "mixed")
    (mixed / "thesis.tex").write_text("mine")
    with pytest.raises(ConfigError, match=r"holds 'thesis.tex', which gradband x does not write"):
        prepare_out_dir(mixed, force=True, owned=OWNED, command="gradband x")
    assert (mixed / "thesis.tex").read_text() == "mine" and (mixed / "summary.json").is_file()


def test_force_never_follows_a_symbolic_link(tmp_path: Path) -> None:
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "precious.txt").write_text("keep")
    out = tmp_path / "out"
    out.mkdir()
    os.symlink(outside, out / "examples")  # a link named like an output directory
    os.symlink(outside / "precious.txt", out / "summary.json")
    prepare_out_dir(out, force=True, owned=OWNED, command="gradband x")
    assert list(out.iterdir()) == []
    assert (outside / "precious.txt").read_text() == "keep"
    link = tmp_path / "link"
    os.symlink(out, link)
    (out / "summary.json").write_text("{}")
    with pytest.raises(ConfigError, match=r"link: is a symbolic link"):
        prepare_out_dir(link, force=True, owned=OWNED, command="gradband x")
    assert (out / "summary.json").is_file()


def _json_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_json_option(parser, "a test summary")
    return parser.parse_args(list(argv))


def test_emit_json_is_one_strict_object_and_human_text_moves_to_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    args = _json_args("--json")
    with human_output(args):
        print("a table for people")
    emit_json(args, {"precision": math.nan, "path": Path("a/b"), "n": 3})
    out, err = capsys.readouterr()
    assert err == "a table for people\n"
    assert out.count("\n") == 1 and json.loads(out) == {"precision": None, "path": "a/b", "n": 3}
    plain = _json_args()
    with human_output(plain):
        print("a table for people")
    emit_json(plain, {"n": 3})
    out, err = capsys.readouterr()
    assert out == "a table for people\n" and err == ""


#: Every command that shows progress bars, with what it needs to parse.
PROGRESS_COMMANDS = {
    "train": ["train", "--size", "8", "--out", "x"],
    "defend": ["defend", "--method", "gb", "--agent", "a", "--examples", "e", "--out", "x"],
    "sweep": ["sweep", "--out", "x"],
    "demo": ["demo"],
    "sensitivity": ["sensitivity", "--config", "c.toml", "--out", "x"],
}


@pytest.mark.parametrize("command", sorted(PROGRESS_COMMANDS))
def test_one_quiet_flag_everywhere(command: str) -> None:
    parser = build_parser()
    argv = PROGRESS_COMMANDS[command]
    assert parser.parse_args(argv).quiet is False
    assert parser.parse_args([*argv, "--quiet"]).quiet is True
    assert parser.parse_args([*argv, "-q"]).quiet is True
    assert parser.parse_args([*argv, "--no-progress"]).quiet is True  # the deprecated alias


def test_the_deprecated_alias_is_hidden(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    add_quiet_option(parser)
    help_text = io.StringIO()
    parser.print_help(help_text)
    assert "--quiet" in help_text.getvalue() and "--no-progress" not in help_text.getvalue()
    for command in ("sweep", "sensitivity"):
        sub = build_parser()._subparsers._group_actions[0].choices[command]  # type: ignore[union-attr]
        assert "--no-progress" not in sub.format_help()


@pytest.mark.parametrize("command", ["train", "eval", "attack", "defend"])
def test_json_and_force_are_offered(command: str) -> None:
    sub = build_parser()._subparsers._group_actions[0].choices[command]  # type: ignore[union-attr]
    text = sub.format_help()
    assert "--json" in text
    assert ("--force" in text) == (command != "eval")  # eval writes no files
