"""How long one certified defence of one 20 x 20 perceptive agent takes (issue "Immunity that is certified", item 5).

Trains gradband's per-map perceptive agents on ``--maps`` random maps (``generate_maps(N, M,
density, seed)``, ``TrainConfig(seed=0)``), then defends each agent ON ITS OWN, one call of
:func:`gradband.defence.certified.certified_training` per agent and map (a one-network stack,
the config's defaults but ``--max-length``), and prints per map: the wall time of the call, the
stop reason, the succeeding baffles before and after, the rounds and updates; then the median
and the worst time and how many calls took at most ``--target`` seconds. The issue's target:
<= 60 s for one certified defence of a 20 x 20 perceptive agent.

    python benchmarks/bench_certified.py --size 20 --maps 8 --length 3
"""

from __future__ import annotations

import argparse
import platform
import statistics
import sys
import time

import torch

from gradband.agents.a2c import train_agents
from gradband.agents.config import TrainConfig
from gradband.defence.certified import certified_training
from gradband.defence.config import CertifiedConfig
from gradband.defence.retrain import substack
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--maps", type=int, default=8)
    p.add_argument("--density", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--length", type=int, default=3)
    p.add_argument("--target", type=float, default=60.0)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    print(f"# bench_certified {' '.join(sys.argv[1:])}")
    print(
        f"# {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
        f"torch {torch.__version__}, 1 thread, {time.strftime('%Y-%m-%d')}"
    )
    env = EnvConfig(observation="perceptive")
    maps = generate_maps(args.size, args.maps, args.density, seed=args.seed)
    tc = TrainConfig(seed=0)
    model, report = train_agents(maps, env, tc)
    print(f"# clean agents: {int(report.solved.sum())} of {len(maps)} well trained")
    cfg = CertifiedConfig(max_length=args.length)
    times = []
    print("map  seconds  stop        before  after  rounds  updates")
    for m, gm in enumerate(maps):
        one = substack(model, [m])
        t0 = time.perf_counter()
        res = certified_training(one, [gm], env, cfg, train_config=tc)
        dt = time.perf_counter() - t0
        (md,) = res.per_map
        if md.sound:
            times.append(dt)
        print(
            f"{m:>3}  {dt:7.1f}  {md.stop:<10}  {md.succeeded_before:>6}  {md.succeeded_after:>5}  "
            f"{md.rounds:>6}  {md.updates:>7}"
        )
    if times:
        within = sum(t <= args.target for t in times)
        print(
            f"# {len(times)} sound agents: median {statistics.median(times):.1f} s, worst {max(times):.1f} s; "
            f"{within} of {len(times)} within {args.target:g} s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
