"""How often the immunity oracle decides, and how fast (issue "Immunity that is certified", item 1).

For random N x N maps (``generate_maps(N, M, density, seed)``), each observation class and a
baffle length L, run :func:`gradband.defence.oracle.immunity_oracle` with a time limit per map,
and print per map: the answer (feasible / infeasible / unknown), the time to the answer, the
whole time (core shrinking included), the baffles, the observations, the core's size; then per
class: the share decided, the answers, the median and worst time to decide. Every feasible
policy is certified independently with :func:`gradband.attack.certify.certify` (a mismatch
raises). The issue's target: >= 90 % of random 8 x 8 maps decided at L = 2 within 60 s each.

    python benchmarks/bench_oracle.py --size 8 --maps 20 --length 2 --seconds 60 --workers 2
    python benchmarks/bench_oracle.py --size 10 --maps 8 --length 3 --seconds 60 --workers 2
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import sys
import time

from gradband.attack.certify import certify
from gradband.attack.config import CertifyConfig
from gradband.defence.oracle import OracleConfig, immunity_oracle
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=8)
    p.add_argument("--maps", type=int, default=20)
    p.add_argument("--density", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--length", type=int, default=2)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--observations", nargs="+", default=["blind", "perceptive", "local"])
    p.add_argument("--view-radius", type=int, default=2)
    args = p.parse_args(argv)
    print(f"# bench_oracle {' '.join(sys.argv[1:])}")
    print(
        f"# {platform.processor() or platform.machine()}, Python {platform.python_version()}, {time.strftime('%Y-%m-%d')}"
    )
    maps = generate_maps(args.size, args.maps, args.density, seed=args.seed)
    cfg = OracleConfig(max_length=args.length, max_seconds=args.seconds, workers=args.workers)
    summary = []
    for obs in args.observations:
        env = EnvConfig(observation=obs, view_radius=args.view_radius) if obs == "local" else EnvConfig(observation=obs)
        decided: list[float] = []
        answers: dict[str, int] = {"feasible": 0, "infeasible": 0, "unknown": 0}
        for i, gm in enumerate(maps):
            res = immunity_oracle(gm, env, cfg)
            answers[res.status] += 1
            if res.status != "unknown":
                decided.append(res.decide_seconds)
            if res.policy is not None:
                cert = certify(res.policy, gm, env, CertifyConfig(max_length=args.length))
                if not cert.certified:
                    raise AssertionError(
                        f"map {i}: the oracle's policy is not certified ({cert.succeeded} baffles succeed)"
                    )
            print(
                f"{obs:10s} map {i:3d}: {res.status:10s} decided {res.decide_seconds:6.2f} s, all {res.seconds:6.2f} s, "
                f"{res.n_baffles} baffles ({res.n_blocking} blocking left out), {res.n_observations} observations, "
                f"core {len(res.core)}{' (minimal)' if res.core_minimal else ''}",
                flush=True,
            )
        share = len(decided) / len(maps)
        med = statistics.median(decided) if decided else math.nan
        worst = max(decided) if decided else math.nan
        summary.append(
            f"| {obs} | {args.size} x {args.size} | {args.length} | {len(decided)}/{len(maps)} = {100 * share:.0f} % | "
            f"{answers['feasible']} / {answers['infeasible']} / {answers['unknown']} | {med:.2f} | {worst:.2f} |"
        )
    print()
    print(
        "| observation | maps | L | decided within the limit | feasible / infeasible / unknown | median s to decide | worst s |"
    )
    print("|---|---|---:|---|---|---:|---:|")
    print("\n".join(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
