"""A generalist (one network for all maps, :mod:`gradband.agents.generalist`) against the local planner.

For each view radius r a generalist is trained on fresh random ``--size`` x ``--size`` maps
(density ``--density``, training seed ``--train-seed``) until its validation success reaches
``GeneralistConfig.target_success`` or ``--max-seconds`` ends (what ``gradband train --generalist
--size N --view-radius R --max-seconds S --seed T`` runs); the best network is then rolled out
greedily on ``--maps`` held-out maps of each ``--eval-sizes`` (``generate_maps(N, maps, density,
seed=--seed)``, what ``gradband eval --size N --maps M --seed S`` draws; never a training or
validation map), told the maps' size, beside the memoryless local planner
(:class:`gradband.agents.planner.LocalPlanner`, Euclidean) on the same maps. Success: the
destination reached within 1.25 x the BFS shortest path.

    python benchmarks/bench_generalist.py                 # r = 2, 3; 900 s each; 256 held-out maps, seed 12345
    python benchmarks/bench_generalist.py --quick         # r = 2; 60 s; 64 maps
    python benchmarks/bench_generalist.py --keep runs/    # also keep the checkpoints (runs/r2, runs/r3)
    python benchmarks/bench_generalist.py --out           # also benchmarks/results/<date>-<commit>-generalist.txt
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

from _results import Output, add_out_argument, machine, out_path
from gradband.agents.evaluate import rollout
from gradband.agents.generalist import GeneralistConfig, save_generalist, train_generalist
from gradband.agents.planner import LocalPlanner
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


def success(agent: object, maps: list, env: EnvConfig, ratio: float) -> tuple[float, float]:
    """(share within ratio x BFS, share reached) of one greedy rollout per map."""
    res = rollout(agent, maps, env)  # type: ignore[arg-type]
    shortest = np.array([gm.shortest_path_length(env.connectivity) for gm in maps])
    ok = res.reached & (res.total_time.astype(np.int64) <= ratio * shortest)
    return float(ok.mean()), float(res.reached.mean())


def run(args: argparse.Namespace, out: Output) -> list[dict[str, object]]:
    held = {n: generate_maps(n, args.maps, density=args.density, seed=args.seed) for n in args.eval_sizes}
    rows = []
    for r in args.radii:
        env = EnvConfig(observation="local", view_radius=r)
        config = GeneralistConfig(
            size=args.size, density=args.density, seed=args.train_seed, max_seconds=args.max_seconds
        )
        t0 = time.perf_counter()
        agent, report = train_generalist(config, env)
        seconds = time.perf_counter() - t0
        out.print(f"r = {r}: {report.summary()}")
        if args.keep is not None:
            save_generalist(agent, Path(args.keep) / f"r{r}", report)
        row: dict[str, object] = {
            "r": r,
            "seconds": seconds,
            "updates": report.updates,
            "samples": report.samples,
            "validation": report.best_success,
            "stopped": report.stopped,
        }
        for n, maps in held.items():
            row[f"gen{n}"] = success(agent.for_size(n, n), maps, env, config.path_ratio)
            row[f"plan{n}"] = success(LocalPlanner(env, n, n), maps, env, config.path_ratio)
        rows.append(row)
    return rows


def markdown(rows: list[dict[str, object]], sizes: list[int]) -> str:
    head = ["r", "train s", "updates", "samples", "validation", "stopped"]
    for n in sizes:
        head += [f"generalist {n}x{n} (reached)", f"planner {n}x{n} (reached)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for row in rows:
        cells = [
            str(row["r"]),
            f"{row['seconds']:.0f}",
            str(row["updates"]),
            f"{row['samples']:,}",
            f"{row['validation']:.1%}",
            str(row["stopped"]),
        ]
        for n in sizes:
            for key in (f"gen{n}", f"plan{n}"):
                ok, reached = row[key]  # type: ignore[misc]
                cells.append(f"{ok:.1%} ({reached:.1%})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=20, help="training map side N (default 20)")
    p.add_argument("--radii", type=int, nargs="+", default=None, help="view radii r (default 2 3; --quick: 2)")
    p.add_argument("--eval-sizes", type=int, nargs="+", default=[20, 40], help="held-out map sides (default 20 40)")
    p.add_argument("--maps", type=int, default=None, help="held-out maps per size (default 256; --quick: 64)")
    p.add_argument("--seed", type=int, default=12345, help="seed of the held-out maps (default 12345)")
    p.add_argument("--train-seed", type=int, default=0, help="seed of the training (default 0)")
    p.add_argument("--density", type=float, default=0.1, help="obstacle density (default 0.1)")
    p.add_argument("--max-seconds", type=float, default=None, help="training budget per r (default 900; --quick: 60)")
    p.add_argument("--quick", action="store_true", help="a short run: r = 2, 60 s, 64 maps")
    p.add_argument("--keep", default=None, metavar="DIR", help="write the checkpoints to DIR/r<R>")
    add_out_argument(p, "generalist")
    args = p.parse_args(argv)
    if args.radii is None:
        args.radii = [2] if args.quick else [2, 3]
    if args.maps is None:
        args.maps = 64 if args.quick else 256
    if args.max_seconds is None:
        args.max_seconds = 60.0 if args.quick else 900.0
    with Output(out_path(args.out, "generalist")) as out:
        rows = run(args, out)
        out.print(markdown(rows, args.eval_sizes))
        m = machine()
        out.print(
            f"\n(training {args.size} x {args.size}, density {args.density}, train seed {args.train_seed}; "
            f"held-out seed {args.seed}, {args.maps} maps per size; success = reached within 1.25 x BFS; "
            f"{m['cpu']}, {os.cpu_count()} CPUs, torch {m['torch']})"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
