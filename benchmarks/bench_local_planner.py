"""Success of the memoryless local planner (:class:`gradband.agents.planner.LocalPlanner`) on random maps.

For each map size N and view radius r, ``--maps`` random N x N maps
(``generate_random_map(N, density, seed=i)``, i = 0 .. maps-1, 4 moves) are played by the
planner in one :class:`~gradband.world.vec_env.VecGridEnv` (one environment per map, the
``"local"`` observation, T_max = the environment's default 4 (H + W)), one greedy episode each
(the planner and the environment are deterministic). A map counts as solved when the
destination is reached within ``--ratio`` (1.25) x the BFS shortest path, the paper's "well
trained" criterion. The issue's figures for such a planner (77 / 91 % at 20 x 20, 50 / 89 % at
40 x 40 for r = 2 / 3) are printed beside ours.

    python benchmarks/bench_local_planner.py                       # N = 20, 40; r = 2, 3; 200 maps
    python benchmarks/bench_local_planner.py --metric manhattan    # "nearest" by |dx| + |dy|
    python benchmarks/bench_local_planner.py --out                 # also benchmarks/results/<date>-<commit>-local-planner.txt
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from _results import Output, add_out_argument, machine, out_path
from gradband.agents.planner import LocalPlanner
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, generate_random_map
from gradband.world.vec_env import VecGridEnv

#: The issue's figures: share of 200 random maps solved within 1.25 x BFS, by (N, r).
ISSUE = {(20, 2): 0.77, (20, 3): 0.91, (40, 2): 0.50, (40, 3): 0.89}


def rollout(planner: LocalPlanner, maps: list[GridMap], config: EnvConfig) -> tuple[np.ndarray, np.ndarray]:
    """One greedy episode per map: (reached (M,) bool, episode length (M,) int; T_max where not reached)."""
    venv = VecGridEnv(maps, 1, config, rewards=False)
    obs = venv.reset()
    reached = np.zeros(len(maps), dtype=np.bool_)
    length = np.full(len(maps), venv.max_steps, dtype=np.int64)
    running = np.ones(len(maps), dtype=np.bool_)
    for _ in range(venv.max_steps):
        res = venv.step(planner.predict(obs))
        done = (res.terminated | res.truncated) & running
        reached[done] = res.reached[done]
        length[done] = res.steps[done]
        running &= ~done
        if not running.any():
            break
        obs = res.obs
    return reached, length


def run(args: argparse.Namespace) -> list[dict[str, object]]:
    rows = []
    for n in args.sizes:
        maps = [generate_random_map(n, args.density, seed=i) for i in range(args.maps)]
        bfs = np.array([gm.shortest_path_length(4) for gm in maps])
        for r in args.radii:
            config = EnvConfig(observation="local", view_radius=r)
            planner = LocalPlanner(config, n, n, metric=args.metric)
            planner.predict(np.zeros((1, config.obs_dim()), dtype=np.float32))  # compile outside the clock
            t0 = time.perf_counter()
            reached, length = rollout(planner, maps, config)
            seconds = time.perf_counter() - t0
            solved = reached & (length <= args.ratio * bfs)
            ratio = length[reached] / bfs[reached]
            rows.append(
                {
                    "N": n,
                    "r": r,
                    "maps": len(maps),
                    "reached": float(reached.mean()),
                    "solved": float(solved.mean()),
                    "issue": ISSUE.get((n, r)),
                    "mean_ratio": float(ratio.mean()) if ratio.size else float("nan"),
                    "seconds": seconds,
                }
            )
    return rows


def markdown(rows: list[dict[str, object]], ratio: float) -> str:
    lines = [
        f"| N | r | maps | reached | within {ratio:g} x BFS | issue | mean length / BFS (reached) | rollout s |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        issue = row["issue"]
        lines.append(
            f"| {row['N']} | {row['r']} | {row['maps']} | {row['reached']:.1%} | {row['solved']:.1%} "
            f"| {'-' if issue is None else f'{issue:.0%}'} | {row['mean_ratio']:.3f} | {row['seconds']:.2f} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[20, 40], help="map sizes N (default 20 40)")
    p.add_argument("--radii", type=int, nargs="+", default=[2, 3], help="view radii r (default 2 3)")
    p.add_argument("--maps", type=int, default=200, help="maps per size, seeds 0 .. maps-1 (default 200)")
    p.add_argument("--density", type=float, default=0.1, help="obstacle density (default 0.1)")
    p.add_argument("--ratio", type=float, default=1.25, help="solved: length <= ratio x BFS (default 1.25)")
    p.add_argument("--metric", choices=("euclidean", "manhattan"), default="euclidean", help="default euclidean")
    add_out_argument(p, "local-planner")
    args = p.parse_args(argv)
    with Output(out_path(args.out, "local-planner")) as out:
        rows = run(args)
        out.print(markdown(rows, args.ratio))
        m = machine()
        out.print(
            f"\n(density {args.density}, 4 moves, T_max 4 (H + W), metric {args.metric}; "
            f"{m['cpu']}, {os.cpu_count()} CPUs, numpy {m['numpy']})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
