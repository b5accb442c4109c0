"""Timing helper shared by the benchmark scripts (run as ``python benchmarks/<script>.py``, which
puts this folder on ``sys.path``)."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_ms(fn: Callable[[], object], reps: int = 10, rounds: int = 7) -> float:
    """Milliseconds per call of ``fn``: the best of ``rounds`` rounds of ``reps`` calls, after
    one call to warm up."""
    fn()
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(reps):
            fn()
        best = min(best, (time.perf_counter() - t) / reps)
    return best * 1e3
