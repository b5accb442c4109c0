"""Time CDG (paper Algorithm 1, no rollouts) per map: ``python benchmarks/bench_cdg.py``.

For each size N (default 20, 50, 100) it draws a few random N x N maps
(:func:`gradband.world.maps.generate_random_map`), builds the synthetic value map "minus the BFS
distance to the destination" (:func:`gradband.attack.cdg.synthetic_value_map`, not timed) and times
:func:`gradband.attack.cdg.generate_examples`: best of ``--repeats`` runs per map, then the median and the
worst of those over the maps. Target: at most 50 ms for a 100 x 100 map. ``--versus-old`` times the
former defaults (PCHIP surface, Brent-only line search) in the same run, map by map beside the
settings asked for.
"""

from __future__ import annotations

import argparse
import statistics
import time

from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.config import CDGConfig
from gradband.attack.gradient_function import INTERPOLATIONS
from gradband.world.maps import generate_random_map


def best_ms(fn: object, repeats: int) -> float:
    """Best wall time of ``repeats`` calls of ``fn()``, in milliseconds."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()  # type: ignore[operator]
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[20, 50, 100])
    parser.add_argument("--maps", type=int, default=5, help="maps per size")
    parser.add_argument("--repeats", type=int, default=7, help="runs per map (best is kept)")
    parser.add_argument("--density", type=float, default=0.1)
    parser.add_argument("--mode", choices=["per_axis", "joint"], default="per_axis")
    parser.add_argument("--interpolation", choices=INTERPOLATIONS, default=CDGConfig().interpolation)
    parser.add_argument("--line-samples", type=int, default=CDGConfig().line_samples, help="0 = Brent alone")
    parser.add_argument("--versus-old", action="store_true", help="also time pchip + Brent alone")
    args = parser.parse_args(argv)
    configs = {
        f"{args.interpolation}, line_samples {args.line_samples}": CDGConfig(
            mode=args.mode, interpolation=args.interpolation, line_samples=args.line_samples
        )
    }
    if args.versus_old:
        configs["pchip, line_samples 0 (former defaults)"] = CDGConfig(
            mode=args.mode, interpolation="pchip", line_samples=0
        )
    print(
        f"CDG per map (best of {args.repeats} runs; median / max over {args.maps} maps), "
        f"density {args.density}, mode {args.mode}"
    )
    for n in args.sizes:
        times: dict[str, list[float]] = {k: [] for k in configs}
        counts = {k: {"valid": 0, "blocking": 0, "empty": 0} for k in configs}
        for seed in range(args.maps):
            gm = generate_random_map(n, args.density, seed=seed)
            value = synthetic_value_map(gm)
            for name, config in configs.items():
                result = generate_examples(gm, value, config)  # warm-up, and the counts
                for k, c in result.counts().items():
                    counts[name][k] += c
                times[name].append(
                    best_ms(lambda gm=gm, value=value, c=config: generate_examples(gm, value, c), args.repeats)
                )
        for name in configs:
            c = counts[name]
            print(
                f"N = {n:4d}: {statistics.median(times[name]):7.2f} ms median, {max(times[name]):7.2f} ms max   "
                f"examples valid/blocking/empty: {c['valid']}/{c['blocking']}/{c['empty']}   [{name}]"
            )


if __name__ == "__main__":
    main()
