"""A sensitivity study: one ordinary sweep per *reading*, each a few settings away from a base.

The study's configuration is a TOML file (bounded and parsed as a sweep configuration is:
:func:`gradband.experiments.sweep_config.parse_sweep_toml`)::

    reference = "defaults"          # the reading every factor is compared with (optional;
                                    # default: the first reading)
    [base]                          # a sweep configuration (gradband.experiments.sweep_config)
    sizes = [20]
    maps_per_size = 32
    defences = ["gb"]
    baselines = ["random"]
    [base.train]
    max_seconds = 900.0

    [[readings]]
    name = "defaults"               # the run directory OUT/<name>/: letters, digits, '.', '_', '-'
    factor = "defaults"             # what the reading varies (groups the report's rows)
    overrides = {}

    [[readings]]
    name = "connectivity-8"
    factor = "connectivity"
    overrides = { "env.connectivity" = 8 }

Each reading's configuration is the base with its ``overrides`` applied
(:func:`~gradband.experiments.sweep_config.load_sweep_config`: dotted keys as in a sweep's
command-line overrides; a nested inline table ``{ env = { connectivity = 8 } }`` is read as the
same dotted keys). Every reading is built and checked before any runs; a bad one is a
:class:`~gradband.errors.ConfigError` naming the file and the reading.

:func:`run_study` runs the readings in order, each with :func:`gradband.experiments.sweep.run_sweep`
into ``OUT/<name>/``; with ``resume`` a reading whose run directory holds a store is resumed
(its finished jobs are skipped, a finished reading costs nothing). The aggregate over the
readings is :mod:`gradband.report.sensitivity`.
"""

from __future__ import annotations

import os
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gradband.errors import ConfigError
from gradband.experiments.sweep_config import (
    CONFIG_LIMIT,
    SweepConfig,
    config_from_dict,
    load_sweep_config,
    parse_sweep_toml,
)
from gradband.files import read_file_text

__all__ = ["MAX_READINGS", "Reading", "StudyConfig", "load_study_config", "run_study"]

#: Readings a study may hold (a sanity limit: each reading is a whole sweep).
MAX_READINGS = 1000
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_TOP_KEYS = ("base", "readings", "reference")
_READING_KEYS = ("name", "factor", "overrides")


@dataclass(frozen=True)
class Reading:
    """One reading of the study: a named sweep configuration and the factor it belongs to."""

    name: str
    """Its run directory under the study's output directory, and its label in the report."""
    factor: str
    """What it varies (the report groups its rows by factor)."""
    overrides: tuple[tuple[str, Any], ...]
    """The dotted keys it sets on the base, as given."""
    config: SweepConfig
    """The base with the overrides applied."""


@dataclass(frozen=True)
class StudyConfig:
    """A sensitivity study: the base sweep and its readings."""

    base: SweepConfig
    """The base sweep configuration (``[base]``)."""
    readings: tuple[Reading, ...]
    """The readings, in the file's order."""
    reference: str
    """Name of the reading the others are compared with (the report's reference line)."""


def _flat(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"env": {"connectivity": 8}}`` -> ``{"env.connectivity": 8}`` (dotted keys kept as they are)."""
    out: dict[str, Any] = {}
    for key, value in data.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(_flat(value, f"{dotted}."))
        else:
            out[dotted] = value
    return out


def _reading(item: Any, index: int, base: SweepConfig, origin: str) -> Reading:
    where = f"{origin}: readings[{index}]"
    if not isinstance(item, Mapping):
        raise ConfigError(f"{where}: expected a table with keys {', '.join(_READING_KEYS)}")
    unknown = sorted(set(item) - set(_READING_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key '{unknown[0]}' (known: {', '.join(_READING_KEYS)})")
    name = item.get("name")
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(
            f"{where}: key 'name': expected 1-64 letters, digits, '.', '_' or '-' (not first), got {name!r}"
        )
    factor = item.get("factor")
    if not isinstance(factor, str) or not factor.strip():
        raise ConfigError(f"{where} ({name}): key 'factor': expected a non-empty string, got {factor!r}")
    overrides = item.get("overrides", {})
    if not isinstance(overrides, Mapping):
        raise ConfigError(f"{where} ({name}): key 'overrides': expected a table of dotted keys, got {overrides!r}")
    flat = _flat(overrides)
    config = load_sweep_config(None, flat, base=base, overrides_source=f"{origin}: reading '{name}'")
    return Reading(name, factor.strip(), tuple(flat.items()), config)


def load_study_config(path: str | os.PathLike[str]) -> StudyConfig:
    """Read and check a study configuration (module docstring); every reading's sweep
    configuration is built and checked here, before anything runs."""
    origin = str(path)
    text = read_file_text(path, limit=CONFIG_LIMIT, error=ConfigError, what="a study configuration")
    data = parse_sweep_toml(text, origin)
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ConfigError(f"{origin}: unknown key '{unknown[0]}' (known: {', '.join(_TOP_KEYS)})")
    raw_base = data.get("base", {})
    if not isinstance(raw_base, Mapping):
        raise ConfigError(f"{origin}: key 'base': expected a table (a sweep configuration)")
    base = config_from_dict(raw_base, origin=f"{origin} [base]")
    items = data.get("readings")
    if not isinstance(items, list) or not items:
        raise ConfigError(f"{origin}: key 'readings': expected a non-empty array of tables ([[readings]])")
    if len(items) > MAX_READINGS:
        raise ConfigError(f"{origin}: key 'readings': at most {MAX_READINGS} readings, got {len(items)}")
    readings = tuple(_reading(item, i, base, origin) for i, item in enumerate(items))
    names = [r.name for r in readings]
    seen: set[str] = set()
    for name in names:
        if name.lower() in seen:
            raise ConfigError(f"{origin}: reading name '{name}' given twice (names are compared ignoring case)")
        seen.add(name.lower())
    if "report" in seen:
        raise ConfigError(f"{origin}: reading name 'report' is taken by the study's report directory")
    reference = data.get("reference", names[0])
    if reference not in names:
        raise ConfigError(f"{origin}: key 'reference': expected the name of a reading, got {reference!r}")
    return StudyConfig(base, readings, reference)


def run_study(
    study: StudyConfig,
    out_dir: str | os.PathLike[str],
    *,
    resume: bool = False,
    only: Sequence[str] | None = None,
    progress: bool = True,
    log: Callable[[str], None] | None = None,
    job_fn: Any = None,
) -> dict[str, float]:
    """Run every reading of ``study`` (or those named in ``only``, in the study's order) as a
    sweep into ``out_dir/<name>/``; returns the wall seconds each reading took here.

    With ``resume`` a reading whose directory holds a results store is resumed (its finished
    jobs are skipped); without it a reading's directory must be new or empty (as for a sweep).
    ``log`` receives one line per reading. A reading whose sweep returns with jobs not run (it
    was stopped by a signal) ends the study: the readings after it are not started.
    """
    from gradband.experiments import sweep

    out = Path(out_dir)
    names = {r.name for r in study.readings}
    wanted = set(only) if only is not None else names
    missing = sorted(wanted - names)
    if missing:
        raise ConfigError(f"no reading named '{missing[0]}' (readings: {', '.join(sorted(names))})")
    seconds: dict[str, float] = {}
    for reading in study.readings:
        if reading.name not in wanted:
            continue
        target = out / reading.name
        again = resume and (target / sweep.DB_FILE).is_file()
        t0 = time.perf_counter()
        sweep.run_sweep(reading.config, target, resume=again, job_fn=job_fn, progress=progress)
        seconds[reading.name] = time.perf_counter() - t0
        if log is not None:
            log(f"reading {reading.name} ({reading.factor}): {seconds[reading.name]:.1f} s -> {target}")
        if sweep.sweep_summary(target).pending:
            # the sweep returned with jobs not run: a stop signal (SIGINT / SIGTERM) ends the study
            # here too, instead of going on with the next reading; --resume continues
            if log is not None:
                log(f"stopped during reading {reading.name}; rerun with --resume to continue")
            break
    return seconds
