"""Fused CPU kernels (Numba) for the batched trainer's hot loop: the same numbers, fewer passes.

The batched trainer (:mod:`gradband.agents.a2c`) evaluates tiny networks (one lookup-table first layer,
a 64-unit hidden layer, 5 outputs) on thousands of samples per update. In PyTorch every step of
that is a separate operation over a (samples, hidden) tensor, and the update was bound by those
passes over memory, not by arithmetic (``python benchmarks/bench_train.py throughput``: 1.2 % of
the machine's matmul rate). These kernels do the per-sample work in one loop each, keeping a
sample's hidden vector in registers:

- :func:`lookup_rows`: each observation's rows of the lookup table from the environment's cell
  and blocked-direction byte (:meth:`gradband.agents.models.ActorCritic.rows_of_cells`);
- :func:`heads`: policy logits and value of B observations given their table rows (the rollout's
  forward pass; :meth:`gradband.agents.models.ActorCritic.forward` with ``rows``), and
  :func:`sample_actions`: the action ``argmax(logits + noise)`` (Gumbel-max sampling);
- :func:`n_step_returns`: :func:`gradband.agents.a2c.n_step_returns` on NumPy arrays;
- :func:`actor_critic_grads`: A3C's loss (:func:`gradband.agents.a2c.actor_critic_loss`, mean over each
  agent's samples, summed over agents with weights) differentiated by hand: the gradients of the
  compact table rows, the first-layer bias and the heads, as ``backward`` would give them;
- :func:`compact_rows`: the distinct table rows a batch uses and each sample's positions among
  them, and :func:`clip_per_network`: per-network gradient clipping
  (:func:`gradband.agents.a2c.clip_grad_norm_per_model`);
- :func:`row_adam`: the lazy Adam step of :class:`gradband.agents.row_adam.RowAdam`, in place on the
  table and its moments (no gather and scatter of the touched rows);
The vectorised environment's own step kernels live one layer down, in
:mod:`gradband.world.env_kernels`.

This module and :mod:`gradband.world.env_kernels` are the only ones that import Numba, and the
others import them where they first call a kernel, so a process that never does (the faithful A3C's worker processes) does not pay for
importing Numba.

The PyTorch path stays the reference: tests check that both give the same outputs, gradients and
updates (to float32 rounding; the sums run in another order), and the trainer falls back to it
where the kernels do not apply (the ``fourier`` encoding, a subclass with its own loss,
``TrainConfig.kernels = "torch"``). Compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

# Reassociation lets the compiler vectorise the sums over the hidden units; no assumption that
# values are finite, so a diverging agent's inf / nan propagate instead of being optimised away.
_FASTMATH = {"reassoc", "contract", "arcp", "nsz"}


@numba.njit(cache=True)
def lookup_rows(
    cell: NDArray[np.int64],
    blocked: NDArray[np.int64],
    net: NDArray[np.int64],
    rows_per_model: int,
    kinds: NDArray[np.int64],
    offsets: NDArray[np.int64],
    width: int,
    out: NDArray[np.int64],
) -> None:
    """Table rows (B, L) into ``out``: part q of sample i is row ``net[i] * rows_per_model +
    offsets[q] + v`` with v, by ``kinds[q]``: 0 the column ``cell % width``, 1 the row
    ``cell // width``, 2 the cell, 3 the blocked-direction byte ``blocked[i]``."""
    for i in range(cell.shape[0]):
        base, c = net[i] * rows_per_model, cell[i]
        for q in range(kinds.shape[0]):
            k = kinds[q]
            v = c % width if k == 0 else (c // width if k == 1 else (c if k == 2 else blocked[i]))
            out[i, q] = base + offsets[q] + v


@numba.njit(cache=True, fastmath=_FASTMATH, inline="always")
def _forward_one(
    table: NDArray[np.float32],
    rows: NDArray[np.int64],
    m: int,
    b1: NDArray[np.float32],
    w_t: NDArray[np.float32],
    b_head: NDArray[np.float32],
    z: NDArray[np.float32],
    h: NDArray[np.float32],
    out: NDArray[np.float32],
) -> None:
    """One sample through network ``m``: ``z = b1 + sum of its rows`` (``rows``, (L,)),
    ``h = relu(z)``, ``out = w_t h + b_head`` (A + 1, the value unscaled)."""
    hid = table.shape[1]
    for j in range(hid):
        z[j] = b1[m, j]
    for q in range(rows.shape[0]):
        r = rows[q]
        for j in range(hid):
            z[j] += table[r, j]
    for j in range(hid):
        h[j] = max(z[j], np.float32(0.0))
    for a in range(w_t.shape[1]):
        acc = np.float32(0.0)
        for j in range(hid):
            acc += w_t[m, a, j] * h[j]
        out[a] = acc + b_head[m, a]


@numba.njit(cache=True, fastmath=_FASTMATH)
def heads(
    table: NDArray[np.float32],
    rows: NDArray[np.int64],
    net: NDArray[np.int64],
    b1: NDArray[np.float32],
    w_t: NDArray[np.float32],
    b_head: NDArray[np.float32],
    value_scale: float,
    out: NDArray[np.float32],
) -> None:
    """Outputs of B samples into ``out`` (B, A + 1): logits, then the value.

    ``table`` (R, H) the lookup rows, ``rows`` (B, L) each sample's rows of it, ``net`` (B,)
    each sample's network; per network ``b1`` (M, H), ``w_t`` (M, A + 1, H) the heads'
    weights transposed, ``b_head`` (M, A + 1). ``h = relu(b1 + sum of rows)``,
    ``out = w_t h + b_head``, the value column times ``value_scale``.
    """
    hid = table.shape[1]
    z, h = np.empty(hid, dtype=np.float32), np.empty(hid, dtype=np.float32)
    for i in range(rows.shape[0]):
        _forward_one(table, rows[i], net[i], b1, w_t, b_head, z, h, out[i])
        out[i, -1] *= np.float32(value_scale)


@numba.njit(cache=True, fastmath=_FASTMATH)
def sample_actions(
    table: NDArray[np.float32],
    rows: NDArray[np.int64],
    net: NDArray[np.int64],
    b1: NDArray[np.float32],
    w_t: NDArray[np.float32],
    b_head: NDArray[np.float32],
    noise: NDArray[np.float32],
    actions: NDArray[np.int64],
) -> None:
    """``actions[i] = argmax_a (logits[i, a] + noise[i, a])`` (arguments as :func:`heads`;
    Gumbel(0, 1) noise samples the softmax policy, zero noise is greedy; the first maximum on
    ties, as ``torch.argmax``)."""
    hid, n_act = table.shape[1], w_t.shape[1] - 1
    z, h = np.empty(hid, dtype=np.float32), np.empty(hid, dtype=np.float32)
    out = np.empty(n_act + 1, dtype=np.float32)
    for i in range(rows.shape[0]):
        _forward_one(table, rows[i], net[i], b1, w_t, b_head, z, h, out)
        best, arg = out[0] + noise[i, 0], 0
        for a in range(1, n_act):
            v = out[a] + noise[i, a]
            if v > best:
                best, arg = v, a
        actions[i] = arg


@numba.njit(cache=True)
def n_step_returns(
    rewards: NDArray[np.float32],
    terminated: NDArray[np.bool_],
    truncated: NDArray[np.bool_],
    truncated_value: NDArray[np.float32],
    bootstrap: NDArray[np.float32],
    gamma: float,
    out: NDArray[np.float32],
) -> None:
    """:func:`gradband.agents.a2c.n_step_returns` into ``out``: inputs (T, B), ``bootstrap`` (B,)."""
    g = np.float32(gamma)
    for b in range(rewards.shape[1]):
        ret = bootstrap[b]
        for t in range(rewards.shape[0] - 1, -1, -1):
            cont = truncated_value[t, b] if truncated[t, b] else ret
            ret = rewards[t, b] + g * (np.float32(0.0) if terminated[t, b] else cont)
            out[t, b] = ret


@numba.njit(cache=True, fastmath=_FASTMATH)
def actor_critic_grads(
    table: NDArray[np.float32],
    rows: NDArray[np.int64],
    grad_rows: NDArray[np.int64],
    nets: NDArray[np.int64],
    b1: NDArray[np.float32],
    w_t: NDArray[np.float32],
    b_head: NDArray[np.float32],
    actions: NDArray[np.int64],
    returns: NDArray[np.float32],
    weight: NDArray[np.float32],
    entropy_coef: float,
    value_coef: float,
    value_scale: float,
    g_table: NDArray[np.float32],
    g_b1: NDArray[np.float32],
    g_w_t: NDArray[np.float32],
    g_b_head: NDArray[np.float32],
    sums: NDArray[np.float64],
) -> None:
    """Gradient of ``sum_k weight[k] * mean_s loss(k, s)`` (A3C's per-sample loss) by hand.

    K agents of S samples each: sample ``i = k * S + s`` has rows ``rows[i]`` (L) of ``table``
    (R, H), whose gradients go to rows ``grad_rows[i]`` of ``g_table`` (U, H) (the compact
    positions, :func:`compact_rows`), action ``actions[i]`` and n-step return ``returns[i]``,
    and is seen by network ``nets[k]`` (parameters as in :func:`heads`). The gradients are
    *added* to ``g_table``, ``g_b1`` (M, H), ``g_w_t`` (M, A + 1, H) and ``g_b_head`` (M, A + 1), which the
    caller zeroes; agents of weight 0 add nothing. ``sums`` (K, 3) receives each agent's sums
    over its samples of the policy loss, value loss and entropy (for logging).

    Per sample, with ``z = b1 + sum of rows``, ``h = relu(z)``, logits ``l`` and value ``v``:
    ``loss = -log pi_a A - beta H(pi) + c_v (R - v)^2 / 2`` with the advantage ``A = R - v``
    held constant (as :func:`gradband.agents.a2c.actor_critic_loss` detaches it), so
    ``d loss / d l_j = -A (1[j = a] - pi_j) + beta pi_j (log pi_j + H)`` and
    ``d loss / d v = c_v (v - R)``.
    """
    n_agents, hid = nets.shape[0], table.shape[1]
    n_out = w_t.shape[1]
    n_act = n_out - 1
    per = rows.shape[0] // n_agents
    z = np.empty(hid, dtype=np.float32)
    h = np.empty(hid, dtype=np.float32)
    dz = np.empty(hid, dtype=np.float32)
    out = np.empty(n_out, dtype=np.float32)
    logp = np.empty(n_act, dtype=np.float32)
    dout = np.empty(n_out, dtype=np.float32)
    beta, c_v, scale = np.float32(entropy_coef), np.float32(value_coef), np.float32(value_scale)
    zero = np.float32(0.0)
    for k in range(n_agents):
        m = nets[k]
        wk = weight[k] / np.float32(per)
        for s in range(per):
            i = k * per + s
            _forward_one(table, rows[i], m, b1, w_t, b_head, z, h, out)
            v = out[n_act] * scale
            top = out[0]
            for a in range(1, n_act):
                top = max(top, out[a])
            se = zero
            for a in range(n_act):
                se += math.exp(out[a] - top)
            lse = math.log(se)
            ent = zero
            for a in range(n_act):
                logp[a] = out[a] - top - lse
                ent -= math.exp(logp[a]) * logp[a]
            act, ret = actions[i], returns[i]
            adv = ret - v
            sums[k, 0] += -logp[act] * adv
            sums[k, 1] += np.float32(0.5) * adv * adv
            sums[k, 2] += ent
            if wk == zero:
                continue
            for a in range(n_act):
                p = math.exp(logp[a])
                onehot = np.float32(1.0) if a == act else zero
                dout[a] = wk * (-adv * (onehot - p) + beta * p * (logp[a] + ent))
            dout[n_act] = wk * c_v * (v - ret) * scale
            for j in range(hid):
                dz[j] = zero
            for a in range(n_out):
                g_b_head[m, a] += dout[a]
                for j in range(hid):
                    g_w_t[m, a, j] += dout[a] * h[j]
                    dz[j] += dout[a] * w_t[m, a, j]
            for j in range(hid):
                if z[j] <= zero:
                    dz[j] = zero
                g_b1[m, j] += dz[j]
            for q in range(grad_rows.shape[1]):
                r = grad_rows[i, q]
                for j in range(hid):
                    g_table[r, j] += dz[j]


@numba.njit(cache=True)
def compact_rows(
    rows: NDArray[np.int64], pos: NDArray[np.int64], used: NDArray[np.int64], index: NDArray[np.int64]
) -> int:
    """The distinct rows in ``rows`` (N, L), in order of first occurrence, into ``used[:U]``;
    each entry's position among them into ``index`` (N, L); returns U. ``pos`` (rows of the
    table,) is scratch that must be all -1 and is left so."""
    n_used = 0
    for i in range(rows.shape[0]):
        for q in range(rows.shape[1]):
            r = rows[i, q]
            if pos[r] < 0:
                pos[r] = n_used
                used[n_used] = r
                n_used += 1
            index[i, q] = pos[r]
    for u in range(n_used):
        pos[used[u]] = -1
    return n_used


@numba.njit(cache=True)
def clip_per_network(
    g_table: NDArray[np.float32],
    used: NDArray[np.int64],
    rows_per_model: int,
    g_b1: NDArray[np.float32],
    g_w_t: NDArray[np.float32],
    g_b_head: NDArray[np.float32],
    max_norm: float,
    norms: NDArray[np.float64],
) -> None:
    """Scale each network's gradient to norm at most ``max_norm``, in place (the factor
    ``min(1, max_norm / (norm + 1e-6))`` of :func:`gradband.agents.a2c.clip_grad_norm_per_model`); its
    norms into ``norms`` (M,). Row u of ``g_table`` belongs to network ``used[u] //
    rows_per_model``; the dense gradients are per network (first axis)."""
    n_models = g_b1.shape[0]
    sq = np.zeros(n_models)
    for m in range(n_models):
        acc = 0.0
        for j in range(g_b1.shape[1]):
            acc += g_b1[m, j] * g_b1[m, j]
        for a in range(g_w_t.shape[1]):
            acc += g_b_head[m, a] * g_b_head[m, a]
            for j in range(g_w_t.shape[2]):
                acc += g_w_t[m, a, j] * g_w_t[m, a, j]
        sq[m] = acc
    for u in range(used.shape[0]):
        m = used[u] // rows_per_model
        for j in range(g_table.shape[1]):
            sq[m] += g_table[u, j] * g_table[u, j]
    scale = np.empty(n_models, dtype=np.float32)
    for m in range(n_models):
        norms[m] = math.sqrt(sq[m])
        scale[m] = min(1.0, max_norm / (norms[m] + 1e-6))
    for m in range(n_models):
        if scale[m] < 1.0:
            for j in range(g_b1.shape[1]):
                g_b1[m, j] *= scale[m]
            for a in range(g_w_t.shape[1]):
                g_b_head[m, a] *= scale[m]
                for j in range(g_w_t.shape[2]):
                    g_w_t[m, a, j] *= scale[m]
    for u in range(used.shape[0]):
        f = scale[used[u] // rows_per_model]
        if f < 1.0:
            for j in range(g_table.shape[1]):
                g_table[u, j] *= f


@numba.njit(cache=True, fastmath=_FASTMATH)
def row_adam(
    table: NDArray[np.float32],
    exp_avg: NDArray[np.float32],
    exp_avg_sq: NDArray[np.float32],
    rows: NDArray[np.int64],
    grad: NDArray[np.float32],
    lr: float,
    beta1: float,
    beta2: float,
    eps: float,
    step: float,
) -> None:
    """One Adam step (PyTorch's formula, bias-corrected, step ``step``) on ``table[rows]``, in
    place, with gradient ``grad`` (U, D); the moments of other rows are left as they are."""
    step_size = np.float32(lr / (1.0 - beta1**step))
    inv_bc2 = np.float32(1.0 / math.sqrt(1.0 - beta2**step))
    b1, b2 = np.float32(beta1), np.float32(beta2)
    c1, c2, e = np.float32(1.0 - beta1), np.float32(1.0 - beta2), np.float32(eps)
    for i in range(rows.shape[0]):
        r = rows[i]
        for j in range(table.shape[1]):
            g = grad[i, j]
            mo = b1 * exp_avg[r, j] + c1 * g
            sq = b2 * exp_avg_sq[r, j] + c2 * g * g
            exp_avg[r, j] = mo
            exp_avg_sq[r, j] = sq
            table[r, j] -= step_size * mo / (math.sqrt(sq) * inv_bc2 + e)


def warm_up() -> float:
    """Compile (or load from the disk cache) every kernel for the argument types the trainer
    uses (and the vectorised environment's step kernels), by calling each once on tiny inputs; returns the seconds it took. A process pays this
    once (about 0.5-1 s on the development machine, BENCHMARKS.md); benchmarks call it before
    timing, as they import libraries before timing."""
    import time

    t = time.perf_counter()
    f32, i64 = np.float32, np.int64
    table, rows, net = np.zeros((2, 2), f32), np.zeros((1, 1), i64), np.zeros(1, i64)
    b1, w_t, b_head = np.zeros((1, 2), f32), np.zeros((1, 5, 2), f32), np.zeros((1, 5), f32)
    lookup_rows(net, net, net, 1, np.zeros(1, i64), np.zeros(1, i64), 1, rows)
    heads(table, rows, net, b1, w_t, b_head, 1.0, np.zeros((1, 5), f32))
    sample_actions(table, rows, net, b1, w_t, b_head, np.zeros((1, 4), f32), np.zeros(1, i64))
    flags = np.zeros((1, 1), np.bool_)
    n_step_returns(
        np.zeros((1, 1), f32), flags, flags, np.zeros((1, 1), f32), np.zeros(1, f32), 0.99, np.zeros((1, 1), f32)
    )
    actor_critic_grads(
        table,
        rows,
        rows,
        net,
        b1,
        w_t,
        b_head,
        np.zeros(1, i64),
        np.zeros(1, f32),
        np.ones(1, f32),
        0.01,
        0.5,
        1.0,
        np.zeros_like(table),
        np.zeros_like(b1),
        np.zeros_like(w_t),
        np.zeros_like(b_head),
        np.zeros((1, 3)),
    )
    used = np.zeros(1, i64)
    compact_rows(rows, np.full(2, -1, i64), used, np.zeros_like(rows))
    clip_per_network(table, used, 2, b1, w_t, b_head, 1.0, np.zeros(1))
    row_adam(table, np.zeros_like(table), np.zeros_like(table), net, np.zeros((1, 2), f32), 0.01, 0.9, 0.999, 1e-8, 1.0)
    from gradband.world import vec_env

    vec_env.warm_up()  # the environment's step kernels (gradband.world.env_kernels)
    return time.perf_counter() - t
