"""The ``gradband`` command line (also ``python -m gradband``).

Layout, for whoever adds commands:

- each *command group* has one function ``_add_xxx_commands(subparsers)`` that registers its
  subparser(s) and sets ``func=cmd_xxx`` on each leaf parser with ``set_defaults``;
- each command is a function ``cmd_xxx(args: argparse.Namespace) -> int`` (the exit status);
- :data:`COMMAND_GROUPS` lists the registration functions; append yours there;
- :func:`main` parses, dispatches and turns every :class:`~gradband.errors.GradbandError` (and
  any OSError, e.g. on an output path) into ONE line ``gradband: error: <message>`` on stderr
  and exit status 2. Usage errors exit with 2 as well (argparse's convention).

Heavy imports (matplotlib, torch) belong inside the command functions, so that ``gradband map
check`` stays fast.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from gradband._version import __version__
from gradband.errors import GradbandError
from gradband.world.map_files import load_map, save_map
from gradband.world.maps import Cell, GridMap, generate_random_map

if TYPE_CHECKING:
    Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]

PROG = "gradband"

#: Exit status of a command that failed because of its input (also argparse's usage errors).
EXIT_ERROR = 2


# ---------------------------------------------------------------------------------------------
# Shared helpers
# ---------------------------------------------------------------------------------------------
def map_summary(gm: GridMap) -> str:
    """One-line description: size, obstacle density, start, destination, BFS path length."""
    length = gm.shortest_path_length()
    path = f"shortest path {length}" if length >= 0 else "destination unreachable"
    return f"{gm.width} x {gm.height}, density {gm.density:.3f}, start {gm.start}, destination {gm.goal}, {path}"


def _cell_arg(values: Sequence[int] | None) -> Cell | None:
    """``[x, y]`` from an ``nargs=2`` option as a cell, or None."""
    if values is None:
        return None
    return (int(values[0]), int(values[1]))


def _one_line(message: str) -> str:
    """Collapse a message to a single line (an error must fit one stderr line)."""
    return " ".join(message.split()) or "unknown error"


def _os_error_message(exc: OSError) -> str:
    """``<path>: <reason>`` for an OSError, without the ``[Errno n]`` noise."""
    reason = exc.strerror or str(exc)
    if exc.filename is not None:
        return f"{exc.filename}: {reason}"
    return reason


# ---------------------------------------------------------------------------------------------
# map generate / show / check
# ---------------------------------------------------------------------------------------------
def cmd_map_generate(args: argparse.Namespace) -> int:
    """``gradband map generate``: write one random solvable map."""
    height = args.height if args.height is not None else args.size
    width = args.width if args.width is not None else args.size
    gm = generate_random_map(
        (height, width),
        density=args.density,
        seed=args.seed,
        start=_cell_arg(args.start),
        goal=_cell_arg(args.goal),
        connectivity=args.connectivity,
    )
    path = save_map(gm, args.out)
    print(f"wrote {path}: {map_summary(gm)} (seed {args.seed})")
    return 0


def cmd_map_show(args: argparse.Namespace) -> int:
    """``gradband map show``: print a map as text plus a summary; optionally write a PNG."""
    gm = load_map(args.file)
    from gradband.world.render import ascii_render, map_figure, save_png

    print(ascii_render(gm), end="")
    print(f"{args.file}: {map_summary(gm)}")
    if args.png is not None:
        fig = map_figure(gm, title=gm.name or None)
        png = save_png(fig, args.png)
        print(f"wrote {png}")
    return 0


def cmd_map_check(args: argparse.Namespace) -> int:
    """``gradband map check``: validate map files; stops at the first bad one."""
    for file in args.files:
        gm = load_map(file)
        print(f"OK {file}: {map_summary(gm)}")
    return 0


def _add_map_commands(subparsers: Subparsers) -> None:
    """Register ``gradband map {generate,show,check}``."""
    map_parser = subparsers.add_parser(
        "map",
        help="generate, display and validate grid maps",
        description="Grid maps: random generation, display and validation. Formats are chosen "
        "by file suffix: .txt, .json, .npz, .map (MovingAI).",
    )
    map_sub = map_parser.add_subparsers(dest="map_command", metavar="COMMAND", required=True)

    gen = map_sub.add_parser(
        "generate",
        help="write a random map whose destination is reachable",
        description="Draw a random map (each cell other than start and destination is an "
        "obstacle with probability --density), redrawing until BFS finds a path.",
    )
    gen.add_argument(
        "--size",
        type=int,
        default=20,
        metavar="N",
        help="side length N of an N x N map (default: %(default)s)",
    )
    gen.add_argument(
        "--height",
        type=int,
        default=None,
        metavar="H",
        help="number of rows, overriding --size for a rectangular map",
    )
    gen.add_argument(
        "--width",
        type=int,
        default=None,
        metavar="W",
        help="number of columns, overriding --size for a rectangular map",
    )
    gen.add_argument(
        "--density",
        type=float,
        default=0.1,
        metavar="P",
        help="probability that a cell is an obstacle, in [0, 1) (default: %(default)s)",
    )
    gen.add_argument(
        "--seed",
        type=int,
        default=0,
        help="random generator seed; the same seed gives the same map (default: %(default)s)",
    )
    gen.add_argument(
        "--start",
        type=int,
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help="start cell, column X and row Y counted from the top-left (default: 0 0)",
    )
    gen.add_argument(
        "--goal",
        type=int,
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help="destination cell (default: the bottom-right corner W-1 H-1)",
    )
    gen.add_argument(
        "--connectivity",
        type=int,
        choices=(4, 8),
        default=4,
        help="neighbourhood used for the reachability check (default: %(default)s)",
    )
    gen.add_argument(
        "--out",
        required=True,
        metavar="FILE",
        help="output map file; its suffix (.txt, .json, .npz, .map) picks the format",
    )
    gen.set_defaults(func=cmd_map_generate)

    show = map_sub.add_parser(
        "show",
        help="print a map as text with a summary line",
        description="Print a map (# obstacle, . free, S start, G destination) followed by its "
        "size, density, start, destination and BFS shortest-path length.",
    )
    show.add_argument("file", metavar="FILE", help="map file to display")
    show.add_argument(
        "--png",
        default=None,
        metavar="PNG",
        help="also draw the map with matplotlib and write it to this PNG file",
    )
    show.set_defaults(func=cmd_map_show)

    check = map_sub.add_parser(
        "check",
        help="validate map files",
        description="Load each map file and print 'OK <file>: <summary>'; stop with exit "
        "status 2 and a one-line error at the first invalid file.",
    )
    check.add_argument("files", nargs="+", metavar="FILE", help="map files to validate, in order")
    check.set_defaults(func=cmd_map_check)


# ---------------------------------------------------------------------------------------------
# Parser and entry point
# ---------------------------------------------------------------------------------------------
from gradband.cli import attack as _attack_cli  # noqa: E402  (attack; no heavy imports)
from gradband.cli import defend as _defend_cli  # noqa: E402  (defend; no heavy imports)
from gradband.cli import report as _report_cli  # noqa: E402  (report / demo; no heavy imports)
from gradband.cli import sweep as _sweep_cli  # noqa: E402  (sweep / export; no heavy imports)
from gradband.cli import train as _train_cli  # noqa: E402  (train / eval; no heavy imports)

#: Registration functions, one per command group, called in order by :func:`build_parser`.
COMMAND_GROUPS: list[Callable[[Subparsers], None]] = [
    _add_map_commands,
    _train_cli.add_train_commands,
    _attack_cli.register,
    _sweep_cli.register,
    _defend_cli.register,
    _report_cli.register,
]


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every group of :data:`COMMAND_GROUPS` registered."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="Dominant adversarial attacks on A3C path finding and gradient-band "
        "adversarial training (Chen et al.).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for register in COMMAND_GROUPS:
        register(subparsers)
    return parser


def _error(message: str) -> int:
    print(f"{PROG}: error: {_one_line(message)}", file=sys.stderr)
    return EXIT_ERROR


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    0 on success; 2 on a usage error, on any :class:`GradbandError` and on an OSError (each
    reported as one ``gradband: error: ...`` line on stderr, never a traceback).
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage error (2), --help / --version (0)
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else EXIT_ERROR)
    try:
        return int(args.func(args))
    except GradbandError as exc:
        return _error(str(exc))
    except BrokenPipeError:
        # stdout closed early (``gradband map show big.txt | head``): stop quietly.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):
            pass
        return 1
    except OSError as exc:
        return _error(_os_error_message(exc))
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
