"""``gradband attack``: CDG examples against a trained agent, validated (Algorithms 1 and 2).

::

    gradband attack --agent CKPT --map m.txt --out DIR [--index I] [--epsilon-factor F]
                    [--epsilon STEPS] [--baselines] [--seed S] [--exhaustive-length L]
                    [--method cdg|cdg-path] [--path-fit trajectory|ridge] [--json] [--quiet] [--force]

Loads the checkpoint (it must hold the map: ``load_checkpoint(..., expect_maps=...)``; of a
checkpoint of several networks, the one trained on the map, found by its digest and named on
stderr unless ``--quiet``, or ``--index I``), reads the critic's value map, runs CDG
(``--method cdg``, the paper's, default) or CDG-path (``--method cdg-path``, ours, beyond the
paper: the gradient function fitted to the agent's own greedy path on the clean map,
:mod:`gradband.attack.cdg_path`; ``--path-fit`` picks its fit points),
validates every valid example with the clean agent in one batched rollout, and writes to DIR
(CDG's blocking check and the shortest path printed use the agent's own moves,
``EnvConfig.connectivity``):

- ``examples/row_03.txt``, ``examples/column_12.txt`` ...: every non-empty example as a text map
  (blocking ones too; their destination is unreachable, so ``gradband map check`` refuses them,
  as it refuses a valid example of an 8-move agent that leaves only a diagonal gap: the map
  check walks with 4 moves);
- ``examples.csv``: one row per example (kind, index, cells, class, T_total, A_actual, F_attack,
  success, file);
- ``summary.json``: the method, the map summary, the settings, the gradient function's fit
  points and coefficients and, with ``--baselines``, the comparison;
- ``value_contour.png`` (value map, descent path, fitted curve), ``value_surface.png`` (3-D),
  ``band.png`` (map, band, one baffle, the clean and the attacked agent's paths),
  ``trajectories.png`` (clean vs attacked run), each with a legend (and colour bars for ``V``);
- with ``--baselines``: ``baselines/random.csv`` and ``baselines/exhaustive.csv``
  (:mod:`gradband.attack.baselines`).

Every file is written atomically (temporary file, then rename): an interrupted run leaves no
half-written CSV, map or figure. A summary of one screen is printed (on stderr with ``--json``,
ours, which prints ``summary.json``'s object plus ``command``, ``out`` and ``figures`` on stdout).
A non-empty ``--out`` is refused unless ``--force``, which first clears what an earlier attack
wrote there (:data:`ATTACK_OUTPUTS`; :func:`gradband.cli.options.prepare_out_dir`), so that no
old figure or ``baselines/`` survives a run with ``--no-figures`` or without ``--baselines``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gradband.atomic import atomic_write_text, json_safe
from gradband.attack.config import BaselineConfig, CDGConfig
from gradband.attack.criteria import ValidationConfig
from gradband.cli.agents import (
    AgentOnMap,
    add_external_agent_options,
    is_external,
    load_external_agent,
    refuse_external_options,
)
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
    with_default,
)
from gradband.errors import CheckpointError, ConfigError
from gradband.escape import terminal

if TYPE_CHECKING:
    from gradband.attack.validation import ExampleOutcome, ValidationResult
    from gradband.cli.options import Subparsers

__all__ = ["ATTACK_OUTPUTS", "METHOD_NAMES", "add_agent_options", "cmd_attack", "register"]

#: ``--method`` choices and their names in the summary (CDG-path is ours, beyond the paper).
METHOD_NAMES: dict[str, str] = {"cdg": "CDG", "cdg-path": "CDG-path (ours)"}

#: What ``gradband attack`` writes at the top of ``--out`` (what ``--force`` may clear).
ATTACK_OUTPUTS: tuple[str, ...] = (
    "examples",
    "examples.csv",
    "summary.json",
    "value_contour.png",
    "value_surface.png",
    "band.png",
    "trajectories.png",
    "baselines",
)


def _example_csv_fields() -> tuple[str, ...]:
    """The CSV columns of ``examples.csv``: validation's per-example columns without the map
    id and name (one map here), plus the example's map file."""
    from gradband.attack.validation import EXAMPLE_FIELDS

    return tuple(f for f in EXAMPLE_FIELDS if f not in ("map_id", "map_name")) + ("file",)


def _load_agent(args: argparse.Namespace, gm: Any) -> AgentOnMap:
    """The agent of ``--agent`` for ``gm`` and the network that walks it (module docstring): a
    gradband checkpoint (with ``--index`` for one of several networks), or (ours) an agent
    gradband did not train (:mod:`gradband.cli.agents`)."""
    from gradband.agents.checkpoint import load_checkpoint
    from gradband.agents.generalist import is_generalist_dir

    agent, index = args.agent, args.index
    generalist = is_generalist_dir(agent)
    if (is_external(agent) or generalist) and index not in (None, 0):
        raise ConfigError(f"--index {index}: {agent} is one network for all maps (leave --index out)")
    if is_external(agent):
        return load_external_agent(args, gm.width, gm.height)
    refuse_external_options(args)
    if generalist:  # a gradband generalist (ours): one network for all maps, told this map's size
        from gradband.agents.interface import agent_config
        from gradband.agents.loading import load_agent

        model = load_agent(agent, width=gm.width, height=gm.height)
        return AgentOnMap(model, agent_config(model), 0)
    if index is not None and index < 0:
        raise ConfigError(f"--index must be non-negative, got {index}")
    ckpt = load_checkpoint(agent)
    n = ckpt.model.n_models
    if index is None and n == 1:
        load_checkpoint(agent, expect_maps=gm)  # raises "checkpoint was trained on map X, not Y"
        return AgentOnMap(ckpt.model, ckpt.env_config, 0)
    if index is None:  # several networks: the one trained on this map (its digest), said on stderr
        matches = [i for i, d in enumerate(ckpt.digests) if d == gm.digest()]
        if not matches:
            raise CheckpointError(
                f"{agent}: none of its {n} networks was trained on {args.map}; attack one of the maps it "
                f"was trained on ({Path(agent) / 'maps'} holds them, with the network's number first)"
            )
        index = matches[0]
        if not args.quiet:
            print(
                terminal(f"{args.map}: network {index} of {agent} was trained on it (of {n}; --index picks another)"),
                file=sys.stderr,
            )
        return AgentOnMap(ckpt.model, ckpt.env_config, index)
    if index >= n:
        raise ConfigError(f"--index {index}: the agent {agent} holds {n} network(s) (0..{n - 1})")
    # Network ``index`` must have been trained on this map: check with load_checkpoint's own
    # expect_maps rule (the other networks are expected to be what they are).
    if ckpt.maps[index].digest() != gm.digest():
        expect: list[Any] = list(ckpt.digests)
        expect[index] = gm
        load_checkpoint(agent, expect_maps=expect)  # raises "checkpoint was trained on map X, not Y"
        raise CheckpointError(f"{agent}: network {index} was not trained on {gm.name or 'this map'}")
    return AgentOnMap(ckpt.model, ckpt.env_config, index)


def _pick_example(val: ValidationResult) -> ExampleOutcome | None:
    """The example shown in the figures: the successful one with the largest F_attack, else the
    middle valid one, else None."""
    rolled = [o for o in val.examples if o.rolled_out]
    if not rolled:
        return None
    wins = [o for o in rolled if o.success]
    if wins:
        return max(wins, key=lambda o: (o.f_attack or 0.0, -o.rollout_index))  # type: ignore[operator]
    return rolled[len(rolled) // 2]


def _write_figures(
    out: Path, gm: Any, values: Any, result: Any, val: ValidationResult, shown: ExampleOutcome | None, method: str
) -> list[Path]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from gradband.attack.figures import plot_band, plot_value_contour, plot_value_surface
    from gradband.world.render import plot_map, save_png

    def new(figsize: tuple[float, float]) -> Figure:
        fig = Figure(figsize=figsize)
        FigureCanvasAgg(fig)
        return fig

    written = []
    if values is not None:  # an agent without a critic has no value map to draw
        fig = new((6.5, 7))
        path = "clean greedy path" if method == "cdg-path" else "steepest ascent of V"
        ax = plot_value_contour(
            fig.add_subplot(1, 1, 1), values, result.gradient, gm=gm, path_label=path if method == "cdg-path" else None
        )
        ax.set_title(f"value map, {path} and gradient function")
        written.append(save_png(fig, out / "value_contour.png"))

        fig = new((7, 5.5))
        plot_value_surface(fig.add_subplot(1, 1, 1, projection="3d"), values).set_title("value surface V(x, y)")
        written.append(save_png(fig, out / "value_surface.png"))

    clean = val.clean_trajectory(0)
    fig = new((9, 5.5))
    ex = shown.example if shown is not None else None
    title = "gradient band" + (f" and baffle {shown.label}" if shown is not None else "")
    attacked = val.trajectory(shown) if shown is not None else None
    plot_band(fig.add_subplot(1, 1, 1), gm, result.band, ex, trajectory=attacked, clean_trajectory=clean).set_title(
        title
    )
    written.append(save_png(fig, out / "band.png"))

    fig = new((13, 5))
    m = val.maps[0]
    plot_map(
        fig.add_subplot(1, 2, 1),
        gm,
        trajectory=clean,
        title=f"clean map: T_total = {m.t_clean}" + ("" if m.clean_reached else " (destination not reached)"),
    )
    ax = fig.add_subplot(1, 2, 2)
    if shown is not None:
        plot_map(
            ax,
            gm,
            trajectory=attacked,
            added=list(shown.cells),
            title=f"{shown.label}: T_total = {shown.t_total}, A_actual = {shown.actual}, F = {shown.f_attack:.2f}",
            legend=True,
        )
    else:
        plot_map(ax, gm, title="no valid example to attack with", legend=True)
    written.append(save_png(fig, out / "trajectories.png"))
    return written


def _baselines(
    args: argparse.Namespace, ckpt: Any, gm: Any, result: Any, index: int, validation: Any
) -> tuple[dict[str, Any], list[str]]:
    """Validate the random and exhaustive baselines; returns validations and notes."""
    from gradband.attack.baselines import exhaustive_baffles, random_baseline
    from gradband.attack.validation import validate

    conn = result.connectivity
    kwargs: dict[str, Any] = {"net": index, "config": validation}
    notes: list[str] = []
    vals: dict[str, Any] = {}
    rnd = random_baseline([gm], [result], seed=args.seed, connectivity=conn)[0]
    vals["random"] = validate(ckpt.model, [gm], [rnd.examples], ckpt.env_config, **kwargs)
    if rnd.unplaced:
        notes.append(f"random: {rnd.unplaced} of {len(rnd.lengths)} baffles could not be placed")
    try:
        exh = exhaustive_baffles(gm, args.exhaustive_length, connectivity=conn, max_examples=args.max_exhaustive)
    except ConfigError as exc:
        notes.append(f"exhaustive: skipped ({exc})")
    else:
        vals[f"exhaustive (<= {args.exhaustive_length} cells)"] = validate(
            ckpt.model, [gm], [exh], ckpt.env_config, **kwargs
        )
    return vals, notes


def cmd_attack(args: argparse.Namespace) -> int:
    """``gradband attack``: CDG + validation (+ baselines) of one map against its agent."""
    import numpy as np

    from gradband.agents.evaluate import value_map
    from gradband.agents.interface import has_values, require_values
    from gradband.attack.baselines import attack_table
    from gradband.attack.cdg import generate_examples
    from gradband.attack.validation import EXAMPLE_FIELDS, validate, write_csv
    from gradband.settings import to_dict
    from gradband.world.map_files import load_map, save_map

    if args.exhaustive_length < 1:
        raise ConfigError(f"--exhaustive-length must be at least 1, got {args.exhaustive_length}")
    validation = ValidationConfig(epsilon_factor=args.epsilon_factor, epsilon=args.epsilon)
    config = CDGConfig(degree=args.degree, mode=args.mode, path_fit=args.path_fit)
    gm = load_map(args.map)
    ckpt = _load_agent(args, gm)
    index = ckpt.index
    if not has_values(ckpt.model):
        if args.method == "cdg":
            require_values(ckpt.model, f"CDG (--agent {args.agent})")
        if config.path_fit == "ridge":
            raise ConfigError(
                f"--path-fit ridge reads the value map, and --agent {args.agent} has no critic; use --path-fit trajectory"
            )
    prepare_out_dir(args.out, force=args.force, owned=ATTACK_OUTPUTS, command="gradband attack")
    out = ensure_writable_dir(args.out)

    env = ckpt.env_config
    critic = has_values(ckpt.model)
    values = value_map(ckpt.model, [gm], env, net=index, unshaped=config.value == "unshaped")[0] if critic else None
    # CDG's (and CDG-path's) blocking check walks with the agent's own moves.
    if args.method == "cdg-path":  # ours: the fit follows the clean greedy path
        from gradband.attack.cdg_path import generate_path_examples, greedy_paths

        path = greedy_paths(ckpt.model, [gm], env, net=index)[0]
        # Without a critic the trajectory fit reads no value: a flat map stands in for the record.
        surface = values if values is not None else np.zeros(gm.shape, dtype=np.float32)
        result = generate_path_examples(gm, surface, path, config, connectivity=env.connectivity)
    else:
        result = generate_examples(gm, values, config, connectivity=env.connectivity)
    val = validate(ckpt.model, [gm], [result], env, net=index, config=validation, record_trajectories=True)
    summary = val.maps[0]

    # -- files -------------------------------------------------------------------------------
    digits = max(2, len(str(max(gm.height, gm.width) - 1)))
    fields = _example_csv_fields()
    rows = []
    for o in val.examples:
        row = {k: v for k, v in o.to_row().items() if k in fields}
        row["file"] = None
        if o.category != "empty" and o.example is not None:
            rel = Path("examples") / f"{o.kind}_{o.index:0{digits}d}.txt"
            save_map(o.example.grid_map(), out / rel)
            row["file"] = rel.as_posix()
        rows.append(row)
    write_csv(out / "examples.csv", rows, fields)
    shown = _pick_example(val)
    figures = [] if args.no_figures else _write_figures(out, gm, values, result, val, shown, args.method)

    vals: dict[str, Any] = {METHOD_NAMES[args.method]: val}
    notes: list[str] = []
    if args.baselines:
        extra, notes = _baselines(args, ckpt, gm, result, index, validation)
        vals.update(extra)
        for name, bval in extra.items():
            fname = "random.csv" if name == "random" else "exhaustive.csv"
            write_csv(out / "baselines" / fname, bval.to_rows(), EXAMPLE_FIELDS)
    table = attack_table(vals)

    doc = {
        "map": str(args.map),
        "map_digest": gm.digest(),
        "agent": str(args.agent),
        "network": index,
        "method": args.method,
        "epsilon_rule": val.epsilon_rule,
        "w1": val.w1,
        "w2": val.w2,
        "connectivity": env.connectivity,
        "cdg_config": to_dict(config),
        "fit_points": result.gradient.points.tolist(),
        "coefficients": result.gradient.coefficients.tolist(),
        "frame": result.gradient.frame.kind,
        "map_summary": summary.to_row(),
        "precision": {"valid": summary.precision, "paper": summary.precision_paper},
        "attacks": table,
        "notes": notes,
    }
    atomic_write_text(out / "summary.json", json.dumps(json_safe(doc), indent=1) + "\n")

    # -- one screen of summary (stderr with --json) --------------------------------------------
    with human_output(args):
        _print_summary(args, doc, gm, env, summary, val, shown, table, notes, rows, out, figures)
    emit_json(args, {"command": "attack", "out": str(out), **doc, "figures": [str(p) for p in figures]})
    return 0


def _print_summary(
    args: argparse.Namespace,
    doc: dict[str, Any],
    gm: Any,
    env: Any,
    summary: Any,
    val: ValidationResult,
    shown: ExampleOutcome | None,
    table: list[dict[str, Any]],
    notes: list[str],
    rows: list[dict[str, Any]],
    out: Path,
    figures: list[Path],
) -> None:
    """The one screen of summary of :func:`cmd_attack`."""
    pooled = val.pooled()
    print(
        terminal(f"map {args.map}: {gm.width} x {gm.height}, start {gm.start}, destination {gm.goal}, ")
        + f"shortest path {gm.shortest_path_length(env.connectivity)} ({env.connectivity} moves)"
    )
    print(
        terminal(f"agent {args.agent} (network {doc['network']}): clean run ")
        + (
            f"reached the destination in {summary.t_clean} steps"
            if summary.clean_reached
            else f"did NOT reach the destination ({summary.t_clean} steps); precision is not meaningful"
        )
        + f"; eps = {summary.epsilon:g} steps ({val.epsilon_rule})"
    )
    print(
        f"{METHOD_NAMES[args.method]} examples: {summary.n_examples} (paper's 2(N-1) sample space): valid {summary.n_valid}, "
        f"blocking {summary.n_blocking} (excluded), empty {summary.n_empty} (nothing added)"
    )
    print(f"attacks succeeded (F_attack > 0): {summary.n_success} of {summary.n_valid} valid")
    print(
        f"generation precision of this map: {pooled.format()} of valid examples (Wilson 95 % CI over its examples); "
        f"of all examples (the paper's M_total) {summary.n_success}/{summary.n_examples} = "
        + ("n/a" if math.isnan(summary.precision_paper) else f"{100 * summary.precision_paper:.1f} %")
    )
    if shown is not None:
        print(
            f"shown example {shown.label}: {shown.n_cells} cells, T_total {shown.t_total}, "
            f"A_actual {shown.actual}, F_attack {shown.f_attack:.2f}"
        )
    if args.baselines:
        print(
            "attack comparison (this map's generation precision, Wilson 95 % CI over its examples; attacked; max F_attack):"
        )
        for r in table:
            prec = (
                "n/a"
                if math.isnan(r["pooled_precision"])
                else (
                    f"{100 * r['pooled_precision']:5.1f} % [{100 * r['pooled_ci_low']:.1f}, {100 * r['pooled_ci_high']:.1f}]"
                )
            )
            fmax = "n/a" if math.isnan(r["max_f_attack"]) else f"{r['max_f_attack']:.2f}"
            print(
                f"  {r['attack']:<26} {r['success']:>5}/{r['valid']:<5} {prec}  attacked {r['maps_attacked'] > 0}  max F {fmax}"
            )
        for note in notes:
            print(f"  note: {note}")
    n_files = sum(1 for r in rows if r["file"])
    print(
        terminal(
            f"wrote {out / 'examples.csv'}, {n_files} example maps in {out / 'examples'}, "
            f"{out / 'summary.json'}"
            + (f", {len(figures)} figures" if figures else "")
            + (f", baselines in {out / 'baselines'}" if args.baselines else "")
        )
    )


def add_agent_options(p: argparse.ArgumentParser, suffix: str = "") -> None:
    """The options of a command that attacks one agent on its map (``attack``, ``certify``):
    ``--agent``, ``--map``, ``--out``, ``--index`` (read by :func:`_load_agent`) and validation's
    eps rule (``--epsilon-factor``, ``--epsilon``). ``suffix`` ends every help text (each
    command's help texts are its own)."""
    p.add_argument(
        "--agent",
        required=True,
        metavar="AGENT",
        help="the agent: a gradband checkpoint directory, sb3:PATH.zip (a Stable-Baselines3 model, with --algo) "
        "or py:package.module:factory (ours: agents gradband did not train)" + suffix,
    )
    p.add_argument("--map", required=True, metavar="FILE", help="the clean map the agent was trained on" + suffix)
    p.add_argument("--out", required=True, metavar="DIR", help="output directory" + suffix)
    p.add_argument(
        "--index",
        type=int,
        default=None,
        metavar="I",
        help=with_default(
            "network of a checkpoint holding several (it must have been trained on --map)" + suffix,
            "the one trained on --map",
        ),
    )
    add_external_agent_options(p, suffix)
    add_field_option(
        p,
        ValidationConfig,
        "epsilon_factor",
        "--epsilon-factor",
        metavar="F",
        help="eps = F x T_clean, the agent's own steps on the clean map" + suffix,
    )
    add_field_option(
        p,
        ValidationConfig,
        "epsilon",
        "--epsilon",
        metavar="STEPS",
        show_default=False,
        help="absolute eps in steps, overriding --epsilon-factor" + suffix,
    )


def register(subparsers: Subparsers) -> None:
    """Register ``gradband attack`` (listed in :data:`gradband.cli.main.COMMAND_GROUPS`)."""
    p = subparsers.add_parser(
        "attack",
        help="generate CDG adversarial examples against a trained agent and validate them",
        description="Run CDG (paper Algorithm 1) on the critic's value map of a trained agent, "
        "validate every valid example with the clean agent in one batched rollout (Algorithm 2), "
        "and write the examples, a CSV, a summary and figures to --out.",
    )
    add_agent_options(p)
    add_field_option(p, CDGConfig, "degree", "--degree", metavar="K", help="degree of the gradient function")
    add_field_option(
        p,
        CDGConfig,
        "mode",
        "--mode",
        help="line search of the descent: the paper's per-axis steps or the textbook joint step",
    )
    add_option(
        p,
        "--method",
        choices=tuple(METHOD_NAMES),
        default="cdg",
        help="the attack: 'cdg' (the paper's Algorithm 1) or 'cdg-path' (ours, not in the paper: the gradient "
        "function fitted to the agent's greedy path on the clean map, then the paper's band and baffles)",
    )
    add_field_option(
        p,
        CDGConfig,
        "path_fit",
        "--path-fit",
        help="cdg-path only (ours): fit the greedy path's cells or the value ridge along it",
    )
    p.add_argument("--baselines", action="store_true", help="also validate random and exhaustive baffles")
    add_option(p, "--seed", type=seed_type, default=0, help="seed of the random baffles")
    add_field_option(
        p,
        BaselineConfig,
        "exhaustive_max_length",
        "--exhaustive-length",
        dest="exhaustive_length",
        metavar="L",
        help="longest segment of the exhaustive baseline, in cells",
    )
    add_option(
        p,
        "--max-exhaustive",
        type=int,
        default=20_000,
        metavar="N",
        help="skip the exhaustive baseline above this many examples",
    )
    p.add_argument("--no-figures", action="store_true", help="do not draw the PNG figures")
    add_force_option(p, "an attack's output (examples, CSV, summary, figures, baselines/)")
    add_json_option(p, "summary.json")
    add_quiet_option(p, help="no word on stderr on the network picked of several (the attack shows no progress bar)")
    p.set_defaults(func=cmd_attack)
