"""The paper's comparison of the three defences (Section 5): same maps, same splits, timed in one run.

The paper compares gradient-band "1:N" training with traditional adversarial training and
input-gradient regularisation by their immune precision (95.50 %, 96.54 %, 83.67 %) and the
first two by their training time per map. :func:`compare_defences` runs the selected methods
one after the other on the same clean agents, maps and examples, sharing one first validation
(so ``V``, its split -- seeded per map, :mod:`gradband.defence.split` -- and ``eps`` are the same
for every method), and, not in the paper, gives gradient regularisation per map at least the
updates gradient-band training used (the same compute; the paper gives GR's budget nowhere).
Beyond the paper, ``"gb-iterated"`` (:mod:`gradband.defence.iterated`) may be selected too; its
first round is GB's result when GB runs in the same call.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from gradband.agents.a2c import ProgressFn
from gradband.agents.config import TrainConfig
from gradband.agents.evaluate import network_index
from gradband.agents.models import ActorCritic, agent_env_config
from gradband.attack.cdg import CDGResult
from gradband.attack.obstacle_set import AdversarialExample
from gradband.attack.validation import validate
from gradband.defence.config import METHODS, PAPER_METHODS, DefenceConfig, Method
from gradband.defence.defend import defend
from gradband.defence.iterated import iterated_gradient_band
from gradband.defence.records import DefenceResult
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

__all__ = ["compare_defences"]


def compare_defences(
    model: ActorCritic,
    maps: Sequence[GridMap],
    examples: Sequence[CDGResult | Sequence[AdversarialExample]],
    env_config: EnvConfig | None = None,
    config: DefenceConfig | None = None,
    *,
    methods: Sequence[Method] = PAPER_METHODS,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
    clean_train_config: TrainConfig | None = None,
    gr_match_gb: bool = True,
    progress: ProgressFn | None = None,
) -> dict[str, DefenceResult]:
    """Run several defences on the same maps, splits and clean validation, timed in one run.

    ``config`` gives everything but the method (its ``method`` is replaced per entry of
    ``methods``). With ``gr_match_gb`` (default) and ``"gb"`` run before ``"gr"``, GR trains
    each map at least as many updates as gradient-band training needed on it (same compute).
    ``"gb-iterated"`` (ours) reuses GB's result as its first round when ``"gb"`` ran before it.
    """
    base = config if config is not None else DefenceConfig()
    if not methods or any(m not in METHODS for m in methods):
        raise ConfigError(f"methods must be a non-empty selection of {', '.join(METHODS)}")
    env = agent_env_config(model, env_config)  # the agent's own; a different env_config is refused
    map_net = network_index(net, len(maps), model)
    val = validate(
        model,
        list(maps),
        list(examples),
        env,
        net=map_net,
        config=base.validation,
    )
    out: dict[str, DefenceResult] = {}
    for method in methods:
        if method == "gb-iterated":
            out[method] = iterated_gradient_band(
                model,
                maps,
                examples,
                env,
                base,
                net=map_net,
                clean_train_config=clean_train_config,
                validation=val,
                first_round=out.get("gb"),
                progress=progress,
            )
            continue
        gr_min = None
        if method == "gr" and gr_match_gb and "gb" in out:
            gr_min = np.maximum([md.updates for md in out["gb"].per_map], 1)
        out[method] = defend(
            model,
            maps,
            examples,
            env,
            replace(base, method=method),
            net=map_net,
            clean_train_config=clean_train_config,
            validation=val,
            gr_updates=gr_min,
            progress=progress,
        )
    return out
