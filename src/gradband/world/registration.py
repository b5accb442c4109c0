"""Registration of the Gymnasium id ``gradband/GridPath-v0`` (the one documented import effect).

``import gradband`` imports this module, so importing the package registers the id, as Minigrid
does; :func:`register_envs` is idempotent, so later calls (or a second import path) never
re-register and Gymnasium never warns about overriding it. The module imports Gymnasium and
nothing of gradband: the registry entry names the environment class by its import path
(:data:`ENTRY_POINT`), so the environment module (:mod:`gradband.world.env`) is only imported when
``gymnasium.make`` builds an environment.

Also keeps the explicit form ``gymnasium.make("gradband.world.registration:gradband/GridPath-v0",
gm=...)`` working: Gymnasium imports the module named before the colon, which registers the id.

Why not Gymnasium's plugin entry points (``[project.entry-points."gymnasium.envs"]``)? Gymnasium
dropped the loader that read them for 1.0 (there is no ``load_plugin_envs`` in the versions this
package supports, ``gymnasium>=1.0``; 1.4 was checked), so such an entry point would never be
called.
"""

from __future__ import annotations

ENV_ID = "gradband/GridPath-v0"
"""The Gymnasium id of :class:`gradband.world.env.GridPathEnv`."""

ENTRY_POINT = "gradband.world.env:GridPathEnv"
"""What the registry entry builds (imported by ``gymnasium.make``, not here)."""


def register_envs() -> None:
    """Register :data:`ENV_ID` with Gymnasium unless it is registered already (idempotent)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT)


register_envs()
