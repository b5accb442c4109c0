"""The command line's one error path (gradband.cli.main): a failure caused by the input or the
environment is one line ``gradband: error: <file>: <problem>`` and exit status 2; a bug prints
its traceback and ends with ``gradband: internal error: ...``, exit status 1. Output directories
are checked before any work starts.

Faults that are hard to make for real (a full disk, a locked database, exhausted memory) are
simulated by making the command's first step raise what the fault raises; a read-only database
and a read-only output directory are made for real (as root, where file modes do not stop a
write, with ``chattr +i``).
"""

from __future__ import annotations

import errno
import os
import shutil
import sqlite3
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

import gradband
from cli_helpers import CapSys, assert_one_line_error, run
from gradband._version import __version__
from gradband.cli import map as map_cli
from gradband.cli.main import error_message, main
from gradband.errors import MapError

TESTS = Path(__file__).resolve().parent
SRC = Path(gradband.__file__).resolve().parents[1]


def _raiser(exc: BaseException) -> Callable[..., object]:
    def boom(*args: object, **kwargs: object) -> object:
        raise exc

    return boom


#: exception raised by the command -> the fragment its one error line holds.
INPUT_FAULTS: dict[str, tuple[BaseException, str]] = {
    "gradband error": (MapError("m.txt: line 2: bad row"), "gradband: error: m.txt: line 2: bad row"),
    "disk full": (
        OSError(errno.ENOSPC, "No space left on device", "/out/x.txt"),
        "gradband: error: /out/x.txt: No space left on device",
    ),
    "database locked": (
        sqlite3.OperationalError("database is locked"),
        "gradband: error: database: database is locked",
    ),
    "not a database": (
        sqlite3.DatabaseError("file is not a database"),
        "gradband: error: database: file is not a database",
    ),
    "not utf-8": (
        UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"),
        "gradband: error: input is not valid utf-8 text (invalid start byte at byte 0)",
    ),
    "out of memory": (MemoryError(), "gradband: error: out of memory"),
    "too deep": (RecursionError("maximum recursion depth exceeded"), "gradband: error: input nested too deeply"),
}


@pytest.mark.parametrize("case", sorted(INPUT_FAULTS))
def test_input_and_environment_faults_are_one_line(
    case: str, tmp_path: Path, capsys: CapSys, monkeypatch: pytest.MonkeyPatch
) -> None:
    exc, line = INPUT_FAULTS[case]
    monkeypatch.setattr(map_cli, "load_map", _raiser(exc))
    code, out, err = run(capsys, "map", "check", tmp_path / "m.txt")
    assert_one_line_error(code, err)
    assert err.strip() == line
    assert out == ""


@pytest.mark.parametrize(
    "exc",
    [KeyError("oops"), TypeError("bad operand"), sqlite3.ProgrammingError("closed database"), AssertionError()],
    ids=["KeyError", "TypeError", "sqlite ProgrammingError", "AssertionError"],
)
def test_a_bug_prints_its_traceback_and_says_so(
    exc: BaseException, tmp_path: Path, capsys: CapSys, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(map_cli, "load_map", _raiser(exc))
    code, out, err = run(capsys, "map", "check", tmp_path / "m.txt")
    assert code == 1
    assert err.startswith("Traceback (most recent call last):")
    assert type(exc).__name__ in err
    assert err.strip().splitlines()[-1] == f"gradband: internal error: please report this (gradband {__version__})"
    assert "gradband: error:" not in err


def test_error_message_mapping() -> None:
    assert error_message(ValueError("x")) is None  # a bug, not input
    assert error_message(sqlite3.IntegrityError("UNIQUE constraint failed")) is None
    assert error_message(OSError("no errno")) == "no errno"
    assert error_message(FileNotFoundError(errno.ENOENT, "No such file or directory", "f")) == (
        "f: No such file or directory"
    )


def test_interrupt_exits_130(tmp_path: Path, capsys: CapSys, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(map_cli, "load_map", _raiser(KeyboardInterrupt()))
    code, _, err = run(capsys, "map", "check", tmp_path / "m.txt")
    assert code == 130 and err.strip() == "gradband: interrupted"


# ---------------------------------------------------------------------------------------------
# Real faults: read-only files and directories
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def make_read_only() -> Iterator[Callable[[Path], None]]:
    """``make_read_only(path)``: ``path`` can no longer be written or changed (undone at teardown).

    Not root: file modes. Root (file modes do not stop it): ``chattr +i``, else the test is
    skipped."""
    done: list[Path] = []

    def make(path: Path) -> None:
        if os.geteuid() != 0:
            path.chmod(0o555 if path.is_dir() else 0o444)
        else:
            chattr = shutil.which("chattr")
            if chattr is None:
                pytest.skip("running as root, where file modes do not stop writes, and chattr is not installed")
            rc = subprocess.run([chattr, "+i", str(path)], capture_output=True, text=True, check=False)
            if rc.returncode != 0:
                pytest.skip(f"running as root and chattr +i failed on this file system: {rc.stderr.strip()}")
            probe = path / ".probe" if path.is_dir() else path
            try:
                with open(probe, "a", encoding="utf-8"):
                    pass
            except OSError:
                pass
            else:
                pytest.skip("chattr +i did not stop a write on this file system")
        done.append(path)

    yield make
    for path in done:
        if os.geteuid() == 0:
            subprocess.run(["chattr", "-i", str(path)], check=False)
        else:
            path.chmod(0o755 if path.is_dir() else 0o644)


JOB = ["--job-fn", "fake_jobs:fake_job", "--quiet", "--workers", "1"]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished one-job sweep with the fake job function (copy it before changing it)."""
    run_dir = tmp_path_factory.mktemp("sweep") / "run"
    argv = ["sweep", "--demo", "--sizes", "4", "--maps-per-size", "1", "--presets", "blind", "--out", str(run_dir)]
    with pytest.MonkeyPatch.context() as mp:
        mp.syspath_prepend(str(TESTS))  # the spawned workers inherit sys.path
        assert main([*argv, *JOB]) == 0
    return run_dir


def _copy(run_dir: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run_dir, tmp_path / "run"))


def test_resume_on_a_read_only_database(
    tmp_path: Path, capsys: CapSys, make_read_only: Callable[[Path], None], finished_run: Path
) -> None:
    run_dir = _copy(finished_run, tmp_path)
    db = run_dir / "results.sqlite"
    make_read_only(db)
    code, _, err = run(capsys, "sweep", "--out", run_dir, "--resume", *JOB)
    assert_one_line_error(code, err, f"{db}: ", "readonly database")


def test_a_damaged_database_names_its_file(tmp_path: Path, capsys: CapSys, finished_run: Path) -> None:
    run_dir = _copy(finished_run, tmp_path)
    db = run_dir / "results.sqlite"
    for name in ("results.sqlite-wal", "results.sqlite-shm"):
        (run_dir / name).unlink(missing_ok=True)
    db.write_bytes(b"this is not an SQLite database, only its name is" * 100)
    code, _, err = run(capsys, "export", run_dir)
    assert_one_line_error(code, err, f"{db}: not an SQLite database")
    code, _, err = run(capsys, "sweep", "--out", run_dir, "--resume", *JOB)
    assert_one_line_error(code, err, f"{db}: not an SQLite database")


SMALL_MAP = "S...\n.#..\n..#.\n...G\n"


def test_train_checks_out_before_training(
    tmp_path: Path, capsys: CapSys, monkeypatch: pytest.MonkeyPatch, make_read_only: Callable[[Path], None]
) -> None:
    """An --out that cannot be created or written stops ``train`` before the trainer is built."""
    import gradband.agents.a2c as a2c

    monkeypatch.setattr(a2c, "BatchedTrainer", _raiser(AssertionError("training started")))
    (tmp_path / "m.txt").write_text(SMALL_MAP)
    (tmp_path / "file").write_text("x")
    train = ("train", "--map", tmp_path / "m.txt", "--quiet", "--out")
    code, out, err = run(capsys, *train, tmp_path / "file" / "agent")
    assert_one_line_error(
        code, err, f"{tmp_path / 'file' / 'agent'}: cannot create the output directory (Not a directory)"
    )
    assert out == ""

    locked = tmp_path / "locked"
    locked.mkdir()
    make_read_only(locked)
    code, out, err = run(capsys, *train, locked)
    assert_one_line_error(code, err, f"{locked}: cannot write in this directory")
    code, out, err = run(capsys, *train, locked / "agent")
    assert_one_line_error(code, err, f"{locked / 'agent'}: cannot create the output directory")
    # the checkpoint is staged beside --out: a writable --out in a read-only directory is refused
    parent = tmp_path / "parent"
    (parent / "agent").mkdir(parents=True)
    make_read_only(parent)
    code, out, err = run(capsys, *train, parent / "agent")
    assert_one_line_error(code, err, f"{parent}: cannot write in this directory")


def test_map_check_imports_neither_torch_nor_matplotlib(tmp_path: Path) -> None:
    """Building the whole parser (every option made from a settings field) and checking a map stay light."""
    (tmp_path / "m.txt").write_text(SMALL_MAP)
    script = f"""
import sys
from gradband.cli.main import main
assert main(["map", "check", {str(tmp_path / "m.txt")!r}]) == 0
assert main(["--help"]) == 0
print("torch" in sys.modules, "matplotlib" in sys.modules, "scipy" in sys.modules, file=sys.stderr)
"""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False, env=env
    )
    assert done.returncode == 0, done.stderr
    assert done.stderr.strip().splitlines()[-1] == "False False False"
