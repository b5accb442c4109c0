"""Time the batched validation module (Algorithm 2): ``python benchmarks/bench_validation.py``.

Draws ``--maps`` random N x N maps (default 64 maps of 100 x 100), generates their CDG examples
from the synthetic value map "minus the BFS distance" (:func:`gradband.attack.cdg.synthetic_value_map`;
an untrained critic's value map is noise, and CDG is not what is timed here), and validates every
valid example of every map with :func:`gradband.attack.validation.validate` in ONE batched rollout call,
one network per map.

The networks are **untrained** (``ActorCritic(..., n_models=maps)`` at its initialisation): the
cost of a rollout step does not depend on the weights, and an untrained greedy agent rarely
reaches the destination, so nearly every episode runs the full ``T_max = 4 (H + W)`` steps — the
worst case; a trained agent, whose clean and failed-attack episodes end early, is faster.

Reported: rollouts (clean maps + valid examples), wall time of ``validate`` (best of
``--repeats``), rollouts/s, environment steps/s (the sum of ``T_total``), and, timed separately,
the part spent building the vectorised environment (``VecGridEnv`` over the same maps, without
rewards, as ``rollout`` builds it: blocked bits per map) that ``rollout`` does before its first
step.

``--compare K`` instead trains agents on K small maps (``--compare-size``, default 10 x 10;
batched A2C, ``TrainConfig(max_seconds=...)``), runs CDG on each agent's own value map and prints
CDG's generation precision beside the random and exhaustive baselines
(:func:`gradband.attack.baselines.attack_table`), each validated in one batched call.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch

from gradband.agents.a2c import train_agents
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.evaluate import value_map
from gradband.agents.models import ActorCritic
from gradband.attack.baselines import attack_table, exhaustive_baffles, random_baseline
from gradband.attack.cdg import generate_examples, synthetic_value_map
from gradband.attack.validation import summarize_by_size, validate
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps
from gradband.world.vec_env import VecGridEnv


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maps", type=int, default=64)
    parser.add_argument("--size", type=int, default=100)
    parser.add_argument("--density", type=float, default=0.1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1, help="validate calls timed (best is kept)")
    parser.add_argument("--threads", type=int, default=None, help="torch intra-op threads (default: torch's)")
    parser.add_argument("--compare", type=int, default=0, metavar="K", help="compare attacks on K trained maps instead")
    parser.add_argument("--compare-size", type=int, default=10)
    parser.add_argument("--train-seconds", type=float, default=120.0)
    parser.add_argument("--exhaustive-length", type=int, default=3)
    parser.add_argument(
        "--observation",
        choices=("perceptive", "blind"),
        default="perceptive",
        help="observation preset of the compared agents",
    )
    args = parser.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if args.compare:
        compare(args)
        return

    env = EnvConfig()
    t0 = time.perf_counter()
    maps = generate_maps(args.size, args.maps, density=args.density, seed=args.seed)
    results = [generate_examples(gm, synthetic_value_map(gm)) for gm in maps]
    t_gen = time.perf_counter() - t0
    model = ActorCritic(ModelConfig(height=args.size, width=args.size), n_models=args.maps, seed=args.seed)
    model.eval()
    counts = {k: sum(r.counts()[k] for r in results) for k in ("valid", "blocking", "empty")}
    n_rollouts = args.maps + counts["valid"]
    print(
        f"{platform.processor() or platform.machine()}, torch {torch.__version__}, "
        f"{torch.get_num_threads()} threads; {args.maps} maps of {args.size} x {args.size}, "
        f"density {args.density}, untrained networks (one per map), T_max {env.t_max(args.size, args.size)}"
    )
    print(
        f"CDG examples: {sum(len(r.examples) for r in results)} "
        f"(valid {counts['valid']}, blocking {counts['blocking']}, empty {counts['empty']}); "
        f"maps + CDG took {t_gen:.1f} s (not timed below)"
    )

    # The environment set-up that rollout does first, on the same batch.
    batch = maps + [ex.grid_map() for r in results for ex in r.valid]
    t0 = time.perf_counter()
    VecGridEnv(batch, 1, env, rewards=False)
    t_env = time.perf_counter() - t0
    del batch

    best = float("inf")
    val = None
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        val = validate(model, maps, results, env)
        best = min(best, time.perf_counter() - t0)
    assert val is not None
    steps = int(np.asarray(val.rollouts.total_time, dtype=np.int64).sum())
    reached = int(val.rollouts.reached.sum())
    print(
        f"validate: {n_rollouts} rollouts in ONE call, {best:.1f} s -> {n_rollouts / best:,.0f} rollouts/s, "
        f"{steps / best:,.0f} env steps/s ({steps:,} steps, {reached} episodes reached the destination)"
    )
    print(
        f"  of which VecGridEnv set-up (timed separately): {t_env:.1f} s "
        f"({1e3 * t_env / n_rollouts:.2f} ms per rollout); stepping + policy: {best - t_env:.1f} s"
    )
    success = sum(m.n_success for m in val.maps)
    print(f"  (untrained agents: {success} of {counts['valid']} examples 'succeed'; meaningless, timing only)")


def compare(args: argparse.Namespace) -> None:
    """CDG vs random vs exhaustive baffles on K briefly trained agents."""
    env = EnvConfig(observation=args.observation)
    maps = generate_maps(args.compare_size, args.compare, density=args.density, seed=args.seed)
    t0 = time.perf_counter()
    model, report = train_agents(maps, env, TrainConfig(max_seconds=args.train_seconds, seed=args.seed))
    print(f"trained: {report.summary()} ({time.perf_counter() - t0:.0f} s)")
    values = value_map(model, maps, env)
    results = [generate_examples(gm, v) for gm, v in zip(maps, values, strict=True)]
    vals = {"CDG": validate(model, maps, results, env)}
    rnd = random_baseline(maps, results, seed=args.seed)
    vals["random"] = validate(model, maps, [r.examples for r in rnd], env)
    exh = [exhaustive_baffles(gm, args.exhaustive_length) for gm in maps]
    vals[f"exhaustive <= {args.exhaustive_length}"] = validate(model, maps, exh, env)
    (size,) = summarize_by_size(vals["CDG"].maps)
    print(
        f"CDG per-map mean precision {size.precision.format()} (t 95 %, {size.precision.n} maps), "
        f"paper-style {size.precision_paper.format()}; excluded (clean run failed) {size.n_excluded_clean}, "
        f"no valid example {size.n_without_valid}"
    )
    print(
        f"{'attack':<16} {'maps':>4} {'valid':>6} {'block':>5} {'empty':>5} {'succ':>5}  "
        f"{'pooled (Wilson 95 %)':<22} {'mean (t 95 %)':<22} {'attacked':>8}"
    )
    for r in attack_table(vals):
        pooled = f"{100 * r['pooled_precision']:.1f} [{100 * r['pooled_ci_low']:.1f}, {100 * r['pooled_ci_high']:.1f}]"
        mean = f"{100 * r['mean_precision']:.1f} [{100 * r['mean_ci_low']:.1f}, {100 * r['mean_ci_high']:.1f}]"
        print(
            f"{r['attack']:<16} {r['maps']:>4} {r['valid']:>6} {r['blocking']:>5} {r['empty']:>5} {r['success']:>5}  "
            f"{pooled:<22} {mean:<22} {100 * r['maps_attacked']:7.0f}%"
        )


if __name__ == "__main__":
    main()
