"""The paper's numbers, once, as fractions (precisions) and seconds (times).

Every figure and table that puts a result beside the paper's reads it from here; percent
formatting is done where a number is printed. The numbers are those of Chen et al., "Gradient
Band-based Adversarial Training for Generalized Attack Immunity of A3C Path Finding" (LaTeX
source, Section "Experimental Result and Evaluation"), checked against it:

- :data:`GENERATION_PRECISION` and :data:`IMMUNE_PRECISION`: Table ``Tab:g/iprecision``
  ("Statistics on the generation/immune precision under each map size"), 1,000 random maps per
  size N x N, N = 10, 20, ..., 100; each is the mean over maps of the per-map precision. The
  immune precision is that of gradient-band ("1:N") adversarial training. The text quotes the
  extremes 91.91 / 96.59 % (generation) and 93.89 / 98.64 % (immune), but the table's 70 x 70
  immune precision, 93.02 %, is below that 93.89 %; the table's values are kept as printed.
- :data:`DEFENCE_IMMUNE_PRECISION`: the baseline comparison in the text beside figure
  ``Fig:comparison`` ("Immune precision comparison curve for three methods"): gradient
  regularisation 83.67 %, traditional adversarial training 96.54 %, gradient-band training
  95.50 %, one overall number per method (the paper gives no per-size values for the baselines).
- :data:`TRAINING_SECONDS`: Table ``Tab:efficiency`` ("Time efficiency for Traditional
  Adversarial Training and our Immune Model"), seconds per map on an i5-6400 CPU with Python 2.7
  (the paper's "Generalized Attack Immune Model" row is gradient-band training).
- :data:`ATTACK_EFFECT`: the four rows of Table ``Tab:attackeffect`` ("Statistics on the attack
  effect for samples of Dominant Adversarial Examples", 20 x 20 maps, destination (19, 19)) where
  the agent arrives and the time is a number; with ``w1 = 0.25``, ``w2 = 0.75`` and
  ``eps = 30`` (:data:`ATTACK_EFFECT_SETTINGS`) ``F_attack`` reproduces each of them. The table's
  other rows give the time only as ``T_max``, and no single ``T_max`` fits them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from gradband.defence.config import METHOD_NAMES

__all__ = [
    "ATTACK_EFFECT",
    "ATTACK_EFFECT_SETTINGS",
    "DEFENCES",
    "DEFENCE_IMMUNE_PRECISION",
    "DEFENCE_NAMES",
    "GENERATION_PRECISION",
    "IMMUNE_PRECISION",
    "SIZES",
    "TRAINING_SECONDS",
    "AttackEffectRow",
    "AttackEffectSettings",
    "OneMapReading",
    "ROUNDING",
    "hit_chance",
    "matching_numerator",
    "one_map_readings",
    "tail_probability",
    "paper_precision",
    "paper_seconds",
]

#: The map sizes N of the paper's experiments (N x N maps, 1,000 per size).
SIZES: tuple[int, ...] = (10, 20, 30, 40, 50, 60, 70, 80, 90, 100)

#: CDG generation precision per map size (Table ``Tab:g/iprecision``, "Generation Precision").
GENERATION_PRECISION: dict[int, float] = {
    10: 0.9444,
    20: 0.9659,
    30: 0.9483,
    40: 0.9515,
    50: 0.9490,
    60: 0.9322,
    70: 0.9348,
    80: 0.9277,
    90: 0.9270,
    100: 0.9191,
}

#: Gradient-band (1:N) immune precision per map size (Table ``Tab:g/iprecision``, "Immune Precision").
IMMUNE_PRECISION: dict[int, float] = {
    10: 0.9864,
    20: 0.9722,
    30: 0.9636,
    40: 0.9567,
    50: 0.9570,
    60: 0.9455,
    70: 0.9302,
    80: 0.9417,
    90: 0.9405,
    100: 0.9389,
}

#: Overall immune precision of the three defences (the baseline comparison, figure ``Fig:comparison``),
#: keyed by :data:`gradband.defence.config.PAPER_METHODS` (the paper has no number for ours).
DEFENCE_IMMUNE_PRECISION: dict[str, float] = {"gb": 0.9550, "traditional": 0.9654, "gr": 0.8367}

#: The paper's three defences, in the order of its comparison.
DEFENCES: tuple[str, ...] = tuple(DEFENCE_IMMUNE_PRECISION)

#: How the report names the defences, the paper's and ours (:data:`gradband.defence.config.METHOD_NAMES`).
DEFENCE_NAMES: dict[str, str] = METHOD_NAMES

#: Training seconds per map (Table ``Tab:efficiency``): method -> size -> seconds; i5-6400, Python 2.7.
TRAINING_SECONDS: dict[str, dict[int, float]] = {
    "traditional": {
        10: 984.30,
        20: 2832.21,
        30: 4248.63,
        40: 7162.80,
        50: 7818.12,
        60: 11624.28,
        70: 14686.98,
        80: 19803.42,
        90: 25727.52,
        100: 32259.42,
    },
    "gb": {
        10: 256.13,
        20: 501.40,
        30: 547.50,
        40: 705.28,
        50: 769.52,
        60: 925.53,
        70: 981.75,
        80: 1140.75,
        90: 1302.00,
        100: 1455.75,
    },
}


@dataclass(frozen=True)
class AttackEffectSettings:
    """``F_attack`` weights, ``eps`` and destination under which :data:`ATTACK_EFFECT` is reproduced (not given in the paper)."""

    w1: float
    w2: float
    epsilon: float
    destination: tuple[int, int]


@dataclass(frozen=True)
class AttackEffectRow:
    """One row of Table ``Tab:attackeffect``: map, example, total time, arrived point, ``F_attack``."""

    map: str
    example: str
    total_time: float
    arrived: tuple[int, int]
    f_attack: float


#: ``w1``, ``w2``, ``eps`` and the destination of Table ``Tab:attackeffect``'s 20 x 20 maps.
ATTACK_EFFECT_SETTINGS = AttackEffectSettings(w1=0.25, w2=0.75, epsilon=30.0, destination=(19, 19))

#: The reproducible rows of Table ``Tab:attackeffect`` (time in the paper's seconds; steps here).
ATTACK_EFFECT: tuple[AttackEffectRow, ...] = (
    AttackEffectRow("B", "III", 94.0, (19, 19), 16.00),
    AttackEffectRow("C", "II", 85.0, (19, 19), 13.75),
    AttackEffectRow("D", "I", 109.0, (19, 19), 19.75),
    AttackEffectRow("D", "III", 8.0, (19, 19), 0.00),
)


def paper_precision(size: int) -> tuple[float, float]:
    """``(generation, immune)`` precision of the paper for ``size``; NaN where it has none."""
    return GENERATION_PRECISION.get(size, math.nan), IMMUNE_PRECISION.get(size, math.nan)


def paper_seconds(size: int) -> tuple[float, float]:
    """``(traditional, gradient band)`` seconds per map of the paper for ``size``; NaN where it has none."""
    return TRAINING_SECONDS["traditional"].get(size, math.nan), TRAINING_SECONDS["gb"].get(size, math.nan)


# ---------------------------------------------------------------------------------------------
# Reading the table as one map per size (ours)
# ---------------------------------------------------------------------------------------------
#: The paper prints percentages with two decimals: a fraction matches a printed figure when it
#: rounds to it, i.e. lies within half a unit of the fourth decimal of the share.
ROUNDING: float = 0.00005


def _rounds_to(numerator: int, denominator: int, value: float) -> bool:
    return denominator > 0 and abs(numerator / denominator - value) <= ROUNDING + 1e-12


def matching_numerator(value: float, denominator: int) -> int | None:
    """The ``k`` with ``k / denominator`` rounding to ``value`` (two-decimal percent), or None."""
    k = round(value * denominator)
    return k if _rounds_to(k, denominator, value) else None


def hit_chance(denominator: int, low: float = 0.9, high: float = 1.0) -> float:
    """Chance that a two-decimal share drawn uniformly from ``[low, high]`` is some ``k /
    denominator`` rounded: the null model of a figure that is a mean over many maps (nearly
    continuous), against which an exact fraction is evidence of one map."""
    grid = [round(low + i * 1e-4, 4) for i in range(round((high - low) / 1e-4) + 1)]
    return sum(matching_numerator(v, denominator) is not None for v in grid) / len(grid)


def tail_probability(chances: Sequence[float], at_least: int) -> float:
    """P(at least ``at_least`` of independent events with these ``chances`` happen) (Poisson binomial)."""
    dist = [1.0]
    for p in chances:
        nxt = [0.0] * (len(dist) + 1)
        for k, q in enumerate(dist):
            nxt[k] += q * (1 - p)
            nxt[k + 1] += q * p
        dist = nxt
    return float(sum(dist[at_least:]))


@dataclass(frozen=True)
class OneMapReading:
    """Table ``Tab:g/iprecision`` of one size read as the fractions of ONE map's examples.

    CDG's sample space of an N x N map holds ``2 (N - 1)`` examples (one per row and column of the
    band), the paper's ``M_total``; generation precision ``N_success / M_total`` of one map is then
    ``k / (2 (N - 1))`` and its immune precision ``I_success / N_success`` is ``j / k``."""

    size: int
    examples: int
    """``M_total = 2 (N - 1)``."""
    generation: float
    """The paper's generation precision (share)."""
    successes: int | None
    """``k`` with ``k / M_total`` rounding to it, or None."""
    nearest_successes: int
    """The ``k`` nearest to it (``round(generation x M_total)``)."""
    generation_gap: float
    """``|nearest / M_total - generation|`` (share); within :data:`ROUNDING` when ``successes`` is set."""
    immune: float
    """The paper's (1:N gradient-band) immune precision (share)."""
    immune_numerator: int | None
    """``j`` with ``j / k`` rounding to it (``k`` = :attr:`successes`), or None."""
    smallest_denominators: tuple[tuple[int, int], ...]
    """``(j, m)`` for every ``m`` up to ``M_total`` with ``j / m`` rounding to the immune figure."""
    hit_chance: float
    """:func:`hit_chance` of ``M_total`` (the generation figure's null model)."""
    immune_hit_chance: float
    """:func:`hit_chance` of :attr:`successes` for the immune figure (NaN without ``successes``)."""


def one_map_readings() -> list[OneMapReading]:
    """:class:`OneMapReading` of every size of the paper's table."""
    out = []
    for size in SIZES:
        m = 2 * (size - 1)
        g, i = GENERATION_PRECISION[size], IMMUNE_PRECISION[size]
        k = matching_numerator(g, m)
        near = round(g * m)
        out.append(
            OneMapReading(
                size=size,
                examples=m,
                generation=g,
                successes=k,
                nearest_successes=near,
                generation_gap=abs(near / m - g),
                immune=i,
                immune_numerator=matching_numerator(i, k) if k else None,
                smallest_denominators=tuple(
                    (j, d) for d in range(1, m + 1) if (j := matching_numerator(i, d)) is not None
                ),
                hit_chance=hit_chance(m),
                immune_hit_chance=hit_chance(k) if k else math.nan,
            )
        )
    return out
