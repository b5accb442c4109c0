"""The second hostile corpus (issue 29): cases no other test holds, each a command line of
``gradband`` and the files it reads, built in an empty directory. Every case is *refused*: exit
status 2, ONE ``gradband: error:`` line on stderr (holding the case's fragment), no traceback,
nothing written beside the inputs, within :data:`SECONDS`. Run by ``tests/test_hostile_corpus.py``;
``python tests/hostile_corpus.py`` prints each case's outcome (the probe that found the bugs)."""

from __future__ import annotations

import json
import os
import struct
import subprocess
import sys
import time
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

SECONDS = 60.0
MAP = "S...\n.#..\n..#.\n...G\n"
MAP_HEADER = "type octile\nheight 4\nwidth 4\nmap\n"


def _write(name: str, data: str | bytes) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, bytes):
            path.write_bytes(data)
        else:
            path.write_text(data, encoding="utf-8")

    return setup


def _both(*setups: Callable[[Path], None]) -> Callable[[Path], None]:
    def setup(root: Path) -> None:
        for s in setups:
            s(root)

    return setup


def _npz(obstacles: bytes, dtype: str = "|b1", shape: tuple[int, int] = (2, 2)) -> bytes:
    """An .npz map archive whose 'obstacles' member has the given raw header fields."""
    import io

    def npy(descr: str, shp: tuple[int, ...], payload: bytes) -> bytes:
        header = repr({"descr": descr, "fortran_order": False, "shape": shp}).encode()
        header += b" " * (-(10 + len(header) + 1) % 64) + b"\n"
        return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + payload

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("obstacles.npy", npy(dtype, shape, obstacles))
        zf.writestr("start.npy", npy("<i8", (2,), struct.pack("<qq", 0, 0)))
        zf.writestr("goal.npy", npy("<i8", (2,), struct.pack("<qq", 1, 1)))
    return buf.getvalue()


def _sweep(text: str) -> Callable[[Path], None]:
    return _write("s.toml", text)


def _symlink_loop(root: Path) -> None:
    os.symlink("loop-b", root / "loop-a")
    os.symlink("loop-a", root / "loop-b")


@dataclass(frozen=True)
class Case:
    """One hostile case: ``argv`` (after ``gradband``) run in a directory prepared by ``setup``;
    refused with one line containing ``fragment``."""

    argv: tuple[str, ...]
    fragment: str
    setup: Callable[[Path], None] = field(default=lambda root: None)
    env: tuple[tuple[str, str], ...] = ()
    succeeds: bool = False
    """The case is legitimate and must succeed (exit 0, no traceback) instead; ``fragment`` is
    then a fragment of its stdout."""


def _map(*argv: str, fragment: str, data: str | bytes, name: str = "m.txt") -> Case:
    return Case(("map", "check", name, *argv), fragment, _write(name, data))


CASES: dict[str, Case] = {
    # --- map files -------------------------------------------------------------------------
    "map: UTF-16 text": _map(fragment="m.txt", data=MAP.encode("utf-16")),
    "map: NUL bytes": _map(fragment="m.txt", data=b"S.\x00.\n..G.\n"),
    "map: two starts": _map(fragment="m.txt", data="S.S.\n....\n...G\n"),
    "map: no destination": _map(fragment="m.txt", data="S...\n....\n"),
    "map: ragged rows": _map(fragment="m.txt", data="S...\n..\n...G\n"),
    "map: one cell": _map(fragment="m.txt", data="S\n"),
    "map: destination walled in": _map(fragment="m.txt", data="S.#.\n..#G\n..##\n"),
    "map: 1025 columns": _map(fragment="m.txt", data="S" + "." * 1023 + "G\n"),
    "map: a directory": Case(("map", "check", "d.txt"), "d.txt", lambda root: (root / "d.txt").mkdir()),
    "map: a symlink loop": Case(("map", "check", "loop-a"), "loop-a", _symlink_loop),
    "map: unknown suffix": _map(fragment="m.png", data=MAP, name="m.png"),
    "json map: rows not strings": _map(fragment="m.json", data='{"rows": [1, 2]}', name="m.json"),
    "json map: a list": _map(fragment="m.json", data="[]", name="m.json"),
    "json map: huge integer": _map(
        fragment="m.json", data='{"rows": ["S.", ".G"], "width": 1' + "0" * 5000 + "}", name="m.json"
    ),
    "json map: name not text": _map(fragment="m.json", data='{"rows": ["S.", ".G"], "name": {}}', name="m.json"),
    "json map: start outside": _map(fragment="m.json", data='{"rows": ["S.", ".G"], "start": [5, 5]}', name="m.json"),
    "json map: bad UTF-8": _map(fragment="m.json", data=b'{"rows": ["S\xff", ".G"]}', name="m.json"),
    "npz map: float obstacles": _map(fragment="m.npz", data=_npz(b"\0" * 32, "<f8"), name="m.npz"),
    "npz map: shape mismatch": _map(fragment="m.npz", data=_npz(b"\0\0\0", "|b1", (2, 2)), name="m.npz"),
    "npz map: not a zip": _map(fragment="m.npz", data=b"PK\x03\x04garbage", name="m.npz"),
    "movingai: height 0": _map(fragment="m.map", data="type octile\nheight 0\nwidth 4\nmap\n", name="m.map"),
    "movingai: rows short": _map(fragment="m.map", data=MAP_HEADER + "....\n....\n", name="m.map"),
    "movingai: unknown cell": _map(fragment="m.map", data=MAP_HEADER + "....\n.?..\n....\n....\n", name="m.map"),
    "movingai: all blocked": _map(fragment="m.map", data=MAP_HEADER + "@@@@\n" * 4, name="m.map"),
    "movingai: scen row past the end": Case(
        ("map", "check", "m.map", "--scen", "m.scen", "--scen-row", "5"),
        "m.scen",
        _both(
            _write("m.map", MAP_HEADER + "....\n" * 4), _write("m.scen", "version 1\n0\tm.map\t4\t4\t0\t0\t3\t3\t6\n")
        ),
    ),
    "movingai: scen of another size": Case(
        ("map", "check", "m.map", "--scen", "m.scen"),
        "m.scen",
        _both(
            _write("m.map", MAP_HEADER + "....\n" * 4), _write("m.scen", "version 1\n0\tm.map\t8\t8\t0\t0\t3\t3\t6\n")
        ),
    ),
    "movingai: scen start blocked": Case(
        ("map", "check", "m.map", "--scen", "m.scen"),
        "m.scen",
        _both(
            _write("m.map", MAP_HEADER + "@...\n" + "....\n" * 3),
            _write("m.scen", "version 1\n0\tm.map\t4\t4\t0\t0\t3\t3\t6\n"),
        ),
    ),
    # --- names and the terminal --------------------------------------------------------------
    "name: newline in a missing file's name": Case(("map", "check", "a\nb.txt"), "b.txt"),
    "name: escape sequence in a bad file's name": _map(fragment="\\x1b[31m", data="S?\n", name="\x1b[31mred.txt"),
    "name: non-ASCII name, ASCII terminal": Case(
        ("map", "check", "k\u00e4se.txt"), "k", _write("k\u00e4se.txt", "S?G\n"), env=(("PYTHONIOENCODING", "ascii"),)
    ),
    # (found: a name the terminal cannot encode raised UnicodeEncodeError after the work was done)
    "name: non-ASCII map printed to an ASCII stdout": Case(
        ("map", "check", "k\u00e4se.txt"),
        "OK k\\xe4se.txt",
        _write("k\u00e4se.txt", MAP),
        (("PYTHONIOENCODING", "ascii"),),
        True,
    ),
    "name: non-ASCII map written, ASCII stdout": Case(
        ("map", "generate", "--size", "4", "--out", "k\u00e4se.txt"),
        "wrote k\\xe4se.txt",
        env=(("PYTHONIOENCODING", "ascii"),),
        succeeds=True,
    ),
    # --- map generate ------------------------------------------------------------------------
    "generate: size 0": Case(("map", "generate", "--size", "0", "--out", "g.txt"), "size"),
    "generate: size 5000": Case(("map", "generate", "--size", "5000", "--out", "g.txt"), "1024"),
    "generate: density 1": Case(("map", "generate", "--density", "1", "--out", "g.txt"), "density"),
    "generate: density nan": Case(("map", "generate", "--density", "nan", "--out", "g.txt"), "density"),
    "generate: start outside": Case(("map", "generate", "--size", "5", "--start", "9", "9", "--out", "g.txt"), "start"),
    "generate: start on goal": Case(
        ("map", "generate", "--size", "5", "--start", "4", "4", "--out", "g.txt"), "same cell"
    ),
    "generate: out is a directory": Case(("map", "generate", "--out", "d"), "d", lambda root: (root / "d").mkdir()),
    "generate: out name too long": Case(("map", "generate", "--out", "x" * 300 + ".txt"), "x" * 40),
    # (found: an atomic write renamed its file onto a device or a pipe: as root, /dev/full)
    "generate: out is a named pipe": Case(
        ("map", "generate", "--out", "p.txt"), "p.txt", lambda root: os.mkfifo(root / "p.txt")
    ),
    "map show: png is a named pipe": Case(
        ("map", "show", "m.txt", "--png", "p.png"),
        "p.png",
        _both(_write("m.txt", MAP), lambda root: os.mkfifo(root / "p.png")),
    ),
    # --- train / eval -------------------------------------------------------------------------
    "train: hidden 0": Case(("train", "--size", "6", "--hidden", "0", "--out", "o"), "--hidden"),
    "train: hidden 10^6": Case(("train", "--size", "6", "--hidden", "1000000", "--out", "o"), "hidden"),
    "train: max-seconds nan": Case(("train", "--size", "6", "--max-seconds", "nan", "--out", "o"), "--max-seconds"),
    "train: max-updates 0": Case(("train", "--size", "6", "--max-updates", "0", "--out", "o"), "--max-updates"),
    "train: max-updates 10^12": Case(
        ("train", "--size", "6", "--max-updates", "1000000000000", "--out", "o"), "max_updates"
    ),
    "train: density -0.1": Case(("train", "--size", "6", "--density", "-0.1", "--out", "o"), "density"),
    "train: log-every 0": Case(("train", "--size", "6", "--log-every", "0", "--out", "o"), "--log-every"),
    "train: out is a file": Case(("train", "--size", "6", "--out", "f"), "f", _write("f", "x")),
    "train: generalist size 0": Case(("train", "--generalist", "--size", "0", "--out", "o"), "size"),
    "train: generalist view radius 99": Case(
        ("train", "--generalist", "--size", "8", "--view-radius", "99", "--out", "o"), "radius"
    ),
    "eval: agent missing": Case(("eval", "--agent", "nope"), "nope"),
    "eval: agent is a map": Case(("eval", "--agent", "m.txt"), "m.txt", _write("m.txt", MAP)),
    "eval: max-steps 0": Case(("eval", "--agent", "nope", "--max-steps", "0"), "--max-steps"),
    "eval: held-out density 1": Case(("eval", "--agent", "nope", "--size", "8", "--density", "1"), "density"),
    # --- attack / certify / defend -------------------------------------------------------------
    "attack: checkpoint missing": Case(
        ("attack", "--agent", "nope", "--map", "m.txt", "--out", "o"), "nope", _write("m.txt", MAP)
    ),
    "certify: max-length 0": Case(
        ("certify", "--agent", "nope", "--map", "m.txt", "--max-length", "0", "--out", "o"), "max", _write("m.txt", MAP)
    ),
    "defend: method unknown": Case(("defend", "--agent", "nope", "--method", "magic", "--out", "o"), "--method"),
    "defend: examples missing": Case(
        ("defend", "--agent", "nope", "--method", "gb", "--examples", "e", "--out", "o"), "nope"
    ),
    # --- sweep configurations ------------------------------------------------------------------
    "sweep: sizes empty": Case(("sweep", "--config", "s.toml", "--out", "r"), "sizes", _sweep("sizes = []\n")),
    "sweep: size 3": Case(("sweep", "--config", "s.toml", "--out", "r"), "sizes", _sweep("sizes = [3]\n")),
    "sweep: density nan": Case(
        ("sweep", "--config", "s.toml", "--out", "r"), "densities", _sweep("densities = [nan]\n")
    ),
    "sweep: seed -1": Case(("sweep", "--config", "s.toml", "--out", "r"), "seeds", _sweep("seeds = [-1]\n")),
    "sweep: seed 2^63": Case(("sweep", "--config", "s.toml", "--out", "r"), "seeds", _sweep(f"seeds = [{2**63}]\n")),
    "sweep: maps 0": Case(
        ("sweep", "--config", "s.toml", "--out", "r"), "maps_per_size", _sweep("maps_per_size = 0\n")
    ),
    "sweep: typo key": Case(
        ("sweep", "--config", "s.toml", "--out", "r"), "mapz_per_size", _sweep("mapz_per_size = 4\n")
    ),
    "sweep: float updates": Case(
        ("sweep", "--config", "s.toml", "--out", "r"), "max_updates", _sweep("[train]\nmax_updates = 1e30\n")
    ),
    "sweep: workers 0": Case(
        ("sweep", "--config", "s.toml", "--out", "r"), "workers", _sweep("[execution]\nworkers = 0\n")
    ),
    "sweep: not UTF-8": Case(
        ("sweep", "--config", "s.toml", "--out", "r"), "s.toml", _write("s.toml", b"sizes = [\xff]\n")
    ),
    "sweep: not TOML": Case(("sweep", "--config", "s.toml", "--out", "r"), "s.toml", _sweep("sizes = [10\n")),
    "sweep: config is /dev/zero": Case(("sweep", "--config", "/dev/zero", "--out", "r"), "/dev/zero"),
    "sweep: maps folder of no maps": Case(
        ("sweep", "--out", "r", "--maps", "empty"), "empty", lambda root: (root / "empty").mkdir()
    ),
    "sweep: --sizes text": Case(("sweep", "--out", "r", "--sizes", "ten"), "--sizes"),
    "sweep: out is a file": Case(("sweep", "--quick", "--out", "f"), "f", _write("f", "x")),
    # --- report / export / merge ---------------------------------------------------------------
    "report: no run": Case(("report", "nope"), "nope"),
    "report: empty directory": Case(("report", "d"), "d", lambda root: (root / "d").mkdir()),
    "report: a file": Case(("report", "f"), "f", _write("f", "x")),
    "report: store not a database": Case(("report", "r"), "results.sqlite", _write("r/results.sqlite", "not sqlite")),
    "export: no run": Case(("export", "nope", "--out", "x"), "nope"),
    "report: merge with a missing source": Case(
        ("report", "d", "nope", "--out", "x"), "d:", lambda root: (root / "d").mkdir()
    ),
    "export: unknown format": Case(("export", "nope", "--format", "xml"), "--format"),
}


def run_case(name: str, case: Case, root: Path, python: str = sys.executable) -> dict[str, object]:
    """Run one case in the empty directory ``root``; its outcome: exit status, stderr lines,
    seconds, and what it left beside its inputs."""
    case.setup(root)
    before = {p.relative_to(root) for p in root.rglob("*")} if os.access(root, os.R_OK) else set()
    env = dict(os.environ, **dict(case.env))
    start = time.perf_counter()
    try:
        proc = subprocess.run(
            [python, "-m", "gradband", *case.argv],
            cwd=root,
            env=env,
            capture_output=True,
            text=True,
            timeout=SECONDS,
            check=False,
        )
        code, out, err = proc.returncode, proc.stdout, proc.stderr
    except subprocess.TimeoutExpired:
        code, out, err = "timeout", "", ""
    seconds = time.perf_counter() - start
    after = {p.relative_to(root) for p in root.rglob("*")}
    written = sorted(str(p) for p in after - before)
    return {"code": code, "out": out, "err": err.splitlines(), "seconds": seconds, "written": written}


def problems(case: Case, outcome: dict[str, object]) -> list[str]:
    """What is wrong with an outcome (empty: refused as promised)."""
    found = []
    err = outcome["err"]
    assert isinstance(err, list)
    if case.succeeds:
        if outcome["code"] != 0 or any("Traceback" in line for line in err):
            found.append(f"exit status {outcome['code']}: {err[-1:]}")
        if case.fragment not in str(outcome["out"]):
            found.append(f"stdout {str(outcome['out'])[:200]!r} lacks {case.fragment!r}")
        return found
    if outcome["code"] != 2:
        found.append(f"exit status {outcome['code']}")
    if any("Traceback" in line for line in err):
        found.append("traceback")
    if len(err) != 1:
        found.append(f"{len(err)} stderr lines")
    elif not err[0].startswith("gradband: error: ") or case.fragment not in err[0]:
        found.append(f"message {err[0][:200]!r} lacks {case.fragment!r}")
    if outcome["written"]:
        found.append(f"wrote {outcome['written']}")
    return found


if __name__ == "__main__":  # the probe: every case's outcome
    import tempfile

    bad = 0
    for name, case in CASES.items():
        with tempfile.TemporaryDirectory() as tmp:
            outcome = run_case(name, case, Path(tmp))
            os.chmod(tmp, 0o755)
            for p in Path(tmp).rglob("*"):
                if p.is_dir() and not p.is_symlink():
                    os.chmod(p, 0o755)
        wrong = problems(case, outcome)
        bad += bool(wrong)
        last = outcome["err"][-1] if outcome["err"] else ""  # type: ignore[index]
        print(
            json.dumps(
                {
                    "case": name,
                    "ok": not wrong,
                    "problems": wrong,
                    "seconds": round(outcome["seconds"], 2),
                    "last": last[:160],
                }
            )
        )  # type: ignore[arg-type]
    print(f"{len(CASES)} cases, {bad} not refused as promised", file=sys.stderr)
