"""Bounds shared by the settings dataclasses of more than one layer (imports nothing).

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

__all__ = ["MAX_MAGNITUDE", "MAX_STEPS"]

#: Largest truncation limit (``EnvConfig.max_steps``, ``TrainConfig.episode_horizon``); the
#: default T_max of the largest legal map (1024 x 1024) is 8,192 steps.
MAX_STEPS = 1_000_000
#: Bound on the magnitude of a reward, a cost or a coefficient (and every such value is finite).
MAX_MAGNITUDE = 1e6
