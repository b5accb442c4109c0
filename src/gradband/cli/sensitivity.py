"""``gradband sensitivity``: run a sensitivity study (one sweep per reading) and its aggregate.

::

    gradband sensitivity --config study.toml --out RUN_DIR [--resume] [--only NAME,NAME]
                         [--report DIR] [--report-only] [--quiet] [--json]

The study configuration is :mod:`gradband.experiments.sensitivity`'s (a ``[base]`` sweep
configuration and ``[[readings]]``, each a name, a factor and overrides). Every reading is
checked before any runs (a bad one: one ``gradband: error: ...`` line, exit status 2); each runs
as a sweep into ``RUN_DIR/<name>/``; ``--resume`` skips the finished readings and jobs. Then
``report.md``, ``sensitivity.csv`` and ``precision.png`` are written into ``--report`` (default
``RUN_DIR/report/``) over the readings that have results (:mod:`gradband.report.sensitivity`).
Exit status: 0 when every job of the readings run is done, 1 when some failed, 2 on bad input.
``--quiet``: no progress bars and no line per reading on stderr; ``--json``: one JSON object on
stdout (the readings run, the jobs failed or not run, the report's path).
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from gradband.cli.options import add_json_option, add_quiet_option, emit_json, human_output, with_default
from gradband.escape import terminal

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers

__all__ = ["cmd_sensitivity", "register"]


def cmd_sensitivity(args: argparse.Namespace) -> int:
    """``gradband sensitivity``: run the study's readings, then write its aggregate."""
    from gradband.experiments.sensitivity import load_study_config, run_study
    from gradband.experiments.sweep import sweep_summary
    from gradband.report.sensitivity import write_study_report

    study = load_study_config(args.config)
    out = Path(args.out)
    only = [t.strip() for t in args.only.split(",") if t.strip()] if args.only is not None else None
    failed = 0
    seconds: dict[str, float] = {}
    if not args.report_only:
        with human_output(args):
            seconds = run_study(
                study,
                out,
                resume=args.resume,
                only=only,
                progress=not args.quiet,
                log=None if args.quiet else lambda line: print(line, file=sys.stderr),
                job_fn=args.job_fn,
            )
        for name in seconds:
            summary = sweep_summary(out / name)
            failed += summary.failed + summary.pending
    command = f"gradband sensitivity --config {shlex.quote(str(args.config))} --out {shlex.quote(str(out))}"
    if args.report is not None:
        command += f" --report {shlex.quote(str(args.report))}"
    report = Path(args.report) if args.report is not None else out / "report"
    path = write_study_report(study, out, report, command + " --resume")
    with human_output(args):  # stderr with --json
        print(f"report: {terminal(str(path))}")
    emit_json(
        args, {"command": "sensitivity", "out": str(out), "readings": list(seconds), "failed": failed, "report": path}
    )
    if failed:
        print(f"gradband sensitivity: {failed} job(s) failed or not run; --resume reruns them", file=sys.stderr)
        return 1
    return 0


def register(subparsers: Subparsers) -> None:
    """Register ``gradband sensitivity`` (in :data:`gradband.cli.main.COMMAND_GROUPS`)."""
    p = subparsers.add_parser(
        "sensitivity",
        help="run a sensitivity study (one sweep per reading) and write its aggregate report",
        description="Run every reading of a study configuration (a [base] sweep configuration and "
        "[[readings]] with a name, a factor and overrides) as a sweep into RUN_DIR/<name>/, then "
        "write report.md, sensitivity.csv and precision.png over the readings. --resume skips "
        "finished readings and jobs. Exit status: 0 all done, 1 some jobs failed, 2 bad input.",
    )
    p.add_argument("--config", required=True, metavar="TOML", help="study configuration file")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="directory of the readings' runs")
    p.add_argument("--resume", action="store_true", help="continue: skip finished readings and jobs")
    p.add_argument(
        "--only", default=None, metavar="NAME,NAME", help="run only these readings (the report covers all run)"
    )
    p.add_argument(
        "--report", default=None, metavar="DIR", help=with_default("where the aggregate is written", "RUN_DIR/report")
    )
    p.add_argument("--report-only", action="store_true", help="run nothing; write the aggregate of what has run")
    add_quiet_option(p, help="no progress bars of the readings' sweeps, and no line per reading, on stderr")
    add_json_option(p, "the readings run, the jobs failed or not run and the report's path")
    p.add_argument("--job-fn", default=None, metavar="MODULE:FUNC", help="per-job function (advanced, tests)")
    p.set_defaults(func=cmd_sensitivity)
