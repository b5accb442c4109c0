"""Evaluation API: roll agents out on maps, and read their value maps (the paper's white box).

:func:`rollout` runs any number of maps of one size in one vectorised call, each with the network
of a stacked :class:`~gradband.agents.models.ActorCritic` that ``net`` names — many maps with one agent
each, or many perturbed copies of one map with the same agent (the validation module). It
returns, per map, ``T_total`` (steps until the destination or ``T_max``), ``A_actual`` (the final
position) and whether the destination was reached, as Algorithm 2 of the paper needs.

:func:`value_map` gives ``V(x, y)`` at every cell of a map, obstacles included.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch
from numpy.typing import NDArray

from gradband.agents.models import ActorCritic, agent_env_config, check_maps_fit
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig, potential
from gradband.world.maps import GridMap
from gradband.world.vec_env import VecGridEnv


@dataclass
class Rollouts:
    """Outcome of one rollout per map."""

    total_time: NDArray[np.int32]
    """(B,) T_total: steps taken until the destination, a terminating collision, or T_max."""
    final_position: NDArray[np.int64]
    """(B, 2) A_actual, the final cell (x, y)."""
    reached: NDArray[np.bool_]
    """(B,) whether the destination was reached."""
    trajectories: NDArray[np.int32] | None
    """(B, T+1) flat cells y * W + x visited (start first), padded with -1 after the end; None
    unless requested."""
    width: int
    """Map width, to turn flat cells back into (x, y)."""

    def trajectory(self, b: int) -> list[tuple[int, int]]:
        """Cells (x, y) visited by rollout ``b``, start included."""
        if self.trajectories is None:
            raise ConfigError("rollout was run without record_trajectories=True")
        cells = self.trajectories[b]
        cells = cells[cells >= 0]
        return [(int(c % self.width), int(c // self.width)) for c in cells]


def network_index(
    net: int | Sequence[int] | NDArray[np.integer] | None, n: int, model: ActorCritic
) -> NDArray[np.int64]:
    """The network of each of ``n`` maps: ``net`` per map, one network for all, or (None) network
    ``i`` for map ``i`` when the stack has one per map, network 0 when it has one."""
    if net is None:
        if model.n_models == 1:
            idx = np.zeros(n, dtype=np.int64)
        elif model.n_models == n:
            idx = np.arange(n, dtype=np.int64)
        else:
            raise ConfigError(f"model holds {model.n_models} networks for {n} maps: pass net=")
    elif isinstance(net, (int, np.integer)):
        idx = np.full(n, int(net), dtype=np.int64)
    else:
        idx = np.asarray(net, dtype=np.int64)
        if idx.shape != (n,):
            raise ConfigError(f"net must have one entry per map ({n}), got shape {idx.shape}")
    if n and (idx.min() < 0 or idx.max() >= model.n_models):
        raise ConfigError(f"net indices must lie in 0..{model.n_models - 1}")
    return idx


@torch.no_grad()
def rollout(
    model: ActorCritic,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    *,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
    greedy: bool = True,
    seed: int | None = None,
    max_steps: int | None = None,
    record_trajectories: bool = False,
    kernels: Literal["fused", "torch"] = "fused",
) -> Rollouts:
    """Roll out one episode per map, all maps (of one size) in one vectorised run.

    Args:
        model: a stack of networks; ``net[b]`` is the one that walks map ``b`` (default: network
            ``b`` if the stack has one per map, network 0 if it has one).
        maps: the maps; start, destination and obstacles come from each.
        env_config: the environment settings used in training; default (None) the agent's own
            (:func:`gradband.agents.models.agent_env_config`), and a different one is refused.
        greedy: argmax of the policy (default); else actions are sampled with ``seed``.
        max_steps: stop after this many steps (default the environment's T_max).
        record_trajectories: keep the visited cells.
        kernels: 'fused': the policy's forward pass by the fused kernel
            (:meth:`ActorCritic.fused_heads`, lookup encodings; same numbers to float32
            rounding); 'torch': :meth:`ActorCritic.forward_indexed`.
    """
    cfg = agent_env_config(model, env_config)
    if not maps:
        raise ConfigError("rollout needs at least one map")
    check_maps_fit(model, maps)
    venv = VecGridEnv(maps, 1, cfg, rewards=False)
    b = venv.num_envs
    netidx = torch.from_numpy(network_index(net, b, model))
    limit = venv.max_steps if max_steps is None else min(max_steps, venv.max_steps)
    gen = torch.Generator().manual_seed(0 if seed is None else seed)
    obs = venv.reset()
    done = np.zeros(b, dtype=np.bool_)
    total = np.full(b, limit, dtype=np.int32)
    reached = np.zeros(b, dtype=np.bool_)
    final = venv.cell.copy()
    traj = np.full((b, limit + 1), -1, dtype=np.int32) if record_trajectories else None
    if traj is not None:
        traj[:, 0] = venv.cell
    if kernels not in ("fused", "torch"):
        raise ConfigError(f"kernels must be 'fused' or 'torch', got {kernels!r}")
    params = model.kernel_params() if kernels == "fused" and model.has_fused_heads else None
    net_np = netidx.numpy()
    for t in range(limit):
        active = np.flatnonzero(~done)
        if active.size == 0:
            break
        if greedy:
            noise = torch.zeros((active.size, venv.n_actions))
        else:  # Gumbel-max sampling
            u = torch.rand((active.size, venv.n_actions), generator=gen).clamp_(1e-9, 1.0)
            noise = -torch.log(-torch.log(u))
        if params is not None:
            rows = model.rows_of_cells(venv.cell[active], venv.blocked()[active], net_np[active])
            act = torch.from_numpy(model.fused_actions(rows, net_np[active], noise.numpy(), params))
        else:
            logits, _ = model.forward_indexed(torch.from_numpy(obs[active].astype(np.int64)), netidx[active])
            act = (logits + noise).argmax(-1)
        actions = np.zeros(b, dtype=np.int64)
        actions[active] = act.numpy()
        res = venv.step(actions)
        # Positions reached this step (before any auto-reset), for the still-active envs.
        reached_cell = res.final_obs[:, 1].astype(np.int64) * venv.width + res.final_obs[:, 0]
        final[active] = reached_cell[active]
        if traj is not None:
            traj[active, t + 1] = reached_cell[active]
        ended = res.terminated[active]
        reached[active] |= res.reached[active]
        total[active[ended]] = t + 1
        done[active[ended]] = True
        obs = res.obs
    fx, fy = final % venv.width, final // venv.width
    return Rollouts(total, np.stack([fx, fy], axis=1), reached, traj, venv.width)


@torch.no_grad()
def value_map(
    model: ActorCritic,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    *,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
    unshaped: bool = True,
) -> NDArray[np.float32]:
    """The critic's V(x, y) at every cell of every map: (B, H, W), indexed [b, y, x].

    Each cell is observed as the environment would show it (position, plus the blocked flags
    for the perceptive preset); obstacle cells are evaluated too (the paper's value map covers
    the whole grid).

    With potential-based shaping the critic learns the shaped value ``V - Phi`` (Wiewiora 2003);
    ``unshaped=True`` (default) adds ``Phi`` back, giving the agent's estimate of the return of
    the paper's reward: lowest far from the destination and near obstacles, highest at the
    destination, as in the paper's value surfaces. On obstacle cells ``Phi`` is that of a cell
    one step beyond the farthest reachable one (:func:`gradband.world.env.potential`).

    ``env_config`` None (default) uses the agent's own settings (its shaping among them); a
    different one is refused (:func:`gradband.agents.models.agent_env_config`).
    """
    cfg = agent_env_config(model, env_config)
    if not maps:
        raise ConfigError("value_map needs at least one map")
    h, w = maps[0].shape
    if any(gm.shape != (h, w) for gm in maps):
        raise ConfigError("value_map maps must share one size")
    check_maps_fit(model, maps)
    b, hw = len(maps), h * w
    netidx = torch.from_numpy(network_index(net, b, model))
    # One environment per (map, cell), each placed on its cell, observed in one call.
    venv = VecGridEnv(maps, hw, cfg, rewards=False)
    venv.cell[:] = np.tile(np.arange(hw, dtype=np.int64), b)
    obs = torch.from_numpy(venv.observe().astype(np.int64))
    _, v = model.forward_indexed(obs, netidx.repeat_interleave(hw))
    out = v.numpy().reshape(b, hw).astype(np.float32)
    if unshaped and cfg.shaping:
        out += np.stack([potential(gm, cfg).ravel() for gm in maps]).astype(np.float32)
    return out.reshape(b, h, w)
