"""``docs/layout.md`` ("Where things are") names exactly the modules under ``src/gradband``; the
README keeps its two commands, its quick-start, its findings and a map of the docs that exist."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "gradband"


def listed_layout() -> dict[str, set[str]]:
    """Package (``""`` for the core) -> module names, from docs/layout.md's ``text`` block."""
    section = (ROOT / "docs" / "layout.md").read_text(encoding="utf-8")
    block = re.search(r"```text\n(.*?)```", section, re.S)
    assert block, "docs/layout.md: no ```text block"
    layout: dict[str, set[str]] = {}
    for line in block.group(1).splitlines():
        head, _, names = line.partition(" ")
        package = "" if head == "(core)" else head.rstrip("/")
        layout[package] = {n.strip() for n in names.split(",") if n.strip()}
    return layout


def actual_layout() -> dict[str, set[str]]:
    layout = {"": {p.stem for p in PACKAGE.glob("*.py") if not p.stem.startswith("__")}}
    for pkg in sorted(p for p in PACKAGE.iterdir() if (p / "__init__.py").exists()):
        layout[pkg.name] = {p.stem for p in pkg.glob("*.py") if p.stem != "__init__"}
    return layout


def test_readme_lists_every_module_and_no_other() -> None:
    listed, actual = listed_layout(), actual_layout()
    assert listed.keys() == actual.keys(), f"packages: README {sorted(listed)} vs src {sorted(actual)}"
    for package, modules in actual.items():
        where = package or "(core)"
        assert listed[package] == modules, (
            f"{where}: missing from README {sorted(modules - listed[package])}, "
            f"not in src {sorted(listed[package] - modules)}"
        )


def test_readme_order_is_the_layer_order() -> None:
    """The list is in the order of the layers that tests/test_layers.py enforces."""
    from test_layers import LAYERS

    order = [p for p in listed_layout() if p]
    assert order == [layer for layer in LAYERS if layer in order]


def test_readme_test_command_is_what_ci_runs() -> None:
    """The README's "Set up and run the tests" command is, verbatim, the line of ``.ci/run``
    under its "the README's test command, verbatim" marker."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    section = text.split("Set up and run the tests", 1)[1]
    block = re.search(r"```bash\n(.*?)\n```", section, re.S)
    assert block, "README: no ```bash block after 'Set up and run the tests'"
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8").splitlines()
    marker = next(i for i, line in enumerate(ci) if "the README's test command, verbatim" in line)
    assert ci[marker + 1] == block.group(1).strip()


def test_readme_is_the_front_door_and_its_doc_links_exist() -> None:
    """The README holds the two commands, the quick-start, the findings and the map of the docs;
    the reference lives in docs/ (issue 30), and every file the README links to exists."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    sections = re.findall(r"(?m)^## (.+)$", text)
    assert sections == ["Two commands for a fresh machine", "Python quick-start", "Documentation", "What we find"]
    links = re.findall(r"\]\(([^)#]+)\)", text)
    assert {"docs/cli.md", "docs/choices.md", "docs/layout.md", "docs/paper.md"} <= set(links)
    for link in links:
        if "://" not in link:
            assert (ROOT / link).exists(), link
