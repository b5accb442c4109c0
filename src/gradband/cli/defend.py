"""``gradband defend``: adversarial training of attacked agents (paper Section 4.3 and baselines).

::

    gradband defend --method gb|traditional|gr|gb-iterated --agent CKPT --examples DIR [--examples DIR ...]
                    --out OUT [--seed S] [--test-fraction F] [--max-updates N] [--max-seconds S]
                    [--rounds R]
                    [--gr-lambda L] [--gr-updates N] [--traditional-examples K] [--no-clean]
                    [--epsilon-factor F | --epsilon STEPS] [--epsilon-reference clean|self]
                    [--no-second-round] [--quiet] [--force] [--json] [--tensorboard DIR]

Any agent (ours): with ``--agent`` a gradband generalist, ``sb3:PATH.zip`` (``--algo``) or
``py:package.module:factory``, the agent is one network for all maps, and the command defends it
on ``--maps M`` held-out random maps of ``--size N`` (``--density``, ``--map-seed``; the maps of
``gradband eval --size N --maps M --seed S``): the attack (``--attack cdg|cdg-path``) runs here,
then :func:`gradband.defence.any_agent.defend_agent` retrains one copy of the agent per map by its
own algorithm (:mod:`gradband.agents.retraining`; ``--method gr`` is refused) and judges it on the
map's held-out test split and on ``--judge-maps K`` other maps (clean success and their
examples). Written: ``maps.csv`` (one row per map) and ``summary.json``; the retrained copies
are not written (one per map). ``--examples`` is for gradband's per-map checkpoints only.

Each ``--examples DIR`` is the output directory of ``gradband attack`` for one map. What is read
from it:

- ``summary.json``: ``map_digest`` (required; the agent's network trained on that map is used:
  the recorded ``network`` when it matches, else the first network with that digest),
  ``epsilon_rule`` (``"F x T_clean"`` or ``"S steps"``: the default eps rule here) and
  ``cdg_config`` (fields of ``CDGConfig``: the second-round CDG settings; its moves, like the
  blocking check of the examples read, are the agent's ``EnvConfig.connectivity``);
- ``examples.csv``: columns ``kind``, ``index``, ``cells`` (``x:y;x:y``) and ``category`` are
  required; the rows of category ``valid`` are rebuilt on the agent's map (blocking and empty
  ones never enter ``V``); where a ``file`` column names an example map (``examples/*.txt``), it
  must be that rebuilt map. ``V`` itself is recomputed: every valid example is validated again
  with the clean agent (one batched rollout); disagreements with the CSV's ``success`` column
  are counted and reported.

Several ``--examples`` directories (maps of one size, one network each) are defended together
in one batched job (:func:`gradband.defence.defend.defend`). Written to OUT:

- ``agent/``: the new agents (:func:`gradband.agents.checkpoint.save_checkpoint`), one network per
  defended map in ``--examples`` order, with the clean maps; ``extra.defence`` holds the
  settings and the per-map results;
- ``immune.csv``: one row per example (V's train and test splits and the second-round ones):
  split, trained, F_attack against the clean agent and against agent_new, immune;
- ``maps.csv``: one row per map (ids of the splits, immune precisions, retention, second round,
  updates, seconds);
- ``summary.json``: settings, per-size summary with 95 % intervals, totals;
- ``rounds.csv`` (``--method gb-iterated`` only; ours, not in the paper): one row per map and
  round of iterated gradient-band training (:mod:`gradband.defence.iterated`): immune precision on
  the held-out split, retention, train-split examples still succeeding.

A progress bar on stderr (:class:`gradband.progress.ProgressBar`) shows the maps well trained
during the retraining. Bad input: one ``gradband: error: ...`` line and exit status 2. A
non-empty ``--out`` is refused unless ``--force`` (:data:`DEFEND_OUTPUTS`). Ours: ``--json``
prints ``summary.json``'s object (plus ``command`` and ``out``) on stdout and the summary on
stderr; ``--tensorboard DIR`` logs the retraining's records and the results under
``defence/<method>/``.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gradband.atomic import atomic_write_text, json_safe
from gradband.attack.criteria import ValidationConfig
from gradband.cli.agents import add_external_agent_options
from gradband.cli.options import (
    add_field_option,
    add_force_option,
    add_json_option,
    add_option,
    add_quiet_option,
    add_tensorboard_option,
    check_tensorboard,
    emit_json,
    ensure_writable_dir,
    held_out_counts,
    human_output,
    prepare_out_dir,
    seed_type,
)
from gradband.defence.config import DefenceConfig
from gradband.errors import ConfigError
from gradband.escape import terminal
from gradband.progress import ScalarLog, TrainerProgress
from gradband.progress import write as progress_write

if TYPE_CHECKING:
    from gradband.agents.checkpoint import Checkpoint
    from gradband.attack.obstacle_set import AdversarialExample
    from gradband.cli.options import Subparsers
    from gradband.defence.records import MapRound
    from gradband.world.maps import GridMap

__all__ = ["DEFEND_OUTPUTS", "AttackExamples", "cmd_defend", "read_attack_dir", "register"]

#: What ``gradband defend`` writes at the top of ``--out`` (what ``--force`` may clear).
DEFEND_OUTPUTS: tuple[str, ...] = ("agent", "immune.csv", "maps.csv", "summary.json")

METHOD_NAMES = {
    "gb": "gradient-band adversarial training (1:N)",
    "traditional": "traditional adversarial training",
    "gr": "gradient regularisation",
    "gb-iterated": "iterated gradient-band training (ours, not in the paper)",
}
_REQUIRED_COLUMNS = ("kind", "index", "cells", "category")


# ---------------------------------------------------------------------------------------------
# Reading an attack directory
# ---------------------------------------------------------------------------------------------
@dataclass
class AttackExamples:
    """What ``gradband defend`` takes from one ``gradband attack`` output directory."""

    path: Path
    map: GridMap
    """The clean map (the agent's, found by digest)."""
    network: int
    """The agent's network for that map."""
    examples: list[AdversarialExample]
    """The valid examples of examples.csv, rebuilt on the map."""
    csv_success: list[bool | None]
    """The CSV's ``success`` per example (None where absent)."""
    epsilon_rule: str | None
    cdg_config: dict[str, Any]


def _parse_cells(text: str, where: str) -> list[tuple[int, int]]:
    cells = []
    for part in filter(None, text.split(";")):
        try:
            x, y = part.split(":")
            cells.append((int(x), int(y)))
        except ValueError:
            raise ConfigError(f"{where}: bad cell {part!r} (expected x:y)") from None
    return cells


def read_attack_dir(path: str | Path, ckpt: Checkpoint, connectivity: int | None = None) -> AttackExamples:
    """Read one ``gradband attack`` output directory against the agent ``ckpt`` (module docstring).

    The examples are classified (valid / blocking) with ``connectivity`` moves; None: the
    agent's own (``ckpt.env_config.connectivity``)."""
    from gradband.attack.baselines import baffle_example

    conn = ckpt.env_config.connectivity if connectivity is None else connectivity
    root = Path(path)
    summary_path, csv_path = root / "summary.json", root / "examples.csv"
    if not root.is_dir():
        raise ConfigError(f"{root}: not a directory (--examples takes the output directory of gradband attack)")
    if not summary_path.is_file() or not csv_path.is_file():
        raise ConfigError(f"{root}: not a gradband attack output directory (needs summary.json and examples.csv)")
    try:
        doc = json.loads(summary_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{summary_path}: invalid JSON ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("map_digest"), str):
        raise ConfigError(f"{summary_path}: no map_digest (not written by gradband attack?)")
    digest = doc["map_digest"]
    digests = ckpt.digests
    net = doc.get("network")
    if not (isinstance(net, int) and 0 <= net < len(digests) and digests[net] == digest):
        if digest not in digests:
            raise ConfigError(
                f"{root}: the agent {ckpt.path} has no network trained on the attacked map (digest {digest[:12]}...)"
            )
        net = digests.index(digest)
    gm = ckpt.maps[net]

    try:
        with csv_path.open(newline="", encoding="utf-8") as fh:
            reader = csv.DictReader(fh)
            missing = [c for c in _REQUIRED_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ConfigError(f"{csv_path}: missing column(s) {', '.join(missing)}")
            rows = list(reader)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise ConfigError(f"{csv_path}: not a readable CSV file ({exc})") from None
    examples, success = [], []
    for line, row in enumerate(rows, start=2):
        where = f"{csv_path} line {line}"
        if row["category"] != "valid":
            continue
        try:
            index = int(row["index"] or "")
        except ValueError:
            raise ConfigError(f"{where}: bad index {row['index']!r}") from None
        cells = _parse_cells(row["cells"] or "", where)
        try:
            ex = baffle_example(gm, row["kind"], index, cells, conn)  # type: ignore[arg-type]
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from None
        if ex.category != "valid":
            raise ConfigError(f"{where}: {row['kind']} {index} is {ex.category} on the agent's map, the CSV says valid")
        file = (row.get("file") or "").strip()
        if file:
            if not _same_map(root / file, ex.grid_map()):
                raise ConfigError(
                    f"{root / file}: differs from the example its CSV row describes ({row['kind']} {index})"
                )
        flag = (row.get("success") or "").strip().lower()
        success.append(None if flag not in ("true", "false") else flag == "true")
        examples.append(ex)
    cdg = doc.get("cdg_config") if isinstance(doc.get("cdg_config"), dict) else {}
    rule = doc.get("epsilon_rule") if isinstance(doc.get("epsilon_rule"), str) else None
    return AttackExamples(root, gm, int(net), examples, success, rule, dict(cdg))


def _same_map(path: Path, gm: GridMap) -> bool:
    """Whether the map file ``path`` holds ``gm``'s grid, start and destination. A text file is
    compared row by row, without the loader's 4-move solvability check: an example that leaves an
    8-move agent only a diagonal gap is valid, yet 4-move unsolvable."""
    from gradband.files import read_map_text
    from gradband.world.map_files import load_map

    if path.suffix.lower() in (".txt", ""):
        rows = [r.rstrip("\r\n") for r in read_map_text(path).splitlines()]
        while rows and not rows[-1].strip():
            rows.pop()
        return rows == gm.to_rows()
    return load_map(path).digest() == gm.digest()


def _rule_to_epsilon(rule: str | None) -> tuple[float | None, float | None]:
    """``(epsilon_factor, epsilon)`` from validation's rule text; (None, None) if unknown."""
    if rule is None:
        return None, None
    num = r"([0-9]+(?:\.[0-9]*)?(?:[eE][-+]?[0-9]+)?)"
    m = re.fullmatch(num + r" x T_clean", rule.strip())
    if m:
        return float(m.group(1)), None
    m = re.fullmatch(num + r" steps", rule.strip())
    if m:
        return None, float(m.group(1))
    return None, None


# ---------------------------------------------------------------------------------------------
# The command
# ---------------------------------------------------------------------------------------------
def _pct(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{100 * x:.1f} %"


def _cdg_config(sources: list[AttackExamples]) -> Any:
    """The second round's CDGConfig: the attacks' recorded settings when they agree (fields of
    CDGConfig only; a bad value names its summary.json), else the defaults."""
    from gradband.attack.config import CDGConfig
    from gradband.settings import SettingError, replace_checked, settable_fields

    cdg_docs = {json.dumps(s.cdg_config, sort_keys=True) for s in sources}
    if len(cdg_docs) != 1:
        return CDGConfig()
    known = set(settable_fields(CDGConfig))
    doc = {k: v for k, v in sources[0].cdg_config.items() if k in known}
    try:
        return replace_checked(CDGConfig(), doc)
    except SettingError as exc:
        raise ConfigError(f"{sources[0].path / 'summary.json'}: cdg_config: {exc}") from None


def _config_from_args(args: argparse.Namespace, sources: list[AttackExamples]) -> Any:

    if args.epsilon is not None and args.epsilon_factor is not None:
        raise ConfigError("give --epsilon or --epsilon-factor, not both")
    factor, eps = args.epsilon_factor, args.epsilon
    if factor is None and eps is None and sources:  # none for an agent attacked here: the defaults
        rules = {s.epsilon_rule for s in sources}
        if len(rules) > 1:
            raise ConfigError(
                f"the --examples directories used different eps rules ({', '.join(sorted(map(str, rules)))}): give --epsilon-factor or --epsilon"
            )
        factor, eps = _rule_to_epsilon(next(iter(rules)))
    eps_rule: dict[str, Any] = {}
    if eps is not None:
        eps_rule["epsilon"] = eps
    elif factor is not None:
        eps_rule["epsilon_factor"] = factor
    kwargs: dict[str, Any] = {
        "method": args.method,
        "seed": args.seed,
        "test_fraction": args.test_fraction,
        "max_updates": args.max_updates,
        "gr_lambda": args.gr_lambda,
        "gr_updates": args.gr_updates,
        "traditional_examples": args.traditional_examples,
        "traditional_include_clean": args.traditional_include_clean,
        "validation": ValidationConfig(**eps_rule),
        "epsilon_reference": args.epsilon_reference,
        "second_round": args.second_round,
        "cdg": _cdg_config(sources),
        "iterated_rounds": args.iterated_rounds,
    }
    if args.max_seconds is not None:
        kwargs["max_seconds"] = args.max_seconds
    return DefenceConfig(**kwargs)


class _Progress(TrainerProgress):
    """The retraining's bar; iterated GB's records carry ``round``, shown first."""

    def postfix(self, rec: Mapping[str, float]) -> str:
        base = super().postfix(rec)
        return f"round {int(rec['round'])}, {base}" if "round" in rec else base


def _round_summary(rounds: Sequence[MapRound]) -> list[dict[str, Any]]:
    """Per round of iterated GB: maps, retrained, pooled test immunity, retention, train examples still succeeding."""
    from gradband.stats import mean_defined  # scipy: not at import time (the CLI stays light)

    out = []
    for rnd in sorted({r.round for r in rounds}):
        recs = [r for r in rounds if r.round == rnd]
        n_test = sum(r.n_test for r in recs)
        out.append(
            {
                "round": rnd,
                "maps": len(recs),
                "retrained": sum(r.retrained for r in recs),
                "immune_fair_mean": mean_defined(r.immune_fair for r in recs),
                "test_immune": sum(r.n_test_immune for r in recs),
                "test": n_test,
                "retention": sum(r.retention for r in recs),
                "train_still_succeeding": sum(r.n_train_success for r in recs),
                "train": sum(r.n_train for r in recs),
            }
        )
    return out


def _round_line(rnd: int, recs: Sequence[MapRound]) -> str:
    """One line after a round of iterated GB (ours)."""
    (s,) = _round_summary(recs)
    return (
        f"round {rnd}: retrained {s['retrained']}/{s['maps']} map(s); held-out test immune {s['test_immune']}/{s['test']}; "
        f"retention {s['retention']}/{s['maps']}; train-split examples still succeeding {s['train_still_succeeding']}/{s['train']}"
    )


def cmd_defend(args: argparse.Namespace) -> int:
    """``gradband defend``: retrain the attacked agents; write the new agents and their immunity."""
    from gradband.agents.checkpoint import load_checkpoint, save_checkpoint
    from gradband.attack.validation import write_csv
    from gradband.defence.defend import defend
    from gradband.defence.iterated import iterated_gradient_band
    from gradband.defence.records import DEFENCE_EXAMPLE_FIELDS, DEFENCE_MAP_FIELDS, DEFENCE_ROUND_FIELDS

    if args.max_updates < 1:
        raise ConfigError(f"--max-updates must be at least 1, got {args.max_updates}")
    if args.max_seconds is not None and not (args.max_seconds > 0 and math.isfinite(args.max_seconds)):
        raise ConfigError(f"--max-seconds must be a positive number, got {args.max_seconds}")
    check_tensorboard(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory")
    from gradband.cli.defend_certified import cmd_defend_certified, refuse_certified_options

    if args.method == "certified":
        return cmd_defend_certified(args, out)
    refuse_certified_options(args)
    from gradband.agents.generalist import is_generalist_dir
    from gradband.cli.agents import is_external, refuse_external_options

    if is_external(args.agent) or is_generalist_dir(args.agent):
        return _defend_any_agent(args, out)
    refuse_external_options(args)
    if args.examples is None:
        raise ConfigError("--examples DIR is required for a gradband checkpoint of per-map networks")
    for flag, given in (
        ("--size", args.size),
        ("--maps", args.maps),
        ("--attack", args.attack),
        ("--judge-maps", args.judge_maps),
    ):
        if given is not None:
            raise ConfigError(f"{flag}: only for one agent for all maps (a generalist, sb3: or py:)")
    ckpt = load_checkpoint(args.agent)
    sources = [read_attack_dir(d, ckpt) for d in args.examples]
    nets = [s.network for s in sources]
    if len(set(nets)) != len(nets):
        dup = sorted({n for n in nets if nets.count(n) > 1})
        raise ConfigError(f"several --examples directories attack the same network(s) {dup}")
    config = _config_from_args(args, sources)
    maps = [s.map for s in sources]
    prepare_out_dir(out, force=args.force, owned=DEFEND_OUTPUTS, command="gradband defend")
    ensure_writable_dir(out)

    import torch

    torch.set_num_threads(max(1, args.threads))
    # TensorBoard (ours): the retraining's records under defence/<method>/, then its results.
    log = None if args.tensorboard is None else ScalarLog(args.tensorboard, prefix=f"defence/{args.method}/")
    progress = _Progress(
        len(maps), desc=f"defend ({args.method})", counting="maps well trained", enabled=not args.quiet, log=log
    )
    common: dict[str, Any] = {"net": nets, "clean_train_config": ckpt.train_config, "progress": progress}
    try:
        if config.method == "gb-iterated":
            result = iterated_gradient_band(
                ckpt.model,
                maps,
                [s.examples for s in sources],
                ckpt.env_config,
                config,
                on_round=None if args.quiet else (lambda rnd, recs: progress_write(_round_line(rnd, recs))),
                **common,
            )
        else:
            result = defend(ckpt.model, maps, [s.examples for s in sources], ckpt.env_config, config, **common)
    except BaseException:
        if log is not None:
            log.close()
        raise
    finally:
        progress.close()

    # V as recomputed vs the CSV's success flags
    mismatches = 0
    for m, s in enumerate(sources):
        outs = result.clean_validation.for_map(m)
        for o, flag in zip(outs, s.csv_success, strict=True):
            mismatches += flag is not None and flag != o.success
    summary = result.summary_by_size()[0]
    per_map_rows = result.to_rows()
    defence_doc = {
        "method": config.method,
        "config": config.to_dict(),
        "source_agent": str(args.agent),
        "examples": [str(s.path) for s in sources],
        "networks": nets,
        "maps": [
            {k: r[k] for k in ("map_name", "digest", "well_trained", "immune_fair", "immune_paper", "retention")}
            for r in per_map_rows
        ],
    }
    save_checkpoint(
        out / "agent",
        result.model,
        maps,
        ckpt.env_config,
        result.train_config,
        report=json_safe({"maps": per_map_rows, "job_seconds": result.job_seconds}),
        extra={"defence": json_safe(defence_doc)},
    )
    write_csv(out / "immune.csv", result.example_rows(), DEFENCE_EXAMPLE_FIELDS)
    write_csv(out / "maps.csv", per_map_rows, DEFENCE_MAP_FIELDS)
    files = {"agent": "agent", "examples": "immune.csv", "maps": "maps.csv"}
    if config.method == "gb-iterated":
        write_csv(out / "rounds.csv", result.round_rows(), DEFENCE_ROUND_FIELDS)
        files["rounds"] = "rounds.csv"
    n_def = summary.n_defended
    doc = {
        **defence_doc,
        "epsilon_rule": config.epsilon_rule,
        "valid_space_mismatches": mismatches,
        "summary": summary.to_row(),
        "totals": {
            "maps": len(maps),
            "defended": n_def,
            "well_trained": summary.n_well_trained,
            "job_seconds": result.job_seconds,
            "seconds_per_map": summary.seconds_per_map,
            "updates": None if result.report is None else result.report.updates,
            "n_envs": result.train_config.n_envs,
        },
        "files": files,
        "rounds": _round_summary(result.rounds),
    }
    atomic_write_text(out / "summary.json", json.dumps(json_safe(doc), indent=1) + "\n")
    if log is not None:
        _log_results(log, result, summary)
    with human_output(args):  # stderr with --json
        _print_summary(args, config, maps, nets, result, summary, mismatches, out)
    emit_json(args, {"command": "defend", "out": str(out), **doc})
    return 0


def _defend_any_agent(args: argparse.Namespace, out: Path) -> int:
    """``gradband defend`` of one agent for all maps on held-out random maps (module docstring)."""
    import numpy as np

    from gradband.agents.evaluate import rollout, value_map
    from gradband.agents.interface import has_values
    from gradband.agents.retraining import RetrainBudget
    from gradband.attack.config import CDGConfig
    from gradband.cli.agents import load_retrainable_agent
    from gradband.defence.any_agent import METHODS, defend_agent
    from gradband.world.maps import generate_maps

    if args.examples is not None:
        raise ConfigError(
            "--examples: the per-map checkpoints' input; for one agent for all maps give --size N --maps M (the attack runs here)"
        )
    if args.method not in METHODS:
        raise ConfigError(
            f"--method {args.method}: needs gradband's per-map trainer; for this agent use one of {', '.join(METHODS)}"
        )
    maps_n, judge = held_out_counts(args)
    agent = load_retrainable_agent(args, args.size)
    attack = args.attack or "cdg"
    if not has_values(agent):
        raise ConfigError(
            f"{args.agent} has no critic: both attacks read its value map (cdg-path fits the clean path; "
            "certify needs no values)"
        )
    config = _config_from_args(args, [])
    budget = RetrainBudget(
        max_updates=args.max_updates,
        max_seconds=math.inf if args.max_seconds is None else args.max_seconds,
        seed=args.seed,
    )
    prepare_out_dir(out, force=args.force, owned=DEFEND_OUTPUTS, command="gradband defend")
    ensure_writable_dir(out)
    import torch

    torch.set_num_threads(max(1, int(args.threads)))
    maps = generate_maps(args.size, maps_n, args.density, seed=args.map_seed)
    env = agent.env_config
    cdg_cfg = config.cdg or CDGConfig()
    values = value_map(agent, maps, env, unshaped=cdg_cfg.value == "unshaped")
    if attack == "cdg":
        from gradband.attack.cdg import generate_examples

        attacks = [
            generate_examples(gm, values[i], cdg_cfg, connectivity=env.connectivity) for i, gm in enumerate(maps)
        ]
    else:
        from gradband.attack.cdg_path import generate_path_examples

        clean = rollout(agent, maps, env, record_trajectories=True)
        attacks = [
            generate_path_examples(gm, values[i], clean.trajectory(i), cdg_cfg, connectivity=env.connectivity)
            for i, gm in enumerate(maps)
        ]
    from gradband.progress import ProgressBar

    with ProgressBar(maps_n, desc="maps defended", unit="map", enabled=not args.quiet) as bar:
        result = defend_agent(
            agent, maps, attacks, config, budget, judge_maps=judge, progress=lambda _m, _rec: bar.advance()
        )
    from gradband.attack.validation import write_csv

    rows = [r.to_row() for r in result.per_map]
    write_csv(out / "maps.csv", rows, list(rows[0]) if rows else [])  # text escaped for spreadsheets
    before, after = result.other_clean()
    d = result.defended()
    summary = {
        "agent": args.agent,
        "method": args.method,
        "attack": attack,
        "size": args.size,
        "maps": maps_n,
        "density": args.density,
        "map_seed": args.map_seed,
        "judge_maps": judge,
        "defence_config": asdict(config),
        "budget": asdict(budget),
        "defended": len(d),
        "immune_own_test": asdict(result.pooled_own()),
        "examples_own_test": [sum(r.n_test_immune for r in d), sum(r.n_test for r in d)],
        "immune_other_maps": asdict(result.pooled_other()),
        "examples_other_maps": [sum(r.other_immune for r in d), sum(r.other_examples for r in d)],
        "retention": [sum(r.retained for r in d), len(d)],
        "other_maps_clean": {
            "clean_agent": [sum(r.other_clean_before for r in d), sum(r.other_maps for r in d)],
            "agent_new": [sum(r.other_clean_after for r in d), sum(r.other_maps for r in d)],
        },
        "seconds_per_map": float(np.mean([r.seconds for r in d])) if d else None,
    }
    atomic_write_text(out / "summary.json", json.dumps(json_safe(summary), indent=1) + "\n")
    with human_output(args):
        print(
            terminal(
                f"defence: {METHOD_NAMES[args.method]} of {args.agent} on {maps_n} held-out {args.size} x {args.size} maps ({attack} examples)"
            )
        )
        print(f"defended {len(d)} map(s) (clean run sound, V not empty), one retrained copy each")
        print(
            f"immune on the maps' own held-out test split: {result.pooled_own().format()} "
            f"({summary['examples_own_test'][0]}/{summary['examples_own_test'][1]})"
        )
        print(
            f"immune on {judge} other maps' examples: {result.pooled_other().format()} "
            f"({summary['examples_other_maps'][0]}/{summary['examples_other_maps'][1]}); "
            f"clean success there {before.format()} before, {after.format()} after"
        )
        print(f"retention (own clean map): {result.retention().format()}")
        print(terminal(f"wrote {out / 'maps.csv'}, {out / 'summary.json'}"))
    emit_json(args, {**summary, "command": "defend", "out": str(out)})
    return 0


def _log_results(log: ScalarLog, result: Any, summary: Any) -> None:
    """The defence's results as TensorBoard scalars (ours), at the retraining's last step:
    immune precision (fair and paper protocol, mean over maps and pooled), retention, the
    second round, seconds per map; then the log is closed."""
    step = 0 if result.report is None else int(result.report.samples)
    names = ("immune_fair", "immune_paper", "pooled_fair", "pooled_paper", "retention", "second_round")
    values = {f"results/{n}": getattr(summary, n).estimate for n in names}
    log.scalars({**values, "results/seconds_per_map": summary.seconds_per_map}, step)
    log.close()


def _print_summary(
    args: argparse.Namespace,
    config: DefenceConfig,
    maps: list[GridMap],
    nets: list[int],
    result: Any,
    summary: Any,
    mismatches: int,
    out: Path,
) -> None:
    """The one screen of summary of :func:`cmd_defend`."""
    n_def = summary.n_defended
    gm = maps[0]
    pm = result.per_map
    n_v = sum(r.n_valid for r in pm)
    print(
        f"defence: {METHOD_NAMES[config.method]}, {len(maps)} map(s) {gm.width} x {gm.height} "
        + terminal(f"of agent {args.agent} ")
        + f"(networks {', '.join(map(str, nets))})"
    )
    print(
        f"V (F_attack > 0 against the clean agent, eps {config.epsilon_rule}): {n_v} examples; "
        f"split train {sum(len(r.train_ids) for r in pm)} / test {sum(len(r.test_ids) for r in pm)} "
        f"(test fraction {config.test_fraction:g}, seed {config.seed})"
        + (f"; {mismatches} differ from examples.csv" if mismatches else "")
    )
    skipped = summary.n_excluded_clean + summary.n_without_valid
    if skipped:
        print(
            f"not retrained: {summary.n_excluded_clean} map(s) whose clean run fails, "
            f"{summary.n_without_valid} with an empty V"
        )
    if n_def and not result.rounds:
        print(
            f"retrained {n_def} map(s) in one batched job: {summary.n_well_trained}/{n_def} well trained on "
            f"their training maps, {result.report.updates if result.report else 0} updates, "
            f"{result.job_seconds:.1f} s ({summary.seconds_per_map:.2f} s per map)"
        )
    if n_def and result.rounds:
        n_rounds = max(r.round for r in result.rounds)
        print(
            f"retrained {n_def} map(s) in {n_rounds} round(s) (at most {config.iterated_rounds}), one batched job each: "
            f"{summary.n_well_trained}/{n_def} well trained in their last retraining, "
            f"{result.job_seconds:.1f} s in all ({summary.seconds_per_map:.2f} s per map)"
        )
        for rnd in range(1, n_rounds + 1):
            print(_round_line(rnd, [r for r in result.rounds if r.round == rnd]))
        print("after the last round:")
    print(
        f"immune precision, fair (held-out test split): {summary.immune_fair.format()} mean over maps; "
        f"pooled {sum(r.n_test_immune for r in pm)}/{sum(r.n_test for r in pm)} = {summary.pooled_fair.format()}"
    )
    print(
        f"immune precision, paper protocol (remaining examples of V): {summary.immune_paper.format()} mean over maps; "
        f"pooled {sum(r.n_remaining_immune for r in pm)}/{sum(r.n_remaining for r in pm)}"
    )
    print(
        f"examples trained on, now immune: {sum(r.n_trained_immune for r in pm)}/{sum(r.n_trained for r in pm)}; "
        f"retention (still well trained on the clean map): {sum(r.retention for r in pm if r.defended)}/{n_def}"
    )
    if config.second_round:
        print(
            f"second-round attack (CDG on agent_new's value map): {sum(r.second_immune for r in pm)} of "
            f"{sum(r.second_valid for r in pm)} fresh valid examples immune ({_pct(summary.second_round.estimate)} mean over maps)"
        )
    print(terminal(f"wrote {', '.join(str(p) for p in sorted(out.iterdir()))}"))


def register(subparsers: Subparsers) -> None:
    """Register ``gradband defend`` (listed in :data:`gradband.cli.main.COMMAND_GROUPS`)."""
    p = subparsers.add_parser(
        "defend",
        help="retrain attacked agents by adversarial training and measure their immunity",
        description="Retrain the agent's networks on the adversarial examples of gradband attack "
        "(gradient-band 1:N training, traditional adversarial training, or gradient "
        "regularisation), all maps in one batched job, and measure the immune precision on a "
        "held-out test split and on the paper's remaining examples, retention and a second-round attack.",
    )
    from gradband.defence.config import ALL_DEFENCES, CertifiedConfig

    add_field_option(
        p,
        DefenceConfig,
        "method",
        "--method",
        required=True,
        # certified (ours): a loop of its own (gradband.defence.certified), not a DefenceConfig method
        choices=ALL_DEFENCES,
        help="the defence (gb-iterated and certified: ours, not in the paper)",
    )
    p.add_argument(
        "--agent",
        required=True,
        metavar="AGENT",
        help="the clean agent(s): a checkpoint of per-map networks, or (ours) one agent for all maps: "
        "a generalist directory, sb3:PATH.zip or py:package.module:factory",
    )
    p.add_argument(
        "--examples",
        action="append",
        metavar="DIR",
        help="output directory of gradband attack for one map (repeat for several maps of one size; per-map checkpoints)",
    )
    g = p.add_argument_group("one agent for all maps (ours): held-out random maps, attacked here")
    g.add_argument("--size", type=int, metavar="N", help="defend on held-out random N x N maps")
    g.add_argument(
        "--maps", type=int, metavar="M", help="how many held-out maps, one retrained copy each (default: 16)"
    )
    g.add_argument(
        "--density",
        type=float,
        default=0.1,
        metavar="P",
        help="obstacle probability of the held-out maps (default: 0.1)",
    )
    g.add_argument(
        "--map-seed",
        type=seed_type,
        default=0,
        metavar="S",
        help="seed of the held-out maps, as gradband eval --seed (default: 0)",
    )
    g.add_argument(
        "--attack", choices=("cdg", "cdg-path"), help="the attack whose examples are defended against (default: cdg)"
    )
    g.add_argument(
        "--judge-maps",
        type=int,
        metavar="K",
        help="other held-out maps each retrained copy is judged on: clean success and their examples (default: 16)",
    )
    add_external_agent_options(p, " (--agent sb3: / py:)")
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output directory: the new agent (agent/), immune.csv, maps.csv, summary.json",
    )
    add_field_option(p, DefenceConfig, "seed", "--seed", help="seed of the split, the draw and the retraining")
    add_field_option(
        p,
        DefenceConfig,
        "test_fraction",
        "--test-fraction",
        metavar="F",
        help="share of each map's example maps of V held out for the fair test",
    )
    add_field_option(p, DefenceConfig, "max_updates", "--max-updates", metavar="N", help="retraining budget in updates")
    add_field_option(
        p,
        DefenceConfig,
        "max_seconds",
        "--max-seconds",
        unset="none",
        metavar="S",
        help="retraining budget in wall seconds",
    )
    add_field_option(
        p, DefenceConfig, "gr_lambda", "--gr-lambda", metavar="L", help="weight of the GR input-gradient penalty"
    )
    add_field_option(
        p, DefenceConfig, "gr_updates", "--gr-updates", metavar="N", help="GR: minimum updates of penalised retraining"
    )
    add_field_option(
        p,
        DefenceConfig,
        "traditional_examples",
        "--traditional-examples",
        unset="all",
        metavar="K",
        help="traditional: train-split example maps per agent",
    )
    add_field_option(
        p,
        DefenceConfig,
        "traditional_include_clean",
        "--no-clean",
        help="traditional: do not mix the clean map into the training list",
    )
    add_field_option(
        p,
        ValidationConfig,
        "epsilon_factor",
        "--epsilon-factor",
        unset="the rule recorded by gradband attack",
        metavar="F",
        help="eps = F x T_clean",
    )
    add_field_option(
        p, ValidationConfig, "epsilon", "--epsilon", metavar="STEPS", show_default=False, help="absolute eps in steps"
    )
    add_field_option(
        p,
        DefenceConfig,
        "epsilon_reference",
        "--epsilon-reference",
        help="T_clean of eps after training: the clean agent's or agent_new's own",
    )
    add_field_option(
        p, DefenceConfig, "second_round", "--no-second-round", help="skip the second-round CDG attack on agent_new"
    )
    add_field_option(
        p,
        DefenceConfig,
        "iterated_rounds",
        "--rounds",
        dest="iterated_rounds",
        metavar="R",
        help="gb-iterated / certified (ours): at most R rounds of retraining (1:N on one example still "
        "succeeding / on the baffles still succeeding)",
    )
    c = p.add_argument_group("certified training (ours): --method certified")
    add_field_option(
        c,
        CertifiedConfig,
        "max_length",
        "--max-length",
        dest="certified_max_length",
        metavar="L",
        help="the certificate covers every straight baffle of 1 .. L cells",
    )
    add_field_option(c, CertifiedConfig, "sample", "--sample", metavar="K", help="succeeding baffles drawn per round")
    add_field_option(
        c, CertifiedConfig, "pool", "--pool", metavar="P", help="most baffle maps kept in a map's training list"
    )
    add_field_option(
        c,
        CertifiedConfig,
        "oracle_seconds",
        "--oracle-seconds",
        metavar="S",
        help="ask the immunity oracle first (S seconds a map); a map where no policy is immune is not retrained",
    )
    add_field_option(
        c, CertifiedConfig, "distil", "--distil", help="fit the oracle's policy into the agent where one was found"
    )
    add_option(p, "--threads", type=int, default=1, metavar="T", help="torch intra-op threads")
    add_tensorboard_option(p, "the retraining's records and the immune precisions (defence/<method>/...)")
    add_quiet_option(p, help="do not show the retraining progress bar")
    add_force_option(p, "a defence's output (agent/, immune.csv, maps.csv, summary.json)")
    add_json_option(p, "the defence's summary.json")
    p.set_defaults(func=cmd_defend)
