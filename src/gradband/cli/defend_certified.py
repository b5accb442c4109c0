"""``gradband defend --method certified`` (ours): certified adversarial training from the command line.

::

    gradband defend --method certified --agent CKPT [--maps M] --out OUT [--max-length L] [--rounds R]
                    [--sample K] [--pool P] [--oracle-seconds S [--distil]] [--max-updates N]
                    [--max-seconds S] [--seed S] [--epsilon-factor F | --epsilon STEPS]
    gradband defend --method certified --agent GEN|sb3:PATH.zip|py:mod:fn --size N [--maps M]
                    [--map-seed S] [--density P] [--judge-maps K] --out OUT [...]

:func:`gradband.defence.certified.certified_training` on each map: certify, retrain on the
baffles that still succeed (the clean map in the mix), certify again, until certified or the
budget ends; the oracle first where ``--oracle-seconds`` is given (a map where no memoryless
policy is immune is not retrained), and ``--distil`` fits the oracle's policy into the agent.
A checkpoint of per-map networks is defended on its own maps (the first ``--maps M``), one
batched job per round; one agent for all maps on ``--maps M`` held-out random maps of
``--size N`` (those of ``gradband eval --size N --maps M --seed S``), one copy per map, each
judged afterwards on the clean maps ``M .. M + K - 1`` of the same stream (``--judge-maps K``).
``--rounds``, ``--max-updates`` (per round), ``--max-seconds`` (the whole call), ``--seed`` and
the eps options are defend's own.

Written to OUT: ``maps.csv`` (one row per map: oracle, certified, stop reason, succeeding
baffles before / after, retention, rounds, updates, seconds), ``rounds.csv`` (one row per map
and round), ``summary.json`` (settings and counts); for per-map networks also ``agent/``, the
defended checkpoint (network ``m`` for map ``m``). Copies of one agent for all maps are not
written (one per map).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from gradband.atomic import atomic_write_text, json_safe
from gradband.attack.criteria import ValidationConfig
from gradband.cli.options import (
    emit_json,
    ensure_writable_dir,
    held_out_counts,
    human_output,
    prepare_out_dir,
)
from gradband.errors import ConfigError
from gradband.escape import terminal
from gradband.settings import field_default

__all__ = ["CERTIFIED_OUTPUTS", "cmd_defend_certified", "refuse_certified_options"]

#: What ``gradband defend --method certified`` writes at the top of ``--out``.
CERTIFIED_OUTPUTS: tuple[str, ...] = ("agent", "maps.csv", "rounds.csv", "summary.json")

#: Options of the example-based defences that certified training has no use for.
_NOT_FOR_CERTIFIED = (
    ("--examples", "examples", None),
    ("--attack", "attack", None),
    ("--test-fraction", "test_fraction", "default"),
    ("--gr-lambda", "gr_lambda", "default"),
    ("--gr-updates", "gr_updates", "default"),
    ("--traditional-examples", "traditional_examples", None),
    ("--no-clean", "traditional_include_clean", True),
    ("--epsilon-reference", "epsilon_reference", "default"),
    ("--no-second-round", "second_round", True),
    ("--tensorboard", "tensorboard", None),
)


#: The options of --method certified alone: (flag, dest, CertifiedConfig field).
_CERTIFIED_ONLY = (
    ("--max-length", "certified_max_length", "max_length"),
    ("--sample", "sample", "sample"),
    ("--pool", "pool", "pool"),
    ("--oracle-seconds", "oracle_seconds", "oracle_seconds"),
    ("--distil", "distil", "distil"),
)


def refuse_certified_options(args: argparse.Namespace) -> None:
    """One line for an option of --method certified given to another defence."""
    from gradband.defence.config import CertifiedConfig

    for flag, dest, name in _CERTIFIED_ONLY:
        if getattr(args, dest) != field_default(CertifiedConfig, name):
            raise ConfigError(f"{flag}: only for --method certified")


def _refuse_unused(args: argparse.Namespace) -> None:
    from gradband.defence.config import DefenceConfig

    for flag, dest, unset in _NOT_FOR_CERTIFIED:
        value = getattr(args, dest, None)
        expected = field_default(DefenceConfig, dest) if unset == "default" else unset
        if value != expected:
            raise ConfigError(f"{flag}: not used by --method certified (it certifies and retrains on its own baffles)")


def _config(args: argparse.Namespace) -> Any:
    from gradband.defence.certified import CertifiedConfig

    if args.epsilon is not None and args.epsilon_factor is not None:
        raise ConfigError("--epsilon and --epsilon-factor exclude each other")
    vkw: dict[str, Any] = {}
    if args.epsilon is not None:
        vkw["epsilon"] = args.epsilon
    if args.epsilon_factor is not None:
        vkw["epsilon_factor"] = args.epsilon_factor
    return CertifiedConfig(
        max_length=args.certified_max_length,
        rounds=args.iterated_rounds,
        sample=args.sample,
        pool=args.pool,
        max_updates=args.max_updates,
        max_seconds=math.inf if args.max_seconds is None else args.max_seconds,
        seed=args.seed,
        validation=ValidationConfig(**vkw),
        oracle_seconds=args.oracle_seconds,
        distil=args.distil,
    )


def cmd_defend_certified(args: argparse.Namespace, out: Path) -> int:
    """``gradband defend --method certified`` (module docstring)."""
    from gradband.agents.generalist import is_generalist_dir
    from gradband.cli.agents import is_external, load_retrainable_agent, refuse_external_options
    from gradband.defence.certified import CERTIFIED_MAP_FIELDS, CERTIFIED_ROUND_FIELDS, certified_training
    from gradband.world.maps import generate_maps

    _refuse_unused(args)
    config = _config(args)
    if config.oracle_seconds is not None:
        from gradband.defence.oracle import _require_ortools

        _require_ortools()
    one_for_all = is_external(args.agent) or is_generalist_dir(args.agent)
    judge: list[Any] = []
    train_config = None
    if one_for_all:
        n_maps, n_judge = held_out_counts(args)
        agent = load_retrainable_agent(args, args.size)
        stream = generate_maps(args.size, n_maps + n_judge, args.density, seed=args.map_seed)
        maps, judge = stream[:n_maps], stream[n_maps:]
        env = agent.env_config
    else:
        refuse_external_options(args)
        for flag, given in (("--size", args.size), ("--judge-maps", args.judge_maps)):
            if given is not None:
                raise ConfigError(f"{flag}: only for one agent for all maps (a checkpoint is defended on its own maps)")
        from gradband.agents.checkpoint import load_checkpoint

        ckpt = load_checkpoint(args.agent)
        n_maps = len(ckpt.maps) if args.maps is None else args.maps
        if not 1 <= n_maps <= len(ckpt.maps):
            raise ConfigError(f"--maps must be in 1..{len(ckpt.maps)} (the checkpoint's maps), got {n_maps}")
        maps = ckpt.maps[:n_maps]
        agent, env, train_config = ckpt.model, ckpt.env_config, ckpt.train_config
        if n_maps < ckpt.model.n_models:
            from gradband.defence.retrain import substack

            agent = substack(ckpt.model, range(n_maps))
    if config.max_length > max(maps[0].shape):
        raise ConfigError(
            f"--max-length {config.max_length} is longer than the {maps[0].width} x {maps[0].height} maps"
        )
    prepare_out_dir(out, force=args.force, owned=CERTIFIED_OUTPUTS, command="gradband defend")
    ensure_writable_dir(out)
    import torch

    torch.set_num_threads(max(1, int(args.threads)))

    def say(line: str) -> None:
        if not args.quiet:
            print(line, file=sys.stderr, flush=True)

    result = certified_training(agent, maps, env, config, train_config=train_config, judge=judge, progress=say)

    from gradband.attack.validation import write_csv

    map_rows = [m.to_row() for m in result.per_map]
    write_csv(out / "maps.csv", map_rows, CERTIFIED_MAP_FIELDS)
    write_csv(out / "rounds.csv", [r.to_row() for r in result.rounds], CERTIFIED_ROUND_FIELDS)
    files = {"maps": "maps.csv", "rounds": "rounds.csv"}
    if result.model is not None:
        from gradband.agents.checkpoint import save_checkpoint

        save_checkpoint(
            out / "agent",
            result.model,
            maps,
            env,
            train_config,
            extra={"defence": json_safe({"method": "certified", "config": config.to_dict(), "maps": map_rows})},
        )
        files["agent"] = "agent"
    summary = result.summary()
    doc = {
        "method": "certified",
        "agent": str(args.agent),
        "observation": env.observation,
        "size": [maps[0].width, maps[0].height],
        "map_seed": args.map_seed if one_for_all else None,
        "density": args.density if one_for_all else None,
        "judge_maps": len(judge),
        **summary,
        "files": files,
    }
    atomic_write_text(out / "summary.json", json.dumps(json_safe(doc), indent=1) + "\n")
    with human_output(args):
        s = summary
        print(
            f"certified training (L = {config.max_length}, {env.observation} view) "
            + terminal(f"of {args.agent} on ")
            + f"{len(maps)} map(s): {s['certified']} of {s['sound']} sound certified "
            f"({s['certified_before']} already before, {s['distilled_certified']} by distillation)"
        )
        if config.oracle_seconds is not None or env.observation == "blind":
            print(
                f"oracle: immunity impossible on {s['impossible']} (not retrained), possible on "
                f"{s['oracle_feasible']}, of which certified {s['certified_of_feasible']}"
            )
        print(
            f"succeeding baffles: {s['succeeded_before']} before, {s['succeeded_after']} after; "
            f"clean map retained on {s['retained']} of {s['sound']}; {s['seconds']:.1f} s"
        )
        print(terminal(f"wrote {', '.join(str(out / f) for f in files.values())}, {out / 'summary.json'}"))
    emit_json(args, {"command": "defend", "out": str(out), **doc})
    return 0
