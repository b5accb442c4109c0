"""Traditional ("brute-force") adversarial training, the paper's first baseline (Section 5).

The paper compares its 1:N training with adversarial training on many adversarial examples
(immune precision 96.54 % against gradient band's 95.50 %, at a far higher training time) and
says no more about it. Here (choices of this toolkit, ``docs/paper.md``):

- Agent ``m`` trains on mixed episodes over the list ``[clean map] + its train-split
  examples`` (one map per distinct example map; ``DefenceConfig.traditional_examples`` caps
  how many, default all; ``traditional_include_clean=False`` drops the clean map). The clean
  map keeps the agent's clean skill, as adversarial training mixes clean and adversarial data.
- Environment ``j`` of agent ``m`` walks list entry ``j mod K_m``; when the list is longer than
  ``n_envs`` the number of environments per agent is raised to the longest list so that every
  example gets at least one environment (the trainer never moves an environment to another
  map): :func:`traditional_train_config`.
- It trains until well trained on *every* map of its list, or the budget ends. Same network,
  trainer (:class:`gradband.defence.retrain.RetrainTrainer`) and hyper-parameters as gradient-band
  training.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

from gradband.agents.config import TrainConfig
from gradband.attack.obstacle_set import AdversarialExample
from gradband.defence.config import DefenceConfig
from gradband.world.maps import GridMap

__all__ = ["traditional_train_config", "traditional_training"]


def traditional_training(
    clean: GridMap, train: Sequence[str], examples: Mapping[str, AdversarialExample], config: DefenceConfig
) -> tuple[list[GridMap], list[str]]:
    """The list one agent trains on and the digests of its example maps.

    Args:
        clean: the clean map (first in the list unless ``config.traditional_include_clean`` is off).
        train: digests of the map's train split of ``V``, in the split's (shuffled) order; the
            first ``config.traditional_examples`` of them are used (all by default).
        examples: an example for each digest (:func:`gradband.defence.split.examples_by_digest`).
        config: the defence's settings.
    """
    k = len(train) if config.traditional_examples is None else min(config.traditional_examples, len(train))
    trained = list(train[:k])
    head = [clean] if config.traditional_include_clean else []
    return head + [examples[d].grid_map() for d in trained], trained


def traditional_train_config(train_config: TrainConfig, lists: Sequence[Sequence[GridMap]]) -> TrainConfig:
    """``train_config`` with ``n_envs`` raised to the longest training list, so every map gets an environment."""
    longest = max((len(maps) for maps in lists), default=0)
    # Not in the paper: the batched trainer's fixed environment-to-map assignment needs it.
    return replace(train_config, n_envs=longest) if longest > train_config.n_envs else train_config
