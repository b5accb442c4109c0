"""Configuration of a reproduction sweep (``gradband sweep``): what to run, and how.

A sweep runs the paper's per-map pipeline (train a clean agent, CDG attack, validation,
baselines, defences) over many maps: ``maps_per_size`` random maps of every size in ``sizes``,
for every obstacle density, seed and observation preset -- or over user map files
(``map_files``). The maps are cut into *jobs* of ``maps_per_job`` maps each (:class:`JobSpec`,
:func:`expand_jobs`); a job is the unit that runs on one worker and is written to the result
store in one transaction.

The configuration is a TOML file; every key is optional. Top-level keys say what the sweep is;
each ``[section]`` is one settings dataclass of the pipeline, its keys exactly that dataclass's
fields, and its defaults that dataclass's (the one place a default lives)::

    sizes = [10, 20, 30]          # N of the N x N maps
    maps_per_size = 1000
    first_map = 0                 # ours: maps first_map .. first_map + maps_per_size - 1 (a piece of a sweep)
    seeds = [0]                   # seeds of the maps, the training and the defences
    presets = ["perceptive", "blind"]
    densities = [0.1]
    maps_per_job = 32
    defences = ["gb", "traditional", "gr"]   # also "gb-iterated" (ours; rounds: [defence] iterated_rounds)
                                  # and "certified" (ours: certified training, L = [certify] max_length)
    baselines = ["random", "exhaustive"]
    attacks = ["cdg"]             # or ["cdg", "cdg-path"]: CDG-path (ours) validated beside CDG;
                                  # "certify" (ours): certify every well-trained clean agent ([certify])
    map_files = []                # globs or directories; non-empty: run on these files, not on random maps
    pairs_per_map = 1             # start/destination pairs per map file (gradband.world.movingai.endpoint_pairs)
    record_spatial = false        # ours: also store value maps, descent, band, baffle cells, trajectories

    [env]                         # gradband.world.env.EnvConfig (observation: from presets)
    connectivity = 4              # 4 or 8 moves; CDG's blocking check uses the same
    max_steps = "none"            # "none": 4 (H + W)

    [train]                       # gradband.agents.config.TrainConfig (seed: from seeds)
    max_seconds = inf             # per job, all its maps together
    max_updates = 20000

    [model]                       # gradband.agents.config.ModelConfig (height, width, n_actions,
    encoding = "xy+cell"          # perceptive: from the maps and the environment)
    hidden = 64

    [cdg]                         # gradband.attack.config.CDGConfig
    degree = 3
    mode = "per_axis"

    [validation]                  # gradband.attack.criteria.ValidationConfig
    epsilon_factor = 1.5          # eps = epsilon_factor x T_clean ...
    epsilon = "none"              # ... unless an absolute eps in steps is given
    w1 = 0.25
    w2 = 0.75

    [defence]                     # gradband.defence.config.DefenceConfig (method:
    max_seconds = inf             # from defences; seed: from seeds; train, cdg, validation: the
    max_updates = 2000            # sections above)
    test_fraction = 0.5
    gr_lambda = 1.0

    [baseline]                    # gradband.attack.config.BaselineConfig (which ones: baselines)
    exhaustive_max_length = 3
    exhaustive_sample = 200

    [certify]                     # gradband.attack.config.CertifyConfig (ours; on when attacks lists "certify")
    max_length = 3                # every straight baffle of 1 .. max_length free cells

    [execution]                   # how, not what: ignored when a resumed run is compared
    backend = "local"             # or "ray"
    workers = 2
    ray_address = ""              # "" starts a local Ray instance; "auto" or "host:port" joins one
    max_retries = 2

(The sections list a few of their keys here; every field of the dataclass is a key.) Values
take the field's type: ``true`` / ``false``; integers; numbers (``inf`` allowed where the field
allows it); strings, one of the choices for a choice field; lists for tuples. An optional field
(``X | None``) takes the string ``"none"`` for None: TOML has no null
(:data:`gradband.settings.NONE`). The settings section is ``[baseline]``, singular, beside the
top-level list ``baselines`` (TOML allows no key and table of one name), as ``[defence]`` is
beside ``defences``.

Fields a job sets itself are not keys (:data:`DERIVED`): ``env.observation`` (from
``presets``; not ``env.view_radius`` either: only the ``local`` preset reads it), ``train.seed`` (from ``seeds``), the model's ``height``, ``width``,
``n_actions``, ``perceptive`` (from the maps and the environment), and the defence's
``method``, ``seed``, ``train``, ``cdg`` and ``validation`` (from ``defences``, ``seeds`` and the
sections). CDG's moves are ``env.connectivity``.

:func:`load_sweep_config` validates everything (unknown keys, wrong types, bad ranges, the
dataclasses' own checks) before any work starts and names the offending key and its file:
``sweep.toml: key 'sizes': expected a list of integers >= 4, got [2]``,
``sweep.toml: unknown key 'train.foo' (known: train.n_envs, ...)``,
``sweep.toml: key 'env.connectivity': expected one of 4, 8, got 6``. :func:`to_toml` writes a
configuration back, every key (saved as ``RUN_DIR/config.toml`` and in the result database);
``load(to_toml(c)) == c``.

Limits (hostile or mistyped files are refused in milliseconds, before anything is allocated):
the file is a regular UTF-8 file of at most :data:`CONFIG_LIMIT` bytes, and its TOML structure
is bounded before it is parsed (:func:`parse_sweep_toml`: lines, nesting, dotted-key parts,
bare-token length, number of values; ``sweep.toml:3: arrays or tables nested more than 32
deep``); lists hold at most :data:`MAX_LIST` items; the agents a sweep trains (maps x presets
over every size, density and seed; at most :data:`MAX_AGENTS`) and its jobs (:func:`job_count`,
at most :data:`MAX_JOBS`) are computed by arithmetic and capped before :func:`expand_jobs` builds
anything; the sections' values are bounded by their dataclasses (e.g. ``env.max_steps`` at most
:data:`gradband.limits.MAX_STEPS`, every real number finite).

Map identity: random map ``i`` of ``(size, density, seed)`` is map ``i`` of
:func:`gradband.world.maps.generate_maps` ``(size, count, density, seed)`` for any ``count > i``; a job
builds it alone with ``generate_random_map(size, density,
int(np.random.SeedSequence(seed, spawn_key=(i,)).generate_state(1)[0]))``. Its ``map_uid`` is
:func:`map_uid` (``n20-d0.1-s0-m0007``; a file map's is ``file-<stem>-m0007``, and
``file-<stem>-m0007-p1`` for its start/destination pair 1).

Map sets (``map_files``): each entry is a glob pattern or a directory. A directory stands for
every file directly in it whose suffix is one of :data:`MAP_SUFFIXES` (``.txt``, ``.json``,
``.npz``, ``.map``); a glob pattern keeps the matched files with those suffixes (so ``maps/*``
skips a README or a ``.scen``); a literal file path is taken as it is. Every file is read when
the jobs are expanded (a malformed one is a :class:`~gradband.errors.ConfigError` before any
work starts) to learn its ``(height, width)``: a job holds maps of ONE shape only (training and
validation are vectorised per shape), so the files are grouped by shape and each group is cut
into chunks (:func:`expand_jobs`). Each file gives ``pairs_per_map`` map entries, its
start/destination pairs 0, 1, ... (:func:`gradband.world.movingai.endpoint_pairs`: pair 0 is the
file's own, for a ``.map`` the farthest-apart rule; pair ``k >= 1`` a seeded random pair at least
half the component's diameter apart).
"""

from __future__ import annotations

import dataclasses
import glob
import itertools
import math
import os
import re
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from gradband.agents.config import MAX_SEED, ModelConfig, TrainConfig
from gradband.agents.loading import AgentOptions, agent_label
from gradband.attack.config import BaselineConfig, CDGConfig, CertifyConfig
from gradband.attack.criteria import ValidationConfig
from gradband.defence.config import ALL_DEFENCES, PAPER_METHODS, DefenceConfig
from gradband.errors import ConfigError
from gradband.files import MiB, read_file_text
from gradband.settings import SettingError, convert, replace_checked, settable_fields, to_dict, to_plain, type_hints
from gradband.world.env import EnvConfig

__all__ = [
    "DEMO",
    "DERIVED",
    "QUICK",
    "RESUME_IGNORED",
    "Execution",
    "JobSpec",
    "SweepConfig",
    "config_diff",
    "config_from_dict",
    "config_to_dict",
    "config_value",
    "expand_jobs",
    "format_density",
    "job_count",
    "load_sweep_config",
    "map_file_shape",
    "map_index",
    "map_uid",
    "parse_sweep_toml",
    "resolve_map_files",
    "to_toml",
]

PRESETS = ("perceptive", "blind")
#: The defences of a sweep; certified training (ours) takes L from ``[certify] max_length`` and its
#: rounds and budget from ``[defence]``.
DEFENCES = ALL_DEFENCES
BASELINES = ("random", "exhaustive")
#: The attacks a sweep can validate: the paper's CDG, CDG-path (ours, gradband.attack.cdg_path) and
#: "certify" (ours: every straight baffle of at most ``[certify] max_length`` cells, gradband.attack.certify).
ATTACKS = ("cdg", "cdg-path", "certify")
BACKENDS = ("local", "ray")
MIN_SIZE = 4
MAX_SIZE = 1024  # gradband.world.maps.MAX_SIZE bounds the maps themselves
#: Upper bound of ``pairs_per_map`` (a sanity limit, not a property of the method).
MAX_PAIRS = 1000

# Limits on what a sweep configuration may ask for, checked before anything is allocated (the
# paper's sweep -- 10 sizes x 1,000 maps x 2 presets in 640 jobs -- is far below each).
#: Random maps per (size, density, seed): ``maps_per_size`` (and ``maps_per_job``) at most this.
MAX_MAPS_PER_SIZE = 1_000_000
#: Agents a sweep trains: maps x presets over every size, density and seed (map files: files x
#: pairs_per_map x seeds x presets); the paper's sweep trains 20,000.
MAX_AGENTS = 2_000_000
#: Entries of ``agents`` (each is loaded before any work to check it).
MAX_AGENTS_LISTED = 64
#: Jobs of a sweep (:func:`job_count`).
MAX_JOBS = 100_000
#: Items of one list-valued key (``seeds``, ``densities``, ``map_files``, ...).
MAX_LIST = 10_000
#: Map files a sweep's ``map_files`` may resolve to.
MAX_MAP_FILES = 100_000
#: ``execution.workers`` and ``execution.max_retries`` at most these.
MAX_WORKERS = 1024
MAX_RETRIES = 100

# Limits on the text of a sweep configuration file, checked before it is parsed
# (:func:`parse_sweep_toml`): a configuration is a few dozen lines.
#: Size of a sweep configuration file.
CONFIG_LIMIT = 1 * MiB
#: Lines of a sweep configuration.
MAX_CONFIG_LINES = 10_000
#: Parts of a dotted key (the configuration's keys have at most 2: ``train.lr``).
MAX_KEY_PARTS = 16
#: Characters of one bare key, or of one part of a number (an integer, a float's digits).
MAX_BARE_LENGTH = 256
#: Nesting of arrays and inline tables (the configuration's values nest 1 deep).
MAX_NESTING = 32
#: Strings, arrays, inline tables and list items (commas) in the whole text.
MAX_VALUES = 100_000
#: Suffixes of the map files a directory or a glob pattern of ``map_files`` picks up.
MAP_SUFFIXES = (".txt", ".json", ".npz", ".map")

#: Sections of the configuration that say how a sweep runs, not what it computes: a resumed run
#: may change them (more workers, another backend) without being refused.
RESUME_IGNORED = ("execution",)


# ---------------------------------------------------------------------------------------------
# Jobs
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JobSpec:
    """One unit of work: the maps of one chunk, for one preset, density and seed."""

    job_id: str
    """Unique, stable name, e.g. ``n20-perceptive-d0.1-s0-c003`` (``files-blind-s0-c000``)."""
    size: int
    """N of the square random maps; 0 for a job over map files (one (height, width) per job: see the maps)."""
    preset: str
    """Observation preset: ``perceptive`` or ``blind``."""
    density: float
    """Obstacle probability of the random maps; 0.0 for a job over map files."""
    seed: int
    """Seed of the random maps (map ``i`` as in :func:`gradband.world.maps.generate_maps`) and of training."""
    chunk: int
    """Chunk index within (size, density, seed), or within the files of one (height, width)."""
    map_indices: tuple[int, ...]
    """Which maps of (size, density, seed) -- or which entries of the sorted file list -- it covers."""
    map_files: tuple[str, ...] = ()
    """Absolute paths of the map files (parallel to ``map_indices``); empty for random maps."""
    pairs: tuple[int, ...] = ()
    """Start/destination pair of each map file (parallel to ``map_files``; empty: all pair 0)."""


def format_density(density: float) -> str:
    """``0.1`` -> ``'0.1'``: the shortest text that reads back as the same float (job ids)."""
    short = format(density, "g")
    return short if float(short) == density else repr(density)


def map_uid(job: JobSpec, position: int) -> str:
    """Stable identifier of the ``position``-th map of ``job`` (the same in every preset's job).

    ``n20-d0.1-s0-m0007`` for random map 7 of size 20, density 0.1, seed 0;
    ``file-<stem>-m0007`` for entry 7 of the sorted file list (its pair 0), and
    ``file-<stem>-m0007-p2`` for its start/destination pair 2.
    """
    index = job.map_indices[position]
    if job.map_files:
        stem = Path(job.map_files[position]).stem
        pair = job.pairs[position] if job.pairs else 0
        return f"file-{stem}-m{index:04d}" + (f"-p{pair}" if pair else "")
    return f"n{job.size}-d{format_density(job.density)}-s{job.seed}-m{index:04d}"


_UID_INDEX = re.compile(r"-m(\d+)(?:-p\d+)?$")


def map_index(uid: str) -> int | None:
    """The stream index in a :func:`map_uid` (``n20-d0.1-s0-m0007`` and ``file-a-m0007-p2`` -> 7);
    None for a uid :func:`map_uid` did not make."""
    m = _UID_INDEX.search(uid)
    return int(m.group(1)) if m else None


# ---------------------------------------------------------------------------------------------
# Sweep-level keys: type from the annotation (gradband.settings), range check and expectation here
# ---------------------------------------------------------------------------------------------
def _opt(
    default: Any = dataclasses.MISSING,
    *,
    factory: Callable[[], Any] | None = None,
    expect: str,
    check: Callable[[Any], bool] | None = None,
    most: int | None = None,
) -> Any:
    """A dataclass field carrying its validation: the expectation quoted in errors, a predicate
    on the converted value and an upper bound ``most`` (on each element, for a tuple; tuples
    have no duplicates and at most :data:`MAX_LIST` elements)."""
    meta = {"expect": expect, "check": check, "most": most}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


def _show(value: Any, limit: int = 120) -> str:
    """``repr(value)``, cut to about ``limit`` characters (an error message stays readable)."""
    if isinstance(value, (list, tuple)) and len(value) > limit:
        value = value[:limit]  # repr of a huge list is never built
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class _Refused(ValueError):
    """A value refused for a reason other than its type or its lower bound: ``problem`` says it."""

    def __init__(self, problem: str) -> None:
        super().__init__(problem)
        self.problem = problem


def _convert(owner: type, f: dataclasses.Field[Any], value: Any) -> Any:
    """``value`` converted to the field's annotated type (:func:`gradband.settings.convert`), or
    raise ``ValueError`` when it is of the wrong type, out of range, or (tuples) has duplicates
    or more than :data:`MAX_LIST` elements."""
    if isinstance(value, (list, tuple)) and len(value) > MAX_LIST:
        raise _Refused(f"expected a list of at most {MAX_LIST:,} items, got {len(value):,} items")
    out = convert(type_hints(owner)[f.name], value)
    check = f.metadata["check"]
    items = out if isinstance(out, tuple) else (out,)
    if check is not None and not all(check(v) for v in items):
        raise ValueError
    most = f.metadata["most"]
    if most is not None:
        for v in items:
            if v > most:
                what = "items of at most" if isinstance(out, tuple) else "at most"
                raise _Refused(f"expected {what} {most:,}, got {_show(v)}")
    if isinstance(out, tuple) and len(set(out)) != len(out):
        raise ValueError
    return out


def _preset_ok(preset: Any) -> bool:
    """Whether a sweep can train agents on observation preset ``preset``; the 'local' preset is
    refused with its own reason (the sweep's per-map networks read positions)."""
    if preset == "local":
        raise _Refused(
            "the 'local' observation preset cannot be swept yet: a sweep trains gradband's per-map "
            "networks, which read positions ('perceptive' or 'blind'); expected a list of 'perceptive' / 'blind'"
        )
    return preset in PRESETS


def _fail(origin: str, key: str, f: dataclasses.Field[Any], value: Any, exc: ValueError | None = None) -> ConfigError:
    if isinstance(exc, _Refused):
        return ConfigError(f"{origin}: key '{key}': {exc.problem}")
    return ConfigError(f"{origin}: key '{key}': expected {f.metadata['expect']}, got {_show(value)}")


class _Validated:
    """Mixin: ``__post_init__`` converts and checks every :func:`_opt` field (a config built in
    code is checked like one read from a file)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if "expect" not in f.metadata:  # a section
                continue
            value = getattr(self, f.name)
            try:
                object.__setattr__(self, f.name, _convert(type(self), f, value))
            except ValueError as exc:
                raise _fail(type(self).__name__, f.name, f, value, exc) from None


def _cpu_count() -> int:
    return os.cpu_count() or 1


# ---------------------------------------------------------------------------------------------
# The configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Execution(_Validated):
    """How a sweep runs (``[execution]``); never part of the results, so a resume may change it."""

    backend: Literal["local", "ray"] = _opt("local", expect="'local' or 'ray'", check=lambda v: v in BACKENDS)
    """``local``: worker processes on this machine; ``ray``: Ray tasks (``pip install 'gradband[ray]'``)."""
    workers: int = _opt(factory=_cpu_count, expect="an integer >= 1", check=lambda v: v >= 1, most=MAX_WORKERS)
    """Jobs run at once (local: processes; ray: at least this many tasks in flight); default: the CPU count."""
    ray_address: str = _opt("", expect="a string")
    """Ray cluster to join (``auto``, ``host:port``, ``ray://...``); empty: ``RAY_ADDRESS``, else a new local Ray instance."""
    max_retries: int = _opt(2, expect="an integer >= 0", check=lambda v: v >= 0, most=MAX_RETRIES)
    """Reruns of a job whose worker process died (not of a job that raised: that one is 'failed')."""


#: The model section's stand-in for the fields a job sets (the map's shape, the environment's
#: moves and observation): ModelConfig has no default for height and width.
_MODEL_PLACEHOLDER = ModelConfig(height=1, width=1)

_SECTIONS: dict[str, type[Any]] = {
    "env": EnvConfig,
    "train": TrainConfig,
    "model": ModelConfig,
    "cdg": CDGConfig,
    "validation": ValidationConfig,
    "defence": DefenceConfig,
    "baseline": BaselineConfig,
    "certify": CertifyConfig,
    "agent": AgentOptions,
    "execution": Execution,
}
"""The ``[section]`` tables of a sweep config and their dataclasses (module docstring)."""

#: Fields of the sections that every job sets itself, and what sets them: not settable in a
#: config (their value in a SweepConfig is the dataclass default, or the model's placeholder).
DERIVED: dict[str, dict[str, str]] = {
    "env": {
        "observation": "each job sets it from 'presets'",
        "view_radius": "only the 'local' observation reads it, which a sweep's per-map networks cannot",
    },
    "train": {"seed": "each job sets it from 'seeds'"},
    "model": {
        "height": "each job sets it from its maps' shape",
        "width": "each job sets it from its maps' shape",
        "n_actions": "each job sets it from 'env.connectivity'",
        "perceptive": "each job sets it from 'presets'",
    },
    "defence": {
        "method": "each defence of 'defences' is run",
        "seed": "each job sets it from 'seeds'",
        "train": "the retraining continues from the [train] settings",
        "cdg": "the second round uses the [cdg] section",
        "validation": "the [validation] section sets it",
    },
}


def _placeholder(section: str) -> Any:
    return _MODEL_PLACEHOLDER if section == "model" else _SECTIONS[section]()


def _section_keys(section: str) -> tuple[str, ...]:
    """The keys of a ``[section]``: its dataclass's fields less the derived ones."""
    cls = _SECTIONS[section]
    if cls is Execution:
        return tuple(f.name for f in dataclasses.fields(cls))
    return settable_fields(cls, exclude=DERIVED.get(section, {}))


@dataclass(frozen=True)
class SweepConfig(_Validated):
    """Everything a sweep runs (see the module docstring for the TOML layout)."""

    sizes: tuple[int, ...] = _opt(
        tuple(range(10, 101, 10)),
        expect=f"a list of integers >= {MIN_SIZE}",
        check=lambda v: v >= MIN_SIZE,
        most=MAX_SIZE,
    )
    """Side lengths N of the random N x N maps (the paper: 10, 20, ..., 100)."""
    maps_per_size: int = _opt(1000, expect="an integer >= 1", check=lambda v: v >= 1, most=MAX_MAPS_PER_SIZE)
    """Random maps per (size, density, seed); the paper uses 1,000."""
    first_map: int = _opt(0, expect="an integer >= 0", check=lambda v: v >= 0, most=MAX_MAPS_PER_SIZE)
    """Index of the first random map (ours): maps ``first_map`` .. ``first_map + maps_per_size - 1``
    of each stream, so a piece of a larger sweep runs that sweep's own maps and jobs; a multiple of
    ``maps_per_job``."""
    seeds: tuple[int, ...] = _opt((0,), expect="a list of integers >= 0", check=lambda v: v >= 0, most=MAX_SEED)
    """Seeds of the random maps, of training and of the defences; each seed is a full replicate."""
    presets: tuple[str, ...] = _opt(PRESETS, expect="a list of 'perceptive' / 'blind'", check=lambda v: _preset_ok(v))
    """Observation presets: ``perceptive`` (position plus blocked directions) and ``blind`` (position)."""
    agents: tuple[str, ...] = _opt(
        (),
        expect="a list of agent specs (a generalist or checkpoint directory, 'sb3:PATH.zip', 'py:package.module:factory')",
        check=lambda v: bool(v.strip()),
    )
    """Agents gradband does not train per map (ours): each runs every stage but the training, under
    its own name (:func:`gradband.agents.loading.agent_label`) where a preset's would be; ``[agent]``
    says how ``sb3:`` / ``py:`` specs are loaded."""
    densities: tuple[float, ...] = _opt((0.1,), expect="a list of numbers in [0, 1)", check=lambda v: 0.0 <= v < 1.0)
    """Obstacle probabilities of the random maps."""
    maps_per_job: int = _opt(32, expect="an integer >= 1", check=lambda v: v >= 1, most=MAX_MAPS_PER_SIZE)
    """Maps per job (chunk size): a job trains them together and is written in one transaction."""
    defences: tuple[str, ...] = _opt(
        PAPER_METHODS, expect="a list of " + " / ".join(f"'{m}'" for m in DEFENCES), check=lambda v: v in DEFENCES
    )
    """Defences to evaluate: the paper's three (default: gb, traditional, gr), 'gb-iterated' (ours: GB repeated) and
    'certified' (ours: certified training to ``[certify] max_length``; store table ``certified_defences``)."""
    baselines: tuple[str, ...] = _opt(
        BASELINES, expect="a list of 'random' / 'exhaustive'", check=lambda v: v in BASELINES
    )
    """Attack baselines validated beside CDG (random and exhaustive baffles)."""
    attacks: tuple[str, ...] = _opt(
        ("cdg",), expect="a list of 'cdg' / 'cdg-path' / 'certify'", check=lambda v: v in ATTACKS
    )
    """Attacks validated and stored: "cdg" (the paper's, always), "cdg-path" (ours; store ``source``) and
    "certify" (ours: every well-trained clean agent certified, ``[certify]``; store table ``certification``)."""
    map_files: tuple[str, ...] = _opt(
        (), expect="a list of non-empty glob patterns or directories", check=lambda v: bool(v.strip())
    )
    """Glob patterns or directories of map files; non-empty replaces the random maps (sizes,
    densities, maps_per_size unused). See "Map sets" in the module docstring."""
    pairs_per_map: int = _opt(1, expect="an integer >= 1", check=lambda v: v >= 1, most=MAX_PAIRS)
    """Start/destination pairs per map file, each its own map entry (map files only)."""
    record_spatial: bool = _opt(False, expect="true or false")
    """Also store the spatial data of CDG and validation (ours): table ``spatial`` and ``examples.cells`` / ``trajectory``."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The environment (``[env]``); ``observation`` is each job's preset."""
    train: TrainConfig = field(default_factory=TrainConfig)
    """Clean-agent training (``[train]``); ``seed`` is each job's seed; the budgets are per job."""
    model: ModelConfig = _MODEL_PLACEHOLDER
    """The network (``[model]``); height, width, n_actions and perceptive are each job's."""
    cdg: CDGConfig = field(default_factory=CDGConfig)
    """The CDG attack (``[cdg]``), also the defences' second round; its moves are ``env.connectivity``."""
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    """The eps rule and the F_attack weights (``[validation]``), for the attacks and the defences."""
    defence: DefenceConfig = field(default_factory=DefenceConfig)
    """The defences' budget and protocol (``[defence]``); method, seed, train, cdg, validation derived."""
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    """The baseline attacks' settings (``[baseline]``; which baselines run: ``baselines``)."""
    certify: CertifyConfig = field(default_factory=CertifyConfig)
    """Straight-baffle certification (ours, ``[certify]``); it runs when ``attacks`` lists "certify"."""
    agent: AgentOptions = field(default_factory=AgentOptions)
    """How the ``agents`` given as ``sb3:`` / ``py:`` specs are loaded (``[agent]``, ours)."""
    execution: Execution = field(default_factory=Execution)
    """Backend and parallelism (``[execution]``)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.presets and not self.agents:
            raise ConfigError(
                "SweepConfig: key 'presets': expected at least one preset (or an entry of 'agents'), got []"
            )
        if len(self.agents) > MAX_AGENTS_LISTED:
            raise ConfigError(f"SweepConfig: key 'agents': at most {MAX_AGENTS_LISTED} agents, got {len(self.agents)}")
        labels = [agent_label(a) for a in self.agents]
        for label in labels:
            if labels.count(label) > 1 or label in PRESETS:
                raise ConfigError(
                    f"SweepConfig: key 'agents': two agents (or an agent and a preset) share the name {label!r}; "
                    "give each its own file or directory name"
                )
        for name, cls in _SECTIONS.items():
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise ConfigError(f"SweepConfig: key '{name}': expected a {cls.__name__}")
            stand_in = _placeholder(name)
            for key, why in DERIVED.get(name, {}).items():
                if getattr(value, key) != getattr(stand_in, key):
                    raise ConfigError(f"SweepConfig: key '{name}.{key}' is not a setting of a sweep: {why}")
        if "cdg" not in self.attacks:
            # The defences and the random baseline work off CDG's examples.
            raise ConfigError(
                f"SweepConfig: key 'attacks': must include 'cdg' (the defences and the random baseline "
                f"use its examples), got {list(self.attacks)}"
            )
        if not self.map_files:
            for key in ("sizes", "densities", "seeds"):
                if not getattr(self, key):
                    raise ConfigError(f"SweepConfig: key '{key}': expected a non-empty list, got []")
        elif not self.seeds:
            raise ConfigError("SweepConfig: key 'seeds': expected a non-empty list, got []")
        if "certified" in self.defences and not self.validation.greedy:
            raise ConfigError(
                "SweepConfig: key 'defences': 'certified' certifies the greedy policy; it needs validation.greedy = true"
            )
        if (
            ("certify" in self.attacks or "certified" in self.defences)
            and not self.map_files
            and self.certify.max_length > min(self.sizes)
        ):
            raise ConfigError(
                f"SweepConfig: key 'certify.max_length': {self.certify.max_length} cells is longer than the "
                f"smallest map side ({min(self.sizes)}) of 'sizes'"
            )
        if self.pairs_per_map > 1 and not self.map_files:
            raise ConfigError(
                f"SweepConfig: key 'pairs_per_map': {self.pairs_per_map} pairs apply to map files only "
                "(map_files is empty; random maps have their own start and destination)"
            )
        if self.first_map:
            if self.map_files:
                raise ConfigError(
                    f"SweepConfig: key 'first_map': {self.first_map} applies to random maps only (map_files is set)"
                )
            if self.first_map % self.maps_per_job:
                # Aligned, a piece's jobs are the whole sweep's jobs (same ids, same maps trained
                # together), so pieces merge into one report as if the sweep had run at once.
                raise ConfigError(
                    f"SweepConfig: key 'first_map': {self.first_map} is not a multiple of maps_per_job "
                    f"({self.maps_per_job}), so its jobs would not be the whole sweep's jobs"
                )
            if self.first_map + self.maps_per_size > MAX_MAPS_PER_SIZE:
                raise ConfigError(
                    f"SweepConfig: key 'first_map': maps {self.first_map:,} .. "
                    f"{self.first_map + self.maps_per_size - 1:,} go past the limit of {MAX_MAPS_PER_SIZE:,}"
                )
        if not self.map_files:
            _check_counts(self, None)

    def job_presets(self) -> tuple[str, ...]:
        """What each chunk of maps runs under: the observation presets, then the agents' names."""
        return tuple(self.presets) + tuple(agent_label(a) for a in self.agents)

    def agent_spec(self, preset: str) -> str | None:
        """The spec of the agent named ``preset`` (None: a per-map observation preset)."""
        for spec in self.agents:
            if agent_label(spec) == preset:
                return spec
        return None


def _ceil_div(a: int, b: int) -> int:
    return -(-a // b)


def job_count(config: SweepConfig, groups: Mapping[tuple[int, int], int] | None = None) -> int:
    """The number of jobs :func:`expand_jobs` gives, computed without building them: random maps
    from the configuration alone; map files from ``groups``, the number of map entries (files
    x pairs) of each (height, width)."""
    per_seed = len(config.job_presets())
    if groups is None:
        chunks = _ceil_div(config.maps_per_size, config.maps_per_job)
        return len(config.seeds) * len(config.densities) * len(config.sizes) * chunks * per_seed
    return len(config.seeds) * per_seed * sum(_ceil_div(n, config.maps_per_job) for n in groups.values())


def _check_counts(config: SweepConfig, groups: Mapping[tuple[int, int], int] | None) -> None:
    """Refuse a sweep of more than :data:`MAX_AGENTS` agents or :data:`MAX_JOBS` jobs, by
    arithmetic on the configuration (before any job or map list is built)."""
    n_seeds, n_presets = len(config.seeds), len(config.job_presets())
    if groups is None:
        n_dens = len(config.densities)
        agents = len(config.sizes) * n_dens * n_seeds * config.maps_per_size * n_presets
        if agents > MAX_AGENTS:
            raise ConfigError(
                f"SweepConfig: key 'maps_per_size': {config.maps_per_size:,} maps x {len(config.sizes)} size(s) x "
                f"{n_dens} densit{'y' if n_dens == 1 else 'ies'} x {n_seeds} seed(s) x {n_presets} preset(s) is "
                f"{agents:,} agents to train, more than the limit of {MAX_AGENTS:,} "
                "(keys 'sizes', 'densities', 'seeds', 'presets' multiply it)"
            )
    jobs = job_count(config, groups)
    if jobs > MAX_JOBS:
        raise ConfigError(
            f"SweepConfig: key 'maps_per_job': {config.maps_per_job:,} map(s) per job gives {jobs:,} jobs, more than "
            f"the limit of {MAX_JOBS:,}"
        )


#: Quick preset (``gradband sweep --quick``): sizes 10 and 20, 16 maps each, both presets.
QUICK = SweepConfig(
    sizes=(10, 20), maps_per_size=16, maps_per_job=8, train=TrainConfig(max_seconds=300.0, max_updates=5000)
)

#: Demonstration preset: like QUICK, with budgets small enough for about 5 minutes on 2 cores.
DEMO = SweepConfig(
    sizes=(10, 20),
    maps_per_size=16,
    maps_per_job=8,
    train=TrainConfig(max_seconds=20.0, max_updates=1500),
    defence=DefenceConfig(max_seconds=20.0, max_updates=300),
    baseline=BaselineConfig(exhaustive_sample=100),
)


# ---------------------------------------------------------------------------------------------
# Dictionaries, loading, comparison
# ---------------------------------------------------------------------------------------------
def _leaf_keys() -> dict[str, tuple[str | None, str]]:
    """Dotted key -> (section or None, field name) for every leaf key of the configuration."""
    out: dict[str, tuple[str | None, str]] = {}
    for f in dataclasses.fields(SweepConfig):
        if f.name in _SECTIONS:
            for name in _section_keys(f.name):
                out[f"{f.name}.{name}"] = (f.name, name)
        else:
            out[f.name] = (None, f.name)
    return out


def config_to_dict(config: SweepConfig) -> dict[str, Any]:
    """The configuration as nested plain data, TOML's shape (tuples become lists, None the
    string ``"none"``; the derived fields of the sections are left out)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        out[f.name] = to_dict(value, _section_keys(f.name)) if f.name in _SECTIONS else to_plain(value)
    return out


def _flatten(data: Mapping[str, Any], origin: str) -> dict[str, Any]:
    """Nested TOML data -> dotted keys; unknown or derived keys and non-table sections -> ConfigError."""
    leaves = _leaf_keys()
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if key in _SECTIONS:
            if not isinstance(value, Mapping):
                raise ConfigError(f"{origin}: key '{key}': expected a table [{key}], got {_show(value)}")
            for sub, v in value.items():
                dotted = f"{key}.{sub}"
                if dotted not in leaves:
                    raise _unknown(origin, dotted)
                flat[dotted] = v
        elif key in leaves:
            flat[key] = value
        else:
            raise _unknown(origin, key)
    return flat


def _unknown(origin: str, key: str) -> ConfigError:
    """The error for a key that is not a setting: derived (what sets it) or unknown (the known keys)."""
    section, _, name = key.rpartition(".")
    why = DERIVED.get(section, {}).get(name)
    if why is not None:
        return ConfigError(f"{origin}: key '{key}' is not a setting of a sweep: {why}")
    if len(key) > 80 or not key.isprintable():
        return ConfigError(f"{origin}: unknown key {_show(key, 80)}")
    return ConfigError(f"{origin}: unknown key '{key}' (known: {_known(section or None)})")


def _known(section: str | None) -> str:
    keys = [k for k, (s, _) in _leaf_keys().items() if s == section]
    if section is None:
        keys += [f"[{s}]" for s in _SECTIONS]
    return ", ".join(keys)


def _resolve_override_key(key: str, origin: str) -> str:
    """An override key: dotted (``train.max_seconds``) or a unique leaf name (``workers``)."""
    leaves = _leaf_keys()
    if key in leaves:
        return key
    matches = [k for k in leaves if k.split(".")[-1] == key]
    if len(matches) == 1:
        return matches[0]
    if "." in key:
        raise _unknown(origin, key)
    raise ConfigError(f"{origin}: unknown key '{key}'")


def _build(flat: Mapping[str, Any], origins: Mapping[str, str], base: SweepConfig) -> SweepConfig:
    """``base`` with the dotted keys of ``flat`` replaced, each value checked (errors name the
    key and where it came from)."""
    leaves = _leaf_keys()
    top: dict[str, Any] = {}
    sections: dict[str, dict[str, Any]] = {s: {} for s in _SECTIONS}
    top_fields = {f.name: f for f in dataclasses.fields(SweepConfig)}
    exec_fields = {f.name: f for f in dataclasses.fields(Execution)}
    for key, value in flat.items():
        section, name = leaves[key]
        if section is None:
            f = top_fields[name]
            try:
                top[name] = _convert(SweepConfig, f, value)
            except ValueError as exc:
                raise _fail(origins[key], key, f, value, exc) from None
        elif section == "execution":
            f = exec_fields[name]
            try:
                sections[section][name] = _convert(Execution, f, value)
            except ValueError as exc:
                raise _fail(origins[key], key, f, value, exc) from None
        else:
            sections[section][name] = value
    for s, values in sections.items():
        if not values:
            continue
        try:
            top[s] = replace_checked(getattr(base, s), values)
        except SettingError as exc:
            dotted = [f"{s}.{k}" for k in exc.keys]
            names = ", ".join(f"'{k}'" for k in dotted)
            where = origins[dotted[0]]
            problem = exc.problem if len(exc.problem) <= 300 else exc.problem[:297] + "..."
            raise ConfigError(f"{where}: {'key' if len(dotted) == 1 else 'keys'} {names}: {problem}") from None
    try:
        return dataclasses.replace(base, **top)
    except ConfigError as exc:  # cross-field checks: re-attribute to the origin of a key it names
        message = str(exc)
        # The key the message is about, else another key it names (a limit on a product of keys).
        named = re.findall(r"key '([^']+)'", message) + re.findall(r"'([^']+)'", message)
        where = next((origins[k] for k in named if k in origins), "")
        if where:
            message = message.replace("SweepConfig:", f"{where}:", 1)
        raise ConfigError(message) from None


def config_from_dict(data: Mapping[str, Any], origin: str = "config", base: SweepConfig | None = None) -> SweepConfig:
    """A configuration from nested plain data (TOML's shape) on top of ``base`` (the defaults)."""
    flat = _flatten(data, origin)
    return _build(flat, dict.fromkeys(flat, origin), base if base is not None else SweepConfig())


# A sweep configuration's text is bounded BEFORE tomllib parses it (tomllib recurses once per
# nesting level, and takes time quadratic in the parts of a dotted key): strings and comments
# are skipped by a linear scan, then the rest is checked by linear regular expressions.
_QUOTE_OR_COMMENT = re.compile(r"[\"'#]")
_STRING_END = {  # the rest of a string after its opening quote(s), without backtracking
    '"""': re.compile(r'(?:[^"\\]++|\\.|"(?!""))*+"{3,5}', re.DOTALL),
    "'''": re.compile(r"(?:[^']++|'(?!''))*+'{3,5}"),
    '"': re.compile(r'(?:[^"\\\n]++|\\.)*+"'),
    "'": re.compile(r"[^'\n]*+'"),
}
_BARE = "A-Za-z0-9_+-"  # the characters of a bare key or of a number's parts
_LONG_BARE = re.compile(f"(?<![{_BARE}])[{_BARE}]{{{MAX_BARE_LENGTH + 1}}}")
_DEEP_KEY = re.compile(f"(?<![{_BARE}])[{_BARE}]++(?:[ \\t]*+\\.[ \\t]*+[{_BARE}]++){{{MAX_KEY_PARTS}}}")
_BRACKET = re.compile(r"[\[\]{}]")


class _TomlLimit(Exception):
    """A bound of :func:`parse_sweep_toml` exceeded at line ``line``."""

    def __init__(self, text: str, pos: int, problem: str) -> None:
        super().__init__(problem)
        self.line = text.count("\n", 0, pos) + 1
        self.problem = problem


def _bare_text(text: str) -> str:
    """``text`` with every TOML string replaced by ``s`` (its newlines kept, so lines keep their
    numbers) and every comment removed; what follows an unterminated string is left out (the
    parser stops there). Linear time."""
    out: list[str] = []
    pos = 0
    strings = 0
    while True:
        m = _QUOTE_OR_COMMENT.search(text, pos)
        if m is None:
            out.append(text[pos:])
            break
        start = m.start()
        out.append(text[pos:start])
        if text[start] == "#":
            end = text.find("\n", start)
            pos = len(text) if end < 0 else end
            continue
        strings += 1
        if strings > MAX_VALUES:
            raise _TomlLimit(text, start, f"more than {MAX_VALUES:,} strings")
        quote = text[start] * 3 if text.startswith(text[start] * 3, start) else text[start]
        end_match = _STRING_END[quote].match(text, start + len(quote))
        if end_match is None:
            break
        out.append("s" + "\n" * text.count("\n", start, end_match.end()))
        pos = end_match.end()
    return "".join(out)


def _check_structure(bare: str) -> None:
    """Raise _TomlLimit (with a position in ``bare``) when the text outside strings and comments
    nests too deeply, holds too many values, a dotted key of too many parts, or too long a bare
    key or number."""
    depth = 0
    for n, m in enumerate(_BRACKET.finditer(bare)):
        if n >= 2 * MAX_VALUES:
            raise _TomlLimit(bare, m.start(), f"more than {MAX_VALUES:,} arrays and tables")
        depth += 1 if m.group() in "[{" else -1
        if depth > MAX_NESTING:
            raise _TomlLimit(bare, m.start(), f"arrays or tables nested more than {MAX_NESTING} deep")
    if bare.count(",") > MAX_VALUES:
        comma = next(itertools.islice(re.finditer(",", bare), MAX_VALUES, None))
        raise _TomlLimit(bare, comma.start(), f"more than {MAX_VALUES:,} list items")
    deep = _DEEP_KEY.search(bare)
    if deep is not None:
        raise _TomlLimit(bare, deep.start(), f"a dotted key of more than {MAX_KEY_PARTS} parts")
    long = _LONG_BARE.search(bare)
    if long is not None:
        raise _TomlLimit(bare, long.start(), f"a bare key or number of more than {MAX_BARE_LENGTH} characters")


def parse_sweep_toml(text: str, origin: str) -> dict[str, Any]:
    """The TOML document ``text`` as nested plain data, its structure bounded before it is
    parsed: at most :data:`MAX_CONFIG_LINES` lines, :data:`MAX_NESTING` levels of arrays and
    inline tables, :data:`MAX_VALUES` strings, arrays and list items, dotted keys of at most
    :data:`MAX_KEY_PARTS` parts, bare keys and numbers of at most :data:`MAX_BARE_LENGTH`
    characters. Every failure is one ConfigError line naming ``origin`` (and the line:
    ``sweep.toml:3: arrays or tables nested more than 32 deep``)."""
    lines = text.count("\n") + 1
    if lines > MAX_CONFIG_LINES:
        raise ConfigError(f"{origin}:{MAX_CONFIG_LINES + 1}: more than {MAX_CONFIG_LINES:,} lines")
    try:
        _check_structure(_bare_text(text))
    except _TomlLimit as exc:
        raise ConfigError(f"{origin}:{exc.line}: {exc.problem}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {' '.join(str(exc).split())}") from None
    except (ValueError, RecursionError, MemoryError) as exc:  # not reached within the bounds; kept so nothing escapes
        raise ConfigError(f"{origin}: not valid TOML: {' '.join(str(exc).split())[:200]}") from None


def load_sweep_config(
    path: str | os.PathLike[str] | None,
    overrides: Mapping[str, Any] | None = None,
    *,
    base: SweepConfig | None = None,
    overrides_source: str = "overrides",
) -> SweepConfig:
    """Read a sweep configuration: ``base`` (default: the paper's :class:`SweepConfig`), then the
    TOML file ``path`` (None: none), then ``overrides``.

    The file is read by :func:`gradband.files.read_file_text` (a regular file of at most
    :data:`CONFIG_LIMIT` bytes, UTF-8) and parsed by :func:`parse_sweep_toml` (its structure
    bounded before it is parsed); every failure is one ConfigError line naming the file.

    ``overrides`` maps dotted keys (``"sizes"``, ``"train.max_seconds"``) or unique leaf names
    (``"workers"``) to values. Every value is checked before anything runs; an unknown key, a
    wrong type or a bad range raises :class:`~gradband.errors.ConfigError` naming the key and its
    source (``sweep.toml: key 'sizes': expected a list of integers >= 4, got [2]``).
    """
    flat: dict[str, Any] = {}
    origins: dict[str, str] = {}
    if path is not None:
        origin = str(path)
        text = read_file_text(path, limit=CONFIG_LIMIT, error=ConfigError, what="a sweep configuration")
        data = parse_sweep_toml(text, origin)
        file_flat = _flatten(data, origin)
        flat.update(file_flat)
        origins.update(dict.fromkeys(file_flat, origin))
    for key, value in (overrides or {}).items():
        dotted = _resolve_override_key(key, overrides_source)
        flat[dotted] = value
        origins[dotted] = overrides_source
    return _build(flat, origins, base if base is not None else SweepConfig())


def config_diff(a: SweepConfig, b: SweepConfig, ignore: Sequence[str] = RESUME_IGNORED) -> str | None:
    """The first dotted key (in declaration order) whose value differs, or None; keys under the
    sections in ``ignore`` are not compared."""
    da, db = config_to_dict(a), config_to_dict(b)
    for key, (section, name) in _leaf_keys().items():
        if section in ignore:
            continue
        va = da[section][name] if section else da[name]
        vb = db[section][name] if section else db[name]
        if va != vb:
            return key
    return None


def config_value(config: SweepConfig, key: str) -> Any:
    """The value of a dotted key (``sizes``, ``train.max_seconds``) as plain data."""
    obj: Any = config
    for part in key.split("."):
        obj = getattr(obj, part)
    return to_plain(obj)


# ---------------------------------------------------------------------------------------------
# TOML writer (the flat types a SweepConfig uses: str, int, float, bool, lists of them, tables)
# ---------------------------------------------------------------------------------------------
def _toml_str(s: str) -> str:
    out = ['"']
    for ch in s:
        code = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ch == "\r":
            out.append("\\r")
        elif code < 0x20 or code == 0x7F:
            out.append(f"\\u{code:04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)  # shortest round-tripping form, always with '.' or 'e'
    if isinstance(v, str):
        return _toml_str(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def to_toml(config: SweepConfig) -> str:
    """The configuration as TOML text that :func:`load_sweep_config` reads back to an equal one.

    Written here, not by ``tomli-w`` (the well-kept TOML writer; measured with 1.2.0): it puts
    every array element on a line of its own (``sizes = [10, ..., 100]`` becomes twelve lines, a
    whole configuration four times as long), with no option to keep short arrays inline, and every
    run directory's ``config.toml`` -- committed beside each study in ``results/`` and compared
    with this function's output by the tests -- would change. The writer is small: scalars, flat
    arrays and one level of tables, each value in the one form ``tomllib`` reads back exactly
    (``tests/test_sweep.py`` round-trips every field)."""
    data = config_to_dict(config)
    if not config.agents:  # a sweep of per-map agents only reads as it did before 'agents' existed
        data.pop("agents", None)
        data.pop("agent", None)
    if not config.record_spatial:  # off (the default): the text reads as it did before the key existed
        data.pop("record_spatial", None)
    lines = ["# gradband sweep configuration"]
    tables = []
    for key, value in data.items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    for name, table in tables:
        lines.append("")
        lines.append(f"[{name}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Jobs
# ---------------------------------------------------------------------------------------------
def _capped(paths: Iterator[str], pattern: str) -> list[str]:
    """The first :data:`MAX_MAP_FILES` paths; ConfigError naming ``map_files`` when there are more."""
    out = list(itertools.islice(paths, MAX_MAP_FILES + 1))
    if len(out) > MAX_MAP_FILES:
        raise ConfigError(f"key 'map_files': {_show(pattern)} gives more than {MAX_MAP_FILES:,} map files")
    return out


def resolve_map_files(config: SweepConfig) -> tuple[str, ...]:
    """The absolute paths of the map files of ``map_files`` (module docstring, "Map sets"),
    sorted, duplicates removed. A directory or a pattern that yields no map file, or more than
    :data:`MAX_MAP_FILES` of them, raises ConfigError naming ``map_files``."""
    found: set[str] = set()
    for pattern in config.map_files:
        expanded = os.path.expanduser(pattern)
        if os.path.isdir(expanded):
            try:
                with os.scandir(expanded) as entries:
                    names = (e.path for e in entries if Path(e.name).suffix.lower() in MAP_SUFFIXES)
                    matches = [p for p in _capped(names, pattern) if os.path.isfile(p)]
            except OSError as exc:
                raise ConfigError(f"key 'map_files': directory {pattern!r}: cannot list it ({exc.strerror})") from None
            if not matches:
                raise ConfigError(
                    f"key 'map_files': directory {pattern!r} holds no map file ({', '.join(MAP_SUFFIXES)})"
                )
        else:
            magic = glob.has_magic(expanded)
            candidates = glob.iglob(expanded, recursive=True)
            if magic:  # a pattern keeps the map files it matches
                candidates = (p for p in candidates if Path(p).suffix.lower() in MAP_SUFFIXES)
            matches = [p for p in _capped(candidates, pattern) if os.path.isfile(p)]
            if not matches:
                if magic and any(
                    os.path.isfile(p) for p in itertools.islice(glob.iglob(expanded, recursive=True), 1000)
                ):
                    raise ConfigError(
                        f"key 'map_files': pattern {pattern!r} matches no map file ({', '.join(MAP_SUFFIXES)})"
                    )
                raise ConfigError(f"key 'map_files': pattern {pattern!r} matches no file")
        found.update(os.path.abspath(p) for p in matches)
        if len(found) > MAX_MAP_FILES:
            raise ConfigError(f"key 'map_files': more than {MAX_MAP_FILES:,} map files")
    return tuple(sorted(found))


def map_file_shape(path: str | os.PathLike[str]) -> tuple[int, int]:
    """``(height, width)`` of a map file (the file is read and checked); a malformed file
    raises ConfigError naming ``map_files`` and the file's problem."""
    from gradband.errors import MapError

    try:
        if Path(path).suffix.lower() == ".map":
            from gradband.files import read_map_text
            from gradband.world.movingai import parse_movingai

            shape = parse_movingai(read_map_text(Path(path)), str(path)).shape
        else:
            from gradband.world.map_files import load_map

            shape = load_map(path).shape
    except MapError as exc:
        raise ConfigError(f"key 'map_files': {exc}") from None
    return (int(shape[0]), int(shape[1]))


def _chunks(n: int, size: int) -> list[tuple[int, ...]]:
    return [tuple(range(start, min(start + size, n))) for start in range(0, n, size)]


def expand_jobs(config: SweepConfig) -> list[JobSpec]:
    """Every job of the sweep, in a fixed order.

    The number of jobs is checked first, by arithmetic (:func:`job_count`, at most
    :data:`MAX_JOBS`; random maps: when the configuration is made, map files: once their shapes
    are read), so no configuration makes this list exhaust memory.

    Random maps: for each seed, density, size, chunk of ``maps_per_job`` consecutive map indices
    from ``first_map`` (the last one may be shorter), one job per preset
    (``n20-perceptive-d0.1-s0-c003``; chunk ``c`` holds maps ``c x maps_per_job`` onwards). Map
    files: the sorted, absolute paths (:func:`resolve_map_files`), each with its
    ``pairs_per_map`` pairs (file by file, pair 0 first), grouped by ``(height, width)`` (groups
    in increasing order), each group chunked the same way, for each seed and preset
    (``files-h32w32-perceptive-s0-c000``; size 0, density 0.0; ``map_indices`` index the sorted
    file list, ``pairs`` the pair of each entry). The same configuration (and the same files)
    gives the same list.
    """
    jobs: list[JobSpec] = []
    if config.map_files:
        files = resolve_map_files(config)
        agents = len(files) * config.pairs_per_map * len(config.seeds) * len(config.job_presets())
        if agents > MAX_AGENTS:
            raise ConfigError(
                f"key 'pairs_per_map': {len(files):,} map file(s) x {config.pairs_per_map} pair(s) x "
                f"{len(config.seeds)} seed(s) x {len(config.job_presets())} preset(s) is {agents:,} agents to train, "
                f"more than the limit of {MAX_AGENTS:,}"
            )
        shapes = [map_file_shape(path) for path in files]
        counts: dict[tuple[int, int], int] = {}
        for shape in shapes:
            counts[shape] = counts.get(shape, 0) + config.pairs_per_map
        _check_counts(config, counts)
        groups: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for i, shape in enumerate(shapes):
            groups.setdefault(shape, []).extend((i, k) for k in range(config.pairs_per_map))
        for seed in config.seeds:
            for (h, w), entries in sorted(groups.items()):
                for chunk, pos in enumerate(_chunks(len(entries), config.maps_per_job)):
                    part = [entries[p] for p in pos]
                    for preset in config.job_presets():
                        jobs.append(
                            JobSpec(
                                job_id=f"files-h{h}w{w}-{preset}-s{seed}-c{chunk:03d}",
                                size=0,
                                preset=preset,
                                density=0.0,
                                seed=seed,
                                chunk=chunk,
                                map_indices=tuple(i for i, _ in part),
                                map_files=tuple(files[i] for i, _ in part),
                                pairs=tuple(k for _, k in part),
                            )
                        )
        return jobs
    for seed in config.seeds:
        for density in config.densities:
            for size in config.sizes:
                first_chunk = config.first_map // config.maps_per_job
                for offset, local in enumerate(_chunks(config.maps_per_size, config.maps_per_job)):
                    chunk = first_chunk + offset
                    idx = tuple(config.first_map + i for i in local)
                    for preset in config.job_presets():
                        jobs.append(
                            JobSpec(
                                job_id=f"n{size}-{preset}-d{format_density(density)}-s{seed}-c{chunk:03d}",
                                size=size,
                                preset=preset,
                                density=density,
                                seed=seed,
                                chunk=chunk,
                                map_indices=idx,
                            )
                        )
    return jobs
