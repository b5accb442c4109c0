"""The fused kernels against the PyTorch operations they replace, side by side (issue 3).

    python benchmarks/bench_kernels.py                 # 64 maps of 20 x 20
    python benchmarks/bench_kernels.py --size 100 --maps 16

One trainer (default configs, one torch thread) is trained for 20 updates, so the networks and
the samples are those of a real update; then each step of an update is timed both ways on the
same inputs (best of 7 x 10 calls, milliseconds per call):

- the rollout's policy for one step of every environment: ``ActorCritic.forward`` on the
  observations + Gumbel-max argmax, against ``rows_of_cells`` + ``fused_actions``;
- the loss's forward and backward pass over one update's samples and the clipping (compact
  rows, autograd, ``clip_grad_norm_per_model``), against ``BatchedTrainer._fused_gradients``
  (``fused.compact_rows``, ``fused.actor_critic_grads``, ``fused.clip_per_network``);
- per-network clipping: ``clip_grad_norm_per_model`` against ``fused.clip_per_network``;
- the table's lazy Adam step: ``RowAdam(kernel="torch")`` against ``RowAdam(kernel="fused")``.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from _timing import best_ms


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--maps", type=int, default=64)
    args = p.parse_args()
    torch.set_num_threads(1)
    from gradband.agents import fused
    from gradband.agents.a2c import BatchedTrainer, _gumbel, actor_critic_loss, clip_grad_norm_per_model
    from gradband.agents.config import TrainConfig
    from gradband.agents.row_adam import RowAdam
    from gradband.world.maps import generate_maps

    fused.warm_up()
    tr = BatchedTrainer(generate_maps(args.size, args.maps, seed=0), train_config=TrainConfig(seed=0))
    for _ in range(20):
        tr.update()
    mod, cfg, venv = tr.model, tr.config, tr.venv
    m, e = len(tr.batch), tr.envs_per_agent
    obs_all, actions, returns, _ = tr.collect()
    assert tr.last_rows is not None
    rows_all = tr.last_rows
    rows: list[tuple[str, float, float]] = []

    obs = torch.from_numpy(venv.observe().astype(np.int64)).view(m, e, -1)
    noise = _gumbel((m, e, 4), tr.gen)

    def policy_torch() -> None:
        with torch.no_grad():
            logits, _ = mod(obs, tr.nets)
            (logits + noise).argmax(-1)

    def policy_fused() -> None:
        r = mod.rows_of_cells(venv.cell, venv.blocked(), tr.env_agent)
        mod.fused_actions(r, tr.env_agent, noise.view(-1, 4).numpy())

    rows.append((f"rollout policy, {venv.num_envs:,} environments", best_ms(policy_torch), best_ms(policy_fused)))

    active = torch.ones(m)

    def loss_torch() -> None:
        mod.zero_grad(set_to_none=True)
        with mod.compact_rows(obs_all, tr.nets, rows_all) as (used, table):
            logits, values = mod(obs_all, tr.nets)
            loss, _ = actor_critic_loss(logits, values, actions, returns, cfg)
            (loss.mean(1) * active).sum().backward()
        clip_grad_norm_per_model(mod, cfg.max_grad_norm, used, table.grad)

    def loss_fused() -> None:
        tr._fused_gradients(actions, returns)

    n = actions.numel()
    rows.append((f"loss forward + backward + clipping, {n:,} samples", best_ms(loss_torch), best_ms(loss_fused)))

    with mod.compact_rows(obs_all, tr.nets, rows_all) as (used, table):
        logits, values = mod(obs_all, tr.nets)
        loss, _ = actor_critic_loss(logits, values, actions, returns, cfg)
        loss.mean(1).sum().backward()
    assert table.grad is not None
    grads = {k: p.grad.clone() for k, p in mod.named_parameters() if p.grad is not None}
    g_table = table.grad.clone()

    def clip_torch() -> None:
        for k, p in mod.named_parameters():
            if k in grads:
                p.grad = grads[k].clone()
        clip_grad_norm_per_model(mod, cfg.max_grad_norm, used, g_table.clone())

    _, b1, w_t, b_head, _ = mod.kernel_params()
    g_np = (
        g_table.numpy(),
        grads["b1"].reshape(b1.shape).numpy(),
        grads["w_head"].transpose(1, 2).contiguous().numpy(),
        grads["b_head"].reshape(b_head.shape).numpy(),
    )

    def clip_fused() -> None:
        gt, gb1, gw, gbh = (x.copy() for x in g_np)
        fused.clip_per_network(
            gt, used.numpy(), mod.rows_per_model, gb1, gw, gbh, cfg.max_grad_norm, np.empty(mod.n_models)
        )

    rows.append((f"per-network clipping, {used.numel():,} table rows", best_ms(clip_torch), best_ms(clip_fused)))

    opt = {k: RowAdam(mod.emb.detach().clone(), lr=cfg.lr, kernel=k) for k in ("torch", "fused")}  # type: ignore[arg-type]
    rows.append(
        (
            f"row Adam step, {used.numel():,} rows",
            best_ms(lambda: opt["torch"].step(used, g_table)),
            best_ms(lambda: opt["fused"].step(used, g_table)),
        )
    )

    print(
        f"# {platform.processor() or platform.machine()}, {time.strftime('%Y-%m-%d')}, {args.maps} maps of "
        f"{args.size} x {args.size}, {e} environments per map, one torch thread"
    )
    print("| step | PyTorch ms | fused ms | speed-up |")
    print("|---|---:|---:|---:|")
    for name, a, b in rows:
        print(f"| {name} | {a:.3f} | {b:.3f} | {a / b:.1f} x |")


if __name__ == "__main__":
    main()
