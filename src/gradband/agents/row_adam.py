"""Lazy Adam on the rows of a lookup table that a batch touched.

The batched trainer's first layer is one flat table of rows (:mod:`gradband.agents.models`); an update
touches only some of them (at 100 x 100 a map's 512 samples touch a few hundred of its 10,216
rows). :class:`RowAdam` applies Adam (Kingma and Ba 2015, PyTorch's ``torch.optim.Adam``
formula) to those rows only, with the gradient given as ``(rows, values)``. Its semantics are
those of ``torch.optim.SparseAdam`` ("lazy" Adam: the moments of untouched rows are not
decayed and their parameters do not move; one step count for the table); it replaced
SparseAdam, whose building, coalescing and masking of a sparse gradient tensor was half of the
trainer's update time (``python benchmarks/bench_train.py throughput``, BENCHMARKS.md). With
``kernel="torch"`` the touched rows of parameter and moments are gathered, updated by PyTorch's
fused CPU Adam kernel (one pass) and written back; with ``kernel="fused"`` (default) one
compiled loop updates them in place (:func:`gradband.agents.fused.row_adam`, measured faster in
BENCHMARKS.md), same numbers to float32 rounding.
"""

from __future__ import annotations

from typing import Literal

import torch

from gradband.errors import ConfigError


class RowAdam:
    """Adam over the rows of one 2-D parameter, updating only the rows each step is given.

    Args:
        table: the (R, D) float parameter, updated in place.
        lr: learning rate.
        betas: Adam's (beta1, beta2).
        eps: Adam's epsilon.
        kernel: 'fused' (in place, compiled) or 'torch' (gather, PyTorch's fused Adam, scatter).
    """

    def __init__(
        self,
        table: torch.Tensor,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        kernel: Literal["fused", "torch"] = "fused",
    ) -> None:
        if table.dim() != 2:
            raise ConfigError(f"RowAdam needs a 2-D table, got shape {tuple(table.shape)}")
        if not lr > 0 or not 0.0 <= betas[0] < 1.0 or not 0.0 <= betas[1] < 1.0 or not eps >= 0:
            raise ConfigError(f"invalid RowAdam settings lr={lr}, betas={betas}, eps={eps}")
        if kernel not in ("fused", "torch"):
            raise ConfigError(f"kernel must be 'fused' or 'torch', got {kernel!r}")
        if kernel == "fused" and (
            table.dtype != torch.float32 or not table.is_contiguous() or table.device.type != "cpu"
        ):
            raise ConfigError("RowAdam's fused kernel needs a contiguous float32 CPU table (use kernel='torch')")
        self.table = table
        self.kernel = kernel
        self.lr, self.betas, self.eps = lr, betas, eps
        # Both moments in one (2, R, D) tensor: one gather and one scatter move both.
        self._moments = table.new_zeros(2, table.shape[0], table.shape[1])
        self._step = torch.zeros((), dtype=torch.float32)

    @property
    def exp_avg(self) -> torch.Tensor:
        """Adam's first moment m, (R, D) (a view)."""
        return self._moments[0]

    @property
    def exp_avg_sq(self) -> torch.Tensor:
        """Adam's second moment v, (R, D) (a view)."""
        return self._moments[1]

    @property
    def steps(self) -> int:
        """Steps taken (Adam's t, shared by all rows, as in SparseAdam)."""
        return int(self._step)

    @torch.no_grad()
    def step(self, rows: torch.Tensor, grad: torch.Tensor, current: torch.Tensor | None = None) -> None:
        """One Adam step on ``table[rows]`` with gradient ``grad`` (U, D); ``rows`` must be
        distinct (as :meth:`gradband.agents.models.ActorCritic.compact_rows` gives them). ``current``,
        if given, is a (U, D) copy of ``table[rows]`` that this step may overwrite (the compact
        table the gradient was taken on), which saves gathering the rows again."""
        if grad.shape != (rows.shape[0], self.table.shape[1]):
            raise ConfigError(f"gradient of shape {tuple(grad.shape)} for {rows.shape[0]} rows")
        if current is not None and current.shape != grad.shape:
            raise ConfigError(
                f"current rows of shape {tuple(current.shape)} for a gradient of shape {tuple(grad.shape)}"
            )
        self._step += 1
        if self.kernel == "fused":
            from gradband.agents import fused  # on first use (module docstring of gradband.agents.fused)

            fused.row_adam(
                self.table.detach().numpy(),
                self._moments[0].numpy(),
                self._moments[1].numpy(),
                rows.contiguous().numpy(),
                grad.detach().contiguous().numpy(),
                self.lr,
                self.betas[0],
                self.betas[1],
                self.eps,
                float(self._step),
            )
            return
        p = self.table.index_select(0, rows) if current is None else current.detach().contiguous()
        mv = self._moments.index_select(1, rows)
        b1, b2 = self.betas
        torch._fused_adam_(
            [p],
            [grad.contiguous()],
            [mv[0]],
            [mv[1]],
            [],
            [self._step],
            lr=self.lr,
            beta1=b1,
            beta2=b2,
            weight_decay=0.0,
            eps=self.eps,
            amsgrad=False,
            maximize=False,
        )
        self.table.index_copy_(0, rows, p)
        self._moments.index_copy_(1, rows, mv)
