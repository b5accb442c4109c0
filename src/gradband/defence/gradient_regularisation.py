"""Input-gradient regularisation (Ross and Doshi-Velez 2018), the paper's second baseline (Section 5).

The paper compares its 1:N training with input-gradient regularisation (immune precision
83.67 %) and gives no details. Ross and Doshi-Velez, "Improving the Adversarial Robustness and
Interpretability of Deep Neural Networks by Regularizing their Input Gradients" (AAAI 2018),
add ``lambda ||d loss / d x||^2`` to the training loss. Here (choices of this toolkit,
``docs/paper.md``):

- The agent retrains on the clean map only (it trains on no example of ``V``) with
  ``lambda ||d l / d z||^2`` added to the A3C per-sample loss (:class:`GradientRegularizedTrainer`;
  ``lambda = DefenceConfig.gr_lambda``, default :data:`gradband.defence.config.DEFAULT_GR_LAMBDA`).
- ``z`` is the network's continuous first-layer code, not the observation: the observation is
  integer (looked up in embedding tables), so it has no input gradient
  (:meth:`GradientRegularizedTrainer.penalised_loss`).
- The clean agent is already well trained on its map, so the stop rule alone would end the job
  at update 0: GR trains at least ``DefenceConfig.gr_updates`` updates before the stop rule
  applies (:func:`gr_min_updates`; :func:`gradband.defence.compare.compare_defences` matches this,
  per map, to the updates gradient-band training used, so both get the same compute).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from gradband.agents.a2c import actor_critic_loss
from gradband.agents.models import ActorCritic
from gradband.defence.config import DEFAULT_GR_LAMBDA, DefenceConfig
from gradband.defence.retrain import RetrainTrainer
from gradband.errors import ConfigError
from gradband.world.maps import GridMap

__all__ = ["GradientRegularizedTrainer", "forward_with_code", "gr_min_updates", "gradient_regularisation_training"]


def gradient_regularisation_training(clean: GridMap) -> tuple[list[GridMap], list[str]]:
    """What GR retrains on: ``([clean map], [])`` -- the clean map and no example of ``V``."""
    return [clean], []


def gr_min_updates(
    config: DefenceConfig,
    active: Sequence[int],
    n_maps: int,
    gr_updates: Sequence[int] | NDArray[np.integer] | None = None,
) -> NDArray[np.int64]:
    """Minimum updates of each retrained map (``active``, indices into the ``n_maps`` maps) before the stop rule.

    ``config.gr_updates`` for every map, or ``gr_updates`` (one entry per map, all ``n_maps``)
    where given.
    """
    if gr_updates is None:
        return np.full(len(active), config.gr_updates, dtype=np.int64)
    g = np.asarray(gr_updates, dtype=np.int64)
    if g.shape != (n_maps,):
        raise ConfigError(f"gr_updates needs one entry per map ({n_maps}), got shape {g.shape}")
    return g[list(active)]


def forward_with_code(
    model: ActorCritic, obs: torch.Tensor, nets: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``model(obs, nets)`` that also returns the first layer's input code: logits (K, S, A), values (K, S), code (K, S, hidden).

    Same numbers as :meth:`ActorCritic.forward`: ``code = ActorCritic.code(obs, net)`` (the
    summed embedding rows of the observation plus the bias), ``h = relu(code)``, then the heads;
    ``code`` is kept in the graph so that a gradient with respect to it can be taken.
    """
    if nets is None:
        nets = torch.arange(model.n_models, device=obs.device)
    code = model.code(obs, nets.unsqueeze(1))
    out = torch.baddbmm(model.b_head[nets], torch.relu(code), model.w_head[nets])
    a = model.config.n_actions
    return out[..., :a], out[..., a], code


class GradientRegularizedTrainer(RetrainTrainer):
    """Actor-critic retraining with an input-gradient penalty (Ross and Doshi-Velez 2018).

    Per map the loss is ``mean_s [ l_s + lambda ||d l_s / d z_s||^2 ]`` with ``l_s`` the A3C
    per-sample loss (:func:`gradband.agents.a2c.actor_critic_loss`, advantage detached as there); the
    penalty is differentiated by double backpropagation (``create_graph=True``). Everything else
    (rollouts, returns, clipping, optimiser, stop rule) is :class:`BatchedTrainer`'s.

    Only :meth:`loss` differs from :class:`BatchedTrainer`.
    """

    def __init__(self, *args: Any, gr_lambda: float = DEFAULT_GR_LAMBDA, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not (math.isfinite(gr_lambda) and gr_lambda >= 0):
            raise ConfigError(f"gr_lambda must be a finite number >= 0, got {gr_lambda}")
        self.gr_lambda = float(gr_lambda)
        self.last_penalty = math.nan
        """Mean penalty ``||d l / d z||^2`` per sample of the last update (before lambda)."""

    def penalised_loss(
        self, obs: torch.Tensor, actions: torch.Tensor, returns: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
        """Per-map penalised loss (M,), per-sample penalty (M, S) and the loss parts.

        ``obs`` (M, S, obs_dim) int64, ``actions`` and ``returns`` (M, S).

        The observation is integer (``[x, y, flags]``, looked up in embedding tables), so the
        input gradient is taken with respect to the network's continuous first-layer input
        code instead: ``z``, the summed embedding vector of the observation (position code +
        flag code), before the ReLU (:meth:`ActorCritic.code`, which adds the first-layer bias:
        ``d l / d (z + b1) = d l / d z``). Each sample's ``z`` enters only its own loss, so the
        gradient of the summed loss gives every sample's own gradient. ``create_graph=True``
        keeps that gradient differentiable (double backpropagation) so the penalty trains the
        parameters.
        """
        logits, values, z = forward_with_code(self.model, obs, self.nets)
        loss, parts = actor_critic_loss(logits, values, actions, returns, self.config)
        if self.gr_lambda == 0.0:
            pen = torch.zeros_like(loss)
            return loss.mean(dim=1), pen, parts
        (grad_z,) = torch.autograd.grad(loss.sum(), z, create_graph=True)
        pen = grad_z.pow(2).sum(-1)
        return (loss + self.gr_lambda * pen).mean(dim=1), pen, parts

    def loss(
        self, obs: torch.Tensor, actions: torch.Tensor, returns: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """:meth:`BatchedTrainer.loss` with the input-gradient penalty (:meth:`penalised_loss`)."""
        per_map, pen, parts = self.penalised_loss(obs, actions, returns)
        self.last_penalty = float(pen.detach().mean())
        return per_map, {**parts, "input_gradient_penalty": pen}
