"""Settings of the adversarial training module (paper Section 4.3) and its two baselines.

:data:`METHODS` is the one list of the defences (the sweep config, the command line, the
pipeline and the report take theirs from here), :data:`METHOD_NAMES` their one set of
human-readable names, and :class:`DefenceConfig` every choice the paper leaves open about them
(``docs/paper.md``, "What the paper leaves open").

A plain frozen dataclass that imports neither PyTorch nor NumPy (as :mod:`gradband.agents.config`),
so a sweep configuration, the command line and the front door can read its defaults cheaply;
the defences themselves are :mod:`gradband.defence.defend` and the modules it names.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from gradband.agents.config import MAX_SEED, MAX_UPDATES, TrainConfig
from gradband.attack.config import CDGConfig
from gradband.attack.criteria import ValidationConfig
from gradband.errors import ConfigError

__all__ = [
    "ALL_DEFENCES",
    "DEFAULT_GR_LAMBDA",
    "CertifiedConfig",
    "MAX_ITERATED_ROUNDS",
    "METHODS",
    "METHOD_NAMES",
    "PAPER_METHODS",
    "DefenceConfig",
    "EpsilonReference",
    "Method",
]

Method = Literal["gb", "traditional", "gr", "gb-iterated"]
"""A defence: ``"gb"`` gradient-band "1:N" training (:mod:`gradband.defence.gradient_band`),
``"traditional"`` adversarial training (:mod:`gradband.defence.traditional`), ``"gr"``
input-gradient regularisation (:mod:`gradband.defence.gradient_regularisation`), and, ours (not
in the paper), ``"gb-iterated"``: 1:N training repeated for up to ``iterated_rounds`` rounds
(:mod:`gradband.defence.iterated`)."""

#: The paper's three defences, in the order of its comparison (the default of a sweep and of
#: :func:`gradband.defence.compare.compare_defences`).
PAPER_METHODS: tuple[Method, ...] = ("gb", "traditional", "gr")

#: Every defence: the paper's three, then ours. Gradient-band training comes before gradient
#: regularisation, which :func:`gradband.defence.compare.compare_defences` relies on to give GR
#: the updates GB used, and before iterated GB, whose first round is GB's.
METHODS: tuple[Method, ...] = (*PAPER_METHODS, "gb-iterated")

#: Every defence a sweep (``defences``) or ``gradband defend --method`` runs: the methods above,
#: then certified training (ours, a loop of its own: :mod:`gradband.defence.certified`, settings
#: :class:`CertifiedConfig`).
ALL_DEFENCES: tuple[str, ...] = (*METHODS, "certified")

#: How reports, tables and figures name the defences (the one place for these names).
METHOD_NAMES: dict[str, str] = {
    "gb": "gradient band (1:N)",
    "traditional": "traditional adv. training",
    "gr": "gradient regularisation",
    "gb-iterated": "iterated gradient band (ours)",
}

EpsilonReference = Literal["clean", "self"]
"""Whose greedy time on the clean map sets eps after retraining (:attr:`DefenceConfig.epsilon_reference`)."""

#: Default weight ``lambda`` of the input-gradient penalty. Measured on well-trained agents of
#: the default network (``xy+cell`` encoding, 64 hidden units; perceptive and blind presets,
#: 6 x 6 to 20 x 20 maps, one batch of 16 x 8 samples per map): the mean penalty
#: ``||d l / d z||^2`` per sample is 0.005 .. 0.17 against an actor-critic loss of 0.03 .. 0.9,
#: and the parameter gradient of the penalty has 20 .. 30 % of the norm of the loss's gradient
#: (up to ~90 % on a 20 x 20 blind map). ``lambda = 1`` thus makes the penalty a sizeable but not
#: dominant part of the update (the gradient is clipped to ``max_grad_norm`` afterwards as
#: usual). Ross and Doshi-Velez sweep lambda over orders of magnitude; so can
#: ``DefenceConfig.gr_lambda``. (The paper gives no lambda for its GR baseline.)
DEFAULT_GR_LAMBDA = 1.0

#: Upper bound of ``DefenceConfig.iterated_rounds`` (a sanity limit, not a property of the method).
MAX_ITERATED_ROUNDS = 1000


@dataclass(frozen=True)
class DefenceConfig:
    """Settings of one defence; every choice the paper leaves open.

    The budgets' defaults (2,000 updates, no wall-clock limit) are the only ones: a sweep's
    ``[defence]`` section and ``gradband defend`` take theirs from here.
    """

    method: Method = "gb"
    """Which defence: 'gb' (gradient band, 1:N), 'traditional' (brute force), 'gr' (gradient regularisation) or 'gb-iterated' (ours)."""
    train: TrainConfig | None = None
    """Trainer hyper-parameters; None: the clean agent's own TrainConfig (else TrainConfig()); budget and seed below replace its."""
    max_updates: int = 2_000
    """Retraining budget in updates (the job stops earlier once every map is well trained on its training map(s))."""
    max_seconds: float = math.inf
    """Retraining budget in wall seconds for the whole batched job."""
    test_fraction: float = 0.5
    """Share of each map's distinct example maps of V held out for the fair test (in [0, 1))."""
    seed: int = 0
    """Seed of the split, of GB's draw and of the retraining (action sampling, exploring starts)."""
    gr_lambda: float = DEFAULT_GR_LAMBDA
    """Weight lambda of the GR input-gradient penalty (DEFAULT_GR_LAMBDA, documented there)."""
    gr_updates: int = 200
    """GR trains at least this many updates before the stop rule may end it (compare_defences matches GB)."""
    traditional_examples: int | None = None
    """Traditional training: train-split example maps per agent (None: all of the train split)."""
    traditional_include_clean: bool = True
    """Traditional training: mix the clean map into each agent's list (default yes)."""
    validation: ValidationConfig = field(default_factory=ValidationConfig)
    """eps rule (epsilon_factor x T_clean, or an absolute epsilon) and F_attack weights, as in validation."""
    epsilon_reference: EpsilonReference = "clean"
    """After training, T_clean is the clean agent's ('clean', default) or agent_new's own ('self')."""
    second_round: bool = True
    """Run CDG again on agent_new's value map and attack agent_new with the fresh examples."""
    cdg: CDGConfig | None = None
    """CDG settings of the second round (None: CDGConfig())."""
    iterated_rounds: int = 5
    """'gb-iterated' (ours): at most this many rounds of 1:N training, each on one example still succeeding."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.max_updates < 1:
            raise ConfigError(f"max_updates must be at least 1, got {self.max_updates}")
        if not self.max_seconds > 0:
            raise ConfigError(f"max_seconds must be positive, got {self.max_seconds}")
        if not 0.0 <= self.test_fraction < 1.0:
            raise ConfigError(f"test_fraction must be in [0, 1), got {self.test_fraction}")
        if not (math.isfinite(self.gr_lambda) and self.gr_lambda >= 0):
            raise ConfigError(f"gr_lambda must be a finite number >= 0, got {self.gr_lambda}")
        if self.gr_updates < 0:
            raise ConfigError(f"gr_updates must be >= 0, got {self.gr_updates}")
        if self.traditional_examples is not None and self.traditional_examples < 1:
            raise ConfigError(f"traditional_examples must be at least 1, got {self.traditional_examples}")
        if not isinstance(self.validation, ValidationConfig):
            raise ConfigError(f"validation must be a ValidationConfig, got {self.validation!r}")
        if not 1 <= self.iterated_rounds <= MAX_ITERATED_ROUNDS:
            raise ConfigError(f"iterated_rounds must be in 1..{MAX_ITERATED_ROUNDS}, got {self.iterated_rounds}")
        if self.epsilon_reference not in ("clean", "self"):
            raise ConfigError(f"epsilon_reference must be 'clean' or 'self', got {self.epsilon_reference!r}")

    def train_config(self, clean: TrainConfig | None = None) -> TrainConfig:
        """The retraining's TrainConfig: ``train`` (or ``clean``, or defaults) with this budget and seed."""
        base = self.train if self.train is not None else (clean if clean is not None else TrainConfig())
        return replace(base, max_updates=self.max_updates, max_seconds=self.max_seconds, seed=self.seed)

    @property
    def epsilon_rule(self) -> str:
        """How eps is set, e.g. ``"1.5 x T_clean (clean agent)"`` or ``"30 steps"``."""
        if self.validation.epsilon is not None:
            return self.validation.rule
        who = "clean agent" if self.epsilon_reference == "clean" else "agent_new"
        return f"{self.validation.rule} ({who})"

    def to_dict(self) -> dict[str, Any]:
        """JSON data (inf / None kept as None)."""
        return {
            "method": self.method,
            "train": None if self.train is None else self.train.to_dict(),
            "max_updates": self.max_updates,
            "max_seconds": None if math.isinf(self.max_seconds) else self.max_seconds,
            "test_fraction": self.test_fraction,
            "seed": self.seed,
            "gr_lambda": self.gr_lambda,
            "gr_updates": self.gr_updates,
            "traditional_examples": self.traditional_examples,
            "traditional_include_clean": self.traditional_include_clean,
            "epsilon_factor": self.validation.epsilon_factor,
            "epsilon": self.validation.epsilon,
            "epsilon_reference": self.epsilon_reference,
            "epsilon_rule": self.epsilon_rule,
            "w1": self.validation.w1,
            "w2": self.validation.w2,
            "second_round": self.second_round,
            "cdg": None if self.cdg is None else {"degree": self.cdg.degree, "mode": self.cdg.mode},
            "iterated_rounds": self.iterated_rounds,
        }


@dataclass(frozen=True)
class CertifiedConfig:
    """Settings of certified adversarial training (ours, not in the paper; :func:`gradband.defence.certified.certified_training`)."""

    max_length: int = 2
    """L: the certificate covers every non-blocking straight baffle of 1 .. L cells."""
    rounds: int = 5
    """Most retraining rounds per map (round 0, the clean agent's certification, not counted)."""
    sample: int = 16
    """Succeeding baffles drawn per round (all of them when fewer succeed)."""
    pool: int = 64
    """Most baffle maps a map's training list keeps (the oldest dropped first); the clean map comes on top."""
    max_updates: int = 2_000
    """Updates per round and map (the trainer's budget; it stops earlier once the whole list is solved)."""
    max_seconds: float = math.inf
    """Wall-time budget of the whole call (a round under way is finished)."""
    path_ratio: float = 1.25
    """Retention: the clean map solved within path_ratio x BFS; also the trainer's stop rule."""
    seed: int = 0
    """Seed of the draws and of every retraining (round r trains with seed + r)."""
    validation: ValidationConfig = ValidationConfig()
    """eps rule and weights of F_attack (greedy only: a certificate is about the greedy policy)."""
    oracle_seconds: float | None = None
    """Ask the immunity oracle first, with this time limit (None: not asked; blind agents use the theorem)."""
    distil: bool = False
    """Where the oracle found a policy, fit the agent to it first (needs oracle_seconds)."""
    distil_steps: int = 3000
    """Most full-batch Adam steps of one distillation."""

    def __post_init__(self) -> None:
        for name, lo, hi in (
            ("max_length", 1, 64),
            ("rounds", 0, 1000),
            ("sample", 1, 100_000),
            ("pool", 1, 100_000),
            ("max_updates", 1, MAX_UPDATES),
            ("seed", 0, MAX_SEED),
            ("distil_steps", 1, 1_000_000),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
                raise ConfigError(f"{name} must be an integer in {lo}..{hi:,}, got {value!r}")
        if (
            isinstance(self.max_seconds, bool)
            or not isinstance(self.max_seconds, (int, float))
            or not self.max_seconds > 0
        ):
            raise ConfigError(f"max_seconds must be a positive number (inf allowed), got {self.max_seconds!r}")
        ok = isinstance(self.path_ratio, (int, float)) and not isinstance(self.path_ratio, bool)
        if not ok or not math.isfinite(self.path_ratio) or self.path_ratio < 1:
            raise ConfigError(f"path_ratio must be a finite number >= 1, got {self.path_ratio!r}")
        if not isinstance(self.validation, ValidationConfig) or not self.validation.greedy:
            raise ConfigError("validation must be a greedy ValidationConfig: a certificate is about the greedy policy")
        if self.oracle_seconds is not None and not (
            isinstance(self.oracle_seconds, (int, float))
            and not isinstance(self.oracle_seconds, bool)
            and 0 < self.oracle_seconds < math.inf
        ):
            raise ConfigError(f"oracle_seconds must be None or a positive finite number, got {self.oracle_seconds!r}")
        if not isinstance(self.distil, bool):
            raise ConfigError(f"distil must be true or false, got {self.distil!r}")
        if self.distil and self.oracle_seconds is None:
            raise ConfigError("distil needs the oracle's policy: set oracle_seconds")

    def to_dict(self) -> dict[str, Any]:
        """JSON data (inf as None)."""
        return {
            "max_length": self.max_length,
            "rounds": self.rounds,
            "sample": self.sample,
            "pool": self.pool,
            "max_updates": self.max_updates,
            "max_seconds": None if math.isinf(self.max_seconds) else self.max_seconds,
            "path_ratio": self.path_ratio,
            "seed": self.seed,
            "epsilon_rule": self.validation.rule,
            "w1": self.validation.w1,
            "w2": self.validation.w2,
            "oracle_seconds": self.oracle_seconds,
            "distil": self.distil,
            "distil_steps": self.distil_steps,
        }
