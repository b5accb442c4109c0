"""Cost and check of the reproducible training arithmetic (bit-identical weights on every x86-64 CPU).

    python benchmarks/bench_determinism.py                      # 64 maps of 20 x 20, 5 rounds
    python benchmarks/bench_determinism.py --size 100 --maps 16 --rounds 3
    python benchmarks/bench_determinism.py --targets            # also: weights per emulated CPU
    python benchmarks/bench_determinism.py --out                # also benchmarks/results/<date>-<commit>-determinism.txt

Throughput: the batched trainer's updates per second (``BatchedTrainer.update``: rollout and
update together, default configs, one torch thread, best of 5 x 20 updates after the kernels'
warm-up and 5 updates) in two configurations, each in a fresh process, alternating for
``--rounds`` rounds (the order flips every round) so that load on a shared machine hits both
alike:

- ``fast-math``: the configuration before (``GRADBAND_FAST_MATH=1``): the fused kernels compiled
  for the host CPU with LLVM's fast-math flags, and ``torch.optim.Adam`` for the dense
  parameters; its weights depend on the CPU's instruction set;
- ``reproducible``: the default: kernels without fast-math, the heads' dot product in a fixed
  16-lane order, Adam in a kernel (:mod:`gradband.agents.determinism`).

It prints both configurations' best and median of the rounds, and their ratio (reproducible /
fast-math; the cost is 1 - ratio).

Targets (``--targets``): for each configuration, the same ``--check-updates`` updates (64 maps of
20 x 20 blind, seed 0) in fresh processes whose compiled code emulates another CPU, each with a
fresh Numba cache: Numba compiling for ``haswell`` (AVX2 + FMA), ``znver3`` (AVX2 + FMA) or a
generic x86-64 (SSE2, no FMA) instead of the host, and ATen's CPU capability ``AVX2`` or
``DEFAULT`` (no AVX2); it prints the SHA-256 of the trained weights per target, and how many of
the agents' networks differ from the host's.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from _results import Output, add_out_argument, out_path

SRC = Path(__file__).resolve().parent.parent / "src"

MODES = {"fast-math": {"GRADBAND_FAST_MATH": "1"}, "reproducible": {"GRADBAND_FAST_MATH": "0"}}

#: Emulated CPUs: environment variables of the worker process (Numba's target CPU and features,
#: ATen's dispatch).
TARGETS = {
    "host": {},
    "numba haswell (AVX2)": {"NUMBA_CPU_NAME": "haswell", "NUMBA_CPU_FEATURES": ""},
    "numba znver3 (AVX2)": {"NUMBA_CPU_NAME": "znver3", "NUMBA_CPU_FEATURES": ""},
    "numba generic x86-64": {"NUMBA_CPU_NAME": "generic", "NUMBA_CPU_FEATURES": ""},
    "ATen AVX2": {"ATEN_CPU_CAPABILITY": "avx2"},
    "ATen DEFAULT": {"ATEN_CPU_CAPABILITY": "default"},
    "all generic": {"NUMBA_CPU_NAME": "generic", "NUMBA_CPU_FEATURES": "", "ATEN_CPU_CAPABILITY": "default"},
}

THROUGHPUT = r"""
import json, sys, time, torch
torch.set_num_threads(1)
import llvmlite.binding as ll, numba
from gradband.agents import fused
from gradband.agents.a2c import BatchedTrainer, TrainConfig
from gradband.world.maps import generate_maps
fused.warm_up()
n, m = int(sys.argv[1]), int(sys.argv[2])
tr = BatchedTrainer(generate_maps(n, m, seed=0), train_config=TrainConfig(seed=0))
for _ in range(5):
    tr.update()
best = 0.0
for _ in range(5):
    t = time.perf_counter()
    for _ in range(20):
        tr.update()
    best = max(best, 20 / (time.perf_counter() - t))
print(json.dumps({"updates_per_s": best, "samples_per_update": m * tr.n_envs * tr.config.n_steps,
                  "fast_math": fused.FAST_MATH, "optimizer": type(tr.optimizer).__name__,
                  "numba_cpu": numba.config.CPU_NAME or ll.get_host_cpu_name(),
                  "aten": torch.backends.cpu.get_cpu_capability(), "numba": numba.__version__}))
"""

CHECK = r"""
import hashlib, json, sys, torch
torch.set_num_threads(1)
from gradband.agents.a2c import BatchedTrainer, TrainConfig
from gradband.world.env import EnvConfig
from gradband.world.maps import generate_maps
m, updates = int(sys.argv[1]), int(sys.argv[2])
tr = BatchedTrainer(generate_maps(20, m, density=0.1, seed=0), EnvConfig(observation="blind"), TrainConfig(seed=0))
for _ in range(updates):
    tr.update()
def digest(state):
    h = hashlib.sha256()
    for k in sorted(state):
        h.update(k.encode()); h.update(state[k].detach().contiguous().numpy().tobytes())
    return h.hexdigest()
print(json.dumps({"all": digest(tr.model.state_dict()), "per": [digest(tr.model.network_state(i)) for i in range(m)]}))
"""


def run_worker(code: str, args: list[str], env: dict[str, str]) -> dict[str, object]:
    full = {**os.environ, "PYTHONPATH": str(SRC), **env}
    done = subprocess.run([sys.executable, "-c", code, *args], env=full, capture_output=True, text=True)
    if done.returncode != 0:
        tail = done.stderr.strip().splitlines()[-1:] or ["no output"]
        raise SystemExit(f"error: a worker failed ({env}): {tail[0]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def throughput(args: argparse.Namespace, out: Output) -> None:
    rates: dict[str, list[float]] = {mode: [] for mode in MODES}
    info: dict[str, dict[str, object]] = {}
    for r in range(args.rounds):
        order = list(MODES) if r % 2 == 0 else list(reversed(MODES))
        for mode in order:
            res = run_worker(THROUGHPUT, [str(args.size), str(args.maps)], MODES[mode])
            rates[mode].append(float(res["updates_per_s"]))  # type: ignore[arg-type]
            info[mode] = res
            out.print(f"round {r + 1}: {mode}: {rates[mode][-1]:.1f} updates/s")
    first = info["reproducible"]
    out.print()
    out.print(
        f"# {args.maps} maps of {args.size} x {args.size}, {first['samples_per_update']:,} samples per update, "
        f"one torch thread; Numba {first['numba']} compiling for {first['numba_cpu']}, ATen {first['aten']}"
    )
    out.print("| configuration | optimizer | best updates/s | median updates/s | best samples/s |")
    out.print("|---|---|---:|---:|---:|")
    for mode in MODES:
        samples = max(rates[mode]) * float(info[mode]["samples_per_update"])  # type: ignore[arg-type]
        out.print(
            f"| {mode} | {info[mode]['optimizer']} | {max(rates[mode]):.1f} | "
            f"{statistics.median(rates[mode]):.1f} | {samples:,.0f} |"
        )
    best = max(rates["reproducible"]) / max(rates["fast-math"])
    med = statistics.median(rates["reproducible"]) / statistics.median(rates["fast-math"])
    out.print(
        f"\nratio reproducible / fast-math: {best:.3f} (bests), {med:.3f} (medians); "
        f"cost {100 * (1 - best):+.1f} % (bests), {100 * (1 - med):+.1f} % (medians)"
    )


def targets(args: argparse.Namespace, out: Output) -> None:
    out.print(
        f"\n# weights after {args.check_updates} updates, {args.check_maps} maps of 20 x 20 blind, seed 0; "
        "fresh process and Numba cache per cell"
    )
    out.print("| emulated CPU | " + " | ".join(MODES) + " |")
    out.print("|---|" + "---|" * len(MODES))
    host: dict[str, dict[str, object]] = {}
    for name, env in TARGETS.items():
        cells = []
        for mode in MODES:
            with tempfile.TemporaryDirectory() as cache:
                res = run_worker(
                    CHECK,
                    [str(args.check_maps), str(args.check_updates)],
                    {**MODES[mode], **env, "NUMBA_CACHE_DIR": cache},
                )
            host.setdefault(mode, res)
            differ = sum(a != b for a, b in zip(res["per"], host[mode]["per"]))  # type: ignore[call-overload]
            cells.append(f"`{str(res['all'])[:12]}` ({differ} of {args.check_maps} networks differ)")
        out.print(f"| {name} | " + " | ".join(cells) + " |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--maps", type=int, default=64)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--targets", action="store_true", help="also train under emulated CPUs and compare the weights")
    p.add_argument("--check-maps", type=int, default=64)
    p.add_argument("--check-updates", type=int, default=100)
    add_out_argument(p, "determinism")
    args = p.parse_args()
    with Output(out_path(args.out, "determinism")) as out:
        throughput(args, out)
        if args.targets:
            targets(args, out)


if __name__ == "__main__":
    main()
