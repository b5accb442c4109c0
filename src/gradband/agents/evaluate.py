"""Evaluation API: roll agents out on maps, and read their value maps (the paper's white box).

:func:`rollout` runs any number of maps of one size in one vectorised call, each with the network
of a stacked :class:`~gradband.agents.models.ActorCritic` that ``net`` names — many maps with one agent
each, or many perturbed copies of one map with the same agent (the validation module). It
returns, per map, ``T_total`` (steps until the destination or ``T_max``), ``A_actual`` (the final
position) and whether the destination was reached, as Algorithm 2 of the paper needs.

:func:`value_map` gives ``V(x, y)`` at every cell of a map, obstacles included.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

from gradband.agents.interface import Agent, agent_config, n_networks, require_values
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


def network_index(net: int | Sequence[int] | NDArray[np.integer] | None, n: int, model: Agent) -> NDArray[np.int64]:
    """The network of each of ``n`` maps: ``net`` per map, one network for all, or (None) network
    ``i`` for map ``i`` when the stack has one per map, network 0 when it has one (any agent but a
    gradband stack holds one, :func:`gradband.agents.interface.n_networks`)."""
    n_models = n_networks(model)
    if net is None:
        if n_models == 1:
            idx = np.zeros(n, dtype=np.int64)
        elif n_models == n:
            idx = np.arange(n, dtype=np.int64)
        else:
            raise ConfigError(f"model holds {n_models} networks for {n} maps: pass net=")
    elif isinstance(net, (int, np.integer)):
        idx = np.full(n, int(net), dtype=np.int64)
    else:
        idx = np.asarray(net, dtype=np.int64)
        if idx.shape != (n,):
            raise ConfigError(f"net must have one entry per map ({n}), got shape {idx.shape}")
    if n and (idx.min() < 0 or idx.max() >= n_models):
        raise ConfigError(f"net indices must lie in 0..{n_models - 1}")
    return idx


@torch.no_grad()
def rollout(
    model: Agent,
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
            ``b`` if the stack has one per map, network 0 if it has one). Or any
            :class:`~gradband.agents.interface.Agent` (ours): one network for all maps, stepped
            through its ``predict`` (``net`` may only be 0; ``kernels`` does not apply).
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
    if not isinstance(model, ActorCritic):
        return _rollout_agent(
            model,
            maps,
            env_config,
            net=net,
            greedy=greedy,
            seed=seed,
            max_steps=max_steps,
            record_trajectories=record_trajectories,
        )
    cfg = agent_env_config(model, env_config)
    if not maps:
        raise ConfigError("rollout needs at least one map")
    check_maps_fit(model, maps)
    if kernels not in ("fused", "torch"):
        raise ConfigError(f"kernels must be 'fused' or 'torch', got {kernels!r}")
    venv = VecGridEnv(maps, 1, cfg, rewards=False)
    netidx = torch.from_numpy(network_index(net, venv.num_envs, model))
    gen = torch.Generator().manual_seed(0 if seed is None else seed)
    params = model.kernel_params() if kernels == "fused" and model.has_fused_heads else None
    net_np = netidx.numpy()

    def act(active: NDArray[np.int64], obs: NDArray[np.int32]) -> NDArray[np.int64]:
        if greedy:
            noise = torch.zeros((active.size, venv.n_actions))
        else:  # Gumbel-max sampling
            u = torch.rand((active.size, venv.n_actions), generator=gen).clamp_(1e-9, 1.0)
            noise = -torch.log(-torch.log(u))
        if params is not None:
            rows = model.rows_of_cells(venv.cell[active], venv.blocked()[active], net_np[active])
            return model.fused_actions(rows, net_np[active], noise.numpy(), params)
        logits, _ = model.forward_indexed(torch.from_numpy(obs[active].astype(np.int64)), netidx[active])
        return (logits + noise).argmax(-1).numpy()

    return _episodes(venv, act, max_steps, record_trajectories)


def _episodes(
    venv: VecGridEnv,
    act: Callable[[NDArray[np.int64], NDArray[Any]], NDArray[np.integer]],
    max_steps: int | None,
    record_trajectories: bool,
) -> Rollouts:
    """One episode per environment of ``venv``: ``act(active, obs)`` gives the actions of the
    environments still running (indices ``active``) from all observations ``obs``; an environment
    stops being stepped once it terminates."""
    b = venv.num_envs
    limit = venv.max_steps if max_steps is None else min(max_steps, venv.max_steps)
    obs = venv.reset()
    done = np.zeros(b, dtype=np.bool_)
    total = np.full(b, limit, dtype=np.int32)
    reached = np.zeros(b, dtype=np.bool_)
    final = venv.cell.copy()
    traj = np.full((b, limit + 1), -1, dtype=np.int32) if record_trajectories else None
    if traj is not None:
        traj[:, 0] = venv.cell
    actions = np.zeros(b, dtype=np.int64)
    for t in range(limit):
        active = np.flatnonzero(~done)
        if active.size == 0:
            break
        actions[:] = 0
        actions[active] = act(active, obs)
        res = venv.step(actions)
        # The cells reached this step (before any auto-reset), for the still-active envs.
        final[active] = res.final_cell[active]
        if traj is not None:
            traj[active, t + 1] = res.final_cell[active]
        ended = res.terminated[active]
        reached[active] |= res.reached[active]
        total[active[ended]] = t + 1
        done[active[ended]] = True
        obs = res.obs
    fx, fy = final % venv.width, final // venv.width
    return Rollouts(total, np.stack([fx, fy], axis=1), reached, traj, venv.width)


def _check_one_network(agent: Agent, net: int | Sequence[int] | NDArray[np.integer] | None, n: int) -> None:
    """Any agent but a gradband stack is one network for all maps: ``net`` may only name network 0."""
    if net is None:
        return
    idx = np.asarray(net, dtype=np.int64).reshape(-1)
    if idx.size and (idx.min() != 0 or idx.max() != 0):
        raise ConfigError(f"{type(agent).__name__} is one network for all maps: net= can only be 0")
    if idx.size not in (1, n):
        raise ConfigError(f"net must have one entry per map ({n}), got {idx.size}")


@torch.no_grad()
def _rollout_agent(
    agent: Agent,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None,
    *,
    net: int | Sequence[int] | NDArray[np.integer] | None,
    greedy: bool,
    seed: int | None,
    max_steps: int | None,
    record_trajectories: bool,
) -> Rollouts:
    """:func:`rollout` of any :class:`~gradband.agents.interface.Agent` (ours): one
    ``agent.predict`` call per step over the environments still running. Sampled actions
    (``greedy=False``) come from the agent's own ``predict(obs, deterministic=False)``, run with
    PyTorch's global generator seeded by ``seed`` and restored afterwards (an agent drawing from
    another generator is not seeded)."""
    cfg = agent_config(agent, env_config)
    if not maps:
        raise ConfigError("rollout needs at least one map")
    _check_one_network(agent, net, len(maps))
    venv = VecGridEnv(maps, 1, cfg, rewards=False)

    def act(active: NDArray[np.int64], obs: NDArray[Any]) -> NDArray[np.integer]:
        a = np.asarray(agent.predict(obs[active], deterministic=greedy))
        if a.shape != (active.size,) or not np.issubdtype(a.dtype, np.integer):
            raise ConfigError(
                f"{type(agent).__name__}.predict returned {a.dtype} actions of shape {a.shape} "
                f"for {active.size} observations; expected ({active.size},) integers"
            )
        return a

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0 if seed is None else seed)
        return _episodes(venv, act, max_steps, record_trajectories)


@torch.no_grad()
def _value_map_agent(
    agent: Agent,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None,
    net: int | Sequence[int] | NDArray[np.integer] | None,
    unshaped: bool,
) -> NDArray[np.float32]:
    """:func:`value_map` of any :class:`~gradband.agents.interface.ValueAgent` (ours): every cell
    observed as the environment would show it, in one ``predict_values`` call per map."""
    require_values(agent, "the value map")
    cfg = agent_config(agent, env_config)
    _check_one_network(agent, net, len(maps))
    h, w = maps[0].shape
    hw = h * w
    out = np.empty((len(maps), hw), dtype=np.float32)
    for i, gm in enumerate(maps):
        venv = VecGridEnv([gm], hw, cfg, rewards=False)
        venv.cell[:] = np.arange(hw, dtype=np.int64)
        v = np.asarray(agent.predict_values(venv.observe()), dtype=np.float32)  # type: ignore[attr-defined]
        if v.shape != (hw,) or not np.isfinite(v).all():
            raise ConfigError(
                f"{type(agent).__name__}.predict_values returned shape {v.shape} (finite: {bool(np.isfinite(v).all())}) "
                f"for {hw} observations; expected ({hw},) finite values"
            )
        out[i] = v
    if unshaped and cfg.shaping:
        out += np.stack([potential(gm, cfg).ravel() for gm in maps]).astype(np.float32)
    return out.reshape(len(maps), h, w)


@torch.no_grad()
def value_map(
    model: Agent,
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

    Any other agent (ours, :class:`~gradband.agents.interface.ValueAgent`): its
    ``predict_values`` at every cell; one without a critic is refused. Its ``env_config`` states
    the reward it was trained on, so with ``shaping`` its critic estimates the shaped value and
    ``unshaped`` adds ``Phi`` back, as for gradband's own networks.
    """
    if not maps:
        raise ConfigError("value_map needs at least one map")
    h, w = maps[0].shape
    if any(gm.shape != (h, w) for gm in maps):
        raise ConfigError("value_map maps must share one size")
    if not isinstance(model, ActorCritic):
        return _value_map_agent(model, maps, env_config, net, unshaped)
    cfg = agent_env_config(model, env_config)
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
