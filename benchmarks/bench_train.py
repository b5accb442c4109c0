"""Batched-trainer benchmarks (issue 3): throughput, matmul GFLOP/s, time to "well trained".

    python benchmarks/bench_train.py throughput            # samples/s at N=20 + dense matmul GFLOP/s
    python benchmarks/bench_train.py well-trained --sizes 10,20,50,100 --maps 16
    python benchmarks/bench_train.py well-trained --out     # also benchmarks/results/<date>-<commit>-well-trained-density0.1.txt
    python benchmarks/bench_train.py update-cost --size 100 --preset blind \
        --check results/paper-scale/checks/n100-blind-32 results/paper-scale/checks/n100-blind-16

Throughput: one process, one torch thread (the trainer's unit of work in a sweep: the local
backend runs one such process per core), and two such processes at once (this 2-core machine's
total), each on 64 maps of 20 x 20 with 16 environments per map and the default network. The
same run measures dense float32 matmul GFLOP/s (1 and 2 threads) and reports the share of it the
trainer uses (FLOPs per sample counted from the network's shapes).

Well trained: for each size and observation preset, one process per preset (so both cores are
busy, as in a sweep) trains ``--maps`` random maps of ``--density`` (0.1) until every map is well
trained (greedy path <= 1.25 x BFS) or the budget ends; prints share trained, amortised wall
seconds per map (job wall time / maps), the seconds until half and 90 % of the maps were well
trained, and the maps that missed the bar.

Update cost: the wall time of one update and of one evaluation of a batched trainer holding M
agents (one torch thread, the sweep's ``[env]`` and ``[train]`` from ``--config``), for several
M, and the straight line ``a + b M`` fitted to the updates. With ``--check`` (exported sweep
directories, ``gradband export``), it replays each job's training from its agents' update
counts: the trainer's batch starts with every agent and shrinks to the unfinished ones when at
most half are left (``drop_solved``), each update costs ``a + b x batch`` and each evaluation
(every ``eval_every`` updates) the mean evaluation time; the sum is printed beside the job's
measured training seconds. It shows what sets a job's training time: the slowest agent's
updates at the cost of a small batch, as much as the number of maps.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import time

from _results import Output, add_out_argument, out_path


def matmul_gflops(threads: int, n: int = 1024, reps: int = 20) -> float:
    import torch

    torch.set_num_threads(threads)
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    best = 0.0
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(reps):
            a @ b
        best = max(best, 2 * n**3 * reps / (time.perf_counter() - t) / 1e9)
    return best


def flops_per_sample(hidden: int, n_actions: int, lookups: int) -> float:
    """FLOPs of one sample in one update: a no-grad forward in the rollout, then forward and
    backward (about twice the forward) in the loss; the first layer is `lookups` row additions."""
    forward = lookups * hidden + hidden + 2 * hidden * (n_actions + 1)
    return forward * (1 + 3)


def _throughput_worker(args: tuple[int, int, int, int, int]) -> float:
    import torch

    torch.set_num_threads(1)
    from gradband.agents.a2c import BatchedTrainer
    from gradband.agents.config import TrainConfig
    from gradband.world.maps import generate_maps

    n, m, e, updates, seed = args
    maps = generate_maps(n, m, seed=seed)
    tr = BatchedTrainer(maps, train_config=TrainConfig(n_envs=e, seed=seed))
    for _ in range(5):
        tr.update()
    best = 0.0
    for _ in range(3):
        t = time.perf_counter()
        for _ in range(updates):
            tr.update()
        best = max(best, updates * m * e * tr.config.n_steps / (time.perf_counter() - t))
    return best


def throughput(args: argparse.Namespace) -> dict[str, object]:
    from gradband.agents.config import ModelConfig
    from gradband.agents.models import ActorCritic

    job = (args.size, args.maps, args.envs, args.updates, 0)
    one = _throughput_worker(job)
    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        two = pool.map(_throughput_worker, [job, (args.size, args.maps, args.envs, args.updates, 1)])
    g1, g2 = matmul_gflops(1), matmul_gflops(2)
    model = ActorCritic(ModelConfig(args.size, args.size))
    fps = flops_per_sample(model.config.hidden, model.config.n_actions, 4)
    total = sum(two)
    out = {
        "N": args.size,
        "maps": args.maps,
        "envs_per_map": args.envs,
        "n_steps": 8,
        "samples_per_s_1proc": round(one),
        "samples_per_s_2proc_total": round(total),
        "matmul_gflops_1thread": round(g1, 1),
        "matmul_gflops_2threads": round(g2, 1),
        "flops_per_sample": fps,
        "trainer_gflops_2proc": round(total * fps / 1e9, 2),
        "share_of_matmul_2threads": round(total * fps / 1e9 / g2, 4),
    }
    return out


def _well_trained_worker(args: tuple[int, str, int, float, int, float]) -> dict[str, object]:
    import torch

    torch.set_num_threads(1)
    from gradband.agents.a2c import train_agents
    from gradband.agents.config import TrainConfig
    from gradband.world.env import EnvConfig
    from gradband.world.maps import generate_maps

    n, preset, m, budget, seed, density = args
    maps = generate_maps(n, m, density=density, seed=seed)
    t = time.perf_counter()
    marks: dict[str, float] = {}

    def progress(rec: dict[str, float]) -> None:
        for q in (0.5, 0.9):
            if rec["charts/solved_share"] >= q:
                marks.setdefault(f"s_to_{int(q * 100)}pct", round(rec["seconds"], 1))

    _, rep = train_agents(
        maps,
        EnvConfig(observation=preset),
        TrainConfig(max_seconds=budget, max_updates=10**9, seed=seed),
        progress=progress,
    )  # type: ignore[arg-type]
    wall = time.perf_counter() - t
    return {
        "N": n,
        "density": density,
        "preset": preset,
        "maps": m,
        "well_trained": int(rep.solved.sum()),
        "updates": rep.updates,
        "samples_per_map": rep.samples // m,
        "wall_s": round(wall, 1),
        "s_per_map": round(wall / m, 2),
        "budget_s": budget,
        **marks,
        "missed": [i for i in range(m) if not rep.solved[i]],
    }


def well_trained(args: argparse.Namespace, out: Output) -> list[dict[str, object]]:
    ctx = mp.get_context("spawn")
    rows = []
    with ctx.Pool(2) as pool:
        for n in [int(s) for s in args.sizes.split(",")]:
            budget = args.budget if n < 70 else args.budget_large
            jobs = [(n, p, args.maps, budget, 0, args.density) for p in ("perceptive", "blind")]
            rows += pool.map(_well_trained_worker, jobs)
            out.print(json.dumps(rows[-2:]))
    return rows


def _timed_updates(size: int, preset: str, maps: int, config_path: str, updates: int) -> tuple[float, float]:
    """Seconds per update and per evaluation of a trainer of ``maps`` agents (after 3 warm-up updates)."""
    import torch

    torch.set_num_threads(1)
    from gradband.agents.a2c import BatchedTrainer
    from gradband.experiments.pipeline import job_maps, job_settings
    from gradband.experiments.sweep_config import load_sweep_config

    cfg = load_sweep_config(config_path)
    env, train = job_settings(cfg, preset, 0)
    trainer = BatchedTrainer(job_maps(size, cfg.densities[0], 0, list(range(maps))), env, train)
    for _ in range(3):
        trainer.update()
    t = time.perf_counter()
    for _ in range(updates):
        trainer.update()
    per_update = (time.perf_counter() - t) / updates
    t = time.perf_counter()
    for _ in range(3):
        trainer.evaluate()
    return per_update, (time.perf_counter() - t) / 3


def _replay(updates: list[int], a: float, b: float, evaluation: float, eval_every: int) -> float:
    """Modelled training seconds of one job whose agents needed ``updates`` (module docstring)."""
    batch, seconds, u = len(updates), 0.0, 0
    while u < max(updates):
        u += 1
        seconds += a + b * batch
        if u % eval_every == 0:
            seconds += evaluation
            todo = sum(x > u for x in updates)
            if 0 < 2 * todo <= batch:
                batch = todo
    return seconds


def update_cost(args: argparse.Namespace, out: Output) -> dict[str, object]:
    import csv
    import gzip

    import numpy as np

    from gradband.experiments.sweep_config import load_sweep_config

    ms = [int(x) for x in args.maps.split(",")]
    rows = []
    for m in ms:
        per_update, per_eval = _timed_updates(args.size, args.preset, m, args.config, args.updates)
        rows.append({"maps": m, "update_ms": 1e3 * per_update, "evaluate_ms": 1e3 * per_eval})
        out.print(
            f"N={args.size} {args.preset} M={m}: update {1e3 * per_update:.1f} ms ({1e3 * per_update / m:.2f} ms per map), "
            f"evaluation {1e3 * per_eval:.0f} ms"
        )
    b, a = np.polyfit(ms, [r["update_ms"] / 1e3 for r in rows], 1)
    evaluation = float(np.mean([r["evaluate_ms"] for r in rows])) / 1e3
    out.print(f"fit: update = {1e3 * a:.2f} ms + {1e3 * b:.2f} ms x M; evaluation {1e3 * evaluation:.0f} ms (mean)")
    eval_every = load_sweep_config(args.config).train.eval_every
    replayed = []
    for export in args.check:
        jobs: dict[str, list[int]] = {}
        with gzip.open(f"{export}/agents.csv.gz", "rt", newline="") as fh:
            for r in csv.DictReader(fh):
                jobs.setdefault(r["job_id"], []).append(int(r["updates"]))
        with gzip.open(f"{export}/timings.csv.gz", "rt", newline="") as fh:
            measured = {r["job_id"]: float(r["seconds"]) for r in csv.DictReader(fh) if r["stage"] == "train"}
        for job, ups in sorted(jobs.items()):
            model = _replay(ups, a, b, evaluation, eval_every)
            replayed.append(
                {
                    "job": f"{export}:{job}",
                    "maps": len(ups),
                    "max_updates": max(ups),
                    "model_s": model,
                    "measured_s": measured.get(job),
                }
            )
            out.print(
                f"{export} {job}: {len(ups)} maps, slowest agent {max(ups)} updates, median {int(np.median(ups))}: "
                f"modelled {model:.0f} s, measured {measured.get(job, float('nan')):.0f} s"
            )
    return {"rows": rows, "fit_ms": [1e3 * a, 1e3 * b], "evaluation_ms": 1e3 * evaluation, "replayed": replayed}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    t = sub.add_parser("throughput")
    t.add_argument("--size", type=int, default=20)
    t.add_argument("--maps", type=int, default=64)
    t.add_argument("--envs", type=int, default=16)
    t.add_argument("--updates", type=int, default=20)
    add_out_argument(t, "throughput")
    w = sub.add_parser("well-trained")
    w.add_argument("--sizes", default="10,20,30,40,50,60,70,80,90,100")
    w.add_argument("--maps", type=int, default=16)
    w.add_argument("--budget", type=float, default=120.0)
    w.add_argument(
        "--budget-large", type=float, default=320.0, help="seconds per job from N = 70 (20 s per map for 16 maps)"
    )
    w.add_argument("--density", type=float, default=0.1)
    add_out_argument(w, "well-trained-density<density>")
    c = sub.add_parser("update-cost")
    c.add_argument("--size", type=int, default=100)
    c.add_argument("--preset", choices=("perceptive", "blind"), default="blind")
    c.add_argument("--maps", default="1,2,4,8,16,32", help="batch sizes M, comma-separated")
    c.add_argument("--updates", type=int, default=30, help="timed updates per M")
    c.add_argument("--config", default="results/paper-scale/config.toml", help="sweep configuration ([env], [train])")
    c.add_argument("--check", nargs="*", default=[], metavar="EXPORT", help="exported runs whose jobs to replay")
    add_out_argument(c, "update-cost-N<size>-<preset>")
    args = p.parse_args()
    if args.what == "throughput":
        name = "throughput"
    elif args.what == "well-trained":
        name = f"well-trained-density{args.density:g}"
    else:
        name = f"update-cost-N{args.size}-{args.preset}"
    with Output(out_path(args.out, name)) as out:
        if args.what == "throughput":
            res: object = throughput(args)
        elif args.what == "well-trained":
            res = well_trained(args, out)
        else:
            res = update_cost(args, out)
        out.print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
