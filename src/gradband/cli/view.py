"""``gradband view RUN_OR_EXPORT --out DIR`` (ours, beyond the paper): a static HTML explorer of a
sweep's run directory or of its exported tables (:mod:`gradband.report.view`), opened from disk.

The source is read and checked, and the maps to view chosen (``--size``, ``--first``) and
counted against ``--max-maps``, before ``--out`` is touched; a non-empty ``--out`` is refused
unless ``--force``, which clears it only when it holds nothing but an earlier page
(:data:`gradband.report.view.VIEW_OUTPUTS`; :func:`gradband.cli.options.prepare_out_dir`).
Prints the page's path, the maps it holds and what it could not draw.
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from gradband.cli.options import (
    add_force_option,
    add_json_option,
    add_option,
    emit_json,
    ensure_writable_dir,
    human_output,
    prepare_out_dir,
)
from gradband.escape import terminal

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers


def _count(text: str) -> int:
    """The argparse ``type`` of ``--max-maps``, ``--first`` and ``--size``: an integer >= 1."""
    if not (text.isascii() and text.isdigit()) or len(text) > 9 or int(text) < 1:
        raise argparse.ArgumentTypeError(f"must be an integer from 1 to 999999999, got {text!r}")
    return int(text)


def cmd_view(args: argparse.Namespace) -> int:
    """Write the explorer page of one run directory or export into ``--out``."""
    from gradband.report.view import VIEW_OUTPUTS, ViewSource

    with ViewSource(args.source) as source:
        entries = source.select(sizes=args.size or (), first=args.first, max_maps=args.max_maps)
        prepare_out_dir(args.out, force=args.force, owned=VIEW_OUTPUTS, command="gradband view")
        out = ensure_writable_dir(args.out)
        result = source.write(entries, out, max_maps=args.max_maps)
    with human_output(args):
        print(
            terminal(
                f"gradband view: {result.maps} map{'' if result.maps == 1 else 's'} ({result.drawn} drawn), "
                f"{result.bytes / 1e6:.1f} MB: "
                f"open {result.page} in a browser (file://, offline)"
            )
        )
        for note in result.notes:
            print(terminal(f"note: {note}"))
    summary = {"maps": result.maps, "drawn": result.drawn, "bytes": result.bytes, "page": str(result.page)}
    emit_json(args, {"command": "view", **summary, "notes": list(result.notes)})
    return 0


def register(subparsers: Subparsers) -> None:
    """Register ``gradband view``."""
    from gradband.report.view import DEFAULT_MAX_MAPS

    p = subparsers.add_parser(
        "view",
        help="write a static HTML explorer of a sweep run or its exported tables (ours)",
        description="Write DIR/index.html, a page that opens from disk with no server and no network "
        "request, and DIR/maps/ (one small file per map, read when the map is picked): pick size, "
        "preset and map; see the map (regenerated, checked against its stored digest), every "
        "example with its category, outcome, end cell and F_attack's terms, the attacks, the "
        "certification and the defended agents, as the store holds them. The store keeps no value "
        "map, band, baffle cells or trajectories; the page says so instead of showing them.",
    )
    p.add_argument(
        "source",
        metavar="RUN_OR_EXPORT",
        help="a sweep's run directory (results.sqlite) or a directory written by 'gradband export'",
    )
    p.add_argument("--out", required=True, metavar="DIR", help="directory the page and its maps/ are written to")
    add_option(
        p,
        "--max-maps",
        default=DEFAULT_MAX_MAPS,
        type=_count,
        metavar="N",
        help="refuse to write a page of more than N maps (one file each)",
    )
    p.add_argument(
        "--size",
        type=_count,
        action="append",
        metavar="N",
        help="only the maps of size N (repeat for several sizes; default: every size)",
    )
    p.add_argument(
        "--first",
        type=_count,
        default=None,
        metavar="K",
        help="only the K lowest map indices of each size, density and seed (default: all)",
    )
    add_force_option(p, "an earlier page (index.html, maps/)")
    add_json_option(p, "the page written (maps, maps drawn, bytes, its path, notes)")
    p.set_defaults(func=cmd_view)
