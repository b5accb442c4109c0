"""Factories for the ``py:package.module:factory`` agent form (tests/test_adapters.py loads them
as ``py:agent_factories:NAME``; pytest puts tests/ on sys.path)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from gradband.agents.adapters import CallableAgent
from gradband.world.env import EnvConfig


class TinyActorCritic(nn.Module):
    """Observations (B, obs_dim) -> (logits (B, A), values (B,))."""

    def __init__(self, obs_dim: int = 6, n_actions: int = 4) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.body = nn.Linear(obs_dim, 8)
        self.pi = nn.Linear(8, n_actions)
        self.v = nn.Linear(8, 1)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = torch.tanh(self.body(obs))
        return self.pi(h), self.v(h).squeeze(-1)


def torch_policy() -> nn.Module:
    """A torch module with a critic, for the perceptive 4-move preset."""
    return TinyActorCritic()


def go_right(obs: np.ndarray) -> np.ndarray:
    """Always action 1 (right)."""
    return np.ones(len(obs), dtype=np.int64)


def callable_policy() -> Any:
    """A plain callable (observations -> actions)."""
    return go_right


def agent_with_config(env_config: EnvConfig) -> CallableAgent:
    """A ready agent; takes env_config, so load_agent passes it."""
    return CallableAgent(go_right, env_config)


def broken() -> Any:
    raise RuntimeError("no agent today")


def not_an_agent() -> Any:
    return 42


NOT_CALLABLE = 3
