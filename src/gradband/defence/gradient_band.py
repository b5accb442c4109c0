"""Gradient-band adversarial training, "1:N" -- the paper's adversarial training module (Section 4.3).

The paper: the adversarial training module takes ONE example of the valid sample space ``V``
(the examples the validation module found with ``F_attack > 0`` against the clean agent),
drawn at random, and retrains the agent on it "without taking any modification" of network or
algorithm, giving ``agent_new``; the second validation then attacks ``agent_new`` with the N
remaining examples of ``V`` -- one example trained on, N judged ("1:N"). Its claim is that
immunity to one dominant example of the gradient band generalises to the others.

Here, per map, the example is drawn (seeded, :func:`gradband.defence.split.map_rng`) from the
map's *train split* of ``V`` rather than from all of ``V`` -- a deviation, so that every method
is judged on the same held-out test examples (:mod:`gradband.defence.split`); the paper's
"remaining examples" are reported too. The agent continues training on that example map alone
(:class:`gradband.defence.retrain.RetrainTrainer`, the clean agent's trainer and settings)
until it is well trained on it -- greedy path within ``path_ratio`` x the example map's BFS
length, the stop rule of :mod:`gradband.agents.a2c` -- or the budget ends
(``DefenceConfig.max_updates``, ``max_seconds``): the paper says only "retrain".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from gradband.attack.obstacle_set import AdversarialExample
from gradband.world.maps import GridMap

__all__ = ["gradient_band_training"]


def gradient_band_training(
    train: Sequence[str], examples: Mapping[str, AdversarialExample], rng: np.random.Generator
) -> tuple[list[GridMap], list[str]]:
    """The one map "1:N" training retrains on, and its digest: ``([example map], [digest])``.

    Args:
        train: digests of the map's train split of ``V`` (not empty), in the split's order.
        examples: an example for each digest (:func:`gradband.defence.split.examples_by_digest`).
        rng: the map's generator, after the split (:func:`gradband.defence.split.map_rng`).
    """
    # The paper draws from all of V; the draw from the train split only is the fair protocol's.
    digest = train[int(rng.integers(len(train)))]
    return [examples[digest].grid_map()], [digest]
