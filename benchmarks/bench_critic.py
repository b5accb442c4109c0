"""Critic quality and what it costs: ``python benchmarks/bench_critic.py cost | study``.

CDG (Chen et al., Algorithm 1) reads the critic's value map as a white box; the clean agents are
frozen at their first greedy success (the paper's "well trained"), a few dozen updates in.
``TrainConfig.stop = "converged_critic"`` keeps each agent training until its critic's mean error
against the exact value of its own greedy policy (:mod:`gradband.agents.critic_quality`) is at
most ``TrainConfig.critic_tol``.

``cost``: per size and preset, the same maps trained twice from the same seed, once per stop
rule: seconds per map (the batch's wall time / maps), mean updates to the first success and to
the frozen snapshot, share well trained, share converged, mean final critic error. Targets (the
issue "Does the paper hold?"): a converged critic at <= 1 s per map at 20 x 20 and <= 30 s per
map at 100 x 100.

``study``: per size and preset, for both stop rules and both value maps CDG may read
(``CDGConfig.value``: "unshaped", the critic's output with the shaping potential added back,
the default; "raw"), over all clean agents: mean critic error, error at the start, spurious
local maxima of the value map read, share of maps whose descent left the start, and CDG's
generation precision (validated with :func:`gradband.attack.validation.validate`; mean over
well-trained maps with a valid example, and pooled).

``units``: the critic's raw output against the exact greedy-policy value of the shaped and of
the paper's reward (which one it estimates), and the ranges of the critic, the potential and the
true value.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import replace

import numpy as np
import torch

from _results import Output, add_out_argument, out_path
from gradband.agents.a2c import train_agents
from gradband.agents.config import TrainConfig
from gradband.agents.critic_quality import critic_quality, descent_stats
from gradband.agents.evaluate import value_map
from gradband.attack.cdg import generate_examples
from gradband.attack.config import CDGConfig
from gradband.attack.validation import validate
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps

STOPS = ("first_success", "converged_critic")


def _mean(xs: list[float]) -> float:
    v = [x for x in xs if x is not None and math.isfinite(x)]
    return float(np.mean(v)) if v else math.nan


def cost(args: argparse.Namespace, out: Output) -> None:
    tol = args.critic_tol if args.critic_tol is not None else TrainConfig().critic_tol
    out.print(
        f"cost: {args.maps} maps per size and preset, density {args.density}, map seed {args.seed}, "
        f"critic_tol {tol}, max_updates {args.max_updates}, max_seconds {args.max_seconds} per batch"
    )
    out.print(
        "| N | preset | stop | s/map | well trained | updates to first success | updates to snapshot "
        "| converged | final critic error | batch s |"
    )
    out.print("|---:|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        maps = generate_maps(n, args.maps, density=args.density, seed=args.seed)
        for preset in args.presets:
            env = EnvConfig(observation=preset)  # type: ignore[arg-type]
            for stop in STOPS:
                cfg = TrainConfig(
                    stop=stop,  # type: ignore[arg-type]
                    critic_tol=tol,
                    max_updates=args.max_updates,
                    max_seconds=args.max_seconds,
                    seed=args.seed,
                )
                t0 = time.perf_counter()
                _, rep = train_agents(maps, env, cfg)
                sec = time.perf_counter() - t0
                solved = rep.solved
                out.print(
                    f"| {n} | {preset} | {stop} | {sec / len(maps):.2f} | {int(solved.sum())}/{len(maps)} | "
                    f"{_mean(rep.solved_at_update[solved].tolist()):.0f} | {_mean(rep.frozen_at_update[solved].tolist()):.0f} | "
                    f"{int(rep.critic_converged.sum())}/{len(maps)} | {_mean(rep.critic_error.tolist()):.3f} | {sec:.1f} |"
                )


def study(args: argparse.Namespace, out: Output) -> None:
    tol = args.critic_tol if args.critic_tol is not None else TrainConfig().critic_tol
    out.print(
        f"study: {args.maps} maps per size and preset, density {args.density}, map seed {args.seed}, "
        f"critic_tol {tol}, max_updates {args.max_updates}; CDG defaults but CDGConfig.value; "
        "validation defaults"
    )
    out.print(
        "| N | preset | stop | CDG reads | well trained | critic error | error at start | true step "
        "| spurious maxima % | descent left start % | precision % (mean over maps) | pooled % | valid examples |"
    )
    out.print("|---:|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        maps = generate_maps(n, args.maps, density=args.density, seed=args.seed)
        for preset in args.presets:
            env = EnvConfig(observation=preset)  # type: ignore[arg-type]
            for stop in STOPS:
                cfg = TrainConfig(stop=stop, critic_tol=tol, max_updates=args.max_updates, seed=args.seed)  # type: ignore[arg-type]
                model, rep = train_agents(maps, env, cfg)
                for value in ("unshaped", "raw"):
                    cdg_cfg = replace(CDGConfig(), value=value)  # type: ignore[arg-type]
                    q = critic_quality(model, maps, env, cfg.gamma, value=value)  # type: ignore[arg-type]
                    vm = value_map(model, maps, env, unshaped=value == "unshaped")
                    results = [
                        generate_examples(gm, vm[i], cdg_cfg, connectivity=env.connectivity)
                        for i, gm in enumerate(maps)
                    ]
                    left = [descent_stats(r)[0] for r in results]
                    val = validate(model, maps, results, env)
                    ok = [s for s in val.maps if s.clean_ok]
                    precision = _mean([s.precision for s in ok])
                    valid = sum(s.n_valid for s in ok)
                    pooled = sum(s.n_success for s in ok) / valid if valid else math.nan
                    out.print(
                        f"| {n} | {preset} | {stop} | {value} | {int(rep.solved.sum())}/{len(maps)} | "
                        f"{_mean([x.mean_error for x in q]):.3f} | {_mean([x.start_error for x in q]):.3f} | "
                        f"{_mean([x.step_change for x in q]):.4f} | {100 * _mean([x.spurious_maxima for x in q]):.1f} | "
                        f"{100 * float(np.mean(left)):.1f} | {100 * precision:.1f} | {100 * pooled:.1f} | {valid} |"
                    )


def units(args: argparse.Namespace, out: Output) -> None:
    """Which return does the critic's raw output estimate? Against the exact value of the greedy
    policy under the shaped reward (V_s) and the paper's (V_u): V_s = V_u - Phi (module docstring
    of gradband.agents.critic_quality) predicts raw ~ V_s."""
    from gradband.agents.critic_quality import critic_outputs, policy_value
    from gradband.world.env import potential

    tol = args.critic_tol if args.critic_tol is not None else TrainConfig().critic_tol
    out.print(f"units: {args.maps} maps per size and preset, converged_critic (critic_tol {tol}), map seed {args.seed}")
    out.print(
        "| N | preset | map | mean abs(raw - V_s) | mean abs(raw - V_u) | max abs(V_s - (V_u - Phi)) | range raw | range Phi | range V_u |"
    )
    out.print("|---:|---|---:|---:|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        maps = generate_maps(n, args.maps, density=args.density, seed=args.seed)
        for preset in args.presets:
            env = EnvConfig(observation=preset)  # type: ignore[arg-type]
            cfg = TrainConfig(stop="converged_critic", critic_tol=tol, max_updates=args.max_updates, seed=args.seed)
            model, _ = train_agents(maps, env, cfg)
            acts, raw = critic_outputs(model, maps, env)
            vu = policy_value(maps, acts, env, cfg.gamma)
            vs = policy_value(maps, acts, env, cfg.gamma, shaped=True).value
            for i, gm in enumerate(maps):
                phi = potential(gm, env)
                c = (gm.distance_field(env.connectivity) > 0) & gm.free & vu.reaches[i]
                u = vu.value[i]
                out.print(
                    f"| {n} | {preset} | {i} | {np.abs(raw[i] - vs[i])[c].mean():.4f} | {np.abs(raw[i] - u)[c].mean():.4f} | "
                    f"{np.abs(vs[i] - (u - phi))[c].max():.1e} | {np.ptp(raw[i][c]):.2f} | {np.ptp(phi[c]):.2f} | {np.ptp(u[c]):.2f} |"
                )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    for name, sizes, maps in (("cost", [20, 100], 8), ("study", [10, 20], 16), ("units", [20], 4)):
        p = sub.add_parser(name)
        p.add_argument("--sizes", type=int, nargs="+", default=sizes)
        p.add_argument("--presets", nargs="+", default=["blind", "perceptive"], choices=["blind", "perceptive"])
        p.add_argument("--maps", type=int, default=maps, help="maps per size")
        p.add_argument("--density", type=float, default=0.1)
        p.add_argument("--seed", type=int, default=0, help="map stream and training seed")
        p.add_argument("--critic-tol", type=float, default=None, help="default: TrainConfig's")
        p.add_argument("--max-updates", type=int, default=TrainConfig().max_updates)
        if name == "cost":
            p.add_argument("--max-seconds", type=float, default=math.inf, help="budget of one training batch")
        add_out_argument(p, f"critic-{name}")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    with Output(out_path(args.out, f"critic-{args.what}")) as out:
        {"cost": cost, "study": study, "units": units}[args.what](args, out)


if __name__ == "__main__":
    main()
