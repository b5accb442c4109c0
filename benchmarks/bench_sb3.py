"""Side by side with Stable-Baselines3 A2C (issue 3): wall time to "well trained" per map.

    pip install 'gradband[sb3]'
    python benchmarks/bench_sb3.py --maps 64 --size 20 --budget 60

SB3's A2C (its default hyper-parameters, ``MlpPolicy``, 16 ``DummyVecEnv`` copies of our
``GridPathEnv`` with the same rewards and shaping; SB3 one-hot encodes the ``MultiDiscrete``
observation) trains one map at a time; a callback checks our criterion (greedy path reaches the
destination within 1.25 x BFS) every 2,048 steps and stops training when it is met or the budget
ends. The batched trainer trains the same maps in one job (one process, one thread). Both use
one torch thread; each engine's time includes building its models and environments, not the
process's one-time imports and gradband's kernel loading (paid before timing, printed). The ratio depends on ``--maps``: more maps
share the batched trainer's fixed costs per update, but one hard map can keep a large batch
going (``--tail-max-envs`` gives it more environments; BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def greedy_ok(model, gm, env_config) -> bool:  # type: ignore[no-untyped-def]
    from gradband.world.env import GridPathEnv

    env = GridPathEnv(gm, env_config)
    obs, _ = env.reset()
    limit = int(1.25 * gm.shortest_path_length())
    for _ in range(limit):
        action, _ = model.predict(obs, deterministic=True)
        obs, _, term, trunc, info = env.step(int(action))
        if info["reached"]:
            return True
        if term or trunc:
            return False
    return False


def sb3_time(gm, env_config, budget: float) -> tuple[bool, float, int]:  # type: ignore[no-untyped-def]
    from stable_baselines3 import A2C
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    from gradband.world.env import GridPathEnv

    venv = make_vec_env(lambda: GridPathEnv(gm, env_config), n_envs=16, seed=0)
    model = A2C("MlpPolicy", venv, seed=0, device="cpu", gamma=0.99)
    state = {"ok": False, "t0": time.perf_counter()}

    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % 2048 < 16:
                state["ok"] = greedy_ok(self.model, gm, env_config)
                if state["ok"]:
                    return False
            return time.perf_counter() - state["t0"] < budget

    model.learn(total_timesteps=10**9, callback=Stop())
    return bool(state["ok"]), time.perf_counter() - state["t0"], int(model.num_timesteps)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--maps", type=int, default=64)
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--budget", type=float, default=60.0, help="seconds per map for SB3")
    p.add_argument("--tail-max-envs", type=int, default=None, help="our TrainConfig.tail_max_envs (default: off)")
    args = p.parse_args()
    torch.set_num_threads(1)
    from gradband.agents.a2c import train_agents
    from gradband.agents.config import TrainConfig
    from gradband.world.env import EnvConfig
    from gradband.world.maps import generate_maps

    # One-time costs of the process are paid before either engine is timed: importing SB3, the
    # first torch optimiser, which imports torch._dynamo (about 1.4 s on this machine), and
    # loading gradband's compiled kernels from their disk cache (gradband.agents.fused.warm_up).
    t = time.perf_counter()
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        raise SystemExit("error: stable-baselines3 is not installed: pip install 'gradband[sb3]'") from None
    sb3_import = time.perf_counter() - t
    t = time.perf_counter()
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])
    adam_import = time.perf_counter() - t
    from gradband.agents import fused

    kernels = fused.warm_up()
    print(
        f"one-time costs, not timed: SB3 import {sb3_import:.2f} s, first torch optimiser {adam_import:.2f} s, "
        f"gradband kernels {kernels:.2f} s"
    )

    maps = generate_maps(args.size, args.maps, seed=0)
    env_config = EnvConfig()
    t = time.perf_counter()
    _, rep = train_agents(maps, env_config, TrainConfig(max_seconds=args.budget, tail_max_envs=args.tail_max_envs))
    ours = (time.perf_counter() - t) / args.maps
    rows = [sb3_time(gm, env_config, args.budget) for gm in maps]
    sb3 = float(np.mean([r[1] for r in rows]))
    print("| engine | maps well trained | seconds per map | env steps per map |")
    print("|---|---:|---:|---:|")
    print(f"| gradband batched A2C | {int(rep.solved.sum())}/{args.maps} | {ours:.3f} | {rep.samples // args.maps:,} |")
    print(
        f"| Stable-Baselines3 A2C | {sum(r[0] for r in rows)}/{args.maps} | {sb3:.3f} (budget {args.budget:g} s) | {int(np.mean([r[2] for r in rows])):,} |"
    )
    print(
        f"\nwall-time ratio SB3 / gradband: {sb3 / ours:.0f} x (SB3 maps that missed the bar count with their full budget)"
    )


if __name__ == "__main__":
    main()
