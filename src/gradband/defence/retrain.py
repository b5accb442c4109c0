"""The retraining every defence shares: one batched trainer continuing from copies of the clean networks.

The paper retrains the agent "without taking any modification" of network or algorithm
(Section 4.3). Here each defence retrains the clean agents of many maps as **one batched job**:
one :class:`~gradband.agents.a2c.BatchedTrainer` over all maps, one network per map, starting from
a copy of the clean networks (:func:`substack`, ``BatchedTrainer(..., model=copy)``), with the
clean agents' trainer, hyper-parameters and stop rule ("well trained": greedy path within
``path_ratio`` x the training map's BFS length). :class:`RetrainTrainer` only adds a minimum
number of updates before that stop rule may end an agent, which gradient regularisation needs
(:mod:`gradband.defence.gradient_regularisation`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from gradband.agents.a2c import BatchedTrainer
from gradband.agents.models import ActorCritic
from gradband.errors import ConfigError

__all__ = ["RetrainTrainer", "substack"]


def substack(model: ActorCritic, nets: Sequence[int]) -> ActorCritic:
    """A new stack holding copies of networks ``nets`` of ``model`` (in that order), in eval mode."""
    out = ActorCritic(model.config, n_models=len(nets), env_config=model.env_config)
    out.to(next(model.parameters()).dtype)
    for i, n in enumerate(nets):
        out.load_network_state(i, model.network_state(int(n)))
    out.eval()
    return out


class RetrainTrainer(BatchedTrainer):
    """:class:`~gradband.agents.a2c.BatchedTrainer` whose stop rule is held off for ``min_updates``.

    Agent ``m`` is not evaluated (so not frozen) before ``min_updates[m]`` updates; afterwards
    the usual rule applies (frozen at the first evaluation where it is well trained). With
    ``min_updates = 0`` (default) this is exactly ``BatchedTrainer``.
    """

    def __init__(self, *args: Any, min_updates: int | Sequence[int] | NDArray[np.integer] = 0, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        m = len(self.maps)
        mins = np.broadcast_to(np.asarray(min_updates, dtype=np.int64), (m,)).copy()
        if (mins < 0).any():
            raise ConfigError("min_updates must be >= 0")
        self.min_updates = mins

    def evaluate(self) -> NDArray[np.bool_]:
        """:meth:`BatchedTrainer.evaluate` for the agents past their ``min_updates``."""
        held = (self.updates < self.min_updates) & ~self.solved
        if not held.any():
            return super().evaluate()
        self.solved[held] = True  # skipped by the evaluation, so neither judged nor frozen
        try:
            super().evaluate()
        finally:
            self.solved[held] = False
        return self.solved
