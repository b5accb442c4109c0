"""Common Dominant Adversarial Examples Generation (CDG), paper Section 4.1 and Algorithm 1.

:func:`generate_examples` chains the three steps of the generation module:

1. :mod:`gradband.attack.gradient_function` — preprocess ``V_new = V_max - V``, steepest descent from the
   start with exact line searches, least-squares polynomial fit (the "gradient function");
2. :mod:`gradband.attack.gradient_band` — obstacle edge points, perpendicular distances, the band;
3. :mod:`gradband.attack.obstacle_set` — one baffle per row and per column cross-section of the band.

Everything is deterministic: the same map, value map, config and connectivity give the same
examples. The blocking check uses the environment's moves (``EnvConfig.connectivity``, passed as
``connectivity``): an 8-move agent walks through a diagonal gap that 4 moves cannot. The
validation module (rollouts, ``F_attack``, see :mod:`gradband.attack.criteria`) is not part of CDG.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gradband.attack.config import CDGConfig
from gradband.attack.gradient_band import GradientBand, gradient_band
from gradband.attack.gradient_function import GradientFunction, gradient_function
from gradband.attack.obstacle_set import AdversarialExample, ExampleClass, obstacle_function_set
from gradband.errors import ConfigError
from gradband.settings import field_default
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

__all__ = ["CDGConfig", "CDGResult", "checked_inputs", "generate_examples", "synthetic_value_map"]


@dataclass(frozen=True, eq=False)
class CDGResult:
    """Output of Algorithm 1 for one map.

    Attributes:
        config: the settings used.
        gradient: the descent path and the fitted gradient function.
        band: the gradient band.
        examples: the ``(H - 1) + (W - 1)`` examples, rows first (paper's ``O_baffle`` order).
        connectivity: the moves (4 or 8) of the blocking check (the environment's).
    """

    config: CDGConfig
    gradient: GradientFunction
    band: GradientBand
    examples: tuple[AdversarialExample, ...]
    connectivity: int

    def by_category(self, category: ExampleClass) -> tuple[AdversarialExample, ...]:
        """The examples of one category (``"valid"``, ``"blocking"`` or ``"empty"``)."""
        return tuple(e for e in self.examples if e.category == category)

    @property
    def valid(self) -> tuple[AdversarialExample, ...]:
        """The examples to validate with rollouts (non-empty, non-blocking)."""
        return self.by_category("valid")

    def counts(self) -> dict[str, int]:
        """Number of examples per category (all three keys present)."""
        c = Counter(e.category for e in self.examples)
        return {k: c.get(k, 0) for k in ("valid", "blocking", "empty")}


def generate_examples(
    gm: GridMap, value_map: ArrayLike, config: CDGConfig | None = None, *, connectivity: int | None = None
) -> CDGResult:
    """Run CDG (paper Algorithm 1) on ``gm`` with the critic's value map.

    Args:
        gm: the clean map.
        value_map: ``V`` of shape ``(H, W)``, ``V[y, x]`` the critic's value at cell ``(x, y)``
            (obstacle cells included; their values enter the interpolated surface).
        config: :class:`CDGConfig`; defaults if ``None``.
        connectivity: the environment's moves, 4 or 8 (``EnvConfig.connectivity``), for the
            blocking check; None: ``EnvConfig``'s default.

    Raises:
        ValueError: the value map's shape differs from the map's, or it has NaN/inf values.
    """
    cfg = config or CDGConfig()
    values, conn = checked_inputs(gm, value_map, connectivity)
    grad = gradient_function(values, gm.start, gm.goal, cfg)
    band = gradient_band(gm, grad)
    examples = obstacle_function_set(gm, band, conn, cfg.reachability, cfg.cross_section)
    return CDGResult(cfg, grad, band, tuple(examples), conn)


def checked_inputs(gm: GridMap, value_map: ArrayLike, connectivity: int | None) -> tuple[NDArray[np.float64], int]:
    """The value map as float64 ``(H, W)`` and the moves (None: ``EnvConfig``'s default), checked.

    Raises:
        ConfigError: ``connectivity`` is not 4 or 8.
        ValueError: the value map's shape differs from the map's.
    """
    conn = int(field_default(EnvConfig, "connectivity") if connectivity is None else connectivity)
    if conn not in (4, 8):
        raise ConfigError(f"connectivity must be 4 or 8, got {connectivity!r}")
    values = np.asarray(value_map, dtype=np.float64)
    if values.shape != gm.shape:
        raise ValueError(f"value map shape {values.shape} differs from the map's {gm.shape} (H, W)")
    return values, conn


def synthetic_value_map(gm: GridMap, connectivity: int = 4) -> NDArray[np.float64]:
    """A stand-in critic: minus the BFS distance to the destination, for tests and benchmarks.

    Highest (0) at the destination, decreasing away from it; obstacle and unreachable cells get
    ``-(max distance + 1)``, below every reachable cell, like a trained critic's low value on
    obstacles (paper Section 4.1.1).
    """
    d = gm.distance_field(connectivity).astype(np.float64)
    floor = -(d.max() + 1.0)
    return np.where(d >= 0, -d, floor)
