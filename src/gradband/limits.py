"""Bounds shared by the settings dataclasses of more than one layer (imports nothing but ``os``).

The environment (:class:`gradband.world.env.EnvConfig`) and the training settings
(:class:`gradband.agents.config.TrainConfig`) both take a number of steps and real-valued rewards
or coefficients; their ``__post_init__`` checks, and the checks of a checkpoint's metadata
(:mod:`gradband.agents.checkpoint`), use these bounds. The bounds of one dataclass only live in
its module (:mod:`gradband.agents.config`: ``MAX_HIDDEN``, ``MAX_ENVS_PER_MAP``, ...).

They are sanity limits, far above any useful value, not properties of the method: they keep a
hostile or mistyped setting from reaching code that would overflow (an int32 step counter),
allocate without bound, or compute on NaN.
"""

from __future__ import annotations

import os

__all__ = ["MAX_MAGNITUDE", "MAX_SEED", "MAX_STEPS", "available_memory", "seed_problem"]

#: Largest truncation limit (``EnvConfig.max_steps``, ``TrainConfig.episode_horizon``); the
#: default T_max of the largest legal map (1024 x 1024) is 8,192 steps.
MAX_STEPS = 1_000_000
#: Bound on the magnitude of a reward, a cost or a coefficient (and every such value is finite).
MAX_MAGNITUDE = 1e6
#: Largest seed, everywhere: every command's ``--seed`` / ``--map-seed``, a sweep's ``seeds``, a
#: training config's ``seed`` (the rule: an integer in 0..2**63 - 1, PyTorch's ``manual_seed``
#: range, which NumPy's ``SeedSequence`` takes too).
MAX_SEED = 2**63 - 1


def seed_problem(value: object) -> str | None:
    """Why ``value`` is not a seed (the one rule of :data:`MAX_SEED`), or None when it is one.
    ``bool`` is not an integer here."""
    if isinstance(value, bool) or not hasattr(type(value), "__index__"):
        return f"must be an integer in 0..{MAX_SEED}, got {value!r}"
    if not 0 <= value.__index__() <= MAX_SEED:  # type: ignore[attr-defined]
        return f"must be an integer in 0..{MAX_SEED} (2**63 - 1), got {value}"
    return None


def available_memory() -> int | None:
    """Bytes of memory this process can still take: Linux's ``MemAvailable`` (``/proc/meminfo``),
    else the physical memory (``sysconf``), else None (unknown: the caller applies its fixed caps
    only)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_PHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError, AttributeError):
        return None
