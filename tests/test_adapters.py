"""Adapters: Stable-Baselines3 models loaded from their weights alone, torch modules, callables,
and ``load_agent``'s three spec forms; and the refusals (one line, naming the file or spec)."""

from __future__ import annotations

import io
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

sb3 = pytest.importorskip("stable_baselines3", reason="the SB3 adapter tests need gradband[sb3]")

import gymnasium  # noqa: E402
from stable_baselines3.common.env_util import make_vec_env  # noqa: E402
from stable_baselines3.common.policies import ActorCriticPolicy  # noqa: E402
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor  # noqa: E402
from torch import nn  # noqa: E402

import gradband  # noqa: E402,F401  (registers the Gymnasium ids)
from gradband.agents.adapters import CallableAgent, TorchModuleAgent  # noqa: E402
from gradband.agents.interface import Agent, has_values  # noqa: E402
from gradband.agents.loading import load_agent  # noqa: E402
from gradband.agents.sb3 import SB3Agent, load_sb3  # noqa: E402
from gradband.errors import ConfigError  # noqa: E402
from gradband.world.env import ENV_ID, EnvConfig  # noqa: E402

SIZE = 6
ENV_KW = dict(size=SIZE, density=0.1, map_seed=0)
PERCEPTIVE = EnvConfig()
BLIND = EnvConfig(observation="blind")


class TinyPolicy(ActorCriticPolicy):
    """A custom policy class (same layers as the default): refused without trust."""


class LinearExtractor(BaseFeaturesExtractor):
    """A features extractor with parameters: an unknown layer for the weights-only loader."""

    def __init__(self, observation_space: Any, features_dim: int = 8) -> None:
        super().__init__(observation_space, features_dim)
        self.linear = nn.Linear(int(sum(observation_space.nvec)), features_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.linear(obs))


_MARK: list[str] = []


def _mark() -> None:
    _MARK.append("unpickled")


class Evil:
    """Pickles to a call of _mark: weights_only must refuse it without calling it."""

    def __reduce__(self) -> tuple[Any, tuple[()]]:
        return (_mark, ())


def _venv(config: EnvConfig) -> Any:
    return make_vec_env(ENV_ID, n_envs=2, seed=0, env_kwargs=dict(ENV_KW, config=config))


def _observations(config: EnvConfig, n: int = 64) -> np.ndarray:
    rng = np.random.default_rng(1)
    xy = rng.integers(0, SIZE, (n, 2))
    if config.observation == "blind":
        return xy.astype(np.int64)
    return np.concatenate([xy, rng.integers(0, 2, (n, config.n_actions))], axis=1).astype(np.int64)


def _train(algo: str, config: EnvConfig, path: Path, **policy_kwargs: Any) -> Any:
    venv = _venv(config)
    common = dict(seed=0, device="cpu", policy_kwargs=dict(net_arch=[16, 16], **policy_kwargs))
    if algo == "ppo":
        model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=2, **common)
    elif algo == "a2c":
        model = sb3.A2C("MlpPolicy", venv, n_steps=8, **common)
    else:
        model = sb3.DQN("MlpPolicy", venv, learning_starts=64, buffer_size=1000, train_freq=4, **common)
    model.learn(256)
    model.save(path)
    return model


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], tuple[Path, Any]]:
    """A few hundred steps of PPO (perceptive and blind), A2C and DQN, saved."""
    root = tmp_path_factory.mktemp("sb3")
    out = {}
    for algo, config in (("ppo", PERCEPTIVE), ("ppo", BLIND), ("a2c", PERCEPTIVE), ("dqn", PERCEPTIVE)):
        path = root / f"{algo}-{config.observation}.zip"
        out[(algo, config.observation)] = (path, _train(algo, config, path))
    return out


def _sb3_values(algo: str, model: Any, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        x, _ = model.policy.obs_to_tensor(obs)
        if algo == "dqn":
            return model.policy.q_net(x).max(dim=1).values.numpy()
        return model.policy.predict_values(x).reshape(-1).numpy()


def _rewrite(src: Path, dst: Path, **replace: bytes | None) -> Path:
    """A copy of the zip ``src`` with entries replaced (None: left out)."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for name in zin.namelist():
            key = name.replace(".", "_")
            if key in replace:
                if replace[key] is not None:
                    zout.writestr(name, replace[key])
            else:
                zout.writestr(name, zin.read(name))
    return dst


def _one_line(exc: pytest.ExceptionInfo[Exception]) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


# -- Stable-Baselines3, weights only ---------------------------------------------------------
def test_registered_env_works_with_make_vec_env() -> None:
    env = gymnasium.make(ENV_ID, **ENV_KW)
    assert env.observation_space == _venv(PERCEPTIVE).observation_space
    env.close()


@pytest.mark.parametrize(
    ("algo", "observation"), [("ppo", "perceptive"), ("ppo", "blind"), ("a2c", "perceptive"), ("dqn", "perceptive")]
)
def test_sb3_weights_only_matches_sb3(trained: dict, algo: str, observation: str) -> None:
    path, model = trained[(algo, observation)]
    config = PERCEPTIVE if observation == "perceptive" else BLIND
    agent = load_sb3(path, algo, config, width=SIZE, height=SIZE)  # type: ignore[arg-type]
    assert isinstance(agent, SB3Agent) and isinstance(agent, Agent) and has_values(agent)
    assert agent.algo == algo and agent.env_config == config
    obs = _observations(config)
    expected, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(agent.predict(obs), expected)
    assert agent.predict(obs).dtype == np.int64
    values = agent.predict_values(obs)
    assert values.dtype == np.float32 and values.shape == (len(obs),)
    np.testing.assert_allclose(values, _sb3_values(algo, model, obs), rtol=1e-6, atol=1e-6)
    sampled = agent.predict(obs, deterministic=False)
    assert sampled.shape == (len(obs),) and ((0 <= sampled) & (sampled < 4)).all()


def test_sb3_activation_read_from_the_plain_fields(tmp_path: Path) -> None:
    path = tmp_path / "relu.zip"
    venv = _venv(PERCEPTIVE)
    model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, seed=0, device="cpu",
                    policy_kwargs=dict(net_arch=[16], activation_fn=nn.ReLU))  # fmt: skip
    model.save(path)
    agent = load_sb3(path, "ppo", PERCEPTIVE, width=SIZE, height=SIZE)
    obs = _observations(PERCEPTIVE)
    np.testing.assert_allclose(agent.predict_values(obs), _sb3_values("ppo", model, obs), rtol=1e-6, atol=1e-6)
    with pytest.raises(ConfigError, match="activation 'tanh' contradicts") as exc:
        load_sb3(path, "ppo", PERCEPTIVE, width=SIZE, height=SIZE, activation="tanh")
    _one_line(exc)


def test_sb3_refuses_a_mismatched_observation_space(trained: dict) -> None:
    path, _ = trained[("ppo", "perceptive")]
    with pytest.raises(ConfigError) as exc:
        load_sb3(path, "ppo", BLIND, width=SIZE, height=SIZE)
    text = _one_line(exc)
    assert str(path) in text
    assert "MultiDiscrete([6 6 2 2 2 2])" in text and "MultiDiscrete([6 6])" in text
    assert "observation='blind'" in text
    with pytest.raises(ConfigError, match=r"on 8 x 6 maps: MultiDiscrete\(\[8 6 2 2 2 2\]\)"):
        load_sb3(path, "ppo", PERCEPTIVE, width=8, height=6)
    with pytest.raises(ConfigError, match=r"action space Discrete\(4\) does not match .*Discrete\(8\)"):
        load_sb3(trained[("ppo", "blind")][0], "ppo", BLIND.with_(connectivity=8), width=SIZE, height=SIZE)


def test_sb3_refuses_the_wrong_algorithm(trained: dict) -> None:
    with pytest.raises(ConfigError, match="holds a PPO model, not A2C"):
        load_sb3(trained[("ppo", "perceptive")][0], "a2c", PERCEPTIVE, width=SIZE, height=SIZE)
    with pytest.raises(ConfigError, match="holds a DQN model .* not PPO"):
        load_sb3(trained[("dqn", "perceptive")][0], "ppo", PERCEPTIVE, width=SIZE, height=SIZE)
    with pytest.raises(ConfigError, match="algo must be one of"):
        load_sb3(trained[("dqn", "perceptive")][0], "sac", PERCEPTIVE, width=SIZE, height=SIZE)  # type: ignore[arg-type]


@pytest.mark.parametrize("custom", ["policy_class", "features_extractor"])
def test_sb3_custom_policy_needs_trust(tmp_path: Path, custom: str) -> None:
    path = tmp_path / f"{custom}.zip"
    venv = _venv(PERCEPTIVE)
    if custom == "policy_class":
        model = sb3.PPO(TinyPolicy, venv, n_steps=64, batch_size=64, seed=0, device="cpu")
        problem = "its policy is test_adapters.TinyPolicy"
    else:
        kwargs = dict(features_extractor_class=LinearExtractor, net_arch=[8])
        model = sb3.PPO("MlpPolicy", venv, n_steps=64, batch_size=64, seed=0, device="cpu", policy_kwargs=kwargs)
        problem = "its features extractor is <class 'test_adapters.LinearExtractor'>"
    model.save(path)
    with pytest.raises(ConfigError) as exc:
        load_sb3(path, "ppo", PERCEPTIVE, width=SIZE, height=SIZE)
    text = _one_line(exc)
    assert text.startswith(f"{path}: {problem}") and "trusted=True" in text
    agent = load_sb3(path, "ppo", PERCEPTIVE, width=SIZE, height=SIZE, trusted=True)
    obs = _observations(PERCEPTIVE)
    np.testing.assert_array_equal(agent.predict(obs), model.predict(obs, deterministic=True)[0])
    np.testing.assert_allclose(agent.predict_values(obs), _sb3_values("ppo", model, obs), rtol=1e-6, atol=1e-6)
    # trust does not waive the observation check
    with pytest.raises(ConfigError, match="does not match"):
        load_sb3(path, "ppo", BLIND, width=SIZE, height=SIZE, trusted=True)


def test_sb3_refuses_an_unknown_layer(trained: dict, tmp_path: Path) -> None:
    src, _ = trained[("ppo", "perceptive")]
    state = torch.load(io.BytesIO(zipfile.ZipFile(src).read("policy.pth")), weights_only=True)
    state["extra_head.weight"] = torch.zeros(2, 16)
    buf = io.BytesIO()
    torch.save(state, buf)
    path = _rewrite(src, tmp_path / "extra.zip", policy_pth=buf.getvalue())
    with pytest.raises(ConfigError, match="tensor 'extra_head.weight', which the default policy has not") as exc:
        load_sb3(path, "ppo", PERCEPTIVE, width=SIZE, height=SIZE)
    assert "trusted=True" in _one_line(exc)


def test_sb3_refuses_bad_files(trained: dict, tmp_path: Path) -> None:
    src, _ = trained[("ppo", "perceptive")]
    not_zip = tmp_path / "not.zip"
    not_zip.write_bytes(b"hello, not a zip")
    no_policy = _rewrite(src, tmp_path / "no-policy.zip", policy_pth=None)
    no_data = _rewrite(src, tmp_path / "no-data.zip", data=None)
    bad_json = _rewrite(src, tmp_path / "bad-json.zip", data=b"{not json")
    buf = io.BytesIO()
    torch.save({"weight": Evil()}, buf)
    pickled = _rewrite(src, tmp_path / "pickled.zip", policy_pth=buf.getvalue())
    cases = [
        (not_zip, "not a zip file"),
        (no_policy, "has no 'policy.pth'"),
        (no_data, "has no 'data' entry"),
        (bad_json, "invalid JSON"),
        (pickled, "policy.pth needs unpickling beyond tensors"),
        (tmp_path / "absent.zip", "no such file"),
        (tmp_path, "is a directory"),
    ]
    for path, problem in cases:
        with pytest.raises(ConfigError) as exc:
            load_sb3(path, "ppo", PERCEPTIVE, width=SIZE, height=SIZE)
        text = _one_line(exc)
        assert text.startswith(str(path)) and problem in text, text
    assert _MARK == []  # the pickle's call never ran


def test_sb3_refuses_bad_arguments(trained: dict) -> None:
    path, _ = trained[("ppo", "perceptive")]
    with pytest.raises(ConfigError, match="width must be"):
        load_sb3(path, "ppo", PERCEPTIVE, width=0, height=SIZE)
    with pytest.raises(ConfigError, match="env_config must be an EnvConfig"):
        load_sb3(path, "ppo", "perceptive", width=SIZE, height=SIZE)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="activation must be"):
        load_sb3(path, "ppo", PERCEPTIVE, width=SIZE, height=SIZE, activation="gelu")  # type: ignore[arg-type]
    agent = load_sb3(path, "ppo", PERCEPTIVE, width=SIZE, height=SIZE)
    with pytest.raises(ConfigError, match=r"observations must have shape \(B, 6\)"):
        agent.predict(np.zeros((3, 2), dtype=np.int64))


# -- torch modules and callables -------------------------------------------------------------
class LogitsOnly(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.lin = nn.Linear(6, 4)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        assert obs.dtype == torch.float32
        return self.lin(obs)


def test_torch_module_agent_with_and_without_values() -> None:
    from agent_factories import TinyActorCritic

    obs = _observations(PERCEPTIVE)
    module = TinyActorCritic()
    agent = TorchModuleAgent(module, PERCEPTIVE)
    assert agent.has_critic and has_values(agent) and isinstance(agent, Agent)
    with torch.no_grad():
        logits, values = module(torch.as_tensor(obs, dtype=torch.float32))
    np.testing.assert_array_equal(agent.predict(obs), logits.argmax(-1).numpy())
    np.testing.assert_allclose(agent.predict_values(obs), values.numpy())
    assert agent.predict(obs.astype(np.float32)).shape == (len(obs),)  # float observations too
    torch.manual_seed(0)
    assert ((0 <= agent.predict(obs, deterministic=False)) & (agent.predict(obs, deterministic=False) < 4)).all()
    ignoring = TorchModuleAgent(module, PERCEPTIVE, values=False)
    assert not has_values(ignoring)

    plain = TorchModuleAgent(LogitsOnly(), PERCEPTIVE)
    assert not plain.has_critic and not has_values(plain)
    np.testing.assert_array_equal(plain.predict(obs), plain.logits(obs).argmax(-1).numpy())
    with pytest.raises(ConfigError, match="returns no values"):
        plain.predict_values(obs)
    with pytest.raises(ConfigError, match=r"was said to return \(logits, values\)"):
        TorchModuleAgent(LogitsOnly(), PERCEPTIVE, values=True)


def test_torch_module_agent_checks_outputs() -> None:
    class FourZeros(nn.Module):
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            return torch.zeros(len(obs), 4)

    with pytest.raises(ConfigError, match=r"FourZeros: logits must have shape \(1, 8\), got \(1, 4\)"):
        TorchModuleAgent(FourZeros(), BLIND.with_(connectivity=8))
    with pytest.raises(ConfigError, match="failed on observations of shape"):
        TorchModuleAgent(LogitsOnly(), BLIND)  # 2 inputs into a Linear(6, 4)

    class NaNOffOrigin(nn.Module):  # fine on the zero probe, NaN elsewhere
        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            off = obs.sum(1, keepdim=True) > 0
            return torch.where(off, torch.tensor(float("nan")), torch.tensor(0.0)).expand(len(obs), 4)

    nan = TorchModuleAgent(NaNOffOrigin(), PERCEPTIVE)
    with pytest.raises(ConfigError, match="logits hold NaN or"):
        nan.predict(np.ones((2, 6), dtype=np.int64))

    class BadValues(nn.Module):
        def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            return torch.zeros(len(obs), 4), torch.full((len(obs),), float("inf"))

    with pytest.raises(ConfigError, match="values must be finite"):
        TorchModuleAgent(BadValues(), PERCEPTIVE)
    with pytest.raises(ConfigError, match="needs a torch.nn.Module"):
        TorchModuleAgent(lambda x: x, PERCEPTIVE)  # type: ignore[arg-type]


def test_callable_agent() -> None:
    obs = _observations(BLIND)
    agent = CallableAgent(lambda o: np.full(len(o), 2), BLIND)
    assert isinstance(agent, Agent) and not has_values(agent)
    np.testing.assert_array_equal(agent.predict(obs), np.full(len(obs), 2))
    assert agent.predict(obs).dtype == np.int64
    for fn, problem in [
        (lambda o: np.full(len(o), 4), "action 4 outside 0..3"),
        (lambda o: np.full(len(o), -1), "action -1 outside 0..3"),
        (lambda o: np.zeros(len(o) + 1, dtype=int), r"must have shape \(64,\)"),
        (lambda o: np.zeros(len(o)), "must be integers, got dtype float64"),
        (lambda o: 1 / 0, "ZeroDivisionError"),
    ]:
        with pytest.raises(ConfigError, match=problem) as exc:
            CallableAgent(fn, BLIND).predict(obs)
        _one_line(exc)
    with pytest.raises(ConfigError, match="needs a callable"):
        CallableAgent(3, BLIND)  # type: ignore[arg-type]


# -- load_agent --------------------------------------------------------------------------------
def test_load_agent_sb3(trained: dict) -> None:
    path, model = trained[("dqn", "perceptive")]
    agent = load_agent(f"sb3:{path}", algo="dqn", env_config=PERCEPTIVE, width=SIZE, height=SIZE)
    obs = _observations(PERCEPTIVE)
    np.testing.assert_array_equal(agent.predict(obs), model.predict(obs, deterministic=True)[0])
    with pytest.raises(ConfigError, match="--algo ppo|a2c|dqn"):
        load_agent(f"sb3:{path}", env_config=PERCEPTIVE, width=SIZE, height=SIZE)
    with pytest.raises(ConfigError, match="needs the EnvConfig it observes and the maps' width and height"):
        load_agent(f"sb3:{path}", algo="dqn")
    with pytest.raises(ConfigError, match="--algo applies only to sb3"):
        load_agent("py:agent_factories:torch_policy", algo="ppo", env_config=PERCEPTIVE)
    with pytest.raises(ConfigError, match=r"use sb3:"):
        load_agent(str(path))


def test_load_agent_checkpoint(tmp_path: Path) -> None:
    import gradband as gb
    from gradband.agents.models import ActorCritic

    maps = gb.generate_maps(SIZE, 2, density=0.1, seed=0)
    model, _ = gb.train_agents(maps, BLIND, gb.TrainConfig(max_updates=2, max_seconds=5))
    gb.save_checkpoint(tmp_path / "ckpt", model, maps)
    loaded = load_agent(str(tmp_path / "ckpt"))
    assert isinstance(loaded, ActorCritic) and loaded.n_models == 2 and loaded.env_config == model.env_config
    with pytest.raises(ConfigError, match="its networks are for 6 x 6 maps, not 8 x 8"):
        load_agent(str(tmp_path / "ckpt"), width=8, height=8)
    with pytest.raises(ConfigError, match="no such checkpoint directory") as exc:
        load_agent(str(tmp_path / "missing"))
    assert "sb3:PATH.zip" in _one_line(exc) and "py:package.module:factory" in str(exc.value)


def test_load_agent_py() -> None:
    obs = _observations(PERCEPTIVE)
    module_agent = load_agent("py:agent_factories:torch_policy", env_config=PERCEPTIVE)
    assert isinstance(module_agent, TorchModuleAgent) and has_values(module_agent)
    fn_agent = load_agent("py:agent_factories:callable_policy", env_config=PERCEPTIVE)
    assert isinstance(fn_agent, CallableAgent)
    np.testing.assert_array_equal(fn_agent.predict(obs), np.ones(len(obs)))
    ready = load_agent("py:agent_factories:agent_with_config", env_config=BLIND)
    assert isinstance(ready, CallableAgent) and ready.env_config == BLIND
    with pytest.raises(ConfigError, match="states no env_config"):
        load_agent("py:agent_factories:torch_policy")


@pytest.mark.parametrize(
    ("spec", "problem"),
    [
        ("py:no_such_module_here:f", "cannot import module 'no_such_module_here' (ModuleNotFoundError"),
        ("py:agent_factories:missing", "module 'agent_factories' has no attribute 'missing'"),
        ("py:agent_factories:broken", "the factory raised RuntimeError: no agent today"),
        ("py:agent_factories:not_an_agent", "returned a int: neither an agent"),
        ("py:agent_factories:NOT_CALLABLE", "is a int, not a callable factory"),
        ("py:agent_factories", "expected py:package.module:factory"),
        ("ftp:somewhere", "unknown form 'ftp:'"),
        ("", "--agent must be"),
    ],
)
def test_load_agent_refusals(spec: str, problem: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load_agent(spec, env_config=PERCEPTIVE)
    text = _one_line(exc)
    assert problem in text, text
    if spec.startswith("ftp"):
        assert "sb3:PATH.zip" in text and "py:package.module:factory" in text


def test_sb3_is_an_optional_import(trained: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    code = (
        "import sys, gradband.agents.sb3, gradband.agents.loading, gradband.agents.adapters; "
        "assert 'stable_baselines3' not in sys.modules, 'imported SB3'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # as if not installed
    with pytest.raises(ConfigError, match=r"pip install 'gradband\[sb3\]'"):
        load_sb3(trained[("ppo", "perceptive")][0], "ppo", PERCEPTIVE, width=SIZE, height=SIZE)
