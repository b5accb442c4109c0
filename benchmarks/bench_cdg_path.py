"""CDG against CDG-path (ours), both fit variants, on the same agents: generation precision.

    python benchmarks/bench_cdg_path.py --size 20 --maps 32 [--presets blind perceptive] [--out]

Per preset: ``--maps`` random N x N maps (density 0.1, seed 0), one clean agent each (the sweep's
defaults: ``TrainConfig()``, ``EnvConfig()`` with the preset), the value map CDG reads
(``CDGConfig().value``), the clean greedy paths, then CDG (:func:`gradband.attack.cdg.generate_examples`)
and CDG-path with ``path_fit = "trajectory"`` and ``"ridge"``
(:func:`gradband.attack.cdg_path.generate_path_examples`), every example validated with the
default ``ValidationConfig()``. Generation precision is the sweep report's: the mean over
well-trained maps whose clean run reaches the destination and that have a valid example, with a
95 % Student-t interval (:func:`gradband.stats.t_interval`); also the pooled success / valid and
the share of valid examples whose baffle covers a cell of the clean path. Paired: every attack sees
the same agents. Results: BENCHMARKS.md, "CDG-path".
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import torch

from _results import Output, add_out_argument, out_path
from gradband.agents.a2c import train_agents
from gradband.agents.config import TrainConfig
from gradband.agents.evaluate import value_map
from gradband.attack.cdg import generate_examples
from gradband.attack.cdg_path import generate_path_examples, greedy_paths
from gradband.attack.config import CDGConfig
from gradband.attack.validation import validate
from gradband.stats import t_interval
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--maps", type=int, default=32)
    p.add_argument("--density", type=float, default=0.1)
    p.add_argument("--presets", nargs="+", default=["blind", "perceptive"], choices=["blind", "perceptive"])
    add_out_argument(p, "cdg-path")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    maps = generate_maps(args.size, args.maps, density=args.density, seed=0)
    base = CDGConfig()
    attacks = {
        "cdg": None,
        "cdg-path trajectory": replace(base, path_fit="trajectory"),
        "cdg-path ridge": replace(base, path_fit="ridge"),
    }
    with Output(out_path(args.out, "cdg-path")) as out:
        out.print(f"{args.maps} maps of {args.size} x {args.size}, density {args.density:g}, seed 0; default settings")
        out.print(
            "| preset | attack | well trained | maps judged | precision % [95 % CI] | pooled % | valid | on clean path % |"
        )
        out.print("|---|---|---:|---:|---|---:|---:|---:|")
        for preset in args.presets:
            env = EnvConfig(observation=preset)
            t0 = time.perf_counter()
            model, report = train_agents(maps, env, TrainConfig())
            seconds = time.perf_counter() - t0
            values = value_map(model, maps, env, unshaped=base.value == "unshaped")
            paths = greedy_paths(model, maps, env)
            for name, cfg in attacks.items():
                if cfg is None:
                    results = [
                        generate_examples(gm, values[i], base, connectivity=env.connectivity)
                        for i, gm in enumerate(maps)
                    ]
                else:
                    results = [
                        generate_path_examples(gm, values[i], paths[i], cfg, connectivity=env.connectivity)
                        for i, gm in enumerate(maps)
                    ]
                val = validate(model, maps, results, env)
                per_map = [
                    s.precision for s in val.maps if report.solved[s.map_id] and s.clean_ok
                ]  # NaN where no valid example: dropped by t_interval, as in the report
                iv = t_interval(per_map)
                valid = [o for o in val.examples if o.category == "valid" and report.solved[o.map_id]]
                succ = sum(o.success for o in valid)
                on = sum(bool(set(o.cells) & set(paths[o.map_id])) for o in valid)
                out.print(
                    f"| {preset} | {name} | {int(report.solved.sum())}/{len(maps)} | {iv.n} | {iv.format()} | "
                    f"{100 * succ / max(len(valid), 1):.1f} | {len(valid)} | {100 * on / max(len(valid), 1):.1f} |"
                )
            out.print(f"<!-- {preset}: training {seconds:.1f} s -->")


if __name__ == "__main__":
    main()
