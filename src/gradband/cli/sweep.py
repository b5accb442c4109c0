"""``gradband sweep`` and ``gradband export``: the reproduction sweep from the command line.

::

    gradband sweep --out RUN_DIR [--config sweep.toml] [--quick | --demo] [--resume]
                   [--backend local|ray] [--address ADDR] [--workers K]
                   [--sizes 10,20] [--maps-per-size N] [--first-map I] [--presets perceptive,blind]
                   [--densities 0.1,0.2] [--seeds 0,1] [--maps DIR_OR_GLOB ...] [--pairs-per-map K]
                   [--quiet] [--json] [--tensorboard DIR]
    gradband export RUN_DIR --format csv|csv.gz|parquet [--compact] [--out DIR] [--force] [--quiet] [--json]

At its end ``sweep`` prints the job counts, the headline table of ``gradband report`` (per size,
preset and density: CDG's generation precision and GB's immune precision beside the paper's;
:func:`gradband.report.markdown.headline_rows`) and the ``gradband report RUN_DIR`` command to
run next; ``--json``: one JSON object on stdout instead (:func:`gradband.cli.report.run_summary`
plus ``report_command``), the text on stderr. ``--seeds 0,1`` sets the ``seeds`` key (each seed
by the one seed rule, :func:`gradband.cli.options.seed_list_type`). ``export`` refuses a non-empty
``--out`` unless ``--force``; it writes the tables aside and swaps them in at the end.

``--maps DIR_OR_GLOB`` (repeatable; ``--maps-glob`` is the same option) runs the whole study on a
map set instead of random maps: a directory stands for every ``.txt`` / ``.json`` / ``.npz`` /
``.map`` file in it, a quoted glob for the map files it matches (the ``map_files`` key). Jobs
group the files by (height, width). ``--pairs-per-map K`` gives every file K start/destination
pairs, each its own map entry (``pairs_per_map``). The number of random maps per size is
``--maps-per-size N`` (``maps_per_size``); ``--first-map I`` (``first_map``, ours) starts them at
map I, so one size of a long sweep can run in pieces (``--first-map 0 --maps-per-size 352``, then
``--first-map 352 ...``) whose jobs are the whole sweep's jobs and merge into one report.

The configuration is built in layers: the paper's defaults (or the ``--quick`` / ``--demo``
preset), then the ``--config`` file, then the options given here. ``--resume`` without
``--config`` (and without a preset) continues with the run's saved configuration. Everything is
checked before any work starts; a bad value is one ``gradband: error: ...`` line, exit status 2.

Exit status of ``sweep``: 0 when every job is done, 1 when some failed (sweep.log has their
tracebacks; ``--resume`` reruns them), 130 when stopped by a signal before the end (``--resume``
continues), 2 on a bad configuration or run directory.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gradband.cli.options import (
    add_field_option,
    add_force_option,
    add_json_option,
    add_option,
    add_quiet_option,
    add_tensorboard_option,
    check_out_dir,
    check_tensorboard,
    emit_json,
    human_output,
    seed_list_type,
    staged_dir,
    with_default,
)
from gradband.errors import ConfigError
from gradband.escape import terminal
from gradband.experiments.sweep_config import Execution

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers

__all__ = ["cmd_export", "cmd_sweep", "register"]

#: Exit status when jobs failed.
EXIT_FAILED = 1
#: Exit status when a signal stopped the sweep before every job ran.
EXIT_INTERRUPTED = 130


def _split(text: str, option: str, kind: type, what: str) -> list[Any]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    try:
        values = [kind(t) for t in items]
    except ValueError:
        raise ConfigError(f"{option}: expected comma-separated {what}, got {text!r}") from None
    if not values:
        raise ConfigError(f"{option}: expected comma-separated {what}, got {text!r}")
    return values


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The configuration keys set by options (values checked later, by load_sweep_config)."""
    out: dict[str, Any] = {}
    if args.sizes is not None:
        out["sizes"] = _split(args.sizes, "--sizes", int, "integers")
    if args.maps_per_size is not None:
        out["maps_per_size"] = args.maps_per_size
    if args.first_map is not None:
        out["first_map"] = args.first_map
    if args.presets is not None:
        out["presets"] = _split(args.presets, "--presets", str, "preset names")
    if args.densities is not None:
        out["densities"] = _split(args.densities, "--densities", float, "numbers")
    if args.seeds is not None:
        out["seeds"] = args.seeds  # parsed by seed_list_type
    if args.maps is not None:
        for value in args.maps:
            if value.strip().isdigit() and not Path(value).exists():
                raise ConfigError(
                    f"--maps: expected a directory or a glob pattern of map files, got {value!r} "
                    "(for a number of random maps per size use --maps-per-size N)"
                )
        out["map_files"] = list(args.maps)
    if args.pairs_per_map is not None:
        out["pairs_per_map"] = args.pairs_per_map
    if args.maps_per_job is not None:
        out["maps_per_job"] = args.maps_per_job
    if args.backend is not None:
        out["execution.backend"] = args.backend
    if args.address is not None:
        out["execution.ray_address"] = args.address
    if args.workers is not None:
        out["execution.workers"] = args.workers
    return out


def cmd_sweep(args: argparse.Namespace) -> int:
    """``gradband sweep``: run or resume a sweep; the exit status says how it ended."""
    from gradband.cli.report import print_headline, report_command, run_summary
    from gradband.experiments.sweep import CONFIG_FILE, DB_FILE, run_sweep
    from gradband.experiments.sweep_config import DEMO, QUICK, SweepConfig, load_sweep_config

    out = Path(args.out)
    base: SweepConfig = QUICK if args.quick else DEMO if args.demo else SweepConfig()
    saved = out / CONFIG_FILE
    if args.resume and args.config is None and not (args.quick or args.demo) and saved.is_file():
        base = load_sweep_config(saved)
    config = load_sweep_config(args.config, _overrides(args), base=base, overrides_source="command line")
    check_tensorboard(args)
    log = None if args.tensorboard is None else _SweepLog(args.tensorboard)
    try:
        with human_output(args):
            run_sweep(config, out, resume=args.resume, job_fn=args.job_fn, progress=not args.quiet, on_job=log)
    finally:
        if log is not None:
            log.close()
    summary = {**run_summary(out, "sweep", swept=True), "report_command": report_command(out)}
    jobs = summary["jobs"]
    with human_output(args):  # stderr with --json
        print(
            terminal(
                f"sweep {out}: {jobs['done']} of {jobs['total']} job(s) done, {jobs['failed']} failed, "
                f"{jobs['pending']} not run; results in {out / DB_FILE}"
            )
        )
        if jobs["done"]:
            print()
            print_headline(summary)
            print()
            print(terminal(f"next, the full report (figures, every table): {summary['report_command']}"))
    emit_json(args, summary)
    if jobs["failed"]:
        print(
            terminal(
                f"gradband sweep: {jobs['failed']} job(s) failed (tracebacks in {out / 'sweep.log'}); --resume reruns them"
            ),
            file=sys.stderr,
        )
        return EXIT_FAILED
    if jobs["pending"]:
        print("gradband sweep: stopped before the end; --resume continues", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


def _mean(values: list[Any]) -> float | None:
    defined = [float(v) for v in values if v is not None]
    return sum(defined) / len(defined) if defined else None


class _SweepLog:
    """``gradband sweep --tensorboard DIR`` (ours): after each job, at step = jobs finished in
    this session, ``sweep/jobs_done`` and ``sweep/jobs_failed``, and of a done job the mean over
    its maps of each attack's generation precision (``sweep/precision_<source>``) and each
    defence's fair immune precision (``sweep/immune_fair_<method>``)."""

    def __init__(self, log_dir: str) -> None:
        from gradband.progress import ScalarLog

        self.log = ScalarLog(log_dir)
        self.done = 0
        self.failed = 0

    def __call__(self, job: Any, ok: bool, tables: Any) -> None:
        self.done += ok
        self.failed += not ok
        values: dict[str, float | None] = {"sweep/jobs_done": self.done, "sweep/jobs_failed": self.failed}
        if ok and tables is not None:
            attacks, defences = tables.get("attacks", []), tables.get("defences", [])
            for source in sorted({r.get("source") for r in attacks}):
                values[f"sweep/precision_{source}"] = _mean(
                    [r.get("precision") for r in attacks if r.get("source") == source]
                )
            for method in sorted({r.get("method") for r in defences}):
                values[f"sweep/immune_fair_{method}"] = _mean(
                    [r.get("immune_fair") for r in defences if r.get("method") == method]
                )
        self.log.scalars(values, self.done + self.failed)

    def close(self) -> None:
        self.log.close()


def _export_outputs() -> frozenset[str]:
    """What ``gradband export`` writes at the top of ``--out``: one file per table, in any of
    the formats (what ``--force`` may replace)."""
    from gradband.experiments.store import SCHEMA

    return frozenset(f"{table}.{suffix}" for table in SCHEMA for suffix in ("csv", "csv.gz", "parquet"))


def cmd_export(args: argparse.Namespace) -> int:
    """``gradband export``: every table of a run's store as CSV or Parquet files, written aside
    and swapped into ``--out`` at the end (a non-empty one is refused unless ``--force``)."""
    from gradband.experiments.store import ResultStore
    from gradband.experiments.sweep import DB_FILE, SweepError

    run = Path(args.run_dir)
    db = run / DB_FILE
    if not db.is_file():
        raise SweepError(f"{run}: not a sweep run directory (no {DB_FILE})")
    if args.format == "parquet" and args.compact:
        raise SweepError("--compact: only with --format csv or csv.gz")
    target = Path(args.out) if args.out is not None else run / args.format
    check_out_dir(target, force=args.force, owned=_export_outputs(), command="gradband export")
    with staged_dir(target) as built, ResultStore(db) as store:
        if args.format == "parquet":
            paths = store.export_parquet(built)
        else:
            paths = store.export_csv(built, compress=args.format == "csv.gz", compact=args.compact)
    files = [target / p.name for p in paths]
    with human_output(args):  # stderr with --json
        print(terminal(f"wrote {len(files)} {args.format} file(s) to {target}: {', '.join(p.name for p in files)}"))
    summary = {"command": "export", "run": str(run), "format": args.format, "compact": args.compact}
    emit_json(args, {**summary, "out": str(target), "files": files})
    return 0


def _add_execution_options(parser: argparse.ArgumentParser) -> None:
    """The execution options; those mirroring :class:`~gradband.experiments.sweep_config.Execution`
    default to None: the configuration's value."""
    run = parser.add_argument_group("execution")
    configured = "the configuration's"
    add_field_option(
        run, Execution, "backend", "--backend", unset=configured, help="worker processes here, or Ray tasks"
    )
    add_field_option(
        run,
        Execution,
        "ray_address",
        "--address",
        dest="address",
        unset=configured,
        metavar="ADDR",
        help="Ray cluster to join (auto: the one running here, host:port, ray://...); "
        "empty: RAY_ADDRESS, else a new local Ray instance of --workers CPUs",
    )
    add_field_option(
        run,
        Execution,
        "workers",
        "--workers",
        unset="the configuration's, else the CPU count",
        metavar="K",
        help="jobs at once",
    )
    add_quiet_option(run, help="no progress bars on stderr")
    add_json_option(run, "the jobs' counts, the headline table's rows and the report command")
    add_tensorboard_option(run, "jobs done and failed, and each job's precisions (sweep/...)", "jobs recorded")
    run.add_argument(
        "--job-fn",
        default=None,
        metavar="MODULE:FUNC",
        help="per-job function to run instead of gradband.experiments.pipeline:run_job (advanced)",
    )


def register(subparsers: Subparsers) -> None:
    """Register ``gradband sweep`` and ``gradband export`` (in :data:`gradband.cli.main.COMMAND_GROUPS`)."""
    p = subparsers.add_parser(
        "sweep",
        help="run the reproduction sweep (many maps, sizes, presets) into a run directory",
        description="Run the per-map pipeline over every job of a sweep configuration, in parallel "
        "worker processes (or Ray tasks), writing every finished job to RUN_DIR/results.sqlite in "
        "one transaction. Configuration: the paper's defaults (or --quick / --demo), then --config, "
        "then the options below. --resume skips the jobs already done. Exit status: 0 all done, "
        "1 some jobs failed, 130 stopped by a signal, 2 bad configuration.",
    )
    p.add_argument("--config", default=None, metavar="TOML", help="sweep configuration file")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run directory (new or empty, or with --resume)")
    p.add_argument("--resume", action="store_true", help="continue the run in RUN_DIR, skipping jobs already done")
    preset = p.add_mutually_exclusive_group()
    preset.add_argument("--quick", action="store_true", help="start from the QUICK preset (sizes 10, 20; 16 maps each)")
    preset.add_argument("--demo", action="store_true", help="start from the DEMO preset (QUICK with small budgets)")
    _add_execution_options(p)
    what = p.add_argument_group("what to run (override the configuration)")
    what.add_argument("--sizes", default=None, metavar="N,N", help="map sizes, e.g. 10,20")
    what.add_argument("--maps-per-size", type=int, default=None, metavar="N", help="random maps per size")
    what.add_argument("--maps-per-job", type=int, default=None, metavar="K", help="maps per job (chunk size)")
    what.add_argument(
        "--first-map",
        type=int,
        default=None,
        metavar="I",
        help="ours: index of the first random map, a multiple of the maps per job; with --maps-per-size N "
        "it runs maps I .. I+N-1 of a larger sweep, as that sweep's own jobs (default 0)",
    )
    what.add_argument("--presets", default=None, metavar="P,P", help="observation presets: perceptive,blind")
    what.add_argument("--densities", default=None, metavar="D,D", help="obstacle densities, e.g. 0.1,0.2")
    what.add_argument(
        "--seeds",
        type=seed_list_type,
        default=None,
        metavar="S,S",
        help="seeds of the maps, the training and the defences, e.g. 0,1 (one run of the study per seed)",
    )
    what.add_argument(
        "--maps",
        "--maps-glob",
        dest="maps",
        action="append",
        default=None,
        metavar="DIR_OR_GLOB",
        help="run on a map set instead of random maps: a directory (its .txt/.json/.npz/.map files) "
        "or a quoted glob pattern (repeatable); jobs group the maps by height x width",
    )
    what.add_argument(
        "--pairs-per-map",
        type=int,
        default=None,
        metavar="K",
        help="start/destination pairs per map file, each its own map entry (default 1)",
    )
    p.set_defaults(func=cmd_sweep)

    e = subparsers.add_parser(
        "export",
        help="export a sweep's result tables as CSV or Parquet",
        description="Write one file per table of RUN_DIR/results.sqlite (runs, jobs, maps, agents, "
        "examples, attacks, defences, timings; ours, beyond the paper: defence_rounds, certification, "
        "defence_judgements) to --out (default RUN_DIR/<format>/); 'gradband report' reads csv and csv.gz exports back. Parquet needs "
        "pip install 'gradband[parquet]'.",
    )
    e.add_argument("run_dir", metavar="RUN_DIR", help="a sweep's run directory")
    add_option(
        e,
        "--format",
        choices=("csv", "csv.gz", "parquet"),
        default="csv",
        help="file format (csv.gz: gzip'd CSV, ours)",
    )
    e.add_argument(
        "--compact",
        action="store_true",
        help="ours: leave out the columns the report does not read (examples' ids, steps, end cells, "
        "F_attack; distances and band density except on CDG's rows), so a paper-scale run's export "
        "stays small; 'gradband report' on it writes the same report",
    )
    e.add_argument("--out", default=None, metavar="DIR", help=with_default("output directory", "RUN_DIR/<format>"))
    add_force_option(e, "exported tables (<table>.csv, .csv.gz, .parquet), which are replaced as a whole")
    add_quiet_option(e, help="nothing on stderr but errors (the export shows no progress)")
    add_json_option(e, "the exported files")
    e.set_defaults(func=cmd_export)
