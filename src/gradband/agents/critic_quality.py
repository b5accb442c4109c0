"""How good is the critic CDG reads? Its value map against the exact value of the agent's own policy.

CDG (Chen et al., Section 4.1.1, Algorithm 1 step 1) reads the critic's value ``V(x, y)`` as a
white box and descends ``V_new = V_max - V`` from the start. Whether that descent means anything
depends on how close the critic is to a true value. The paper never measures it; this module does:

- :func:`policy_value`: the exact value of a *deterministic* policy (here the agent's greedy
  policy, the one the validation module rolls out) on the known grid MDP: deterministic moves,
  the environment's rewards (step cost, collision penalty, goal reward, optionally the shaping
  term), discount ``gamma`` (``TrainConfig.gamma``), the destination terminal, an infinite
  horizon (training bootstraps truncated episodes from the critic, so the critic's target is the
  untruncated return). Computed by following the successor chains with pointer doubling: after
  ``j`` rounds every cell holds the discounted sum of its next ``2^j`` rewards, so about a dozen
  vectorised NumPy rounds give the infinite sum to float64 rounding (``gamma^(2^j)`` below
  ``1e-17``), for all cells of all maps at once.
- :func:`critic_quality`: per map, the critic's mean absolute error against it, the error at the
  start cell, the true value's mean change per step (for scale), the share of spurious local
  maxima of the value map CDG reads, and how many cells' greedy chains reach the destination.
- :func:`descent_stats`: whether CDG's steepest descent left the start.

Units. The critic's raw output estimates the return of the reward it was trained on, the
*shaped* one when ``EnvConfig.shaping`` is on: with potential-based shaping
``F = gamma Phi(s') - Phi(s)`` and ``Phi = 0`` in terminal states (:mod:`gradband.world.env`) the
shaped return telescopes, so for any policy ``V_shaped(s) = V_unshaped(s) - Phi(s)`` (Ng, Harada
and Russell 1999; tested in ``tests/test_critic_quality.py`` by running the DP on both rewards).
:func:`gradband.agents.evaluate.value_map` with ``unshaped=True`` (CDG's default,
``CDGConfig.value = "unshaped"``) adds ``Phi`` back: it estimates ``V_unshaped``. The critic's
error is therefore the same in both units (``|raw + Phi - V_u| = |raw - V_s|``); the step change
and the local maxima are measured on the value map CDG reads (``value``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import NDArray

from gradband.errors import ConfigError
from gradband.world.env import EnvConfig, potential
from gradband.world.maps import GridMap, moves_for

if TYPE_CHECKING:
    from gradband.agents.models import ActorCritic

__all__ = [
    "CriticQuality",
    "PolicyValue",
    "ValueKind",
    "critic_error",
    "critic_outputs",
    "critic_quality",
    "descent_stats",
    "local_maxima",
    "policy_value",
    "quality_of",
]

ValueKind = Literal["unshaped", "raw"]
"""Which value map CDG reads: ``"unshaped"``: the critic's output with the shaping potential
added back (an estimate of the paper's return); ``"raw"``: the critic's output as it is."""

#: Cells per forward pass of :func:`critic_outputs` (bounds its memory on large batches).
_CHUNK_CELLS = 1 << 17


@dataclass(frozen=True)
class PolicyValue:
    """The exact value of a deterministic policy on a batch of maps of one size."""

    value: NDArray[np.float64]
    """(B, H, W) discounted return from each free cell; NaN on obstacles and at the destination
    (a terminal state: the agent is never observed there). With ``gamma = 1`` a cell whose chain
    never ends has NaN too (its return diverges)."""
    reaches: NDArray[np.bool_]
    """(B, H, W) the policy's chain from the cell reaches the destination."""
    successor: NDArray[np.int64]
    """(B, H, W) the flat cell ``y W + x`` the policy moves to; -1 for the destination (terminal),
    -2 for a collision that ends the episode (``collision="terminate"``), and on obstacles."""


def _agent_env(model: ActorCritic, env_config: EnvConfig | None) -> EnvConfig:
    """The agent's own environment settings, or ``env_config`` if it agrees with them
    (:func:`gradband.agents.models.agent_env_config`; imported here: this module loads PyTorch lazily)."""
    from gradband.agents.models import agent_env_config

    return agent_env_config(model, env_config)


def _as_batch(maps: GridMap | Sequence[GridMap]) -> list[GridMap]:
    out = [maps] if isinstance(maps, GridMap) else list(maps)
    if not out:
        raise ConfigError("need at least one map")
    if len({gm.shape for gm in out}) > 1:
        raise ConfigError("the maps must share one size")
    return out


def policy_value(
    maps: GridMap | Sequence[GridMap],
    actions: NDArray[np.integer],
    env_config: EnvConfig | None = None,
    gamma: float = 0.99,
    *,
    shaped: bool = False,
) -> PolicyValue:
    """Exact value of the deterministic policy ``actions`` (B, H, W) (or (H, W) for one map):
    ``actions[b, y, x]`` the move (index into :func:`gradband.world.maps.moves_for`) taken at
    cell ``(x, y)`` of map ``b``.

    Rewards as :class:`gradband.world.env.GridPathEnv` gives them: ``-step_cost`` per step,
    ``-collision_penalty`` more for a move into an obstacle or off the map (the robot stays, or
    with ``collision="terminate"`` the episode ends), ``+goal_reward`` on arriving; ``shaped``
    adds ``shaping_gamma Phi(s') - Phi(s)`` (``Phi`` 0 in terminal states). Infinite horizon
    (module docstring).
    """
    cfg = env_config if env_config is not None else EnvConfig()
    batch = _as_batch(maps)
    if not 0.0 < gamma <= 1.0:
        raise ConfigError(f"gamma must be in (0, 1], got {gamma}")
    b = len(batch)
    h, w = batch[0].shape
    n = h * w
    act = np.asarray(actions, dtype=np.int64).reshape(b, h, w)
    moves = np.asarray(moves_for(cfg.connectivity), dtype=np.int64)
    if act.min() < 0 or act.max() >= len(moves):
        raise ConfigError(f"actions must lie in 0..{len(moves) - 1}")
    free = np.stack([gm.free for gm in batch])
    goal = np.array([gm.goal[1] * w + gm.goal[0] for gm in batch], dtype=np.int64)
    ys, xs = np.divmod(np.arange(n, dtype=np.int64), w)
    nx = xs[None, :] + moves[act.reshape(b, n), 0]
    ny = ys[None, :] + moves[act.reshape(b, n), 1]
    inside = (nx >= 0) & (nx < w) & (ny >= 0) & (ny < h)
    target = np.where(inside, ny * w + nx, 0)
    moved = inside & np.take_along_axis(free.reshape(b, n), target, axis=1)
    here = np.broadcast_to(np.arange(n, dtype=np.int64), (b, n))
    # Nodes of map b: its n cells, then two absorbing terminals: n (destination), n + 1 (ended
    # by a collision; also the successor of obstacle cells, whose value is discarded).
    goal_t, fail_t = n, n + 1
    reward = np.full((b, n), -cfg.step_cost, dtype=np.float64)
    reward[~moved] -= cfg.collision_penalty
    succ = np.where(moved, target, here if cfg.collision == "block" else fail_t)
    arrive = moved & (target == goal[:, None])
    reward[arrive] += cfg.goal_reward
    succ = np.where(arrive, goal_t, succ)
    if shaped and cfg.shaping:
        phi = np.stack([potential(gm, cfg).ravel() for gm in batch])
        phi_next = np.where(succ < n, np.take_along_axis(phi, np.minimum(succ, n - 1), axis=1), 0.0)
        reward += cfg.shaping_gamma * phi_next - phi
    dead = ~free.reshape(b, n) | (here == goal[:, None])
    succ = np.where(dead, fail_t, succ)
    reward[dead] = 0.0
    nodes = n + 2
    ptr = np.concatenate([succ, np.full((b, 1), goal_t), np.full((b, 1), fail_t)], axis=1)
    ptr = ptr + (np.arange(b, dtype=np.int64) * nodes)[:, None]
    acc = np.concatenate([reward, np.zeros((b, 2))], axis=1).ravel()
    ptr = ptr.ravel()
    # Pointer doubling: acc = sum of the next 2^j discounted rewards, ptr = the node 2^j steps on.
    rounds = max(1, math.ceil(math.log2(nodes + 1)))
    if gamma < 1.0:
        rounds = max(rounds, math.ceil(math.log2(40.0 / -math.log(gamma))) + 1)  # gamma^(2^j) < e^-40
    g = gamma
    for _ in range(rounds):
        acc = acc + g * acc[ptr]
        ptr = ptr[ptr]
        g = g * g
    end = (ptr.reshape(b, nodes) - (np.arange(b) * nodes)[:, None])[:, :n]
    reaches = (end == goal_t) & ~dead
    value = acc.reshape(b, nodes)[:, :n].copy()
    value[dead] = np.nan
    if gamma == 1.0:
        value[(end < n) & ~dead] = np.nan  # a chain that never ends: its undiscounted return diverges
    out_succ = np.where(succ == goal_t, -1, np.where(succ == fail_t, -2, succ))
    out_succ[dead] = -2
    return PolicyValue(value.reshape(b, h, w), reaches.reshape(b, h, w), out_succ.reshape(b, h, w))


def critic_outputs(
    model: ActorCritic,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    *,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """The greedy action and the critic's raw output at every cell: ``(actions, raw)``, each
    (B, H, W). Each cell is observed as the environment shows it (as
    :func:`gradband.agents.evaluate.value_map` does); the greedy action is the argmax of the
    policy's logits (the first of equal ones, as the greedy rollout takes it)."""
    import torch

    from gradband.agents.evaluate import network_index
    from gradband.agents.models import check_maps_fit
    from gradband.world.vec_env import VecGridEnv

    cfg = _agent_env(model, env_config)
    batch = _as_batch(maps)
    check_maps_fit(model, batch)
    h, w = batch[0].shape
    hw = h * w
    netidx = network_index(net, len(batch), model)
    actions = np.empty((len(batch), hw), dtype=np.int64)
    raw = np.empty((len(batch), hw), dtype=np.float64)
    step = max(1, _CHUNK_CELLS // hw)
    with torch.no_grad():
        for lo in range(0, len(batch), step):
            part = batch[lo : lo + step]
            venv = VecGridEnv(part, hw, cfg, rewards=False)
            venv.cell[:] = np.tile(np.arange(hw, dtype=np.int64), len(part))
            obs = torch.from_numpy(venv.observe().astype(np.int64))
            nets = torch.from_numpy(np.repeat(netidx[lo : lo + step], hw))
            logits, v = model.forward_indexed(obs, nets)
            actions[lo : lo + len(part)] = logits.argmax(-1).numpy().reshape(len(part), hw)
            raw[lo : lo + len(part)] = v.numpy().reshape(len(part), hw)
    return actions.reshape(-1, h, w), raw.reshape(-1, h, w)


def local_maxima(values: NDArray[np.floating], cells: NDArray[np.bool_], free: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(H, W): the ``cells`` (a mask) with at least one free 4-neighbour whose value is ``>=``
    every free 4-neighbour's (a plateau counts: the descent has no way up from it)."""
    h, w = values.shape
    v = np.asarray(values, dtype=np.float64)
    pad_v = np.full((h + 2, w + 2), -np.inf)
    pad_v[1:-1, 1:-1] = np.where(free, v, -np.inf)
    pad_f = np.zeros((h + 2, w + 2), dtype=np.bool_)
    pad_f[1:-1, 1:-1] = free
    best = np.full((h, w), -np.inf)
    any_free = np.zeros((h, w), dtype=np.bool_)
    for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
        best = np.maximum(best, pad_v[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w])
        any_free |= pad_f[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
    return cells & any_free & (v >= best)


@dataclass(frozen=True)
class CriticQuality:
    """The critic of one agent against its own greedy policy's exact value (module docstring).

    The evaluated cells are the free cells from which the destination can be reached (BFS), the
    destination excluded: the cells the agent can be in and the critic is trained on.
    """

    mean_error: float
    """Mean |critic - true value| over the evaluated cells whose greedy chain reaches the
    destination (the same in raw and unshaped units). Cells whose greedy chain loops are left
    out: the greedy value there is that of bumping into a wall for ever (about -6), while the
    critic estimates the value of the sampled policy, which escapes such loops; their share is
    ``1 - greedy_reach``."""
    start_error: float
    """|critic - true value| at the start cell."""
    step_change: float
    """Mean |V(s) - V(s')| of the true value, in the units of the value map CDG reads, over the
    evaluated cells whose greedy move goes to another free cell (not the destination): the scale
    against which the error matters (CDG follows differences of V between neighbouring cells)."""
    spurious_maxima: float
    """Share of the evaluated cells that are local maxima (:func:`local_maxima`) of the value map
    CDG reads: cells the descent on ``V_new`` cannot leave uphill (the destination, never one of
    them, counts as higher than every cell)."""
    greedy_reach: float
    """Share of the evaluated cells whose greedy chain reaches the destination."""
    cells: int
    """Number of evaluated cells."""


def quality_of(
    gm: GridMap,
    raw: NDArray[np.floating],
    actions: NDArray[np.integer],
    env_config: EnvConfig | None = None,
    gamma: float = 0.99,
    value: ValueKind = "unshaped",
) -> CriticQuality:
    """:class:`CriticQuality` of one map from the critic's raw output (H, W) and the greedy
    actions (H, W) (pure NumPy; :func:`critic_quality` reads both off a model)."""
    cfg = env_config if env_config is not None else EnvConfig()
    if value not in ("unshaped", "raw"):
        raise ConfigError(f"value must be 'unshaped' or 'raw', got {value!r}")
    pv = policy_value(gm, actions, cfg, gamma)
    true_u = pv.value[0]
    phi = potential(gm, cfg) if cfg.shaping else np.zeros(gm.shape)
    # The value map CDG reads, and the true value in its units (module docstring: V_s = V_u - Phi).
    read = np.asarray(raw, dtype=np.float64) + (phi if value == "unshaped" else 0.0)
    true = true_u if value == "unshaped" else true_u - phi
    dist = gm.distance_field(cfg.connectivity)
    cells = (dist > 0) & gm.free
    err = np.abs(read - true)
    ok = cells & pv.reaches[0] & np.isfinite(err)
    sx, sy = gm.start
    succ = pv.successor[0]
    step = cells & (succ >= 0) & (succ != np.arange(gm.height * gm.width).reshape(gm.shape))
    nxt = true.ravel()[np.where(step, succ, 0)]
    change = np.abs(true - nxt)[step & np.isfinite(true)]
    n = int(cells.sum())
    # The destination counts as higher than any cell: its neighbours are where the descent should
    # end (the critic is never trained on the terminal cell itself, so its own output there is
    # arbitrary).
    above = read.copy()
    above[gm.goal[1], gm.goal[0]] = np.inf
    maxima = local_maxima(above, cells, gm.free)
    return CriticQuality(
        mean_error=float(err[ok].mean()) if ok.any() else math.nan,
        start_error=float(err[sy, sx]),
        step_change=float(change.mean()) if change.size else math.nan,
        spurious_maxima=float(maxima.sum() / n) if n else math.nan,
        greedy_reach=float(pv.reaches[0][cells].mean()) if n else math.nan,
        cells=n,
    )


def critic_quality(
    model: ActorCritic,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    gamma: float = 0.99,
    *,
    value: ValueKind = "unshaped",
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
) -> list[CriticQuality]:
    """:class:`CriticQuality` of every map's agent (``net`` as in
    :func:`gradband.agents.evaluate.value_map`), ``gamma`` the training's discount
    (``TrainConfig.gamma``), ``value`` the value map CDG reads (``CDGConfig.value``)."""
    cfg = _agent_env(model, env_config)
    batch = _as_batch(maps)
    actions, raw = critic_outputs(model, batch, cfg, net=net)
    return [quality_of(gm, raw[i], actions[i], cfg, gamma, value) for i, gm in enumerate(batch)]


def critic_error(
    model: ActorCritic,
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    gamma: float = 0.99,
    *,
    net: int | Sequence[int] | NDArray[np.integer] | None = None,
) -> NDArray[np.float64]:
    """(B,) :attr:`CriticQuality.mean_error` of every map's agent (NaN where no cell's greedy
    chain reaches the destination), in one batched pass (the stop
    rule ``TrainConfig.stop = "converged_critic"`` of :mod:`gradband.agents.a2c` calls this)."""
    cfg = _agent_env(model, env_config)
    batch = _as_batch(maps)
    actions, raw = critic_outputs(model, batch, cfg, net=net)
    pv = policy_value(batch, actions, cfg, gamma, shaped=True)  # the critic's own (raw) units
    out = np.empty(len(batch))
    for i, gm in enumerate(batch):
        cells = (gm.distance_field(cfg.connectivity) > 0) & gm.free & pv.reaches[i]
        err = np.abs(raw[i] - pv.value[i])[cells]
        err = err[np.isfinite(err)]
        out[i] = float(err.mean()) if err.size else math.nan
    return out


def descent_stats(result: Any) -> tuple[bool, int]:
    """``(left_start, n_points)`` of CDG's steepest descent (``result`` a
    :class:`gradband.attack.cdg.CDGResult`, untyped here: the agents layer does not import the
    attack layer; its :class:`gradband.attack.gradient_function.DescentPath`):
    whether any recorded point lies more than half a cell from the start (else the fitted
    "gradient function" rests on the start and the destination alone), and the number of points."""
    pts = np.asarray(result.gradient.descent.points, dtype=np.float64)
    moved = float(np.hypot(*(pts - pts[0]).T).max()) if len(pts) else 0.0
    return moved > 0.5, int(len(pts))
