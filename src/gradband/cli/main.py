"""The ``gradband`` command line (also ``python -m gradband``): the parser and the error path.

Layout, for whoever adds commands:

- each *command group* is one module of :mod:`gradband.cli` (``map``, ``train``, ``attack``,
  ``sweep``, ``defend``, ``report``) with ONE registration function ``register(subparsers)``
  that adds its subparser(s) and sets ``func=cmd_xxx`` on each leaf parser with ``set_defaults``;
- each command is a function ``cmd_xxx(args: argparse.Namespace) -> int`` (the exit status);
- :data:`COMMAND_GROUPS` lists the registration functions; append yours there;
- what command modules share lives in :mod:`gradband.cli.options`, below this module (the
  ``Subparsers`` type, options made from settings fields with :func:`~gradband.cli.options.add_field_option`,
  :func:`~gradband.cli.options.with_default` for the ``(default: X)`` of a help text, the
  output-directory check :func:`~gradband.cli.options.ensure_writable_dir`); a command module
  never imports this one;
- :func:`main` parses, dispatches and turns every failure caused by the input or the
  environment into ONE line ``gradband: error: <file>: <problem>`` on stderr and exit status 2
  (:func:`error_message` says which failures and how they read); usage errors exit with 2 as
  well (argparse's convention). Anything else is a bug: its traceback, then the line
  ``gradband: internal error: please report this (gradband <version>)``, exit status 1.

Heavy imports (matplotlib, torch) belong inside the command functions, so that ``gradband map
check`` stays fast; the settings classes the options are made from import neither.
"""

from __future__ import annotations

import argparse
import io
import os
import sqlite3
import sys
import traceback
from collections.abc import Callable
from typing import TYPE_CHECKING

from gradband._version import __version__
from gradband.cli import attack as _attack_cli
from gradband.cli import certify as _certify_cli
from gradband.cli import defend as _defend_cli
from gradband.cli import map as _map_cli
from gradband.cli import report as _report_cli
from gradband.cli import sensitivity as _sensitivity_cli
from gradband.cli import sweep as _sweep_cli
from gradband.cli import train as _train_cli
from gradband.cli import view as _view_cli
from gradband.errors import GradbandError
from gradband.escape import terminal

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers

PROG = "gradband"

#: Exit status of a command that failed because of its input or environment (also argparse's
#: usage errors).
EXIT_ERROR = 2
#: Exit status of a bug (an unexpected exception; its traceback is printed).
EXIT_BUG = 1
#: Exit status after Ctrl-C.
EXIT_INTERRUPTED = 130

#: Registration functions, one per command group, called in order by :func:`build_parser`.
COMMAND_GROUPS: list[Callable[[Subparsers], None]] = [
    _map_cli.register,
    _train_cli.register,
    _attack_cli.register,
    _certify_cli.register,
    _sweep_cli.register,
    _defend_cli.register,
    _report_cli.register,
    _sensitivity_cli.register,
    _view_cli.register,
]

#: sqlite3 errors that are the database file's or the machine's doing (locked, read-only, disk
#: full, not a database, corrupted): the other subclasses of ``sqlite3.DatabaseError``
#: (programming, integrity, internal, not supported) are bugs.
_DATABASE_BUGS = (sqlite3.ProgrammingError, sqlite3.IntegrityError, sqlite3.InternalError, sqlite3.NotSupportedError)


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every group of :data:`COMMAND_GROUPS` registered."""
    from gradband.cli.options import Parser

    parser = Parser(
        prog=PROG,
        description="Dominant adversarial attacks on A3C path finding and gradient-band "
        "adversarial training (Chen et al.).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for register in COMMAND_GROUPS:
        register(subparsers)
    return parser


#: What PyTorch's CPU allocator says when the machine has no memory left for a tensor.
_TORCH_OUT_OF_MEMORY = "DefaultCPUAllocator: can't allocate memory"


def _one_line(message: str) -> str:
    """Collapse a message to a single line (an error must fit one stderr line)."""
    return " ".join(message.split()) or "unknown error"


def _os_error_message(exc: OSError) -> str:
    """``<path>: <reason>`` for an OSError, without the ``[Errno n]`` noise."""
    reason = exc.strerror or str(exc)
    if exc.filename is not None:
        return f"{exc.filename}: {reason}"
    return reason


def error_message(exc: BaseException) -> str | None:
    """The one-line message for a failure caused by the input or the environment, or None for
    a bug. The mappings:

    - :class:`~gradband.errors.GradbandError`: its message (``<file>: <problem>``; a database
      failure of the result store is a :class:`~gradband.experiments.store.StoreError` naming
      the database file);
    - ``OSError``: ``<path>: <reason>``;
    - ``sqlite3.OperationalError`` / ``DatabaseError`` raised outside the store (no file known):
      ``database: <problem>``;
    - ``UnicodeDecodeError``: ``input is not valid <encoding> text (<reason> at byte <n>)``;
    - ``MemoryError``, and PyTorch's CPU allocator failing: ``out of memory``;
    - ``RecursionError``: ``input nested too deeply``.
    """
    if isinstance(exc, GradbandError):
        return str(exc)
    if isinstance(exc, OSError):
        return _os_error_message(exc)
    if isinstance(exc, sqlite3.DatabaseError) and not isinstance(exc, _DATABASE_BUGS):
        return f"database: {exc}"
    if isinstance(exc, UnicodeDecodeError):
        return f"input is not valid {exc.encoding} text ({exc.reason} at byte {exc.start})"
    if isinstance(exc, MemoryError):
        return "out of memory"
    if isinstance(exc, RuntimeError) and _TORCH_OUT_OF_MEMORY in str(exc):
        # PyTorch's CPU allocator raises a RuntimeError, not a MemoryError, when malloc fails.
        return "out of memory (PyTorch could not allocate a tensor)"
    if isinstance(exc, RecursionError):
        return "input nested too deeply"
    return None


def _printable_everywhere() -> None:
    """Let stdout and stderr write any text: a character the terminal's encoding lacks (a map
    named ``käse.txt`` under ``PYTHONIOENCODING=ascii`` or an ASCII locale) is written as a
    backslash escape instead of raising ``UnicodeEncodeError`` halfway through a command."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="backslashreplace")
            except (ValueError, OSError, io.UnsupportedOperation):
                pass


def environment_problem() -> str | None:
    """What keeps any command from running in this process's environment, checked before the
    arguments are parsed, or None: standard output closed (``gradband map show m.txt >&-``; a
    file the command opens could take its descriptor and receive what it prints), or the working
    directory deleted (``import torch`` would die with a message of its own)."""
    closed = "standard output is closed; redirect it (>/dev/null) instead of closing it"
    if sys.stdout is None:
        return closed
    try:
        os.fstat(sys.stdout.fileno())
    except io.UnsupportedOperation:  # (an OSError) stdout is an in-memory stream (a test, a notebook)
        pass
    except (OSError, ValueError):  # no such descriptor, or the stream was closed
        return closed
    try:
        os.getcwd()
    except FileNotFoundError:
        return "the working directory no longer exists; change to a directory that exists and run again"
    except OSError as exc:
        return f"the working directory cannot be read ({exc.strerror or exc})"
    return None


def _error(message: str) -> int:
    print(f"{PROG}: error: {terminal(_one_line(message))}", file=sys.stderr)
    return EXIT_ERROR


def _quiet_stdout() -> None:
    """Point stdout at /dev/null (after a broken pipe, so that the exit flush stays silent)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    0 on success; 2 on a usage error and on every failure caused by the input or the environment
    (one ``gradband: error: ...`` line on stderr, never a traceback: :func:`error_message`); 1 on
    a bug (the traceback, then ``gradband: internal error: ...``); 130 after Ctrl-C.
    """
    if sys.stderr is None:  # nowhere to say anything: fail without a word
        return EXIT_ERROR
    _printable_everywhere()
    problem = environment_problem()
    if problem is not None:
        return _error(problem)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage error (2), --help / --version (0)
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else EXIT_ERROR)
    try:
        return int(args.func(args))
    except BrokenPipeError:
        # stdout closed early (``gradband map show big.txt | head``): stop quietly.
        _quiet_stdout()
        return 1
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        message = error_message(exc)
        if message is not None:
            return _error(message)
        traceback.print_exc()
        print(f"{PROG}: internal error: please report this ({PROG} {__version__})", file=sys.stderr)
        return EXIT_BUG


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
