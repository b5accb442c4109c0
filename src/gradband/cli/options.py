"""Pieces every command group uses: the parser types, options made from settings fields, the
``(default: X)`` of a help text and the check of an output directory.

This module sits below every command module and :mod:`gradband.cli.main` (it imports none of
them), and imports nothing heavy: building the parser stays cheap.

- :func:`add_field_option`: an option that mirrors a field of a settings dataclass takes the
  field's default, type and choices (:func:`gradband.settings.field_default`,
  :func:`gradband.settings.field_choices`), and its help says the default once;
- :func:`with_default`: the one place that writes ``(default: X)``; :func:`add_option` adds an
  option with its default said so;
- :func:`ensure_writable_dir`: prove that an output directory can be created and written, before
  any work starts.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from gradband.errors import ConfigError
from gradband.settings import NONE, field_choices, field_default, type_hints

if TYPE_CHECKING:
    Subparsers = argparse._SubParsersAction[argparse.ArgumentParser]

__all__ = [
    "FIELD_ATTRIBUTE",
    "add_field_option",
    "add_option",
    "ensure_writable_dir",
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
            type=_element_type(tp),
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
