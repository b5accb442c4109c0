"""Cost of the trainer's per-update progress records (ours): the same training without a
progress callback, and with one that receives a record every update (``TrainConfig.log_every``
1) with the episode statistics on (``BatchedTrainer.track_episodes``, as ``gradband train
--tensorboard`` runs it), side by side, alternating, best of several rounds.

``python benchmarks/bench_logging.py [--size 20] [--maps 8] [--updates 300] [--rounds 5]``

Every run trains the same maps from the same seed for exactly ``--updates`` updates (no map is
judged before the end: no greedy evaluation runs after the first, untrained one), so
both variants do the same work but for the records. Prints the seconds of each and their ratio.
"""

from __future__ import annotations

import argparse
import time

import torch

from gradband.agents.a2c import BatchedTrainer
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


def one_run(size: int, n_maps: int, updates: int, with_progress: bool, episodes: bool = True) -> tuple[float, int]:
    """Seconds of one training run, and the records its callback received (``episodes``: with
    the episode statistics, when there is a callback)."""
    maps = generate_maps(size, n_maps, density=0.1, seed=0)
    env = EnvConfig(observation="blind")
    config = TrainConfig(seed=0, max_updates=updates, eval_every=updates + 1)  # no evaluation: none leaves
    model = ModelConfig(height=size, width=size, n_actions=env.n_actions, perceptive=False)
    trainer = BatchedTrainer(maps, env, config, model)
    trainer.track_episodes = with_progress and episodes  # as gradband train --tensorboard
    records: list[dict[str, float]] = []
    t0 = time.perf_counter()
    trainer.train(records.append if with_progress else None)
    return time.perf_counter() - t0, len(records)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--maps", type=int, default=8)
    p.add_argument("--updates", type=int, default=300)
    p.add_argument("--rounds", type=int, default=5)
    args = p.parse_args()
    torch.set_num_threads(1)
    one_run(args.size, args.maps, 20, True)  # warm up (kernels compiled)
    variants = {"none": (False, False), "records": (True, False), "records+episodes": (True, True)}
    best = dict.fromkeys(variants, float("inf"))
    n_records = 0
    for _ in range(args.rounds):
        for name, (with_progress, episodes) in variants.items():
            seconds, n = one_run(args.size, args.maps, args.updates, with_progress, episodes)
            best[name] = min(best[name], seconds)
            n_records = max(n_records, n)
    print(f"{args.maps} maps {args.size} x {args.size}, {args.updates} updates, best of {args.rounds} rounds:")
    print(f"  no progress callback:                   {best['none']:.3f} s")
    print(f"  a record every update ({n_records}):           {best['records']:.3f} s")
    print(f"  ... with episodic return / length:       {best['records+episodes']:.3f} s")
    print(
        f"  ratios to no callback: {best['records'] / best['none']:.3f}, {best['records+episodes'] / best['none']:.3f}"
    )


if __name__ == "__main__":
    main()
