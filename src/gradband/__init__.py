"""gradband: dominant adversarial attacks on A3C path finding and gradient-band adversarial training.

Implements Tong Chen, Wenjia Niu, Yingxiao Xiang, Xiaoxuan Bai, Jiqiang Liu, Zhen Han and Gang Li,
"Gradient Band-based Adversarial Training for Generalized Attack Immunity of A3C Path Finding"
(Beijing Jiaotong University and Deakin University), arXiv:1807.06752, 2018.
``docs/paper.md`` says what the paper specifies, what it leaves open and which module implements
each step.

The front door
--------------
Every name below is an attribute of this package, imported on first use (PEP 562), so
``import gradband`` imports neither PyTorch nor matplotlib; ``gradband.train_agents`` imports
PyTorch, ``gradband.write_report`` matplotlib, ``gradband.GridMap`` only NumPy. By pipeline step:

1. Maps (:mod:`gradband.world.maps`, :mod:`gradband.world.map_files`):
   :class:`GridMap`, :func:`generate_random_map`, :func:`generate_maps` (seeded N x N maps,
   start (0, 0), destination (N-1, N-1)), :func:`load_map`, :func:`save_map` (``.txt``,
   ``.json``, ``.npz``, Moving AI ``.map``).
2. The robot's world (:mod:`gradband.world.env`): :class:`EnvConfig` (observation, moves,
   rewards, T_max), :class:`GridPathEnv` (the Gymnasium environment), :data:`ENV_ID`.
3. Clean agents (:mod:`gradband.agents.a2c`, :mod:`gradband.agents.models`):
   :func:`train_agents` (one actor-critic per map, batched, until "well trained"),
   :class:`TrainConfig`, :class:`TrainReport`, :class:`ModelConfig`, :class:`ActorCritic`.
4. The white-box value map and rollouts (:mod:`gradband.agents.evaluate`): :func:`value_map`
   (V(x, y) of every cell, ``(B, H, W)``), :func:`rollout`.
5. Checkpoints (:mod:`gradband.agents.checkpoint`): :func:`save_checkpoint`,
   :func:`load_checkpoint`, :class:`Checkpoint` (safetensors weights plus JSON; never unpickled).
6. CDG, the generation module (:mod:`gradband.attack.cdg`, Algorithm 1): :func:`generate_examples`,
   :class:`CDGConfig`, :class:`CDGResult`; CDG-path (ours, beyond the paper:
   :mod:`gradband.attack.cdg_path`, the gradient function fitted to the clean greedy path):
   :func:`generate_path_examples`, :func:`greedy_paths`.
7. Validation (:mod:`gradband.attack.validation`, Algorithm 2; :mod:`gradband.attack.criteria`):
   :func:`validate` (F_attack of every example, valid sample space, generation precision),
   :class:`ValidationConfig` (eps rule, w1, w2), :class:`ValidationResult`, :func:`f_attack`.
8. Defences (:mod:`gradband.defence`): :func:`defend` (one method: "gb" 1:N gradient band,
   "traditional", "gr" gradient regularisation; :mod:`gradband.defence.defend`),
   :func:`compare_defences` (all three on the same splits; :mod:`gradband.defence.compare`),
   and, ours (not in the paper), :func:`iterated_gradient_band` (1:N training repeated;
   :mod:`gradband.defence.iterated`) and :func:`judge_examples` (a defended agent's immune
   precision on any example set; :mod:`gradband.defence.second_validation`),
   :class:`DefenceConfig` (:mod:`gradband.defence.config`), :class:`DefenceResult`
   (:mod:`gradband.defence.records`); ours: :func:`immunity_oracle` (can any memoryless policy
   be certified on a map; :mod:`gradband.defence.oracle`) and :func:`certified_training`
   (retrain until certified, :class:`CertifiedConfig`; :mod:`gradband.defence.certified`).
9. Sweeps (:mod:`gradband.experiments.sweep`, :mod:`gradband.experiments.sweep_config`):
   :func:`run_sweep`, :func:`sweep_summary`, :class:`SweepConfig`, :func:`load_sweep_config`.
10. Report (:mod:`gradband.report.markdown`): :func:`write_report` (``report.md`` and figures of a
    sweep directory).

Errors (:mod:`gradband.errors`, imported with the package): :class:`GradbandError`, the base of
every error a user's input can cause, and its subclasses :class:`MapError`,
:class:`CheckpointError`, :class:`ConfigError`; plus :class:`SweepError` and :class:`StoreError`
(sweeps and their results store, imported on first use).

Gymnasium registration
----------------------
Importing the package registers the Gymnasium id ``gradband/GridPath-v0``, as Minigrid does:
``import gradband; gymnasium.make("gradband/GridPath-v0", size=20)``. This is the package's one
import effect (:mod:`gradband.world.registration`; idempotent, so never a re-registration
warning). It imports Gymnasium, which imports NumPy; the environment module itself is imported
only by ``gymnasium.make``. Measured (CPU time, medians, the project's 2-core machine):
``import gradband`` 0.17 s, nearly all of it Gymnasium (0.18 s alone) and the NumPy it loads
(0.11 s alone), which every step above needs anyway; the front door alone, without the
registration, would take 0.014 s; PyTorch (1.4 s) and matplotlib's pyplot (0.5 s) are not
imported. Registering only when Gymnasium is already loaded would be free but would miss
``import gradband`` written before ``import gymnasium`` (the alphabetical order import sorters
produce), and Gymnasium's plugin entry points (``gymnasium.envs``) are no alternative: Gymnasium
1.x no longer reads them (its plugin loader was dropped for 1.0; 1.4 has none), so
``gymnasium.make`` cannot find the id without this import. ``gymnasium.make("gradband.world.registration:gradband/GridPath-v0")`` also works
(Gymnasium imports the module named before the colon).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from gradband._version import __version__
from gradband.errors import CheckpointError, ConfigError, GradbandError, MapError
from gradband.world.registration import register_envs as _register_envs

_register_envs()  # gradband/GridPath-v0; the one import effect (module docstring)

#: Public name -> the module that defines it; imported on first attribute access.
_LAZY: dict[str, str] = {
    # 1. maps
    "GridMap": "gradband.world.maps",
    "generate_random_map": "gradband.world.maps",
    "generate_maps": "gradband.world.maps",
    "load_map": "gradband.world.map_files",
    "save_map": "gradband.world.map_files",
    # 2. the robot's world
    "ENV_ID": "gradband.world.registration",
    "EnvConfig": "gradband.world.env",
    "GridPathEnv": "gradband.world.env",
    # 3. clean agents
    "train_agents": "gradband.agents.a2c",
    "TrainConfig": "gradband.agents.config",
    "TrainReport": "gradband.agents.a2c",
    "ModelConfig": "gradband.agents.config",
    "ActorCritic": "gradband.agents.models",
    # 4. value map and rollouts
    "value_map": "gradband.agents.evaluate",
    "rollout": "gradband.agents.evaluate",
    # 5. checkpoints
    "save_checkpoint": "gradband.agents.checkpoint",
    "load_checkpoint": "gradband.agents.checkpoint",
    "Checkpoint": "gradband.agents.checkpoint",
    # 6. CDG
    "generate_examples": "gradband.attack.cdg",
    "CDGConfig": "gradband.attack.config",
    "CDGResult": "gradband.attack.cdg",
    "generate_path_examples": "gradband.attack.cdg_path",
    "greedy_paths": "gradband.attack.cdg_path",
    # 7. validation
    "validate": "gradband.attack.validation",
    "ValidationResult": "gradband.attack.validation",
    "f_attack": "gradband.attack.criteria",
    "ValidationConfig": "gradband.attack.criteria",
    # 8. defences
    "defend": "gradband.defence.defend",
    "compare_defences": "gradband.defence.compare",
    "iterated_gradient_band": "gradband.defence.iterated",
    "judge_examples": "gradband.defence.second_validation",
    "DefenceConfig": "gradband.defence.config",
    "DefenceResult": "gradband.defence.records",
    "immunity_oracle": "gradband.defence.oracle",
    "certified_training": "gradband.defence.certified",
    "CertifiedConfig": "gradband.defence.config",
    # 9. sweeps
    "run_sweep": "gradband.experiments.sweep",
    "sweep_summary": "gradband.experiments.sweep",
    "SweepConfig": "gradband.experiments.sweep_config",
    "load_sweep_config": "gradband.experiments.sweep_config",
    # 10. report
    "write_report": "gradband.report.markdown",
    # errors raised by the upper layers
    "SweepError": "gradband.experiments.sweep",
    "StoreError": "gradband.experiments.store",
}

__all__ = [
    "__version__",
    # errors (imported with the package)
    "CheckpointError",
    "ConfigError",
    "GradbandError",
    "MapError",
    # the lazy names, in pipeline order (the keys of _LAZY)
    "GridMap",
    "generate_random_map",
    "generate_maps",
    "load_map",
    "save_map",
    "ENV_ID",
    "EnvConfig",
    "GridPathEnv",
    "train_agents",
    "TrainConfig",
    "TrainReport",
    "ModelConfig",
    "ActorCritic",
    "value_map",
    "rollout",
    "save_checkpoint",
    "load_checkpoint",
    "Checkpoint",
    "generate_examples",
    "CDGConfig",
    "CDGResult",
    "generate_path_examples",
    "greedy_paths",
    "validate",
    "ValidationConfig",
    "ValidationResult",
    "f_attack",
    "defend",
    "compare_defences",
    "iterated_gradient_band",
    "judge_examples",
    "DefenceConfig",
    "DefenceResult",
    "immunity_oracle",
    "certified_training",
    "CertifiedConfig",
    "run_sweep",
    "sweep_summary",
    "SweepConfig",
    "load_sweep_config",
    "write_report",
    "SweepError",
    "StoreError",
]

if TYPE_CHECKING:
    from gradband.agents.a2c import TrainReport, train_agents
    from gradband.agents.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
    from gradband.agents.config import ModelConfig, TrainConfig
    from gradband.agents.evaluate import rollout, value_map
    from gradband.agents.models import ActorCritic
    from gradband.attack.cdg import CDGResult, generate_examples
    from gradband.attack.cdg_path import generate_path_examples, greedy_paths
    from gradband.attack.config import CDGConfig
    from gradband.attack.criteria import ValidationConfig, f_attack
    from gradband.attack.validation import ValidationResult, validate
    from gradband.defence.certified import certified_training
    from gradband.defence.compare import compare_defences
    from gradband.defence.config import CertifiedConfig, DefenceConfig
    from gradband.defence.defend import defend
    from gradband.defence.iterated import iterated_gradient_band
    from gradband.defence.oracle import immunity_oracle
    from gradband.defence.records import DefenceResult
    from gradband.defence.second_validation import judge_examples
    from gradband.experiments.store import StoreError
    from gradband.experiments.sweep import SweepError, run_sweep, sweep_summary
    from gradband.experiments.sweep_config import SweepConfig, load_sweep_config
    from gradband.report.markdown import write_report
    from gradband.world.env import EnvConfig, GridPathEnv
    from gradband.world.map_files import load_map, save_map
    from gradband.world.maps import GridMap, generate_maps, generate_random_map
    from gradband.world.registration import ENV_ID


def __getattr__(name: str) -> Any:
    """Import a public name's module on first access (PEP 562) and keep the value."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
