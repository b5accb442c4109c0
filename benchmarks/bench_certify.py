"""Time the straight-baffle certification (ours, not in the paper): ``python benchmarks/bench_certify.py``.

Trains one agent per map on ``--maps`` random N x N maps (default 2 maps of 100 x 100, density
0.1) with the project's batched trainer (:func:`gradband.agents.a2c.train_agents`, the default
``TrainConfig``: each agent frozen at its first greedy success), for each ``--observation``
preset, then certifies every well-trained agent against every straight baffle of 1 .. L cells
(:func:`gradband.attack.certify.certify`, default L = 3: about 59,000 baffles at 100 x 100),
with the exact shortcut (the default) and, with ``--full``, without it (every non-blocking
baffle rolled out), side by side on the same agent. The target: L = 3 at 100 x 100 within 30 s
per agent.

Per agent: baffles, blocking, examples, rolled out, succeeded, certified, seconds (wall time of
``certify``, best of ``--repeats``) and baffles per second. Before timing, one certification of
a small map compiles (or loads) the kernels; its time is printed apart. Torch runs one thread.
"""

from __future__ import annotations

import argparse
import functools
import time
from collections.abc import Callable

import torch

from _results import Output, add_out_argument, out_path
from gradband.agents.a2c import train_agents
from gradband.agents.config import TrainConfig
from gradband.attack.certify import CertifyResult, certify
from gradband.attack.config import CertifyConfig
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


def _timed(fn: Callable[[], CertifyResult], repeats: int) -> tuple[CertifyResult, float]:
    best, result = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t)
    assert result is not None
    return result, best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=int, default=2)
    parser.add_argument("--size", type=int, default=100)
    parser.add_argument("--density", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-length", type=int, default=3)
    parser.add_argument("--observation", nargs="+", choices=("perceptive", "blind"), default=["perceptive", "blind"])
    parser.add_argument("--train-seconds", type=float, default=300.0, help="training budget per preset")
    parser.add_argument("--repeats", type=int, default=1, help="certify calls timed per agent (best is kept)")
    parser.add_argument("--full", action="store_true", help="also time certify without the shortcut")
    add_out_argument(parser, "certify")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    with Output(out_path(args.out, "certify")) as out:
        maps = generate_maps(args.size, args.maps, density=args.density, seed=args.seed)
        small = generate_maps(8, 1, density=args.density, seed=args.seed)
        out.print(
            f"# {args.maps} maps of {args.size} x {args.size}, density {args.density}, seed {args.seed}; "
            f"L = {args.max_length}; torch threads 1"
        )
        out.print(
            "| preset | map | mode | baffles | blocking | examples | rolled out | succeeded | certified | seconds | baffles/s |"
        )
        out.print("|---|---:|---|---:|---:|---:|---:|---:|---|---:|---:|")
        notes = []
        for observation in args.observation:
            env = EnvConfig(observation=observation)  # type: ignore[arg-type]
            t = time.perf_counter()
            model, report = train_agents(maps, env, TrainConfig(max_seconds=args.train_seconds))
            notes.append(
                f"# {observation}: trained {int(report.solved.sum())}/{len(maps)} agents in "
                f"{time.perf_counter() - t:.1f} s"
            )
            small_model, _ = train_agents(small, env, TrainConfig(max_seconds=30))
            t = time.perf_counter()
            certify(small_model, small[0], env, CertifyConfig(max_length=args.max_length))
            notes.append(f"# {observation}: warm-up certification of an 8 x 8 map {time.perf_counter() - t:.2f} s")
            modes = [("shortcut", True)] + ([("full", False)] if args.full else [])
            for m, gm in enumerate(maps):
                if not report.solved[m]:
                    notes.append(f"# {observation}: map {m} not well trained, skipped")
                    continue
                for mode, shortcut in modes:
                    cfg = CertifyConfig(max_length=args.max_length, shortcut=shortcut)
                    res, sec = _timed(functools.partial(certify, model, gm, env, cfg, net=m), args.repeats)
                    n = len(res.baffles)
                    out.print(
                        f"| {observation} | {m} | {mode} | {n:,} | {res.n_blocking:,} | {res.examples:,} | "
                        f"{int(res.simulated.sum()):,} | {res.succeeded:,} | {res.certified} | {sec:.2f} | {n / sec:,.0f} |"
                    )
        for note in notes:
            out.print(note)


if __name__ == "__main__":
    main()
