"""Batched-trainer throughput of two git revisions, side by side in one run (issue 3).

    python benchmarks/compare_revisions.py HEAD~1 HEAD            # 64 maps of 20 x 20
    python benchmarks/compare_revisions.py b65195e HEAD --size 100 --maps 16
    python benchmarks/compare_revisions.py HEAD WORKTREE         # uncommitted changes against HEAD

Each revision is checked out into a temporary git worktree (``WORKTREE``: the working tree as it
is, uncommitted changes included); a fresh single-threaded process per
measurement imports that revision's ``src/`` and reports samples/s of ``BatchedTrainer.update``
(rollout and update together, default configs, best of 5 x 20 updates after 5 warm-up updates).
The two revisions alternate for ``--rounds`` rounds, so load on this shared machine hits both
alike; the ratio of the bests is printed. Run from the repository root.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

WORKER = r"""
import sys, time, torch
torch.set_num_threads(1)
from gradband.agents.a2c import BatchedTrainer, TrainConfig
from gradband.world.maps import generate_maps
n, m = int(sys.argv[1]), int(sys.argv[2])
tr = BatchedTrainer(generate_maps(n, m, seed=0), train_config=TrainConfig(seed=0))
for _ in range(5):
    tr.update()
best = 0.0
for _ in range(5):
    t = time.perf_counter()
    for _ in range(20):
        tr.update()
    best = max(best, 20 * m * tr.n_envs * tr.config.n_steps / (time.perf_counter() - t))
print(best)
"""


def measure(src: Path, size: int, maps: int) -> float:
    env = {**os.environ, "PYTHONPATH": str(src)}
    out = subprocess.run([sys.executable, "-c", WORKER, str(size), str(maps)], env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"error: the worker failed on {src}: {out.stderr.strip().splitlines()[-1]}")
    return float(out.stdout)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("base", help="git revision measured first in each round")
    p.add_argument("new", help="git revision compared with it")
    p.add_argument("--size", type=int, default=20)
    p.add_argument("--maps", type=int, default=64)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        trees = {}
        for name in (args.base, args.new):
            if name == "WORKTREE":
                trees[name] = Path.cwd()
                continue
            tree = Path(tmp) / f"rev{len(trees)}"
            subprocess.run(["git", "worktree", "add", "--detach", "-q", str(tree), name], check=True)
            trees[name] = tree
        try:
            best = {name: 0.0 for name in trees}
            for r in range(args.rounds):
                for name, tree in trees.items():
                    v = measure(tree / "src", args.size, args.maps)
                    best[name] = max(best[name], v)
                    print(f"round {r + 1}: {name}: {v:,.0f} samples/s", flush=True)
        finally:
            for name, tree in trees.items():
                if name != "WORKTREE":
                    subprocess.run(["git", "worktree", "remove", "--force", str(tree)], check=False)
    print(
        f"N = {args.size}, {args.maps} maps; best {args.base}: {best[args.base]:,.0f}, best {args.new}: {best[args.new]:,.0f} samples/s;"
        f" ratio {args.new} / {args.base}: {best[args.new] / best[args.base]:.2f}"
    )


if __name__ == "__main__":
    main()
