"""Agents carry their settings (gradband.agents.models.agent_env_config): the trainers, the
checkpoint and the stacking helpers give a model its EnvConfig beside its ModelConfig; every call
that takes an agent uses them by default and refuses a conflicting env_config with a ConfigError
naming the field."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from gradband.agents.a2c import BatchedTrainer, train_agents
from gradband.agents.checkpoint import load_checkpoint, save_checkpoint
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.critic_quality import critic_error, critic_outputs, critic_quality
from gradband.agents.evaluate import rollout, value_map
from gradband.agents.models import ActorCritic, agent_env_config, inferred_env_config
from gradband.attack.cdg import generate_examples
from gradband.attack.validation import validate
from gradband.cli.main import main
from gradband.defence.compare import compare_defences
from gradband.defence.config import DefenceConfig
from gradband.defence.defend import defend
from gradband.defence.retrain import substack
from gradband.errors import CheckpointError, ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, parse_rows

MAPS = [
    parse_rows(["S.....", "..#...", "..#...", "......", "...#..", ".....G"]),
    parse_rows(["S.....", "......", ".##...", "......", "......", "....#G"]),
]
#: Settings other than the defaults in a field that matters to the value map (shaping) and to
#: the observations (blind).
ENV = EnvConfig(observation="blind", shaping=False, step_cost=0.02)
FAST = TrainConfig(max_updates=40, eval_every=20)


@pytest.fixture(scope="module")
def agent() -> ActorCritic:
    model, _ = train_agents(MAPS, ENV, FAST)
    return model


@pytest.fixture(scope="module")
def examples(agent: ActorCritic) -> list[Any]:
    values = value_map(agent, MAPS)
    return [generate_examples(gm, v) for gm, v in zip(MAPS, values, strict=True)]


def test_a_trained_agent_carries_its_settings(agent: ActorCritic) -> None:
    assert agent.env_config == ENV
    assert agent.config.perceptive is False and (agent.config.height, agent.config.width) == (6, 6)
    # Without env_config every call uses the agent's: the same numbers as with it.
    np.testing.assert_array_equal(value_map(agent, MAPS), value_map(agent, MAPS, ENV))
    a, b = rollout(agent, MAPS), rollout(agent, MAPS, ENV)
    np.testing.assert_array_equal(a.total_time, b.total_time)
    np.testing.assert_array_equal(a.final_position, b.final_position)
    # ... and not those of the default environment (shaping on): the value maps differ.
    bare = ActorCritic(agent.config, n_models=2)
    bare.load_state_dict(agent.state_dict())
    shaped = value_map(bare, MAPS, EnvConfig(observation="blind"))
    assert not np.allclose(shaped, value_map(agent, MAPS))


def _calls(agent: ActorCritic, examples: list[Any]) -> dict[str, Callable[[EnvConfig | None], object]]:
    quick = DefenceConfig(max_updates=20)
    return {
        "rollout": lambda env: rollout(agent, MAPS, env),
        "value_map": lambda env: value_map(agent, MAPS, env),
        "critic_outputs": lambda env: critic_outputs(agent, MAPS, env),
        "critic_quality": lambda env: critic_quality(agent, MAPS, env),
        "critic_error": lambda env: critic_error(agent, MAPS, env),
        "validate": lambda env: validate(agent, MAPS, examples, env),
        "defend": lambda env: defend(agent, MAPS, examples, env, quick),
        "compare_defences": lambda env: compare_defences(agent, MAPS, examples, env, quick, methods=("gb",)),
        "BatchedTrainer": lambda env: BatchedTrainer(MAPS, env, FAST, model=substack(agent, [0, 1])),
        "save_checkpoint": lambda env: save_checkpoint(Path("/nonexistent/never-written"), agent, MAPS, env),
    }


CONFLICTS = [
    ("observation", dataclasses.replace(ENV, observation="perceptive")),
    ("connectivity", dataclasses.replace(ENV, connectivity=8)),
    ("shaping", dataclasses.replace(ENV, shaping=True)),
    ("step_cost", dataclasses.replace(ENV, step_cost=0.01)),
    ("max_steps", dataclasses.replace(ENV, max_steps=100)),
]
CALLS = [
    "rollout",
    "value_map",
    "critic_outputs",
    "critic_quality",
    "critic_error",
    "validate",
    "defend",
    "compare_defences",
    "BatchedTrainer",
    "save_checkpoint",
]


@pytest.mark.parametrize("call", CALLS)
@pytest.mark.parametrize(("field", "env"), CONFLICTS, ids=[f for f, _ in CONFLICTS])
def test_a_conflicting_env_config_is_refused_naming_the_field(
    call: str, field: str, env: EnvConfig, agent: ActorCritic, examples: list[Any]
) -> None:
    with pytest.raises(ConfigError) as info:
        _calls(agent, examples)[call](env)
    message = str(info.value)
    assert f"env_config.{field} = {getattr(env, field)!r} conflicts with the agent's {getattr(ENV, field)!r}" in message
    assert "\n" not in message


def test_defences_use_and_pass_on_the_agents_settings(agent: ActorCritic, examples: list[Any]) -> None:
    quick = DefenceConfig(max_updates=20)
    result = defend(agent, MAPS, examples, config=quick)
    assert result.model.env_config == ENV
    again = defend(agent, MAPS, examples, ENV, quick)
    assert [(m.n_valid, m.n_test_immune, m.updates) for m in result.per_map] == [
        (m.n_valid, m.n_test_immune, m.updates) for m in again.per_map
    ]
    assert substack(agent, [1]).env_config == ENV
    assert all(net.env_config == ENV for net in agent.unstack())
    assert ActorCritic.stack(agent.unstack()).env_config == ENV


def test_checkpoint_round_trip_carries_both_configs(tmp_path: Path, agent: ActorCritic) -> None:
    save_checkpoint(tmp_path / "ck", agent, MAPS)  # no env_config: the agent's own is written
    loaded = load_checkpoint(tmp_path / "ck")
    assert loaded.model.env_config == ENV == loaded.env_config
    assert loaded.model.config == agent.config
    np.testing.assert_array_equal(value_map(loaded.model, MAPS), value_map(agent, MAPS))
    with pytest.raises(ConfigError, match=r"env_config\.shaping = True conflicts"):
        value_map(loaded.model, MAPS, dataclasses.replace(ENV, shaping=True))
    # A conflicting env_config writes nothing.
    with pytest.raises(ConfigError, match=r"env_config\.step_cost"):
        save_checkpoint(tmp_path / "other", agent, MAPS, dataclasses.replace(ENV, step_cost=0.5))
    assert not (tmp_path / "other").exists()


def test_a_bare_network_infers_what_its_model_config_fixes(tmp_path: Path) -> None:
    """A network built by hand carries no EnvConfig: its observation preset and moves are
    inferred from its ModelConfig (a blind network no longer meets a perceptive default), an
    env_config that contradicts them is one ConfigError (not PyTorch's shape error), and a
    checkpoint needs the settings explicitly."""
    gm = MAPS[0]
    blind = ActorCritic(ModelConfig(height=6, width=6, perceptive=False))
    assert blind.env_config is None
    assert agent_env_config(blind) == inferred_env_config(blind.config) == EnvConfig(observation="blind")
    assert value_map(blind, [gm]).shape == (1, 6, 6)
    with pytest.raises(ConfigError, match=r"^env_config\.observation = 'perceptive' does not fit the agent"):
        value_map(blind, [gm], EnvConfig())
    four = ActorCritic(ModelConfig(height=6, width=6))
    with pytest.raises(ConfigError, match=r"^env_config\.connectivity = 8 does not fit the agent: its network has 4"):
        rollout(four, [gm], EnvConfig(connectivity=8))
    eight = ActorCritic(ModelConfig(height=6, width=6, n_actions=8))
    assert agent_env_config(eight).connectivity == 8
    # Any settings that fit are accepted (the network does not know them): the old behaviour.
    shaped_off = EnvConfig(shaping=False)
    assert agent_env_config(four, shaped_off) is shaped_off
    with pytest.raises(ConfigError, match="carries no environment settings"):
        save_checkpoint(tmp_path / "bare", four, [gm])
    assert not (tmp_path / "bare").exists()
    save_checkpoint(tmp_path / "bare", four, [gm], shaped_off)
    assert load_checkpoint(tmp_path / "bare").model.env_config == shaped_off


def test_settings_that_do_not_fit_are_refused_where_they_are_set() -> None:
    mc = ModelConfig(height=6, width=6)
    with pytest.raises(ConfigError, match="env_config.observation = 'blind' does not fit"):
        ActorCritic(mc, env_config=EnvConfig(observation="blind"))
    model = ActorCritic(mc, env_config=EnvConfig())
    with pytest.raises(ConfigError, match="env_config.connectivity = 8 does not fit"):
        model.env_config = EnvConfig(connectivity=8)
    assert model.env_config == EnvConfig()
    with pytest.raises(ConfigError, match="network 2 was trained in other environment settings than network 1"):
        ActorCritic.stack([ActorCritic(mc), model, ActorCritic(mc, env_config=EnvConfig(shaping=False))])
    assert ActorCritic.stack([ActorCritic(mc), model]).env_config == EnvConfig()  # a bare network fits any


def test_maps_of_another_size_than_the_network_are_refused(agent: ActorCritic) -> None:
    big = GridMap(np.zeros((7, 7), dtype=np.bool_), (0, 0), (6, 6))
    for call in (value_map, rollout, critic_outputs):
        with pytest.raises(ConfigError, match=r"map 0 .* is 7 x 7, the agent's network 6 x 6"):
            call(agent, [big])


def test_a_checkpoint_without_env_config_needs_it_explicitly(
    tmp_path: Path, agent: ActorCritic, capsys: pytest.CaptureFixture[str]
) -> None:
    """A checkpoint.json without env_config (written by other code; gradband's always hold it):
    its model_config fixes only the preset and the moves, so the settings must be given."""
    save_checkpoint(tmp_path / "ck", agent, MAPS)
    # Given where the file holds them: they must agree.
    assert load_checkpoint(tmp_path / "ck", env_config=ENV).model.env_config == ENV
    with pytest.raises(ConfigError, match=r"checkpoint\.json: env_config\.shaping = True conflicts"):
        load_checkpoint(tmp_path / "ck", env_config=dataclasses.replace(ENV, shaping=True))
    meta = tmp_path / "ck" / "checkpoint.json"
    doc = json.loads(meta.read_text())
    del doc["env_config"]
    meta.write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match=r"checkpoint\.json: holds no env_config .*pass them"):
        load_checkpoint(tmp_path / "ck")
    loaded = load_checkpoint(tmp_path / "ck", env_config=ENV)
    assert loaded.model.env_config == ENV == loaded.env_config
    np.testing.assert_array_equal(value_map(loaded.model, MAPS), value_map(agent, MAPS))
    with pytest.raises(ConfigError, match=r"env_config\.observation = 'perceptive' does not fit the agent"):
        load_checkpoint(tmp_path / "ck", env_config=EnvConfig(shaping=False))
    # The command line: one line, exit 2.
    assert main(["eval", "--agent", str(tmp_path / "ck")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("gradband: error: ") and err.count("\n") == 1 and "holds no env_config" in err
