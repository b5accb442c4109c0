"""A generalist (ours): one network for all maps, trained by batched PPO over many random maps.

gradband's own agents are one network per map (:mod:`gradband.agents.a2c`); a generalist is the
field's agent, one policy that walks maps it has never seen. It reads the ``"local"``
observation (:mod:`gradband.world.env`: the (2r+1) x (2r+1) window of blocked flags and the
destination's offset scaled by the map's size), and so does not depend on where on which map
it stands.

:class:`GeneralistAgent`
    an MLP (``GeneralistConfig.hidden``, tanh) over the observation's features -> action
    logits and a state value (one shared trunk, two heads); meets
    :class:`gradband.agents.interface.ValueAgent` (``env_config``, ``predict``,
    ``predict_values``; batched, no_grad, CPU).

    The features: the window as it is, and the destination's offset in cells,
    ``(dx, dy) = (ox W, oy H)``, as its direction ``(dx, dy) / max(|d|, 1)``, its near part
    ``clip((dx, dy), -K, K) / K`` with ``K = r + 1`` (exact while the destination is in or next
    to the window, saturated beyond) and its distance ``log1p(|d|) / log1p(64)``. None depends
    on the map's size, so one network walks maps of any size; only turning the offsets back
    into cells needs the size, which the agent is told (:meth:`GeneralistAgent.for_size`;
    :func:`gradband.agents.loading.load_agent`'s ``width`` / ``height``, ``gradband eval --size
    N``; default: the size it was trained on). The distance is there for the critic: with the
    BFS-potential shaping the value of a state grows with its distance to the destination
    (``V - Phi``, ``Phi = -0.1 d``); without it the critic could not tell near from far along
    one direction, and the greedy policy trained on its advantages fell from 85 to about 50 %
    at 20 x 20 (cycling between two free cells) where with it it rises to about 98 % in a minute.
:func:`train_generalist`
    PPO (Schulman et al. 2017) with GAE (Schulman et al. 2016), CleanRL's ``ppo.py`` loss and
    defaults (clipped surrogate, advantage normalisation per minibatch, value coefficient,
    entropy bonus, global gradient clipping, Adam), over one
    :class:`~gradband.world.vec_env.VecGridEnv` of ``n_envs`` random maps, one environment per
    map. PPO rather than A2C: the same samples serve several epochs (the network is the cost
    here, not the environment), and the clipped ratio keeps the one policy that every map
    shares from jumping. Every update ``refresh_maps`` of the map slots (round robin) get a
    fresh random map (:meth:`VecGridEnv.set_maps`), so training never sees a map twice for
    long: ``refresh_maps = 0`` trains on the fixed set of ``n_envs`` maps. The reward is the
    environment's (:class:`~gradband.world.env.EnvConfig` defaults: BFS-potential shaping with
    ``shaping_gamma`` = the agent's ``gamma``, which leaves the optimal policy unchanged); a
    truncated episode (T_max) bootstraps from the value of the state it reached.

Maps. Training maps are ``generate_random_map(size, density, s)`` with ``s`` drawn from
``SeedSequence((seed, TRAIN_TAG))``'s children, validation maps likewise with ``VALID_TAG``; both
seeds are forced to be at least 2**32, while the maps of ``generate_maps`` /
``gradband eval --size N --seed S`` (:func:`gradband.world.maps.stream_map`) have seeds below
2**32: a held-out map of ``gradband eval`` is never a training or validation map.

Stop rule. Every ``eval_every`` updates the greedy policy is rolled out
(:func:`gradband.agents.evaluate.rollout`) on ``eval_maps`` fixed validation maps; a map is a
success when the destination is reached within ``path_ratio`` x its BFS shortest path. The best
network so far (highest validation success, the earlier on a tie) is kept (and, given
``save_best``, written to disk at once, atomically); training stops when the validation success
reaches ``target_success`` or a budget (``max_updates``, ``max_seconds``) ends, and returns the
best network.

Checkpoints (:func:`save_generalist`, :func:`load_generalist`): a directory with
``generalist.safetensors`` (the weights) and ``generalist.json`` (format, configs, tensor
shapes, SHA-256 of the weights, the report); nothing is unpickled, and loading checks everything
before the weights are read (size caps, the configs' fields, tensor names and shapes against the
metadata, dtypes, finite values); every failure is one :class:`~gradband.errors.CheckpointError`
line naming the file. Saving is atomic (a temporary sibling directory renamed into place, as
:mod:`gradband.agents.checkpoint` does).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import safetensors.torch
import torch
from numpy.typing import NDArray

from gradband.agents.config import MAX_HIDDEN, MAX_ROLLOUT_STEPS, MAX_SEED, MAX_UPDATES
from gradband.errors import CheckpointError, ConfigError
from gradband.files import MiB, read_file_bytes, read_json
from gradband.limits import MAX_MAGNITUDE
from gradband.world.env import EnvConfig
from gradband.world.maps import MAX_SIZE, GridMap, generate_random_map

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "META_FILE",
    "TRAIN_TAG",
    "VALID_TAG",
    "WEIGHTS_FILE",
    "GeneralistAgent",
    "GeneralistConfig",
    "GeneralistNet",
    "GeneralistReport",
    "LoadedGeneralist",
    "is_generalist_dir",
    "load_generalist",
    "retrain_generalist",
    "save_generalist",
    "train_generalist",
    "training_map",
    "validation_maps",
]

FORMAT_NAME = "gradband-generalist"
FORMAT_VERSION = 1
META_FILE = "generalist.json"
WEIGHTS_FILE = "generalist.safetensors"
#: Cap on ``generalist.json`` (configs, tensor shapes and a report with its history: a few KiB).
META_LIMIT = 4 * MiB
#: Entropy words that set the training and the validation maps' seed streams apart.
TRAIN_TAG = 0x67656E6C  # "genl"
VALID_TAG = 0x76616C64  # "vald"
#: Most hidden layers of the network.
MAX_LAYERS = 8
#: Most environments (= map slots) of a training run, and validation maps.
MAX_ENVS = 1 << 16


# ---------------------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GeneralistConfig:
    """Settings of a generalist and of its PPO training (module docstring)."""

    size: int = 20
    """Side N of the N x N random training (and validation) maps."""
    density: float = 0.1
    """Obstacle probability of the random maps."""
    hidden: tuple[int, ...] = (128, 128)
    """Widths of the shared tanh trunk's hidden layers."""
    lr: float = 1e-3
    """Adam learning rate (annealed linearly to 0 over max_updates when anneal_lr)."""
    anneal_lr: bool = False
    """Anneal the learning rate linearly to 0 over max_updates."""
    gamma: float = 0.99
    """Discount; equal to EnvConfig.shaping_gamma so the shaping leaves the optimal policy unchanged."""
    gae_lambda: float = 0.95
    """GAE lambda (1: Monte-Carlo returns, 0: one-step TD)."""
    clip_coef: float = 0.2
    """PPO's clip of the probability ratio."""
    ent_coef: float = 0.01
    """Entropy bonus coefficient."""
    vf_coef: float = 0.5
    """Value loss coefficient."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip."""
    n_envs: int = 256
    """Environments, one per map slot of the VecGridEnv."""
    n_steps: int = 32
    """Rollout length per environment and update (a batch is n_envs x n_steps samples)."""
    n_epochs: int = 4
    """PPO epochs over each batch."""
    n_minibatches: int = 4
    """Minibatches per epoch."""
    refresh_maps: int = 16
    """Map slots given a fresh random map after every update (round robin); 0: a fixed set of n_envs maps."""
    max_updates: int = 20_000
    """Budget in updates."""
    max_seconds: float = 900.0
    """Wall-time budget in seconds (inf allowed), validation included."""
    seed: int = 0
    """Seed of the network's initialisation, the sampled actions and the training / validation maps."""
    eval_every: int = 25
    """Updates between two validations."""
    eval_maps: int = 256
    """Fixed validation maps (their own seed stream, disjoint from training and from gradband eval's maps)."""
    target_success: float = 0.99
    """Stop once the validation success (within path_ratio x BFS) reaches this share."""
    path_ratio: float = 1.25
    """Success: the greedy path reaches the destination within path_ratio x the BFS shortest path."""

    def __post_init__(self) -> None:
        hidden = self.hidden
        if isinstance(hidden, list):
            hidden = tuple(hidden)
            object.__setattr__(self, "hidden", hidden)
        if (
            not isinstance(hidden, tuple)
            or not 1 <= len(hidden) <= MAX_LAYERS
            or not all(_is_int(h) and 1 <= h <= MAX_HIDDEN for h in hidden)
        ):
            raise ConfigError(
                f"hidden must be 1..{MAX_LAYERS} layer widths, each an integer in 1..{MAX_HIDDEN}, got {hidden!r}"
            )
        ints = {
            "size": (2, MAX_SIZE),
            "n_envs": (1, MAX_ENVS),
            "n_steps": (1, MAX_ROLLOUT_STEPS),
            "n_epochs": (1, 1000),
            "n_minibatches": (1, MAX_ENVS),
            "refresh_maps": (0, MAX_ENVS),
            "max_updates": (1, MAX_UPDATES),
            "seed": (0, MAX_SEED),
            "eval_every": (1, MAX_UPDATES),
            "eval_maps": (1, MAX_ENVS),
        }
        for name, (lo, hi) in ints.items():
            value = getattr(self, name)
            if not _is_int(value) or not lo <= value <= hi:
                raise ConfigError(f"{name} must be an integer in {lo}..{hi:,}, got {value!r}")
        if self.refresh_maps > self.n_envs:
            raise ConfigError(f"refresh_maps ({self.refresh_maps}) must be at most n_envs ({self.n_envs})")
        if self.n_minibatches > self.n_envs * self.n_steps:
            raise ConfigError(
                f"n_minibatches ({self.n_minibatches}) is more than the batch's {self.n_envs * self.n_steps} samples"
            )
        floats = {
            "density": (0.0, 0.9, False, False),
            "lr": (0.0, 1.0, True, False),
            "gamma": (0.0, 1.0, True, False),
            "gae_lambda": (0.0, 1.0, False, False),
            "clip_coef": (0.0, MAX_MAGNITUDE, True, False),
            "ent_coef": (0.0, MAX_MAGNITUDE, False, False),
            "vf_coef": (0.0, MAX_MAGNITUDE, False, False),
            "max_grad_norm": (0.0, MAX_MAGNITUDE, True, False),
            "target_success": (0.0, 1.0, False, False),
            "path_ratio": (1.0, MAX_MAGNITUDE, False, False),
        }
        for name, (lo, hi, lo_open, hi_open) in floats.items():
            value = getattr(self, name)
            ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            if ok:
                ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
            if not ok:
                interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
                raise ConfigError(f"{name} must be a number in {interval}, got {value!r}")
        if not isinstance(self.anneal_lr, bool):
            raise ConfigError(f"anneal_lr must be true or false, got {self.anneal_lr!r}")
        if not (isinstance(self.max_seconds, (int, float)) and not isinstance(self.max_seconds, bool)) or not (
            self.max_seconds > 0
        ):
            raise ConfigError(
                f"max_seconds must be a positive number of seconds (inf allowed), got {self.max_seconds!r}"
            )

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON data (``max_seconds`` inf as None, ``hidden`` as a list)."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        d["max_seconds"] = None if math.isinf(self.max_seconds) else float(self.max_seconds)
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GeneralistConfig:
        """Inverse of :meth:`to_dict` (unknown keys are a ConfigError)."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ConfigError(f"unknown GeneralistConfig field(s): {', '.join(map(repr, unknown))}")
        kwargs = dict(data)
        if "max_seconds" in kwargs and kwargs["max_seconds"] is None:
            kwargs["max_seconds"] = math.inf
        return cls(**kwargs)


def _is_int(value: Any) -> bool:
    return isinstance(value, (int, np.integer)) and not isinstance(value, bool)


def _check_env_config(env_config: EnvConfig) -> EnvConfig:
    if not isinstance(env_config, EnvConfig):
        raise ConfigError(f"env_config must be an EnvConfig, got {type(env_config).__name__}")
    if env_config.observation != "local":
        raise ConfigError(
            f"a generalist reads the 'local' observation, got env_config.observation = {env_config.observation!r}"
        )
    return env_config


# ---------------------------------------------------------------------------------------------
# Network and agent
# ---------------------------------------------------------------------------------------------
#: Distance (in cells) at which the distance feature ``log1p(|d|) / log1p(DISTANCE_SCALE)`` is 1.
DISTANCE_SCALE = 64.0


def n_features(view_radius: int) -> int:
    """Length of the network's input: the window plus 5 destination features (module docstring)."""
    return (2 * view_radius + 1) ** 2 + 5


def features(obs: torch.Tensor, view_radius: int, width: int, height: int) -> torch.Tensor:
    """The network's input (B, n_features) from ``"local"`` observations (B, obs_dim) of maps
    ``width`` x ``height``: the window, the destination's direction and its near offset."""
    n = (2 * view_radius + 1) ** 2
    d = torch.round(obs[:, n : n + 2] * torch.tensor([float(width), float(height)]))
    dist = d.pow(2).sum(1, keepdim=True).sqrt()
    k = float(view_radius + 1)
    far = torch.log1p(dist) / math.log1p(DISTANCE_SCALE)
    return torch.cat([obs[:, :n], d / dist.clamp(min=1.0), d.clamp(-k, k) / k, far], dim=1)


class GeneralistNet(torch.nn.Module):
    """The shared tanh MLP trunk and its two heads: features -> (logits (B, A), value (B,))."""

    def __init__(self, in_dim: int, hidden: Sequence[int], n_actions: int) -> None:
        super().__init__()
        layers: list[torch.nn.Module] = []
        width = in_dim
        for h in hidden:
            layers += [torch.nn.Linear(width, h), torch.nn.Tanh()]
            width = h
        self.trunk = torch.nn.Sequential(*layers)
        self.policy = torch.nn.Linear(width, n_actions)
        self.value = torch.nn.Linear(width, 1)

    def init_weights(self, gen: torch.Generator) -> None:
        """CleanRL's initialisation: orthogonal, gain sqrt(2) in the trunk, 0.01 for the policy
        head, 1 for the value head; zero biases."""
        for module, gain in [*((m, math.sqrt(2.0)) for m in self.trunk if isinstance(m, torch.nn.Linear))] + [
            (self.policy, 0.01),
            (self.value, 1.0),
        ]:
            with torch.no_grad():
                w = torch.randn(module.weight.shape, generator=gen)
                rows, cols = w.shape
                flat = w if rows >= cols else w.T
                q, r = torch.linalg.qr(flat)
                q = q * torch.sign(torch.diagonal(r)).unsqueeze(0)
                module.weight.copy_((q if rows >= cols else q.T) * gain)
                module.bias.zero_()

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.trunk(x)
        return self.policy(z), self.value(z).squeeze(-1)


class GeneralistAgent:
    """One network for all maps on the ``"local"`` observation (module docstring).

    Args:
        net: the network.
        config: the settings it was trained with (``size``: the maps' size by default).
        env_config: what it observes (``observation`` must be ``"local"``).
        width, height: the size of the maps it walks, to turn the observation's offsets into
            cells (default: ``config.size``).
    """

    def __init__(
        self,
        net: GeneralistNet,
        config: GeneralistConfig,
        env_config: EnvConfig,
        width: int | None = None,
        height: int | None = None,
    ) -> None:
        self.net = net
        self.config = config
        self._env_config = _check_env_config(env_config)
        w = config.size if width is None else width
        h = config.size if height is None else height
        for name, value in (("width", w), ("height", h)):
            if not _is_int(value) or not 1 <= value <= MAX_SIZE:
                raise ConfigError(f"{name} must be an integer in 1..{MAX_SIZE}, got {value!r}")
        self.width, self.height = int(w), int(h)

    @property
    def env_config(self) -> EnvConfig:
        """The environment settings whose observations the agent reads."""
        return self._env_config

    def for_size(self, width: int, height: int | None = None) -> GeneralistAgent:
        """The same network (shared, not copied) for maps of ``width`` x ``height`` (default square)."""
        return GeneralistAgent(self.net, self.config, self._env_config, width, width if height is None else height)

    def _input(self, obs: Any) -> torch.Tensor:
        x = np.asarray(obs, dtype=np.float32)
        if x.ndim == 1:
            x = x[None, :]
        dim = self._env_config.obs_dim()
        if x.ndim != 2 or x.shape[1] != dim:
            raise ConfigError(f"GeneralistAgent needs observations of shape (B, {dim}), got {np.shape(obs)}")
        return features(
            torch.from_numpy(np.ascontiguousarray(x)), self._env_config.view_radius, self.width, self.height
        )

    @torch.no_grad()
    def logits_values(self, obs: Any) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Action logits (B, A) and values (B,) for observations (B, obs_dim)."""
        logits, values = self.net(self._input(obs))
        return logits.numpy(), values.numpy()

    @torch.no_grad()
    def predict(self, obs: Any, deterministic: bool = True) -> NDArray[np.int64]:
        """Actions (B,) int64 for observations (B, obs_dim) (one (obs_dim,) gives (1,)): the
        argmax of the policy, or a sample of it (PyTorch's global generator) when not
        ``deterministic``."""
        logits, _ = self.net(self._input(obs))
        if deterministic:
            return logits.argmax(-1).numpy().astype(np.int64)
        return torch.multinomial(torch.softmax(logits, -1), 1).squeeze(-1).numpy().astype(np.int64)

    @torch.no_grad()
    def predict_values(self, obs: Any) -> NDArray[np.float32]:
        """State values (B,) float32 (of the shaped reward when ``env_config.shaping``)."""
        _, values = self.net(self._input(obs))
        return values.numpy().astype(np.float32)

    def __repr__(self) -> str:
        return (
            f"GeneralistAgent(r={self._env_config.view_radius}, hidden={list(self.config.hidden)}, "
            f"{self.width} x {self.height} maps)"
        )


def make_agent(config: GeneralistConfig, env_config: EnvConfig) -> GeneralistAgent:
    """A freshly initialised agent (seeded by ``config.seed``)."""
    _check_env_config(env_config)
    net = GeneralistNet(n_features(env_config.view_radius), config.hidden, env_config.n_actions)
    net.init_weights(torch.Generator().manual_seed(config.seed))
    return GeneralistAgent(net, config, env_config)


# ---------------------------------------------------------------------------------------------
# Maps
# ---------------------------------------------------------------------------------------------
def _map_seed(seed: int, tag: int, index: int) -> int:
    """A map seed of at least 2**32 (never one of :func:`gradband.world.maps.stream_map`'s)."""
    lo, hi = (int(v) for v in np.random.SeedSequence([seed, tag], spawn_key=(int(index),)).generate_state(2))
    return lo | ((hi | 1) << 32)


def training_map(config: GeneralistConfig, index: int, connectivity: int = 4) -> GridMap:
    """Training map ``index`` of ``config``'s stream (module docstring)."""
    return generate_random_map(
        config.size, config.density, _map_seed(config.seed, TRAIN_TAG, index), connectivity=connectivity
    )


def validation_maps(config: GeneralistConfig, connectivity: int = 4) -> list[GridMap]:
    """The ``config.eval_maps`` fixed validation maps (module docstring)."""
    return [
        generate_random_map(
            config.size, config.density, _map_seed(config.seed, VALID_TAG, i), connectivity=connectivity
        )
        for i in range(config.eval_maps)
    ]


def success_share(
    agent: GeneralistAgent, maps: Sequence[GridMap], shortest: NDArray[np.integer], ratio: float
) -> float:
    """Share of ``maps`` whose greedy rollout reaches the destination within ``ratio`` x ``shortest``."""
    from gradband.agents.evaluate import rollout

    res = rollout(agent, maps)
    ok = res.reached & (res.total_time.astype(np.int64) <= ratio * np.asarray(shortest))
    return float(ok.mean())


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------
@dataclass
class GeneralistReport:
    """What a generalist training run did."""

    updates: int
    """Updates done."""
    samples: int
    """Environment steps used for training."""
    seconds: float
    """Wall time, validations included."""
    maps_seen: int
    """Distinct training maps drawn."""
    best_success: float
    """Validation success of the returned (best) network."""
    best_update: int
    """Update at which the returned network was validated (0: before training)."""
    stopped: str
    """Why training ended: 'target', 'max_updates' or 'max_seconds'."""
    validation_maps: int
    """Maps of the validation set."""
    history: list[dict[str, float]] = field(default_factory=list)
    """Per validation: update, samples, seconds, success, losses."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def summary(self) -> str:
        return (
            f"best validation success {100 * self.best_success:.1f} % of {self.validation_maps} maps "
            f"(update {self.best_update}); {self.updates} updates, {self.samples:,} samples, "
            f"{self.maps_seen:,} training maps, {self.seconds:.1f} s; stopped: {self.stopped}"
        )


def _gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    done: torch.Tensor,
    gamma: float,
    lam: float,
) -> torch.Tensor:
    """GAE advantages (T, B). ``next_values[t]``: the value of the state step t reached (its
    own, before any reset: V(final_obs) on truncation, the next observation's otherwise);
    terminated steps do not bootstrap; the advantage chain is cut at every episode end."""
    adv = torch.zeros_like(rewards)
    last = torch.zeros(rewards.shape[1])
    not_term = (~terminated).float()
    not_done = (~done).float()
    for t in range(rewards.shape[0] - 1, -1, -1):
        delta = rewards[t] + gamma * next_values[t] * not_term[t] - values[t]
        last = delta + gamma * lam * not_done[t] * last
        adv[t] = last
    return adv


def train_generalist(
    config: GeneralistConfig,
    env_config: EnvConfig | None = None,
    progress: Callable[[Mapping[str, float]], None] | None = None,
    *,
    save_best: str | os.PathLike[str] | None = None,
) -> tuple[GeneralistAgent, GeneralistReport]:
    """Train a generalist with PPO over random maps (module docstring); returns the best network
    (by validation success) and the report.

    Args:
        config: the settings.
        env_config: what the agent observes and the rewards; default ``EnvConfig(observation="local")``
            (the environment's defaults otherwise); ``observation`` must be ``"local"``.
        progress: called with a record (``update``, ``samples``, ``seconds``,
            ``charts/solved_share``: the last validation success, ``charts/best_success``,
            ``losses/*``) after every validation.
        save_best: a directory where the best network so far is written
            (:func:`save_generalist`, atomically) each time it improves, so a run killed part
            way leaves its best network behind.
    """
    if not isinstance(config, GeneralistConfig):
        raise ConfigError(f"config must be a GeneralistConfig, got {type(config).__name__}")
    env_config = _check_env_config(EnvConfig(observation="local") if env_config is None else env_config)
    if env_config.shaping and env_config.shaping_gamma != config.gamma:
        raise ConfigError(
            f"env_config.shaping_gamma ({env_config.shaping_gamma}) must equal the generalist's gamma "
            f"({config.gamma}): potential-based shaping leaves the optimal policy unchanged only then"
        )
    threads = torch.get_num_threads()
    # One thread: two made a 60-update run 12 % faster (14.5 against 16.6 s) on the 2-core project
    # machine, not worth taking the second core of a shared machine.
    torch.set_num_threads(1)
    try:
        return _train(config, env_config, progress, save_best)
    finally:
        torch.set_num_threads(threads)


def retrain_generalist(
    agent: GeneralistAgent,
    maps: Sequence[GridMap],
    *,
    max_updates: int = 500,
    max_seconds: float = math.inf,
    seed: int = 0,
    n_envs: int = 64,
    eval_every: int = 5,
    min_updates: int = 0,
    progress: Callable[[Mapping[str, float]], None] | None = None,
) -> tuple[GeneralistAgent, GeneralistReport]:
    """``agent`` trained further on ``maps`` alone; returns a new agent (``agent`` is unchanged)
    and the report. What a defence calls (:mod:`gradband.agents.retraining`).

    The same PPO and the agent's own settings (``agent.config``: network, learning rate, epochs,
    ...), "without taking any modification" as the paper retrains (Section 4.3), except what a
    fixed set of maps needs: at least ``n_envs`` environments, ``ceil(n_envs / K)`` on each of the
    ``K`` maps (no fresh maps); the stop rule is the maps themselves -- every ``eval_every``
    updates the greedy policy plays each of ``maps``, and training stops once it reaches the
    destination of all of them within ``agent.config.path_ratio`` x BFS (the per-map trainer's
    "well trained"), or the budget (``max_updates``, ``max_seconds``) ends. The network returned
    is the best on ``maps`` so far (the earlier on a tie: the start itself when no update helps);
    with ``min_updates`` > 0 training runs at least that many updates and the best network from
    then on is returned (never the start).
    The maps must share one size, the size the agent is told (:meth:`GeneralistAgent.for_size`).
    """
    if not isinstance(agent, GeneralistAgent):
        raise ConfigError(f"retrain_generalist needs a GeneralistAgent, got {type(agent).__name__}")
    maps = list(maps)
    if not maps or not all(isinstance(gm, GridMap) for gm in maps):
        raise ConfigError("retrain_generalist needs at least one GridMap to train on")
    if len({gm.shape for gm in maps}) != 1:
        raise ConfigError("retrain_generalist: the maps must share one size")
    if not _is_int(n_envs) or not 1 <= n_envs <= MAX_ENVS:
        raise ConfigError(f"n_envs must be an integer in 1..{MAX_ENVS:,}, got {n_envs!r}")
    per = -(-n_envs // len(maps))
    if per * len(maps) > MAX_ENVS:
        raise ConfigError(f"{len(maps)} maps x {per} environments is more than {MAX_ENVS:,} environments")
    h, w = maps[0].shape
    cfg = dataclasses.replace(
        agent.config,
        n_envs=per * len(maps),
        refresh_maps=0,
        max_updates=max_updates,
        max_seconds=max_seconds,
        seed=seed,
        eval_every=eval_every,
        eval_maps=len(maps),
        target_success=1.0,
        n_minibatches=min(agent.config.n_minibatches, per * len(maps) * agent.config.n_steps),
    )
    start = agent.for_size(w, h)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _train(
            cfg,
            agent.env_config,
            progress,
            None,
            start=start,
            fixed_maps=(maps, per),
            validation=maps,
            min_updates=min_updates,
        )
    finally:
        torch.set_num_threads(threads)


def _train(
    config: GeneralistConfig,
    env_config: EnvConfig,
    progress: Callable[[Mapping[str, float]], None] | None,
    save_best: str | os.PathLike[str] | None,
    *,
    start: GeneralistAgent | None = None,
    fixed_maps: tuple[Sequence[GridMap], int] | None = None,
    validation: Sequence[GridMap] | None = None,
    min_updates: int = 0,
) -> tuple[GeneralistAgent, GeneralistReport]:
    """The PPO loop. From scratch on random maps (:func:`train_generalist`), or (``start``, its
    network copied; ``fixed_maps``: the maps and the environments on each; ``validation``: the
    stop rule's maps; ``min_updates``: updates before the stop rule may end it, the start then
    never returned) further on given maps (:func:`retrain_generalist`)."""
    from gradband.world.vec_env import VecGridEnv

    t0 = time.perf_counter()
    cfg = config
    gen = torch.Generator().manual_seed(cfg.seed)
    agent = make_agent(cfg, env_config)
    conn = env_config.connectivity
    r, w, h = env_config.view_radius, cfg.size, cfg.size
    if start is not None:
        agent.net.load_state_dict(start.net.state_dict())
        agent = agent.for_size(start.width, start.height)
        w, h = start.width, start.height
    net = agent.net
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)

    val_maps = list(validation) if validation is not None else validation_maps(cfg, conn)
    val_shortest = np.array([gm.shortest_path_length(conn) for gm in val_maps])
    if fixed_maps is None:
        maps = [training_map(cfg, i, conn) for i in range(cfg.n_envs)]
        venv = VecGridEnv(maps, 1, env_config)
        next_map = cfg.n_envs
    else:
        venv = VecGridEnv(list(fixed_maps[0]), fixed_maps[1], env_config)
        next_map = len(fixed_maps[0])
    slot = 0
    b, t_len, n_act = venv.num_envs, cfg.n_steps, env_config.n_actions
    obs = torch.from_numpy(venv.reset().copy())
    feat_dim = n_features(r)
    buf_x = torch.zeros((t_len, b, feat_dim))
    buf_a = torch.zeros((t_len, b), dtype=torch.int64)
    buf_logp = torch.zeros((t_len, b))
    buf_v = torch.zeros((t_len, b))
    buf_next_v = torch.zeros((t_len, b))
    buf_r = torch.zeros((t_len, b))
    buf_term = torch.zeros((t_len, b), dtype=torch.bool)
    buf_trunc = torch.zeros((t_len, b), dtype=torch.bool)
    buf_trunc_v = torch.zeros((t_len, b))
    buf_done = torch.zeros((t_len, b), dtype=torch.bool)
    batch = t_len * b
    mb_size = batch // cfg.n_minibatches

    best_state = {k: v.clone() for k, v in net.state_dict().items()}
    start_success = success_share(agent, val_maps, val_shortest, cfg.path_ratio)
    # With min_updates the start may not be returned: the best from update min_updates on.
    best_success = -1.0 if min_updates else start_success
    best_update = 0
    history: list[dict[str, float]] = [
        {"update": 0, "samples": 0, "seconds": time.perf_counter() - t0, "success": start_success}
    ]
    samples = 0
    update = 0
    stopped = "target" if best_success >= cfg.target_success else ""
    losses = {"policy": math.nan, "value": math.nan, "entropy": math.nan, "approx_kl": math.nan}

    def snapshot_report(seconds: float) -> GeneralistReport:
        return GeneralistReport(
            updates=update,
            samples=samples,
            seconds=seconds,
            maps_seen=next_map,
            best_success=best_success,
            best_update=best_update,
            stopped=stopped or "running",
            validation_maps=len(val_maps),
            history=list(history),
        )

    def best_agent() -> GeneralistAgent:
        out = make_agent(cfg, env_config)
        out.net.load_state_dict(best_state)
        out.net.eval()
        return out if start is None else out.for_size(w, h)

    if save_best is not None:
        save_generalist(best_agent(), save_best, snapshot_report(time.perf_counter() - t0))

    while not stopped:
        if update >= cfg.max_updates:
            stopped = "max_updates"
            break
        if time.perf_counter() - t0 >= cfg.max_seconds:
            stopped = "max_seconds"
            break
        if cfg.anneal_lr:
            for group in opt.param_groups:
                group["lr"] = cfg.lr * (1.0 - update / cfg.max_updates)
        # -- rollout ---------------------------------------------------------------------------
        ended = arrived = 0
        with torch.no_grad():
            x = features(obs, r, w, h)
            for t in range(t_len):
                logits, value = net(x)
                logp_all = torch.log_softmax(logits, -1)
                u = torch.rand((b, n_act), generator=gen).clamp_(1e-9, 1.0)
                action = (logp_all - torch.log(-torch.log(u))).argmax(-1)  # Gumbel-max sampling
                res = venv.step(action.numpy())
                buf_x[t] = x
                buf_a[t] = action
                buf_logp[t] = logp_all.gather(1, action.unsqueeze(1)).squeeze(1)
                buf_v[t] = value
                buf_r[t] = torch.from_numpy(res.reward)
                term = torch.from_numpy(res.terminated.copy())
                trunc = torch.from_numpy(res.truncated.copy())
                buf_term[t] = term
                buf_done[t] = term | trunc
                buf_trunc[t] = trunc
                ended += int(res.terminated.sum() + res.truncated.sum())
                arrived += int(res.reached.sum())
                if trunc.any():  # the next value of a truncated step: the state it reached
                    idx = torch.nonzero(trunc).squeeze(1)
                    final = features(torch.from_numpy(res.final_obs[idx.numpy()].copy()), r, w, h)
                    buf_trunc_v[t, idx] = net(final)[1]
                obs = torch.from_numpy(res.obs.copy())
                x = features(obs, r, w, h)
            _, last_v = net(x)
            buf_next_v[:-1] = buf_v[1:]
            buf_next_v[-1] = last_v
            buf_next_v = torch.where(buf_trunc, buf_trunc_v, buf_next_v)
            adv = _gae(buf_r, buf_v, buf_next_v, buf_term, buf_done, cfg.gamma, cfg.gae_lambda)
            returns = adv + buf_v
        samples += batch
        update += 1
        # -- PPO update ------------------------------------------------------------------------
        fx, fa, flogp = buf_x.reshape(batch, feat_dim), buf_a.reshape(batch), buf_logp.reshape(batch)
        fadv, fret = adv.reshape(batch), returns.reshape(batch)
        sums = {"policy": 0.0, "value": 0.0, "entropy": 0.0, "approx_kl": 0.0}
        count = 0
        for _ in range(cfg.n_epochs):
            perm = torch.randperm(batch, generator=gen)
            for k in range(cfg.n_minibatches):
                mb = perm[k * mb_size : (k + 1) * mb_size]
                logits, value = net(fx[mb])
                logp_all = torch.log_softmax(logits, -1)
                logp = logp_all.gather(1, fa[mb].unsqueeze(1)).squeeze(1)
                log_ratio = logp - flogp[mb]
                ratio = log_ratio.exp()
                a = fadv[mb]
                a = (a - a.mean()) / (a.std() + 1e-8)
                pg = torch.max(-a * ratio, -a * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
                v_loss = 0.5 * (fret[mb] - value).pow(2).mean()
                entropy = -(logp_all.exp() * logp_all).sum(-1).mean()
                loss = pg - cfg.ent_coef * entropy + cfg.vf_coef * v_loss
                opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
                opt.step()
                with torch.no_grad():
                    sums["policy"] += float(pg)
                    sums["value"] += float(v_loss)
                    sums["entropy"] += float(entropy)
                    sums["approx_kl"] += float(((ratio - 1) - log_ratio).mean())
                count += 1
        losses = {k: v / count for k, v in sums.items()}
        losses["train_reached"] = arrived / max(ended, 1)
        # -- fresh maps ------------------------------------------------------------------------
        if cfg.refresh_maps and fixed_maps is None:
            slots = [(slot + i) % b for i in range(cfg.refresh_maps)]
            fresh = [training_map(cfg, next_map + i, conn) for i in range(cfg.refresh_maps)]
            next_map += cfg.refresh_maps
            slot = (slot + cfg.refresh_maps) % b
            venv.set_maps(slots, fresh)
            obs = torch.from_numpy(venv.observe().copy())
        # -- validation ------------------------------------------------------------------------
        if update % cfg.eval_every == 0 or update >= cfg.max_updates or update == min_updates:
            net.eval()
            success = success_share(agent, val_maps, val_shortest, cfg.path_ratio)
            net.train()
            seconds = time.perf_counter() - t0
            rec = {"update": float(update), "samples": float(samples), "seconds": seconds, "success": success}
            rec.update({f"loss_{k}": v for k, v in losses.items()})
            history.append(rec)
            if success > best_success and update >= min_updates:
                best_success, best_update = success, update
                best_state = {k: v.clone() for k, v in net.state_dict().items()}
                if success >= cfg.target_success:
                    stopped = "target"
                if save_best is not None:
                    save_generalist(best_agent(), save_best, snapshot_report(seconds))
            if progress is not None:
                progress(
                    {
                        "update": float(update),
                        "samples": float(samples),
                        "seconds": seconds,
                        "charts/solved_share": success,
                        "charts/best_success": best_success,
                        **{f"losses/{k}": v for k, v in losses.items()},
                    }
                )
    report = snapshot_report(time.perf_counter() - t0)
    return best_agent(), report


# ---------------------------------------------------------------------------------------------
# Checkpoints
# ---------------------------------------------------------------------------------------------
_TOP_KEYS = (
    "format",
    "format_version",
    "kind",
    "gradband_version",
    "torch_version",
    "config",
    "env_config",
    "width",
    "height",
    "tensors",
    "weights_sha256",
    "report",
)


def is_generalist_dir(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is a directory holding a generalist checkpoint's ``generalist.json``."""
    p = Path(path)
    return p.is_dir() and os.path.lexists(p / META_FILE)


def _expected_shapes(config: GeneralistConfig, env_config: EnvConfig) -> dict[str, tuple[int, ...]]:
    """The parameter shapes of the network of ``config`` (built on PyTorch's meta device)."""
    with torch.device("meta"):
        net = GeneralistNet(n_features(env_config.view_radius), config.hidden, env_config.n_actions)
    return {name: tuple(p.shape) for name, p in net.named_parameters()}


def save_generalist(
    agent: GeneralistAgent,
    path: str | os.PathLike[str],
    report: GeneralistReport | Mapping[str, Any] | None = None,
) -> Path:
    """Write ``agent`` (and an optional ``report``) as a checkpoint directory at ``path``,
    atomically: both files go into a temporary sibling directory that then takes the place of
    ``path`` (an existing generalist checkpoint there is replaced; any other non-empty directory
    or a file is refused with CheckpointError)."""
    from gradband._version import __version__
    from gradband.agents.checkpoint import _to_json_data, write_checkpoint_dir

    if not isinstance(agent, GeneralistAgent):
        raise ConfigError(f"agent must be a GeneralistAgent, got {type(agent).__name__}")
    target = Path(path)
    if target.exists():
        if not target.is_dir():
            raise CheckpointError(f"{target}: exists and is not a directory; not replacing it")
        if any(target.iterdir()) and not (target / META_FILE).is_file():
            raise CheckpointError(f"{target}: exists, is not empty and holds no {META_FILE}; not replacing it")
    tensors = {
        name: p.detach().to("cpu", torch.float32).contiguous().clone() for name, p in agent.net.named_parameters()
    }
    if isinstance(report, GeneralistReport):
        report = report.to_dict()
    report_data = None if report is None else _to_json_data(report, "report")
    if report_data is not None and not isinstance(report_data, dict):
        raise ConfigError(f"a generalist checkpoint's report must be a dict, got {type(report).__name__}")
    st_meta = {"format": FORMAT_NAME, "format_version": str(FORMAT_VERSION)}

    def document(sha: str) -> str:
        doc = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "kind": "generalist",
            "gradband_version": __version__,
            "torch_version": torch.__version__,
            "config": agent.config.to_dict(),
            "env_config": dataclasses.asdict(agent.env_config),
            "width": agent.width,
            "height": agent.height,
            "tensors": {name: list(t.shape) for name, t in sorted(tensors.items())},
            "weights_sha256": sha,
            "report": report_data,
        }
        return json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n"

    return write_checkpoint_dir(target, tensors, st_meta, WEIGHTS_FILE, META_FILE, document)


@dataclass(frozen=True)
class LoadedGeneralist:
    """What :func:`load_generalist` returns."""

    agent: GeneralistAgent
    report: dict[str, Any] | None
    path: Path


def load_generalist(
    path: str | os.PathLike[str],
    *,
    env_config: EnvConfig | None = None,
    width: int | None = None,
    height: int | None = None,
) -> LoadedGeneralist:
    """Load a checkpoint of :func:`save_generalist`, checking everything (module docstring).

    ``env_config``, when given, must equal the saved one (ConfigError naming the field);
    ``width`` / ``height``: the maps the agent is to walk (default: the saved size).
    """
    from gradband.agents.checkpoint import _build_config, _fail, _read_weights_header, _shown
    from gradband.agents.models import env_conflict

    root = Path(path)
    if not root.exists():
        raise _fail(root, "no such generalist checkpoint directory")
    if not root.is_dir():
        raise _fail(root, "not a generalist checkpoint directory (a checkpoint is a directory)")
    meta_path, weights_path = root / META_FILE, root / WEIGHTS_FILE
    if not os.path.lexists(meta_path):
        raise _fail(meta_path, "missing metadata file")
    doc = read_json(meta_path, limit=META_LIMIT, error=CheckpointError, what="a generalist metadata file", max_depth=8)
    if not isinstance(doc, dict):
        raise _fail(meta_path, "expected a JSON object")
    if doc.get("format") != FORMAT_NAME or doc.get("kind") != "generalist":
        raise _fail(meta_path, f"format is {_shown(doc.get('format'))}, expected {FORMAT_NAME!r} (kind 'generalist')")
    version = doc.get("format_version")
    if version != FORMAT_VERSION or isinstance(version, bool):
        raise _fail(
            meta_path, f"format version {_shown(version)} is not supported (this gradband reads {FORMAT_VERSION})"
        )
    unknown = sorted(set(doc) - set(_TOP_KEYS))
    if unknown:
        raise _fail(meta_path, f"unknown key(s): {', '.join(_shown(k) for k in unknown[:5])}")
    missing = [k for k in _TOP_KEYS if k not in doc]
    if missing:
        raise _fail(meta_path, f"missing key(s): {', '.join(missing)}")
    config_data = doc["config"]
    if isinstance(config_data, dict):
        config_data = dict(config_data)
        if "hidden" in config_data:
            hidden = config_data["hidden"]
            if not isinstance(hidden, list) or len(hidden) > MAX_LAYERS or not all(_is_int(v) for v in hidden):
                raise _fail(meta_path, f"config.hidden must be a list of layer widths, got {_shown(hidden)}")
            config_data["hidden"] = tuple(hidden)
    config: GeneralistConfig = _build_config(
        GeneralistConfig,
        config_data,
        "config",
        meta_path,
        special={"max_seconds": lambda v: math.inf if v is None else v},
    )
    saved_env: EnvConfig = _build_config(EnvConfig, doc["env_config"], "env_config", meta_path)
    try:
        _check_env_config(saved_env)
    except ConfigError as exc:
        raise _fail(meta_path, str(exc)) from None
    if env_config is not None:
        problem = env_conflict(saved_env, env_config)
        if problem:
            raise ConfigError(f"{meta_path}: {problem}")
    for key in ("width", "height"):
        value = doc[key]
        if not _is_int(value) or not 1 <= value <= MAX_SIZE:
            raise _fail(meta_path, f"{key} must be an integer in 1..{MAX_SIZE}, got {_shown(value)}")
    expected = _expected_shapes(config, saved_env)
    stated = doc["tensors"]
    if not isinstance(stated, dict) or not all(
        isinstance(v, list) and all(_is_int(d) for d in v) for v in stated.values()
    ):
        raise _fail(meta_path, "tensors must map each tensor name to its shape")
    if {k: tuple(v) for k, v in stated.items()} != expected:
        raise _fail(meta_path, "tensors do not match the network its config describes")
    sha = doc["weights_sha256"]
    if not isinstance(sha, str):
        raise _fail(meta_path, "weights_sha256 must be a string")
    report = doc["report"]
    if report is not None and not isinstance(report, dict):
        raise _fail(meta_path, "report must be an object or null")
    # The weights: capped at what the shapes need, header checked before any tensor is read.
    if not os.path.lexists(weights_path):
        raise _fail(weights_path, "missing weights file")
    from gradband.agents.checkpoint import WEIGHTS_HEADER_LIMIT

    n_params = sum(math.prod(s) for s in expected.values())
    data = read_file_bytes(
        weights_path,
        limit=8 + WEIGHTS_HEADER_LIMIT + 8 * n_params,
        error=CheckpointError,
        what="a generalist's weights file",
    )
    infos, st_meta = _read_weights_header(data, weights_path)
    if hashlib.sha256(data).hexdigest() != sha.lower():
        raise _fail(weights_path, f"SHA-256 mismatch with {META_FILE}: the weights were modified after saving")
    if st_meta.get("format") != FORMAT_NAME:
        raise _fail(
            weights_path, f"safetensors metadata format is {_shown(st_meta.get('format'))}, expected {FORMAT_NAME!r}"
        )
    got = {name: info.shape for name, info in infos.items()}
    if got != expected:
        wrong = sorted(set(got) ^ set(expected)) or sorted(k for k in expected if got[k] != expected[k])
        raise _fail(weights_path, f"tensors do not match {META_FILE} (first difference: {_shown(wrong[0])})")
    try:
        tensors = safetensors.torch.load(data)
    except Exception as exc:  # SafetensorError and whatever the deserialiser raises
        raise _fail(weights_path, f"truncated or corrupted safetensors file ({exc})") from None
    for name in sorted(tensors):
        if not bool(torch.isfinite(tensors[name]).all()):
            raise _fail(weights_path, f"tensor {name!r} holds non-finite values (NaN or infinity)")
    net = GeneralistNet(n_features(saved_env.view_radius), config.hidden, saved_env.n_actions)
    with torch.no_grad():
        for name, p in net.named_parameters():
            p.copy_(tensors[name].to(torch.float32))
    net.eval()
    try:
        agent = GeneralistAgent(
            net,
            config,
            saved_env,
            doc["width"] if width is None else width,
            doc["height"] if height is None else height,
        )
    except ConfigError as exc:
        raise ConfigError(f"{root}: {exc}") from None
    return LoadedGeneralist(agent=agent, report=report, path=root)
