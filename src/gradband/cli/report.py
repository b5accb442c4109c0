"""``gradband report RUN_DIR`` and ``gradband demo`` (the README's main job)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from gradband.cli.options import add_option, add_quiet_option, with_default

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers


def cmd_report(args: argparse.Namespace) -> int:
    """Write ``report.md`` (plus figures and CSV tables) for a sweep's run directory."""
    from gradband.report.markdown import headline_for, write_report

    path = write_report(args.run_dir)
    print(headline_for(args.run_dir))
    print(f"\nreport: {path}")
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """A complete small run on embedded defaults: sweep (train, attack, validate, defend) and
    report, then the headline table and the report's path."""
    from gradband.experiments.sweep import run_sweep, sweep_summary
    from gradband.experiments.sweep_config import DEMO, load_sweep_config
    from gradband.report.markdown import headline_for, write_report

    out = Path(args.out)
    config = DEMO if args.workers is None else load_sweep_config(None, {"workers": args.workers}, base=DEMO)
    resume = (out / "results.sqlite").is_file()
    t0 = time.perf_counter()
    print(
        f"gradband demo: sizes {list(config.sizes)}, {config.maps_per_size} maps each, presets "
        f"{list(config.presets)}: train -> CDG attack -> validate -> defences -> report, into {out}"
        + (" (resuming)" if resume else ""),
        file=sys.stderr,
    )
    run_sweep(config, out, resume=resume, progress=not args.quiet)
    summary = sweep_summary(out)
    path = write_report(out)
    print(headline_for(out))
    print(f"\n{summary.done}/{summary.total} jobs done, {summary.failed} failed, in {time.perf_counter() - t0:.0f} s")
    print(f"report: {path}")
    return 0 if summary.failed == 0 else 1


def register(subparsers: Subparsers) -> None:
    """Register ``gradband report`` and ``gradband demo``."""
    rep = subparsers.add_parser(
        "report",
        help="write report.md, figures and CSV tables of a sweep run",
        description="Read RUN_DIR/results.sqlite and write RUN_DIR/report.md with PNG figures and "
        "CSV tables under RUN_DIR/report/, each result beside the paper's figure.",
    )
    rep.add_argument("run_dir", metavar="RUN_DIR", help="run directory written by 'gradband sweep'")
    rep.set_defaults(func=cmd_report)

    demo = subparsers.add_parser(
        "demo",
        help="run the whole pipeline on a small embedded configuration and report",
        description="Sweep the embedded DEMO configuration (10 x 10 and 20 x 20 maps, both "
        "observation presets), write the report and print the headline table. Re-running "
        "resumes the same run directory.",
    )
    add_option(
        demo, "--out", default=os.path.join("runs", "demo"), metavar="DIR", help="run directory of the demonstration"
    )
    demo.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help=with_default("worker processes of the demo sweep", "CPU count"),
    )
    add_quiet_option(demo, help="hide the demo's progress bars")
    demo.set_defaults(func=cmd_demo)
