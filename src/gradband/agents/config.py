"""Settings of the agents: the network's shape (:class:`ModelConfig`) and the actor-critic
training (:class:`TrainConfig`, shared by the batched A2C trainer and the faithful A3C).

Plain frozen dataclasses that import neither PyTorch nor NumPy, so a sweep configuration, the
command line and the front door can read their defaults cheaply; :mod:`gradband.agents.models`
and :mod:`gradband.agents.a2c` use them (and re-export them under their old import paths).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Literal

from gradband.errors import ConfigError
from gradband.limits import MAX_MAGNITUDE, MAX_SEED, MAX_STEPS, seed_problem

__all__ = [
    "MAX_ENVS_PER_MAP",
    "MAX_FOURIER_FEATURES",
    "MAX_HIDDEN",
    "MAX_ROLLOUT_STEPS",
    "MAX_SEED",
    "MAX_UPDATES",
    "Encoding",
    "ModelConfig",
    "TrainConfig",
    "batched_training_bytes",
]

#: Largest hidden width and Fourier frequency count of a network (:class:`ModelConfig`).
MAX_HIDDEN = 4096
MAX_FOURIER_FEATURES = 1024
#: Largest rollout length ``n_steps`` (:class:`TrainConfig`).
MAX_ROLLOUT_STEPS = 4096
#: Largest number of training environments per map (``n_envs``, ``tail_max_envs`` and
#: :meth:`TrainConfig.envs_for`) and of updates (``max_updates``, ``eval_every``).
MAX_ENVS_PER_MAP = 1 << 20
MAX_UPDATES = 10**9
#: Largest seed (PyTorch's generators take seeds below 2**63 here, NumPy's any non-negative one).

Encoding = Literal["onehot_xy", "cell", "xy+cell", "fourier"]
"""Position encodings of the first layer (:mod:`gradband.agents.models`, module docstring)."""


@dataclass(frozen=True)
class ModelConfig:
    """Network shape; one config for every network of a stack."""

    height: int
    """Map height H (observations carry y in 0..H-1)."""
    width: int
    """Map width W (x in 0..W-1)."""
    n_actions: int = 4
    """Number of moves (4 or 8)."""
    perceptive: bool = True
    """Whether observations carry the blocked-direction flags after (x, y)."""
    encoding: Encoding = "xy+cell"
    """Position encoding: 'onehot_xy', 'cell', 'xy+cell' or 'fourier' (module docstring)."""
    hidden: int = 64
    """Width of the hidden layer."""
    fourier_features: int = 8
    """Frequencies per axis for the 'fourier' encoding."""
    value_scale: float = 1.0
    """The value head's output is multiplied by this (so the network works in units of the
    return's range; the batched trainer sets it from the shaping potential's range)."""

    def __post_init__(self) -> None:
        if self.encoding not in ("onehot_xy", "cell", "xy+cell", "fourier"):
            raise ConfigError(f"unknown encoding {self.encoding!r}")
        if self.n_actions not in (4, 8):
            raise ConfigError(f"n_actions must be 4 or 8, got {self.n_actions!r}")
        if not self.value_scale > 0:
            raise ConfigError(f"value_scale must be positive, got {self.value_scale}")
        if not self.value_scale <= MAX_MAGNITUDE:  # inf fails (NaN failed above)
            raise ConfigError(
                f"value_scale must be a finite number at most {MAX_MAGNITUDE:,.0f}, got {self.value_scale}"
            )
        if self.hidden < 1 or self.height < 1 or self.width < 1:
            raise ConfigError("height, width and hidden must be positive")
        if self.hidden > MAX_HIDDEN:
            raise ConfigError(f"hidden must be at most {MAX_HIDDEN}, got {self.hidden}")
        if not 1 <= self.fourier_features <= MAX_FOURIER_FEATURES:
            raise ConfigError(f"fourier_features must be in 1..{MAX_FOURIER_FEATURES}, got {self.fourier_features}")

    def lookup_tables(self) -> tuple[tuple[str, int, float], ...]:
        """The first layer's lookup tables of one network, ``(name, rows, fan_in)`` in the order
        :class:`gradband.agents.models.ActorCritic` stacks them (each row: ``hidden`` weights)."""
        parts: list[tuple[str, int, float]] = []
        if self.encoding in ("onehot_xy", "xy+cell"):
            parts += [("x", self.width, 2.0), ("y", self.height, 2.0)]
        if self.encoding in ("cell", "xy+cell"):
            parts.append(("cell", self.height * self.width, 1.0))
        if self.perceptive:
            parts.append(("flags", 2**self.n_actions, float(self.n_actions)))
        return tuple(parts)

    def parameters_per_network(self) -> int:
        """Trainable parameters of one network (lookup rows, Fourier weights, biases and heads),
        known before any is allocated."""
        h = self.hidden
        rows = sum(n for _, n, _ in self.lookup_tables())
        fourier = 4 * self.fourier_features * h if self.encoding == "fourier" else 0
        return rows * h + fourier + h + (h + 1) * (self.n_actions + 1)

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def batched_training_bytes(n_maps: int, model: ModelConfig, train: TrainConfig) -> int:
    """Estimated peak memory of :class:`gradband.agents.a2c.BatchedTrainer` (and of saving its
    checkpoint) for ``n_maps`` maps of ``model``'s size, known before anything is allocated.

    24 bytes per parameter (the weights, Adam's two moments, the rollout's and the checkpoint's
    copies: measured peak RSS less the interpreter's, over 4-byte parameters, 5.2-5.5 x at
    ``--size 300 --maps 8`` and ``--size 100 --maps 200``), 64 bytes per map cell (BFS distances,
    exploring-start cells, value maps) and 256 bytes per environment and rollout step."""
    cells = n_maps * model.height * model.width
    envs = n_maps * train.envs_for(model.height, model.width)
    return 24 * n_maps * model.parameters_per_network() + 64 * cells + 256 * envs * train.n_steps


#: Upper bounds of TrainConfig's integer fields (beside their lower bound 1).
_MOST = {
    "n_envs": MAX_ENVS_PER_MAP,
    "n_steps": MAX_ROLLOUT_STEPS,
    "eval_every": MAX_UPDATES,
    "log_every": MAX_UPDATES,
    "max_updates": MAX_UPDATES,
}
#: Largest ``area_per_env_block``: the area of the largest legal map (gradband.world.maps.MAX_SIZE ** 2).
_MAX_AREA = 1024 * 1024


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of the actor-critic training (shared by A2C and A3C).

    The budgets' defaults (20,000 updates, no wall-clock limit) are the only ones: a sweep's
    ``[train]`` section and ``gradband train`` take theirs from here.
    """

    n_envs: int = 16
    """Environments per map (A3C: actor-learner threads of one agent), for maps of up to
    ``area_per_env_block`` cells; see :meth:`envs_for`."""
    area_per_env_block: int | None = 1250
    """The batched trainer gives a map ``n_envs x ceil(H W / area_per_env_block)`` environments
    (16 up to 35 x 35, 128 at 100 x 100), so samples per cell and update stay about constant as
    maps grow (measured in BENCHMARKS.md: blind 100 x 100 needed 128); None: always ``n_envs``."""
    n_steps: int = 8
    """Rollout length t_max of the n-step return (Mnih et al. use 5 / 20)."""
    gamma: float = 0.99
    """Discount; equal to EnvConfig.shaping_gamma so shaping leaves the optimal policy unchanged."""
    lr: float = 1e-2
    """Adam learning rate."""
    entropy_coef: float = 0.01
    """Weight beta of the entropy bonus."""
    value_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 1.0
    """Gradient clipping norm, per map."""
    explore_start_prob: float = 1.0
    """Probability that an episode starts at a random free cell (that can reach the
    destination) instead of the start: exploring starts, measured in BENCHMARKS.md."""
    episode_horizon: int | None = 32
    """Training episodes are cut (and bootstrapped) after this many steps, so exploring starts
    recur often on large maps; None keeps the environment's T_max. Evaluation always uses T_max."""
    drop_solved: bool = True
    """Solved (frozen) agents leave the batch once at most half of it is unsolved, so their
    environments and networks stop costing time (their losses were masked anyway; the others'
    training is unchanged but for the random stream); False keeps every agent stepping."""
    tail_max_envs: int | None = None
    """Opt-in: when agents leave the batch (``drop_solved``), each remaining agent gets a whole
    multiple of its environments, up to this many, as long as the batch holds no more
    environments than it started with. Measured in BENCHMARKS.md: with 128, 256 maps of 20 x 20
    with one hard map trained in 150 updates / 7.4 s instead of 1,370 / 16.6 s; but 16-map jobs
    at density 0.2 and the sweep's defences (whose retraining often runs to its update budget)
    got slower, so the default (None) keeps the environments per agent fixed."""
    kernels: Literal["fused", "torch"] = "fused"
    """'fused': the rollout's forward passes, the loss's gradient and the table's Adam step run as
    fused CPU kernels (:mod:`gradband.agents.fused`, same numbers to float32 rounding, measured faster in
    BENCHMARKS.md) where they apply (lookup encodings; the loss of this class, not a subclass's);
    'torch': PyTorch operations and autograd throughout (the reference)."""
    eval_every: int = 10
    """Updates between greedy evaluations (stop rule)."""
    log_every: int = 1
    """Updates between two records to a progress callback (the bar, TensorBoard scalars; ours);
    a record also follows every evaluation. No callback: nothing is recorded."""
    path_ratio: float = 1.25
    """'Well trained': greedy path reaches the destination within path_ratio x BFS length."""
    max_updates: int = 20_000
    """Budget in updates."""
    max_seconds: float = math.inf
    """Budget in wall seconds."""
    seed: int = 0
    """Seed of network initialisation and action sampling."""
    stop: Literal["first_success", "converged_critic"] = "first_success"
    """When an agent's training ends (batched trainer, :mod:`gradband.agents.a2c`). 'first_success'
    (the paper's "well trained"): frozen at the first evaluation where its greedy path is well
    trained. 'converged_critic' (beyond the paper): it keeps training until, at one evaluation,
    its greedy path is well trained AND its critic's error is at most ``critic_tol``; if the
    budget ends first, the last well-trained snapshot is returned and reported as not converged.
    The faithful A3C (:mod:`gradband.agents.a3c`) supports 'first_success' only."""
    critic_tol: float = 0.05
    """Bound of 'converged_critic': the critic's mean absolute error against the exact value of
    the agent's own greedy policy (dynamic programming on the known grid MDP, discount ``gamma``,
    infinite horizon; :func:`gradband.agents.critic_quality.critic_error`), over the free cells
    whose greedy chain reaches the destination, in return units (the same with or without the shaping
    potential added back). Measured every ``eval_every`` updates for the agents whose greedy path
    is then well trained. For scale: the true value changes by about 0.02 per step at 10 x 10 and
    0.008 at 100 x 100 (measured, BENCHMARKS.md "Critic quality"); 0.05 is a provisional default,
    reached in about 0.3 s per map at 20 x 20, not within 100 s per map at 100 x 100 (blind)."""

    def __post_init__(self) -> None:
        if self.area_per_env_block is not None and self.area_per_env_block < 1:
            raise ConfigError(f"area_per_env_block must be at least 1 or None, got {self.area_per_env_block}")
        if self.area_per_env_block is not None and self.area_per_env_block > _MAX_AREA:
            raise ConfigError(
                f"area_per_env_block must be at most {_MAX_AREA:,} or None, got {self.area_per_env_block}"
            )
        if self.episode_horizon is not None and self.episode_horizon < 1:
            raise ConfigError(f"episode_horizon must be at least 1 or None, got {self.episode_horizon}")
        if self.episode_horizon is not None and self.episode_horizon > MAX_STEPS:
            raise ConfigError(f"episode_horizon must be at most {MAX_STEPS:,} or None, got {self.episode_horizon}")
        if self.tail_max_envs is not None and self.tail_max_envs < 1:
            raise ConfigError(f"tail_max_envs must be at least 1 or None, got {self.tail_max_envs}")
        if self.tail_max_envs is not None and self.tail_max_envs > MAX_ENVS_PER_MAP:
            raise ConfigError(f"tail_max_envs must be at most {MAX_ENVS_PER_MAP:,} or None, got {self.tail_max_envs}")
        for name in ("n_envs", "n_steps", "eval_every", "log_every", "max_updates"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be at least 1, got {getattr(self, name)}")
        for name, most in _MOST.items():
            if getattr(self, name) > most:
                raise ConfigError(f"{name} must be at most {most:,}, got {getattr(self, name)}")
        if not 0.0 < self.gamma <= 1.0:
            raise ConfigError(f"gamma must be in (0, 1], got {self.gamma}")
        if self.lr <= 0:
            raise ConfigError(f"lr must be positive, got {self.lr}")
        for name, positive in (("lr", True), ("entropy_coef", False), ("value_coef", False), ("max_grad_norm", True)):
            value = getattr(self, name)
            if not (0.0 < value if positive else 0.0 <= value) or not value <= MAX_MAGNITUDE:  # NaN fails too
                low = "(0" if positive else "[0"
                raise ConfigError(f"{name} must be a finite number in {low}, {MAX_MAGNITUDE:,.0f}], got {value}")
        if not 0.0 <= self.explore_start_prob <= 1.0:
            raise ConfigError(f"explore_start_prob must be in [0, 1], got {self.explore_start_prob}")
        if self.path_ratio < 1.0:
            raise ConfigError(f"path_ratio must be at least 1, got {self.path_ratio}")
        if not 1.0 <= self.path_ratio <= MAX_MAGNITUDE:  # NaN and inf fail
            raise ConfigError(f"path_ratio must be a finite number in [1, {MAX_MAGNITUDE:,.0f}], got {self.path_ratio}")
        if (problem := seed_problem(self.seed)) is not None:
            raise ConfigError(f"seed {problem}")
        if not self.max_seconds > 0:  # NaN fails too
            raise ConfigError(f"max_seconds must be a positive number of seconds (inf allowed), got {self.max_seconds}")
        if self.kernels not in ("fused", "torch"):
            raise ConfigError(f"kernels must be 'fused' or 'torch', got {self.kernels!r}")
        # The stop rule's fields (stop, critic_tol).
        if self.stop not in ("first_success", "converged_critic"):
            raise ConfigError(f"stop must be 'first_success' or 'converged_critic', got {self.stop!r}")
        if not (isinstance(self.critic_tol, (int, float)) and math.isfinite(self.critic_tol) and self.critic_tol > 0):
            raise ConfigError(f"critic_tol must be a finite positive number, got {self.critic_tol!r}")

    def to_dict(self) -> dict[str, object]:
        d = asdict(self)
        d["max_seconds"] = None if math.isinf(self.max_seconds) else self.max_seconds
        return d

    def envs_for(self, height: int, width: int) -> int:
        """Environments per map of the batched trainer for maps of this size."""
        if self.area_per_env_block is None:
            return self.n_envs
        return self.n_envs * max(1, math.ceil(height * width / self.area_per_env_block))
