"""Run ``gradband``'s ``main()`` on several argument lists in ONE subprocess under an
address-space limit (``RLIMIT_AS``), so a case that allocates without bound fails with a
MemoryError inside the limit instead of eating the machine. A control allocation of the whole
limit proves the limit is in force. Shared by the hostile-input tests."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gradband

TESTS = Path(__file__).resolve().parent


def subprocess_env(**extra: str) -> dict[str, str]:
    """The environment of a child process: this checkout's ``src`` and ``tests`` first on the path,
    one thread per numeric library, matplotlib without a display, plus ``extra``."""
    src = str(Path(gradband.__file__).resolve().parents[1])
    env = dict(os.environ, MPLBACKEND="Agg")
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), src, *filter(None, [env.get("PYTHONPATH")])])
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
        env[var] = "1"
    env.update(extra)
    return env


_RUNNER = r"""
import contextlib, importlib, io, json, resource, sys, time
limit, relative, preload = int(sys.argv[1]), sys.argv[2] == "1", [m for m in sys.argv[3].split(",") if m]
for name in preload:  # imported before the limit (torch maps much address space on import)
    importlib.import_module(name)
from gradband.cli.main import main
if relative:  # the limit is the address space in use now plus the given headroom
    with open("/proc/self/status") as f:
        limit += next(int(line.split()[1]) * 1024 for line in f if line.startswith("VmSize:"))
resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
cases = json.loads(sys.stdin.read())
results = {}
try:
    bytearray(limit)
    results["__control__"] = "allocated"
except MemoryError:
    results["__control__"] = "MemoryError"
for name, argv in cases.items():
    out, err = io.StringIO(), io.StringIO()
    start = time.perf_counter()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except BaseException as exc:
        code = (type(exc).__name__ + ": " + str(exc))[:300]
    results[name] = {"code": code, "out": out.getvalue(), "err": err.getvalue(),
                     "seconds": time.perf_counter() - start}
print(json.dumps(results))
"""


def run_limited(
    cases: Mapping[str, Sequence[str]],
    limit: int,
    env: Mapping[str, str],
    *,
    relative: bool = False,
    preload: Sequence[str] = (),
    timeout: float = 90,
) -> dict[str, dict[str, Any]]:
    """Each case's ``{"code", "out", "err", "seconds"}``, run under ``limit`` bytes of address
    space (``relative``: ``limit`` bytes above what the process uses after ``preload``)."""
    proc = subprocess.run(
        [sys.executable, "-c", _RUNNER, str(limit), "1" if relative else "0", ",".join(preload)],
        input=json.dumps({k: list(v) for k, v in cases.items()}),
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(env),
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    results: dict[str, dict[str, Any]] = json.loads(proc.stdout.splitlines()[-1])
    assert results.pop("__control__") == "MemoryError"  # the limit is in force
    return results
