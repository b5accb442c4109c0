"""What makes the batched trainer's results the same bits on every x86-64 machine, and the one
piece of it that is not a kernel: :class:`DenseAdam`.

A training run is a function of its seeds, its inputs and the arithmetic of the code it runs. The
arithmetic used to depend on the machine in two places (measured, ``benchmarks/bench_determinism.py``):

- the fused kernels (:mod:`gradband.agents.fused`) were compiled for the host CPU with LLVM's
  fast-math flags ``reassoc`` and ``contract``: the heads' dot products were summed in an order
  set by the host's vector width (AVX-512: 16 lanes, AVX2: 8, SSE: 4) and with or without fused
  multiply-adds, so a run on an AVX-512 machine and one on an AVX2-only machine (or a generic
  x86-64 target) gave different weights for every agent. The kernels now use no fast-math flag
  and sum the dot product in a fixed 16-lane order written out as LLVM vector IR
  (:func:`gradband.agents.fused._dot16`);
- PyTorch's Adam (``torch.optim.Adam``, fused or not) rounds differently under ATen's ``DEFAULT``
  CPU capability (x86-64 without AVX2) than under ``AVX2`` / ``AVX512`` (its vectorised builds
  fuse multiply-adds). :class:`DenseAdam` does the dense parameters' Adam step in a kernel
  without fast-math instead (:func:`gradband.agents.fused.row_adam`, the table's lazy Adam, over
  every row), with ``TrainConfig.kernels = "fused"`` (the default).

Nothing here changes a setting of another library: no environment variable, no Numba or PyTorch
option, at import or later; the only change is the code the trainer runs. What the trainer
still takes from PyTorch (the Gumbel noise: ``torch.rand`` and ``log``, the initial weights) was
measured the same under every ATen capability; MKL (``MKL_CBWR``) and thread counts do not
enter the fused path.

``GRADBAND_FAST_MATH=1`` (:data:`FAST_MATH_ENV`) brings the configuration before this back, for
comparison (``benchmarks/bench_determinism.py``): host-specific fast-math kernels (read when
:mod:`gradband.agents.fused` is imported) and ``torch.optim.Adam`` (read when a trainer is built).
"""

from __future__ import annotations

import os
from collections.abc import Iterable

import numpy as np
import torch
from numpy.typing import NDArray

from gradband.errors import ConfigError

#: Environment variable: ``1`` selects the fast-math kernels and PyTorch's Adam, whose results
#: depend on the machine's instruction set (module docstring); anything else, the default.
FAST_MATH_ENV = "GRADBAND_FAST_MATH"


def fast_math() -> bool:
    """Whether :data:`FAST_MATH_ENV` is ``1`` in this process's environment now."""
    return os.environ.get(FAST_MATH_ENV, "") == "1"


class DenseAdam:
    """Adam (PyTorch's formula, bias-corrected, no weight decay) on whole float32 CPU parameters,
    by the compiled kernel :func:`gradband.agents.fused.row_adam`: the same numbers as
    ``torch.optim.Adam`` to float32 rounding, and the same bits on every x86-64 CPU.

    The parts of ``torch.optim.Optimizer`` the batched trainer uses: :meth:`zero_grad` and
    :meth:`step` (each parameter with a gradient takes a step; its own step count, as in PyTorch).
    """

    def __init__(
        self,
        params: Iterable[torch.Tensor],
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        self.params = list(params)
        if not lr > 0 or not 0.0 <= betas[0] < 1.0 or not 0.0 <= betas[1] < 1.0 or not eps >= 0:
            raise ConfigError(f"invalid DenseAdam settings lr={lr}, betas={betas}, eps={eps}")
        for p in self.params:
            if p.dtype != torch.float32 or p.device.type != "cpu" or not p.is_contiguous() or p.dim() < 1:
                raise ConfigError("DenseAdam needs contiguous float32 CPU parameters (use torch.optim.Adam)")
        self.lr, self.betas, self.eps = lr, betas, eps
        # Per parameter: its moments (2, rows, last dimension), its rows 0..rows-1, its steps.
        self._moments = [np.zeros((2, *self._shape(p)), dtype=np.float32) for p in self.params]
        self._rows = [np.arange(self._shape(p)[0], dtype=np.int64) for p in self.params]
        self._steps = [0] * len(self.params)

    @staticmethod
    def _shape(p: torch.Tensor) -> tuple[int, int]:
        """The parameter as the kernel's (rows, D) table."""
        d = p.shape[-1] if p.dim() > 1 else p.numel()
        return (p.numel() // max(d, 1), d)

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            if set_to_none:
                p.grad = None
            elif p.grad is not None:
                p.grad.zero_()

    @property
    def exp_avg(self) -> list[NDArray[np.float32]]:
        """Adam's first moments m, one (rows, D) array per parameter."""
        return [m[0] for m in self._moments]

    @property
    def exp_avg_sq(self) -> list[NDArray[np.float32]]:
        """Adam's second moments v, one (rows, D) array per parameter."""
        return [m[1] for m in self._moments]

    @torch.no_grad()
    def step(self) -> None:
        from gradband.agents import fused  # on first use (module docstring of gradband.agents.fused)

        b1, b2 = self.betas
        for i, p in enumerate(self.params):
            if p.grad is None:
                continue
            self._steps[i] += 1
            shape = self._shape(p)
            grad = p.grad.detach().contiguous().numpy().reshape(shape)
            mom = self._moments[i]
            fused.row_adam(
                p.detach().numpy().reshape(shape),
                mom[0],
                mom[1],
                self._rows[i],
                np.ascontiguousarray(grad, dtype=np.float32),
                self.lr,
                b1,
                b2,
                self.eps,
                float(self._steps[i]),
            )
