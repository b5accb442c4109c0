"""The valid sample space ``V`` of each map and its split into train and held-out test examples.

The paper's adversarial training module (Section 4.3) retrains the agent on one example of
``V`` -- the examples with ``F_attack > 0`` against the clean agent, found by the validation
module (Algorithm 2, :func:`gradband.attack.validation.validate`) -- and its second validation
judges ``agent_new`` on "the remaining examples of ``V``". Two protocols are reported
(``DefenceConfig.test_fraction``):

*Fair* (not in the paper)
    Each map's ``V`` is split -- seeded by ``DefenceConfig.seed`` and the map's digest, so every
    method, call and batch composition gets the same split -- into a train and a disjoint test
    part. The split is made over distinct example *maps* (digests): two examples that add the
    same cells (a one-cell row and column baffle) are one map and always fall on the same side,
    so no test map is ever trained on. Every method is judged on the same held-out test
    examples: immune precision = share of the test examples with ``F_attack = 0`` on
    ``agent_new``. This departs from the paper, whose methods train on different parts of ``V``
    and so are judged on different "remaining" examples.
*Paper*
    The share of "the remaining examples of ``V``", i.e. all of ``V`` except the example maps the
    method trained on (for GB the train split's other examples and the whole test split; for
    traditional training the test split and any unused train examples; GR trains on no example,
    so all of ``V``).

:class:`MapPlan` holds, per map, ``V``, its split and what the method trains on (chosen by
:mod:`gradband.defence.gradient_band`, :mod:`gradband.defence.traditional` or
:mod:`gradband.defence.gradient_regularisation`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import ValidationResult
from gradband.world.maps import GridMap

__all__ = [
    "MapPlan",
    "ValidExample",
    "example_ids",
    "examples_by_digest",
    "map_rng",
    "split_valid_space",
    "valid_space",
]


@dataclass(frozen=True, eq=False)
class ValidExample:
    """One example of a map's valid sample space ``V`` (``F_attack > 0`` against the clean agent)."""

    example_id: str
    """``row_03`` / ``column_12`` (:func:`example_ids`)."""
    example: AdversarialExample
    digest: str
    """Digest of the example map (what the split and the leak checks compare)."""
    f_attack_clean: float
    """``F_attack`` against the clean agent (the first validation)."""


def example_ids(examples: Sequence[AdversarialExample]) -> list[str]:
    """Labels ``row_03`` / ``column_12`` of ``examples``, with ``@j`` (the position) appended where a label repeats."""
    labels = [f"{e.kind}_{e.index:02d}" for e in examples]
    seen: dict[str, int] = {}
    for lab in labels:
        seen[lab] = seen.get(lab, 0) + 1
    return [lab if seen[lab] == 1 else f"{lab}@{j}" for j, lab in enumerate(labels)]


def valid_space(validation: ValidationResult, map_id: int) -> list[ValidExample]:
    """``V`` of map ``map_id``: its rolled-out examples that succeeded against the clean agent, in validation's order.

    The ids are given over every example that carries its :class:`AdversarialExample`, so an
    id is the one validation's own rows would give.
    """
    outs = [o for o in validation.for_map(map_id) if o.example is not None]
    ids = example_ids([o.example for o in outs])  # type: ignore[misc]
    return [
        ValidExample(i, o.example, o.example.grid_map().digest(), float(o.f_attack))  # type: ignore[union-attr, arg-type]
        for i, o in zip(ids, outs, strict=True)
        if o.success
    ]


def examples_by_digest(valid: Sequence[ValidExample]) -> dict[str, AdversarialExample]:
    """The first example of ``valid`` for each distinct example map (digest), in first-appearance order."""
    first: dict[str, AdversarialExample] = {}
    for v in valid:
        first.setdefault(v.digest, v.example)
    return first


def map_rng(seed: int, gm: GridMap) -> np.random.Generator:
    """The generator of one map's split and draws: seeded by ``seed`` and the map's digest."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, int(gm.digest()[:15], 16)])


def split_valid_space(
    digests: Sequence[str], test_fraction: float, rng: np.random.Generator
) -> tuple[list[str], list[str]]:
    """Split the distinct digests of ``digests`` into (train, test), both in a shuffled order.

    ``round(test_fraction * G)`` of the ``G`` distinct maps go to the test part, at least one and
    at most ``G - 1`` when ``G >= 2`` and ``test_fraction > 0`` (a train example must remain);
    with ``G = 1`` the single map is for training. The digests are taken in first-appearance
    order before shuffling, so the split depends on the examples and ``rng`` only.
    """
    groups = list(dict.fromkeys(digests))
    g = len(groups)
    perm = [groups[i] for i in rng.permutation(g)]
    if g < 2 or test_fraction <= 0.0:
        n_test = 0
    else:
        n_test = min(max(int(round(test_fraction * g)), 1), g - 1)
    return perm[n_test:], perm[:n_test]


@dataclass
class MapPlan:
    """What one map trains on and is judged on."""

    valid: list[ValidExample]
    """``V`` of the map, in validation's order."""
    train: list[str]
    """Digests of the train split."""
    test: list[str]
    """Digests of the held-out test split."""
    training: list[GridMap]
    """The trainer's list for this map (empty: not defended)."""
    trained_digests: set[str]
    """Digests of the example maps the method trains on (GB: one; traditional: its list; GR: none)."""

    def ids_of(self, digests: set[str] | list[str]) -> tuple[str, ...]:
        """Ids of the examples of ``V`` whose example map is one of ``digests``, in validation's order."""
        wanted = set(digests)
        return tuple(v.example_id for v in self.valid if v.digest in wanted)
