"""The first layer's table gradient and optimiser step, three ways, side by side (issue 3).

    python benchmarks/bench_table_grad.py

For the default network (``xy+cell``, hidden 64, perceptive) and one update's samples (16
environments x 8 steps per map at 20 x 20, 64 at 100 x 100), each variant does the forward
sum of the lookup rows, the backward pass of a linear function of it, and an Adam step on the
table, in one torch thread, best of 7 x 10 repetitions:

- ``sparse + SparseAdam``: ``embedding_bag(sparse=True)`` and ``torch.optim.SparseAdam`` (the
  trainer before this benchmark: the sparse gradient is coalesced and masked);
- ``dense + fused Adam``: ``embedding_bag``'s dense gradient over the whole table and
  ``torch.optim.Adam(fused=True)``;
- ``compact rows + RowAdam`` (the trainer's default): :meth:`ActorCritic.compact_rows`, whose
  backward is one ``index_add_`` per lookup column, and :class:`gradband.agents.row_adam.RowAdam`.
"""

from __future__ import annotations

import platform
import time

import torch

from _timing import best_ms
from gradband.agents.config import ModelConfig
from gradband.agents.models import ActorCritic
from gradband.agents.row_adam import RowAdam


def case(n: int, maps: int, samples: int) -> dict[str, float]:
    model = ActorCritic(ModelConfig(n, n), n_models=maps, seed=0)
    gen = torch.Generator().manual_seed(0)
    obs = torch.cat(
        [
            torch.randint(0, n, (maps, samples, 2), generator=gen),
            torch.randint(0, 2, (maps, samples, 4), generator=gen),
        ],
        -1,
    )
    weight = torch.randn(maps, samples, model.config.hidden, generator=gen)
    net = torch.arange(maps).unsqueeze(1)
    sparse_opt = torch.optim.SparseAdam([model.emb], lr=1e-3)
    dense_opt = torch.optim.Adam([model.emb], lr=1e-3, fused=True)
    row_opt = RowAdam(model.emb, lr=1e-3)

    def sparse() -> None:
        model.emb.grad = None
        idx = model._indices(obs, net).reshape(-1, 4)
        z = torch.nn.functional.embedding_bag(idx, model.emb, mode="sum", sparse=True)
        (z.reshape(weight.shape) * weight).sum().backward()
        sparse_opt.step()

    def dense() -> None:
        model.emb.grad = None
        idx = model._indices(obs, net).reshape(-1, 4)
        z = torch.nn.functional.embedding_bag(idx, model.emb, mode="sum")
        (z.reshape(weight.shape) * weight).sum().backward()
        dense_opt.step()

    def compact() -> None:
        with model.compact_rows(obs) as (rows, table):
            z = model.code(obs, net) - model.b1
            (z * weight).sum().backward()
        assert table.grad is not None
        row_opt.step(rows, table.grad)

    return {
        "sparse + SparseAdam": best_ms(sparse),
        "dense + fused Adam": best_ms(dense),
        "compact rows + RowAdam": best_ms(compact),
    }


def main() -> None:
    torch.set_num_threads(1)
    print(
        f"# {platform.processor() or platform.machine()}, torch {torch.__version__}, 1 thread, {time.strftime('%Y-%m-%d')}"
    )
    print("| N | maps | samples per map | sparse + SparseAdam | dense + fused Adam | compact rows + RowAdam |")
    print("|---:|---:|---:|---:|---:|---:|")
    for n, maps, samples in ((20, 64, 128), (20, 256, 128), (100, 16, 512)):
        r = case(n, maps, samples)
        print(f"| {n} | {maps} | {samples} | " + " | ".join(f"{v:.2f} ms" for v in r.values()) + " |", flush=True)


if __name__ == "__main__":
    main()
