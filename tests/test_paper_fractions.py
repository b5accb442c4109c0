"""The paper's table read as one map per size (:func:`gradband.report.paper.one_map_readings`) and
the script that prints it (``results/paper-scale/paper_fractions.py``)."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from gradband.report import paper

ROOT = Path(__file__).resolve().parents[1]


def test_generation_figures_are_one_maps_fractions_at_six_sizes() -> None:
    readings = {r.size: r for r in paper.one_map_readings()}
    exact = {n: (r.successes, r.examples) for n, r in readings.items() if r.successes is not None}
    assert exact == {10: (17, 18), 30: (55, 58), 50: (93, 98), 60: (110, 118), 70: (129, 138), 90: (165, 178)}
    # 100 x 100: 182/198 = 91.919 % prints as 91.92, one unit of the last digit from the paper's 91.91
    assert readings[100].successes is None and readings[100].nearest_successes == 182
    assert 0.00005 < readings[100].generation_gap < 0.0001


def test_immune_figures_share_the_generation_numerator_at_four_sizes() -> None:
    readings = paper.one_map_readings()
    pairs = {r.size: (r.immune_numerator, r.successes) for r in readings if r.immune_numerator is not None}
    assert pairs == {30: (53, 55), 50: (89, 93), 60: (104, 110), 70: (120, 129)}
    # 10 x 10's 98.64 % is no fraction of at most 18 examples (no one-map reading of it)
    assert next(r for r in readings if r.size == 10).smallest_denominators == ()


def test_matching_numerator_uses_the_printed_rounding() -> None:
    assert paper.matching_numerator(0.9444, 18) == 17
    assert paper.matching_numerator(0.9445, 18) is None
    assert paper.matching_numerator(0.9191, 198) is None  # 0.919192 rounds to 0.9192


def test_hit_chance_counts_the_fractions_in_the_range() -> None:
    # 18ths in [0.90, 1.00]: 17/18 and 18/18, two of the 1,001 two-decimal percentages
    assert paper.hit_chance(18) == pytest.approx(2 / 1001)
    assert paper.hit_chance(1) == pytest.approx(1 / 1001)


def test_tail_probability_is_the_poisson_binomial_tail() -> None:
    assert paper.tail_probability([0.5, 0.5], 1) == pytest.approx(0.75)
    assert paper.tail_probability([0.1, 0.2, 0.3], 3) == pytest.approx(0.006)
    assert paper.tail_probability([0.3], 0) == pytest.approx(1.0)
    assert math.isclose(paper.tail_probability([], 0), 1.0)


def test_the_script_prints_the_fractions() -> None:
    out = subprocess.run(
        [sys.executable, str(ROOT / "results" / "paper-scale" / "paper_fractions.py")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "| 10 | 18 | 94.44 | 17/18 = 94.4444 |" in out
    assert "| 70 | 138 | 93.48 | 129/138 = 93.4783 | 93.02 | 120/129 = 93.0233 |" in out
    assert "6 of 10 sizes" in out and "2.1e-10" in out
