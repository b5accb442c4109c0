"""``gradband train`` and ``gradband eval``: train clean agents, and roll trained agents out.

``gradband train --map m.txt --out agent/``
    one agent on one map (any format of :func:`gradband.world.map_files.load_map`; for a MovingAI ``.map``
    the start / destination come from ``--start`` / ``--goal``, ``--scen`` or ``--endpoints``).
``gradband train --size 20 --maps 64 --seed 0 [--density 0.1] --out agents/``
    one agent per random map, all maps trained together by the batched A2C trainer
    (:class:`gradband.agents.a2c.BatchedTrainer`).

``gradband train --generalist --size 20 [--view-radius R] [--max-seconds S] --out gen/`` (ours)
    one network for all maps, on the local view (:mod:`gradband.agents.generalist`: PPO over
    fresh random maps, stopped at a validation success or a budget); ``--out`` holds its
    checkpoint (``generalist.json`` + ``generalist.safetensors``), rewritten atomically whenever
    the validation success improves, so a killed run leaves its best network. Evaluate it with
    ``gradband eval --agent gen/ --size N --maps M --seed S`` (any N: it is told the maps' size).

Training runs until every map is *well trained* (greedy path within ``path_ratio`` x the BFS
shortest path, :mod:`gradband.agents.a2c`) or a budget (``--max-seconds``, ``--max-updates``) ends.
A progress bar on stderr (:class:`gradband.progress.ProgressBar`) shows maps solved / total,
samples per second and the time left on the budget (an upper bound: training stops early once
all maps are solved).

Output: the checkpoint (:func:`gradband.agents.checkpoint.save_checkpoint`, its ``report`` holding
per-map solved / path length / shortest / solved_at_update and totals), the maps as text files
under ``OUT/maps/``, a per-map table on stdout (every map, well trained or not) and a summary
line. The exit status is 0 even when some maps are not well trained (the summary says so); 2 on
bad input. A non-empty ``--out`` is refused unless ``--force`` (:func:`gradband.cli.options.prepare_out_dir`).
With ``--json`` (ours) stdout holds one JSON object, the report with ``command``, ``out`` and
``map_files``, and the table goes to stderr. ``--tensorboard DIR`` logs every progress record
(``--log-every``): ``losses/*`` and ``charts/*``, CleanRL's ``charts/episodic_return`` and
``charts/episodic_length`` among them.

``gradband eval --agent DIR [--map m.txt] [--sampled --seed S]``
    rolls the agent out (greedy by default) on its own maps, or on ``--map``, and prints per map
    T_total (steps until the destination or T_max), the final position and whether the
    destination was reached (``--json``: one JSON object with the same, per map).

Heavy imports (torch, the trainer) happen inside the command functions.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gradband.agents.config import ModelConfig, TrainConfig, batched_training_bytes
from gradband.cli.agents import add_external_agent_options
from gradband.cli.options import (
    MAX_RANDOM_CELLS,
    add_field_option,
    add_force_option,
    add_json_option,
    add_option,
    add_quiet_option,
    add_tensorboard_option,
    check_random_maps,
    check_tensorboard,
    emit_json,
    ensure_writable_dir,
    human_output,
    prepare_out_dir,
    seed_type,
    with_default,
)
from gradband.errors import CheckpointError, ConfigError
from gradband.escape import terminal
from gradband.limits import available_memory
from gradband.progress import ScalarLog, TrainerProgress
from gradband.settings import field_choices, field_default
from gradband.world.env import EnvConfig

if TYPE_CHECKING:
    from gradband.agents.a2c import TrainReport
    from gradband.agents.evaluate import Rollouts
    from gradband.cli.options import Subparsers
    from gradband.world.maps import GridMap

#: Most random maps ``gradband train --size N --maps M`` trains together (a sweep splits more
#: into jobs), and most cells of them together (maps x N^2), checked before any map is made; the
#: memory the training would need is checked against the free memory then too.
MAX_TRAIN_MAPS = 100_000
GiB = 1 << 30
#: Random maps of ``--size N`` without ``--maps`` / ``--density``.
DEFAULT_MAPS = 1
DEFAULT_DENSITY = 0.1


# ---------------------------------------------------------------------------------------------
# Helpers
# ---------------------------------------------------------------------------------------------
def _cell(values: Sequence[int] | None) -> tuple[int, int] | None:
    return None if values is None else (int(values[0]), int(values[1]))


def _safe_stem(name: str) -> str:
    """A file-name-safe version of a map name."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._")


def _format_seconds(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    seconds = max(0, int(round(seconds)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool]) -> list[str]:
    """Plain-text table lines with aligned columns."""
    widths = [max([len(h)] + [len(r[i]) for r in rows]) for i, h in enumerate(header)]

    def line(cells: Sequence[str]) -> str:
        parts = [c.rjust(w) if r else c.ljust(w) for c, w, r in zip(cells, widths, right, strict=True)]
        return "  ".join(parts).rstrip()

    return [line(header), line(["-" * w for w in widths])] + [line(r) for r in rows]


def _map_options(parser: argparse.ArgumentParser, command: str) -> None:
    """Start / destination options for MovingAI ``.map`` files (``command``: for the help)."""
    group = parser.add_argument_group("MovingAI .map files (start and destination are not in the format)")
    group.add_argument(
        "--start",
        type=int,
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help=f"start cell (column X, row Y from the top-left) on the .map file {command}",
    )
    group.add_argument(
        "--goal",
        type=int,
        nargs=2,
        default=None,
        metavar=("X", "Y"),
        help=f"destination cell on the .map file {command}",
    )
    group.add_argument(
        "--scen",
        default=None,
        metavar="FILE",
        help=f"MovingAI .scen file giving start and destination of the .map file {command}",
    )
    add_option(
        group,
        "--scen-row",
        type=int,
        default=0,
        metavar="I",
        help=f"row of --scen {command}, counted from 0 after the version line",
    )
    group.add_argument(
        "--endpoints",
        choices=("farthest", "corners"),
        default=None,
        help=with_default(
            f"rule placing start and destination on the .map file {command} without "
            "--start/--goal/--scen: 'farthest' (double-sweep BFS in the largest component) "
            "or 'corners' (cells nearest the top-left and bottom-right corners)",
            "farthest",
        ),
    )


def _load_one_map(args: argparse.Namespace, connectivity: int = 4) -> GridMap:
    """The map of ``--map``, with the MovingAI start / destination options applied."""
    from gradband.world.map_files import load_map

    path = Path(args.map)
    kwargs: dict[str, Any] = {}
    if args.start is not None:
        kwargs["start"] = _cell(args.start)
    if args.goal is not None:
        kwargs["goal"] = _cell(args.goal)
    if args.scen is not None:
        kwargs["scen"] = args.scen
        kwargs["scen_row"] = args.scen_row
    elif args.scen_row != 0:
        raise ConfigError("--scen-row needs --scen")
    if args.endpoints is not None:
        kwargs["rule"] = args.endpoints
    if path.suffix.lower() != ".map":
        if kwargs:
            raise ConfigError(
                f"{path}: --start, --goal, --scen and --endpoints apply to MovingAI .map files only "
                "(other formats store start and destination)"
            )
        return load_map(path)
    if args.scen_row < 0:
        raise ConfigError(f"--scen-row must be at least 0, got {args.scen_row}")
    return load_map(path, connectivity=connectivity, **kwargs)


def _check_out_dir(out: Path) -> None:
    """Refuse an output path that is not a directory, before spending time training (a
    non-empty one is :func:`~gradband.cli.options.prepare_out_dir`'s)."""
    if out.exists() and not out.is_dir():
        raise CheckpointError(f"{out}: exists and is not a directory; not replacing it")


def _train_outputs() -> tuple[str, ...]:
    """What ``gradband train`` writes at the top of ``--out`` (what ``--force`` may clear)."""
    from gradband.agents.checkpoint import META_FILE, WEIGHTS_FILE

    return (META_FILE, WEIGHTS_FILE, "maps")


# ---------------------------------------------------------------------------------------------
# Progress
# ---------------------------------------------------------------------------------------------
class _TrainProgress(TrainerProgress):
    """The trainer's progress callback: the bar of maps solved (samples per second, updates and
    the time left on the budget after it) and optional TensorBoard scalars (every record)."""

    def __init__(self, n_maps: int, config: TrainConfig, quiet: bool, tensorboard: str | None) -> None:
        log = None if tensorboard is None else ScalarLog(tensorboard)
        super().__init__(n_maps, desc="training", counting="maps solved", enabled=not quiet, log=log)
        self.config = config

    def budget_left(self, update: float, seconds: float) -> float:
        """Seconds until the first budget (wall time, updates at the current rate) runs out."""
        cfg = self.config
        left = cfg.max_seconds - seconds
        if update > 0:
            left = min(left, (cfg.max_updates - update) * seconds / update)
        return max(left, 0.0)

    def close(self, solved: int | None = None) -> None:
        super().close(solved)
        if self.log is not None:
            self.log.close()

    def postfix(self, rec: Mapping[str, float]) -> str:
        update, samples, seconds = rec["update"], rec["samples"], rec["seconds"]
        rate = samples / max(seconds, 1e-9)
        return (
            f"{rate:,.0f} samples/s, update {int(update)}/{self.config.max_updates}, "
            f"budget ETA {_format_seconds(self.budget_left(update, seconds))}"
        )


# ---------------------------------------------------------------------------------------------
# train
# ---------------------------------------------------------------------------------------------
def _ratio_text(length: int, shortest: int) -> str:
    return f"{length / shortest:.2f}" if length >= 0 and shortest > 0 else "-"


def build_report(maps: Sequence[GridMap], report: TrainReport, final: Rollouts, config: TrainConfig) -> dict[str, Any]:
    """The JSON report stored in the checkpoint: per map and totals.

    ``path_length`` is the greedy rollout's T_total after training (full T_max) when it reached
    the destination, -1 otherwise; ``solved`` is the trainer's well-trained flag.
    """
    per_map = []
    for i, gm in enumerate(maps):
        reached = bool(final.reached[i])
        length = int(final.total_time[i]) if reached else -1
        shortest = int(report.shortest[i])
        per_map.append(
            {
                "index": i,
                "name": gm.name,
                "digest": gm.digest(),
                "shortest": shortest,
                "path_length": length,
                "path_ratio": (length / shortest) if length >= 0 and shortest > 0 else None,
                "reached": reached,
                "final_position": [int(v) for v in final.final_position[i]],
                "solved": bool(report.solved[i]),
                "solved_at_update": int(report.solved_at_update[i]),
            }
        )
    n_solved = int(report.solved.sum())
    return {
        "criterion": {
            "path_ratio": config.path_ratio,
            "description": "greedy rollout reaches the destination within path_ratio x the BFS shortest path",
        },
        "maps": per_map,
        "totals": {
            "maps": len(maps),
            "solved": n_solved,
            "not_solved": len(maps) - n_solved,
            "updates": int(report.updates),
            "samples": int(report.samples),
            "seconds": float(report.seconds),
            "samples_per_second": float(report.samples / max(report.seconds, 1e-9)),
        },
    }


def report_lines(report: dict[str, Any]) -> list[str]:
    """The per-map table of a training report (every map, well trained or not)."""
    rows = []
    for entry in report["maps"]:
        length = entry["path_length"]
        rows.append(
            [
                str(entry["index"]),
                entry["name"] or "-",
                str(entry["shortest"]),
                str(length) if length >= 0 else "not reached",
                _ratio_text(length, entry["shortest"]),
                "yes" if entry["solved"] else "NO",
                str(entry["solved_at_update"]) if entry["solved"] else "-",
            ]
        )
    return _table(
        ["#", "map", "shortest", "greedy path", "ratio", "well trained", "at update"],
        rows,
        [True, False, True, True, True, False, True],
    )


def summary_line(report: dict[str, Any]) -> str:
    t = report["totals"]
    ratio = report["criterion"]["path_ratio"]
    head = (
        f"{t['solved']}/{t['maps']} maps well trained (greedy path within {ratio:g} x shortest) in "
        f"{t['updates']} updates, {t['samples']:,} samples, {t['seconds']:.1f} s "
        f"({t['samples_per_second']:,.0f} samples/s)"
    )
    if t["not_solved"]:
        missed = [str(e["index"]) for e in report["maps"] if not e["solved"]]
        shown = ", ".join(missed[:20]) + (", ..." if len(missed) > 20 else "")
        return f"{head}; {t['not_solved']} NOT well trained when the budget ran out (maps {shown})"
    return f"{head}; all maps well trained"


def _train_maps(args: argparse.Namespace, env_config: EnvConfig) -> list[GridMap]:
    from gradband.world.maps import generate_maps

    if args.map is not None:
        if args.size is not None or args.maps is not None or args.density is not None:
            raise ConfigError("give either --map FILE or --size N [--maps K --density P], not both")
        gm = _load_one_map(args, env_config.connectivity)
        check_training_memory(args, 1, *gm.shape, env_config)
        return [gm]
    if args.size is None:
        raise ConfigError("give --map FILE (one map) or --size N (random maps)")
    if any(v is not None for v in (args.start, args.goal, args.scen, args.endpoints)):
        raise ConfigError("--start, --goal, --scen and --endpoints apply to --map FILE only")
    count = DEFAULT_MAPS if args.maps is None else args.maps
    density = DEFAULT_DENSITY if args.density is None else args.density
    check_random_maps(args.size, {"--maps": (count, 1)}, most_maps=MAX_TRAIN_MAPS, most_cells=MAX_RANDOM_CELLS)
    check_training_memory(args, count, args.size, args.size, env_config)
    return generate_maps(args.size, count, density=density, seed=args.seed, connectivity=env_config.connectivity)


def _model_config(args: argparse.Namespace, env_config: EnvConfig, height: int, width: int) -> ModelConfig:
    """The per-map networks' shape for maps of ``height`` x ``width``."""
    return ModelConfig(
        height=height,
        width=width,
        n_actions=env_config.n_actions,
        perceptive=env_config.observation == "perceptive",
        encoding=args.encoding,
        hidden=args.hidden,
    )


def check_training_memory(
    args: argparse.Namespace, n_maps: int, height: int, width: int, env_config: EnvConfig
) -> None:
    """Refuse, before a map is generated or a network allocated, a training whose estimated
    memory (:func:`gradband.agents.config.batched_training_bytes`) exceeds what the machine has
    free (:func:`gradband.limits.available_memory`)."""
    free = available_memory()
    if free is None:
        return
    need = batched_training_bytes(n_maps, _model_config(args, env_config, height, width), TrainConfig())
    if need > free:
        raise ConfigError(
            f"--maps {n_maps} of {width} x {height}: training needs about {need / GiB:.1f} GiB of memory, "
            f"more than the {free / GiB:.1f} GiB free (fewer or smaller maps, or a smaller --hidden)"
        )


def cmd_train(args: argparse.Namespace) -> int:
    """``gradband train``: train one agent per map; write checkpoint, maps and a report."""
    if args.generalist:
        return cmd_train_generalist(args)
    if args.view_radius != EnvConfig().view_radius:
        raise ConfigError("--view-radius applies to --generalist (one network over the local view)")
    if args.hidden < 1:
        raise ConfigError(f"--hidden must be at least 1, got {args.hidden}")
    if args.max_updates < 1:
        raise ConfigError(f"--max-updates must be at least 1, got {args.max_updates}")
    if args.max_seconds is not None and not (args.max_seconds > 0 and math.isfinite(args.max_seconds)):
        raise ConfigError(f"--max-seconds must be a positive number, got {args.max_seconds}")
    if args.log_every < 1:
        raise ConfigError(f"--log-every must be at least 1, got {args.log_every}")
    check_tensorboard(args)
    out = Path(args.out)
    _check_out_dir(out)

    env_config = EnvConfig(observation=args.observation, collision=args.collision, connectivity=args.connectivity)
    maps = _train_maps(args, env_config)
    prepare_out_dir(out, force=args.force, owned=_train_outputs(), command="gradband train")
    # The checkpoint is staged beside OUT and renamed into place; the maps go into OUT/maps.
    ensure_writable_dir(out, parent_too=True)

    import numpy as np

    from gradband.agents.a2c import BatchedTrainer
    from gradband.agents.checkpoint import save_checkpoint
    from gradband.agents.evaluate import rollout
    from gradband.world.map_files import save_map

    h, w = maps[0].shape
    train_kwargs: dict[str, Any] = {"seed": args.seed, "max_updates": args.max_updates, "log_every": args.log_every}
    if args.max_seconds is not None:
        train_kwargs["max_seconds"] = float(args.max_seconds)
    train_config = TrainConfig(**train_kwargs)
    model_config = _model_config(args, env_config, h, w)
    trainer = BatchedTrainer(maps, env_config, train_config, model_config)
    trainer.track_episodes = args.tensorboard is not None  # episodic return / length: for TensorBoard only
    progress = _TrainProgress(len(maps), train_config, args.quiet, args.tensorboard)
    try:
        trainer.train(progress)
        # A map whose last updates (after the last scheduled evaluation) made it well trained
        # counts too: one more evaluation at the end.
        trainer.evaluate()
    finally:
        progress.close(int(trainer.solved.sum()))
    train_report = trainer.report()
    final = rollout(trainer.model, maps, env_config, net=np.arange(len(maps)))
    report = build_report(maps, train_report, final, train_config)
    save_checkpoint(out, trainer.model, maps, env_config, train_config, report=report)
    digits = max(3, len(str(len(maps) - 1)))
    map_files = []
    for i, gm in enumerate(maps):
        stem = _safe_stem(gm.name)
        map_files.append(save_map(gm, out / "maps" / (f"{i:0{digits}d}-{stem}.txt" if stem else f"{i:0{digits}d}.txt")))
    with human_output(args):
        for line in report_lines(report):
            print(line)
        print(summary_line(report))
        print(terminal(f"wrote {out} ({len(maps)} network(s)) and {len(maps)} map(s) under {out / 'maps'}"))
    emit_json(args, {"command": "train", "out": str(out), **report, "map_files": [str(p) for p in map_files]})
    return 0


# ---------------------------------------------------------------------------------------------
# train --generalist
# ---------------------------------------------------------------------------------------------
class _GeneralistProgress(TrainerProgress):
    """The generalist trainer's progress callback: the bar of validation maps solved (the last
    validation), with samples per second, updates, the best success and the time left."""

    def __init__(self, n_maps: int, max_updates: int, max_seconds: float, quiet: bool, tensorboard: str | None):
        log = None if tensorboard is None else ScalarLog(tensorboard)
        super().__init__(n_maps, desc="generalist", counting="validation maps solved", enabled=not quiet, log=log)
        self.max_updates, self.max_seconds = max_updates, max_seconds

    def close(self, solved: int | None = None) -> None:
        super().close(solved)
        if self.log is not None:
            self.log.close()

    def postfix(self, rec: Mapping[str, float]) -> str:
        update, samples, seconds = rec["update"], rec["samples"], rec["seconds"]
        left = self.max_seconds - seconds
        if update > 0:
            left = min(left, (self.max_updates - update) * seconds / update)
        return (
            f"best {100 * rec['charts/best_success']:.1f} %, {samples / max(seconds, 1e-9):,.0f} samples/s, "
            f"update {int(update)}/{self.max_updates}, budget ETA {_format_seconds(max(left, 0.0))}"
        )


def cmd_train_generalist(args: argparse.Namespace) -> int:
    """``gradband train --generalist --size N``: one network for all maps (PPO over fresh random
    maps, :func:`gradband.agents.generalist.train_generalist`); writes its checkpoint to --out
    (the best network so far, atomically, at every improvement) and prints the report."""
    from gradband.agents.generalist import META_FILE, WEIGHTS_FILE, GeneralistConfig

    if args.size is None:
        raise ConfigError("--generalist needs --size N (the side of its random training maps)")
    named = [
        flag
        for flag, given in (
            ("--map", args.map is not None),
            ("--maps", args.maps is not None),
            ("--start", args.start is not None),
            ("--goal", args.goal is not None),
            ("--scen", args.scen is not None),
            ("--endpoints", args.endpoints is not None),
            ("--observation", args.observation not in (EnvConfig().observation, "local")),
            ("--encoding", args.encoding != field_default(ModelConfig, "encoding")),
            ("--hidden", args.hidden != field_default(ModelConfig, "hidden")),
        )
        if given
    ]
    if named:
        raise ConfigError(
            f"{', '.join(named)}: not for --generalist (fresh random maps of --size N, the local view, "
            "GeneralistConfig's network)"
        )
    check_tensorboard(args)
    kwargs: dict[str, Any] = {"size": args.size, "seed": args.seed, "max_updates": args.max_updates}
    if args.density is not None:
        kwargs["density"] = args.density
    if args.max_seconds is not None:
        kwargs["max_seconds"] = float(args.max_seconds)
    config = GeneralistConfig(**kwargs)
    env_config = EnvConfig(
        observation="local", view_radius=args.view_radius, collision=args.collision, connectivity=args.connectivity
    )
    out = Path(args.out)
    _check_out_dir(out)
    prepare_out_dir(out, force=args.force, owned=(META_FILE, WEIGHTS_FILE), command="gradband train --generalist")
    ensure_writable_dir(out, parent_too=True)  # the checkpoint is staged beside OUT and renamed into place

    from gradband.agents.generalist import save_generalist, train_generalist

    progress = _GeneralistProgress(
        config.eval_maps, config.max_updates, config.max_seconds, args.quiet, args.tensorboard
    )
    solved = None
    try:
        agent, report = train_generalist(config, env_config, progress, save_best=out)
        solved = int(round(report.best_success * config.eval_maps))
    finally:
        progress.close(solved)
    save_generalist(agent, out, report)
    with human_output(args):
        print(f"generalist, {args.size} x {args.size} maps (r = {env_config.view_radius}): {report.summary()}")
        print(terminal(f"wrote {out} (evaluate it with: gradband eval --agent {out} --size N --maps 256 --seed S)"))
    emit_json(
        args,
        {"command": "train", "generalist": True, "out": str(out), "config": config.to_dict(), **report.to_dict()},
    )
    return 0


# ---------------------------------------------------------------------------------------------
# eval
# ---------------------------------------------------------------------------------------------
#: Most held-out maps ``gradband eval --size N --maps M`` rolls out in one call.
MAX_EVAL_MAPS = 100_000


def _eval_held_out(args: argparse.Namespace) -> int:
    """``gradband eval --size N --maps M --seed S`` (ours): any agent on M held-out random maps
    (maps 0 .. M-1 of the stream of size N, density and seed S, as a sweep draws them), with the
    success rule of "well trained": the greedy path reaches the destination within
    ``TrainConfig.path_ratio`` x the BFS shortest path."""
    import numpy as np

    from gradband.agents.config import TrainConfig
    from gradband.agents.evaluate import rollout
    from gradband.agents.generalist import is_generalist_dir
    from gradband.agents.interface import n_networks
    from gradband.cli.agents import is_external, load_external_agent, refuse_external_options
    from gradband.world.maps import generate_maps

    if args.map is not None or args.net is not None:
        raise ConfigError("--size evaluates on held-out random maps: leave --map and --net out")
    check_random_maps(args.size, {"--maps": (args.maps, 1)}, most_maps=MAX_EVAL_MAPS, most_cells=MAX_RANDOM_CELLS)
    if not 0.0 <= args.density < 1.0:
        raise ConfigError(f"--density must be in [0, 1), got {args.density}")
    seed = args.seed if args.seed is not None else 0
    if is_external(args.agent):
        loaded = load_external_agent(args, args.size, args.size)
        agent, env = loaded.model, loaded.env_config
    elif is_generalist_dir(args.agent):
        from gradband.agents.loading import load_agent

        refuse_external_options(args)
        agent = load_agent(args.agent, width=args.size, height=args.size)
        env = agent.env_config
    else:
        from gradband.agents.checkpoint import load_checkpoint

        refuse_external_options(args)
        ckpt = load_checkpoint(args.agent)
        agent, env = ckpt.model, ckpt.env_config
        if n_networks(agent) != 1:
            raise ConfigError(
                f"{args.agent} holds {n_networks(agent)} networks, one per map: held-out maps need one network "
                "for all maps (a generalist, or a checkpoint of one map)"
            )
        mc = ckpt.model_config
        if (mc.height, mc.width) != (args.size, args.size):
            raise ConfigError(f"{args.agent} reads {mc.width} x {mc.height} maps, not {args.size} x {args.size}")
    ratio = TrainConfig().path_ratio
    maps = generate_maps(args.size, args.maps, density=args.density, seed=seed, connectivity=env.connectivity)
    res = rollout(agent, maps, env, greedy=not args.sampled, seed=seed, max_steps=args.max_steps)
    shortest = np.array([gm.shortest_path_length(env.connectivity) for gm in maps])
    steps = res.total_time.astype(np.int64)
    success = res.reached & (steps <= ratio * shortest)
    mode = f"sampled, seed {seed}" if args.sampled else "greedy"
    with human_output(args):
        print(
            terminal(f"{args.agent}: ") + f"{int(success.sum())}/{len(maps)} held-out {args.size} x {args.size} maps "
            f"(density {args.density:g}, seed {seed}) reached within {ratio:g} x the BFS shortest path "
            f"({100 * success.mean():.1f} %); {int(res.reached.sum())} reached at all ({mode} rollouts, "
            f"{env.observation} observation)"
        )
    emit_json(
        args,
        {
            "command": "eval",
            "agent": str(args.agent),
            "mode": "sampled" if args.sampled else "greedy",
            "size": args.size,
            "density": args.density,
            "seed": seed,
            "observation": env.observation,
            "path_ratio": ratio,
            "maps": [
                {
                    "index": i,
                    "digest": gm.digest(),
                    "t_total": int(steps[i]),
                    "reached": bool(res.reached[i]),
                    "shortest": int(shortest[i]),
                    "success": bool(success[i]),
                }
                for i, gm in enumerate(maps)
            ],
            "success": int(success.sum()),
            "reached": int(res.reached.sum()),
            "total": len(maps),
        },
    )
    return 0


def _eval_external_on_map(args: argparse.Namespace) -> int:
    """``gradband eval --agent sb3:...|py:... --map FILE`` (ours): one rollout of the agent there."""
    from gradband.agents.evaluate import rollout
    from gradband.cli.agents import load_external_agent

    if args.map is None:
        raise ConfigError(f"--agent {args.agent}: give --map FILE, or --size N --maps M for held-out random maps")
    if args.net not in (None, 0):
        raise ConfigError(f"--net {args.net}: {args.agent} is one network for all maps (leave --net out)")
    from gradband.agents.generalist import is_generalist_dir

    if is_generalist_dir(args.agent):  # a generalist checkpoint states its own settings
        from gradband.agents.generalist import load_generalist
        from gradband.cli.agents import AgentOnMap, refuse_external_options

        refuse_external_options(args)
        agent = load_generalist(args.agent).agent
        gm = _load_one_map(args, agent.env_config.connectivity)
        loaded = AgentOnMap(agent.for_size(gm.width, gm.height), agent.env_config)
    else:
        gm = _load_one_map(args, args.connectivity if args.connectivity is not None else 4)
        loaded = load_external_agent(args, gm.width, gm.height)
    seed = args.seed if args.seed is not None else 0
    res = rollout(loaded.model, [gm], loaded.env_config, greedy=not args.sampled, seed=seed, max_steps=args.max_steps)
    x, y = (int(v) for v in res.final_position[0])
    shortest = gm.shortest_path_length(loaded.env_config.connectivity)
    mode = f"sampled, seed {seed}" if args.sampled else "greedy"
    with human_output(args):
        print(
            terminal(
                f"{args.map}: T_total {int(res.total_time[0])}, final position ({x}, {y}), destination {gm.goal}, "
                f"reached {'yes' if res.reached[0] else 'no'}, shortest {shortest} ({mode} rollout of {args.agent})"
            )
        )
    emit_json(
        args,
        {
            "command": "eval",
            "agent": str(args.agent),
            "mode": "sampled" if args.sampled else "greedy",
            "seed": seed if args.sampled else None,
            "maps": [
                {
                    "net": 0,
                    "name": gm.name,
                    "digest": gm.digest(),
                    "t_total": int(res.total_time[0]),
                    "final_position": [x, y],
                    "destination": list(gm.goal),
                    "reached": bool(res.reached[0]),
                    "shortest": shortest,
                }
            ],
            "reached": int(res.reached[0]),
            "total": 1,
        },
    )
    return 0


def cmd_eval(args: argparse.Namespace) -> int:
    """``gradband eval``: roll a trained agent out; print T_total, final position, reached."""
    if args.max_steps is not None and args.max_steps < 1:
        raise ConfigError(f"--max-steps must be at least 1, got {args.max_steps}")
    if args.size is not None:
        return _eval_held_out(args)
    if args.seed is not None and not args.sampled:
        raise ConfigError("--seed applies to --sampled rollouts only (or, with --size, to the held-out maps)")
    from gradband.agents.checkpoint import load_checkpoint
    from gradband.agents.generalist import is_generalist_dir
    from gradband.cli.agents import is_external, refuse_external_options

    if is_external(args.agent) or is_generalist_dir(args.agent):
        return _eval_external_on_map(args)
    refuse_external_options(args)

    ckpt = load_checkpoint(args.agent)
    n = ckpt.model.n_models
    if args.net is not None and not 0 <= args.net < n:
        raise ConfigError(f"--net must be in 0..{n - 1} (the agent holds {n} network(s)), got {args.net}")
    if args.map is None:
        if any(v is not None for v in (args.start, args.goal, args.scen, args.endpoints)):
            raise ConfigError("--start, --goal, --scen and --endpoints apply to --map FILE only")
        if args.net is not None:
            maps, nets = [ckpt.maps[args.net]], [args.net]
        else:
            maps, nets = list(ckpt.maps), list(range(n))
    else:
        gm = _load_one_map(args, ckpt.env_config.connectivity)
        mc = ckpt.model_config
        if gm.shape != (mc.height, mc.width):
            raise ConfigError(
                f"{args.map} is {gm.width} x {gm.height}, the agent was trained on {mc.width} x {mc.height} maps"
            )
        if args.net is not None:
            net = args.net
        elif n == 1:
            net = 0
        else:
            matches = [i for i, d in enumerate(ckpt.digests) if d == gm.digest()]
            if not matches:
                raise ConfigError(
                    f"the agent holds {n} networks and {args.map} is none of their maps: choose one with --net"
                )
            net = matches[0]
        maps, nets = [gm], [net]

    from gradband.agents.evaluate import rollout

    res = rollout(
        ckpt.model,
        maps,
        ckpt.env_config,
        net=nets,
        greedy=not args.sampled,
        seed=args.seed if args.seed is not None else 0,
        max_steps=args.max_steps,
    )
    rows = []
    for b, gm in enumerate(maps):
        x, y = (int(v) for v in res.final_position[b])
        rows.append(
            [
                str(nets[b]),
                gm.name or "-",
                str(int(res.total_time[b])),
                f"({x}, {y})",
                str(gm.goal),
                "yes" if res.reached[b] else "no",
                str(gm.shortest_path_length(ckpt.env_config.connectivity)),
            ]
        )
    mode = f"sampled, seed {args.seed if args.seed is not None else 0}" if args.sampled else "greedy"
    with human_output(args):
        for line in _table(
            ["net", "map", "T_total", "final position", "destination", "reached", "shortest"],
            rows,
            [True, False, True, False, False, False, True],
        ):
            print(line)
        print(
            terminal(f"{int(res.reached.sum())}/{len(maps)} reached the destination ({mode} rollouts of {args.agent})")
        )
    conn = ckpt.env_config.connectivity
    per_map = [
        {
            "net": nets[b],
            "name": gm.name,
            "digest": gm.digest(),
            "t_total": int(res.total_time[b]),
            "final_position": [int(v) for v in res.final_position[b]],
            "destination": list(gm.goal),
            "reached": bool(res.reached[b]),
            "shortest": gm.shortest_path_length(conn),
        }
        for b, gm in enumerate(maps)
    ]
    emit_json(
        args,
        {
            "command": "eval",
            "agent": str(args.agent),
            "mode": "sampled" if args.sampled else "greedy",
            "seed": (args.seed if args.seed is not None else 0) if args.sampled else None,
            "maps": per_map,
            "reached": int(res.reached.sum()),
            "total": len(maps),
        },
    )
    return 0


# ---------------------------------------------------------------------------------------------
# Registration
# ---------------------------------------------------------------------------------------------
def register(subparsers: Subparsers) -> None:
    """Register ``gradband train`` and ``gradband eval``."""
    train = subparsers.add_parser(
        "train",
        help="train clean agents (one per map) until well trained or out of budget",
        description="Train one actor-critic agent per map with the batched A2C trainer: one map "
        "(--map FILE) or K random maps of one size (--size N --maps K). Stops when every map is "
        "well trained (greedy path within 1.25 x the BFS shortest path) or a budget ends; writes "
        "the checkpoint, the maps (OUT/maps/) and a per-map report. Exit status 0 even when some "
        "maps are not well trained (the summary says which).",
    )
    src = train.add_argument_group("maps (give --map or --size)")
    src.add_argument("--map", default=None, metavar="FILE", help="train on this map (.txt, .json, .npz, .map)")
    src.add_argument("--size", type=int, default=None, metavar="N", help="train on random N x N maps")
    src.add_argument(
        "--maps", type=int, default=None, metavar="K", help=with_default("number of random maps", DEFAULT_MAPS)
    )
    src.add_argument(
        "--density",
        type=float,
        default=None,
        metavar="P",
        help=with_default("obstacle probability of the random maps", DEFAULT_DENSITY),
    )
    add_field_option(train, TrainConfig, "seed", "--seed", help="seed of the random maps and of the training")
    train.add_argument("--out", required=True, metavar="DIR", help="checkpoint directory to write")
    env = train.add_argument_group("environment and network")
    add_field_option(
        env,
        EnvConfig,
        "observation",
        "--observation",
        help="observation preset: position plus blocked-direction flags, or position only",
    )
    add_field_option(
        env,
        EnvConfig,
        "collision",
        "--collision",
        help="a move into an obstacle: stay in place with a penalty, or end the episode",
    )
    add_field_option(env, EnvConfig, "connectivity", "--connectivity", help="number of moves")
    env.add_argument(
        "--generalist",
        action="store_true",
        help="train one network for all maps instead (ours): PPO over fresh random --size N maps on the local "
        "view, until its validation success reaches GeneralistConfig.target_success or the budget ends "
        "(--max-seconds left out: GeneralistConfig's); evaluate it with 'gradband eval --agent OUT --size N'",
    )
    add_field_option(
        env,
        EnvConfig,
        "view_radius",
        "--view-radius",
        metavar="R",
        help="radius of the generalist's (2R+1) x (2R+1) local window (with --generalist)",
    )
    encodings = ", ".join(field_choices(ModelConfig, "encoding") or ())
    add_field_option(
        env,
        ModelConfig,
        "encoding",
        "--encoding",
        choices=None,  # a bad name is ModelConfig's one-line error; the help lists the names
        metavar="NAME",
        help=f"position encoding of the network (gradband.agents.models): {encodings}",
    )
    add_field_option(env, ModelConfig, "hidden", "--hidden", metavar="H", help="hidden layer width")
    budget = train.add_argument_group("budget and output")
    add_field_option(
        budget,
        TrainConfig,
        "max_seconds",
        "--max-seconds",
        unset="none",
        metavar="S",
        help="wall-time budget in seconds",
    )
    add_field_option(budget, TrainConfig, "max_updates", "--max-updates", metavar="U", help="budget in updates")
    add_tensorboard_option(
        budget,
        "every progress record (losses/*, charts/*: episodic_return, episodic_length, solved_share, ...)",
    )
    add_field_option(
        budget,
        TrainConfig,
        "log_every",
        "--log-every",
        metavar="U",
        help="updates between two progress records (bar, TensorBoard; ours)",
    )
    add_quiet_option(budget, help="no progress bar")
    add_force_option(budget, "a checkpoint and its maps/")
    add_json_option(budget, "the training report")
    _map_options(train, "trained on")
    train.set_defaults(func=cmd_train)

    ev = subparsers.add_parser(
        "eval",
        help="roll a trained agent out and report T_total, final position, reached",
        description="Roll the agent of a checkpoint out (greedy, or sampled with --sampled) on "
        "each of its maps, or on --map FILE, and print per map T_total (steps until the "
        "destination or T_max), the final position and whether the destination was reached.",
    )
    ev.add_argument(
        "--agent",
        required=True,
        metavar="AGENT",
        help="a checkpoint directory (from gradband train), sb3:PATH.zip or py:package.module:factory (ours)",
    )
    ev.add_argument("--map", default=None, metavar="FILE", help="evaluate on this map instead of the agent's own")
    held = ev.add_argument_group("held-out random maps (ours): --size N --maps M --seed S")
    held.add_argument(
        "--size",
        type=int,
        default=None,
        metavar="N",
        help="evaluate on random N x N maps: success = reached within 1.25 x the BFS shortest path",
    )
    add_option(held, "--maps", type=int, default=256, metavar="M", help="held-out maps (maps 0..M-1 of the stream)")
    add_option(held, "--density", type=float, default=0.1, metavar="D", help="obstacle density of the held-out maps")
    add_external_agent_options(ev, " (eval)")
    ev.add_argument(
        "--net",
        type=int,
        default=None,
        metavar="I",
        help=with_default("network of the checkpoint to use", "the one trained on the map"),
    )
    ev.add_argument("--sampled", action="store_true", help="sample actions from the policy instead of argmax")
    ev.add_argument(
        "--seed",
        type=seed_type,
        default=None,
        help=with_default("seed of the sampled rollouts (with --size: also of the held-out maps)", 0),
    )
    ev.add_argument(
        "--max-steps",
        type=int,
        default=None,
        metavar="T",
        help=with_default("step limit", "the environment's T_max"),
    )
    add_json_option(ev, "the rollouts per map")
    add_quiet_option(ev, help="nothing on stderr but errors (eval shows no progress bar)")
    _map_options(ev, "evaluated on")
    ev.set_defaults(func=cmd_eval)


__all__ = ["build_report", "cmd_eval", "cmd_train", "cmd_train_generalist", "register", "report_lines", "summary_line"]
