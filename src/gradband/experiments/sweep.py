"""Run a sweep: every job of a :class:`~gradband.experiments.sweep_config.SweepConfig`, in parallel,
resumable, with one result database.

:func:`run_sweep` lays out a run directory::

    RUN_DIR/config.toml       the configuration (also in the database, table runs)
    RUN_DIR/results.sqlite    every job's rows (gradband.experiments.store), written by this process only
    RUN_DIR/sweep.log         what happened: jobs done, retries, failures with tracebacks
    RUN_DIR/.lock             while a sweep runs: its lock, holding its process id

and runs the jobs (:func:`~gradband.experiments.sweep_config.expand_jobs`) with a backend:

- ``local``: ``workers`` worker processes (``spawn``), each running one job at a time with one
  torch thread. A worker that dies (killed, out of memory) has its job rerun on a fresh process,
  up to ``max_retries`` times; the other workers carry on.
- ``ray``: one Ray task per job (``pip install 'gradband[ray]'``). ``ray_address`` (else
  ``RAY_ADDRESS``) names the cluster to join (``auto``: the one running here; ``host:port``;
  ``ray://...``); without one the sweep starts its own local Ray instance of ``workers`` CPUs,
  even where a cluster (or the stale address file of one) is on this machine -- ours: a bare
  ``ray.init()`` would join it. Ray is connected before the run directory is touched, so a
  cluster that does not answer is one line and leaves the directory absent or as it was. A
  task whose worker died is resubmitted up to ``max_retries`` times, each retry logged in
  sweep.log. Every node needs gradband (and the map files, at the same paths) installed.

Either way each job returns its rows to this process (the driver), which writes them to the
store in ONE transaction as the job finishes; a SIGKILL loses at most the jobs that were running.
With ``resume=True`` the jobs already done are skipped (the saved configuration must equal the
given one, except ``[execution]``).

A job that raises is logged (with its traceback) in sweep.log and recorded as ``failed`` in the
``jobs`` table, none of its rows kept; the sweep goes on, and a resume reruns it. SIGINT /
SIGTERM: no new job starts, the running ones finish and are written, and :func:`run_sweep`
returns; a second signal abandons the running jobs (their workers are killed; a resume reruns
them). :func:`sweep_summary` then says how many jobs are done, failed and pending.

One sweep at a time per run directory: :func:`run_sweep` takes an exclusive, non-blocking OS
lock (``fcntl.flock``) on ``RUN_DIR/.lock`` before it reads or writes anything there and holds
it for the sweep's whole life (the file holds the holder's process id; it is removed at the
end, and the lock dies with its process, so a killed sweep leaves no stale lock). A second
sweep on the same directory, resuming or not, is refused with one line naming the holder's pid.
Before any job starts the run directory is made (or found) writable and its store opened; a
failure there (a read-only directory or database, a full disk: :class:`~gradband.experiments.store.StoreError`)
is one line, and a new run leaves nothing behind. A run directory deleted or moved while the
sweep runs stops it at the next job that ends (:class:`SweepError`).
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import errno
import fcntl
import importlib
import importlib.util
import json
import logging
import math
import multiprocessing as mp
import multiprocessing.connection
import os
import pickle
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from gradband.atomic import atomic_write_text
from gradband.errors import ConfigError, GradbandError
from gradband.experiments.store import ResultStore, StoreError, code_revision
from gradband.experiments.sweep_config import (
    Execution,
    JobSpec,
    SweepConfig,
    config_diff,
    config_from_dict,
    config_value,
    expand_jobs,
    format_density,
    parse_sweep_toml,
    to_toml,
)
from gradband.progress import ProgressBar
from gradband.progress import write as write_progress_line

__all__ = ["DEFAULT_JOB_FN", "SweepError", "SweepSummary", "check_map_streams", "run_sweep", "sweep_summary"]

log = logging.getLogger("gradband.experiments.sweep")

#: The per-job function a sweep runs unless told otherwise (imported by the workers only).
DEFAULT_JOB_FN = "gradband.experiments.pipeline:run_job"

#: Environment variables that cap the thread pools of torch / BLAS in the workers.
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")

CONFIG_FILE = "config.toml"
DB_FILE = "results.sqlite"
LOG_FILE = "sweep.log"
LOCK_FILE = ".lock"

JobFn = Callable[[JobSpec, SweepConfig], Mapping[str, Any]]
#: What a worker returns: ("ok", tables, seconds) | ("error", traceback, seconds) | ("fatal", traceback, 0).
Outcome = tuple[str, Any, float]


class SweepError(GradbandError):
    """A sweep cannot start or go on (run directory, resume, backend, job function)."""


@dataclass(frozen=True)
class SweepSummary:
    """Where a run directory stands."""

    total: int
    """Jobs of the sweep."""
    done: int
    """Jobs whose rows are in the store."""
    failed: int
    """Jobs that raised (their last attempt); a resume reruns them."""

    @property
    def pending(self) -> int:
        """Jobs neither done nor failed (not run yet, or interrupted)."""
        return self.total - self.done - self.failed


# ---------------------------------------------------------------------------------------------
# Running one job (in a worker: a local process or a Ray task)
# ---------------------------------------------------------------------------------------------
_resolved: dict[str, JobFn] = {}


def _resolve(ref: str | JobFn) -> JobFn:
    """``"module:qualname"`` -> the function (cached per process); a callable as is."""
    if not isinstance(ref, str):
        return ref
    fn = _resolved.get(ref)
    if fn is None:
        module, _, qualname = ref.partition(":")
        obj: Any = importlib.import_module(module)
        for part in qualname.split("."):
            obj = getattr(obj, part)
        fn = _resolved[ref] = obj
    return fn


def _limit_threads() -> None:
    """One thread for torch and BLAS in this process (the workers share the machine's cores)."""
    for var in THREAD_VARS:
        os.environ[var] = "1"
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _plain_tables(tables: Any) -> dict[str, list[dict[str, Any]]]:
    """The job's result as ``{table: [row dict, ...]}`` (generators materialised, to pickle)."""
    if not isinstance(tables, Mapping):
        raise TypeError(f"the job function returned {type(tables).__name__}, expected a dict table -> rows")
    out: dict[str, list[dict[str, Any]]] = {}
    for name, rows in tables.items():
        out[str(name)] = [dict(row) for row in rows]
    return out


def _execute_job(job: JobSpec, config: SweepConfig, fn_ref: str | JobFn) -> Outcome:
    """Run one job; never raises for the job's own errors (they come back as "error")."""
    _limit_threads()
    try:
        fn = _resolve(fn_ref)
    except Exception:
        return ("fatal", f"cannot load the job function {fn_ref!r}:\n{traceback.format_exc()}", 0.0)
    _limit_threads()  # the function's module may have imported torch
    start = time.perf_counter()
    try:
        tables = _plain_tables(fn(job, config))
    except Exception:
        return ("error", traceback.format_exc(), time.perf_counter() - start)
    return ("ok", tables, time.perf_counter() - start)


def _watch_parent(parent_pid: int) -> None:
    """Exit when the driver is gone (killed): an orphan must not compute on for nothing."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent_pid:
            os._exit(1)


def _worker_main(conn: mp.connection.Connection, fn_ref: str | JobFn, parent_pid: int) -> None:
    """A local worker process: receive (job, config), send back the outcome, until None."""
    # Signals are the driver's business: it decides to let running jobs finish, or kills us.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    for var in THREAD_VARS:
        os.environ[var] = "1"
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        job, config = msg
        outcome = _execute_job(job, config, fn_ref)
        try:
            conn.send(outcome)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            conn.send(("error", f"cannot send the job's rows back: {exc!r}", outcome[2]))
        except (BrokenPipeError, OSError):
            return


def _ray_task(job: JobSpec, config: SweepConfig, fn_ref: str | JobFn) -> Outcome:
    """The Ray task of one job (module level, so that Ray workers import it)."""
    return _execute_job(job, config, fn_ref)


# ---------------------------------------------------------------------------------------------
# Stop requests (SIGINT / SIGTERM)
# ---------------------------------------------------------------------------------------------
class _Stop:
    """First signal: ``requested`` (no new jobs); second: ``abandon`` (kill running jobs)."""

    def __init__(self) -> None:
        self.requested = False
        self.abandon = False
        self.signum: int | None = None
        self._announced = 0

    def handler(self, signum: int, frame: FrameType | None) -> None:
        if self.requested:
            self.abandon = True
        else:
            self.requested = True
            self.signum = signum

    def announce(self, running: int, progress: _Progress) -> None:
        """Log (once per state) that a stop was requested."""
        state = 2 if self.abandon else 1 if self.requested else 0
        if state <= self._announced:
            return
        self._announced = state
        name = signal.Signals(self.signum).name if self.signum else "signal"
        if state == 1:
            msg = f"{name}: starting no new job; waiting for {running} running job(s) (signal again to abandon them)"
        else:
            msg = f"second signal: abandoning {running} running job(s); a resume reruns them"
        log.warning(msg)
        progress.write(f"gradband sweep: {msg}")


@contextmanager
def _signals(stop: _Stop) -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, stop.handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


# ---------------------------------------------------------------------------------------------
# Progress (tqdm on stderr): overall jobs, maps per size, time share of the pipeline's stages
# ---------------------------------------------------------------------------------------------
class _Progress:
    """The sweep's bars (:class:`gradband.progress.ProgressBar`): jobs overall (maps per second,
    failures, time share of each stage) and maps done per size."""

    def __init__(self, jobs: Sequence[JobSpec], done: set[str], enabled: bool) -> None:
        self.enabled = enabled
        self.start = time.monotonic()
        self.maps_now = 0
        self.failed = 0
        self.stage_seconds: dict[str, float] = collections.defaultdict(float)
        groups: dict[int, list[JobSpec]] = {}
        for job in jobs:
            groups.setdefault(job.size, []).append(job)
        self.overall = ProgressBar(
            len(jobs), initial=sum(j.job_id in done for j in jobs), desc="jobs", unit="job", position=0, enabled=enabled
        )
        self.bars = {}
        for pos, (size, group) in enumerate(groups.items(), start=1):
            self.bars[size] = ProgressBar(
                sum(len(j.map_indices) for j in group),
                initial=sum(len(j.map_indices) for j in group if j.job_id in done),
                desc=f"  {size} x {size}" if size else "  map files",
                unit="map",
                position=pos,
                enabled=enabled,
            )

    def update(self, job: JobSpec, ok: bool, tables: Mapping[str, Any] | None) -> None:
        n = len(job.map_indices)
        self.maps_now += n
        self.failed += not ok
        for row in (tables or {}).get("timings", ()):
            seconds = row.get("seconds")
            if isinstance(seconds, (int, float)) and math.isfinite(seconds):
                self.stage_seconds[str(row.get("stage"))] += float(seconds)
        self.bars[job.size].advance(n)
        elapsed = max(time.monotonic() - self.start, 1e-9)
        parts = [f"{self.maps_now / elapsed:.2f} maps/s"]
        if self.failed:
            parts.append(f"{self.failed} failed")
        total = sum(self.stage_seconds.values())
        if total > 0:
            parts.append(
                " ".join(
                    f"{s} {100 * v / total:.0f}%" for s, v in sorted(self.stage_seconds.items(), key=lambda kv: -kv[1])
                )
            )
        self.overall.set_postfix(", ".join(parts))
        self.overall.advance(1)

    def write(self, message: str) -> None:
        """A line on stderr, above the bars (printed with or without them)."""
        write_progress_line(message, self.enabled)

    def close(self) -> None:
        for bar in (*self.bars.values(), self.overall):
            bar.close()


# ---------------------------------------------------------------------------------------------
# Backends
# ---------------------------------------------------------------------------------------------
Sink = Callable[[JobSpec, Outcome], None]


class _Fatal(Exception):
    """A worker cannot run any job (the job function does not load)."""


class _LocalWorker:
    def __init__(self, ctx: Any, fn_ref: str | JobFn, index: int) -> None:
        parent_conn, child_conn = ctx.Pipe(duplex=True)
        self.process = ctx.Process(
            target=_worker_main,
            args=(child_conn, fn_ref, os.getpid()),
            name=f"gradband-sweep-worker-{index}",
        )
        self.process.start()
        child_conn.close()
        self.conn: mp.connection.Connection = parent_conn
        self.job: JobSpec | None = None

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()

    def close(self, timeout: float = 5.0) -> None:
        if self.process.is_alive() and self.job is None:
            try:
                self.conn.send(None)
            except OSError:
                pass
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout)
        self.conn.close()


def _run_local(
    pending: Sequence[JobSpec], config: SweepConfig, fn_ref: str | JobFn, sink: Sink, stop: _Stop, progress: _Progress
) -> None:
    ctx = mp.get_context("spawn")
    n_workers = max(1, min(config.execution.workers, len(pending)))
    queue = collections.deque(pending)
    deaths: collections.Counter[str] = collections.Counter()
    workers: list[_LocalWorker] = []
    started = 0

    def died(worker: _LocalWorker) -> None:
        job = worker.job
        assert job is not None
        worker.job = None
        worker.process.join(5.0)  # reap it: its exit code tells how it died
        code = worker.process.exitcode
        worker.close(timeout=1.0)
        workers.remove(worker)
        deaths[job.job_id] += 1
        if deaths[job.job_id] <= config.execution.max_retries:
            log.warning(
                "job %s: worker process died (exit code %s); rerunning it (%d of %d)",
                job.job_id,
                code,
                deaths[job.job_id],
                config.execution.max_retries,
            )
            queue.appendleft(job)
        else:
            sink(job, ("error", f"worker process died (exit code {code}) {deaths[job.job_id]} time(s)", math.nan))

    try:
        while True:
            running = sum(w.job is not None for w in workers)
            stop.announce(running, progress)
            if stop.abandon:
                break
            if not stop.requested:
                while queue and len(workers) < n_workers:
                    workers.append(_LocalWorker(ctx, fn_ref, started))
                    started += 1
                for w in workers:
                    if queue and w.job is None:
                        w.job = queue.popleft()
                        try:
                            w.conn.send((w.job, config))
                        except OSError:
                            died(w)
                            break
            busy = [w for w in workers if w.job is not None]
            if not busy:
                if not queue or stop.requested:
                    break
                continue
            waitables: list[Any] = [w.conn for w in busy] + [w.process.sentinel for w in busy]
            ready = set(mp.connection.wait(waitables, timeout=0.25))
            for w in busy:
                if w.conn in ready:
                    try:
                        outcome: Outcome = w.conn.recv()
                    except (EOFError, OSError):
                        died(w)
                        continue
                    job, w.job = w.job, None
                    assert job is not None
                    if outcome[0] == "fatal":
                        raise _Fatal(outcome[1])
                    sink(job, outcome)
                elif w.process.sentinel in ready:
                    died(w)
    finally:
        for w in workers:
            if w.job is not None:
                w.kill()
        for w in workers:
            w.close()


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SweepError("the ray backend needs Ray: pip install 'gradband[ray]'") from None
    return ray


#: Ray's word for "start a new local instance, even if a cluster runs on this machine".
RAY_LOCAL = "local"


def _ray_target(ex: Execution) -> str:
    """The address to give ``ray.init``: ``ray_address``, else ``RAY_ADDRESS``, else
    :data:`RAY_LOCAL`.

    Ours, not Ray's default: a bare ``ray.init()`` connects to the cluster named by Ray's file
    of the last ``ray start`` on this machine (``$RAY_TMPDIR/ray/ray_current_cluster``), even a
    stale one, and refuses ``num_cpus`` there ("When connecting to an existing cluster, num_cpus
    ... must not be provided"). Without an address a sweep starts its own local instance of
    ``workers`` CPUs instead; ``auto`` joins the running cluster (Ray's meaning)."""
    return ex.ray_address or os.environ.get("RAY_ADDRESS") or RAY_LOCAL


def _probe_ray(ray: Any, address: str) -> None:
    """Raise SweepError unless something listens at the GCS address ``address`` resolves to
    (``auto``, ``host:port``): ``ray.init`` waits minutes on a dead address (a stale address
    file, a cluster that was stopped) before it fails. ``ray://`` (Ray Client) has its own
    timeout and is not probed."""
    import socket

    if address.startswith("ray://"):
        return
    # Ray's private API, on purpose: Ray has no public function that resolves ``auto`` (the
    # RAY_ADDRESS variable, then the address file of the newest local cluster) without connecting,
    # and copying that resolution would drift from Ray's. Only this pre-flight probe uses it: if
    # Ray moves or changes it, the probe is skipped and ray.init resolves the address itself.
    try:
        from ray._private.services import canonicalize_bootstrap_address
    except ImportError:  # another Ray layout: ray.init resolves it (and waits on a dead one)
        return
    try:
        resolved = canonicalize_bootstrap_address(address)
    except (OSError, ValueError) as exc:  # ConnectionError (no cluster found) is an OSError
        raise SweepError(f"Ray address {address!r}: {_first_line(exc)}") from None
    if resolved is None:
        return
    host, _, port = resolved.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=5.0):
            pass
    except (OSError, ValueError) as exc:
        origin = "" if resolved == address else f" (resolved to {resolved})"
        reason = getattr(exc, "strerror", None) or _first_line(exc)
        raise SweepError(
            f"Ray address {address!r}{origin}: no Ray cluster answers there ({reason}); "
            "start one (ray start --head), or leave --address out to run a local Ray instance"
        ) from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@contextmanager
def _ray_session(ex: Execution) -> Iterator[None]:
    """Connect to Ray for the sweep (before its run directory is touched, so that a failure
    leaves it as it was), and disconnect at the end. An existing connection of this process
    (``ray.is_initialized()``) is used as is and left open."""
    ray = _import_ray()
    if ray.is_initialized():
        yield
        return
    address = _ray_target(ex)
    local = address == RAY_LOCAL
    if not local:
        _probe_ray(ray, address)
    # num_cpus only for a local instance: a running cluster has its own size (Ray refuses it there).
    sizing = {"num_cpus": ex.workers} if local else {}
    try:
        ray.init(address=address, include_dashboard=False, logging_level=logging.WARNING, **sizing)
    except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError, ... here
        with contextlib.suppress(Exception):
            ray.shutdown()
        raise SweepError(f"Ray address {address!r}: cannot connect: {_first_line(exc)}") from None
    try:
        yield
    finally:
        ray.shutdown()


def _ray_lost(ray: Any, exc: BaseException) -> bool:
    """Whether a Ray error means the task's worker or node went away (not that the job raised)."""
    return not isinstance(exc, (ray.exceptions.RayTaskError, ray.exceptions.TaskCancelledError))


def _run_ray(
    pending: Sequence[JobSpec], config: SweepConfig, fn_ref: str | JobFn, sink: Sink, stop: _Stop, progress: _Progress
) -> None:
    """One Ray task per job, on the connection :func:`_ray_session` opened. A task whose worker
    (or node) died is resubmitted by this driver up to ``max_retries`` times, each retry logged
    in sweep.log like the local backend's (Ray's own ``max_retries`` would retry it silently)."""
    ray = _import_ray()
    ex = config.execution
    task = ray.remote(num_cpus=1, max_retries=0, retry_exceptions=False)(_ray_task)
    cpus = int(ray.cluster_resources().get("CPU", 0))
    window = max(ex.workers, cpus)
    log.info(
        "ray: cluster at %s, %d CPU(s), %d task(s) in flight at most",
        ray.get_runtime_context().gcs_address,
        cpus,
        window,
    )
    queue = collections.deque(pending)
    in_flight: dict[Any, JobSpec] = {}
    lost: collections.Counter[str] = collections.Counter()
    while True:
        stop.announce(len(in_flight), progress)
        if stop.abandon:
            for ref in in_flight:
                ray.cancel(ref, force=True)
            break
        while queue and not stop.requested and len(in_flight) < window:
            job = queue.popleft()
            in_flight[task.remote(job, config, fn_ref)] = job
        if not in_flight:
            break
        ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=0.25)
        for ref in ready:
            job = in_flight.pop(ref)
            try:
                outcome: Outcome = ray.get(ref)
            except ray.exceptions.RayError as exc:
                reason = f"{type(exc).__name__}: {_first_line(exc)}"
                if _ray_lost(ray, exc) and lost[job.job_id] < ex.max_retries:
                    lost[job.job_id] += 1
                    log.warning(
                        "job %s: Ray task lost its worker (%s); rerunning it (%d of %d)",
                        job.job_id,
                        reason,
                        lost[job.job_id],
                        ex.max_retries,
                    )
                    queue.appendleft(job)
                    continue
                outcome = ("error", f"Ray task failed after {lost[job.job_id]} retry(ies): {reason}\n{exc}", math.nan)
            if outcome[0] == "fatal":
                for other in in_flight:
                    ray.cancel(other, force=True)
                raise _Fatal(outcome[1])
            sink(job, outcome)


_BACKENDS = {"local": _run_local, "ray": _run_ray}


# ---------------------------------------------------------------------------------------------
# Run directory
# ---------------------------------------------------------------------------------------------
def _job_fn_ref(job_fn: JobFn | str | None) -> str | JobFn:
    """What the workers get: ``"module:qualname"`` where the function is importable by name,
    else the (picklable) function itself. Checked before any work starts."""
    if job_fn is None:
        job_fn = DEFAULT_JOB_FN
    if isinstance(job_fn, str):
        module, sep, qualname = job_fn.partition(":")
        if not sep or not module or not qualname:
            raise SweepError(f"job function {job_fn!r}: expected MODULE:FUNCTION")
        try:
            found = importlib.util.find_spec(module)
        except (ImportError, ValueError):
            found = None
        if found is None:
            raise SweepError(f"job function {job_fn!r}: no module named {module!r}")
        return job_fn
    if not callable(job_fn):
        raise SweepError(f"job_fn must be callable, got {job_fn!r}")
    module = getattr(job_fn, "__module__", None)
    qualname = getattr(job_fn, "__qualname__", "")
    if module and module != "__main__" and "<" not in qualname:
        ref = f"{module}:{qualname}"
        try:
            if _resolve(ref) is job_fn:
                return ref
        except Exception:
            pass
    try:
        pickle.dumps(job_fn)
    except Exception:
        raise SweepError(f"job_fn {job_fn!r} cannot be sent to worker processes: use a module-level function") from None
    return job_fn


class _RunLock:
    """The lock of a run directory (module docstring): ``fcntl.flock`` on ``RUN_DIR/.lock``,
    exclusive and non-blocking, the holder's pid written in the file."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.path = out / LOCK_FILE
        self.fd = -1

    def _open(self) -> int:
        flags = os.O_RDWR | os.O_CLOEXEC | getattr(os, "O_NOFOLLOW", 0)
        try:
            try:
                return os.open(self.path, flags | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                return os.open(self.path, flags)
        except FileNotFoundError:
            return -1  # removed in between by the sweep that held it: try again
        except OSError as exc:
            raise SweepError(
                f"{self.out}: the run directory is not writable (cannot create {LOCK_FILE}: {exc.strerror})"
            ) from None

    def _holder(self, fd: int) -> str:
        try:
            text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        except OSError:
            text = ""
        return f"pid {text}" if text.isdigit() else "pid unknown"

    def acquire(self) -> None:
        """Take the lock, or raise SweepError naming the holder's pid."""
        for _ in range(100):
            fd = self._open()
            if fd < 0:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as exc:
                holder = self._holder(fd) if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN) else ""
                os.close(fd)
                if holder:
                    raise SweepError(
                        f"{self.out}: another sweep ({holder}) is running in this run directory; "
                        "wait for it to end, or stop it"
                    ) from None
                raise SweepError(f"{self.out}: cannot lock the run directory ({exc.strerror})") from None
            try:  # the holder before us may have removed the file it locked: ours must be the one there
                same = os.path.samestat(os.lstat(self.path), os.fstat(fd))
            except OSError:
                same = False
            if not same:
                os.close(fd)
                continue
            try:
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
            except OSError as exc:
                self.fd = fd
                self.release()
                raise SweepError(
                    f"{self.out}: the run directory is not writable (cannot write {LOCK_FILE}: {exc.strerror})"
                ) from None
            self.fd = fd
            return
        raise SweepError(f"{self.out}: cannot lock the run directory (its {LOCK_FILE} keeps changing)")

    def release(self) -> None:
        """Remove the lock file and let go of the lock (idempotent)."""
        if self.fd < 0:
            return
        try:
            if os.path.samestat(os.lstat(self.path), os.fstat(self.fd)):
                os.unlink(self.path)
        except OSError:  # the directory is gone, or read-only now: the lock dies with the fd anyway
            pass
        os.close(self.fd)
        self.fd = -1


def _make_run_dir(out: Path) -> Path | None:
    """Create ``out`` (and its missing parents) unless it is a directory already; returns the
    topmost directory created (None: none). OS errors become one-line SweepErrors."""
    if out.exists() and not out.is_dir():
        raise SweepError(f"{out}: exists and is not a directory")
    if out.is_dir():
        return None
    top = out
    while not top.parent.exists() and top.parent != top:
        top = top.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"{out}: cannot create the run directory ({exc.strerror})") from None
    return top


def _remove_made_dirs(out: Path, top: Path | None) -> None:
    """Remove the directories :func:`_make_run_dir` made, from ``out`` up to ``top``, if empty."""
    if top is None:
        return
    current = out
    while True:
        try:
            current.rmdir()
        except OSError:
            return
        if current == top or current.parent == current:
            return
        current = current.parent


#: Files a new run writes before its first job; removed again when setting it up fails.
_NEW_RUN_FILES = (DB_FILE, DB_FILE + "-wal", DB_FILE + "-shm", DB_FILE + "-journal", CONFIG_FILE)


def _manifest(jobs: Sequence[JobSpec]) -> str:
    return json.dumps([dataclasses.asdict(j) for j in jobs], separators=(",", ":"))


def _write_atomic(path: Path, text: str) -> None:
    atomic_write_text(path, text)


def _open_run(out: Path, config: SweepConfig, jobs: Sequence[JobSpec], resume: bool) -> ResultStore:
    """Create (or, resuming, check) the run directory and open its store."""
    from gradband._version import __version__

    try:
        non_empty = any(p.name != LOCK_FILE for p in out.iterdir())
    except OSError as exc:
        raise SweepError(f"{out}: cannot read the run directory ({exc.strerror})") from None
    db = out / DB_FILE
    manifest = _manifest(jobs)
    if non_empty and not resume:
        raise SweepError(
            f"{out}: run directory is not empty; pass --resume to continue that run, or choose another --out"
        )
    if non_empty:  # resume
        if not db.is_file():
            raise SweepError(f"{out}: cannot resume: not a sweep run directory (no {DB_FILE})")
        store = ResultStore(db)
        try:
            info = store.run_info()
            if "config" in info:
                origin = f"{db} (saved configuration)"
                saved = config_from_dict(parse_sweep_toml(info["config"], origin), origin=origin)
                key = config_diff(saved, config)
                if key is not None:
                    raise SweepError(
                        f"{out}: cannot resume: the configuration differs from the saved run at key "
                        f"'{key}' (saved {config_value(saved, key)!r}, given {config_value(config, key)!r})"
                    )
                if info.get("jobs") != manifest:
                    raise SweepError(
                        f"{out}: cannot resume: the job list differs from the saved run "
                        "(have the map files changed, or moved?)"
                    )
                store.set_run_info({"resumed": _now(), "resumed_revision": code_revision()})
                return store
        except BaseException:
            store.close()
            raise
    else:
        try:
            store = ResultStore(db)
        except BaseException:
            _remove_new_run(out)
            raise
    text = to_toml(config)
    try:
        try:
            _write_atomic(out / CONFIG_FILE, text)
        except OSError as exc:
            raise SweepError(f"{out / CONFIG_FILE}: cannot write the configuration ({exc.strerror})") from None
        store.set_run_info(
            {"config": text, "version": __version__, "revision": code_revision(), "created": _now(), "jobs": manifest}
        )
    except BaseException:
        store.close()
        if not non_empty:  # a new run leaves nothing behind
            _remove_new_run(out)
        raise
    return store


def _remove_new_run(out: Path) -> None:
    """Remove the files a new run wrote before its first job (setting it up failed)."""
    for name in _NEW_RUN_FILES:
        try:
            (out / name).unlink(missing_ok=True)
        except OSError:
            pass


def _now() -> str:
    import datetime as dt

    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


@contextmanager
def _file_log(path: Path) -> Iterator[None]:
    """Send ``gradband.experiments.sweep`` records (INFO and up) to ``path`` for the duration."""
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
    old_level = log.level
    log.addHandler(handler)
    if log.getEffectiveLevel() > logging.INFO:
        log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(old_level)
        handler.close()


# ---------------------------------------------------------------------------------------------
# Entry points
# ---------------------------------------------------------------------------------------------
def check_map_streams(jobs: Sequence[JobSpec]) -> None:
    """Refuse, before any job starts, a random-map stream ``(size, density, seed)`` whose first
    map cannot be generated (``densities = [0.95]``: no solvable map in
    :data:`gradband.world.maps.MAX_GENERATION_TRIES` draws), which every job of that stream would
    fail on. The first map of each stream is drawn as the jobs draw it
    (:func:`gradband.world.maps.stream_map`; milliseconds at the paper's sizes). A stream whose
    first map is solvable but a later one is not is left to its job (it fails, and says so)."""
    from gradband.errors import MapError
    from gradband.world.maps import stream_map

    first: dict[tuple[int, float, int], int] = {}
    for job in jobs:
        if job.size and job.map_indices:
            key, index = (job.size, job.density, job.seed), min(job.map_indices)
            first[key] = min(first.get(key, index), index)
    for (size, density, seed), index in sorted(first.items()):
        try:
            stream_map(size, index, density=density, seed=seed)
        except MapError as exc:
            raise ConfigError(
                f"sizes {size}, densities {format_density(density)}, seeds {seed}: map {index} of the stream "
                f"cannot be generated ({exc}); every job of it would fail"
            ) from None


def run_sweep(
    config: SweepConfig,
    out_dir: str | os.PathLike[str],
    *,
    resume: bool = False,
    job_fn: JobFn | str | None = None,
    progress: bool = True,
    on_job: Callable[[JobSpec, bool, Mapping[str, Any] | None], None] | None = None,
) -> Path:
    """Run (or, with ``resume``, continue) the sweep ``config`` into ``out_dir``; returns it.

    ``job_fn(job, config) -> {table: [row, ...]}`` runs one job in a worker (default
    :data:`DEFAULT_JOB_FN`, ``gradband.experiments.pipeline.run_job``, imported by the workers only); it must
    be a module-level function (or ``"module:function"``). Everything that can be checked --
    the job function, the backend, the job list (map files) and the run directory -- is checked
    before any job starts; a bad one raises :class:`SweepError` / ConfigError and a new run
    directory is not created. Returns when every job ran, or after a stop signal once the
    running jobs are written (see :func:`sweep_summary`).

    ``on_job(job, ok, tables)`` (ours; ``gradband sweep --tensorboard``) is called in this
    process after each job is recorded: ``ok`` and its rows when it is done, ``False, None``
    when it failed.
    """
    if not isinstance(config, SweepConfig):
        raise TypeError(f"config must be a SweepConfig, got {type(config).__name__}")
    out = Path(out_dir)
    fn_ref = _job_fn_ref(job_fn)
    backend = _BACKENDS[config.execution.backend]
    if config.execution.backend == "ray":
        _import_ray()
    jobs = expand_jobs(config)
    if not jobs:
        raise ConfigError("the configuration gives no jobs")
    check_map_streams(jobs)
    if config.agents:  # every given agent loads, on every map shape, with a critic: before any work
        from gradband.experiments.pipeline import check_given_agents

        check_given_agents(config, jobs)
    with contextlib.ExitStack() as session:
        if config.execution.backend == "ray":
            session.enter_context(_ray_session(config.execution))  # before the run directory is touched
        made = _make_run_dir(out)
        lock = _RunLock(out)
        try:
            lock.acquire()
            store = _open_run(out, config, jobs, resume)
        except BaseException:
            lock.release()
            _remove_made_dirs(out, made)
            raise
        _run_locked(out, store, lock, config, jobs, fn_ref, backend, progress, on_job)
    return out


def _run_locked(
    out: Path,
    store: ResultStore,
    lock: _RunLock,
    config: SweepConfig,
    jobs: Sequence[JobSpec],
    fn_ref: str | JobFn,
    backend: Callable[..., None],
    progress: bool,
    on_job: Callable[[JobSpec, bool, Mapping[str, Any] | None], None] | None = None,
) -> None:
    """Run the jobs into the opened store, then close it and release the lock."""
    try:
        with contextlib.ExitStack() as stack:
            try:
                stack.enter_context(_file_log(out / LOG_FILE))
            except OSError as exc:
                raise SweepError(f"{out / LOG_FILE}: cannot write the sweep's log ({exc.strerror})") from None
            _drive(store, config, jobs, fn_ref, backend, progress, on_job)
    finally:
        store.close()
        lock.release()


def _drive(
    store: ResultStore,
    config: SweepConfig,
    jobs: Sequence[JobSpec],
    fn_ref: str | JobFn,
    backend: Callable[..., None],
    show: bool,
    on_job: Callable[[JobSpec, bool, Mapping[str, Any] | None], None] | None = None,
) -> None:
    done = store.done_jobs()
    pending = [j for j in jobs if j.job_id not in done]
    ex = config.execution
    identity = os.stat(store.path)

    def check_run_dir() -> None:
        """Stop when the database is no longer at its path (the run directory deleted or moved):
        SQLite would go on writing to the deleted file, and every result would be lost."""
        try:
            same = os.path.samestat(os.stat(store.path), identity)
        except OSError:
            same = False
        if not same:
            raise SweepError(
                f"{store.path.parent}: the run directory was deleted or moved during the sweep "
                f"({DB_FILE} is gone); stopping"
            )

    log.info(
        "sweep %s: %d job(s), %d done, %d to run; backend %s, %d worker(s), job function %s",
        store.path.parent,
        len(jobs),
        len(jobs) - len(pending),
        len(pending),
        ex.backend,
        ex.workers,
        fn_ref if isinstance(fn_ref, str) else repr(fn_ref),
    )
    stop = _Stop()
    progress = _Progress(jobs, done, show)
    counts = collections.Counter[str]()

    def sink(job: JobSpec, outcome: Outcome) -> None:
        check_run_dir()
        status, payload, seconds = outcome
        if status == "ok":
            try:
                rows = store.write_job(job, seconds, payload)
            except ValueError as exc:
                status, payload = "error", f"the job's rows were refused by the store: {exc}"
            else:
                counts["done"] += 1
                log.info(
                    "job %s done in %.1f s (%s)",
                    job.job_id,
                    seconds,
                    ", ".join(f"{t} {n}" for t, n in rows.items()) or "no rows",
                )
                progress.update(job, True, payload)
                if on_job is not None:
                    on_job(job, True, payload)
                return
        counts["failed"] += 1
        store.mark_failed(job, seconds, payload)
        last = payload.strip().splitlines()[-1] if payload.strip() else "unknown error"
        after = f" after {seconds:.1f} s" if math.isfinite(seconds) else ""
        log.error("job %s failed%s: %s", job.job_id, after, payload.rstrip())
        progress.write(f"gradband sweep: job {job.job_id} failed: {last} (traceback in {LOG_FILE})")
        progress.update(job, False, None)
        if on_job is not None:
            on_job(job, False, None)

    try:
        with _signals(stop):
            try:
                backend(pending, config, fn_ref, sink, stop, progress)
            except _Fatal as exc:
                log.error("%s", exc)
                last = str(exc).strip().splitlines()[-1]
                raise SweepError(f"the job function does not load in the workers: {last} (see {LOG_FILE})") from None
    finally:
        progress.close()
        left = len(pending) - counts["done"] - counts["failed"]
        log.info(
            "sweep %s: %d job(s) done, %d failed, %d not run%s",
            "stopped" if stop.requested or left else "finished",
            counts["done"],
            counts["failed"],
            left,
            "; rerun with --resume to finish" if left or counts["failed"] else "",
        )


def sweep_summary(out_dir: str | os.PathLike[str]) -> SweepSummary:
    """Counts of the jobs of a run directory: total, done, failed (and pending)."""
    db = Path(out_dir) / DB_FILE
    if not db.is_file():
        raise SweepError(f"{out_dir}: not a sweep run directory (no {DB_FILE})")
    with ResultStore(db) as store:
        info = store.run_info()
        status = store.job_status()
    try:
        total = len(json.loads(info["jobs"])) if "jobs" in info else len(status)
    except (ValueError, TypeError):
        raise StoreError(f"{db}: the run's job list is not valid JSON") from None
    values = list(status.values())
    return SweepSummary(total=total, done=values.count("done"), failed=values.count("failed"))
