"""Throughput of VecGridEnv.step (env-steps/s) with the ``"local"`` observation against ``"perceptive"``.

Measures the environment alone: random actions are generated before the clock starts and no
agent runs. For each map size N, ``--maps`` random N x N maps with ``--envs-per-map``
environments each (B = M x E) are stepped ``--steps`` times with each observation setting
(``perceptive``, ``local`` at every ``--radii`` r); the best of ``--repeats`` runs is reported.
Each step writes both observation buffers (``obs`` and ``final_obs``), as the trainers use
them. The issue's target for the local preset is 10 M env-steps/s.

    python benchmarks/bench_local_view.py                        # N = 20, 40; r = 2, 3; 256 maps x 64 envs
    python benchmarks/bench_local_view.py --envs-per-map 16      # B = 4,096
    python benchmarks/bench_local_view.py --out                  # also benchmarks/results/<date>-<commit>-local-view.txt
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from _results import Output, add_out_argument, machine, out_path
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps
from gradband.world.vec_env import VecGridEnv

TARGET = 10e6  # env-steps/s for the local preset, stated in the issue


def bench(vec: VecGridEnv, actions: np.ndarray, repeats: int) -> float:
    """Best wall time (s) of stepping ``vec`` through ``actions`` (T, B), after one warm-up step."""
    vec.step(actions[0])  # compiles (or loads) the kernels outside the clock
    best = float("inf")
    for _ in range(repeats):
        vec.reset()
        t0 = time.perf_counter()
        for a in actions:
            vec.step(a)
        best = min(best, time.perf_counter() - t0)
    return best


def run(args: argparse.Namespace) -> list[dict[str, object]]:
    settings = [("perceptive", None)] + [("local", r) for r in args.radii]
    rows = []
    for n in args.sizes:
        maps = generate_maps(n, args.maps, density=args.density, seed=args.seed)
        for observation, r in settings:
            config = EnvConfig(observation=observation, view_radius=r or 2)  # type: ignore[arg-type]
            vec = VecGridEnv(maps, envs_per_map=args.envs_per_map, config=config)
            rng = np.random.default_rng(args.seed)
            actions = rng.integers(0, config.n_actions, (args.steps, vec.num_envs), dtype=np.int64)
            seconds = bench(vec, actions, args.repeats)
            rate = args.steps * vec.num_envs / seconds
            rows.append(
                {
                    "N": n,
                    "observation": observation if r is None else f"local r={r}",
                    "obs_dim": vec.obs_dim,
                    "dtype": str(vec.observe().dtype),
                    "num_envs": vec.num_envs,
                    "best_s": seconds,
                    "env_steps_per_s": rate,
                    "meets_target": None if r is None else rate >= TARGET,
                }
            )
    return rows


def markdown(rows: list[dict[str, object]], args: argparse.Namespace) -> str:
    lines = [
        "| N | observation | obs_dim (dtype) | maps x envs (B) | env-steps/s | >= 10 M/s |",
        "|---:|---|---|---|---:|:---:|",
    ]
    for row in rows:
        meets = row["meets_target"]
        lines.append(
            f"| {row['N']} | {row['observation']} | {row['obs_dim']} ({row['dtype']}) "
            f"| {args.maps} x {args.envs_per_map} ({row['num_envs']:,}) | {row['env_steps_per_s'] / 1e6:.1f} M "  # type: ignore[operator]
            f"| {'-' if meets is None else 'yes' if meets else 'no'} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[20, 40], help="map sizes N (default 20 40)")
    p.add_argument(
        "--radii", type=int, nargs="+", default=[2, 3], help="view radii r of the local preset (default 2 3)"
    )
    p.add_argument("--maps", type=int, default=256, help="number of maps M (default 256)")
    p.add_argument("--envs-per-map", type=int, default=64, help="environments per map (default 64: B = 16,384)")
    p.add_argument("--steps", type=int, default=200, help="steps per repeat (default 200)")
    p.add_argument("--repeats", type=int, default=5, help="repeats; the best is kept (default 5)")
    p.add_argument("--density", type=float, default=0.1, help="obstacle density (default 0.1)")
    p.add_argument("--seed", type=int, default=0)
    add_out_argument(p, "local-view")
    args = p.parse_args(argv)
    with Output(out_path(args.out, "local-view")) as out:
        rows = run(args)
        out.print(markdown(rows, args))
        m = machine()
        out.print(
            f"\n(best of {args.repeats} x {args.steps} steps, random actions; 4 moves, block, shaping on; "
            f"one thread; {m['cpu']}, {os.cpu_count()} CPUs, numpy {m['numpy']})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
