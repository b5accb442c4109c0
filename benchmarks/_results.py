"""Raw outputs of the benchmark scripts (run as ``python benchmarks/<script>.py``, which puts
this folder on ``sys.path``).

A script that keeps its raw output writes it to ``benchmarks/results/<date>-<commit>-<name>.txt``
(or a path of its own), opening with a header that records what made it::

    # date: 2026-12-16
    # revision: 6cec286 (git describe --always --dirty)
    # machine: Intel Xeon ..., 2 cores, Linux-...; python 3.11.7, torch 2.13.0, numpy 2.4.6
    # command: python benchmarks/bench_train.py well-trained --density 0.1

``<commit>`` is the same ``git describe --always --dirty`` (``-dirty``: the working tree had
uncommitted changes). Everything the script prints after the header goes to the file as well.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.metadata
import os
import platform
import subprocess
import sys
from pathlib import Path
from types import TracebackType
from typing import TextIO

BENCHMARKS = Path(__file__).resolve().parent
RESULTS_DIR = BENCHMARKS / "results"
_DEFAULT = "\0default"  # --out without a path


def revision() -> str:
    """``git describe --always --dirty`` of the checkout holding these scripts, or ``unknown``."""
    try:
        done = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=BENCHMARKS,
            capture_output=True,
            text=True,
            check=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return done.stdout.strip() or "unknown"


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux), else what :mod:`platform` knows."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def _version(distribution: str) -> str:
    """An installed distribution's version, without importing it (``not installed`` if absent)."""
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def machine() -> dict[str, object]:
    """The machine and software a benchmark runs on."""
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "torch": _version("torch"),
        "numpy": _version("numpy"),
    }


def header(argv: list[str] | None = None, date: str | None = None, rev: str | None = None) -> list[str]:
    """The header lines (each starting with ``#``) of a raw output made by the command ``argv``
    (default: this process's) on ``date`` (default: today) at revision ``rev`` (default: this
    checkout's)."""
    m = machine()
    command = " ".join([Path(sys.executable).name, *(sys.argv if argv is None else argv)])
    return [
        f"# date: {date or datetime.date.today().isoformat()}",
        f"# revision: {rev or revision()} (git describe --always --dirty)",
        f"# machine: {m['cpu']}, {m['cores']} cores, {m['platform']}; "
        f"python {m['python']}, torch {m['torch']}, numpy {m['numpy']}",
        f"# command: {command}",
    ]


def default_path(name: str, date: str | None = None, rev: str | None = None) -> Path:
    """``benchmarks/results/<date>-<commit>-<name>.txt`` for today and this checkout's revision
    (or the ``date`` and ``rev`` given)."""
    if not name or "/" in name or os.sep in name:
        raise ValueError(f"a result name is one plain file-name part, got {name!r}")
    return RESULTS_DIR / f"{date or datetime.date.today().isoformat()}-{rev or revision()}-{name}.txt"


def add_out_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """Add ``--out [PATH]`` to ``parser``: without it the output is only printed; ``--out``
    alone writes it to the default path as well; ``--out PATH`` to PATH."""
    parser.add_argument(
        "--out",
        nargs="?",
        const=_DEFAULT,
        default=None,
        metavar="PATH",
        help=f"also write the output, after a header (date, revision, machine, command), to PATH; "
        f"--out alone: benchmarks/results/<date>-<commit>-{what}.txt",
    )


def out_path(out: str | None, name: str) -> Path | None:
    """The file an ``--out`` value (see :func:`add_out_argument`) asks for; None for none."""
    if out is None:
        return None
    return default_path(name) if out == _DEFAULT else Path(out)


class Output:
    """What a benchmark prints: the header first, then each line, echoed to a results file when
    one is given. Use as a context manager (the file is closed at the end)."""

    def __init__(self, path: Path | None, argv: list[str] | None = None) -> None:
        self.path = path
        self._fh: TextIO | None = None
        self._argv = argv

    def __enter__(self) -> Output:
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            try:
                self._fh = open(self.path, "x", encoding="utf-8")  # never overwrite a kept result
            except FileExistsError:
                raise SystemExit(f"{self.path} exists: move it away or pass --out PATH") from None
        for line in header(self._argv):
            self.print(line)
        return self

    def print(self, text: str = "") -> None:
        """Print ``text`` (flushed) and append it to the results file, if any."""
        print(text, flush=True)
        if self._fh is not None:
            self._fh.write(text + "\n")
            self._fh.flush()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
            print(f"wrote {self.path}", file=sys.stderr)
