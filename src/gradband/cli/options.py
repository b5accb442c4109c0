"""Pieces every command group uses: the parser types, options made from settings fields, the
``(default: X)`` of a help text and the check of an output directory.

The one rule of every command's flags (``tests/test_cli_conventions.py`` walks every command's
parser and lists each exception with its reason):

- ``--out DIR``: a command that writes an output directory refuses a non-empty one unless
  ``--force``, which clears it first, and only when it holds nothing but what the command writes
  (:func:`add_force_option`, :func:`prepare_out_dir`; :func:`check_out_dir` where the command
  builds the new directory aside, :func:`staged_dir`, so that an error leaves the old one). Run
  directories are the exception: ``sweep`` and ``sensitivity`` continue one with ``--resume``
  (``demo`` always does) and never clear hours of results;
- ``--quiet`` on every command: no progress bars and no human chatter on stderr (which network
  was picked, what is about to run); what it prints on stdout, its warnings (jobs failed) and its
  errors stay (:func:`add_quiet_option`);
- ``--json`` on every command that prints a summary: exactly one JSON object on stdout, the
  summary, and the human text on stderr (:func:`add_json_option`, :func:`human_output`,
  :func:`emit_json`);
- a seed is :func:`seed_type`, a list of seeds (``sweep --seeds 0,1``) :func:`seed_list_type`,
  the same rule for each.

This module sits below every command module and :mod:`gradband.cli.main` (it imports none of
them), and imports nothing heavy: building the parser stays cheap.

- :func:`add_field_option`: an option that mirrors a field of a settings dataclass takes the
  field's default, type and choices (:func:`gradband.settings.field_default`,
  :func:`gradband.settings.field_choices`), and its help says the default once;
- :func:`with_default`: the one place that writes ``(default: X)``; :func:`add_option` adds an
  option with its default said so;
- :func:`ensure_writable_dir`: prove that an output directory can be created and written, before
  any work starts;
- :func:`add_quiet_option`: the one quiet flag, ``--quiet`` (``--no-progress``: its hidden,
  deprecated alias, kept for one release);
- :func:`seed_type`, :func:`seed_list_type`: the one seed rule, for one seed and for a list;
- :func:`add_json_option`, :func:`human_output`, :func:`emit_json`: ``--json`` (ours, not the
  paper's): exactly one JSON object on stdout, the command's summary; its human text goes to
  stderr;
- :func:`add_tensorboard_option`, :func:`check_tensorboard`: ``--tensorboard DIR`` (ours);
- :func:`add_force_option`, :func:`prepare_out_dir`: a non-empty ``--out`` is refused unless
  ``--force``, which clears it first (only entries the command itself writes; symbolic links are
  removed, never followed); :func:`check_out_dir` checks the same without clearing, for a
  command that builds its output in :func:`staged_dir` and swaps it in at the end.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import shutil
import sys
import tempfile
import typing
from collections.abc import Collection, Iterator, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from gradband.atomic import json_safe
from gradband.errors import ConfigError
from gradband.settings import NONE, field_choices, field_default, type_hints

if TYPE_CHECKING:
    Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]

__all__ = [
    "FIELD_ATTRIBUTE",
    "Parser",
    "MAX_DEFEND_CELLS",
    "MAX_DEFEND_MAPS",
    "MAX_RANDOM_CELLS",
    "add_field_option",
    "add_force_option",
    "add_json_option",
    "add_option",
    "add_quiet_option",
    "add_tensorboard_option",
    "check_out_dir",
    "check_random_maps",
    "check_tensorboard",
    "emit_json",
    "ensure_writable_dir",
    "held_out_counts",
    "is_seed_option",
    "human_output",
    "prepare_out_dir",
    "seed_list_type",
    "seed_type",
    "staged_dir",
    "with_default",
]

#: The attribute :func:`add_field_option` sets on the argparse action it makes:
#: ``(dataclass, field name)``.
FIELD_ATTRIBUTE = "settings_field"


def _shown(value: Any) -> str:
    """A default value as a user types it."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, (tuple, list)):
        return " ".join(_shown(v) for v in value)
    return str(value)


def with_default(text: str, default: Any) -> str:
    """``text (default: X)``: the one place a help text states its default (a string is shown as
    it is, so it can describe a default, e.g. ``"the agent's own"``)."""
    return f"{text} (default: {_shown(default)})"


def add_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, *flags: str, default: Any, help: str, **kwargs: Any
) -> argparse.Action:
    """``parser.add_argument(*flags, default=default, ...)`` with ``(default: X)`` in its help."""
    return parser.add_argument(*flags, default=default, help=with_default(help, default), **kwargs)


class Parser(argparse.ArgumentParser):
    """The parser class of every command: a usage error is ONE line on stderr, like every other
    error of the command line, ``gradband train: error: argument --seed: must be ... (see
    gradband train --help)``, exit status 2 (argparse prints the whole usage first)."""

    def error(self, message: str) -> typing.NoReturn:
        from gradband.escape import terminal

        line = " ".join(f"{self.prog.split()[0]}: error: {message} (see {self.prog} --help)".split())
        self.exit(2, terminal(line) + "\n")


def seed_type(text: str) -> int:
    """The argparse ``type`` of every seed option (``--seed``, ``--map-seed``): the one seed rule
    of :data:`gradband.limits.MAX_SEED`, an integer in 0..2**63 - 1 written in ASCII digits (no
    sign, no ``_``, no other script's digits), refused at parse time."""
    from gradband.limits import MAX_SEED

    if not (text.isascii() and text.isdigit()) or len(text) > len(str(MAX_SEED)) or int(text) > MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in 0..{MAX_SEED} (2**63 - 1), got {text!r}")
    return int(text)


def seed_list_type(text: str) -> list[int]:
    """The argparse ``type`` of a list of seeds (``sweep --seeds 0,1,2``): comma-separated, each
    by :func:`seed_type`'s rule, refused at parse time."""
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or any(not t for t in items):
        raise argparse.ArgumentTypeError(f"expected comma-separated seeds, e.g. 0,1,2, got {text!r}")
    try:
        return [seed_type(t) for t in items]
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"each seed {exc}") from None


def is_seed_option(dest: str) -> bool:
    """Whether an option's ``dest`` names a seed (it then takes :func:`seed_type`)."""
    return dest == "seed" or dest.endswith("_seed")


def _element_type(tp: Any) -> Any:
    """The argparse ``type`` for a field annotation (``X | None`` looked through)."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) is Literal:
        kinds = {type(a) for a in args}
        return kinds.pop() if len(kinds) == 1 else str
    if args and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        return _element_type(inner[0]) if len(inner) == 1 else str
    return tp


def add_field_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    name: str,
    *flags: str,
    help: str,
    unset: str | None = None,
    show_default: bool = True,
    **kwargs: Any,
) -> argparse.Action:
    """Add the option ``flags`` mirroring field ``name`` of the settings dataclass ``cls``.

    Default, type and choices are the field's; the help gets ``(default: X)``. A ``bool`` field
    becomes a flag that flips its default (``--no-second-round`` for ``second_round = True``;
    dest: the field name). ``unset``: the option defaults to None, meaning "not given" (the
    command decides: the field's default or a recorded value), and the help says
    ``(default: <unset>)``. ``show_default=False``: the help already describes the default.
    Other ``kwargs`` (``metavar``, ``dest``, ...) go to ``add_argument``.
    """
    if not dataclasses.is_dataclass(cls) or name not in {f.name for f in dataclasses.fields(cls)}:
        raise ConfigError(f"{getattr(cls, '__name__', cls)} has no field {name!r}")
    tp = type_hints(cls)[name]
    default = field_default(cls, name)
    if tp is bool:
        action = parser.add_argument(
            *flags,
            action="store_false" if default else "store_true",
            dest=kwargs.pop("dest", name),
            help=help,
            **kwargs,
        )
    else:
        choices = field_choices(cls, name)
        if choices is not None:
            kwargs.setdefault("choices", choices)
        if kwargs.get("required"):
            default, shown, show_default = None, None, False
        elif unset is not None:
            default, shown = None, unset
        else:
            shown = NONE if default is None else default
        action = parser.add_argument(
            *flags,
            type=seed_type if is_seed_option(name) else _element_type(tp),
            default=default,
            help=with_default(help, shown) if show_default else help,
            **kwargs,
        )
    setattr(action, FIELD_ATTRIBUTE, (cls, name))
    return action


def ensure_writable_dir(path: str | os.PathLike[str], *, parent_too: bool = False) -> Path:
    """Check that the output directory ``path`` can be created and written, before any work
    starts: create it (with its parents), write and remove a probe file in it -- and in its
    parent when ``parent_too`` (where a checkpoint is staged before it is renamed into place) --
    then remove the directories it created, so that a command that fails later on bad input
    leaves nothing behind. Returns the path; raises :class:`~gradband.errors.ConfigError` with
    one line naming the directory."""
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory")
    created = [d for d in (out, *out.parents) if not d.exists()]
    try:
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            where = exc.filename if exc.filename is not None else out
            raise ConfigError(f"{where}: cannot create the output directory ({exc.strerror or exc})") from None
        for directory in (out, out.absolute().parent) if parent_too else (out,):
            try:
                fd, probe = tempfile.mkstemp(prefix=".gradband-probe-", dir=directory)
                os.close(fd)
                os.unlink(probe)
            except OSError as exc:
                raise ConfigError(f"{directory}: cannot write in this directory ({exc.strerror or exc})") from None
    finally:
        for directory in created:  # deepest first
            try:
                directory.rmdir()
            except OSError:
                break
    return out


# ---------------------------------------------------------------------------------------------
# --quiet
# ---------------------------------------------------------------------------------------------
def add_quiet_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, help: str = "no progress bars on stderr"
) -> None:
    """Add ``--quiet`` (dest ``quiet``), every command's one name for "no progress bars and no
    human chatter on stderr" (stdout, warnings and errors stay), and ``--no-progress``, its hidden
    alias: the name ``sweep`` and ``sensitivity`` used before, deprecated, kept for one release.
    ``help``: the command's own words (each help text is unique across the command line)."""
    parser.add_argument("--quiet", "-q", dest="quiet", action="store_true", help=help)
    parser.add_argument("--no-progress", dest="quiet", action="store_true", help=argparse.SUPPRESS)


# ---------------------------------------------------------------------------------------------
# --json
# ---------------------------------------------------------------------------------------------
def add_json_option(parser: argparse.ArgumentParser | argparse._ArgumentGroup, summary: str) -> None:
    """Add ``--json`` (dest ``json``; ours, not the paper's): the command prints exactly one
    JSON object on stdout, its ``summary`` (words for the help), and its human text on stderr.
    A command applies it with ``with human_output(args): ...`` around what it prints, then
    ``emit_json(args, summary_dict)``."""
    parser.add_argument(
        "--json",
        action="store_true",
        help=f"print {summary} as one JSON object on stdout, the human text on stderr (ours)",
    )


@contextlib.contextmanager
def human_output(args: argparse.Namespace) -> Iterator[None]:
    """With ``--json`` (``args.json``), send what the block prints on stdout to stderr instead,
    so that stdout holds nothing but the JSON object of :func:`emit_json`; without it, nothing
    changes."""
    if not getattr(args, "json", False):
        yield
        return
    with contextlib.redirect_stdout(sys.stderr):
        yield


def emit_json(args: argparse.Namespace, summary: Mapping[str, Any]) -> None:
    """With ``--json``, write ``summary`` as ONE line of strict JSON on stdout (NaN and
    infinities as null, :func:`gradband.atomic.json_safe`; paths and other objects as their
    text); without it, nothing."""
    if not getattr(args, "json", False):
        return
    text = json.dumps(json_safe(dict(summary)), allow_nan=False, default=str)
    sys.stdout.write(text + "\n")
    sys.stdout.flush()


# ---------------------------------------------------------------------------------------------
# --out and --force
# ---------------------------------------------------------------------------------------------
def add_force_option(parser: argparse.ArgumentParser | argparse._ArgumentGroup, outputs: str) -> None:
    """Add ``--force`` (dest ``force``): clear a non-empty ``--out`` first (:func:`prepare_out_dir`);
    ``outputs``: what the command writes there, for the help."""
    parser.add_argument(
        "--force",
        action="store_true",
        help=f"clear a non-empty --out first, when it holds only {outputs} (symbolic links are "
        "removed, never followed); without it a non-empty --out is refused",
    )


def _is_ours(name: str, owned: Collection[str]) -> bool:
    """Whether an entry called ``name`` is one the command writes: a listed name, or a temporary
    file or directory of an atomic write (``.<name>.*.tmp``, ``.<name>.tmp-*``)."""
    if name in owned:
        return True
    return name.startswith(".") and any(name.startswith(f".{o}.") for o in owned)


def _entries_to_clear(path: Path, *, force: bool, owned: Collection[str], command: str) -> list[os.DirEntry[str]]:
    """The entries of ``path`` that ``--force`` clears (none: absent or empty), after the checks of
    :func:`prepare_out_dir`."""
    if path.is_symlink() and path.is_dir() and force:
        raise ConfigError(f"{path}: is a symbolic link; --force does not clear a directory through a link")
    if not path.is_dir():
        return []  # absent (created later), or not a directory (ensure_writable_dir says so)
    try:
        entries = sorted(os.scandir(path), key=lambda e: e.name)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the output directory ({exc.strerror or exc})") from None
    if not entries:
        return []
    if not force:
        raise ConfigError(
            f"{path}: the output directory is not empty; give --force to clear it, or choose another --out"
        )
    foreign = [e.name for e in entries if not _is_ours(e.name, owned)]
    if foreign:
        raise ConfigError(
            f"{path}: holds {foreign[0]!r}, which {command} does not write; --force clears only a "
            f"directory of {command}'s own output (remove it yourself)"
        )
    return entries


def check_out_dir(out: str | os.PathLike[str], *, force: bool, owned: Collection[str], command: str) -> Path:
    """:func:`prepare_out_dir`'s checks without the clearing: for a command that builds its new
    output aside and swaps it in at the end (:func:`staged_dir`), so that an error leaves the old
    one as it was. Returns the path."""
    path = Path(out)
    _entries_to_clear(path, force=force, owned=owned, command=command)
    return path


def prepare_out_dir(out: str | os.PathLike[str], *, force: bool, owned: Collection[str], command: str) -> Path:
    """Refuse a non-empty output directory ``out`` unless ``force``; with ``force``, clear it.

    ``owned``: the names of the entries the command writes at the top of ``out`` (``command``,
    e.g. ``"gradband attack"``, is for the messages). ``--force`` clears a directory only when
    every entry in it is one of those (or a temporary file of an atomic write), so that it never
    deletes what the command did not write; a symbolic link is unlinked, never followed, and
    ``out`` itself must not be one. Raises :class:`~gradband.errors.ConfigError` with one line
    naming the directory. Call it after the input is checked, before the work starts. Returns
    the path."""
    path = Path(out)
    for entry in _entries_to_clear(path, force=force, owned=owned, command=command):
        target = Path(entry.path)
        try:
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(target)  # never follows the links inside
            else:
                target.unlink()
        except OSError as exc:
            raise ConfigError(f"{target}: cannot remove it to clear --out ({exc.strerror or exc})") from None
    return path


def _replace_dir(built: Path, out: Path) -> None:
    """Move the directory ``built`` (made beside ``out``) to ``out``, replacing the directory
    there, if any, as a whole: the old one is moved aside first and removed once the new one is
    in place."""
    if not out.exists():
        os.replace(built, out)
        return
    aside = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
    os.replace(out, aside / out.name)
    os.replace(built, out)
    shutil.rmtree(aside)


@contextlib.contextmanager
def staged_dir(out: Path) -> Iterator[Path]:
    """A new directory beside ``out`` to build a command's whole output in: moved to ``out``
    (replacing the directory there) when the block ends, removed when it raises, so that an error
    leaves ``out`` as it was. Check ``out`` first (:func:`check_out_dir`); a link or a file there
    is refused."""
    if out.is_symlink() or (out.exists() and not out.is_dir()):
        raise ConfigError(f"--out {out}: not a directory")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        built = Path(tempfile.mkdtemp(prefix=f".{out.name}.new-", dir=out.parent))
    except OSError as exc:
        raise ConfigError(f"--out {out}: cannot write ({exc.strerror or exc})") from None
    try:
        yield built
        _replace_dir(built, out)
    finally:
        if built.exists():
            shutil.rmtree(built)


# ---------------------------------------------------------------------------------------------
# --tensorboard
# ---------------------------------------------------------------------------------------------
def add_tensorboard_option(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup, what: str, step: str = "environment samples"
) -> None:
    """Add ``--tensorboard DIR`` (dest ``tensorboard``; ours): also log ``what`` as TensorBoard
    scalars in a new subdirectory of DIR per run (:class:`gradband.progress.ScalarLog`); the help
    says what the step axis counts (``step``)."""
    from gradband.progress import TENSORBOARD_HINT

    parser.add_argument(
        "--tensorboard",
        default=None,
        metavar="DIR",
        help=f"also log {what} as TensorBoard scalars in a new subdirectory of DIR per run, the step axis "
        f"counting {step} (ours; needs: {TENSORBOARD_HINT})",
    )


def check_tensorboard(args: argparse.Namespace) -> None:
    """Refuse ``--tensorboard`` when the tensorboard package is missing (one line, before any
    work starts)."""
    from gradband import progress

    if getattr(args, "tensorboard", None) is not None and not progress.tensorboard_available():
        raise ConfigError(f"--tensorboard needs the tensorboard package: {progress.TENSORBOARD_HINT}")


#: Most cells (maps x N^2) of the random maps ``gradband train`` and ``gradband eval`` make
#: (2^28: 1,000 maps of 500 x 500), checked before any map is made.
MAX_RANDOM_CELLS = 1 << 28
#: Most held-out maps ``gradband defend --size N --maps M`` defends (every method, certified too) (one retraining each).
MAX_DEFEND_MAPS = 4096
#: Most cells of those maps together (maps x N^2), checked before any map is made.
MAX_DEFEND_CELLS = 1 << 26


def check_random_maps(size: int, counts: Mapping[str, tuple[int, int]], *, most_maps: int, most_cells: int) -> None:
    """The one check of a request for random maps, before any is made: ``--size N`` in
    2..:data:`gradband.world.maps.MAX_SIZE`, each count ``{flag: (count, least)}`` in
    least..``most_maps``, and all the maps together at most ``most_cells`` cells (maps x N^2).
    Raises :class:`~gradband.errors.ConfigError` naming the flag."""
    from gradband.world.maps import MAX_SIZE

    if not 2 <= size <= MAX_SIZE:
        raise ConfigError(f"--size must be in 2..{MAX_SIZE}, got {size}")
    for flag, (count, least) in counts.items():
        if not least <= count <= most_maps:
            raise ConfigError(f"{flag} must be in {least}..{most_maps:,}, got {count}")
    total = sum(count for count, _ in counts.values())
    if total * size * size > most_cells:
        named = " + ".join(f"{flag} {count}" for flag, (count, _) in counts.items())
        raise ConfigError(
            f"{named} at --size {size}: {total * size * size:,} cells, more than the limit of {most_cells:,} "
            "(fewer or smaller maps)"
        )


def held_out_counts(args: argparse.Namespace) -> tuple[int, int]:
    """``gradband defend --size N [--maps M --judge-maps K]`` of one agent for all maps: the
    numbers of held-out maps to defend and to judge on (16 and 16 unless given), checked
    (:func:`check_random_maps`, :data:`MAX_DEFEND_MAPS`, :data:`MAX_DEFEND_CELLS`) before any is made."""
    if args.size is None:
        raise ConfigError("--size N is required: the agent is defended on held-out random N x N maps")
    n_maps = 16 if args.maps is None else args.maps
    n_judge = 16 if args.judge_maps is None else args.judge_maps
    counts = {"--maps": (n_maps, 1), "--judge-maps": (n_judge, 0)}
    check_random_maps(args.size, counts, most_maps=MAX_DEFEND_MAPS, most_cells=MAX_DEFEND_CELLS)
    if not 0.0 <= args.density < 1.0:
        raise ConfigError(f"--density must be in [0, 1), got {args.density}")
    return n_maps, n_judge
