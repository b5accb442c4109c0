"""``gradband report RUN_DIR`` (or ``SOURCE ... --out DIR``, ours: several pieces of a run merged)
and ``gradband demo`` (the README's main job)."""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

from gradband.cli.options import add_option, add_quiet_option, with_default
from gradband.escape import terminal

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers


#: What a merged report directory holds (``gradband report SOURCE ... --out DIR``); a DIR holding
#: anything else is refused rather than replaced.
MERGED_FILES = frozenset({"results.sqlite", "report.md", "report"})


def _replace_dir(built: Path, out: Path) -> None:
    """Move the directory ``built`` to ``out``, replacing a previous merged report there."""
    if not out.exists():
        os.replace(built, out)
        return
    aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    os.replace(out, aside / out.name)
    os.replace(built, out)
    shutil.rmtree(aside)


def write_merged_report(sources: list[str], out: Path) -> Path:
    """Merge ``sources`` (run directories or exported tables) into ``out/results.sqlite`` and
    write the report there (ours: :mod:`gradband.experiments.merge`). Everything is built in a
    temporary directory beside ``out`` and moved into place at the end, so an error leaves ``out``
    as it was."""
    from gradband.errors import GradbandError
    from gradband.experiments.merge import merge_sources
    from gradband.report.markdown import write_report

    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise GradbandError(f"--out {out}: not a directory")
    if out.is_dir():
        other = sorted(p.name for p in out.iterdir() if p.name not in MERGED_FILES)
        if other:
            raise GradbandError(
                f"--out {out}: holds {other[0]}, which a merged report does not write (use a new directory)"
            )
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        built = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
    except OSError as exc:
        raise GradbandError(f"--out {out}: cannot write ({exc.strerror})") from None
    try:
        merge_sources(sources, built / "results.sqlite")
        write_report(built, name=out.name)
        _replace_dir(built, out)
    finally:
        if built.exists():
            shutil.rmtree(built)
    return out / "report.md"


def cmd_report(args: argparse.Namespace) -> int:
    """Write ``report.md`` (plus figures and CSV tables) for a sweep's run directory, or for
    several sources merged into ``--out`` (ours)."""
    from gradband.errors import GradbandError
    from gradband.experiments.merge import source_kind
    from gradband.report.markdown import headline_for, write_report

    sources: list[str] = args.sources
    if args.out is None:
        if len(sources) > 1 or source_kind(Path(sources[0])) != "run":
            raise GradbandError("--out DIR is required to report several sources or exported tables")
        run_dir = Path(sources[0])
        path = write_report(run_dir)
    else:
        run_dir = Path(args.out)
        path = write_merged_report(sources, run_dir)
    print(headline_for(run_dir))
    print(f"\nreport: {terminal(str(path))}")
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
        f"{list(config.presets)}: train -> CDG attack -> validate -> defences -> report, into {terminal(str(out))}"
        + (" (resuming)" if resume else ""),
        file=sys.stderr,
    )
    run_sweep(config, out, resume=resume, progress=not args.quiet)
    summary = sweep_summary(out)
    path = write_report(out)
    print(headline_for(out))
    print(f"\n{summary.done}/{summary.total} jobs done, {summary.failed} failed, in {time.perf_counter() - t0:.0f} s")
    print(f"report: {terminal(str(path))}")
    return 0 if summary.failed == 0 else 1


def register(subparsers: Subparsers) -> None:
    """Register ``gradband report`` and ``gradband demo``."""
    rep = subparsers.add_parser(
        "report",
        help="write report.md, figures and CSV tables of a sweep run",
        description="Read RUN_DIR/results.sqlite and write RUN_DIR/report.md with PNG figures and "
        "CSV tables under RUN_DIR/report/, each result beside the paper's figure. Ours, beyond the "
        "paper: several SOURCEs (run directories, or tables written by 'gradband export --format "
        "csv' or 'csv.gz') are merged into --out DIR/results.sqlite and reported there, naming "
        "every source and its code revision; their settings sections must agree, and a job id in "
        "two sources must have the same rows.",
    )
    rep.add_argument(
        "sources",
        nargs="+",
        metavar="SOURCE",
        help="run directory written by 'gradband sweep', or a directory of exported tables",
    )
    rep.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="merge the SOURCEs into DIR and report there (ours; required with several SOURCEs or "
        "exported tables; default: write into the one RUN_DIR)",
    )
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
