"""Plain data <-> the frozen settings dataclasses, driven by the fields' type hints.

The settings of every step (:class:`gradband.world.env.EnvConfig`,
:class:`gradband.agents.config.TrainConfig`, :class:`gradband.agents.config.ModelConfig`,
:class:`gradband.attack.config.CDGConfig`, :class:`gradband.attack.criteria.ValidationConfig`,
:class:`gradband.defence.config.DefenceConfig`,
:class:`gradband.attack.config.BaselineConfig`) are frozen dataclasses, and their fields are the
only place a default lives. This module converts plain data (TOML, JSON, command-line values) to
those fields' types and back, applies changes with the dataclass's own ``__post_init__`` checks
attributed to the field that failed, and reads a field's default and choices (for command-line
options). It imports nothing from gradband but :mod:`gradband.errors`.

Conversion (:func:`convert`) by the field's annotation:

- ``bool``: ``true`` / ``false`` only; ``int``: an integer (not a bool); ``float``: an integer
  or a number (integers become floats; ``inf`` and ``nan`` pass, the dataclass decides);
- ``str``; ``Literal[...]``: one of the choices, with its type (``4`` is not ``"4"``);
- ``X | None``: the string :data:`NONE` (``"none"``) for None -- TOML has no null -- else ``X``;
- ``tuple[X, ...]``: a list (or tuple) of ``X``, as a tuple;
- a nested dataclass is not plain data: :func:`settable_fields` leaves such fields out.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any, Literal, TypeVar, Union

from gradband.errors import ConfigError

__all__ = [
    "NONE",
    "SettingError",
    "convert",
    "describe",
    "field_choices",
    "field_default",
    "replace_checked",
    "settable_fields",
    "to_dict",
    "to_plain",
    "type_hints",
]

#: The plain-data spelling of None for an optional (``X | None``) field.
NONE = "none"

T = TypeVar("T")


class SettingError(ConfigError):
    """A setting's value is wrong; ``keys`` names the field(s), ``problem`` says what is wrong."""

    def __init__(self, keys: Iterable[str], problem: str) -> None:
        self.keys = tuple(keys)
        self.problem = problem
        names = ", ".join(f"'{k}'" for k in self.keys)
        super().__init__(f"{'key' if len(self.keys) == 1 else 'keys'} {names}: {problem}")


@functools.cache
def type_hints(cls: type) -> dict[str, Any]:
    """The resolved annotations of a dataclass's fields (``from __future__ import annotations`` safe)."""
    return typing.get_type_hints(cls)


def _optional_arg(tp: Any) -> Any | None:
    """``X`` of ``X | None`` (None when ``tp`` is not optional)."""
    if typing.get_origin(tp) in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def describe(tp: Any) -> str:
    """What a value of type ``tp`` looks like in plain data, for error messages."""
    inner = _optional_arg(tp)
    if inner is not None:
        return f'{describe(inner)} or "{NONE}"'
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin is tuple:
        return f"a list of {describe(typing.get_args(tp)[0]).removeprefix('a ').removeprefix('an ')}s"
    return {bool: "true or false", int: "an integer", float: "a number", str: "a string"}.get(tp, str(tp))


def convert(tp: Any, value: Any) -> Any:
    """``value`` (plain data) as a value of the annotation ``tp``; ValueError says what was expected."""
    if tp is Any:
        return value
    inner = _optional_arg(tp)
    if inner is not None:
        if value is None or (isinstance(value, str) and value == NONE):
            return None
        try:
            return convert(inner, value)
        except ValueError:
            raise ValueError(f"expected {describe(tp)}, got {value!r}") from None
    origin = typing.get_origin(tp)
    ok = False
    out: Any = value
    if origin is Literal:
        ok = any(value == a and type(value) is type(a) for a in typing.get_args(tp))
    elif origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, (list, tuple)) and len(args) == 2 and args[1] is Ellipsis:
            try:
                return tuple(convert(args[0], v) for v in value)
            except ValueError:
                pass
    elif tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        out = float(value) if ok else value
    elif tp is str:
        ok = isinstance(value, str)
    if not ok:
        raise ValueError(f"expected {describe(tp)}, got {value!r}")
    return out


def _is_plain(tp: Any) -> bool:
    inner = _optional_arg(tp)
    tp = inner if inner is not None else tp
    return not (isinstance(tp, type) and dataclasses.is_dataclass(tp))


def settable_fields(cls: type, exclude: Iterable[str] = ()) -> tuple[str, ...]:
    """The fields of ``cls`` that plain data can set (not nested dataclasses), in declaration order."""
    skip = set(exclude)
    hints = type_hints(cls)
    return tuple(f.name for f in dataclasses.fields(cls) if f.name not in skip and _is_plain(hints[f.name]))


def field_default(cls: type, name: str) -> Any:
    """The default of field ``name`` of the dataclass ``cls`` (its default factory called)."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
            raise ConfigError(f"{cls.__name__}.{name} has no default")
    raise ConfigError(f"{cls.__name__} has no field {name!r}")


def field_choices(cls: type, name: str) -> tuple[Any, ...] | None:
    """The choices of a ``Literal`` field (``X | None`` looked through), or None."""
    tp = type_hints(cls)[name]
    inner = _optional_arg(tp)
    tp = inner if inner is not None else tp
    return typing.get_args(tp) if typing.get_origin(tp) is Literal else None


def to_plain(value: Any) -> Any:
    """Plain data for a field value: tuples become lists, None becomes :data:`NONE`."""
    if value is None:
        return NONE
    if isinstance(value, (tuple, list)):
        return [to_plain(v) for v in value]
    return value


def to_dict(obj: Any, names: Iterable[str] | None = None) -> dict[str, Any]:
    """The fields ``names`` (default: :func:`settable_fields`) of a dataclass instance as plain data."""
    keys = settable_fields(type(obj)) if names is None else tuple(names)
    return {k: to_plain(getattr(obj, k)) for k in keys}


def replace_checked(obj: T, changes: Mapping[str, Any]) -> T:
    """``obj`` with ``changes`` (plain data) converted to the fields' types and applied.

    Raises :class:`SettingError` naming the field: for a value of the wrong type, or when the
    dataclass's own ``__post_init__`` check refuses it (a cross-field check that no single
    change fails alone names every changed field).
    """
    cls = type(obj)
    hints = type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    converted: dict[str, Any] = {}
    for key, value in changes.items():
        if key not in names:
            raise SettingError([key], f"{cls.__name__} has no such field")
        try:
            converted[key] = convert(hints[key], value)
        except ValueError as exc:
            raise SettingError([key], str(exc)) from None
    try:
        return dataclasses.replace(obj, **converted)  # type: ignore[type-var]
    except (ConfigError, ValueError, TypeError) as exc:
        problem = " ".join(str(exc).split())
    culprits = []
    for key, value in converted.items():
        try:
            dataclasses.replace(obj, **{key: value})  # type: ignore[type-var]
        except (ConfigError, ValueError, TypeError):
            culprits.append(key)
    raise SettingError(culprits or list(converted), problem)
