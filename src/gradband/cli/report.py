"""``gradband report RUN_DIR`` (or ``SOURCE ... --out DIR``, ours: several pieces of a run merged)
and ``gradband demo`` (the README's main job).

Both print the headline table (:func:`gradband.report.markdown.headline_rows_for`) and the
report's path; ``--json``: one JSON object on stdout instead (:func:`run_summary`'s, with the
headline's rows), the text on stderr. A merged report's non-empty ``--out DIR`` is refused unless
``--force``; it is rebuilt aside and swapped in, so that an error leaves the old one.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gradband.cli.options import (
    add_force_option,
    add_json_option,
    add_option,
    add_quiet_option,
    check_out_dir,
    emit_json,
    human_output,
    staged_dir,
    with_default,
)
from gradband.escape import terminal

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers


#: What a merged report directory holds (``gradband report SOURCE ... --out DIR``); a DIR holding
#: anything else is refused rather than replaced, and one holding these only unless ``--force``.
MERGED_FILES = frozenset({"results.sqlite", "report.md", "report"})


def report_command(run_dir: str | os.PathLike[str]) -> str:
    """The command that writes the report of the run in ``run_dir`` (quoted for a shell)."""
    return f"gradband report {shlex.quote(str(run_dir))}"


def run_summary(
    run_dir: Path, command: str, *, swept: bool = False, headline: dict[str, Any] | None = None
) -> dict[str, Any]:
    """What ``--json`` of ``sweep``, ``demo`` and ``report`` says of the run in ``run_dir``:
    ``command``, ``out``, ``results`` (the store), ``jobs`` (done, failed; ``swept``: the run's
    own directory, so also total and pending, of its saved job list) and ``headline``
    (:func:`gradband.report.markdown.headline_summary`: one row per size, preset and density;
    fractions, null where there are none; ``headline``: that summary already made, by
    :func:`gradband.report.markdown.write_report_with_headline`)."""
    from gradband.report.markdown import headline_summary

    summary: dict[str, Any] = {"command": command, "out": str(run_dir), "results": str(run_dir / "results.sqlite")}
    summary.update(headline_summary(run_dir) if headline is None else headline)
    if swept:
        from gradband.experiments.sweep import sweep_summary

        jobs = sweep_summary(run_dir)
        summary["jobs"] = {"total": jobs.total, "done": jobs.done, "failed": jobs.failed, "pending": jobs.pending}
    return summary


def print_headline(summary: dict[str, Any]) -> None:
    """The headline table of a :func:`run_summary`, as Markdown on stdout."""
    from gradband.report.markdown import headline_markdown

    print(headline_markdown(summary["headline"]))


def write_merged_report(sources: list[str], out: Path, force: bool = False) -> Path:
    """:func:`write_merged_report_with_headline`'s report path."""
    return write_merged_report_with_headline(sources, out, force)[0]


def write_merged_report_with_headline(
    sources: list[str], out: Path, force: bool = False
) -> tuple[Path, dict[str, Any]]:
    """Merge ``sources`` (run directories or exported tables) into ``out/results.sqlite`` and
    write the report there (ours: :mod:`gradband.experiments.merge`). A non-empty ``out`` is
    refused unless ``force`` (:func:`gradband.cli.options.check_out_dir`). Everything is built in
    a temporary directory beside ``out`` and moved into place at the end, so an error leaves
    ``out`` as it was."""
    from gradband.experiments.merge import merge_sources
    from gradband.report.markdown import write_report_with_headline

    check_out_dir(out, force=force, owned=MERGED_FILES, command="gradband report")
    with staged_dir(out) as built:
        merge_sources(sources, built / "results.sqlite")
        _, headline = write_report_with_headline(built, name=out.name)
    return out / "report.md", headline


def cmd_report(args: argparse.Namespace) -> int:
    """Write ``report.md`` (plus figures and CSV tables) for a sweep's run directory, or for
    several sources merged into ``--out`` (ours)."""
    from gradband.errors import GradbandError
    from gradband.experiments.merge import source_kind
    from gradband.report.markdown import write_report_with_headline

    sources: list[str] = args.sources
    if args.out is None:
        if len(sources) > 1 or source_kind(Path(sources[0])) != "run":
            raise GradbandError("--out DIR is required to report several sources or exported tables")
        if args.force:
            raise GradbandError("--force applies to a merged report's --out DIR only")
        run_dir = Path(sources[0])
        path, headline = write_report_with_headline(run_dir)
    else:
        run_dir = Path(args.out)
        path, headline = write_merged_report_with_headline(sources, run_dir, force=args.force)
    summary = {**run_summary(run_dir, "report", headline=headline), "sources": sources, "report": str(path)}
    with human_output(args):  # stderr with --json
        print_headline(summary)
        print(f"\nreport: {terminal(str(path))}")
    emit_json(args, summary)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """A complete small run on embedded defaults: sweep (train, attack, validate, defend) and
    report, then the headline table and the report's path."""
    from gradband.experiments.sweep import run_sweep
    from gradband.experiments.sweep_config import DEMO, load_sweep_config
    from gradband.report.markdown import write_report_with_headline

    out = Path(args.out)
    config = DEMO if args.workers is None else load_sweep_config(None, {"workers": args.workers}, base=DEMO)
    resume = (out / "results.sqlite").is_file()
    t0 = time.perf_counter()
    if not args.quiet:
        print(
            f"gradband demo: sizes {list(config.sizes)}, {config.maps_per_size} maps each, presets "
            f"{list(config.presets)}: train -> CDG attack -> validate -> defences -> report, into "
            f"{terminal(str(out))}" + (" (resuming)" if resume else ""),
            file=sys.stderr,
        )
    with human_output(args):
        run_sweep(config, out, resume=resume, progress=not args.quiet)
    path, headline = write_report_with_headline(out)
    summary = {
        **run_summary(out, "demo", swept=True, headline=headline),
        "report": str(path),
        "seconds": time.perf_counter() - t0,
    }
    jobs = summary["jobs"]
    with human_output(args):  # stderr with --json
        print_headline(summary)
        print(f"\n{jobs['done']}/{jobs['total']} jobs done, {jobs['failed']} failed, in {summary['seconds']:.0f} s")
        print(f"report: {terminal(str(path))}")
    emit_json(args, summary)
    return 0 if jobs["failed"] == 0 else 1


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
    add_force_option(rep, "a merged report (results.sqlite, report.md, report/), which is rebuilt")
    add_json_option(rep, "the run's jobs, the headline table's rows and the report's path")
    add_quiet_option(rep, help="nothing on stderr but errors (the report shows no progress)")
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
    add_quiet_option(demo, help="hide the demo's progress bars and its opening line on stderr")
    add_json_option(demo, "the demo's jobs, seconds, headline table's rows and report path")
    demo.set_defaults(func=cmd_demo)
