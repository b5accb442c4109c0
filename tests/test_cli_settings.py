"""The command-line options that mirror a settings dataclass field take that field's default,
type and choices (gradband.settings): one source for each setting. The options are made by
gradband.cli.options.add_field_option; the table below is written independently of it, so an
option that drifts from its field, or a mirrored option written by hand, fails here."""

from __future__ import annotations

import argparse
import typing
from typing import Any, Literal

import pytest

from gradband.agents.config import ModelConfig, TrainConfig
from gradband.attack.config import BaselineConfig, CDGConfig, CertifyConfig
from gradband.attack.criteria import ValidationConfig
from gradband.cli.main import build_parser
from gradband.cli.options import FIELD_ATTRIBUTE, add_field_option, add_option, is_seed_option, seed_type, with_default
from gradband.defence.config import CertifiedConfig, DefenceConfig
from gradband.errors import ConfigError
from gradband.experiments.sweep_config import Execution
from gradband.settings import field_choices, field_default, type_hints
from gradband.world.env import EnvConfig

#: (command, option dest) -> (dataclass, field); a command below another is "map generate".
MIRRORED: dict[tuple[str, str], tuple[type, str]] = {
    ("map generate", "connectivity"): (EnvConfig, "connectivity"),
    ("train", "observation"): (EnvConfig, "observation"),
    ("train", "collision"): (EnvConfig, "collision"),
    ("train", "connectivity"): (EnvConfig, "connectivity"),
    ("train", "encoding"): (ModelConfig, "encoding"),
    ("train", "hidden"): (ModelConfig, "hidden"),
    ("train", "max_updates"): (TrainConfig, "max_updates"),
    ("train", "log_every"): (TrainConfig, "log_every"),
    ("train", "max_seconds"): (TrainConfig, "max_seconds"),
    ("train", "seed"): (TrainConfig, "seed"),
    ("train", "view_radius"): (EnvConfig, "view_radius"),
    ("attack", "epsilon_factor"): (ValidationConfig, "epsilon_factor"),
    ("attack", "epsilon"): (ValidationConfig, "epsilon"),
    ("attack", "degree"): (CDGConfig, "degree"),
    ("attack", "mode"): (CDGConfig, "mode"),
    ("attack", "path_fit"): (CDGConfig, "path_fit"),
    ("attack", "exhaustive_length"): (BaselineConfig, "exhaustive_max_length"),
    ("certify", "max_length"): (CertifyConfig, "max_length"),
    ("certify", "epsilon_factor"): (ValidationConfig, "epsilon_factor"),
    ("certify", "epsilon"): (ValidationConfig, "epsilon"),
    ("certify", "greedy"): (ValidationConfig, "greedy"),
    # what an agent gradband did not train observes (ours: --agent sb3:... or py:...)
    **{
        (command, name): (EnvConfig, name)
        for command in ("attack", "certify", "defend", "eval")
        for name in ("observation", "view_radius", "connectivity")
    },
    ("defend", "method"): (DefenceConfig, "method"),
    ("defend", "seed"): (DefenceConfig, "seed"),
    ("defend", "test_fraction"): (DefenceConfig, "test_fraction"),
    ("defend", "max_updates"): (DefenceConfig, "max_updates"),
    ("defend", "max_seconds"): (DefenceConfig, "max_seconds"),
    ("defend", "gr_lambda"): (DefenceConfig, "gr_lambda"),
    ("defend", "gr_updates"): (DefenceConfig, "gr_updates"),
    ("defend", "traditional_examples"): (DefenceConfig, "traditional_examples"),
    ("defend", "traditional_include_clean"): (DefenceConfig, "traditional_include_clean"),
    ("defend", "epsilon_reference"): (DefenceConfig, "epsilon_reference"),
    ("defend", "iterated_rounds"): (DefenceConfig, "iterated_rounds"),
    ("defend", "second_round"): (DefenceConfig, "second_round"),
    ("defend", "epsilon_factor"): (ValidationConfig, "epsilon_factor"),
    ("defend", "certified_max_length"): (CertifiedConfig, "max_length"),
    ("defend", "sample"): (CertifiedConfig, "sample"),
    ("defend", "pool"): (CertifiedConfig, "pool"),
    ("defend", "oracle_seconds"): (CertifiedConfig, "oracle_seconds"),
    ("defend", "distil"): (CertifiedConfig, "distil"),
    ("defend", "epsilon"): (ValidationConfig, "epsilon"),
    ("sweep", "backend"): (Execution, "backend"),
    ("sweep", "address"): (Execution, "ray_address"),
    ("sweep", "workers"): (Execution, "workers"),
}

#: Options that default to None, "not given": the command uses the field's default (budgets) or
#: a recorded value (defend's eps rule: the attack's); every sweep option (the configuration's).
LEAVES_DEFAULT = {
    ("train", "max_seconds"),
    ("defend", "max_seconds"),
    ("defend", "epsilon_factor"),
    ("sweep", "backend"),
    ("sweep", "address"),
    ("sweep", "workers"),
    *(
        (command, name)
        for command in ("attack", "certify", "defend", "eval")
        for name in ("observation", "view_radius", "connectivity")
    ),
}


def _leaf_parsers(parser: argparse.ArgumentParser, prefix: str = "") -> dict[str, argparse.ArgumentParser]:
    """Command path ("map generate") -> its parser, for every command below ``parser``."""
    out: dict[str, argparse.ArgumentParser] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                path = f"{prefix} {name}".strip()
                out[path] = sub
                out.update(_leaf_parsers(sub, path))
    return out


@pytest.fixture(scope="module")
def parsers() -> dict[str, argparse.ArgumentParser]:
    return _leaf_parsers(build_parser())


def _expected_type(cls: type, name: str) -> Any:
    """What argparse must convert the option's text with: the field's type, ``X`` of ``X | None``,
    the type of a Literal's choices; a seed's is the one seed rule, ``seed_type``."""
    if is_seed_option(name):
        return seed_type
    tp = type_hints(cls)[name]
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if typing.get_origin(tp) is Literal:
        return type(args[0])
    if len(args) == 1:
        return args[0]
    return tp


@pytest.mark.parametrize(("command", "dest"), sorted(MIRRORED))
def test_option_mirrors_its_field(parsers: dict[str, argparse.ArgumentParser], command: str, dest: str) -> None:
    cls, name = MIRRORED[(command, dest)]
    action = {a.dest: a for a in parsers[command]._actions}[dest]
    default = field_default(cls, name)
    choices = field_choices(cls, name)
    if action.required:
        assert action.default is None
    elif (command, dest) in LEAVES_DEFAULT:
        assert action.default is None
    else:
        assert action.default == default, (command, dest)
    if type_hints(cls)[name] is bool:
        # a flag that turns the field's default around
        assert isinstance(action, argparse._StoreFalseAction if default else argparse._StoreTrueAction)
        return
    assert action.type is _expected_type(cls, name), (command, dest, action.type)
    if default is not None and not action.required and (command, dest) not in LEAVES_DEFAULT:
        assert action.type(str(default)) == default
        assert action.help is not None and f"(default: {default})" in action.help, (command, dest, action.help)
    if choices is not None and action.choices is None:
        # a bad value is refused by the dataclass (one error line), the help lists the choices
        assert action.help is not None and all(str(c) in action.help for c in choices), (command, dest)
    elif (command, dest) == ("defend", "method"):
        # certified training (ours) is a loop of its own (gradband.defence.certified), not a
        # DefenceConfig method: the field's choices, then it (gradband.defence.config.ALL_DEFENCES)
        assert tuple(action.choices or ()) == (*choices, "certified")
    elif choices is not None:
        assert tuple(action.choices or ()) == choices, (command, dest)


def test_every_field_option_is_listed(parsers: dict[str, argparse.ArgumentParser]) -> None:
    """Each option made from a field is in MIRRORED, and each entry of MIRRORED is made from its
    field (not written by hand)."""
    made = {
        (command, a.dest): getattr(a, FIELD_ATTRIBUTE)
        for command, parser in parsers.items()
        for a in parser._actions
        if hasattr(a, FIELD_ATTRIBUTE)
    }
    assert made == MIRRORED


@pytest.mark.parametrize(("command", "dest"), sorted(LEAVES_DEFAULT))
def test_none_default_options(parsers: dict[str, argparse.ArgumentParser], command: str, dest: str) -> None:
    action = {a.dest: a for a in parsers[command]._actions}[dest]
    assert action.default is None
    assert action.help is not None and "(default: " in action.help  # says what happens then


def test_help_says_its_default_once(parsers: dict[str, argparse.ArgumentParser]) -> None:
    for command, parser in parsers.items():
        for action in parser._actions:
            assert (action.help or "").count("(default:") <= 1, (command, action.dest, action.help)
            assert "%(default)" not in (action.help or ""), (command, action.dest)  # with_default says it


def test_defaults_reach_the_namespace(parsers: dict[str, argparse.ArgumentParser]) -> None:
    args = build_parser().parse_args(["defend", "--method", "gr", "--agent", "a", "--examples", "e", "--out", "o"])
    assert args.test_fraction == field_default(DefenceConfig, "test_fraction")
    assert args.second_round is True and args.traditional_include_clean is True
    args = build_parser().parse_args(
        ["defend", "--method", "gr", "--agent", "a", "--examples", "e", "--out", "o", "--no-second-round", "--no-clean"]
    )
    assert args.second_round is False and args.traditional_include_clean is False
    args = build_parser().parse_args(["attack", "--agent", "a", "--map", "m", "--out", "o", "--degree", "5"])
    assert args.degree == 5 and args.exhaustive_length == field_default(BaselineConfig, "exhaustive_max_length")


def test_helpers() -> None:
    parser = argparse.ArgumentParser()
    action = add_field_option(parser, ValidationConfig, "epsilon", "--eps", help="eps")
    assert action.default is None and action.type is float and action.help == "eps (default: none)"
    action = add_field_option(parser, EnvConfig, "connectivity", "--moves", help="moves")
    assert action.choices == (4, 8) and action.type is int and action.help == "moves (default: 4)"
    assert parser.parse_args(["--moves", "8"]).moves == 8
    with pytest.raises(ConfigError, match="no field 'nope'"):
        add_field_option(parser, EnvConfig, "nope", "--nope", help="x")
    assert add_option(parser, "--k", type=int, default=3, help="k").help == "k (default: 3)"
    assert with_default("rows", "all") == "rows (default: all)"
