"""The package's layers, checked on the source: no module imports from a higher layer and no
import cycle exists between modules (function-level imports included, within a package too).

Order, bottom to top: core (every bottom-level module ``gradband.<name>``: errors, atomic,
stats, files, settings and any added later) < world < agents < attack < defence < experiments <
report < cli. ``gradband/__init__.py`` (the front door, which re-exports from every layer) and
``gradband/__main__.py`` are exempt from the order. A module that imports a name from the front
door depends on the module the front door takes that name from; a name the front door defines
itself (``__version__``) is an edge to the front door. The cycle check sees the front door's
module-level imports (run whenever any module of the package is imported), not its lazy ones
(inside functions: run only when a name is first asked for).

The checker reads every ``import``, ``from ... import`` (relative ones resolved) and
``importlib.import_module("<constant>")`` anywhere in a module: top level, functions, classes,
``if TYPE_CHECKING:`` blocks.
"""

from __future__ import annotations

import ast
import textwrap
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGE = "gradband"
# Subpackages, bottom to top; core (the bottom-level modules) is below all of them.
LAYERS: tuple[str, ...] = ("world", "agents", "attack", "defence", "experiments", "report", "cli")
CORE = "core"
# Cycles known today, to be fixed where they are (not in this test): each (importer, imported)
# edge here is left out of the cycle check, and the check fails once the edge is gone or no
# longer closes a cycle, so that the entry is removed with the cycle.
KNOWN_CYCLE_EDGES: frozenset[tuple[str, str]] = frozenset()


@dataclass(frozen=True)
class Module:
    """One module of the package: its dotted name, its file and whether it is a package's ``__init__``."""

    name: str
    path: Path
    is_package: bool


@dataclass(frozen=True)
class Edge:
    """One import statement: ``importer`` imports ``imported``, at ``path``:``line``."""

    importer: str
    imported: str
    path: str
    line: int
    type_only: bool = False  # inside ``if TYPE_CHECKING:``

    def __str__(self) -> str:
        note = " (under TYPE_CHECKING)" if self.type_only else ""
        return f"{self.path}:{self.line}: {self.importer} -> {self.imported}{note}"


class UnknownPackageError(AssertionError):
    """A subpackage that has no place in :data:`LAYERS`."""


def discover(src: Path, package: str = PACKAGE) -> dict[str, Module]:
    """Every module under ``src/<package>``, by dotted name (a package by its own name)."""
    modules: dict[str, Module] = {}
    for path in sorted((src / package).rglob("*.py")):
        parts = list(path.relative_to(src).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts.pop()
        name = ".".join(parts)
        modules[name] = Module(name, path, is_package)
    return modules


def resolve(name: str, modules: Mapping[str, Module]) -> str | None:
    """The module of ``modules`` that importing dotted ``name`` names (its longest known prefix),
    or None for a name outside the package."""
    parts = name.split(".")
    while parts:
        candidate = ".".join(parts)
        if candidate in modules:
            return candidate
        parts.pop()
    return None


def _absolute(node: ast.ImportFrom, module: Module) -> str:
    """The absolute module name of a ``from`` import, relative ones resolved against ``module``."""
    if node.level == 0:
        return node.module or ""
    base = module.name.split(".")
    if not module.is_package:
        base.pop()
    if node.level > 1:
        base = base[: len(base) - (node.level - 1)]
    return ".".join([*base, node.module] if node.module else base)


def front_door_exports(modules: Mapping[str, Module], package: str = PACKAGE) -> dict[str, str]:
    """Name -> module, for each name the front door (``<package>/__init__.py``) takes from a
    module of the package by a ``from ... import`` anywhere in its source (lazy imports too)."""
    door = modules.get(package)
    if door is None:
        return {}
    exports: dict[str, str] = {}
    for node in ast.walk(ast.parse(door.path.read_text(encoding="utf-8"), str(door.path))):
        if isinstance(node, ast.ImportFrom):
            source = _absolute(node, door)
            for alias in node.names:
                target = resolve(f"{source}.{alias.name}", modules) or resolve(source, modules)
                if target is not None and target != package:
                    exports[alias.asname or alias.name] = target
    return exports


def _import_module_target(node: ast.Call) -> str | None:
    """The constant module name of an ``importlib.import_module("...")`` call, if it is one."""
    func = node.func
    named = (isinstance(func, ast.Attribute) and func.attr == "import_module") or (
        isinstance(func, ast.Name) and func.id == "import_module"
    )
    if named and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
        return node.args[0].value
    return None


def _is_type_checking(test: ast.expr) -> bool:
    """Whether an ``if`` test is ``TYPE_CHECKING`` or ``typing.TYPE_CHECKING``."""
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _walk(tree: ast.AST, into_functions: bool) -> Iterator[tuple[ast.AST, bool]]:
    """Every node of ``tree`` with whether it lies under ``if TYPE_CHECKING:``; without the
    bodies of functions and lambdas when ``into_functions`` is false."""
    todo: list[tuple[ast.AST, bool]] = [(tree, False)]
    while todo:
        node, type_only = todo.pop()
        yield node, type_only
        if not into_functions and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            todo.append((node.test, type_only))
            todo.extend((child, True) for child in node.body)
            todo.extend((child, type_only) for child in node.orelse)
        else:
            todo.extend((child, type_only) for child in ast.iter_child_nodes(node))


def imports_of(
    module: Module, modules: Mapping[str, Module], exports: Mapping[str, str], src: Path = SRC, package: str = PACKAGE
) -> list[Edge]:
    """The edges from ``module`` to other modules of the package, one per imported module and
    statement (self-imports and imports from outside the package left out; for the front door
    only its module-level imports)."""
    tree = ast.parse(module.path.read_text(encoding="utf-8"), str(module.path))
    where = (
        module.path.relative_to(src.parent).as_posix() if module.path.is_relative_to(src.parent) else str(module.path)
    )
    edges: list[Edge] = []
    for node, type_only in _walk(tree, into_functions=module.name != package):
        targets: list[str | None] = []
        if isinstance(node, ast.Import):
            targets = [resolve(alias.name, modules) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            source = _absolute(node, module)
            for alias in node.names:
                if alias.name != "*" and f"{source}.{alias.name}" in modules:
                    targets.append(f"{source}.{alias.name}")
                elif source == package and alias.name in exports:
                    targets.append(exports[alias.name])
                else:
                    targets.append(resolve(source, modules))
        elif isinstance(node, ast.Call):
            target = _import_module_target(node)
            if target is not None:
                targets = [resolve(target, modules)]
        for target in targets:
            edge = Edge(module.name, target, where, getattr(node, "lineno", 0), type_only) if target else None
            if edge is not None and target != module.name and edge not in edges:
                edges.append(edge)
    return sorted(edges, key=lambda e: (e.path, e.line, e.imported))


def import_graph(src: Path = SRC, package: str = PACKAGE) -> tuple[dict[str, Module], list[Edge]]:
    """The package's modules and every import edge between them."""
    modules = discover(src, package)
    exports = front_door_exports(modules, package)
    edges = [e for m in modules.values() for e in imports_of(m, modules, exports, src, package)]
    return modules, edges


def layer_of(module: Module, package: str = PACKAGE, layers: Sequence[str] = LAYERS) -> str | None:
    """``CORE``, a name of ``layers``, or None for the exempt front door and ``__main__``.

    Raises :class:`UnknownPackageError` for a module of a subpackage not in ``layers``."""
    parts = module.name.split(".")
    if module.name in (package, f"{package}.__main__"):
        return None
    if len(parts) == 2 and not module.is_package:
        return CORE
    if parts[1] in layers:
        return parts[1]
    raise UnknownPackageError(
        f"{module.path}: module {module.name} is in package {package}.{parts[1]}, which has no layer: "
        f"place {parts[1]!r} in LAYERS ({' < '.join((CORE, *layers))}) in tests/test_layers.py"
    )


def layer_violations(
    modules: Mapping[str, Module], edges: Iterable[Edge], package: str = PACKAGE, layers: Sequence[str] = LAYERS
) -> list[str]:
    """One line per edge that imports from a higher layer (exempt modules neither checked as
    importers nor as imported)."""
    rank = {name: i for i, name in enumerate((CORE, *layers))}
    out = []
    for e in edges:
        low, high = layer_of(modules[e.importer], package, layers), layer_of(modules[e.imported], package, layers)
        if low is not None and high is not None and rank[high] > rank[low]:
            out.append(f"{e} ({low} imports from the higher layer {high})")
    return out


def import_cycles(edges: Iterable[Edge]) -> list[list[Edge]]:
    """The import cycles: for each strongly connected component of more than one module (found
    with Tarjan's algorithm, iteratively), every edge between two of its modules."""
    edges = list(edges)
    graph: dict[str, list[str]] = {}
    for e in edges:
        graph.setdefault(e.importer, []).append(e.imported)
        graph.setdefault(e.imported, [])
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[set[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, 0)]
        while work:
            node, i = work.pop()
            if i == 0:
                index[node] = low[node] = len(index)
                stack.append(node)
                on_stack.add(node)
            if i < len(graph[node]):
                work.append((node, i + 1))
                nxt = graph[node][i]
                if nxt not in index:
                    work.append((nxt, 0))
                elif nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
                continue
            if work:  # node is done: its parent's continuation is on top
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    components.append(component)
    cycles = [[e for e in edges if e.importer in c and e.imported in c] for c in components]
    return sorted((sorted(c, key=lambda e: (e.importer, e.line, e.imported)) for c in cycles), key=lambda c: str(c[0]))


def describe_cycles(cycles: Iterable[Sequence[Edge]]) -> list[str]:
    """One paragraph per cycle: its modules, then each of its edges with file and line."""
    out = []
    for cycle in cycles:
        names = sorted({e.importer for e in cycle})
        out.append("cycle among " + ", ".join(names) + ":\n" + "\n".join(f"    {e}" for e in cycle))
    return out


# --- the package itself -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def graph() -> tuple[dict[str, Module], list[Edge]]:
    """The real package's import graph."""
    return import_graph()


def test_the_graph_is_read(graph: tuple[dict[str, Module], list[Edge]]) -> None:
    """The parser sees the package: modules of every layer and a known edge (so an empty graph
    cannot pass the checks below)."""
    modules, edges = graph
    assert {"gradband.errors", "gradband.agents.fused", "gradband.cli.main"} <= set(modules)
    seen = {(e.importer, e.imported) for e in edges}
    assert ("gradband.agents.fused", "gradband.world.vec_env") in seen
    assert len(edges) > 50


def test_every_module_has_a_layer(graph: tuple[dict[str, Module], list[Edge]]) -> None:
    """Each module is core, in one of LAYERS, or the exempt front door / ``__main__``."""
    modules, _ = graph
    problems = []
    for module in modules.values():
        try:
            layer_of(module)
        except UnknownPackageError as exc:
            problems.append(str(exc))
    assert not problems, "\n".join(problems)


def test_no_import_from_a_higher_layer(graph: tuple[dict[str, Module], list[Edge]]) -> None:
    modules, edges = graph
    problems = layer_violations(modules, edges)
    assert not problems, "imports from a higher layer:\n" + "\n".join(problems)


def test_no_import_cycle(graph: tuple[dict[str, Module], list[Edge]]) -> None:
    _, edges = graph
    cycles = import_cycles(e for e in edges if (e.importer, e.imported) not in KNOWN_CYCLE_EDGES)
    assert not cycles, "import cycles:\n" + "\n".join(describe_cycles(cycles))


def test_known_cycles_are_still_there(graph: tuple[dict[str, Module], list[Edge]]) -> None:
    """Each entry of KNOWN_CYCLE_EDGES is still an edge on a cycle (else: remove the entry)."""
    _, edges = graph
    on_cycles = {(e.importer, e.imported) for cycle in import_cycles(edges) for e in cycle}
    stale = sorted(KNOWN_CYCLE_EDGES - on_cycles)
    assert not stale, f"no longer on an import cycle, remove from KNOWN_CYCLE_EDGES: {stale}"


# --- the checker, on small fake packages --------------------------------------------------------


def write_tree(root: Path, files: Mapping[str, str]) -> Path:
    """Write ``files`` (path under ``root/src`` -> source) and return ``root/src``."""
    src = root / "src"
    for rel, text in files.items():
        path = src / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
    return src


FAKE_LAYERED = {
    "gradband/__init__.py": """\
        from gradband.world.maps import GridMap
        __version__ = "0"

        def __getattr__(name):
            if name == "main":
                from gradband.cli.main import main  # lazy: not an edge of the graph
                return main
            raise AttributeError(name)
        """,
    "gradband/__main__.py": "from gradband.cli.main import main\n",
    "gradband/errors.py": "class E(Exception): ...\n",
    "gradband/newcore.py": "from gradband import errors\n",
    "gradband/world/__init__.py": "",
    "gradband/world/maps.py": "from gradband.errors import E\n",
    "gradband/world/env.py": """\
        from . import maps
        from .maps import *
        """,
    "gradband/agents/__init__.py": "",
    "gradband/agents/a2c.py": """\
        import gradband.world.env
        from gradband import __version__
        from typing import TYPE_CHECKING
        if TYPE_CHECKING:
            from gradband.world.maps import GridMap
        """,
    "gradband/cli/__init__.py": "",
    "gradband/cli/main.py": "from gradband.agents import a2c\n",
}


def test_checker_reads_every_import_form(tmp_path: Path) -> None:
    src = write_tree(tmp_path, FAKE_LAYERED)
    modules, edges = import_graph(src)
    seen = {(e.importer, e.imported) for e in edges}
    assert seen == {
        ("gradband", "gradband.world.maps"),
        ("gradband.__main__", "gradband.cli.main"),
        ("gradband.newcore", "gradband.errors"),  # from gradband import <module>
        ("gradband.world.maps", "gradband.errors"),
        ("gradband.world.env", "gradband.world.maps"),  # relative, twice, one edge per line
        ("gradband.agents.a2c", "gradband.world.env"),
        ("gradband.agents.a2c", "gradband"),  # a name the front door defines itself
        ("gradband.agents.a2c", "gradband.world.maps"),  # under TYPE_CHECKING
        ("gradband.cli.main", "gradband.agents.a2c"),  # from <package> import <module>
    }
    env_lines = sorted(e.line for e in edges if e.importer == "gradband.world.env")
    assert env_lines == [1, 2]
    assert [e.imported for e in edges if e.type_only] == ["gradband.world.maps"]
    assert [e.line for e in edges if e.type_only] == [5]
    assert layer_of(modules["gradband.newcore"]) == CORE  # an unknown bottom-level module is core
    assert layer_of(modules["gradband"]) is None and layer_of(modules["gradband.__main__"]) is None
    # __main__ imports from cli and is exempt; the rest respects the order; no cycle.
    assert layer_violations(modules, edges) == []
    assert import_cycles(edges) == []


def test_checker_names_an_upward_edge(tmp_path: Path) -> None:
    files = dict(FAKE_LAYERED)
    files["gradband/world/render.py"] = """\
        def draw():
            from gradband.agents.a2c import train  # function-level
        """
    files["gradband/stats.py"] = "from gradband import GridMap, main\n"  # via the front door
    modules, edges = import_graph(write_tree(tmp_path, files))
    problems = layer_violations(modules, edges)
    assert problems == [
        "src/gradband/stats.py:1: gradband.stats -> gradband.cli.main (core imports from the higher layer cli)",
        "src/gradband/stats.py:1: gradband.stats -> gradband.world.maps (core imports from the higher layer world)",
        "src/gradband/world/render.py:2: gradband.world.render -> gradband.agents.a2c "
        "(world imports from the higher layer agents)",
    ]


def test_checker_finds_a_cycle_within_a_package(tmp_path: Path) -> None:
    files = dict(FAKE_LAYERED)
    files["gradband/world/maps.py"] = """\
        from gradband.errors import E

        def load():
            import importlib
            return importlib.import_module("gradband.world.env")
        """
    modules, edges = import_graph(write_tree(tmp_path, files))
    assert layer_violations(modules, edges) == []
    cycles = import_cycles(edges)
    assert [[str(e) for e in c] for c in cycles] == [
        [
            "src/gradband/world/env.py:1: gradband.world.env -> gradband.world.maps",
            "src/gradband/world/env.py:2: gradband.world.env -> gradband.world.maps",
            "src/gradband/world/maps.py:5: gradband.world.maps -> gradband.world.env",
        ]
    ]
    assert describe_cycles(cycles)[0].startswith("cycle among gradband.world.env, gradband.world.maps:\n    src/")


def test_checker_finds_a_cycle_through_the_front_door(tmp_path: Path) -> None:
    files = dict(FAKE_LAYERED)
    files["gradband/world/maps.py"] = "from gradband import __version__\n"
    _, edges = import_graph(write_tree(tmp_path, files))
    cycles = import_cycles(edges)
    assert len(cycles) == 1
    assert {(e.importer, e.imported) for e in cycles[0]} == {
        ("gradband", "gradband.world.maps"),
        ("gradband.world.maps", "gradband"),
    }


def test_checker_finds_a_long_cycle_once() -> None:
    edges = [
        Edge("a", "b", "a.py", 1),
        Edge("b", "c", "b.py", 1),
        Edge("c", "a", "c.py", 1),
        Edge("c", "d", "c.py", 2),
        Edge("d", "e", "d.py", 1),
        Edge("e", "d", "e.py", 1),
    ]
    cycles = import_cycles(edges)
    assert sorted(" ".join(e.importer for e in c) for c in cycles) == ["a b c", "d e"]


def test_checker_rejects_a_package_of_no_layer(tmp_path: Path) -> None:
    files = dict(FAKE_LAYERED)
    files["gradband/plugins/__init__.py"] = ""
    files["gradband/plugins/extra.py"] = "from gradband.errors import E\n"
    modules, edges = import_graph(write_tree(tmp_path, files))
    with pytest.raises(UnknownPackageError, match=r"gradband\.plugins, which has no layer: place 'plugins' in LAYERS"):
        layer_violations(modules, edges)


# --- the agent interface is the seam ----------------------------------------------------------
#: What the layers above ``agents`` may import from it: the agent interface, the evaluation API
#: that takes any agent (``rollout``, ``value_map``), retraining any agent by its own algorithm,
#: loading an agent, and the settings.
AGENT_SEAM: frozenset[str] = frozenset(
    {
        "gradband.agents.interface",
        "gradband.agents.evaluate",
        "gradband.agents.retraining",
        "gradband.agents.loading",
        "gradband.agents.config",
    }
)
#: The packages that must reach agents through :data:`AGENT_SEAM` only (they call the protocol,
#: never a concrete network class).
SEAM_PACKAGES: tuple[str, ...] = ("gradband.attack", "gradband.defence", "gradband.experiments")
#: Edges past the seam known today, to be moved behind the interface where they are: the defences
#: retrain gradband's own per-map networks with its batched trainer (any other agent is retrained
#: through ``gradband.agents.retraining``: ``gradband.defence.any_agent``), and the pipeline trains
#: them. The check fails once an edge is gone, so that its entry is removed.
KNOWN_SEAM_EDGES: frozenset[tuple[str, str]] = frozenset(
    {
        ("gradband.defence.certified", "gradband.agents.models"),
        ("gradband.defence.compare", "gradband.agents.a2c"),
        ("gradband.defence.compare", "gradband.agents.models"),
        ("gradband.defence.defend", "gradband.agents.a2c"),
        ("gradband.defence.defend", "gradband.agents.models"),
        ("gradband.defence.gradient_regularisation", "gradband.agents.a2c"),
        ("gradband.defence.gradient_regularisation", "gradband.agents.models"),
        ("gradband.defence.iterated", "gradband.agents.a2c"),
        ("gradband.defence.iterated", "gradband.agents.models"),
        ("gradband.defence.records", "gradband.agents.a2c"),
        ("gradband.defence.records", "gradband.agents.models"),
        ("gradband.defence.retrain", "gradband.agents.a2c"),
        ("gradband.defence.retrain", "gradband.agents.models"),
        ("gradband.experiments.pipeline", "gradband.agents.a2c"),
        ("gradband.experiments.pipeline", "gradband.agents.critic_quality"),
    }
)


def _past_the_seam(edges: Iterable[Edge]) -> set[tuple[str, str]]:
    return {
        (e.importer, e.imported)
        for e in edges
        if e.importer.startswith(SEAM_PACKAGES)
        and e.imported.startswith("gradband.agents.")
        and e.imported not in AGENT_SEAM
    }


def test_attacks_defences_and_experiments_call_the_agent_interface(graph: tuple[dict[str, Module], list[Edge]]) -> None:
    """``attack/`` (and, but for the known edges, ``defence/`` and ``experiments/``) import from
    ``agents`` only the interface, the evaluation API, loading and the settings."""
    _, edges = graph
    new = sorted(_past_the_seam(edges) - KNOWN_SEAM_EDGES)
    assert not new, "imports past the agent interface:\n" + "\n".join(f"    {a} -> {b}" for a, b in new)
    assert not any(a.startswith("gradband.attack") for a, _ in KNOWN_SEAM_EDGES)


def test_known_seam_edges_are_still_there(graph: tuple[dict[str, Module], list[Edge]]) -> None:
    _, edges = graph
    stale = sorted(KNOWN_SEAM_EDGES - _past_the_seam(edges))
    assert not stale, f"no longer past the agent interface, remove from KNOWN_SEAM_EDGES: {stale}"
