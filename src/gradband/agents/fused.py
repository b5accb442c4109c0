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

Reproducibility: the kernels compute the same bits on every x86-64 CPU (AVX-512, AVX2, SSE2
alone), although Numba compiles them for the host: they use no fast-math flag (so LLVM neither
reorders a sum nor fuses a multiply-add), and the one long sum, the heads' dot product, is
vectorised by hand in a fixed 16-lane order (:func:`_dot`, :func:`_dot16`) instead of by the
compiler at the host's vector width. Measured in ``benchmarks/bench_determinism.py`` against
the host-specific fast-math kernels they replaced (``GRADBAND_FAST_MATH=1``, :data:`FAST_MATH`);
what else the trainer needs for that: :mod:`gradband.agents.determinism`.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic, overload
from numpy.typing import NDArray

#: :data:`gradband.agents.determinism.FAST_MATH_ENV` (spelt out: that module imports this one).
FAST_MATH_ENV = "GRADBAND_FAST_MATH"
#: Whether this module's kernels were compiled as they were before they were made reproducible
#: (``GRADBAND_FAST_MATH=1`` when it was imported; module docstring, "Reproducibility"): with
#: LLVM's fast-math flags ``reassoc``, ``contract``, ``arcp`` and ``nsz`` for the host CPU, so
#: that the compiler orders the heads' sums by the host's vector width and fuses multiply-adds,
#: and the trained weights depend on the machine. Such kernels are not cached on disk (the cache
#: does not key on the flags). Meant for ``benchmarks/bench_determinism.py``.
FAST_MATH = os.environ.get(FAST_MATH_ENV, "") == "1"
# No fast-math flag by default: every float operation is rounded as IEEE 754 says, in the order
# the source gives, whatever the host's vector width or FMA; the one long sum (the heads' dot
# product, _dot) is vectorised by hand in a fixed order. No assumption that values are finite
# in either mode, so a diverging agent's inf / nan propagate instead of being optimised away.
_FASTMATH: set[str] | bool = {"reassoc", "contract", "arcp", "nsz"} if FAST_MATH else False
_CACHE = not FAST_MATH

#: Partial sums of :func:`_dot`: a property of the arithmetic (changing it changes the trained
#: weights, on every machine alike), not a tuning knob.
_LANES = 16


def _dot(w: NDArray[np.float32], h: NDArray[np.float32], n: int) -> float:
    """``sum_j w[j] h[j]`` over j < n (float32) in the order the compiled kernels use: 16 partial
    sums (lane l adds the products j = l, l + 16, ... of the first ``n - n % 16`` in turn), the
    lanes' halves added pairwise (lane l + 8 into lane l, then + 4, + 2, + 1), and the products
    of the last ``n % 16`` terms, summed in turn, added last. The reference; compiled code calls
    :func:`_dot16` (one 16-lane vector, the same numbers) on contiguous arrays."""
    f32 = np.float32
    lanes = np.zeros(_LANES, dtype=f32)
    full = n - n % _LANES
    for j0 in range(0, full, _LANES):
        for q in range(_LANES):
            lanes[q] = f32(lanes[q] + f32(w[j0 + q] * h[j0 + q]))
    tail = f32(0.0)
    for j in range(full, n):
        tail = f32(tail + f32(w[j] * h[j]))
    width = _LANES
    while width > 1:
        width //= 2
        for q in range(width):
            lanes[q] = f32(lanes[q] + lanes[q + width])
    return f32(lanes[0] + tail)


def _is_vector(arr: Any) -> bool:
    return isinstance(arr, types.Array) and arr.ndim == 1 and arr.dtype == types.float32


@intrinsic
def _dot16(typingctx: Any, w: Any, h: Any, n: Any) -> Any:
    """:func:`_dot` of contiguous float32 vectors as LLVM IR on ``<16 x float>`` values (fmul,
    fadd, shuffles; no fast-math flag): LLVM splits the vector into the host's registers (one
    AVX-512, two AVX2, four SSE) without changing what any lane computes, and cannot contract
    the products into FMAs, so the sum is the same bits on every x86-64 (and any IEEE) CPU."""
    if not (_is_vector(w) and _is_vector(h) and w.layout == "C" and h.layout == "C"):
        return None
    sig = types.float32(w, h, types.intp)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        wa = context.make_array(signature.args[0])(context, builder, args[0])
        ha = context.make_array(signature.args[1])(context, builder, args[1])
        n = args[2]
        f32, i32, intp = ir.FloatType(), ir.IntType(32), n.type
        vec = ir.VectorType(f32, _LANES)
        acc = cgutils.alloca_once_value(builder, ir.Constant(vec, [0.0] * _LANES))
        full = builder.sub(n, builder.srem(n, ir.Constant(intp, _LANES)))
        with cgutils.for_range_slice(builder, ir.Constant(intp, 0), full, ir.Constant(intp, _LANES), intp=intp) as (
            j,
            _,
        ):
            wv = builder.load(builder.bitcast(builder.gep(wa.data, [j]), vec.as_pointer()), align=4)
            hv = builder.load(builder.bitcast(builder.gep(ha.data, [j]), vec.as_pointer()), align=4)
            builder.store(builder.fadd(builder.load(acc), builder.fmul(wv, hv)), acc)
        tail = cgutils.alloca_once_value(builder, ir.Constant(f32, 0.0))
        with cgutils.for_range_slice(builder, full, n, ir.Constant(intp, 1), intp=intp) as (j, _):
            t = builder.fmul(builder.load(builder.gep(wa.data, [j])), builder.load(builder.gep(ha.data, [j])))
            builder.store(builder.fadd(builder.load(tail), t), tail)
        v, width = builder.load(acc), _LANES
        while width > 1:
            width //= 2
            lo = builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(i32, width), list(range(width))))
            hi = builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(i32, width), list(range(width, 2 * width))))
            v = builder.fadd(lo, hi)
        return builder.fadd(builder.extract_element(v, ir.Constant(i32, 0)), builder.load(tail))

    return sig, codegen


# The compiled _dot (Numba matches an overload's arguments to its implementations' by name and
# annotation, hence none here).
@overload(_dot, jit_options={"fastmath": _FASTMATH})
def _dot_impl(w, h, n):  # type: ignore[no-untyped-def]
    if not (_is_vector(w) and _is_vector(h)):
        if isinstance(w, types.Array) and isinstance(h, types.Array) and w.ndim == h.ndim == 1:
            # Other dtypes (a checkpoint's float64 weights): the products summed in turn, in
            # source order (no fast-math: the same bits on every CPU, slower).
            def plain(w, h, n):  # type: ignore[no-untyped-def]
                acc = 0.0
                for j in range(n):
                    acc += w[j] * h[j]
                return acc

            return plain
        return None
    if FAST_MATH:  # the sum as it was: the compiler picks the order (FAST_MATH_ENV)

        def fast(w, h, n):  # type: ignore[no-untyped-def]
            acc = np.float32(0.0)
            for j in range(n):
                acc += w[j] * h[j]
            return acc

        return fast
    if w.layout == "C" and h.layout == "C":
        return lambda w, h, n: _dot16(w, h, n)
    return lambda w, h, n: _dot16(np.ascontiguousarray(w), np.ascontiguousarray(h), n)  # strided: copied


@numba.njit(cache=_CACHE)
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


@numba.njit(cache=_CACHE, fastmath=_FASTMATH, inline="always")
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
        out[a] = _dot(w_t[m, a], h, hid) + b_head[m, a]


@numba.njit(cache=_CACHE, fastmath=_FASTMATH)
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


@numba.njit(cache=_CACHE, fastmath=_FASTMATH)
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


@numba.njit(cache=_CACHE)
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


@numba.njit(cache=_CACHE, fastmath=_FASTMATH)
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


@numba.njit(cache=_CACHE)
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


@numba.njit(cache=_CACHE)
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


@numba.njit(cache=_CACHE, fastmath=_FASTMATH)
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
