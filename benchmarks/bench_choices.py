"""Updates (and seconds) to "all maps well trained" for one training setting — the measurement
behind the trainer's defaults (BENCHMARKS.md, "Measured choices").

    python benchmarks/bench_choices.py N MAPS '{"explore_start_prob": 0.5}' ['{"observation": "blind"}'] ['{"encoding": "cell"}']

The three JSON arguments are TrainConfig, EnvConfig and ModelConfig overrides. Update counts do
not depend on machine load (seconds do).
"""

from __future__ import annotations

import argparse
import json

import torch

from gradband.agents.a2c import default_model_config, train_agents
from gradband.agents.config import TrainConfig
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("n", type=int, metavar="N", help="map size (N x N)")
    p.add_argument("maps", type=int, metavar="MAPS", help="number of maps")
    for name, cls in (("train", "TrainConfig"), ("env", "EnvConfig"), ("model", "ModelConfig")):
        p.add_argument(name, type=json.loads, nargs="?", default={}, help=f"{cls} overrides as a JSON object")
    args = p.parse_args()
    torch.set_num_threads(1)
    n, m = args.n, args.maps
    train_kw, env_kw, model_kw = args.train, args.env, args.model
    maps = generate_maps(n, m, seed=0)
    env = EnvConfig(**env_kw)
    base = default_model_config(n, n, env)
    model = type(base)(**{**base.to_dict(), **model_kw})
    train_kw.setdefault("max_seconds", 300.0)
    hist: list[tuple[float, float]] = []
    _, rep = train_agents(
        maps,
        env,
        TrainConfig(**train_kw),
        model,
        progress=lambda r: hist.append((r["seconds"], r["charts/solved_share"])),
    )
    marks: dict[float, float] = {}
    for s, f in hist:
        for q in (0.5, 0.9, 1.0):
            if f >= q and q not in marks:
                marks[q] = round(s, 1)
    print(
        json.dumps({"N": n, "maps": m, "train": train_kw, "env": env_kw, "model": model_kw}),
        rep.summary(),
        "seconds to share:",
        marks,
    )


if __name__ == "__main__":
    main()
