"""Confidence intervals of the toolkit's tables: a Student-t interval over maps and a Wilson
interval over examples (pure NumPy/SciPy, so the report and the baselines need no torch)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy import stats

from gradband.errors import ConfigError

__all__ = ["Interval", "mean_defined", "t_interval", "wilson_interval"]


@dataclass(frozen=True)
class Interval:
    """An estimate with a two-sided confidence interval."""

    estimate: float
    low: float
    high: float
    n: int
    """Number of observations (maps for a t-interval, examples for a Wilson interval)."""
    method: str
    """``"t"`` or ``"wilson"``."""
    confidence: float = 0.95

    def format(self, percent: bool = True) -> str:
        """``"80.0 % [62.3, 91.2]"`` (or plain fractions)."""
        scale, unit = (100.0, " %") if percent else (1.0, "")
        if math.isnan(self.estimate):
            return "n/a"
        ci = "" if math.isnan(self.low) else f" [{self.low * scale:.1f}, {self.high * scale:.1f}]"
        return f"{self.estimate * scale:.1f}{unit}{ci}"


def t_interval(
    values: Iterable[float], confidence: float = 0.95, clip: tuple[float, float] | None = (0.0, 1.0)
) -> Interval:
    """Mean of ``values`` with the Student-t interval ``mean +- t_{n-1, (1+c)/2} s / sqrt(n)``.

    NaN values are dropped. Fewer than two values: the bounds are NaN (the mean is NaN for none).
    ``clip`` bounds the interval (a precision lies in [0, 1]); None leaves it as computed.
    """
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")
    v = np.asarray([x for x in values if not math.isnan(x)], dtype=np.float64)
    n = int(v.size)
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0, "t", confidence)
    mean = float(v.mean())
    if n < 2:
        return Interval(mean, math.nan, math.nan, n, "t", confidence)
    half = float(stats.t.ppf(0.5 + confidence / 2.0, n - 1) * v.std(ddof=1) / math.sqrt(n))
    low, high = mean - half, mean + half
    if clip is not None:
        low, high = max(low, clip[0]), min(high, clip[1])
    return Interval(mean, low, high, n, "t", confidence)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> Interval:
    """Proportion ``successes / n`` with the Wilson score interval (NaN for ``n = 0``).

    ``(p + z^2 / 2n +- z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n)``, ``z`` the
    ``(1 + c) / 2`` normal quantile.
    """
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ConfigError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0, "wilson", confidence)
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # the exact limits at the edges (the formula gives them up to rounding)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return Interval(p, low, high, n, "wilson", confidence)


def mean_defined(values: Iterable[float | None]) -> float:
    """Mean of the values that are defined (not None, not NaN); NaN if none is."""
    vs = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    return float(np.mean(vs)) if vs else math.nan
