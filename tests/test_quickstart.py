"""The README's "Python quick-start" block runs as written (so README and code cannot drift)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import gradband

README = Path(__file__).resolve().parent.parent / "README.md"
SRC = str(Path(gradband.__file__).resolve().parent.parent)


def quickstart_code() -> str:
    """The first ```python block of the README's "## Python quick-start" section."""
    text = README.read_text(encoding="utf-8")
    section = re.search(r"^## Python quick-start\n(.*?)(?=^## )", text, re.M | re.S)
    assert section is not None, "README.md has no '## Python quick-start' section"
    block = re.search(r"^```python\n(.*?)^```", section.group(1), re.M | re.S)
    assert block is not None, "the quick-start section has no ```python block"
    return block.group(1)


def test_quickstart_block_is_short_and_uses_the_front_door() -> None:
    code = quickstart_code()
    lines = [ln for ln in code.splitlines() if ln.strip()]
    assert len(lines) <= 14
    imports = [ln for ln in lines if ln.startswith(("import ", "from "))]
    assert imports == ["import gradband as gb"]
    names = set(re.findall(r"\bgb\.(\w+)", code))
    assert names <= set(gradband.__all__), names - set(gradband.__all__)


def test_quickstart_runs(tmp_path: Path) -> None:
    env = {
        **os.environ,
        "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "OMP_NUM_THREADS": "1",  # as the rest of the suite (conftest.py)
    }
    out = subprocess.run(
        [sys.executable, "-W", "error", "-c", quickstart_code()],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=False,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert len(lines) == 4, out.stdout
    assert lines[0] == "well trained: [True, True, True, True]"
    ci = r"\d+\.\d % \[\d+\.\d, \d+\.\d\]"
    assert re.fullmatch(rf"mean generation precision \(over maps, Student-t\): {ci}", lines[1]), lines[1]
    assert re.fullmatch(rf"pooled success rate \(all valid examples, Wilson\): {ci}", lines[2]), lines[2]
    assert re.fullmatch(rf"pooled immune rate \(1:N, held-out examples, Wilson\): {ci}", lines[3]), lines[3]
    assert list(tmp_path.iterdir()) == []  # it writes nothing
