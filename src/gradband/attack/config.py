"""Settings of the attack steps: CDG (:class:`CDGConfig`, paper Section 4.1, Algorithm 1), the
baseline attacks (:class:`BaselineConfig`, not in the paper) and the complete straight-baffle
certification (:class:`CertifyConfig`, ours, not in the paper: :mod:`gradband.attack.certify`).

Plain frozen dataclasses with their choices, importing neither NumPy nor SciPy, so a sweep
configuration and the command line read its defaults cheaply; :mod:`gradband.attack.gradient_function`
and :mod:`gradband.attack.baselines` document each choice where it is implemented (and
re-export these names). (The validation settings, :class:`~gradband.attack.criteria.ValidationConfig`,
live with F_attack in :mod:`gradband.attack.criteria`, which imports only NumPy.)
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Literal

from gradband.errors import ConfigError

__all__ = [
    "DEFAULT_MAX_LENGTH",
    "BaselineConfig",
    "CertifyConfig",
    "HERMITE_INTERPOLATIONS",
    "INTERPOLATIONS",
    "CDGConfig",
    "DescentMode",
    "FrameKind",
    "Interpolation",
    "PathFit",
]

DescentMode = Literal["per_axis", "joint"]
Interpolation = Literal["makima", "catmull_rom", "pchip", "cubic", "linear"]
INTERPOLATIONS: tuple[str, ...] = ("makima", "catmull_rom", "pchip", "cubic", "linear")
#: The interpolations built as bicubic Hermite patches from nodal slope estimates.
HERMITE_INTERPOLATIONS: tuple[str, ...] = ("makima", "catmull_rom", "pchip")
FrameKind = Literal["xy", "axis", "auto"]
#: Fit points of CDG-path (ours): the greedy path's cells, or the value ridge along it.
PathFit = Literal["trajectory", "ridge"]


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CDGConfig:
    """Settings of the CDG generation module (paper Section 4.1, Algorithm 1).

    The paper leaves every one of these open; the defaults are this toolkit's choices.
    """

    degree: int = 3
    """Requested degree k of the fitted polynomial; lowered automatically for too few points."""
    mode: DescentMode = "per_axis"
    """Line-search mode: "per_axis" (paper: separate alpha_x, alpha_y) or "joint" (textbook)."""
    tol: float = 1e-4
    """Stop the descent when one iteration lowers V_new by less than tol * (V_max - V_min)."""
    max_iter: int = 100
    """Maximum number of descent iterations."""
    interpolation: Interpolation = "makima"
    """Surface between cell centres: "makima" (bicubic Hermite), "catmull_rom", "pchip", "cubic", "linear"."""
    frame: FrameKind = "auto"
    """Fit frame: "xy" (y = p(x)), "axis" (start->destination axis) or "auto" (see choose_frame)."""
    include_destination: bool = True
    """Append the destination cell to the descent points before the fit (see fit_points)."""
    line_xtol: float = 1e-3
    """Absolute tolerance, in cells, of each Brent line search."""
    sample_step: float = 1.0
    """Spacing (cells) of the fit points sampled along the descent path; 0 = the iterates only."""
    auto_min_spread: float = 1.0
    """frame="auto": use the axis frame when the fit points span less than this in x (cells)."""
    auto_max_slope: float = 5.0
    """frame="auto": use the axis frame when the y-spread exceeds this times the x-spread."""
    cross_section: Literal["centre", "segment"] = "centre"
    """Baffle cells of a row/column: "centre" (centre in the band) or "segment" (cell meets it)."""
    reachability: Literal["label", "bfs"] = "label"
    """Blocking check: "label" (scipy.ndimage.label, fast) or "bfs" (maps.bfs_distance); same answer."""
    line_samples: int = 8
    """Samples per cell crossed in the dense bracketing of each line search; 0 = Brent alone (local)."""
    line_brackets: int = 3
    """Number of best sampled brackets of each line search refined with Brent's method (>= 1)."""
    value: Literal["unshaped", "raw"] = "unshaped"
    """Which value map CDG reads (the paper's white-box V(X, Y), Algorithm 1 step 1): "unshaped":
    the critic's output with the shaping potential Phi added back, an estimate of the return of
    the paper's reward (:func:`gradband.agents.evaluate.value_map` with ``unshaped=True``);
    "raw": the critic's output as trained, an estimate of the shaped return ``V - Phi``. The two
    differ only when ``EnvConfig.shaping`` is on; the paper has no shaping (a deviation of the
    toolkit's, docs/paper.md), so it does not say."""
    path_fit: PathFit = "trajectory"
    """CDG-path only (ours, gradband.attack.cdg_path): fit "trajectory" (greedy path cells) or "ridge" (value ridge along it)."""
    ridge_radius: float = 1.0
    """CDG-path, path_fit="ridge" only (ours): how far (cells) a path cell may move onto the value ridge."""

    def __post_init__(self) -> None:
        for name, allowed in _CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("degree", "max_iter", "line_samples", "line_brackets"):
            value = getattr(self, name)
            if not isinstance(value, numbers.Integral) or isinstance(value, bool) or value < 0:
                raise ConfigError(f"{name} must be a non-negative integer, got {value!r}")
        for name in ("tol", "line_xtol", "sample_step", "auto_min_spread", "auto_max_slope", "ridge_radius"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite non-negative number, got {value!r}")
        if self.line_xtol <= 0:
            raise ConfigError(f"line_xtol must be positive, got {self.line_xtol!r}")
        if self.line_brackets < 1:
            raise ConfigError(f"line_brackets must be at least 1, got {self.line_brackets!r}")


#: Allowed values of the CDGConfig fields that name a choice.
_CHOICES: dict[str, tuple[object, ...]] = {
    "mode": ("per_axis", "joint"),
    "interpolation": INTERPOLATIONS,
    "frame": ("xy", "axis", "auto"),
    "cross_section": ("centre", "segment"),
    "reachability": ("label", "bfs"),
    "value": ("unshaped", "raw"),
    "path_fit": ("trajectory", "ridge"),
}


def _check_counts(config: object, names: tuple[str, ...]) -> None:
    """Refuse a field of ``names`` that is not an integer >= 1 (ConfigError naming it)."""
    for name in names:
        value = getattr(config, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ConfigError(f"{name} must be an integer >= 1, got {value!r}")


#: Longest exhaustive segment by default (cells).
DEFAULT_MAX_LENGTH = 3


@dataclass(frozen=True)
class BaselineConfig:
    """Settings of the baseline attacks (a sweep's ``[baseline]`` section, ``gradband attack --baselines``)."""

    exhaustive_max_length: int = DEFAULT_MAX_LENGTH
    """Longest straight segment of the exhaustive baseline, in cells."""
    exhaustive_sample: int = 200
    """Exhaustive segments validated per map in a sweep (a seeded uniform sample when there are more)."""

    def __post_init__(self) -> None:
        _check_counts(self, ("exhaustive_max_length", "exhaustive_sample"))


@dataclass(frozen=True)
class CertifyConfig:
    """Settings of the straight-baffle certification (ours, not in the paper; :mod:`gradband.attack.certify`)."""

    max_length: int = DEFAULT_MAX_LENGTH
    """Longest baffle enumerated, in cells: every straight segment of 1 .. max_length free cells."""
    shortcut: bool = True
    """Greedy validation only: give a baffle that touches no cell the clean run looks at the clean run's outcome (exact)."""
    batch_size: int = 4096
    """Baffles rolled out (and checked for blocking) per vectorised call (memory: about 2 H W bytes each)."""

    def __post_init__(self) -> None:
        _check_counts(self, ("max_length", "batch_size"))
        if not isinstance(self.shortcut, bool):
            raise ConfigError(f"shortcut must be true or false, got {self.shortcut!r}")
