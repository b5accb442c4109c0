"""Confidence intervals of the toolkit's tables: a Student-t interval over maps, a Wilson
interval over examples, and a Wilson interval over examples pooled from maps that allows for the
examples of one map being correlated (pure NumPy/SciPy, so the report and the baselines need no
torch)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats

from gradband.errors import ConfigError

__all__ = ["Interval", "clustered_wilson_interval", "mean_defined", "t_interval", "wilson_interval"]


@dataclass(frozen=True)
class Interval:
    """An estimate with a two-sided confidence interval."""

    estimate: float
    low: float
    high: float
    n: int
    """Number of observations (maps for a t-interval and a clustered Wilson interval, examples
    for a Wilson interval)."""
    method: str
    """``"t"``, ``"wilson"`` or ``"wilson-clustered"``."""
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
    """Mean of ``values`` with the Student-t interval ``mean +- t_{n-1, (1+c)/2} s / sqrt(n)``
    (``scipy.stats.t.interval`` at the standard error ``scipy.stats.sem``).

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
    sem = float(stats.sem(v))
    if sem == 0.0:  # all values equal: an interval of no width (scipy would warn on scale 0)
        low = high = mean
    else:
        low, high = (float(b) for b in stats.t.interval(confidence, n - 1, loc=mean, scale=sem))
    if clip is not None:
        low, high = max(low, clip[0]), min(high, clip[1])
    return Interval(mean, low, high, n, "t", confidence)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> Interval:
    """Proportion ``successes / n`` with the Wilson score interval (NaN for ``n = 0``):
    ``scipy.stats.binomtest(successes, n).proportion_ci(method="wilson")``,
    ``(p + z^2 / 2n +- z sqrt(p (1 - p) / n + z^2 / 4n^2)) / (1 + z^2 / n)``, ``z`` the
    ``(1 + c) / 2`` normal quantile.
    """
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ConfigError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return Interval(math.nan, math.nan, math.nan, 0, "wilson", confidence)
    ci = stats.binomtest(successes, n).proportion_ci(confidence_level=confidence, method="wilson")
    # the exact limits at the edges (the formula gives them up to rounding)
    low, high = (0.0 if successes == 0 else float(ci.low)), (1.0 if successes == n else float(ci.high))
    return Interval(successes / n, low, high, n, "wilson", confidence)


def _wilson_bounds(p: float, n: float, z: float) -> tuple[float, float]:
    # Written out, not scipy.stats.binomtest: the clustered interval's effective sample size
    # n / deff is not an integer, and binomtest takes integer counts only.
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def clustered_wilson_interval(successes: Sequence[int], trials: Sequence[int], confidence: float = 0.95) -> Interval:
    """Pooled proportion ``sum(successes) / sum(trials)`` of examples from several clusters (maps),
    with a Wilson interval at the effective sample size ``n / deff`` (Korn and Graubard 1998).

    ``deff`` (at least 1) is the ratio estimator's cluster-robust variance,
    ``m / (m - 1) * sum_i (s_i - p n_i)^2 / n^2``, over the binomial ``p (1 - p) / n``: examples
    of one map succeed or fail together more often than independent ones, which a plain Wilson
    interval over examples ignores. ``m`` counts the clusters with trials; ``n`` is their trials.
    Fewer than two such clusters: the bounds are NaN (the spread between maps is unknown); none:
    the estimate too. At ``p`` 0 or 1 every map agrees, ``deff`` is 1 and the interval is Wilson's.
    """
    if not 0.0 < confidence < 1.0:
        raise ConfigError(f"confidence must be in (0, 1), got {confidence}")
    if len(successes) != len(trials):
        raise ConfigError(f"need one trial count per cluster, got {len(successes)} and {len(trials)}")
    s = np.asarray(successes, dtype=np.float64)
    t = np.asarray(trials, dtype=np.float64)
    if np.any(t < 0) or np.any(s < 0) or np.any(s > t):
        raise ConfigError("need 0 <= successes <= trials in every cluster")
    keep = t > 0
    s, t = s[keep], t[keep]
    m, n = int(t.size), float(t.sum())
    if m == 0:
        return Interval(math.nan, math.nan, math.nan, 0, "wilson-clustered", confidence)
    p = float(s.sum()) / n
    if m < 2:
        return Interval(p, math.nan, math.nan, m, "wilson-clustered", confidence)
    deff = 1.0
    if 0.0 < p < 1.0:
        robust = m / (m - 1) * float(np.sum((s - p * t) ** 2)) / (n * n)
        deff = max(1.0, robust / (p * (1.0 - p) / n))
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    low, high = _wilson_bounds(p, n / deff, z)
    # the exact limits at the edges (the formula gives them up to rounding)
    low, high = (0.0 if p == 0.0 else low), (1.0 if p == 1.0 else high)
    return Interval(p, low, high, m, "wilson-clustered", confidence)


def mean_defined(values: Iterable[float | None]) -> float:
    """Mean of the values that are defined (not None, not NaN); NaN if none is."""
    vs = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    return float(np.mean(vs)) if vs else math.nan
