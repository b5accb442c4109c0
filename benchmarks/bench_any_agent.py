"""Speed of validation and certification for agents gradband did not train (issue "Any agent", item 5).

Targets of the issue: validating 10,000 examples of a generalist at 20 x 20 in <= 10 s, and
certifying one 40 x 40 map at L = 3 for a generalist in <= 30 s, side by side with gradband's
per-map agent. The agents, each on the same maps and examples:

- ``per-map (fused)``: gradband's per-map networks (a stack of ``--maps`` perceptive agents,
  trained here for ``--train-updates`` updates; their fused, batched rollout path);
- ``per-map (protocol)``: the same networks seen only through the agent interface, one network
  and map at a time (the generic path: one ``predict`` call per step);
- ``torch MLP (local view)``: a ``torch.nn.Module`` (27 -> 64 -> 64 -> 4 logits, plus a value
  head; random weights: its speed, not its skill) through
  :class:`gradband.agents.adapters.TorchModuleAgent` on the local view (r = 2), one network for
  all maps, the shape of a generalist;
- ``local planner``: :class:`gradband.agents.planner.LocalPlanner` (r = 2), one agent for all maps.

Validation: ``--maps`` maps of 20 x 20 (density 0.1), the first ``10,000 / maps`` exhaustive
straight baffles of 1-3 cells of each (:func:`gradband.attack.baselines.exhaustive_baffles`),
validated in one :func:`gradband.attack.validation.validate` call per agent (the generic path:
per map, since one network acts for all maps the call takes every map at once). An untrained
MLP rarely reaches the destination, so its rollouts run to T_max: the worst case.
Certification: :func:`gradband.attack.certify.certify` at L = 3 on one 40 x 40 map, greedy, with
the shortcut (the MLP's clean run must succeed for certification to run, so the MLP is left out
there; the planner and the per-map agent are timed).

    python benchmarks/bench_any_agent.py [--maps 16] [--examples 10000] [--out]
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np
import torch

from _results import Output, add_out_argument, machine, out_path
from gradband.agents.a2c import train_agents
from gradband.agents.adapters import TorchModuleAgent
from gradband.agents.config import TrainConfig
from gradband.agents.planner import LocalPlanner
from gradband.attack.baselines import exhaustive_baffles
from gradband.attack.certify import certify
from gradband.attack.config import CertifyConfig
from gradband.attack.validation import validate
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps


class ProtocolOnly:
    """A gradband network seen through the agent interface alone (the generic rollout path)."""

    def __init__(self, model: Any) -> None:
        self.model = model

    @property
    def env_config(self) -> EnvConfig:
        return self.model.env_config

    def predict(self, obs: Any, deterministic: bool = True) -> Any:
        return self.model.predict(obs, deterministic)

    def predict_values(self, obs: Any) -> Any:
        return self.model.predict_values(obs)


class MLP(torch.nn.Module):
    """Observation -> (logits, value): the shape of a local-view generalist."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int = 64) -> None:
        super().__init__()
        self.body = torch.nn.Sequential(
            torch.nn.Linear(obs_dim, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, hidden), torch.nn.Tanh()
        )
        self.pi = torch.nn.Linear(hidden, n_actions)
        self.v = torch.nn.Linear(hidden, 1)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.body(obs)
        return self.pi(h), self.v(h).squeeze(-1)


def _timed(fn: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--maps", type=int, default=16, help="20 x 20 maps of the validation (default 16)")
    p.add_argument("--examples", type=int, default=10_000, help="examples validated in all (default 10,000)")
    p.add_argument("--train-updates", type=int, default=3000, help="updates of the per-map agents (default 3000)")
    add_out_argument(p, "any-agent")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    torch.manual_seed(0)
    with Output(out_path(args.out, "any-agent")) as out:
        maps = generate_maps(20, args.maps, density=0.1, seed=0)
        per = -(-args.examples // args.maps)
        examples = [exhaustive_baffles(gm, 3, max_examples=50_000)[:per] for gm in maps]
        n_examples = sum(len(e) for e in examples)
        perceptive = EnvConfig()
        model, trained = train_agents(maps, perceptive, TrainConfig(max_updates=args.train_updates, max_seconds=300))
        local = EnvConfig(observation="local")
        mlp = TorchModuleAgent(MLP(local.obs_dim(), local.n_actions), local)
        planner = LocalPlanner(local, 20, 20)
        validate(planner, maps[:1], [examples[0][:4]])  # compile the kernels outside the clock
        validate(model, maps[:1], [examples[0][:4]], net=[0])
        rows = []
        _, s = _timed(lambda: validate(model, maps, examples))
        rows.append(("per-map (fused)", s))
        nets = model.unstack()

        def per_map_protocol() -> None:
            for i, gm in enumerate(maps):
                validate(ProtocolOnly(nets[i]), [gm], [examples[i]])

        _, s = _timed(per_map_protocol)
        rows.append(("per-map (protocol, one map at a time)", s))
        _, s = _timed(lambda: validate(mlp, maps, examples))
        rows.append(("torch MLP, local view r = 2 (untrained: rollouts to T_max)", s))
        _, s = _timed(lambda: validate(planner, maps, examples))
        rows.append(("local planner, r = 2", s))
        out.print(
            f"validation: {n_examples:,} examples (exhaustive baffles of 1-3 cells) on {args.maps} maps of 20 x 20, "
            f"one validate call per agent; per-map agents well trained: {int(np.sum(trained.solved))}/{args.maps}"
        )
        out.print("| agent | seconds | examples / s | target <= 10 s |")
        out.print("|---|---:|---:|:---:|")
        for name, s in rows:
            out.print(f"| {name} | {s:.2f} | {n_examples / s:,.0f} | {'yes' if s <= 10 else 'no'} |")

        big = generate_maps(40, 1, density=0.1, seed=1)
        big_model, big_trained = train_agents(big, perceptive, TrainConfig(max_updates=20_000, max_seconds=300))
        cfg = CertifyConfig(max_length=3)
        out.print("")
        out.print("certification at L = 3 of one 40 x 40 map (greedy, with the shortcut):")
        out.print("| agent | seconds | baffles | rolled out | succeeded | target <= 30 s |")
        out.print("|---|---:|---:|---:|---:|:---:|")
        for name, agent in (
            ("per-map (fused)" + ("" if big_trained.solved[0] else ", NOT well trained"), big_model),
            ("local planner, r = 2", LocalPlanner(local, 40, 40)),
        ):
            try:
                res, s = _timed(lambda agent=agent: certify(agent, big[0], config=cfg))
            except Exception as exc:  # a clean run that fails: nothing to certify
                out.print(f"| {name} | - | - | - | {type(exc).__name__}: {exc} | - |")
                continue
            out.print(
                f"| {name} | {s:.2f} | {len(res.baffles):,} | {int(res.simulated.sum()):,} | {res.succeeded:,} "
                f"| {'yes' if s <= 30 else 'no'} |"
            )
        m = machine()
        out.print(f"\n({m['cpu']}, {os.cpu_count()} CPUs, torch {m['torch']}, one torch thread)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
