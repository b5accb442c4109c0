"""Tests of the package's front door (``gradband/__init__.py``) and the Gymnasium registration.

What ``import gradband`` imports is checked in fresh interpreters (this process has long since
imported torch and matplotlib through other tests).
"""

from __future__ import annotations

import ast
import importlib
import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import pytest
from gymnasium.utils.env_checker import check_env

import gradband
from gradband.world.env import GridPathEnv, register_envs
from gradband.world.maps import generate_random_map
from gradband.world.registration import ENTRY_POINT, ENV_ID

INIT = Path(gradband.__file__)
SRC = str(INIT.parent.parent)
EAGER = {"__version__", "GradbandError", "MapError", "CheckpointError", "ConfigError"}
HEAVY = ("torch", "matplotlib", "scipy", "numba")


def fresh(code: str) -> dict[str, object]:
    """Run ``code`` in a new interpreter (warnings are errors) and return the JSON it prints last."""
    env = {**os.environ, "PYTHONPATH": SRC + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run(
        [sys.executable, "-W", "error", "-c", code], env=env, capture_output=True, text=True, check=False, timeout=120
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


def loaded_json(modules: tuple[str, ...]) -> str:
    """Code that prints which of ``modules`` are imported, as JSON."""
    return f"json.dumps({{m: m in sys.modules for m in {modules!r}}})"


# ---------------------------------------------------------------------------------------------
# The public names
# ---------------------------------------------------------------------------------------------
def test_every_public_name_resolves() -> None:
    assert len(gradband.__all__) == len(set(gradband.__all__))
    assert set(gradband.__all__) == EAGER | set(gradband._LAZY)
    for name in gradband.__all__:
        value = getattr(gradband, name)
        assert value is not None, name
        if name in gradband._LAZY:
            # The name is the module's own object, and documented.
            assert value is getattr(importlib.import_module(gradband._LAZY[name]), name)
            if callable(value):
                assert value.__doc__, f"{name} has no docstring"
    assert set(gradband.__all__) <= set(dir(gradband))
    # The package docstring lists every public name (besides the version).
    assert all(name in (gradband.__doc__ or "") for name in gradband.__all__ if name != "__version__")


def test_unknown_attribute_raises_attribute_error() -> None:
    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        _ = gradband.no_such_name  # type: ignore[attr-defined]
    assert not hasattr(gradband, "ValidationConfigTypo")


def test_type_checking_imports_match_the_lazy_table() -> None:
    """The ``if TYPE_CHECKING:`` imports (static typing) name the same modules as ``_LAZY``."""
    tree = ast.parse(INIT.read_text(encoding="utf-8"))
    block = next(node for node in tree.body if isinstance(node, ast.If) and ast.unparse(node.test) == "TYPE_CHECKING")
    static = {
        alias.asname or alias.name: node.module
        for node in block.body
        if isinstance(node, ast.ImportFrom)
        for alias in node.names
    }
    assert static == gradband._LAZY


def test_error_classes() -> None:
    for name in ("MapError", "CheckpointError", "ConfigError", "SweepError", "StoreError"):
        assert issubclass(getattr(gradband, name), gradband.GradbandError)


# ---------------------------------------------------------------------------------------------
# What importing costs
# ---------------------------------------------------------------------------------------------
def test_import_gradband_is_light() -> None:
    loaded = fresh(f"import json, sys, gradband; print({loaded_json(HEAVY + ('gradband.world.env', 'gymnasium'))})")
    assert loaded == {
        "torch": False,
        "matplotlib": False,
        "scipy": False,
        "numba": False,
        "gradband.world.env": False,  # registration names the class by path; make imports it
        "gymnasium": True,  # the registration (package docstring)
    }


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("GridMap", set()),
        ("load_map", set()),
        ("EnvConfig", set()),
        ("SweepConfig", set()),
        ("run_sweep", set()),
        ("generate_examples", {"scipy"}),
        ("train_agents", {"torch"}),
        ("validate", {"torch", "scipy"}),
        ("write_report", {"matplotlib", "scipy"}),
    ],
)
def test_first_access_imports_only_what_it_needs(name: str, expected: set[str]) -> None:
    loaded = fresh(f"import json, sys, gradband; gradband.{name}; print({loaded_json(HEAVY)})")
    assert {m for m, on in loaded.items() if on} == expected


# ---------------------------------------------------------------------------------------------
# Gymnasium registration
# ---------------------------------------------------------------------------------------------
def test_registered_on_import() -> None:
    spec = gymnasium.registry[ENV_ID]
    assert spec.entry_point == ENTRY_POINT
    env = gymnasium.make("gradband/GridPath-v0", size=10)
    assert isinstance(env.unwrapped, GridPathEnv)
    assert env.unwrapped.map == generate_random_map(10, 0.1, 0)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["position"] == (0, 0)
    env.close()


def test_made_env_passes_check_env() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make("gradband/GridPath-v0", size=8, density=0.2, map_seed=3)
        check_env(env.unwrapped)
        env.close()


def test_registration_is_idempotent_without_warning() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        register_envs()
        importlib.reload(importlib.import_module("gradband.world.registration"))
        env = gymnasium.make("gradband.world.registration:gradband/GridPath-v0", size=6)
        env.close()
    assert gymnasium.registry[ENV_ID].entry_point == ENTRY_POINT


@pytest.mark.parametrize(
    "code",
    [
        "import gradband, gymnasium",  # gradband first (Minigrid style)
        "import gymnasium, gradband",  # gymnasium already loaded
        "import gymnasium, gradband.world.registration, gradband.world.env as e; e.register_envs()",
    ],
)
def test_make_in_a_fresh_interpreter(code: str) -> None:
    # -W error: a second registration would warn "Overriding environment ..." and fail here.
    out = fresh(
        f"{code}\nimport json, gymnasium as g\nenv = g.make('gradband/GridPath-v0', size=5)\n"
        "obs, _ = env.reset(seed=1)\nprint(json.dumps({'obs': obs.tolist()}))"
    )
    obs = out["obs"]
    assert isinstance(obs, list) and len(obs) == 6 and obs[:2] == [0, 0]
