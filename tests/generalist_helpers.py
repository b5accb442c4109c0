"""The tiny generalist the tests train (6 x 6 open maps, a few seconds): one definition for every test module."""

from __future__ import annotations

from gradband.agents import generalist as G

#: A tiny run: 6 x 6 open maps (all alike), few environments, validation every 5 updates.
TINY = G.GeneralistConfig(
    size=6,
    density=0.0,
    hidden=(32, 32),
    n_envs=16,
    n_steps=16,
    n_minibatches=2,
    refresh_maps=0,
    eval_maps=4,
    eval_every=5,
    target_success=1.0,
    max_updates=300,
    max_seconds=30.0,
)
