"""Run one piece of a long sweep and watch it: memory over time, jobs per minute, failures
(issue "paper-scale run", which asks for these figures in BENCHMARKS.md).

    python benchmarks/watch_sweep.py run --log runs/paper-scale/n90-blind-u0 -- \\
        --config results/paper-scale/config-unclocked.toml --sizes 90 --presets blind \\
        --first-map 0 --maps-per-size 256 --out runs/paper-scale/n90-blind-u0
    python benchmarks/watch_sweep.py summary --log runs/paper-scale/n90-blind-u0 runs/paper-scale/n90-blind-u0

``run`` starts ``python -m gradband sweep ARGS --quiet`` with this checkout's ``src`` first on
``PYTHONPATH`` and, every ``--every`` seconds, writes one line to ``LOG.mem.txt``: the time (UTC),
the resident set size in kB of the sweep's whole process tree (driver and workers, from
``/proc/PID/status`` of the driver and its descendants) and of the driver alone. ``LOG.log``
gets a start line (time, revision, arguments) and an end line (time, exit status, wall seconds).
Each SIGINT to this script is passed on to the sweep: at the first it starts no new job and
waits for the running ones (a later piece picks up from the first job not done), at the second it
abandons them.

``summary`` prints what BENCHMARKS.md's table of pieces records: wall time, jobs per minute,
jobs failed and retried (warnings in the run's ``sweep.log``), job seconds per map and agents well
trained per size and preset (from the run's ``results.sqlite``), and the process tree's memory:
median and range after the first minute, the first and last thirds of the samples (flat when they
agree), and the mean of each ``--window``-sample window. Linux only (it reads ``/proc``).
"""

from __future__ import annotations

import argparse
import datetime
import os
import signal
import sqlite3
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _results import revision

SRC = Path(__file__).resolve().parent.parent / "src"


def _children() -> dict[int, list[int]]:
    """Parent pid -> child pids of every process now running."""
    kids: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue  # the process ended while we looked
        # the command name (field 2) is in parentheses and may hold spaces: split after it
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        kids.setdefault(ppid, []).append(int(entry))
    return kids


def _rss_kb(pid: int) -> int:
    """Resident set size of one process in kB, 0 when it has gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def tree_rss_kb(root: int) -> tuple[int, int]:
    """(RSS of ``root`` and all its descendants, RSS of ``root`` alone), in kB."""
    kids = _children()
    total, stack = 0, [root]
    while stack:
        pid = stack.pop()
        total += _rss_kb(pid)
        stack.extend(kids.get(pid, []))
    return total, _rss_kb(root)


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S")


def run(log: Path, every: float, sweep_args: list[str]) -> int:
    log.parent.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(SRC), os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "gradband", "sweep", *sweep_args, "--quiet"]
    with open(f"{log}.log", "w") as out:
        out.write(f"start {_now()} {revision()} {' '.join(sweep_args)}\n")
    start = time.monotonic()
    with open(f"{log}.log", "a") as out:
        # its own process group, so that a Ctrl-C at the terminal reaches the sweep once, through us
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)

    def forward(signum: int, frame: object) -> None:
        proc.send_signal(signal.SIGINT)  # the sweep's own graceful stop

    signal.signal(signal.SIGINT, forward)
    with open(f"{log}.mem.txt", "w") as mem:
        while proc.poll() is None:
            total, driver = tree_rss_kb(proc.pid)
            mem.write(f"{datetime.datetime.now(datetime.UTC):%H:%M:%S} {total} {driver}\n")
            mem.flush()
            try:
                proc.wait(timeout=every)
            except subprocess.TimeoutExpired:
                pass
    wall = time.monotonic() - start
    with open(f"{log}.log", "a") as out:
        out.write(f"end {_now()} rc={proc.returncode} wall={wall:.0f}s\n")
    return proc.returncode


def summary(log: Path, run_dir: Path, window: int) -> None:
    lines = Path(f"{log}.log").read_text().splitlines()
    print(lines[0])
    print(lines[-1])
    wall = None
    if lines[-1].startswith("end "):  # wall from the two time stamps
        first, last = (datetime.datetime.fromisoformat(ln.split()[1]) for ln in (lines[0], lines[-1]))
        wall = (last - first).total_seconds()
    con = sqlite3.connect(f"file:{run_dir}/results.sqlite?mode=ro", uri=True)
    jobs = con.execute(
        "SELECT size, preset, count(*), sum(status = 'done'), sum(seconds) / sum(n_maps) FROM jobs "
        "GROUP BY size, preset ORDER BY size, preset"
    ).fetchall()
    done = sum(j[3] for j in jobs)
    agents = dict(
        ((s, p), (w, n))
        for s, p, w, n in con.execute(
            "SELECT j.size, j.preset, sum(a.well_trained), count(*) FROM agents a "
            "JOIN jobs j USING (job_id) GROUP BY j.size, j.preset"
        )
    )
    sweep_log = run_dir / "sweep.log"
    text = sweep_log.read_text().lower() if sweep_log.exists() else ""
    retries = sum(text.count(w) for w in ("retry", "resubmit"))
    if wall is not None:
        print(f"wall {wall / 60:.1f} min; {done} jobs done, {done / (wall / 60):.2f} jobs/min")
    print(f"jobs not done {sum(j[2] - j[3] for j in jobs)}; retries (sweep.log) {retries}")
    for size, preset, n, ok, per_map in jobs:
        w, a = agents.get((size, preset), (0, 0))
        print(f"  {size} {preset}: {ok}/{n} jobs, {per_map:.2f} job s/map, {w}/{a} agents well trained")
    rows = [ln.split() for ln in Path(f"{log}.mem.txt").read_text().splitlines()]
    rows = [r for r in rows if len(r) == 3][2:]  # the first minute: workers still starting
    if not rows:
        print("memory: too few samples")
        return
    tree = [int(r[1]) / 1e6 for r in rows]
    driver = [int(r[2]) / 1e3 for r in rows]
    third = max(1, len(tree) // 3)
    print(
        f"process tree RSS GB: median {statistics.median(tree):.2f} ({min(tree):.2f}-{max(tree):.2f}, "
        f"{len(tree)} samples); first / last third {statistics.mean(tree[:third]):.3f} / "
        f"{statistics.mean(tree[-third:]):.3f}"
    )
    wins = [statistics.mean(tree[i : i + window]) for i in range(0, len(tree), window)]
    print(f"per {window}-sample window: " + " ".join(f"{w:.2f}" for w in wins))
    print(f"driver RSS MB: {min(driver):.0f}-{max(driver):.0f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run `gradband sweep ARGS` and sample its memory")
    r.add_argument("--log", type=Path, required=True, help="prefix of the .log and .mem.txt files")
    r.add_argument("--every", type=float, default=30.0, help="seconds between memory samples")
    r.add_argument("sweep_args", nargs=argparse.REMAINDER, help="-- then the sweep's arguments")
    s = sub.add_parser("summary", help="print a watched piece's figures")
    s.add_argument("--log", type=Path, required=True, help="the prefix given to `run`")
    s.add_argument("--window", type=int, default=15, help="samples per memory window")
    s.add_argument("run_dir", type=Path, help="the sweep's --out directory")
    args = p.parse_args()
    if args.cmd == "run":
        sweep_args = args.sweep_args[1:] if args.sweep_args[:1] == ["--"] else args.sweep_args
        sys.exit(run(args.log, args.every, sweep_args))
    summary(args.log, args.run_dir, args.window)


if __name__ == "__main__":
    main()
