"""Lazy Adam on the rows of a lookup table that a batch touched.

The batched trainer's first layer is one flat table of rows (:mod:`gradband.models`); an update
touches only some of them (at 100 x 100 a map's 512 samples touch a few hundred of its 10,216
rows). :class:`RowAdam` applies Adam (Kingma and Ba 2015, PyTorch's ``torch.optim.Adam``
formula) to those rows only, with the gradient given as ``(rows, values)``. Its semantics are
those of ``torch.optim.SparseAdam`` ("lazy" Adam: the moments of untouched rows are not
decayed and their parameters do not move; one step count for the table); it replaced
SparseAdam, whose building, coalescing and masking of a sparse gradient tensor was half of the
trainer's update time (``python benchmarks/bench_train.py throughput``, BENCHMARKS.md). The
touched rows of parameter and moments are gathered, updated by PyTorch's fused CPU Adam kernel
(one pass) and written back.
"""

from __future__ import annotations

import torch

from gradband.errors import ConfigError


class RowAdam:
    """Adam over the rows of one 2-D parameter, updating only the rows each step is given.

    Args:
        table: the (R, D) float parameter, updated in place.
        lr: learning rate.
        betas: Adam's (beta1, beta2).
        eps: Adam's epsilon.
    """

    def __init__(
        self, table: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8
    ) -> None:
        if table.dim() != 2:
            raise ConfigError(f"RowAdam needs a 2-D table, got shape {tuple(table.shape)}")
        if not lr > 0 or not 0.0 <= betas[0] < 1.0 or not 0.0 <= betas[1] < 1.0 or not eps >= 0:
            raise ConfigError(f"invalid RowAdam settings lr={lr}, betas={betas}, eps={eps}")
        self.table = table
        self.lr, self.betas, self.eps = lr, betas, eps
        self.exp_avg = torch.zeros_like(table, memory_format=torch.contiguous_format)
        self.exp_avg_sq = torch.zeros_like(table, memory_format=torch.contiguous_format)
        self._step = torch.zeros((), dtype=torch.float32)

    @property
    def steps(self) -> int:
        """Steps taken (Adam's t, shared by all rows, as in SparseAdam)."""
        return int(self._step)

    @torch.no_grad()
    def step(self, rows: torch.Tensor, grad: torch.Tensor) -> None:
        """One Adam step on ``table[rows]`` with gradient ``grad`` (U, D); ``rows`` must be
        distinct (as :meth:`gradband.models.ActorCritic.compact_rows` gives them)."""
        if grad.shape != (rows.shape[0], self.table.shape[1]):
            raise ConfigError(f"gradient of shape {tuple(grad.shape)} for {rows.shape[0]} rows")
        self._step += 1
        p = self.table.index_select(0, rows)
        m = self.exp_avg.index_select(0, rows)
        v = self.exp_avg_sq.index_select(0, rows)
        b1, b2 = self.betas
        torch._fused_adam_(
            [p], [grad.contiguous()], [m], [v], [], [self._step],
            lr=self.lr, beta1=b1, beta2=b2, weight_decay=0.0, eps=self.eps, amsgrad=False, maximize=False,
        )  # fmt: skip
        self.table.index_copy_(0, rows, p)
        self.exp_avg.index_copy_(0, rows, m)
        self.exp_avg_sq.index_copy_(0, rows, v)
