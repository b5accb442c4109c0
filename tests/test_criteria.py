"""Tests of gradband.attack.criteria (paper Section 3.2, F_attack)."""

from __future__ import annotations

import numpy as np
import pytest

from gradband.attack.criteria import f_attack, f_attack_batch


@pytest.mark.parametrize(("steps", "expected"), [(94, 16.00), (109, 19.75), (8, 0.00), (30, 0.0)])
def test_paper_attack_effect_table(steps: int, expected: float) -> None:
    # the paper's 20 x 20 table: arrival at the destination (19, 19), eps = 30
    assert f_attack((19, 19), (19, 19), steps, 30) == pytest.approx(expected)


def test_missed_destination_uses_euclidean_distance() -> None:
    assert f_attack((0, 0), (3, 4), 10, 30) == pytest.approx(0.75 * 5.0)
    assert f_attack((0, 0), (3, 4), 50, 30) == pytest.approx(0.25 * 20 + 0.75 * 5.0)
    assert f_attack((0, 0), (3, 4), 50, 30, w1=0.4, w2=0.6) == pytest.approx(0.4 * 20 + 0.6 * 5.0)


def test_batch_matches_scalar() -> None:
    rng = np.random.default_rng(0)
    actual = rng.integers(0, 20, size=(16, 2))
    times = rng.integers(0, 200, size=16)
    batch = f_attack_batch(actual, (19, 19), times, 30.0)
    assert batch.shape == (16,)
    for i in range(16):
        assert batch[i] == pytest.approx(f_attack(actual[i], (19, 19), float(times[i]), 30.0))
    per_row = f_attack_batch(actual, np.tile([19, 19], (16, 1)), times, 30.0)
    np.testing.assert_allclose(per_row, batch)


@pytest.mark.parametrize(("w1", "w2"), [(0.5, 0.5), (0.75, 0.25), (0.2, 0.7), (-0.1, 1.1), (float("nan"), 0.5)])
def test_weights_are_validated(w1: float, w2: float) -> None:
    with pytest.raises(ValueError):
        f_attack((0, 0), (1, 1), 10, 5, w1=w1, w2=w2)


def test_inputs_are_validated() -> None:
    with pytest.raises(ValueError):
        f_attack((0, 0, 0), (1, 1), 10, 5)
    with pytest.raises(ValueError):
        f_attack((0, 0), (1, 1), -1, 5)
    with pytest.raises(ValueError):
        f_attack_batch(np.zeros((3, 2)), (1, 1), np.zeros(2), 5)
    with pytest.raises(ValueError):
        f_attack_batch(np.zeros((3, 2)), np.zeros((2, 2)), np.zeros(3), 5)
    with pytest.raises(ValueError):
        f_attack((0, 0), (1, 1), 10, float("inf"))
