"""Wall time to the same success: gradband's generalist against Stable-Baselines3 PPO (issue "Any agent", item 3).

Both learn one network for all maps on the local view (r = 2) of random 20 x 20 maps (density
0.1), and both stop when their greedy policy reaches the destination within 1.25 x BFS on
``--target`` of their validation maps (256 maps), or at ``--max-seconds``:

- gradband: :func:`gradband.agents.generalist.train_generalist` with ``target_success =
  --target`` and ``eval_every = --gb-eval-every`` updates (default 2, i.e. every 16,384 samples,
  as often as SB3's; its own validation maps and stop rule; the clock includes its evaluations);
- SB3: PPO (``MlpPolicy``, net_arch (128, 128), tanh; CleanRL-like settings close to gradband's:
  lr 1e-3, 16 environments x 128 steps per update, batch 512, 4 epochs, entropy 0.01, gamma
  0.99, GAE 0.95) on ``gradband/GridPathRandom-v0`` (a new random map at every reset, the same
  rewards), validated every ``--eval-every`` (16,384) environment steps with
  :func:`gradband.agents.evaluate.rollout` on 256 maps ``generate_maps(20, 256, 0.1,
  seed=999)``; the clock includes those evaluations too.

Then both are rolled out on the same 256 held-out maps (``generate_maps(20, 256, 0.1,
seed=12345)``). Printed: wall seconds to the target, environment samples, held-out success, and
the ratio of the wall times (the issue's target: gradband >= 10 x faster).

    python benchmarks/bench_generalist_sb3.py [--target 0.9] [--max-seconds 900] [--out]
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np
import torch

from _results import Output, add_out_argument, machine, out_path
from gradband.agents.evaluate import rollout
from gradband.agents.generalist import GeneralistConfig, train_generalist
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps

LOCAL = EnvConfig(observation="local", view_radius=2)


class SB3Policy:
    """An SB3 model in memory seen through gradband's agent protocol."""

    def __init__(self, model: Any) -> None:
        self.model = model

    @property
    def env_config(self) -> EnvConfig:
        return LOCAL

    def predict(self, obs: Any, deterministic: bool = True) -> Any:
        actions, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=deterministic)
        return np.asarray(actions, dtype=np.int64)


def success(agent: Any, maps: list[Any], ratio: float = 1.25) -> float:
    res = rollout(agent, maps, LOCAL)
    shortest = np.array([gm.shortest_path_length(4) for gm in maps])
    return float(np.mean(res.reached & (res.total_time.astype(np.int64) <= ratio * shortest)))


def run_sb3(target: float, max_seconds: float, eval_every: int, seed: int) -> dict[str, Any]:
    import gymnasium
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    import gradband  # noqa: F401  (registers the environments)

    valid = generate_maps(20, 256, 0.1, seed=999)
    venv = make_vec_env(
        lambda: gymnasium.make("gradband/GridPathRandom-v0", size=20, density=0.1, observation="local", view_radius=2),
        n_envs=16,
        seed=seed,
    )
    model = PPO(
        "MlpPolicy",
        venv,
        learning_rate=1e-3,
        n_steps=128,
        batch_size=512,
        n_epochs=4,
        gamma=0.99,
        gae_lambda=0.95,
        ent_coef=0.01,
        policy_kwargs={"net_arch": [128, 128], "activation_fn": torch.nn.Tanh},
        seed=seed,
        device="cpu",
        verbose=0,
    )
    state: dict[str, Any] = {"best": 0.0, "reached_at": None, "evals": 0}
    t0 = time.perf_counter()

    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % eval_every < 16:
                state["evals"] += 1
                s = success(SB3Policy(self.model), valid)
                state["best"] = max(state["best"], s)
                if s >= target:
                    state["reached_at"] = (time.perf_counter() - t0, self.num_timesteps)
                    return False
            return time.perf_counter() - t0 < max_seconds

    model.learn(total_timesteps=10**9, callback=Stop())
    seconds = time.perf_counter() - t0
    return {"model": SB3Policy(model), "seconds": seconds, "samples": model.num_timesteps, **state}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", type=float, default=0.9, help="validation success to stop at (default 0.9)")
    p.add_argument("--max-seconds", type=float, default=900.0, help="budget of each trainer (default 900)")
    p.add_argument("--eval-every", type=int, default=16_384, help="SB3: environment steps between validations")
    p.add_argument(
        "--gb-eval-every", type=int, default=2, help="gradband: updates between validations (2 x 8,192 samples)"
    )
    p.add_argument("--gb-envs", type=int, default=256, help="gradband: environments (maps) per update (default 256)")
    p.add_argument("--seed", type=int, default=0)
    add_out_argument(p, "generalist-sb3")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    held_out = generate_maps(20, 256, 0.1, seed=12345)
    with Output(out_path(args.out, "generalist-sb3")) as out:
        t0 = time.perf_counter()
        cfg = GeneralistConfig(
            size=20,
            target_success=args.target,
            max_seconds=args.max_seconds,
            seed=args.seed,
            eval_every=args.gb_eval_every,
            n_envs=args.gb_envs,
            refresh_maps=max(1, args.gb_envs // 16),
        )
        agent, report = train_generalist(cfg, LOCAL)
        g_seconds = time.perf_counter() - t0
        g_held = success(agent, held_out)
        sb3 = run_sb3(args.target, args.max_seconds, args.eval_every, args.seed)
        s_held = success(sb3["model"], held_out)
        out.print(
            f"target: {args.target:.0%} of 256 validation maps within 1.25 x BFS; budget {args.max_seconds:g} s each"
        )
        out.print("| trainer | reached the target | wall s | env samples | held-out success (256 maps, seed 12345) |")
        out.print("|---|---|---:|---:|---:|")
        out.print(
            f"| gradband generalist (PPO, {cfg.n_envs} envs) | {report.stopped} | {g_seconds:.1f} "
            f"| {report.samples:,} | {g_held:.1%} |"
        )
        reached = sb3["reached_at"]
        best = sb3["best"]
        out.print(
            f"| SB3 PPO (16 envs) | {'yes' if reached else f'no (best {best:.1%})'} | {sb3['seconds']:.1f} "
            f"| {sb3['samples']:,} | {s_held:.1%} |"
        )
        if reached:
            out.print(f"\nwall-time ratio SB3 / gradband to the target: {sb3['seconds'] / g_seconds:.1f}")
        else:
            out.print(
                f"\nSB3 did not reach the target within {args.max_seconds:g} s: ratio > {sb3['seconds'] / g_seconds:.1f}"
            )
        m = machine()
        out.print(f"({m['cpu']}, {os.cpu_count()} CPUs, torch {m['torch']}, one torch thread)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
