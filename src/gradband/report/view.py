"""The run explorer (ours, beyond the paper): ``gradband view RUN_OR_EXPORT --out DIR`` writes a
static HTML page of a sweep's results that opens from disk (``file://``), offline, with no
server and no network request.

What it reads: a run directory (``RUN_DIR/results.sqlite``, opened and checked as the report
opens it, :func:`gradband.report.queries.connect`) or a directory of exported tables
(``gradband export``: it is first merged into a temporary store,
:func:`gradband.experiments.merge.merge_sources`, which checks every cell). A merged report's
directory is a run directory.

What the page shows, per map: its grid (regenerated, never stored: map ``map_index`` of the
random stream ``(size, density, seed)``, :func:`gradband.world.maps.stream_map`, or the map file
of ``maps.file`` with its start/destination pair, :func:`gradband.world.movingai.map_pair`;
drawn only when its :attr:`~gradband.world.maps.GridMap.digest` equals the stored ``digest``,
otherwise the page says why not), and for every job of the map (one per preset, and per seed of
a map-set run) every row the store holds for it: the clean agent (``agents``: well trained, path
length, the critic's quality and CDG's descent), every attack's summary (``attacks``), every
example (``examples``: category, outcome, F_attack, end cell; the selected one drawn on the map:
the row or column its baffle lies on and its end cell A_actual), F_attack's two terms recomputed
from the stored values (:data:`DERIVED_COLUMNS`), the certification (``certification``), the
defended agents (``defences``, ``defence_judgements``, ``defence_rounds``,
``certified_defences``). Every column carries its data-dictionary entry
(:data:`gradband.experiments.columns.STORE_COLUMNS`) as a tooltip.

What a store keeps only when its sweep ran with ``record_spatial = true`` (ours; table
``spatial`` and ``examples.cells`` / ``trajectory``, :mod:`gradband.experiments.spatial`), drawn
on the map when present (:func:`spatial_data`: the value map as a colour scale under the grid,
the band's cells and bounds, the gradient function, the descent, the clean greedy path, the
chosen example's baffle cells and attacked run; with the toggle "certification's succeeding
baffles", the first 1,000 of them per certified map, ``certification.succeeded_cells``, and
their count) and otherwise said to be not recorded (:data:`NOT_RECORDED`), and what no store
keeps (:data:`NOT_STORED`, also stated on the page): the defended agents' per-example runs. A sweep keeps no
agent checkpoints, so none of them can be recomputed without training again, which this command
does not do.

Files (:data:`VIEW_OUTPUTS`): ``DIR/index.html`` -- the page, its script and style inline, and
the run's index (run, settings, jobs, the maps' list, the data dictionary) as a JSON data block
-- and ``DIR/maps/NNNNNN.js``, one per map, loaded only when that map is selected, by a
``<script>`` element the page adds (``fetch`` of a ``file://`` URL is blocked in Chromium), each
calling ``window.__gradband_map(<JSON>)``. Every file is written atomically
(:func:`gradband.atomic.atomic_write_text`), the page last. The page selects the map of its URL
fragment on load (``index.html#map=<uid>``; also ``run=``, ``source=``, ``example=``) and keeps
the fragment in step with the selection.

Safety: every text from the store or the user (map names, file names, error text) reaches the
page only as JSON (:func:`script_json`: ``<``, ``>``, ``&`` and every non-ASCII character as
``\\u`` escapes, so no ``</script>`` or line separator breaks out) and is shown by the script
with ``textContent`` / text nodes, never parsed as HTML. The page's Content-Security-Policy
runs its one inline script (by its SHA-256) and scripts of ``file:`` URLs (the map files), and
allows nothing else: no network request, no frame, no image from anywhere. The script writes
every error it meets (a script error, a map file that does not load, a policy violation) into
the page's ``<pre id="errors">``.

Cap: a page holds at most ``max_maps`` maps (:data:`DEFAULT_MAX_MAPS`); a selection of more is
refused with one line naming ``--max-maps`` (and ``--size`` / ``--first``, which narrow it), so
that a paper-scale run (10 sizes x 1,000 maps) is viewed a part at a time.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import re
import tempfile
from collections.abc import Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from types import TracebackType
from typing import Any

from gradband.atomic import atomic_write_text, json_safe
from gradband.errors import ConfigError, GradbandError
from gradband.experiments.columns import STORE_COLUMNS

__all__ = [
    "DEFAULT_MAX_MAPS",
    "DERIVED_COLUMNS",
    "NOT_RECORDED",
    "NOT_STORED",
    "PER_MAP_TABLES",
    "VIEW_OUTPUTS",
    "MapEntry",
    "ViewError",
    "ViewResult",
    "ViewSource",
    "page_text",
    "spatial_data",
    "script_json",
]

#: The entries ``gradband view`` writes at the top of ``--out`` (what ``--force`` may clear).
VIEW_OUTPUTS: tuple[str, ...] = ("index.html", "maps")

#: At most this many maps in one page unless ``max_maps`` says otherwise (the ``--max-maps``
#: default): one file of ``DIR/maps/`` each, a few kB for a 10 x 10 map and up to some 200 kB for
#: a 100 x 100 map with every attack of a sweep.
DEFAULT_MAX_MAPS = 1000

#: Failed jobs listed on the page by name and first error line (the count is always given).
MAX_FAILED_SHOWN = 200

#: The tables with one or more rows per map and job, shown on the map's view, in this order.
PER_MAP_TABLES: tuple[str, ...] = (
    "agents",
    "attacks",
    "examples",
    "certification",
    "defences",
    "defence_judgements",
    "defence_rounds",
    "certified_defences",
)

#: Columns every per-map table has; the page leaves them out of its tables (a map's view is of
#: one job, whose preset its tab names).
_KEY_COLUMNS = ("job_id", "map_uid", "preset")

#: Said of the spatial data wherever a map's job has none.
NOT_RECORDED = "not recorded \u2014 run the sweep with record_spatial = true"

#: What the page cannot show unless the sweep recorded it (``record_spatial = true``: table
#: ``spatial``, ``examples.cells`` / ``trajectory``, drawn on the map when present), or at all:
#: (what, what the store keeps instead).
NOT_STORED: tuple[tuple[str, str], ...] = (
    (
        "the value map V(x, y) CDG read",
        "stored (table spatial) only when the sweep ran with record_spatial = true, then drawn as a colour "
        "scale under the grid; a sweep keeps no agent checkpoints, so otherwise it cannot be recomputed "
        "without training again. Always stored: the critic's quality (agents: critic_error, spurious_maxima, "
        "greedy_reach)",
    ),
    (
        "CDG's descent path and gradient function",
        "stored and drawn only with record_spatial = true (spatial: descent, curve, coefficients); always "
        "stored: whether the descent left the start and how many points it recorded (agents: "
        "descent_left_start, descent_points)",
    ),
    (
        "the gradient band's cells and bounds",
        "stored and drawn only with record_spatial = true (spatial: band_cells, band_upper, band_lower); "
        "always stored: the share of its cells that are original obstacles (examples: band_obstacle_density)",
    ),
    (
        "an example's baffle cells",
        "stored and drawn only with record_spatial = true (examples: cells); always stored: the row or "
        "column of its cross-section (kind, idx, drawn on the map), its cell count and the distances of its "
        "nearest cell to the start and the destination",
    ),
    (
        "the clean and the attacked greedy trajectories",
        "stored and drawn only with record_spatial = true (spatial: clean_path; examples: trajectory); "
        "always stored: the clean path's length (agents: path_length), the attacked run's steps and end cell "
        "A_actual (examples: t_total, final_x, final_y; A_actual is drawn)",
    ),
    (
        "certification's succeeding baffles",
        "stored only with record_spatial = true (certification: succeeded_cells, the first 1,000 per map), then "
        "drawn with the toggle under the map; always stored: their counts and the worst F_attack (certification)",
    ),
    (
        "the defended agents' runs per example",
        "not stored; stored: per map and method the shares and counts of immune examples "
        "(defences, defence_judgements, defence_rounds, certified_defences)",
    ),
)

#: Columns the page adds to ``examples`` (computed by :class:`ViewSource` from stored values):
#: name -> (type, meaning, unit, what an empty cell means).
DERIVED_COLUMNS: dict[str, tuple[str, str, str, str]] = {
    "epsilon": ("real", "eps of F_attack for this map and attack (attacks.epsilon)", "steps", "no attacks row"),
    "late_term": (
        "real",
        "w1 x ReLU(T_total - eps): F_attack's lateness term (computed by gradband view)",
        "",
        "not rolled out, or the run's settings are unreadable",
    ),
    "distance": (
        "real",
        "||A_actual - D||_2: the end cell's Euclidean distance to the destination (computed by gradband view)",
        "cells",
        "not rolled out",
    ),
    "distance_term": (
        "real",
        "w2 x ||A_actual - D||_2: F_attack's distance term (computed by gradband view)",
        "",
        "not rolled out, or the run's settings are unreadable",
    ),
    "terms_sum": (
        "real",
        "late_term + distance_term, to compare with the stored f_attack (computed by gradband view)",
        "",
        "not rolled out, or the run's settings are unreadable",
    ),
}

_TEMPLATE_PACKAGE = "gradband.report"
_TEMPLATE_HTML = "view.html"
_TEMPLATE_SCRIPT = "view.js"
_PLACEHOLDERS = ("__GRADBAND_CSP__", "__GRADBAND_DATA__", "__GRADBAND_SCRIPT__")
_DB_FILE = "results.sqlite"


class ViewError(GradbandError):
    """A run or export cannot be viewed (one line naming the source and the problem)."""


# ---------------------------------------------------------------------------------------------
# JSON inside a page
# ---------------------------------------------------------------------------------------------
_SCRIPT_UNSAFE = re.compile("[<>&]")
_SCRIPT_ESCAPES = {"<": "\\u003c", ">": "\\u003e", "&": "\\u0026"}


def script_json(value: Any) -> str:
    """``value`` as JSON that is safe inside an HTML ``<script>`` element and as a JavaScript
    expression: strict JSON (NaN and infinities as null, :func:`gradband.atomic.json_safe`),
    every non-ASCII character (U+2028 and U+2029 included) and every ``<``, ``>`` and ``&`` as a
    ``\\uXXXX`` escape, so that no ``</script>``, ``<!--`` or line separator in a string can end
    the element or the statement. ``JSON.parse`` and a JavaScript engine read it back as ``value``."""
    text = json.dumps(json_safe(value), ensure_ascii=True, allow_nan=False, separators=(",", ":"))
    return _SCRIPT_UNSAFE.sub(lambda m: _SCRIPT_ESCAPES[m.group()], text)


def _template(name: str) -> str:
    try:
        return resources.files(_TEMPLATE_PACKAGE).joinpath(name).read_text(encoding="utf-8")
    except OSError as exc:
        raise ViewError(f"the page template {name} is missing from the gradband package ({exc.strerror})") from None


def page_text(index: Mapping[str, Any]) -> str:
    """The page ``index.html``: the template with ``index`` as its JSON data block
    (:func:`script_json`), its script inline and a Content-Security-Policy that runs that
    script (by hash) and ``file:`` scripts, and allows nothing else."""
    html, script = _template(_TEMPLATE_HTML), _template(_TEMPLATE_SCRIPT)
    for placeholder in _PLACEHOLDERS:
        if html.count(placeholder) != 1:
            raise ViewError(f"the page template {_TEMPLATE_HTML} holds {placeholder} {html.count(placeholder)} times")
        if placeholder in script:
            raise ViewError(f"the page script {_TEMPLATE_SCRIPT} holds {placeholder}")
    digest = base64.b64encode(hashlib.sha256(script.encode("utf-8")).digest()).decode("ascii")
    csp = (
        f"default-src 'none'; script-src 'sha256-{digest}' file:; style-src 'unsafe-inline'; "
        "img-src 'none'; connect-src 'none'; form-action 'none'; base-uri 'none'"
    )
    parts = {"__GRADBAND_CSP__": csp, "__GRADBAND_DATA__": script_json(index), "__GRADBAND_SCRIPT__": script}
    # One pass, so that no replacement's text is searched for the next placeholder.
    return re.sub("|".join(_PLACEHOLDERS), lambda m: parts[m.group()], html)


# ---------------------------------------------------------------------------------------------
# Reading a source
# ---------------------------------------------------------------------------------------------
@dataclass
class MapEntry:
    """One map of the run (a ``map_uid``) and the done jobs that hold it."""

    uid: str
    """``maps.map_uid``."""
    row: dict[str, Any]
    """Its ``maps`` row (of its first job; the others' describe the same map)."""
    jobs: list[tuple[str, str, int]] = field(default_factory=list)
    """``(job_id, preset, seed)`` of every done job with a ``maps`` row for it."""
    digests: set[str] = field(default_factory=set)
    """Every ``digest`` its rows record (one, unless the store disagrees with itself)."""


@dataclass(frozen=True)
class ViewResult:
    """What :meth:`ViewSource.write` wrote."""

    page: Path
    """``DIR/index.html``."""
    maps: int
    """Maps in the page (files of ``DIR/maps/``)."""
    drawn: int
    """Of them, the maps whose grid was regenerated and matches its stored digest."""
    notes: tuple[str, ...]
    """Sentences on what could not be shown (maps not drawn, unreadable settings)."""
    bytes: int
    """Bytes written in all."""


def _finite(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


class ViewSource:
    """A run directory or an export directory opened for viewing (a context manager; close it
    when done). Raises a one-line :class:`~gradband.errors.GradbandError` naming the source when
    it is neither, or when its store or tables do not pass the checks of the report or a merge."""

    def __init__(self, path: str | Path) -> None:
        from gradband.experiments.merge import source_kind
        from gradband.report.queries import connect

        self.path = Path(path)
        self._stack = ExitStack()
        try:
            self.kind = source_kind(self.path)
            if self.kind == "run":
                self.con = connect(self.path)
            else:
                from gradband.experiments.merge import merge_sources

                tmp = Path(self._stack.enter_context(tempfile.TemporaryDirectory(prefix="gradband-view-")))
                merge_sources([self.path], tmp / _DB_FILE)
                self.con = connect(tmp)
            self._stack.callback(self.con.close)
            self.info = {r["key"]: r["value"] for r in self.con.execute("SELECT key, value FROM runs")}
            self.tables = {r[0] for r in self.con.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
            self.settings, self.settings_note = self._settings()
        except BaseException:
            self._stack.close()
            raise

    def close(self) -> None:
        """Close the store (and remove a merged export's temporary store)."""
        self._stack.close()

    def __enter__(self) -> ViewSource:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # -- the run ---------------------------------------------------------------------------------
    def _settings(self) -> tuple[dict[str, Any] | None, str]:
        """The run's settings the page uses (F_attack's weights, eps rule, connectivity, ...)
        from its saved configuration, or None and why not."""
        from gradband.experiments.sweep_config import config_from_dict, parse_sweep_toml

        text = self.info.get("config")
        if not text:
            return None, "the store holds no saved configuration"
        try:
            config = config_from_dict(parse_sweep_toml(text, "saved configuration"), origin="saved configuration")
        except GradbandError as exc:
            return None, f"the saved configuration cannot be read by this version ({exc})"
        settings = {
            "w1": config.validation.w1,
            "w2": config.validation.w2,
            "epsilon_rule": config.validation.rule,
            "connectivity": config.env.connectivity,
            "observation_presets": list(config.presets),
            "attacks": list(config.attacks),
            "defences": list(config.defences),
            "baselines": list(config.baselines),
            "certify_max_length": config.certify.max_length,
        }
        return settings, ""

    def _run_line(self) -> dict[str, Any]:
        keys = ("version", "revision", "created", "resumed", "resumed_revision")
        out: dict[str, Any] = {k: self.info.get(k) for k in keys}
        try:
            merged = json.loads(self.info["merged_sources"]) if self.info.get("merged_sources") else []
        except json.JSONDecodeError:
            merged = []
        sources = [s for s in merged if isinstance(s, dict)] if isinstance(merged, list) else []
        out["merged_sources"] = [str(s.get("source")) for s in sources]
        out["compact"] = any(s.get("compact") is True for s in sources)
        return out

    def _jobs(self) -> dict[str, Any]:
        from gradband.report.queries import error_summary  # the report's rule: a traceback's last line

        counts = dict(self.con.execute("SELECT status, COUNT(*) FROM jobs GROUP BY status").fetchall())
        failed = self.con.execute(
            "SELECT job_id, error FROM jobs WHERE status='failed' ORDER BY job_id LIMIT ?", (MAX_FAILED_SHOWN,)
        ).fetchall()
        return {
            "done": int(counts.get("done", 0)),
            "failed": int(counts.get("failed", 0)),
            "failed_shown": [[r["job_id"], error_summary(r["error"])] for r in failed],
        }

    # -- the maps --------------------------------------------------------------------------------
    def entries(self) -> list[MapEntry]:
        """Every map of the run's done jobs, ordered by size, density, seed, map index and uid."""
        rows = self.con.execute(
            "SELECT m.*, j.preset AS job_preset, j.seed AS job_seed FROM maps m JOIN jobs j ON j.job_id = m.job_id "
            "WHERE j.status = 'done' ORDER BY m.size, m.density, m.seed, m.map_index, m.map_uid, j.preset, m.job_id"
        )
        by_uid: dict[str, MapEntry] = {}
        for r in rows:
            row = {k: r[k] for k in r.keys() if k not in ("job_preset", "job_seed")}
            entry = by_uid.setdefault(r["map_uid"], MapEntry(r["map_uid"], row))
            entry.jobs.append((r["job_id"], r["job_preset"], int(r["job_seed"])))
            entry.digests.add(r["digest"])
        return list(by_uid.values())

    def select(
        self, *, sizes: Sequence[int] = (), first: int | None = None, max_maps: int = DEFAULT_MAX_MAPS
    ) -> list[MapEntry]:
        """The maps to view: those of ``sizes`` (empty: every size), of each size, density and
        seed the ``first`` lowest map indices (None: all); more than ``max_maps`` of them is a
        :class:`~gradband.errors.ConfigError` naming ``--max-maps``, as is a size the run lacks."""
        if max_maps < 1:
            raise ConfigError(f"--max-maps must be at least 1, got {max_maps}")
        if first is not None and first < 1:
            raise ConfigError(f"--first must be at least 1, got {first}")
        entries = self.entries()
        have = sorted({int(e.row["size"]) for e in entries})
        missing = [s for s in dict.fromkeys(sizes) if s not in have]
        if missing:
            shown = ", ".join(map(str, have)) or "none"
            raise ConfigError(f"--size {missing[0]}: {self.path} has no map of that size (sizes: {shown})")
        if sizes:
            entries = [e for e in entries if int(e.row["size"]) in set(sizes)]
        if first is not None:
            taken: dict[tuple[Any, ...], int] = {}
            kept = []
            for e in entries:  # in map-index order within each group
                group = (e.row["size"], e.row["density"], e.row["seed"])
                if taken.get(group, 0) < first:
                    taken[group] = taken.get(group, 0) + 1
                    kept.append(e)
            entries = kept
        if len(entries) > max_maps:
            raise ConfigError(
                f"{self.path}: {len(entries):,} maps to view, more than --max-maps {max_maps:,} (each map is "
                "one file of DIR/maps/); raise --max-maps, or view a part with --size N or --first K"
            )
        return entries

    # -- writing ---------------------------------------------------------------------------------
    def _columns(self) -> dict[str, dict[str, dict[str, str]]]:
        """The data dictionary of every per-map table and ``maps``, for the page's tooltips."""
        docs = {
            table: {c.name: {"type": c.type, "meaning": c.meaning, "unit": c.unit, "null": c.null} for c in cols}
            for table, cols in STORE_COLUMNS.items()
            if table in (*PER_MAP_TABLES, "maps")
        }
        for name, (type_, meaning, unit, null) in DERIVED_COLUMNS.items():
            docs["examples"][name] = {"type": type_, "meaning": meaning, "unit": unit, "null": null}
        return docs

    def _job_order(self, job_ids: set[str]) -> list[str]:
        rows = self.con.execute("SELECT job_id, size, density, seed, chunk, preset FROM jobs").fetchall()
        keyed = [(r["size"], r["density"], r["seed"], r["chunk"], r["preset"], r["job_id"]) for r in rows]
        return [k[-1] for k in sorted(keyed) if k[-1] in job_ids]

    def _job_tables(
        self, job_id: str, uids: set[str]
    ) -> tuple[dict[str, tuple[str, ...]], dict[str, dict[str, list[tuple[Any, ...]]]]]:
        """One job's rows of :data:`PER_MAP_TABLES` for the maps ``uids``: the columns of each
        table (the key columns left out) and uid -> table -> rows, in store order."""
        out: dict[str, dict[str, list[tuple[Any, ...]]]] = {uid: {} for uid in uids}
        columns: dict[str, tuple[str, ...]] = {}
        for table in PER_MAP_TABLES:
            if table not in self.tables:
                continue
            cur = self.con.execute(f"SELECT * FROM {table} WHERE job_id = ? ORDER BY rowid", (job_id,))
            names = [d[0] for d in cur.description]
            keep = [i for i, n in enumerate(names) if n not in _KEY_COLUMNS]
            columns[table] = tuple(names[i] for i in keep)
            uid_at = names.index("map_uid")
            for row in cur:
                if row[uid_at] in out:
                    out[row[uid_at]].setdefault(table, []).append(tuple(row[i] for i in keep))
        if "spatial" in self.tables:  # ours: recorded with record_spatial = true
            cur = self.con.execute("SELECT * FROM spatial WHERE job_id = ? ORDER BY rowid", (job_id,))
            names = [d[0] for d in cur.description]
            for row in cur:
                record = dict(zip(names, row, strict=True))
                if record["map_uid"] in out:
                    out[record["map_uid"]].setdefault("spatial", [record])
        return columns, out

    def _examples_with_terms(
        self, names: Sequence[str], rows: list[tuple[Any, ...]], attacks: dict[str, float | None], goal: Any
    ) -> tuple[list[str], list[list[Any]]]:
        """``examples`` rows with :data:`DERIVED_COLUMNS` appended: eps of the map and attack,
        F_attack's two terms and their sum, from the stored T_total, end cell and destination."""
        at = {n: i for i, n in enumerate(names)}
        w1 = self.settings["w1"] if self.settings else None
        w2 = self.settings["w2"] if self.settings else None
        out = []
        for row in rows:
            eps = attacks.get(row[at["source"]]) if "source" in at else None
            t_total = row[at["t_total"]] if "t_total" in at else None
            fx = row[at["final_x"]] if "final_x" in at else None
            fy = row[at["final_y"]] if "final_y" in at else None
            distance = late = dterm = total = None
            if fx is not None and fy is not None and goal is not None:
                distance = math.hypot(fx - goal[0], fy - goal[1])
                if w2 is not None:
                    dterm = w2 * distance
            if t_total is not None and eps is not None and w1 is not None:
                late = w1 * max(t_total - eps, 0.0)
            if late is not None and dterm is not None:
                total = late + dterm
            out.append([*row, eps, late, distance, dterm, total])
        return [*names, *DERIVED_COLUMNS], out

    def _grid(self, entry: MapEntry, files: dict[str, Any]) -> tuple[dict[str, Any] | None, str]:
        """The map's grid regenerated (``rows`` of ``#`` and ``.``, start, goal) and a sentence
        on where it came from, or None and why it is not drawn."""
        from gradband.world.map_files import load_map
        from gradband.world.maps import stream_map
        from gradband.world.movingai import map_pair

        row = entry.row
        connectivity = int(self.settings["connectivity"]) if self.settings else 4
        try:
            if row.get("file") is None:
                if row.get("density") is None:
                    return None, "not drawn: the store records no density for this random map"
                gm = stream_map(int(row["size"]), int(row["map_index"]), float(row["density"]), int(row["seed"]))
                origin = (
                    f"map {row['map_index']} of the random stream (size {row['size']}, "
                    f"density {row['density']:g}, seed {row['seed']})"
                )
            else:
                path = str(row["file"])
                if path not in files:
                    try:
                        files[path] = load_map(path)
                    except (GradbandError, OSError, ValueError) as exc:
                        files[path] = f"{exc}"
                loaded = files[path]
                if isinstance(loaded, str):
                    return None, f"not drawn: the map file {path} cannot be read here ({loaded})"
                pair = int(row.get("pair") or 0)
                gm = map_pair(loaded, pair, connectivity, stem=Path(path).stem)
                origin = f"the map file {path}" + (f" with start/destination pair {pair}" if pair else "")
        except (GradbandError, ValueError) as exc:
            return None, f"not drawn: the map cannot be regenerated ({exc})"
        if len(entry.digests) > 1:
            return None, "not drawn: the store's rows of this map record different digests"
        if gm.digest() != row["digest"]:
            return None, f"not drawn: {origin} is not the map the run used (its digest differs from the stored one)"
        rows = ["".join("#" if cell else "." for cell in line) for line in gm.obstacles.tolist()]
        grid = {"height": gm.height, "width": gm.width, "rows": rows, "start": list(gm.start), "goal": list(gm.goal)}
        return grid, f"regenerated from {origin}; its digest matches the stored one"

    def _map_data(
        self, entry: MapEntry, number: int, per_job: Mapping[str, Mapping[str, Any]], files: dict[str, Any]
    ) -> tuple[dict[str, Any], bool, dict[str, Any]]:
        """A map's file content, whether its grid is drawn, and its summary for the index."""
        grid, note = self._grid(entry, files)
        row = entry.row
        goal = (
            (row["goal_x"], row["goal_y"])
            if row.get("goal_x") is not None and row.get("goal_y") is not None
            else (tuple(grid["goal"]) if grid else None)
        )
        presets = [p for _, p, _ in entry.jobs]
        runs, summary = [], {}
        for job_id, preset, seed in entry.jobs:
            tables_of_job = per_job[job_id]
            rows = tables_of_job["rows"].get(entry.uid, {})
            names = tables_of_job["columns"]
            tables: dict[str, Any] = {}
            for table in PER_MAP_TABLES:
                if table not in names:
                    continue
                cols, data = list(names[table]), [list(r) for r in rows.get(table, [])]
                tables[table] = {"columns": cols, "rows": data}
            attack_eps = {}
            if "attacks" in tables:
                a = tables["attacks"]
                s_at, e_at = a["columns"].index("source"), a["columns"].index("epsilon")
                attack_eps = {r[s_at]: _finite(r[e_at]) for r in a["rows"]}
            if "examples" in tables:
                ex = tables["examples"]
                ex["columns"], ex["rows"] = self._examples_with_terms(ex["columns"], ex["rows"], attack_eps, goal)
            label = preset if presets.count(preset) == 1 else f"{preset}, seed {seed}"
            spatial, spatial_note = None, NOT_RECORDED
            if rows.get("spatial"):
                spatial, spatial_note = spatial_data(rows["spatial"][0], grid)
            runs.append(
                {
                    "job_id": job_id,
                    "preset": preset,
                    "seed": seed,
                    "label": label,
                    "tables": tables,
                    "spatial": spatial,
                    "spatial_note": spatial_note,
                }
            )
            summary[label] = _run_summary(tables)
        data = {"uid": entry.uid, "number": number, "grid": grid, "grid_note": note, "map": row, "runs": runs}
        return data, grid is not None, summary

    def write(self, entries: Sequence[MapEntry], out: str | Path, *, max_maps: int = DEFAULT_MAX_MAPS) -> ViewResult:
        """Write the page of ``entries`` (from :meth:`select`) into the directory ``out``:
        ``maps/NNNNNN.js`` per map, streamed job by job (a map's file is written once every job of
        it is read), then ``index.html``. ``max_maps`` is the cap the page states."""
        out = Path(out)
        if len(entries) > max_maps:
            raise ConfigError(f"{len(entries):,} maps to write, more than --max-maps {max_maps:,}")
        numbers = {e.uid: i for i, e in enumerate(entries)}
        by_uid = {e.uid: e for e in entries}
        job_maps: dict[str, set[str]] = {}
        for e in entries:
            for job_id, _, _ in e.jobs:
                job_maps.setdefault(job_id, set()).add(e.uid)
        left = {e.uid: len(e.jobs) for e in entries}
        per_job: dict[str, dict[str, Any]] = {}
        files: dict[str, Any] = {}
        listing: list[dict[str, Any] | None] = [None] * len(entries)
        written = drawn = 0
        not_drawn: list[str] = []
        for job_id in self._job_order(set(job_maps)):
            columns, rows = self._job_tables(job_id, job_maps[job_id])
            per_job[job_id] = {"columns": columns, "rows": rows}
            for uid in sorted(job_maps[job_id], key=numbers.__getitem__):
                left[uid] -= 1
                if left[uid]:
                    continue
                entry = by_uid[uid]
                data, is_drawn, summary = self._map_data(entry, numbers[uid], per_job, files)
                name = f"maps/{numbers[uid]:06d}.js"
                text = f"window.__gradband_map({script_json(data)});\n"
                atomic_write_text(out / name, text)
                written += len(text.encode("utf-8"))
                drawn += is_drawn
                if not is_drawn:
                    not_drawn.append(f"{uid}: {data['grid_note']}")
                listing[numbers[uid]] = _listing(entry, name, summary, is_drawn)
                for j, _, _ in entry.jobs:  # free what no later map needs
                    per_job[j]["rows"].pop(uid, None)
        notes = []
        if not_drawn:
            notes.append(f"{len(not_drawn)} of {len(entries)} maps not drawn (first: {not_drawn[0]})")
        if self.settings is None:
            notes.append(f"F_attack's terms not computed: {self.settings_note}")
        index = {
            "format": 1,
            "source": str(self.path),
            "kind": self.kind,
            "run": self._run_line(),
            "settings": self.settings,
            "settings_note": self.settings_note,
            "jobs": self._jobs(),
            "columns": self._columns(),
            "not_stored": [list(p) for p in NOT_STORED],
            "cap": {"max_maps": max_maps, "maps": len(entries), "drawn": drawn},
            "maps": [m for m in listing if m is not None],
        }
        page = page_text(index)
        atomic_write_text(out / "index.html", page)
        written += len(page.encode("utf-8"))
        return ViewResult(out / "index.html", len(entries), drawn, tuple(notes), written)


def spatial_data(row: Mapping[str, Any], grid: Mapping[str, Any] | None) -> tuple[dict[str, Any] | None, str]:
    """A ``spatial`` row (:mod:`gradband.experiments.spatial`) decoded for the page: the value map
    (rows of numbers, 4 significant digits), the band's cells (rows of ``0`` / ``1``), the
    descent, the gradient function and the band's bounds (lists of points ``[x, y]``), the clean
    path (cells), or None and why not (a value of the wrong size, a map of another shape)."""
    from gradband.experiments.spatial import decode_cells, decode_mask, decode_points, decode_values

    h, w = int(row["height"]), int(row["width"])
    if grid is not None and (grid["height"], grid["width"]) != (h, w):
        return (
            None,
            f"not drawn: the recorded spatial data is of a {h} x {w} map, the grid is {grid['height']} x {grid['width']}",
        )
    try:
        values = decode_values(str(row["value_map"]), h, w)
        band = decode_mask(str(row["band_cells"]), h, w)
        data = {
            "height": h,
            "width": w,
            "values": [[float(f"{v:.4g}") for v in line] for line in values.tolist()],
            "band": ["".join("1" if c else "0" for c in line) for line in band.tolist()],
            "descent": [list(p) for p in decode_points(str(row["descent"]))],
            "curve": [list(p) for p in decode_points(str(row["curve"]))],
            "upper": [list(p) for p in decode_points(str(row["band_upper"]))],
            "lower": [list(p) for p in decode_points(str(row["band_lower"]))],
            "band_case": row["band_case"],
            "coefficients": row["coefficients"],
            "clean_path": [list(c) for c in decode_cells(str(row["clean_path"]))],
        }
    except ValueError as exc:
        return None, f"not drawn: the recorded spatial data cannot be read ({exc})"
    return data, "recorded by the sweep (record_spatial = true)"


def _run_summary(tables: Mapping[str, Any]) -> dict[str, Any]:
    """A job's line in the map list: the clean agent well trained, CDG's precision."""
    out: dict[str, Any] = {"well_trained": None, "precision": None}
    agents = tables.get("agents")
    if agents and agents["rows"]:
        out["well_trained"] = agents["rows"][0][agents["columns"].index("well_trained")]
    attacks = tables.get("attacks")
    if attacks:
        s_at, p_at = attacks["columns"].index("source"), attacks["columns"].index("precision")
        out["precision"] = next((_finite(r[p_at]) for r in attacks["rows"] if r[s_at] == "cdg"), None)
    return out


def _listing(entry: MapEntry, file: str, summary: dict[str, Any], drawn: bool) -> dict[str, Any]:
    row = entry.row
    return {
        "uid": entry.uid,
        "file": file,
        "size": row["size"],
        "height": row["height"],
        "width": row["width"],
        "density": row["density"],
        "seed": row["seed"],
        "map_index": row["map_index"],
        "name": row["name"],
        "map_file": row.get("file"),
        "kind": row.get("kind"),
        "drawn": drawn,
        "runs": summary,
    }
