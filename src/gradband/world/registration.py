"""Importing this module registers ``gradband/GridPath-v0`` with Gymnasium.

It exists for ``gymnasium.make("gradband.world.registration:gradband/GridPath-v0", gm=...)``, which
imports the module named before the colon; it is the only gradband module with an import effect.
"""

from gradband.world.env import register_envs

register_envs()
