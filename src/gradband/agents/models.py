"""Actor-critic networks: one small policy/value network per map, stacked for many maps.

The paper trains one A3C agent per map and does not describe its network. Ours: an input
encoding of the observation, one hidden layer, a policy head (logits over the moves) and a value
head. :class:`ActorCritic` holds ``n_models`` *independent* networks with stacked weights
(``(n_models, ...)`` tensors) and evaluates them with batched matmuls; ``n_models = 1`` is the
single agent of the faithful A3C, the same code.

Position encodings (``ModelConfig.encoding``), each able to represent a value surface over an
H x W map:

- ``"onehot_xy"``: ``e_x[x] + e_y[y]``, learned rows for the column and the row (the
  first layer applied to a one-hot column concatenated with a one-hot row, done as two gathers).
  H + W rows per network, so memory stays small at 100 x 100, and what is learned in one cell is
  shared along its row and column.
- ``"cell"``: a learned row per cell (one-hot cell index): tabular capacity, no sharing, H * W
  rows per network.
- ``"xy+cell"`` (default): the sum of both codes: sharing along rows and columns plus per-cell
  capacity.
- ``"fourier"``: ``[sin, cos](2 pi k x / W), [sin, cos](2 pi k y / H)`` for k = 1..F, through a
  linear layer (smooth surfaces; a matmul instead of a gather).

All lookup rows of a network live in one flat ``(n_models * rows, hidden)`` table ``emb``, and
the first layer is one ``embedding_bag`` sum. For training, :meth:`ActorCritic.compact_rows`
lets the first layer read a compact copy of only the rows a batch touches, so the table's
gradient is a small dense ``(rows touched, hidden)`` block (the batched trainer's lazy row Adam,
:mod:`gradband.agents.row_adam`, updates those rows), never a gradient over the whole table.

Fast paths (same numbers to float32 rounding, tested): :meth:`ActorCritic.rows_of_cells` gives
an observation's table rows from the environment's state (cell and blocked-direction byte) in
NumPy, and :meth:`ActorCritic.fused_heads` evaluates the networks on given rows by a compiled
kernel (:mod:`gradband.agents.fused`); the batched trainer's rollouts and the evaluation rollouts use
both for the lookup encodings.

The default was chosen by measuring updates to "well trained" (``benchmarks/bench_choices.py``,
results in BENCHMARKS.md, "Measured choices": ``xy+cell`` trained blind 50 x 50 maps in 1,260
updates against 2,240 for ``cell``, perceptive ones in 520 against 460 for ``onehot_xy``).

The perceptive observation's blocked flags (A bits) index a learned table of ``2**A`` rows (the
first layer on their one-hot code), added to the position code.

An agent carries its settings (ours; the paper has one fixed environment): ``model.config`` is
its :class:`~gradband.agents.config.ModelConfig`, ``model.env_config`` the
:class:`~gradband.world.env.EnvConfig` it was trained in (set by the trainers and by
:func:`gradband.agents.checkpoint.load_checkpoint`; None for a bare network). Every call that
takes an agent resolves its environment with :func:`agent_env_config`: the agent's own by
default, and a given config that differs from it (observation preset, connectivity, shaping,
rewards, T_max) is refused with a :class:`~gradband.errors.ConfigError` naming the field,
instead of a raw PyTorch error or a silently different value map.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from gradband.agents.config import ModelConfig
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap

_F32 = NDArray[np.float32]
_Params = tuple[_F32, _F32, _F32, _F32, float]
"""The weights as the fused kernels take them (:meth:`ActorCritic.kernel_params`)."""


@dataclass(frozen=True)
class _Compact:
    """State of an :meth:`ActorCritic.compact_rows` block."""

    pos: torch.Tensor
    """(rows of emb,) position of each row in ``table`` (-1: not in it)."""
    table: torch.Tensor
    """(U, hidden) leaf copy of the rows used."""
    obs: torch.Tensor
    """The observations the block was opened for."""
    net: torch.Tensor
    """Their networks, (K, 1)."""
    index: torch.Tensor
    """(K * S, L) their rows as positions in ``table``."""


class _BagSum(torch.autograd.Function):
    """``embedding_bag(index, table, mode="sum")`` with a cheaper backward.

    The gradient with respect to ``table`` is one ``index_add_`` per column of ``index`` into a
    zero gradient; on this project's CPU that was about 3 x faster than ``embedding_bag``'s
    own dense backward (``python benchmarks/bench_table_grad.py``). The backward itself is not
    differentiated again (double backpropagation of the gradient-regularised defence
    differentiates with respect to the bag's *output*, which this does not affect).
    """

    @staticmethod
    def forward(ctx: Any, table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(index.t().contiguous())  # one contiguous column per lookup
        ctx.rows = table.shape[0]
        return nn.functional.embedding_bag(index, table, mode="sum")

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        (columns,) = ctx.saved_tensors
        grad = grad.contiguous()  # index_add_ is several times slower on a strided source
        out = grad.new_zeros(ctx.rows, grad.shape[-1])
        for col in columns:
            out.index_add_(0, col, grad)
        return out, None


def _uniform(shape: tuple[int, ...], fan_in: int, gen: torch.Generator) -> torch.Tensor:
    bound = 1.0 / math.sqrt(fan_in)
    return (torch.rand(shape, generator=gen) * 2 - 1) * bound


class ActorCritic(nn.Module):
    """``n_models`` independent actor-critic networks evaluated together.

    ``forward(obs)`` takes integer observations of shape ``(n_models, S, obs_dim)`` (``[x, y,
    flags...]``, as :class:`gradband.world.env.GridPathEnv` emits them) and returns policy logits
    ``(n_models, S, n_actions)`` and values ``(n_models, S)``. Network ``m`` sees only row ``m``.
    """

    def __init__(
        self, config: ModelConfig, n_models: int = 1, seed: int = 0, *, env_config: EnvConfig | None = None
    ) -> None:
        super().__init__()
        self.config = config
        self.n_models = n_models
        self._env_config: EnvConfig | None = None
        self.env_config = env_config
        c, m, h = config, n_models, config.hidden
        gen = torch.Generator().manual_seed(seed)
        self._compact: _Compact | None = None
        # All lookup tables of one network (column rows, row rows, cell rows, flag-pattern rows)
        # are stacked in one (rows_per_model, hidden) block of the flat table ``emb``, so the
        # whole first layer is one ``embedding_bag`` (sum) over 1-4 indices per observation.
        parts = c.lookup_tables()
        self._offsets: dict[str, int] = {}
        rows = 0
        blocks = []
        for name, n_rows, fan_in in parts:
            self._offsets[name] = rows
            rows += n_rows
            blocks.append(_uniform((m, n_rows, h), max(int(fan_in), 1), gen))
        self.rows_per_model = rows
        # For fused.lookup_rows: what each lookup indexes (0 column, 1 row, 2 cell, 3 flag byte).
        kinds = {"x": 0, "y": 1, "cell": 2, "flags": 3}
        self._lookup_kinds = np.array([kinds[k] for k in self._offsets], dtype=np.int64)
        self._lookup_offsets = np.array(list(self._offsets.values()), dtype=np.int64)
        if rows:
            self.emb = nn.Parameter(torch.cat(blocks, dim=1).reshape(m * rows, h))
        if c.encoding == "fourier":
            f = c.fourier_features
            self.w_fourier = nn.Parameter(_uniform((m, 4 * f, h), 4 * f, gen))
            self.register_buffer("freqs", torch.arange(1, f + 1, dtype=torch.float32) * 2 * math.pi)
        if c.perceptive:
            self.register_buffer("flag_weights", 2 ** torch.arange(c.n_actions))
        self.b1 = nn.Parameter(torch.zeros(m, 1, h))
        # Heads: policy logits and value in one (h, A + 1) matrix per network. The policy part
        # starts small so the first policy is near uniform (as in CleanRL's std=0.01 init).
        w_head = _uniform((m, h, c.n_actions + 1), h, gen)
        w_head[:, :, : c.n_actions] *= 0.01
        self.w_head = nn.Parameter(w_head)
        self.b_head = nn.Parameter(torch.zeros(m, 1, c.n_actions + 1))

    @property
    def env_config(self) -> EnvConfig | None:
        """The environment settings the networks were trained in (None: not known, a bare
        network); set only to a config that fits :attr:`config` (observation, moves)."""
        return self._env_config

    @env_config.setter
    def env_config(self, value: EnvConfig | None) -> None:
        if value is not None:
            if not isinstance(value, EnvConfig):
                raise ConfigError(f"env_config must be an EnvConfig or None, got {type(value).__name__}")
            problem = model_env_mismatch(self.config, value)
            if problem:
                raise ConfigError(problem)
        self._env_config = value

    def table_slice(self, part: str) -> slice:
        """Rows of one network's block of ``emb`` holding a lookup part: 'x', 'y', 'cell' or
        'flags' (e.g. ``network_state(m)["emb"][0, model.table_slice("cell")]``)."""
        sizes = {
            "x": self.config.width,
            "y": self.config.height,
            "cell": self.config.height * self.config.width,
            "flags": 2**self.config.n_actions,
        }
        if part not in self._offsets:
            raise ConfigError(f"this network has no {part!r} table (encoding {self.config.encoding!r})")
        start = self._offsets[part]
        return slice(start, start + sizes[part])

    def _indices(self, obs: torch.Tensor, net: torch.Tensor) -> torch.Tensor:
        """Rows of ``emb`` summed for each observation: (..., K) int64."""
        c, off = self.config, self._offsets
        x, y = obs[..., 0], obs[..., 1]
        base = net * self.rows_per_model
        cols = []
        if "x" in off:
            cols += [base + off["x"] + x, base + off["y"] + y]
        if "cell" in off:
            cols.append(base + off["cell"] + y * c.width + x)
        if "flags" in off:
            cols.append(base + off["flags"] + (obs[..., 2 : 2 + c.n_actions] * self.flag_weights).sum(-1))
        if any(col.shape != cols[0].shape for col in cols):
            shape = torch.broadcast_shapes(*(col.shape for col in cols))
            cols = [col.expand(shape) for col in cols]
        return torch.stack(cols, dim=-1)

    @property
    def n_lookups(self) -> int:
        """Rows of ``emb`` summed per observation (L: 1-4)."""
        return len(self._offsets)

    def rows(self, obs: torch.Tensor, net: torch.Tensor) -> torch.Tensor:
        """The rows of ``emb`` that :meth:`code` sums for each observation (..., obs_dim), seen by
        network ``net`` (broadcast to ``obs[..., 0]``): (..., L) int64."""
        return self._indices(obs, net)

    def rows_of_cells(
        self,
        cell: NDArray[np.integer],
        blocked: NDArray[np.integer],
        net: NDArray[np.integer],
        out: NDArray[np.int64] | None = None,
    ) -> NDArray[np.int64]:
        """The rows of ``emb`` that :meth:`code` sums for the observation of flat cell ``cell``
        (``y * W + x``) with blocked-direction byte ``blocked`` (bit a set: move a blocked, as
        :func:`gradband.world.env.blocked_bits` gives it; the perceptive flags are its bits), seen by
        network ``net``; all (B,), result (B, K) int64 (into ``out`` if given), equal to
        :meth:`_indices` of that observation. From the environments' state, by a compiled loop
        (:func:`gradband.agents.fused.lookup_rows`): the batched trainer's rollout uses it instead of
        building index tensors from observations (measured faster, BENCHMARKS.md). Lookup
        encodings only (not ``fourier``)."""
        if not self.has_fused_heads:
            raise ConfigError("rows_of_cells needs a lookup encoding ('onehot_xy', 'cell' or 'xy+cell')")
        from gradband.agents import fused  # on first use (module docstring of gradband.agents.fused)

        i64 = np.int64
        cell = np.ascontiguousarray(cell, dtype=i64)
        if out is None:
            out = np.empty((cell.shape[0], self.n_lookups), dtype=i64)
        fused.lookup_rows(
            cell,
            np.ascontiguousarray(blocked, dtype=i64),
            np.ascontiguousarray(net, dtype=i64),
            self.rows_per_model,
            self._lookup_kinds,
            self._lookup_offsets,
            self.config.width,
            out,
        )
        return out

    def code(self, obs: torch.Tensor, net: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """The first layer's pre-activation (..., hidden): the learned code of the observation
        (the sum of the one-hot inputs' weight rows) plus its bias. ``rows`` (..., K), if
        given, are the observation's rows of ``emb`` (:meth:`rows_of_cells`), not recomputed."""
        c = self.config
        lead = obs.shape[:-1]
        z = self.b1.squeeze(1)[net].expand(*lead, c.hidden)
        if self.rows_per_model:
            table = self.emb
            cached = self._compact
            if (
                cached is not None
                and cached.obs is obs
                and cached.net.shape == net.shape
                and torch.equal(cached.net, net)
            ):
                table, idx = cached.table, cached.index  # the rows compact_rows already mapped
            else:
                idx = self._indices(obs, net) if rows is None else rows
                idx = idx.reshape(-1, idx.shape[-1])
                if cached is not None:
                    table, idx = cached.table, cached.pos[idx]
            bag = (
                _BagSum.apply(table, idx)
                if table.requires_grad and torch.is_grad_enabled()
                else (nn.functional.embedding_bag(idx, table, mode="sum"))
            )
            z = z + bag.reshape(*lead, c.hidden)
        if c.encoding == "fourier":
            fx = obs[..., 0].unsqueeze(-1).float() / c.width * self.freqs
            fy = obs[..., 1].unsqueeze(-1).float() / c.height * self.freqs
            feats = torch.cat([fx.sin(), fx.cos(), fy.sin(), fy.cos()], dim=-1)
            if feats.dim() == 3 and net.dim() == 2:
                z = z + torch.bmm(feats, self.w_fourier)
            else:
                z = z + torch.einsum("bf,bfh->bh", feats, self.w_fourier[net])
        return z

    @contextmanager
    def compact_rows(
        self, obs: torch.Tensor, nets: torch.Tensor | None = None, rows: torch.Tensor | None = None
    ) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """Inside the block, the first layer reads only the rows of ``emb`` that ``obs`` touches.

        ``obs`` (K, S, obs_dim) and ``nets`` as :meth:`forward` takes them; ``rows`` (K, S, L),
        if given, their rows of ``emb`` (:meth:`rows_of_cells`), not recomputed.
        Yields ``(rows, table)``: the sorted (U,) indices into ``emb`` of the rows these
        observations use, and a (U, hidden) leaf copy of them that requires grad. A forward
        pass on these observations inside the block reads ``table`` (same numbers), so after
        ``backward`` its ``.grad`` is the table's gradient on exactly those rows and ``emb``
        gets none. A forward pass given this very ``obs`` tensor (and the same networks)
        reuses the mapped indices instead of recomputing them. Observations touching other
        rows raise a RuntimeError inside the block.
        """
        if not self.rows_per_model:
            raise ConfigError("this network has no lookup table")
        net = (torch.arange(self.n_models, device=obs.device) if nets is None else nets).unsqueeze(1)
        flat = (self._indices(obs, net) if rows is None else rows).reshape(-1, self.n_lookups)
        used, pos, index = self.compact_index(flat)
        table = self.emb.detach().index_select(0, used).requires_grad_()
        self._compact = _Compact(pos, table, obs, net, index)
        try:
            yield used, table
        finally:
            self._compact = None

    @property
    def has_fused_heads(self) -> bool:
        """Whether :meth:`fused_heads` applies (a lookup encoding, not ``fourier``)."""
        return self.rows_per_model > 0 and self.config.encoding != "fourier"

    def kernel_params(self) -> _Params:
        """The weights as :mod:`gradband.agents.fused` takes them: table (R, H), first-layer bias (M, H),
        heads' weights transposed (M, A + 1, H) (a copy), heads' bias (M, A + 1) (the others
        views of the parameters), and ``value_scale``."""
        n, hid = self.n_models, self.config.hidden
        w_t = self.w_head.detach().transpose(1, 2).contiguous().numpy()
        return (
            self.emb.detach().numpy(),
            self.b1.detach().numpy().reshape(n, hid),
            w_t,
            self.b_head.detach().numpy().reshape(n, -1),
            float(self.config.value_scale),
        )

    def _kernel_args(
        self, name: str, rows: NDArray[np.int64], net: NDArray[np.int64], params: _Params | None
    ) -> tuple[_Params, NDArray[np.int64], NDArray[np.int64]]:
        """The weights and contiguous int64 rows and networks for a fused kernel call."""
        if not self.has_fused_heads:
            raise ConfigError(f"{name} needs a lookup encoding ('onehot_xy', 'cell' or 'xy+cell')")
        return (
            self.kernel_params() if params is None else params,
            np.ascontiguousarray(rows, dtype=np.int64),
            np.ascontiguousarray(net, dtype=np.int64),
        )

    def fused_heads(
        self,
        rows: NDArray[np.int64],
        net: NDArray[np.int64],
        params: _Params | None = None,
    ) -> NDArray[np.float32]:
        """Logits and value, (B, A + 1), of B samples given their table rows (:meth:`rows_of_cells`)
        and networks (B,): :meth:`forward_indexed`'s numbers (to float32 rounding) by the fused
        kernel :func:`gradband.agents.fused.heads`, without autograd. ``params``: :meth:`kernel_params`,
        if the caller already has them (the weights must not have changed since)."""
        from gradband.agents import fused

        (emb, b1, w_t, b_head, scale), rows, net = self._kernel_args("fused_heads", rows, net, params)
        out = np.empty((rows.shape[0], w_t.shape[1]), dtype=np.float32)
        fused.heads(emb, rows, net, b1, w_t, b_head, scale, out)
        return out

    def fused_actions(
        self, rows: NDArray[np.int64], net: NDArray[np.int64], noise: NDArray[np.float32], params: _Params | None = None
    ) -> NDArray[np.int64]:
        """Actions ``argmax(logits + noise)`` (B,) of B samples given their table rows and
        networks, ``noise`` (B, A): Gumbel noise samples the policy, zeros give the greedy action
        (:func:`gradband.agents.fused.sample_actions`; arguments as :meth:`fused_heads`)."""
        from gradband.agents import fused

        (emb, b1, w_t, b_head, _), rows, net = self._kernel_args("fused_actions", rows, net, params)
        out = np.empty(rows.shape[0], dtype=np.int64)
        fused.sample_actions(emb, rows, net, b1, w_t, b_head, np.ascontiguousarray(noise, dtype=np.float32), out)
        return out

    def compact_index(self, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The distinct rows of ``emb`` in ``rows`` (any shape) and where each lands in a compact
        copy of them: ``(used, pos, index)`` with ``used`` the sorted (U,) distinct rows, ``pos``
        (rows of emb,) each row's position in ``used`` (-1: unused) and ``index = pos[rows]``."""
        mark = torch.zeros(self.emb.shape[0], dtype=torch.bool)
        mark[rows.reshape(-1)] = True
        used = mark.nonzero().squeeze(1)
        pos = torch.full((self.emb.shape[0],), -1, dtype=torch.int64)
        pos[used] = torch.arange(used.numel())
        return used, pos, pos[rows]

    def _hidden(self, obs: torch.Tensor, net: torch.Tensor, rows: torch.Tensor | None = None) -> torch.Tensor:
        """Hidden features (..., hidden); ``net`` (broadcast to obs[..., 0]) picks the network."""
        return torch.relu(self.code(obs, net, rows))

    def forward(
        self, obs: torch.Tensor, nets: torch.Tensor | None = None, rows: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits (K, S, A) and values (K, S) of observations (K, S, obs_dim): row k is seen by
        network ``nets[k]`` (default: K = n_models, row m by network m). ``rows`` (K, S, L):
        optionally the observations' rows of ``emb`` (:meth:`rows_of_cells`)."""
        if nets is None:
            net = torch.arange(self.n_models, device=obs.device).unsqueeze(1)
            w_head, b_head = self.w_head, self.b_head
        else:
            net = nets.unsqueeze(1)
            w_head, b_head = self.w_head[nets], self.b_head[nets]
        out = torch.baddbmm(b_head, self._hidden(obs, net, rows), w_head)
        return out[..., : self.config.n_actions], out[..., self.config.n_actions] * self.config.value_scale

    def forward_indexed(self, obs: torch.Tensor, net: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Logits (B, A) and values (B,) of observations (B, obs_dim); sample b uses network
        ``net[b]`` (many maps, or many perturbed copies of one map, in one call)."""
        hid = self._hidden(obs, net)
        out = torch.einsum("bh,bho->bo", hid, self.w_head[net]) + self.b_head.squeeze(1)[net]
        return out[..., : self.config.n_actions], out[..., self.config.n_actions] * self.config.value_scale

    # -- the agent interface (gradband.agents.interface), one network at a time --------------
    def _one_network(self, what: str) -> torch.Tensor:
        if self.n_models != 1:
            raise ConfigError(
                f"{what}: this stack holds {self.n_models} networks (one per map); take one with "
                "model.unstack()[i], or roll the stack out with gradband.agents.evaluate.rollout(net=...)"
            )
        return torch.zeros(1, dtype=torch.int64)

    @torch.no_grad()
    def predict(self, obs: NDArray[Any], deterministic: bool = True) -> NDArray[np.int64]:
        """:meth:`gradband.agents.interface.Agent.predict` of a one-network stack: the argmax of
        the policy (``deterministic``) or a sample from it (PyTorch's global generator)."""
        net = self._one_network("predict").expand(len(obs))
        logits, _ = self.forward_indexed(torch.as_tensor(np.asarray(obs), dtype=torch.int64), net)
        if deterministic:
            return logits.argmax(-1).numpy().astype(np.int64)
        return torch.distributions.Categorical(logits=logits).sample().numpy().astype(np.int64)

    @torch.no_grad()
    def predict_values(self, obs: NDArray[Any]) -> NDArray[np.float32]:
        """:meth:`gradband.agents.interface.ValueAgent.predict_values` of a one-network stack:
        the critic's raw output (shaped return when the agent was trained with shaping)."""
        net = self._one_network("predict_values").expand(len(obs))
        _, v = self.forward_indexed(torch.as_tensor(np.asarray(obs), dtype=torch.int64), net)
        return v.numpy().astype(np.float32)

    # -- slicing one network out of a stack, for checkpoints ---------------------------------
    def _stacked(self, name: str, p: torch.Tensor) -> torch.Tensor:
        """Parameter ``p`` viewed as (n_models, ...) (the lookup table is stored flat)."""
        return p.view(self.n_models, -1, p.shape[-1]) if name == "emb" else p

    def network_state(self, index: int) -> dict[str, torch.Tensor]:
        """The parameters of network ``index`` as a dict of (1, ...) tensors."""
        return {
            k: self._stacked(k, v)[index : index + 1].detach().clone().contiguous() for k, v in self.named_parameters()
        }

    def load_network_state(self, index: int, state: dict[str, torch.Tensor]) -> None:
        """Write one network's parameters (as from :meth:`network_state`) into slot ``index``."""
        with torch.no_grad():
            for k, p in self.named_parameters():
                if k not in state:
                    raise ConfigError(f"missing parameter {k!r}")
                view = self._stacked(k, p)
                if tuple(state[k].shape) != (1,) + tuple(view.shape[1:]):
                    raise ConfigError(f"parameter {k!r} has shape {tuple(state[k].shape)}")
                view[index : index + 1].copy_(state[k])

    @classmethod
    def stack(cls, networks: list[ActorCritic]) -> ActorCritic:
        """One stack holding copies of single networks (all of one config), carrying the
        environment settings they carry (those that carry some must agree)."""
        if not networks:
            raise ConfigError("nothing to stack")
        # The stack carries the settings its networks carry (bare networks, None, fit any).
        carried = [(i, n.env_config) for i, n in enumerate(networks) if n.env_config is not None]
        for i, env in carried[1:]:
            if env != carried[0][1]:
                raise ConfigError(f"network {i} was trained in other environment settings than network {carried[0][0]}")
        out = cls(networks[0].config, n_models=len(networks), env_config=carried[0][1] if carried else None)
        for i, net in enumerate(networks):
            if net.config != out.config or net.n_models != 1:
                raise ConfigError("only single networks of one config can be stacked")
            out.load_network_state(i, net.network_state(0))
        return out

    def unstack(self) -> list[ActorCritic]:
        """Single-network copies of every network of the stack."""
        nets = []
        for i in range(self.n_models):
            net = ActorCritic(self.config, n_models=1, env_config=self.env_config)
            net.load_network_state(0, self.network_state(i))
            nets.append(net)
        return nets


# -- the settings an agent carries -------------------------------------------------------------
def model_env_mismatch(config: ModelConfig, env: EnvConfig) -> str | None:
    """Why the environment ``env`` cannot feed networks of ``config`` (None if it can): the
    observation preset must give the observations the network reads, the moves its actions."""
    if env.observation == "local":
        return (
            "env_config.observation = 'local' does not fit gradband's per-map networks (ActorCritic): they read "
            "the position (x, y) of 'perceptive' or 'blind' observations, which 'local' has not; use an agent "
            "of your own for it (e.g. gradband.agents.planner.LocalPlanner)"
        )
    wants = "perceptive" if config.perceptive else "blind"
    if env.observation != wants:
        return (
            f"env_config.observation = {env.observation!r} does not fit the agent: its network reads "
            f"{wants} observations (ModelConfig.perceptive = {config.perceptive})"
        )
    if env.n_actions != config.n_actions:
        return (
            f"env_config.connectivity = {env.connectivity} does not fit the agent: its network has "
            f"{config.n_actions} actions (ModelConfig.n_actions)"
        )
    return None


def env_conflict(own: EnvConfig, given: EnvConfig) -> str | None:
    """Why ``given`` is not the agent's own settings ``own``: the first field that differs."""
    for f in dataclasses.fields(EnvConfig):
        mine, theirs = getattr(own, f.name), getattr(given, f.name)
        if mine != theirs:
            return (
                f"env_config.{f.name} = {theirs!r} conflicts with the agent's {mine!r} (the setting it "
                "was trained in); leave env_config out to use the agent's own settings"
            )
    return None


def inferred_env_config(config: ModelConfig) -> EnvConfig:
    """The environment settings a bare network's :class:`ModelConfig` implies: its observation
    preset and moves; every other field (rewards, shaping, T_max) is EnvConfig's default, which is
    what a trainer given no env_config used."""
    return EnvConfig(observation="perceptive" if config.perceptive else "blind", connectivity=config.n_actions)


def agent_env_config(model: ActorCritic, env_config: EnvConfig | None = None) -> EnvConfig:
    """The environment settings to use with ``model`` (module docstring).

    ``env_config`` None: the agent's own (:attr:`ActorCritic.env_config`), else (a bare network)
    :func:`inferred_env_config`. Given: it must equal the agent's own, field by field, or, for a
    bare network, fit its :class:`ModelConfig`; else :class:`~gradband.errors.ConfigError` names
    the first conflicting field."""
    if not isinstance(model, ActorCritic):
        raise ConfigError(f"model must be an ActorCritic, got {type(model).__name__}")
    carried = model.env_config
    if env_config is None:
        return carried if carried is not None else inferred_env_config(model.config)
    if not isinstance(env_config, EnvConfig):
        raise ConfigError(f"env_config must be an EnvConfig or None, got {type(env_config).__name__}")
    if carried is not None:
        problem = env_conflict(carried, env_config)
        if problem:
            raise ConfigError(problem)
        return carried
    problem = model_env_mismatch(model.config, env_config)
    if problem:
        raise ConfigError(problem)
    return env_config


def check_maps_fit(model: ActorCritic, maps: Sequence[GridMap]) -> None:
    """Refuse maps of another size than the agent's networks (:class:`ModelConfig` height and
    width): their cells would index other rows of the lookup table, or past its end."""
    want = (model.config.height, model.config.width)
    for i, gm in enumerate(maps):
        if gm.shape != want:
            raise ConfigError(
                f"map {i} ({gm.name or gm.digest()[:12]}) is {gm.width} x {gm.height}, the agent's network "
                f"{want[1]} x {want[0]} (ModelConfig.width x height)"
            )
