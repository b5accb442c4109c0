"""Registration of the Gymnasium ids ``gradband/GridPath-v0`` and ``gradband/GridPathRandom-v0``
(the one documented import effect).

``import gradband`` imports this module, so importing the package registers the ids, as Minigrid
does; :func:`register_envs` is idempotent, so later calls (or a second import path) never
re-register and Gymnasium never warns about overriding them. The module imports Gymnasium and
nothing of gradband: the registry entries name the environment classes by their import paths
(:data:`ENTRY_POINT`, :data:`RANDOM_ENTRY_POINT`), so the environment module
(:mod:`gradband.world.env`) is only imported when ``gymnasium.make`` builds an environment.

Both entries have ``max_episode_steps=None`` (the environment's own ``T_max`` depends on the map's
size) and list one additional wrapper, :data:`LIMIT_WRAPPER`, which hands a
``gymnasium.make(..., max_episode_steps=K)`` limit to the environment so that the episode really
lasts up to ``K`` steps (see :class:`gradband.world.env.EpisodeLimitFromSpec`).

Also keeps the explicit form ``gymnasium.make("gradband.world.registration:gradband/GridPath-v0",
gm=...)`` working: Gymnasium imports the module named before the colon, which registers the ids.

Why not Gymnasium's plugin entry points (``[project.entry-points."gymnasium.envs"]``)? Gymnasium
dropped the loader that read them for 1.0 (there is no ``load_plugin_envs`` in the versions this
package supports, ``gymnasium>=1.0``; 1.4 was checked), so such an entry point would never be
called.
"""

from __future__ import annotations

ENV_ID = "gradband/GridPath-v0"
"""The Gymnasium id of :class:`gradband.world.env.GridPathEnv` (one fixed map)."""

ENTRY_POINT = "gradband.world.env:GridPathEnv"
"""What the registry entry builds (imported by ``gymnasium.make``, not here)."""

RANDOM_ENV_ID = "gradband/GridPathRandom-v0"
"""The Gymnasium id of :class:`gradband.world.env.GridPathRandomEnv` (a new random map per reset)."""

RANDOM_ENTRY_POINT = "gradband.world.env:GridPathRandomEnv"
"""What the procedural registry entry builds."""

LIMIT_WRAPPER = "gradband.world.env:EpisodeLimitFromSpec"
"""The additional wrapper of both entries (passes ``max_episode_steps`` to the environment)."""


def register_envs() -> None:
    """Register :data:`ENV_ID` and :data:`RANDOM_ENV_ID` with Gymnasium unless registered already."""
    import gymnasium
    from gymnasium.envs.registration import WrapperSpec

    limit = WrapperSpec(name="EpisodeLimitFromSpec", entry_point=LIMIT_WRAPPER, kwargs={})
    for env_id, entry_point in ((ENV_ID, ENTRY_POINT), (RANDOM_ENV_ID, RANDOM_ENTRY_POINT)):
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, additional_wrappers=(limit,))


register_envs()
