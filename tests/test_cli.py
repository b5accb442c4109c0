"""Tests of the ``gradband`` command line (gradband.cli.main)."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from cli_helpers import CapSys, assert_one_line_error, run
from gradband.cli import main as cli
from gradband.cli.main import build_parser, main
from gradband.world.map_files import load_map
from gradband.world.maps import generate_random_map

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


# ---------------------------------------------------------------------------------------------
# Bad map files: every refusal of gradband.world.maps reaches the CLI as exit 2 and one line
# ---------------------------------------------------------------------------------------------
def _text(content: str, name: str = "bad.txt") -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        path = tmp / name
        path.write_text(content, encoding="utf-8")
        return path

    return make


def _npz(name: str = "bad.npz", **arrays: np.ndarray) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        path = tmp / name
        with path.open("wb") as fh:
            np.savez(fh, **arrays)  # type: ignore[arg-type]
        return path

    return make


def _raw(data: bytes, name: str) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        path = tmp / name
        path.write_bytes(data)
        return path

    return make


def _directory(name: str) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        path = tmp / name
        path.mkdir()
        return path

    return make


_OBS3 = np.zeros((3, 3), dtype=bool)
_S = np.array([0, 0])
_G = np.array([2, 2])

BAD_FILES: dict[str, tuple[Callable[[Path], Path], str]] = {
    "ragged rows": (_text("S..\n..\n..G\n"), "ragged row"),
    "unknown symbol": (_text("S.x\n..G\n"), "unknown symbol"),
    "empty file": (_text(""), "empty map"),
    "blank lines only": (_text("\n\n  \n"), "empty"),
    "missing start": (_text("...\n..G\n"), "no start"),
    "missing destination": (_text("S..\n...\n"), "no destination"),
    "duplicate destination": (_text("S.G\n..G\n"), "destination symbols"),
    "duplicate start": (_text("S.S\n..G\n"), "start symbols"),
    "unreachable destination": (_text("S#.\n##.\n..G\n"), "unreachable"),
    "not utf-8": (_raw(b"S.\xff\n..G\n", "bad.txt"), "UTF-8"),
    "directory": (_directory("dir.txt"), "directory"),
    "invalid json": (_text("{rows: ", "bad.json"), "invalid JSON"),
    "json not an object": (_text("[1, 2]", "bad.json"), "JSON object"),
    "json rows not strings": (_text('{"rows": [1, 2]}', "bad.json"), "rows"),
    "json ragged rows": (_text('{"rows": ["S..", ".G"]}', "bad.json"), "ragged row"),
    "npz bad dtype": (_npz(obstacles=_OBS3.astype(np.int8), start=_S, goal=_G), "dtype bool"),
    "npz missing array": (_npz(obstacles=_OBS3, start=_S), "missing"),
    "npz start on obstacle": (
        _npz(obstacles=np.array([[1, 0, 0], [0, 0, 0], [0, 0, 0]], bool), start=_S, goal=_G),
        "on an obstacle",
    ),
    "npz start outside": (_npz(obstacles=_OBS3, start=np.array([5, 0]), goal=_G), "outside"),
    "npz start equals goal": (_npz(obstacles=_OBS3, start=_G, goal=_G), "same cell"),
    "npz float start": (_npz(obstacles=_OBS3, start=np.array([0.0, 0.0]), goal=_G), "integers"),
    "npz 1-D obstacles": (_npz(obstacles=np.zeros(3, bool), start=_S, goal=_G), "2-D"),
    "npz unreachable": (
        _npz(obstacles=np.array([[0, 1, 0], [1, 0, 0], [0, 0, 0]], bool), start=_S, goal=_G),
        "unreachable",
    ),
    "npz object array": (
        _npz(obstacles=np.array([None, 1], dtype=object), start=_S, goal=_G),
        "not a readable .npz",
    ),
    "npz not a zip": (_raw(b"hello", "bad.npz"), "not a readable .npz"),
    "npz empty": (_raw(b"", "bad.npz"), "not a readable .npz"),
    "nonexistent file": (lambda tmp: tmp / "missing.txt", "no such file"),
    "nonexistent npz": (lambda tmp: tmp / "missing.npz", "no such file"),
    "unknown suffix": (_text("S.\n.G\n", "map.csv"), "unknown map format"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_map_check_bad_file(tmp_path: Path, capsys: CapSys, case: str) -> None:
    make, fragment = BAD_FILES[case]
    path = make(tmp_path)
    code, out, err = run(capsys, "map", "check", str(path))
    assert_one_line_error(code, err, fragment, path.name)
    assert out == ""


@pytest.mark.parametrize("case", ["ragged rows", "npz bad dtype", "nonexistent file"])
def test_map_show_bad_file(tmp_path: Path, capsys: CapSys, case: str) -> None:
    make, fragment = BAD_FILES[case]
    code, out, err = run(capsys, "map", "show", str(make(tmp_path)))
    assert_one_line_error(code, err, fragment)
    assert out == ""


def test_map_check_npy_payload_with_npz_suffix(tmp_path: Path, capsys: CapSys) -> None:
    path = tmp_path / "single.npz"
    with path.open("wb") as fh:
        np.save(fh, _OBS3)
    code, _, err = run(capsys, "map", "check", str(path))
    assert_one_line_error(code, err, "single.npz")


def test_map_check_bad_movingai_file(tmp_path: Path, capsys: CapSys) -> None:
    pytest.importorskip("gradband.world.movingai", reason="gradband.world.movingai not written yet")
    path = tmp_path / "bad.map"
    path.write_text("this is not a MovingAI map\n")
    code, _, err = run(capsys, "map", "check", str(path))
    assert_one_line_error(code, err, "bad.map")


def test_map_check_stops_at_first_bad_file(tmp_path: Path, capsys: CapSys) -> None:
    good = tmp_path / "good.txt"
    good.write_text("S.\n.G\n")
    bad = _text("S.x\n..G\n")(tmp_path)
    never = tmp_path / "never.txt"
    never.write_text("S.\n.G\n")
    code, out, err = run(capsys, "map", "check", str(good), str(bad), str(never))
    assert_one_line_error(code, err, "bad.txt", "unknown symbol")
    assert out.splitlines() == [f"OK {good}: 2 x 2, density 0.000, start (0, 0), destination (1, 1), shortest path 2"]


def test_subprocess_map_check_bad_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.txt"
    bad.write_text("S..\n..\n..G\n")
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(
        [sys.executable, "-m", "gradband", "map", "check", str(bad)],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("gradband: error: ") and "ragged row" in lines[0]
    assert proc.stdout == ""


# ---------------------------------------------------------------------------------------------
# map generate
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".txt", ".json", ".npz"])
def test_generate_round_trips_through_check(tmp_path: Path, capsys: CapSys, suffix: str) -> None:
    out = tmp_path / f"m{suffix}"
    code, stdout, err = run(
        capsys, "map", "generate", "--size", "12", "--density", "0.2", "--seed", "7", "--out", str(out)
    )
    assert code == 0 and err == ""
    assert len(stdout.splitlines()) == 1 and stdout.startswith(f"wrote {out}: 12 x 12")
    assert load_map(out) == generate_random_map(12, 0.2, seed=7)
    code, stdout, err = run(capsys, "map", "check", str(out))
    assert code == 0 and err == ""
    assert stdout.startswith(f"OK {out}: 12 x 12, density ")


def test_generate_rectangular_with_start_and_goal(tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "r.txt"
    code, stdout, _ = run(
        capsys,
        "map",
        "generate",
        "--height",
        "5",
        "--width",
        "9",
        "--density",
        "0",
        "--start",
        "2",
        "1",
        "--goal",
        "8",
        "0",
        "--out",
        str(out),
    )
    assert code == 0
    gm = load_map(out)
    assert gm.shape == (5, 9) and gm.start == (2, 1) and gm.goal == (8, 0)
    assert "9 x 5" in stdout and "shortest path 7" in stdout


def test_generate_default_is_20_square(tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "d.txt"
    assert run(capsys, "map", "generate", "--out", str(out))[0] == 0
    gm = load_map(out)
    assert gm.shape == (20, 20) and gm.start == (0, 0) and gm.goal == (19, 19)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--density", "0.99"], "no solvable"),
        (["--density", "1.5"], "density"),
        (["--density", "nan"], "density"),
        (["--size", "0"], "map size"),
        (["--size", "5000"], "map size"),
        (["--start", "30", "0"], "outside"),
        (["--goal", "0", "0"], "same cell"),
    ],
)
def test_generate_impossible_request(tmp_path: Path, capsys: CapSys, args: list[str], fragment: str) -> None:
    out = tmp_path / "m.txt"
    code, stdout, err = run(capsys, "map", "generate", *args, "--out", str(out))
    assert_one_line_error(code, err, fragment)
    assert stdout == ""
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_generate_unwritable_output(tmp_path: Path, capsys: CapSys) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(capsys, "map", "generate", "--size", "4", "--out", str(blocker / "m.txt"))
    assert_one_line_error(code, err, "file")
    (tmp_path / "dir.txt").mkdir()
    code, _, err = run(capsys, "map", "generate", "--size", "4", "--out", str(tmp_path / "dir.txt"))
    assert_one_line_error(code, err, "dir.txt")


def test_generate_unknown_suffix(tmp_path: Path, capsys: CapSys) -> None:
    code, _, err = run(capsys, "map", "generate", "--out", str(tmp_path / "m.csv"))
    assert_one_line_error(code, err, "unknown map format")
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------------------------------
# map show
# ---------------------------------------------------------------------------------------------
def test_map_show_prints_render_and_summary(tmp_path: Path, capsys: CapSys) -> None:
    path = tmp_path / "small.txt"
    path.write_text("S.#\n...\n#.G\n")
    code, out, err = run(capsys, "map", "show", str(path))
    assert code == 0 and err == ""
    assert out == (f"S.#\n...\n#.G\n{path}: 3 x 3, density 0.222, start (0, 0), destination (2, 2), shortest path 4\n")


def test_map_show_png(tmp_path: Path, capsys: CapSys) -> None:
    path = tmp_path / "m.json"
    assert run(capsys, "map", "generate", "--size", "8", "--out", str(path))[0] == 0
    png = tmp_path / "pics" / "m.png"
    code, out, _ = run(capsys, "map", "show", str(path), "--png", str(png))
    assert code == 0
    assert out.splitlines()[-1] == f"wrote {png}"
    assert png.read_bytes().startswith(PNG_MAGIC)


def test_map_show_unwritable_png(tmp_path: Path, capsys: CapSys) -> None:
    path = tmp_path / "m.txt"
    path.write_text("S.\n.G\n")
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = run(capsys, "map", "show", str(path), "--png", str(blocker / "m.png"))
    assert_one_line_error(code, err, "file")


# ---------------------------------------------------------------------------------------------
# Parser conventions
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["map"],
        ["nosuchcommand"],
        ["map", "generate"],  # --out is required
        ["map", "generate", "--size", "ten", "--out", "x.txt"],
        ["map", "generate", "--start", "1", "--out", "x.txt"],
        ["map", "generate", "--connectivity", "6", "--out", "x.txt"],
        ["map", "check"],
    ],
)
def test_usage_errors_exit_2(capsys: CapSys, argv: list[str]) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith("gradband: error: "), err
    assert err.rstrip().endswith("--help)") and "Traceback" not in err


def test_help_and_version_exit_0(capsys: CapSys) -> None:
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "map" in out and "demo" in out
    code, out, _ = run(capsys, "--version")
    assert code == 0 and out.startswith("gradband ")


def _parsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_every_option_has_its_own_help() -> None:
    helps: list[str] = []
    for parser in _parsers(build_parser()):
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._VersionAction, argparse._SubParsersAction)):
                continue
            assert action.help, f"{parser.prog} {action.dest} has no help"
            if action.help != argparse.SUPPRESS:  # a hidden alias (--no-progress) shows no help
                helps.append(action.help)
    assert len(helps) == len(set(helps)), "copy-pasted help text"
    assert len(helps) >= 10


def test_command_groups_are_pluggable() -> None:
    def _add_extra(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
        extra = subparsers.add_parser("extra", help="test-only command")
        extra.set_defaults(func=lambda args: 7)

    cli.COMMAND_GROUPS.append(_add_extra)
    try:
        assert main(["extra"]) == 7
    finally:
        cli.COMMAND_GROUPS.remove(_add_extra)


def test_json_round_trip_keeps_name(tmp_path: Path, capsys: CapSys) -> None:
    out = tmp_path / "named.json"
    assert run(capsys, "map", "generate", "--size", "6", "--seed", "2", "--out", str(out))[0] == 0
    doc = json.loads(out.read_text())
    assert doc["format"] == "gradband-map" and doc["width"] == 6
