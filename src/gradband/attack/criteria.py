"""Success criteria of a dominant adversarial attack (paper Section 3.2, eq. of ``F_attack``).

``F_attack = w1 * ReLU(T_total - eps) + w2 * ||A_actual - D_destination||_2`` with ``w2 > w1``
and ``w1 + w2 = 1``. ``F_attack > 0``: the attack succeeded (the agent is late, or never arrives);
``F_attack = 0``: it failed. Time is counted in environment steps (the paper reports seconds).
The defaults ``w1 = 0.25``, ``w2 = 0.75`` reproduce the paper's "attack effect" table with
``eps = 30`` (docs/paper.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from gradband.errors import ConfigError

__all__ = ["WEIGHT_SUM_TOL", "ValidationConfig", "f_attack", "f_attack_batch"]

#: Tolerance of the check ``w1 + w2 == 1``.
WEIGHT_SUM_TOL = 1e-9


@dataclass(frozen=True)
class ValidationConfig:
    """The validation module's settings (paper Algorithm 2): the eps rule and the weights of F_attack.

    ``eps`` is ``epsilon_factor x T_clean`` per map (``T_clean``: the clean agent's own steps on
    the clean map, :mod:`gradband.attack.validation`), or the absolute ``epsilon`` when it is set.
    """

    epsilon_factor: float = 1.5
    """eps = epsilon_factor x T_clean (>= 1, so the clean run never counts as attacked)."""
    epsilon: float | None = None
    """Absolute eps in steps for every map, overriding epsilon_factor (None: the factor rule)."""
    w1: float = 0.25
    """Weight of the lateness term ReLU(T_total - eps) of F_attack."""
    w2: float = 0.75
    """Weight of the distance term ||A_actual - D||_2 of F_attack (paper: w2 > w1, w1 + w2 = 1)."""
    greedy: bool = True
    """Attack validation with argmax actions (default); False: sampled, seeded by the job (defences stay greedy)."""

    def __post_init__(self) -> None:
        if self.epsilon is None:
            if not (math.isfinite(self.epsilon_factor) and self.epsilon_factor >= 1.0):
                raise ConfigError(f"epsilon_factor must be a finite number >= 1, got {self.epsilon_factor!r}")
        elif not (math.isfinite(self.epsilon) and self.epsilon >= 0):
            raise ConfigError(f"epsilon must be a finite number of steps >= 0, got {self.epsilon!r}")
        try:
            _check(0.0, self.w1, self.w2)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None

    @property
    def rule(self) -> str:
        """How eps is set: ``"1.5 x T_clean"`` or ``"30 steps"``."""
        if self.epsilon is not None:
            return f"{float(self.epsilon):g} steps"
        return f"{self.epsilon_factor:g} x T_clean"

    def thresholds(self, t_clean: ArrayLike) -> NDArray[np.float64]:
        """eps per map from the clean agents' ``T_clean`` (steps), by this rule."""
        t = np.asarray(t_clean, dtype=np.float64)
        if self.epsilon is not None:
            return np.full(t.shape, float(self.epsilon))
        return self.epsilon_factor * t


def _check(epsilon: float, w1: float, w2: float) -> None:
    for name, value in (("epsilon", epsilon), ("w1", w1), ("w2", w2)):
        if not np.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    if w1 < 0 or w2 < 0:
        raise ValueError(f"weights must be non-negative, got w1={w1}, w2={w2}")
    if not w2 > w1:
        raise ValueError(f"the paper requires w2 > w1, got w1={w1}, w2={w2}")
    if abs(w1 + w2 - 1.0) > WEIGHT_SUM_TOL:
        raise ValueError(f"the paper requires w1 + w2 = 1, got {w1} + {w2} = {w1 + w2}")


def f_attack_batch(
    actual: ArrayLike,
    destination: ArrayLike,
    total_time: ArrayLike,
    epsilon: float,
    w1: float = ValidationConfig.w1,
    w2: float = ValidationConfig.w2,
) -> NDArray[np.float64]:
    """Vectorised ``F_attack``: ``actual (B, 2)`` final positions, ``total_time (B,)`` -> ``(B,)``.

    ``destination`` is ``(2,)`` (shared) or ``(B, 2)``. Raises ValueError on bad weights, shapes,
    negative times or non-finite inputs.
    """
    _check(epsilon, w1, w2)
    a = np.asarray(actual, dtype=np.float64)
    t = np.asarray(total_time, dtype=np.float64)
    d = np.asarray(destination, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"actual must have shape (B, 2), got {a.shape}")
    if t.shape != (a.shape[0],):
        raise ValueError(f"total_time must have shape ({a.shape[0]},), got {t.shape}")
    if d.shape not in ((2,), a.shape):
        raise ValueError(f"destination must have shape (2,) or {a.shape}, got {d.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(t)) and np.all(np.isfinite(d))):
        raise ValueError("positions and times must be finite")
    if np.any(t < 0):
        raise ValueError("total_time must be non-negative")
    late = np.maximum(t - epsilon, 0.0)  # ReLU(T_total - eps)
    miss = np.hypot(a[:, 0] - d[..., 0], a[:, 1] - d[..., 1])  # ||A_actual - D_destination||_2
    return w1 * late + w2 * miss


def f_attack(
    actual: ArrayLike,
    destination: ArrayLike,
    total_time: float,
    epsilon: float,
    w1: float = ValidationConfig.w1,
    w2: float = ValidationConfig.w2,
) -> float:
    """``F_attack`` of one rollout (paper Section 3.2): final position ``actual`` ``(x, y)``, ``total_time`` steps.

    Example: arrival at (19, 19) for destination (19, 19) after 94 steps with ``eps = 30`` gives
    ``0.25 * 64 = 16.0``.
    """
    a = np.asarray(actual, dtype=np.float64)
    d = np.asarray(destination, dtype=np.float64)
    if a.shape != (2,) or d.shape != (2,):
        raise ValueError(f"actual and destination must be (x, y) pairs, got shapes {a.shape} and {d.shape}")
    return float(f_attack_batch(a[None, :], d, np.array([total_time], dtype=np.float64), epsilon, w1, w2)[0])
