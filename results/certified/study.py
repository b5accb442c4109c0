"""The certified-immunity study: is immunity possible (the oracle), and which defence reaches a certificate.

Issue "Immunity that is certified", item 4. Maps: the first 32 maps of ``generate_maps(N, 32,
0.1, seed=0)`` at N = 8 and 10, and the first 64 at N = 20. Agents: gradband's per-map networks
(blind and perceptive; trained here, ``TrainConfig(seed=0)``, the trainer's defaults) and one
gradband generalist per size on the local view (r = 2), trained by::

    gradband train --generalist --size 8 --view-radius 2 --max-seconds 240 --out results/certified/agents/gen-r2-n8
    gradband train --generalist --size 10 --view-radius 2 --max-seconds 240 --out results/certified/agents/gen-r2-n10

Steps (each writes one piece under ``results/certified/pieces/``, atomically; a piece that
exists is skipped, so the study resumes where it was killed)::

    python results/certified/study.py oracle N OBS [--seconds S]   # the oracle at L = 1, 2, 3 on every map
    python results/certified/study.py defend N OBS [--lengths 1,2,3] [--paper] [--max-updates U]  # certified training (+ paper defences)
    python results/certified/study.py distil N OBS [--length L]    # the oracle's policies distilled, certified at L
    python results/certified/study.py rest N OBS [--length L] [--seconds S]  # the oracle where certified training failed
    python results/certified/study.py report                       # report.md

OBS is blind, perceptive or local. The oracle runs L = 1 first; a map infeasible at L = 1 is
infeasible at every longer L (its baffles are among theirs) and a map feasible at L = 3 is
feasible at L = 1 and 2 (the same policy passes a subset of the maps): those answers are marked
``implied`` rather than computed. Run from the repository root with the project installed
(extras ``oracle``).
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
PIECES = HERE / "pieces"
AGENTS = HERE / "agents"
DENSITY = 0.1
SEED = 0
N_MAPS = {8: 32, 10: 32, 20: 64}
LENGTHS = (1, 2, 3)


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    """Rows as CSV, atomically (temporary sibling, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(rows[0]) if rows else [], lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if v is None else v) for k, v in r.items()})
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(buf.getvalue())
    os.replace(tmp, path)


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def study_maps(size: int) -> list[Any]:
    from gradband.world.maps import generate_maps

    return generate_maps(size, N_MAPS[size], DENSITY, seed=SEED)


def env_of(obs: str) -> Any:
    from gradband.world.env import EnvConfig

    return EnvConfig(observation=obs)


def say(*parts: Any) -> None:
    print(*parts, file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------------------------
# oracle
# ---------------------------------------------------------------------------------------------
def cmd_oracle(size: int, obs: str, seconds: float) -> None:
    import numpy as np

    from gradband.defence.oracle import OracleConfig, immunity_oracle

    piece = PIECES / f"oracle-n{size}-{obs}.csv"
    if piece.exists():
        say(f"{piece} exists: skipped")
        return
    env = env_of(obs)
    rows = []
    policies: dict[str, Any] = {}  # the immune policies found at L = 3, for the distillation step
    for m, gm in enumerate(study_maps(size)):
        status: dict[int, tuple[str, bool, float, int]] = {}

        def ask(length: int, m: int = m, gm: Any = gm, status: dict[int, Any] = status) -> None:
            t0 = time.perf_counter()
            res = immunity_oracle(gm, env, OracleConfig(max_length=length, max_seconds=seconds))
            status[length] = (res.status, False, time.perf_counter() - t0, res.n_baffles)
            if res.policy is not None and length == 3:
                policies[f"obs_{m}"], policies[f"act_{m}"] = res.policy.observations()

        ask(1)
        if status[1][0] == "infeasible":
            for k in (2, 3):
                status[k] = ("infeasible", True, 0.0, -1)
        else:
            ask(3)
            if status[3][0] == "feasible":
                status[2] = ("feasible", True, 0.0, -1)
            else:
                ask(2)
        for k in LENGTHS:
            st, implied, secs, n = status[k]
            rows.append(
                {
                    "map_index": m,
                    "max_length": k,
                    "status": st,
                    "implied": implied,
                    "seconds": round(secs, 3),
                    "limit": seconds,
                    "baffles": n,
                }
            )
        say(f"oracle n{size} {obs} map {m}: " + " ".join(f"L{k}={status[k][0]}" for k in LENGTHS))
    tmp = PIECES / f"policies-n{size}-{obs}.tmp.npz"
    np.savez_compressed(tmp, **policies)
    os.replace(tmp, PIECES / f"policies-n{size}-{obs}.npz")
    write_csv(piece, rows)


def cmd_rest(size: int, obs: str, length: int, seconds: float, workers: int) -> None:
    """The oracle, with a longer limit, on the maps where certified training at L did not certify
    the agent: is immunity possible there? (A certified map needs no oracle: its agent is immune.)"""
    import numpy as np

    from gradband.defence.oracle import OracleConfig, immunity_oracle

    piece = PIECES / f"rest-n{size}-{obs}-L{length}.csv"
    if piece.exists():
        say(f"{piece} exists: skipped")
        return
    defended = read_csv(PIECES / f"defend-n{size}-{obs}.csv")
    rest = sorted(
        int(r["map_index"])
        for r in defended
        if r["method"] == "certified"
        and int(r["max_length"]) == length
        and r["sound"] == "True"
        and r["certified"] != "True"
    )
    maps, env = study_maps(size), env_of(obs)
    rows, policies = [], {}
    for m in rest:
        t0 = time.perf_counter()
        res = immunity_oracle(maps[m], env, OracleConfig(max_length=length, max_seconds=seconds, workers=workers))
        if res.policy is not None:
            policies[f"obs_{m}"], policies[f"act_{m}"] = res.policy.observations()
        rows.append(
            {
                "map_index": m,
                "max_length": length,
                "status": res.status,
                "seconds": round(time.perf_counter() - t0, 3),
                "limit": seconds,
                "workers": workers,
                "core_size": len(res.core),
            }
        )
        say(f"rest n{size} {obs} L{length} map {m}: {res.status}")
    tmp = PIECES / f"rest-policies-n{size}-{obs}-L{length}.tmp.npz"
    np.savez_compressed(tmp, **policies)
    os.replace(tmp, PIECES / f"rest-policies-n{size}-{obs}-L{length}.npz")
    write_csv(piece, rows)


# ---------------------------------------------------------------------------------------------
# agents and defences
# ---------------------------------------------------------------------------------------------
def clean_agents(size: int, obs: str) -> tuple[Any, Any, dict[str, Any]]:
    """(agent, train_config, info): per-map networks trained here, or the size's generalist."""
    from gradband.agents.a2c import train_agents
    from gradband.agents.config import TrainConfig

    maps = study_maps(size)
    if obs == "local":
        from gradband.agents.loading import load_agent

        return load_agent(str(AGENTS / f"gen-r2-n{size}"), width=size, height=size), None, {"trained": "generalist"}
    tc = TrainConfig(seed=SEED)
    t0 = time.perf_counter()
    model, report = train_agents(maps, env_of(obs), tc)
    info = {"trained": int(report.solved.sum()), "train_seconds": time.perf_counter() - t0}
    return model, tc, info


def certify_rows(
    model: Any, maps: list[Any], env: Any, method: str, length: int, stacked: bool
) -> list[dict[str, Any]]:
    from gradband.agents.evaluate import rollout
    from gradband.attack.certify import certify
    from gradband.attack.config import CertifyConfig
    from gradband.errors import ConfigError

    rows = []
    for m, gm in enumerate(maps):
        net = m if stacked else 0
        ro = rollout(model, [gm], env, net=net)
        ratio = float(ro.total_time[0]) / gm.shortest_path_length(4) if ro.reached[0] else float("inf")
        try:
            cert = certify(model, gm, env, CertifyConfig(max_length=length), net=net)
            succeeded, examples = cert.succeeded, cert.examples
        except ConfigError:
            succeeded, examples = -1, -1
        rows.append(
            {
                "method": method,
                "max_length": length,
                "map_index": m,
                "sound": succeeded >= 0,
                "certified": succeeded == 0,
                "succeeded": succeeded,
                "examples": examples,
                "retained": ratio <= 1.25,
                "updates": "",
                "seconds": "",
                "stop": "",
            }
        )
    return rows


def paper_defences(model: Any, tc: Any, maps: list[Any], env: Any) -> dict[str, Any]:
    """GB, traditional, GR and iterated GB on CDG's examples (gradband defaults)."""
    from gradband.agents.evaluate import value_map
    from gradband.attack.cdg import generate_examples
    from gradband.defence.compare import compare_defences
    from gradband.defence.config import METHODS, DefenceConfig

    values = value_map(model, maps, env)
    examples = [generate_examples(gm, values[i], connectivity=env.connectivity) for i, gm in enumerate(maps)]
    return compare_defences(model, maps, examples, env, DefenceConfig(), methods=METHODS, clean_train_config=tc)


def cmd_defend(size: int, obs: str, lengths: tuple[int, ...], paper: bool, max_updates: int) -> None:
    import torch

    from gradband.defence.certified import certified_training
    from gradband.defence.config import CertifiedConfig
    from gradband.world.maps import generate_maps

    torch.set_num_threads(1)
    piece = PIECES / f"defend-n{size}-{obs}.csv"
    if piece.exists():
        say(f"{piece} exists: skipped")
        return
    maps = study_maps(size)
    env = env_of(obs)
    agent, tc, info = clean_agents(size, obs)
    say(f"defend n{size} {obs}: agents {info}")
    stacked = obs != "local"
    rows: list[dict[str, Any]] = []
    for k in lengths:
        rows += certify_rows(agent, maps, env, "clean", k, stacked)
    if paper and stacked:
        for method, res in paper_defences(agent, tc, maps, env).items():
            for k in lengths:
                got = certify_rows(res.model, maps, env, method, k, True)
                for r, md in zip(got, res.per_map, strict=True):
                    r["updates"], r["seconds"] = md.updates, md.seconds
                rows += got
            say(f"defend n{size} {obs}: {method} done")
    # A generalist's copies are judged on 16 other maps of the stream (maps N_MAPS .. N_MAPS + 15).
    judge = [] if stacked else generate_maps(size, N_MAPS[size] + 16, DENSITY, seed=SEED)[N_MAPS[size] :]
    round_rows: list[dict[str, Any]] = []
    for k in lengths:
        t0 = time.perf_counter()
        res = certified_training(
            agent,
            maps,
            env,
            CertifiedConfig(max_length=k, seed=SEED, max_updates=max_updates),
            train_config=tc,
            judge=judge,
        )
        say(
            f"defend n{size} {obs}: certified L={k} {res.summary()['certified']}/{len(maps)} in {time.perf_counter() - t0:.0f} s"
        )
        for md in res.per_map:
            rows.append(
                {
                    "method": "certified",
                    "max_length": k,
                    "map_index": md.map_index,
                    "sound": md.sound,
                    "certified": md.certified,
                    "succeeded": md.succeeded_after,
                    "examples": md.examples,
                    "retained": md.retained,
                    "updates": md.updates,
                    "seconds": round(md.seconds, 3),
                    "stop": md.stop,
                }
            )
        round_rows += [{**r.to_row(), "max_length": k} for r in res.rounds]
    write_csv(PIECES / f"rounds-n{size}-{obs}.csv", round_rows)
    (PIECES / f"agents-n{size}-{obs}.json").write_text(json.dumps(info, indent=1) + "\n")
    write_csv(piece, rows)


def cmd_distil(size: int, obs: str, length: int, seconds: float) -> None:
    """The oracle's immune policy at L distilled into the clean agent's network, then certified at L,
    on every map the oracle piece found feasible at L (the L = 3 policies it kept; others solved again)."""
    import numpy as np
    import torch

    from gradband.agents.evaluate import rollout
    from gradband.agents.retraining import distil
    from gradband.defence.oracle import OracleConfig, immunity_oracle
    from gradband.world.maps import generate_maps

    torch.set_num_threads(1)
    piece = PIECES / f"distil-n{size}-{obs}-L{length}.csv"
    if piece.exists():
        say(f"{piece} exists: skipped")
        return
    oracle_piece, rest_piece = PIECES / f"oracle-n{size}-{obs}.csv", PIECES / f"rest-n{size}-{obs}-L{length}.csv"
    oracle = read_csv(oracle_piece) if oracle_piece.exists() else []
    status = {(int(r["map_index"]), int(r["max_length"])): r["status"] for r in oracle}
    feasible = sorted({m for (m, k), st in status.items() if k >= length and st == "feasible"})
    kept: dict[str, Any] = {}
    if (PIECES / f"policies-n{size}-{obs}.npz").exists() and length == 3:
        kept.update(np.load(PIECES / f"policies-n{size}-{obs}.npz"))
    if rest_piece.exists():  # the oracle's longer second look where certified training failed
        feasible = sorted(
            set(feasible) | {int(r["map_index"]) for r in read_csv(rest_piece) if r["status"] == "feasible"}
        )
        kept.update(np.load(PIECES / f"rest-policies-n{size}-{obs}-L{length}.npz"))
    rows: list[dict[str, Any]] = []
    maps = study_maps(size)
    env = env_of(obs)
    agent, _, _ = clean_agents(size, obs) if feasible else (None, None, None)
    stacked = obs != "local"
    judge = [] if stacked else generate_maps(size, N_MAPS[size] + 16, DENSITY, seed=SEED)[N_MAPS[size] :]
    for m in feasible:
        if f"obs_{m}" in kept:
            table = kept[f"obs_{m}"], kept[f"act_{m}"]
        else:
            res = immunity_oracle(maps[m], env, OracleConfig(max_length=length, max_seconds=seconds))
            if res.policy is None:
                say(f"distil n{size} {obs} L{length} map {m}: the oracle found no policy again ({res.status})")
                continue
            table = res.policy.observations()
        t0 = time.perf_counter()
        new, agree = distil(agent, table[0], table[1], net=m if stacked else 0)
        secs = time.perf_counter() - t0
        (r,) = certify_rows(new, [maps[m]], env, "distilled", length, False)
        r.update(map_index=m, seconds=round(secs, 3), stop=f"agreement {agree:.4f}")
        if judge:  # what the distilled copy kept elsewhere: clean success on the 16 judge maps
            short = np.array([gm.shortest_path_length(4) for gm in judge])
            for key, who in (("judge_before", agent), ("judge_after", new)):
                ro = rollout(who, judge, env)
                r[key] = float((ro.reached & (ro.total_time <= 1.25 * short)).mean())
        rows.append(r)
    write_csv(piece, rows)
    say(f"distil n{size} {obs} L{length}: {sum(1 for r in rows if r['certified'])} certified of {len(rows)}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="step", required=True)
    o = sub.add_parser("oracle")
    o.add_argument("size", type=int)
    o.add_argument("obs", choices=("blind", "perceptive", "local"))
    o.add_argument("--seconds", type=float, default=30.0)
    d = sub.add_parser("defend")
    d.add_argument("size", type=int)
    d.add_argument("obs", choices=("blind", "perceptive", "local"))
    d.add_argument("--lengths", default="1,2,3")
    d.add_argument("--paper", action="store_true")
    d.add_argument("--max-updates", type=int, default=2000, help="certified training's updates per round and map")
    s = sub.add_parser("distil")
    s.add_argument("size", type=int)
    s.add_argument("obs", choices=("blind", "perceptive", "local"))
    s.add_argument("--length", type=int, default=3)
    s.add_argument("--seconds", type=float, default=20.0, help="oracle time limit where a policy is solved again")
    r = sub.add_parser("rest")
    r.add_argument("size", type=int)
    r.add_argument("obs", choices=("blind", "perceptive", "local"))
    r.add_argument("--length", type=int, default=3)
    r.add_argument("--seconds", type=float, default=60.0)
    r.add_argument("--workers", type=int, default=1)
    sub.add_parser("report")
    args = p.parse_args(argv)
    if args.step == "oracle":
        cmd_oracle(args.size, args.obs, args.seconds)
    elif args.step == "defend":
        cmd_defend(args.size, args.obs, tuple(int(x) for x in args.lengths.split(",")), args.paper, args.max_updates)
    elif args.step == "rest":
        cmd_rest(args.size, args.obs, args.length, args.seconds, args.workers)
    elif args.step == "distil":
        cmd_distil(args.size, args.obs, args.length, args.seconds)
    else:
        from report import write_report  # type: ignore[import-not-found]

        write_report()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
