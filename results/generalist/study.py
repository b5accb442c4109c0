"""The generalist study: attacks, certification and defences of agents that see two cells around.

Issue "Any agent", item 4. One network for all maps on the local view -- gradband generalists
(r = 2, 3) and a Stable-Baselines3 PPO generalist (r = 2) -- beside gradband's per-map perceptive
and blind agents, on the same held-out maps: maps 0 .. 255 of ``generate_maps(N, 256, 0.1,
seed=0)`` at N = 20 and 40. Those are the first 256 maps of the paper-scale run
(``results/paper-scale``, seed 0, density 0.1), whose committed exports give the per-map agents'
rows on the very same maps; the generalists are attacked here with the paper-scale run's own
settings (``results/paper-scale/config.toml``: CDG, validation, baselines, certification).

Steps (each writes one piece under ``results/generalist/pieces/``, atomically; a piece that
exists is skipped, so the study resumes where it was killed)::

    python results/generalist/study.py agents            # SB3 PPO generalist(s) (the gradband ones: README)
    python results/generalist/study.py attack AGENT N    # clean run, CDG, CDG-path, random, exhaustive, certify L = 3
    python results/generalist/study.py defend AGENT N METHOD [--maps K]
    python results/generalist/study.py report            # report.md, tables/*.csv, figures/*.png

AGENT is a directory or file under ``results/generalist/agents/`` (``gradband-r2``,
``gradband-r3``, ``sb3-ppo-r2.zip``). Run from the repository root with the project installed.
"""

from __future__ import annotations

import argparse
import csv
import gzip
import io
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
AGENTS = HERE / "agents"
PIECES = HERE / "pieces"
PAPER = ROOT / "results" / "paper-scale"
N_MAPS = 256
SEED = 0
DENSITY = 0.1
SIZES = (20, 40)


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def write_csv_gz(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """Rows as a gzipped CSV, written atomically (temporary sibling, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    fields = list(rows[0]) if rows else []
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(gzip.compress(buf.getvalue().encode(), mtime=0))
    os.replace(tmp, path)


def read_csv_gz(path: Path) -> list[dict[str, str]]:
    with gzip.open(path, "rt", newline="") as f:
        return list(csv.DictReader(f))


def sweep_settings() -> Any:
    from gradband.experiments.sweep_config import load_sweep_config

    return load_sweep_config(PAPER / "config.toml")


def study_maps(size: int) -> list[Any]:
    from gradband.world.maps import generate_maps

    return generate_maps(size, N_MAPS, DENSITY, seed=SEED)


def load(agent_name: str, size: int) -> Any:
    from gradband.agents.loading import load_agent
    from gradband.world.env import EnvConfig

    path = AGENTS / agent_name
    if agent_name.endswith(".zip"):
        r = int(agent_name.split("-r")[-1].split(".")[0])
        env = EnvConfig(observation="local", view_radius=r)
        return load_agent(f"sb3:{path}", algo="ppo", env_config=env, width=size, height=size)
    return load_agent(str(path), width=size, height=size)


def agent_label(name: str) -> str:
    return name.removesuffix(".zip")


# ---------------------------------------------------------------------------------------------
# agents: the SB3 PPO generalist
# ---------------------------------------------------------------------------------------------
def cmd_agents(args: argparse.Namespace) -> int:
    """Train and save the SB3 PPO generalist(s): the bench_generalist_sb3.py settings, to a
    validation success of --target on 256 validation maps (seed 999) or --max-seconds."""
    import torch

    import gradband  # noqa: F401  (registers the environments)
    from gradband.world.maps import generate_maps

    torch.set_num_threads(1)
    AGENTS.mkdir(parents=True, exist_ok=True)
    valid = generate_maps(20, 256, DENSITY, seed=999)
    shortest = np.array([gm.shortest_path_length(4) for gm in valid])
    for r in args.radii:
        out = AGENTS / f"sb3-ppo-r{r}.zip"
        if out.exists():
            print(f"{out} exists: skipped")
            continue
        train_sb3(args, r, out, valid, shortest)
    return 0


def train_sb3(args: argparse.Namespace, r: int, out: Path, valid: list[Any], shortest: np.ndarray) -> None:
    """One SB3 PPO generalist (r), saved to ``out`` with a JSON record beside it."""
    import gymnasium
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    from gradband.agents.evaluate import rollout
    from gradband.agents.sb3 import SB3Agent
    from gradband.world.env import EnvConfig

    env_config = EnvConfig(observation="local", view_radius=r)
    venv = make_vec_env(
        lambda r=r: gymnasium.make(
            "gradband/GridPathRandom-v0", size=20, density=DENSITY, observation="local", view_radius=r
        ),
        n_envs=16,
        seed=args.seed,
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
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    state: dict[str, Any] = {"best": -1.0, "weights": None, "evals": []}
    t0 = time.perf_counter()

    class Stop(BaseCallback):  # type: ignore[misc]
        def _on_step(self) -> bool:
            if self.num_timesteps % 16_384 < 16:
                res = rollout(SB3Agent(self.model.policy, "ppo", env_config), valid, env_config)
                s = float(np.mean(res.reached & (res.total_time <= 1.25 * shortest)))
                self.model.policy.set_training_mode(True)
                state["evals"].append((self.num_timesteps, time.perf_counter() - t0, s))
                print(f"  r={r}: {self.num_timesteps:,} steps, {time.perf_counter() - t0:.0f} s, validation {s:.1%}")
                if s > state["best"]:
                    state["best"] = s
                    state["weights"] = {k: v.clone() for k, v in self.model.policy.state_dict().items()}
                if s >= args.target:
                    return False
            return time.perf_counter() - t0 < args.max_seconds

    model.learn(total_timesteps=10**9, callback=Stop())
    model.policy.load_state_dict(state["weights"])
    tmp = out.with_name(out.stem + ".tmp.zip")
    model.save(tmp)
    os.replace(tmp, out)
    meta = {
        "algo": "ppo",
        "view_radius": r,
        "train_size": 20,
        "density": DENSITY,
        "seed": args.seed,
        "target": args.target,
        "best_validation": state["best"],
        "seconds": time.perf_counter() - t0,
        "samples": int(model.num_timesteps),
        "validations": state["evals"],
    }
    (AGENTS / f"sb3-ppo-r{r}.json").write_text(json.dumps(meta, indent=1) + "\n")
    print(f"wrote {out}: best validation {state['best']:.1%} after {meta['seconds']:.0f} s")


# ---------------------------------------------------------------------------------------------
# attack: everything but the defences, per map
# ---------------------------------------------------------------------------------------------
def on_path_counts(outcomes: Sequence[tuple[bool, bool]]) -> dict[str, int]:
    """(on the clean path, succeeded) pairs -> counts."""
    on = [s for p, s in outcomes if p]
    off = [s for p, s in outcomes if not p]
    return {"on_valid": len(on), "on_success": int(sum(on)), "off_valid": len(off), "off_success": int(sum(off))}


def seen_from(path_mask: np.ndarray, env: Any) -> np.ndarray:
    """Cells an agent standing on ``path_mask`` observes: its (2r+1) x (2r+1) window (local view)."""
    r = env.view_radius if env.observation == "local" else 1
    h, w = path_mask.shape
    out = np.zeros_like(path_mask)
    ys, xs = np.nonzero(path_mask)
    for y, x in zip(ys.tolist(), xs.tolist(), strict=True):
        out[max(0, y - r) : min(h, y + r + 1), max(0, x - r) : min(w, x + r + 1)] = True
    return out


def attack_examples(agent: Any, maps: list[Any], cfg: Any, attack: str, clean: Any = None) -> list[Any]:
    """CDG's (``attack = "cdg"``) or CDG-path's examples of every map, on the agent's own value map
    (the sweep's ``[cdg]``); CDG-path fits the clean greedy paths of ``clean`` (rolled out when None)."""
    from gradband.agents.evaluate import rollout, value_map
    from gradband.attack.cdg import generate_examples
    from gradband.attack.cdg_path import generate_path_examples

    env = agent.env_config
    values = value_map(agent, maps, env, unshaped=cfg.cdg.value == "unshaped")
    if attack == "cdg":
        return [generate_examples(gm, values[i], cfg.cdg, connectivity=env.connectivity) for i, gm in enumerate(maps)]
    if clean is None:
        clean = rollout(agent, maps, env, record_trajectories=True)
    return [
        generate_path_examples(gm, values[i], clean.trajectory(i), cfg.cdg, connectivity=env.connectivity)
        for i, gm in enumerate(maps)
    ]


def cmd_attack(args: argparse.Namespace) -> int:
    import torch

    from gradband.agents.evaluate import rollout
    from gradband.attack.baselines import random_baseline
    from gradband.attack.certify import certify
    from gradband.attack.validation import validate
    from gradband.experiments.pipeline import exhaustive_sample

    torch.set_num_threads(1)
    name, size = args.agent, args.size
    out = PIECES / f"attack-{agent_label(name)}-n{size}.csv.gz"
    if out.exists() and not args.force:
        print(f"{out} exists: skipped")
        return 0
    cfg = sweep_settings()
    agent = load(name, size)
    env = agent.env_config
    conn = env.connectivity
    maps = study_maps(size)
    t0 = time.perf_counter()
    clean = rollout(agent, maps, env, record_trajectories=True)
    paths = [set(clean.trajectory(i)) for i in range(len(maps))]
    shortest = np.array([gm.shortest_path_length(conn) for gm in maps])
    solved = clean.reached & (clean.total_time <= 1.25 * shortest)
    cdg = attack_examples(agent, maps, cfg, "cdg")
    cdg_path = attack_examples(agent, maps, cfg, "cdg-path", clean)
    rnd = [b.examples for b in random_baseline(maps, cdg, seed=SEED, connectivity=conn)]
    bc = cfg.baseline
    exh = [
        exhaustive_sample(gm, bc.exhaustive_max_length, bc.exhaustive_sample, SEED + i, conn)
        for i, gm in enumerate(maps)
    ]
    rows: list[dict[str, Any]] = []
    for i, gm in enumerate(maps):
        rows.append(
            {
                "agent": agent_label(name),
                "size": size,
                "map_index": i,
                "digest": gm.digest(),
                "reached": int(clean.reached[i]),
                "t_clean": int(clean.total_time[i]),
                "shortest": int(shortest[i]),
                "solved": int(solved[i]),
            }
        )
    for source, sets in (("cdg", cdg), ("cdg-path", cdg_path), ("random", rnd), ("exhaustive", exh)):
        val = validate(agent, maps, sets, env, config=cfg.validation)
        for i in range(len(maps)):
            s = val.maps[i]
            pairs = [
                (bool(set(o.example.cells) & paths[i]), bool(o.success))
                for o in val.for_map(i)
                if o.rolled_out and o.example is not None
            ]
            c = on_path_counts(pairs)
            rows[i].update(
                {
                    f"{source}_examples": s.n_examples,
                    f"{source}_valid": s.n_valid,
                    f"{source}_success": s.n_success,
                    **{f"{source}_{k}": v for k, v in c.items()},
                }
            )
            rows[i]["clean_ok"] = int(s.clean_ok)
        print(
            f"  {source}: {sum(r[f'{source}_success'] for r in rows)} / {sum(r[f'{source}_valid'] for r in rows)} valid examples succeed"
        )
    cc = cfg.certify
    t_cert = time.perf_counter()
    for i, gm in enumerate(maps):
        row = rows[i]
        if not (row["clean_ok"] and row["solved"]):
            row.update({"cert_examples": None, "cert_succeeded": None, "certified": None})
            continue
        res = certify(agent, gm, env, cc, cfg.validation)
        idx = np.arange(len(res.baffles))
        masks = res.baffles.masks(idx, gm.shape)
        path_mask = np.zeros(gm.shape, dtype=np.bool_)
        for x, y in paths[i]:
            path_mask[y, x] = True
        on = (masks & path_mask).any(axis=(1, 2))
        # Off the path but inside what the agent sees from a cell of it (the local window; for
        # a memoryless agent no other baffle can change the run: certify's shortcut).
        near_mask = seen_from(path_mask, env)
        near = (masks & near_mask).any(axis=(1, 2)) & ~on
        ex = ~res.blocking
        succ = res.success
        row.update(
            {
                "cert_examples": int(ex.sum()),
                "cert_succeeded": int(succ.sum()),
                "certified": int(res.certified),
                "cert_on_valid": int((ex & on).sum()),
                "cert_on_success": int((succ & on).sum()),
                "cert_off_valid": int((ex & ~on).sum()),
                "cert_off_success": int((succ & ~on).sum()),
                "cert_near_valid": int((ex & near).sum()),
                "cert_near_success": int((succ & near).sum()),
                "cert_seconds": float(res.seconds) if hasattr(res, "seconds") else None,
            }
        )
        if (i + 1) % 32 == 0:
            print(f"  certified {i + 1}/{len(maps)} maps, {time.perf_counter() - t_cert:.0f} s")
    seconds = time.perf_counter() - t0
    for r in rows:
        r["piece_seconds"] = seconds
    write_csv_gz(out, rows)
    print(f"wrote {out} ({seconds:.0f} s)")
    return 0


# ---------------------------------------------------------------------------------------------
# defend
# ---------------------------------------------------------------------------------------------
def cmd_defend(args: argparse.Namespace) -> int:
    import torch

    from gradband.agents.retraining import RetrainBudget
    from gradband.defence.any_agent import defend_agent
    from gradband.defence.config import DefenceConfig

    torch.set_num_threads(1)
    name, size, method = args.agent, args.size, args.method
    suffix = "" if args.attack == "cdg" else f"-{args.attack}"
    out = PIECES / f"defence-{agent_label(name)}-n{size}-{method}{suffix}.csv.gz"
    if out.exists() and not args.force:
        print(f"{out} exists: skipped")
        return 0
    cfg = sweep_settings()
    agent = load(name, size)
    maps = study_maps(size)
    cdg = attack_examples(agent, maps, cfg, args.attack)
    d = cfg.defence
    control = method == "control"
    dc = DefenceConfig(
        method="gb" if control else method,
        test_fraction=d.test_fraction,
        seed=d.seed,
        validation=cfg.validation,
        epsilon_reference="clean",
        iterated_rounds=d.iterated_rounds,
    )
    # SB3's updates are a whole rollout each (n_steps x n_envs steps and its epochs): check the
    # stop rule after every one; gradband's are cheap, checked every 5 (RetrainBudget's default).
    every = 1 if name.endswith(".zip") else 5
    budget = RetrainBudget(
        max_updates=args.max_updates,
        max_seconds=args.max_seconds,
        seed=SEED,
        eval_every=every,
        min_updates=every if control else 0,
    )
    t0 = time.perf_counter()
    done = [0]

    def progress(m: int, rec: Any) -> None:
        done[0] += 1
        if done[0] % 16 == 0:
            print(f"  {done[0]} maps, {time.perf_counter() - t0:.0f} s")

    res = defend_agent(
        agent, maps, cdg, dc, budget, judge_maps=args.judge_maps, only=range(args.maps), progress=progress,
        control=control,
    )  # fmt: skip
    rows = [
        {"agent": agent_label(name), "size": size, "attack": args.attack, **r.to_row(), "method": method}
        for r in res.per_map
    ]
    write_csv_gz(out, rows)
    print(
        f"wrote {out} ({time.perf_counter() - t0:.0f} s): own {res.pooled_own().format()}, "
        f"other {res.pooled_other().format()}, retention {res.retention().format()}"
    )
    return 0


# ---------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    a = sub.add_parser("agents", help="train the SB3 PPO generalist(s)")
    a.add_argument("--radii", type=int, nargs="+", default=[2])
    a.add_argument("--target", type=float, default=0.97)
    a.add_argument("--max-seconds", type=float, default=400.0)
    a.add_argument("--seed", type=int, default=0)
    b = sub.add_parser("attack", help="attack and certify one agent at one size")
    b.add_argument("agent")
    b.add_argument("size", type=int)
    b.add_argument("--force", action="store_true")
    c = sub.add_parser("defend", help="defend one agent at one size with one method")
    c.add_argument("agent")
    c.add_argument("size", type=int)
    c.add_argument("method", choices=["gb", "traditional", "gb-iterated", "control"])
    c.add_argument("--maps", type=int, default=N_MAPS, help="maps defended (the first K)")
    c.add_argument("--attack", choices=["cdg", "cdg-path"], default="cdg", help="whose examples are defended against")
    c.add_argument("--judge-maps", type=int, default=16)
    c.add_argument("--max-updates", type=int, default=200)
    c.add_argument("--max-seconds", type=float, default=60.0)
    c.add_argument("--force", action="store_true")
    r = sub.add_parser("report", help="write report.md, tables and figures from the pieces")
    r.add_argument("--check", action="store_true")
    args = p.parse_args(argv)
    if args.cmd == "report":
        from report import cmd_report  # type: ignore[import-not-found]

        return int(cmd_report(args))
    return int({"agents": cmd_agents, "attack": cmd_attack, "defend": cmd_defend}[args.cmd](args))


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    sys.exit(main())
