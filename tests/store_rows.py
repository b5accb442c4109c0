"""Rows of the result store for tests that write a store by hand (ResultStore.write_job): the
columns the data dictionary says are never NULL, which a store read back must have (it is checked:
gradband.experiments.store.check_values). Merge a row's own columns into them: ``{**MAP, "map_uid": u}``."""

from __future__ import annotations

from typing import Any

#: A map's row (an 8 x 8 random map).
MAP: dict[str, Any] = {
    "size": 8,
    "height": 8,
    "width": 8,
    "seed": 0,
    "map_index": 0,
    "digest": "d",
    "shortest": 14,
    "obstacle_share": 0.1,
}
#: A clean agent's row.
AGENT: dict[str, Any] = {"preset": "blind", "path_length": 14, "shortest": 14, "updates": 100}
#: A defended map's row.
DEFENCE: dict[str, Any] = {"preset": "blind", "n_train": 1, "n_test": 2}
