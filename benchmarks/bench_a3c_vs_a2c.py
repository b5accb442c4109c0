"""Time to "well trained": asynchronous A3C (one map at a time) vs batched A2C (all maps at once).

Both engines train the same maps (``generate_maps(size, n_maps, seed)``) with the default
EnvConfig and TrainConfig and the same stop rule (greedy path within ``path_ratio`` x BFS).
A3C (:func:`gradband.agents.a3c.train_a3c`) trains one agent per map with ``--workers`` actor-learner
processes and a per-map wall-clock budget; A2C (:func:`gradband.agents.a2c.train_agents`) trains all
maps together in one process. Prints a per-map table for A3C and a markdown summary table.

    .venv/bin/python benchmarks/bench_a3c_vs_a2c.py                 # 20 maps of 20 x 20
    .venv/bin/python benchmarks/bench_a3c_vs_a2c.py --maps 3 --skip-a2c

"Total env steps" counts every environment step used for training (all workers / all
environments). A3C's workers run one intra-op thread each; A2C runs once per ``--a2c-threads``
value (on a busy 2-core machine PyTorch's 2-thread pool can make A2C many times slower than one
thread, so the load average is printed too). A3C's wall time includes starting its worker processes (spawn: a fresh
interpreter importing PyTorch per worker, per map); the start-up share is printed separately.
The process's one-time costs (the first torch optimiser's import of ``torch._dynamo``, loading
the batched trainer's compiled kernels) are paid before either engine is timed and printed.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import torch

from gradband.agents.a2c import train_agents
from gradband.agents.a3c import train_a3c
from gradband.agents.config import TrainConfig
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=20)
    ap.add_argument("--maps", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--a3c-seconds", type=float, default=60.0, help="A3C wall budget per map")
    ap.add_argument("--optimizer", choices=["adam", "rmsprop"], default="adam")
    ap.add_argument("--skip-a2c", action="store_true")
    ap.add_argument("--skip-a3c", action="store_true")
    ap.add_argument(
        "--a2c-threads",
        type=int,
        nargs="+",
        default=None,
        help="intra-op thread counts to run A2C with (default: 1 and the machine default)",
    )
    args = ap.parse_args()

    maps = generate_maps(args.size, args.maps, seed=args.seed)
    env_config, train_config = EnvConfig(), TrainConfig()
    print(
        f"# {args.maps} maps of {args.size} x {args.size} (seed {args.seed}); torch {torch.__version__}, "
        f"{torch.get_num_threads()} intra-op threads in the main process, {platform.processor() or platform.machine()}"
    )
    print(f"# load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    from gradband.agents import fused

    t = time.perf_counter()
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    adam_import = time.perf_counter() - t
    print(
        f"# one-time costs, not timed: first torch optimiser {adam_import:.2f} s, gradband kernels {fused.warm_up():.2f} s"
    )
    rows: list[tuple[str, int, int, float]] = []

    if not args.skip_a2c:
        default_threads = torch.get_num_threads()
        for threads in args.a2c_threads or [1, default_threads]:
            torch.set_num_threads(threads)
            t = time.perf_counter()
            _, rep = train_agents(maps, env_config, train_config)
            wall = time.perf_counter() - t
            torch.set_num_threads(default_threads)
            print(f"\n## A2C (batched), {threads} intra-op thread(s): {rep.summary()}")
            at = rep.solved_at_update
            ok = at[at >= 0]
            print(
                f"updates to well trained per map: min {ok.min() if ok.size else -1}, "
                f"median {np.median(ok) if ok.size else -1:g}, max {at.max()}; "
                f"{train_config.n_envs * train_config.n_steps} samples per map per update",
                flush=True,
            )
            rows.append(
                (
                    f"A2C (batched, {train_config.n_envs} envs/map, {threads} thread(s))",
                    int(rep.solved.sum()),
                    rep.samples,
                    wall,
                )
            )

    if not args.skip_a3c:
        print(f"\n## A3C, {args.workers} workers, optimizer {args.optimizer}, budget {args.a3c_seconds:g} s per map\n")
        print("| map | shortest | well trained | env steps | updates | wall s | start-up s |")
        print("|---:|---:|:---:|---:|---:|---:|---:|")
        solved, steps, wall, startup = 0, 0, 0.0, 0.0
        per_map: list[int] = []
        t_all = time.perf_counter()
        for i, gm in enumerate(maps):
            t = time.perf_counter()
            _, rep = train_a3c(
                gm,
                env_config,
                train_config,
                n_workers=args.workers,
                max_seconds=args.a3c_seconds,
                optimizer=args.optimizer,
            )
            dt = time.perf_counter() - t
            up = rep.history[-1].get("startup_seconds", 0.0) if rep.history else 0.0
            solved += int(rep.solved[0])
            steps += rep.samples
            per_map.append(rep.samples)
            startup += up
            print(
                f"| {i} | {rep.shortest[0]} | {'yes' if rep.solved[0] else 'no'} | {rep.samples:,} | "
                f"{rep.updates:,} | {dt:.1f} | {up:.1f} |",
                flush=True,
            )
        wall = time.perf_counter() - t_all
        print(f"\nA3C start-up (process spawn until the first global step): {startup:.1f} s of {wall:.1f} s")
        print(f"A3C env steps per map: min {min(per_map):,}, median {np.median(per_map):,.0f}, max {max(per_map):,}")
        rows.append((f"A3C ({args.workers} workers, {args.optimizer})", solved, steps, wall))

    print(f"\n# load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("\n| engine | maps well trained | total env steps | wall seconds | seconds per map |")
    print("|---|---:|---:|---:|---:|")
    for name, solved, steps, wall in rows:
        print(f"| {name} | {solved}/{len(maps)} | {steps:,} | {wall:.1f} | {wall / len(maps):.2f} |")


if __name__ == "__main__":  # required: A3C's spawned workers re-import this module
    main()
