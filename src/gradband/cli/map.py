"""``gradband map generate / show / check``: random maps, their display and their validation.

Formats are chosen by file suffix (:mod:`gradband.world.map_files`): ``.txt``, ``.json``, ``.npz``,
``.map`` (MovingAI). ``map check`` imports neither torch nor matplotlib.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from typing import TYPE_CHECKING

from gradband.cli.options import add_field_option, add_option, seed_type, with_default
from gradband.escape import terminal
from gradband.world.env import EnvConfig
from gradband.world.map_files import load_map, save_map
from gradband.world.maps import Cell, GridMap, generate_random_map

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers

__all__ = ["cmd_map_check", "cmd_map_generate", "cmd_map_show", "map_summary", "register"]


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
    print(terminal(f"wrote {path}: {map_summary(gm)} (seed {args.seed})"))
    return 0


def cmd_map_show(args: argparse.Namespace) -> int:
    """``gradband map show``: print a map as text plus a summary; optionally write a PNG."""
    gm = load_map(args.file)
    from gradband.world.render import ascii_render, map_figure, save_png

    print(ascii_render(gm), end="")
    print(terminal(f"{args.file}: {map_summary(gm)}"))
    if args.png is not None:
        fig = map_figure(gm, title=gm.name or None, legend=True)
        png = save_png(fig, args.png)
        print(terminal(f"wrote {png}"))
    return 0


def cmd_map_check(args: argparse.Namespace) -> int:
    """``gradband map check``: validate map files; stops at the first bad one."""
    for file in args.files:
        gm = load_map(file)
        print(terminal(f"OK {file}: {map_summary(gm)}"))
    return 0


def register(subparsers: Subparsers) -> None:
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
    add_option(gen, "--size", type=int, default=20, metavar="N", help="side length N of an N x N map")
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
    add_option(
        gen, "--density", type=float, default=0.1, metavar="P", help="probability that a cell is an obstacle, in [0, 1)"
    )
    add_option(gen, "--seed", type=seed_type, default=0, help="random generator seed; the same seed gives the same map")
    gen.add_argument(
        "--start",
        type=int,
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help=with_default("start cell, column X and row Y counted from the top-left", "0 0"),
    )
    gen.add_argument(
        "--goal",
        type=int,
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help=with_default("destination cell", "the bottom-right corner W-1 H-1"),
    )
    add_field_option(
        gen, EnvConfig, "connectivity", "--connectivity", help="neighbourhood used for the reachability check"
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
