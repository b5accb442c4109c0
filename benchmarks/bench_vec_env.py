"""Throughput of VecGridEnv (env-steps/s) against the single GridPathEnv.

Measures the environment alone: random actions are generated before the clock starts and no
network runs. For each map size N, ``--maps`` random N x N maps with ``--envs-per-map``
environments each (B = M x E environments) are stepped ``--steps`` times; the best of
``--repeats`` runs is reported. In the same run a single GridPathEnv on the first map is stepped
(``--single-steps`` steps, resetting when an episode ends, best of ``--repeats``), the base of the
speed-up column.

    python benchmarks/bench_vec_env.py                       # N = 20 and 100, 256 maps x 16 envs
    python benchmarks/bench_vec_env.py --json bench.json     # also write the table as JSON
    python benchmarks/bench_vec_env.py --out                 # also benchmarks/results/<date>-<commit>-vec-env.txt
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from _results import Output, add_out_argument, machine, out_path, revision
from gradband.world.env import EnvConfig, GridPathEnv
from gradband.world.maps import generate_maps
from gradband.world.vec_env import VecGridEnv

TARGET = 20e6  # env-steps/s stated in the issue (2-core machine)


def bench_vec(vec: VecGridEnv, actions: np.ndarray, repeats: int) -> float:
    """Best wall time (s) of stepping ``vec`` through ``actions`` (T, B)."""
    best = float("inf")
    for _ in range(repeats):
        vec.reset()
        t0 = time.perf_counter()
        for a in actions:
            vec.step(a)
        best = min(best, time.perf_counter() - t0)
    return best


def bench_single(env: GridPathEnv, actions: list[int], repeats: int) -> float:
    """Best wall time (s) of stepping one env through ``actions``, resetting when done."""
    best = float("inf")
    for _ in range(repeats):
        env.reset(seed=0)
        t0 = time.perf_counter()
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        best = min(best, time.perf_counter() - t0)
    return best


def run(args: argparse.Namespace) -> dict[str, object]:
    config = EnvConfig(observation="perceptive", connectivity=4, collision="block")
    rows = []
    for n in args.sizes:
        maps = generate_maps(n, args.maps, density=args.density, seed=args.seed)
        vec = VecGridEnv(maps, envs_per_map=args.envs_per_map, config=config)
        rng = np.random.default_rng(args.seed)
        actions = rng.integers(0, config.n_actions, (args.steps, vec.num_envs), dtype=np.int64)
        vec_time = bench_vec(vec, actions, args.repeats)
        vec_rate = args.steps * vec.num_envs / vec_time

        env = GridPathEnv(maps[0], config)
        single_actions = [int(a) for a in rng.integers(0, config.n_actions, args.single_steps)]
        single_time = bench_single(env, single_actions, args.repeats)
        single_rate = args.single_steps / single_time
        rows.append(
            {
                "N": n,
                "maps": args.maps,
                "envs_per_map": args.envs_per_map,
                "num_envs": vec.num_envs,
                "steps": args.steps,
                "vec_best_s": vec_time,
                "vec_env_steps_per_s": vec_rate,
                "single_steps": args.single_steps,
                "single_best_s": single_time,
                "single_steps_per_s": single_rate,
                "speedup": vec_rate / single_rate,
                "meets_target": vec_rate >= TARGET,
            }
        )
    return {
        "benchmark": "VecGridEnv env-steps/s (network excluded)",
        "config": {
            "observation": config.observation,
            "connectivity": config.connectivity,
            "collision": config.collision,
            "shaping": config.shaping,
            "density": args.density,
            "seed": args.seed,
            "repeats": args.repeats,
        },
        "target_env_steps_per_s": TARGET,
        "date": datetime.date.today().isoformat(),
        "revision": revision(),
        "machine": machine(),
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "rows": rows,
    }


def markdown(result: dict[str, object]) -> str:
    lines = [
        "| N | maps x envs (B) | VecGridEnv env-steps/s | GridPathEnv steps/s | speed-up | >= 20 M/s |",
        "|---:|---|---:|---:|---:|:---:|",
    ]
    for r in result["rows"]:  # type: ignore[union-attr]
        lines.append(
            f"| {r['N']} | {r['maps']} x {r['envs_per_map']} ({r['num_envs']}) "
            f"| {r['vec_env_steps_per_s'] / 1e6:.2f} M | {r['single_steps_per_s'] / 1e3:.1f} k "
            f"| {r['speedup']:.0f}x | {'yes' if r['meets_target'] else 'no'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[20, 100], help="map sizes N (default 20 100)")
    p.add_argument("--maps", type=int, default=256, help="number of maps M (default 256)")
    p.add_argument("--envs-per-map", type=int, default=16, help="environments per map (default 16)")
    p.add_argument("--steps", type=int, default=200, help="vectorised steps per repeat (default 200)")
    p.add_argument("--single-steps", type=int, default=20_000, help="single-env steps per repeat")
    p.add_argument("--repeats", type=int, default=5, help="repeats; the best is kept (default 5)")
    p.add_argument("--density", type=float, default=0.1, help="obstacle density (default 0.1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", type=Path, default=None, metavar="PATH", help="also write the result as JSON")
    add_out_argument(p, "vec-env")
    args = p.parse_args(argv)
    with Output(out_path(args.out, "vec-env")) as out:
        result = run(args)
        out.print(markdown(result))
        out.print(
            f"\n(best of {args.repeats}; {args.steps} vectorised steps, {args.single_steps} single-env steps; "
            f"perceptive preset, 4 moves, block; numpy {np.__version__}, {os.cpu_count()} CPUs)"
        )
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
