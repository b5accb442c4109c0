"""The command-line options that mirror a settings dataclass field take that field's default and
choices (gradband.settings): one source for each setting."""

from __future__ import annotations

import argparse

import pytest

from gradband.agents.config import ModelConfig, TrainConfig
from gradband.attack.config import BaselineConfig, CDGConfig
from gradband.attack.criteria import ValidationConfig
from gradband.cli.main import build_parser
from gradband.defence.config import DefenceConfig
from gradband.experiments.sweep_config import Execution
from gradband.settings import field_choices, field_default
from gradband.world.env import EnvConfig

#: (command, option dest) -> (dataclass, field). An option whose default is None leaves the
#: field's default in place (checked by the commands' own tests).
MIRRORED: dict[tuple[str, str], tuple[type, str]] = {
    ("train", "observation"): (EnvConfig, "observation"),
    ("train", "collision"): (EnvConfig, "collision"),
    ("train", "connectivity"): (EnvConfig, "connectivity"),
    ("train", "encoding"): (ModelConfig, "encoding"),
    ("train", "hidden"): (ModelConfig, "hidden"),
    ("train", "max_updates"): (TrainConfig, "max_updates"),
    ("train", "seed"): (TrainConfig, "seed"),
    ("attack", "epsilon_factor"): (ValidationConfig, "epsilon_factor"),
    ("attack", "epsilon"): (ValidationConfig, "epsilon"),
    ("attack", "degree"): (CDGConfig, "degree"),
    ("attack", "mode"): (CDGConfig, "mode"),
    ("attack", "exhaustive_length"): (BaselineConfig, "exhaustive_max_length"),
    ("defend", "method"): (DefenceConfig, "method"),
    ("defend", "seed"): (DefenceConfig, "seed"),
    ("defend", "test_fraction"): (DefenceConfig, "test_fraction"),
    ("defend", "max_updates"): (DefenceConfig, "max_updates"),
    ("defend", "gr_lambda"): (DefenceConfig, "gr_lambda"),
    ("defend", "gr_updates"): (DefenceConfig, "gr_updates"),
    ("defend", "traditional_examples"): (DefenceConfig, "traditional_examples"),
    ("defend", "epsilon_reference"): (DefenceConfig, "epsilon_reference"),
    ("sweep", "backend"): (Execution, "backend"),
}

#: Options that default to None and so take the field's default later (not shown as a value).
LEAVES_DEFAULT = {("train", "max_seconds"), ("defend", "max_seconds"), ("defend", "epsilon_factor")}


def _actions(command: str) -> dict[str, argparse.Action]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {a.dest: a for a in sub.choices[command]._actions}


@pytest.mark.parametrize(("command", "dest"), sorted(MIRRORED))
def test_option_mirrors_its_field(command: str, dest: str) -> None:
    cls, name = MIRRORED[(command, dest)]
    action = _actions(command)[dest]
    choices = field_choices(cls, name)
    if action.required:
        assert action.default is None
    elif command == "sweep":
        assert action.default is None  # None: the configuration's value
    else:
        assert action.default == field_default(cls, name), (command, dest)
    if choices is not None and action.choices is None:
        # a bad value is refused by the dataclass (one error line), the help lists the choices
        assert action.help is not None and all(str(c) in action.help for c in choices), (command, dest)
    elif choices is not None:
        assert tuple(action.choices or ()) == choices, (command, dest)


@pytest.mark.parametrize(("command", "dest"), sorted(LEAVES_DEFAULT))
def test_none_default_options(command: str, dest: str) -> None:
    assert _actions(command)[dest].default is None
