"""``gradband certify``: every straight baffle of at most L cells against one agent (ours, not in the paper).

::

    gradband certify --agent DIR --map FILE --max-length L --out DIR [--index I]
                     [--epsilon-factor F] [--epsilon STEPS] [--sampled] [--seed S] [--oracle-seconds S]
                     [--json] [--quiet] [--force]

Loads the checkpoint as ``gradband attack`` does (it must hold the map; ``--index I`` picks one
network of several), enumerates every horizontal and vertical segment of 1 .. L free cells (not
covering the start or the destination), counts the ones that disconnect the destination
(``blocking``, the agent's own moves), validates every other one with the clean agent in batched
rollouts with validation's ``F_attack`` and eps rule (:mod:`gradband.attack.certify`), and writes
to DIR, each file atomically (``succeeded.csv`` first, ``summary.json`` last):

- ``succeeded.csv``: one row per succeeding baffle (orientation, x, y, length, cells, T_total,
  final position, F_attack);
- ``summary.json``: examples, blocking, succeeded, immune_share, certified, worst_f_attack, the
  per-length counts, the succeeding baffles, the settings, the agent, the map's digest and the
  seconds taken.

Whether the agent CAN be certified at all (docs/paper.md, "What can be certified"): for a blind
agent (greedy, blocking collisions) the summary lists its trap cells and whether any blind
policy is immune on the map (``blind_immune_path``, exact and instant); with ``--oracle-seconds
S`` (ours, needs the ``oracle`` extra) the immunity oracle (:mod:`gradband.defence.oracle`)
decides within S seconds whether ANY memoryless policy of the agent's observation is immune at
L: ``oracle`` in ``summary.json`` (status, seconds, the core of an infeasible answer), and the
summary says so, so that no one retrains in vain.

Prints a summary of one screen on stdout; with ``--json`` exactly one JSON object on stdout, the
summary, and the text on stderr. A progress bar of the rollouts is shown on stderr unless
``--quiet``. A non-empty ``--out`` is refused unless ``--force`` (:data:`CERTIFY_OUTPUTS`).
"""

from __future__ import annotations

import argparse
import json
import math
from typing import TYPE_CHECKING, Any

from gradband.atomic import atomic_write_text, json_safe
from gradband.attack.config import CertifyConfig
from gradband.attack.criteria import ValidationConfig
from gradband.cli.attack import _load_agent, add_agent_options
from gradband.cli.options import (
    add_field_option,
    add_force_option,
    add_json_option,
    add_option,
    add_quiet_option,
    emit_json,
    ensure_writable_dir,
    human_output,
    prepare_out_dir,
    seed_type,
)
from gradband.errors import ConfigError
from gradband.escape import terminal

if TYPE_CHECKING:
    from gradband.cli.options import Subparsers

__all__ = ["CERTIFY_OUTPUTS", "NOT_IN_PAPER", "cmd_certify", "register"]

#: How the command, its summary and its help label the certification (it is beyond the paper).
NOT_IN_PAPER = "ours, not in the paper: every straight baffle of 1..L free cells, validated as in Algorithm 2"

#: What ``gradband certify`` writes at the top of ``--out`` (what ``--force`` may clear).
CERTIFY_OUTPUTS = ("succeeded.csv", "summary.json")


def _print_summary(doc: dict[str, Any]) -> None:
    """The one-screen human summary of ``doc`` (the summary dict)."""
    print(f"certification ({NOT_IN_PAPER})")
    print(
        terminal(
            f"map {doc['map']}: {doc['width']} x {doc['height']}; agent {doc['agent']} (network {doc['network']}, "
        )
        + f"{doc['observation']}, {doc['connectivity']} moves): clean run {doc['t_clean']} steps, "
        f"eps = {doc['epsilon']:g} steps ({doc['epsilon_rule']}), {'greedy' if doc['greedy'] else 'sampled'}"
    )
    print(
        f"baffles of 1..{doc['max_length']} cells: {doc['baffles']:,}; blocking {doc['blocking']:,} (excluded); "
        f"examples {doc['examples']:,}, rolled out {doc['simulated']:,}"
        + (" (the others provably run as the clean agent)" if doc["shortcut"] else "")
    )
    for c in doc["per_length"]:
        print(
            f"  length {c['length']}: {c['baffles']:>7,} baffles, {c['blocking']:>6,} blocking, "
            f"{c['examples']:>7,} examples, {c['succeeded']:>6,} succeeded"
        )
    share = doc["immune_share"]
    worst = doc["worst_f_attack"]
    print(
        f"succeeded (F_attack > 0): {doc['succeeded']:,} of {doc['examples']:,}; immune share "
        + ("n/a" if math.isnan(share) else f"{100 * share:.2f} %")
        + "; worst F_attack "
        + ("n/a" if math.isnan(worst) else f"{worst:.3g}")
    )
    print(
        f"CERTIFIED: no straight baffle of at most {doc['max_length']} cells breaks the agent"
        if doc["certified"]
        else f"NOT certified: {doc['succeeded']} baffle(s) break the agent (succeeded.csv)"
    )
    traps = doc.get("blind_trap_cells")
    if traps:
        path = doc.get("blind_immune_path")
        print(
            f"blind agent: {len(traps)} cell(s) of its clean path are not cut cells, and a one-cell baffle on any "
            "of them traps it for ever (docs/paper.md, 'What can be certified'); "
            + (
                "no blind policy at all is immune on this map, so no retraining of a blind agent can certify it"
                if path is None
                else f"a blind policy walking the {len(path) - 1}-step path of cut cells would be immune"
            )
        )
    oracle = doc.get("oracle")
    if oracle is not None:
        what = f"memoryless {doc['observation']} policy immune to every baffle of 1..{doc['max_length']} cells"
        if oracle["status"] == "infeasible":
            print(
                f"oracle: there is no {what} on this map (proved in {oracle['seconds']:.1f} s; a core of "
                f"{len(oracle['core'])} baffle(s) already admits none): no retraining can certify a "
                f"{doc['observation']} agent here"
            )
        elif oracle["status"] == "feasible":
            print(
                f"oracle: there is a {what} (found in {oracle['seconds']:.1f} s): certified training may reach a "
                "certificate (gradband defend --method certified)"
            )
        else:
            print(f"oracle: undecided within {oracle['seconds']:.1f} s whether there is a {what}")
    print(terminal(f"{doc['seconds']:.2f} s; wrote {doc['files']['succeeded']} and {doc['files']['summary']}"))


def _blind_traps(result: Any, ckpt: Any, gm: Any, validation: ValidationConfig) -> list[list[int]] | None:
    """For a blind agent validated greedily with blocking collisions: the cells of its clean path
    that trap it (:func:`gradband.attack.certify.blind_trap_cells`); None for any other agent."""
    env = ckpt.env_config
    if env.observation != "blind" or not validation.greedy or env.collision != "block":
        return None
    from gradband.agents.evaluate import rollout
    from gradband.attack.certify import blind_trap_cells

    clean = rollout(ckpt.model, [gm], env, net=ckpt.index, record_trajectories=True)
    return [list(c) for c in blind_trap_cells(gm, clean.trajectory(0), env.connectivity)]


def _blind_path(gm: Any, ckpt: Any) -> list[list[int]] | None:
    """A start-destination path of cut cells only, which a blind policy may walk immune; None: none exists."""
    from gradband.attack.certify import blind_immune_path

    path = blind_immune_path(gm, ckpt.env_config.connectivity)
    return None if path is None else [list(c) for c in path]


def _oracle(args: argparse.Namespace, ckpt: Any, gm: Any, config: CertifyConfig, validation: ValidationConfig) -> Any:
    """The oracle's answer as JSON data (``--oracle-seconds``), else None."""
    if args.oracle_seconds is None:
        return None
    from gradband.defence.oracle import OracleConfig, immunity_oracle

    res = immunity_oracle(
        gm,
        ckpt.env_config,
        OracleConfig(max_length=config.max_length, validation=validation, max_seconds=args.oracle_seconds),
    )
    return {
        "status": res.status,
        "seconds": res.seconds,
        "n_baffles": res.n_baffles,
        "n_observations": res.n_observations,
        "clean_steps": res.clean_steps,
        "core": [[list(c) for c in cells] for cells in res.core],
        "core_minimal": res.core_minimal,
    }


def cmd_certify(args: argparse.Namespace) -> int:
    """``gradband certify`` (module docstring)."""
    from gradband.attack.certify import SUCCEEDED_FIELDS, certify
    from gradband.attack.validation import write_csv
    from gradband.progress import ProgressBar
    from gradband.world.map_files import load_map

    config = CertifyConfig(max_length=args.max_length)  # refuses L < 1
    validation = ValidationConfig(epsilon_factor=args.epsilon_factor, epsilon=args.epsilon, greedy=args.greedy)
    if args.oracle_seconds is not None:
        if not (0 < args.oracle_seconds < math.inf):
            raise ConfigError(f"--oracle-seconds must be a positive number, got {args.oracle_seconds}")
        if not validation.greedy:
            raise ConfigError("--oracle-seconds: the oracle decides greedy policies; leave out --sampled")
        from gradband.defence.oracle import _require_ortools

        _require_ortools()
    gm = load_map(args.map)
    longest = max(gm.height, gm.width)
    if config.max_length > longest:
        raise ConfigError(
            f"--max-length {config.max_length}: longer than the {gm.width} x {gm.height} map {args.map} (at most {longest})"
        )
    ckpt = _load_agent(args, gm)
    index = ckpt.index
    prepare_out_dir(args.out, force=args.force, owned=CERTIFY_OUTPUTS, command="gradband certify")
    out = ensure_writable_dir(args.out)

    bars: list[ProgressBar] = []  # made when the number of rollouts is known

    def progress(done: int, total: int) -> None:
        if not bars:
            bars.append(
                ProgressBar(total, desc="certify", unit="baffle", enabled=not args.quiet, counting="baffles rolled out")
            )
        bars[0].set_count(done)

    try:
        result = certify(
            ckpt.model, gm, ckpt.env_config, config, validation, net=index, seed=args.seed, progress=progress
        )
    finally:
        for bar in bars:
            bar.close()

    csv_path, summary_path = out / "succeeded.csv", out / "summary.json"
    traps = _blind_traps(result, ckpt, gm, validation)
    write_csv(csv_path, [o.to_row() for o in result.succeeded_baffles()], SUCCEEDED_FIELDS)
    doc: dict[str, Any] = {
        "command": "certify",
        "note": NOT_IN_PAPER,
        "agent": str(args.agent),
        "map": str(args.map),
        **result.summary(),
        "blind_trap_cells": traps,
        "blind_immune_path": None if traps is None else _blind_path(gm, ckpt),
        "oracle": _oracle(args, ckpt, gm, config, validation),
        "seed": args.seed,
        "files": {"succeeded": str(csv_path), "summary": str(summary_path)},
    }
    atomic_write_text(summary_path, json.dumps(json_safe(doc), indent=1) + "\n")
    with human_output(args):  # stderr with --json
        _print_summary(doc)
    emit_json(args, doc)
    return 0


def register(subparsers: Subparsers) -> None:
    """Register ``gradband certify`` (listed in :data:`gradband.cli.main.COMMAND_GROUPS`)."""
    p = subparsers.add_parser(
        "certify",
        help="validate every straight baffle of at most L cells against a trained agent (ours, not in the paper)",
        description="Certification (ours, not in the paper): enumerate every horizontal and vertical "
        "segment of 1..L free cells (not the start or the destination), exclude and count the ones "
        "that disconnect the destination, validate all others with the clean agent in batched "
        "rollouts (F_attack and eps of the paper's validation, Algorithm 2), and write "
        "succeeded.csv and summary.json to --out. Certified: no baffle succeeds.",
    )
    add_agent_options(p, " (certification)")
    add_field_option(
        p,
        CertifyConfig,
        "max_length",
        "--max-length",
        required=True,
        metavar="L",
        help="longest baffle, in cells (at least 1, at most the map's longer side)",
    )
    add_field_option(
        p,
        ValidationConfig,
        "greedy",
        "--sampled",
        help="sampled actions instead of greedy ones (every example rolled out)",
    )
    add_option(p, "--seed", type=seed_type, default=0, help="seed of the sampled actions")
    p.add_argument(
        "--oracle-seconds",
        type=float,
        metavar="S",
        help="also decide, within S seconds, whether any memoryless policy of this observation is immune "
        "at L (ours; the immunity oracle, extra 'oracle')",
    )
    add_json_option(p, "the certification's summary.json")
    add_quiet_option(p, help="no progress bar of the rollouts, and no word on the network picked, on stderr")
    add_force_option(p, "a certification's output (succeeded.csv, summary.json)")
    p.set_defaults(func=cmd_certify)
