"""Asynchronous advantage actor-critic (A3C) for one map, as in the paper.

Chen et al. train one A3C agent per map. This module is the faithful asynchronous algorithm of
Mnih et al. 2016, "Asynchronous Methods for Deep Reinforcement Learning" (ICML), Algorithm S3
("asynchronous advantage actor-critic, pseudocode for each actor-learner thread"); the batched
synchronous variant that trains many maps at once is :mod:`gradband.agents.a2c`.

Algorithm S3, as done here
--------------------------
A *global* :class:`~gradband.agents.models.ActorCritic` (``n_models=1``) has its parameters in shared
memory (``share_memory()``). Each of ``k`` actor-learner processes owns a local copy and its own
:class:`~gradband.world.env.GridPathEnv` and repeats (:func:`worker_update`):

1. reset gradients; synchronise the local parameters from the global ones (theta' <- theta);
2. act with the local policy for up to ``t_max = TrainConfig.n_steps`` steps, or until the episode
   ends;
3. R = 0 after a terminal state, R = V(s_t; theta') otherwise; R <- r_i + gamma R backwards
   (:func:`gradband.agents.a2c.n_step_returns`);
4. accumulate the gradient of the actor-critic loss -log pi(a|s) (R - V) - beta H(pi) + c_v
   (R - V)^2 / 2 (:func:`gradband.agents.a2c.actor_critic_loss`) on the local copy;
5. apply it to the global parameters with a shared optimiser, lock-free (Hogwild, Recht et al.
   2011): the local gradients are handed to the global parameters and every process steps the
   same shared parameters and the same shared optimiser statistics without a lock;
6. T <- T + t (a shared global step counter, ``mp.Array``), until T > T_max.

Shared optimisers
-----------------
:class:`SharedRMSprop` is the paper's "RMSProp with shared statistics" (its Eq. 8-9:
``g = alpha g + (1 - alpha) dtheta^2``, ``theta <- theta - eta dtheta / sqrt(g + eps)``), with
the authors' alpha = 0.99 and eps = 0.1 (as Mnih gave them to the author of the async-rl
reimplementation, github.com/muupan/async-rl/wiki). :class:`SharedAdam` is Adam with shared
moment estimates. Both create their state eagerly and ``share_memory_()`` it, so every process
updates the same statistics. **Default: ``optimizer="adam"``** — a deviation from the paper,
chosen so that the hyper-parameters of :class:`~gradband.agents.config.TrainConfig` (``lr`` is an Adam
learning rate, tuned on the batched trainer) mean the same in both engines and the A3C / A2C
comparison measures the asynchrony only; with them, the paper's RMSProp needs several times more
steps on 20 x 20 maps (``benchmarks/bench_a3c_vs_a2c.py --optimizer rmsprop``).
``optimizer="rmsprop"`` gives the paper's optimiser (with ``TrainConfig.lr`` as eta; the paper's
Atari value is 7e-4, linearly annealed to 0).

Lock-free Adam needs care that RMSProp does not: ``torch.optim.Adam``'s order of reads and writes
lets one process apply another's gradient (already in the first moment) without its square
(not yet in the second moment), a step of about ``lr * g / eps`` wherever the second moment was
still 0. With it, about half of our 2-worker runs on 20 x 20 maps never got well trained;
:meth:`SharedAdam.step` orders its reads and writes so that this cannot happen (details there).
RMSProp's step is bounded by ``eta |dtheta| / sqrt(eps)`` whatever the races.

Stop rule ("well trained")
--------------------------
The main process polls the shared step counter; every ``eval_every_steps`` global steps (default
``eval_every * n_envs * n_steps``, the number of samples per map between two evaluations of the
batched trainer) it copies the global parameters into a snapshot and rolls the snapshot's greedy
policy out with :func:`gradband.agents.evaluate.rollout`. The map is *solved* when the destination is
reached within ``TrainConfig.path_ratio`` x the BFS shortest path; the main process then sets a
shared ``mp.Event`` and every worker stops after its current update. The returned model is that
snapshot, so it meets the bar by construction (the global parameters may have moved on by a few
in-flight updates). Budgets: ``max_global_steps`` (shared counter; each worker checks it before
an update, so a run may overshoot by at most ``n_workers * t_max`` steps) and ``max_seconds``.

Processes
---------
``n_workers >= 2`` starts that many actor-learner processes (the paper used 16 threads on
16 cores; the default here is 2, for 2-core machines) with ``torch.multiprocessing`` in the ``"spawn"``
context (default; ``start_method=`` takes ``"fork"`` or ``"forkserver"`` too). Spawn is chosen
because forking a process that has already run PyTorch's thread pools can deadlock, and because
Python 3.12+ warns (DeprecationWarning) when a multi-threaded process forks; spawn is also the
default on macOS and Windows. The price is one fresh interpreter per worker (about 2 s to import
PyTorch) for every call, i.e. every map. A script that calls :func:`train_a3c` with workers must guard its entry point with
``if __name__ == "__main__":`` (spawn re-imports the main module). Each worker process runs
PyTorch on one thread (``torch.set_num_threads(1)``). ``n_workers == 1`` runs in the calling
process with no subprocess at all, and is deterministic for a fixed ``TrainConfig.seed``
(a worker's sampling and exploring-start generators are seeded from ``(seed, rank)``). With two
or more workers the interleaving of the lock-free updates, hence the result, varies run to run,
as in the paper.

Deviations from Algorithm S3, each also commented where it happens: Adam by default (above);
a constant learning rate (the paper anneals it linearly to 0 over a fixed budget; here the
budget is open-ended, ended by the stop rule); the per-update loss is the *mean* over the
rollout's steps instead of the sum (so TrainConfig's hyper-parameters mean what they mean in the
batched trainer); gradient-norm clipping of the local gradient (``max_grad_norm``; Algorithm S3
has none); a time-limit truncation at ``T_max`` bootstraps from V of the state reached (Pardo
et al. 2018) instead of treating it as terminal; optional exploring starts
(``explore_start_prob``, off by default); the greedy-evaluation stop rule itself (the paper's
"well trained" is not defined further).
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.multiprocessing as mp
from numpy.typing import NDArray

from gradband.agents.a2c import TrainReport, actor_critic_loss, n_step_returns
from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.evaluate import rollout
from gradband.agents.models import ActorCritic, agent_env_config
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig, GridPathEnv
from gradband.world.maps import GridMap

__all__ = [
    "SharedAdam",
    "SharedRMSprop",
    "WorkerState",
    "make_shared_optimizer",
    "new_worker_state",
    "sync_local",
    "train_a3c",
    "worker_seed",
    "worker_update",
]

OptimizerName = Literal["adam", "rmsprop"]
ProgressFn = Callable[[dict[str, float]], None]

#: Seconds the main process sleeps between two looks at the shared counter.
POLL_SECONDS = 0.02


# ---------------------------------------------------------------------------------------------
# Shared optimisers
# ---------------------------------------------------------------------------------------------
def _share_state(optimizer: torch.optim.Optimizer) -> None:
    """Move every tensor of an optimiser's state to shared memory (idempotent)."""
    for state in optimizer.state.values():
        for value in state.values():
            if torch.is_tensor(value):
                value.share_memory_()


class SharedAdam(torch.optim.Optimizer):
    """Adam (Kingma and Ba 2015) whose moment estimates and step count live in shared memory.

    The state is created eagerly at construction (``torch.optim.Adam`` creates it lazily, in the
    first step, which would give every process private statistics) and ``share_memory_()``'d.
    Every process then steps the same shared parameters with the same shared statistics, without
    a lock (Hogwild). The update is Adam's (bias-corrected, ``eps`` outside the square root, as
    ``torch.optim.Adam``), but written for lock-free use (see :meth:`step`).

    Deviation from A3C: the paper uses shared RMSProp (:class:`SharedRMSprop`); Adam is the
    default here (module docstring).
    """

    def __init__(
        self,
        params: Iterable[torch.nn.Parameter],
        lr: float = 1e-3,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        if lr <= 0 or eps < 0 or not all(0.0 <= b < 1.0 for b in betas):
            raise ConfigError(f"bad Adam settings lr={lr}, betas={betas}, eps={eps}")
        super().__init__(params, {"lr": lr, "betas": tuple(betas), "eps": eps})
        for group in self.param_groups:
            for p in group["params"]:
                state = self.state[p]
                state["step"] = torch.zeros((), dtype=torch.float64)
                state["exp_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
                state["exp_avg_sq"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        self.share_memory()

    def share_memory(self) -> SharedAdam:
        """Move every state tensor to shared memory (idempotent)."""
        _share_state(self)
        return self

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        """One Adam step with the current ``.grad``, safe to run in several processes at once.

        ``torch.optim.Adam`` updates ``m`` (exp_avg) before ``v`` (exp_avg_sq) and reads ``v``
        before ``m``. Run lock-free by two processes, one of them can then apply an ``m`` that
        already holds the other's gradient with a ``v`` that does not hold its square yet; where
        ``v`` was near 0 (a cell seen for the first time) that step is ~``lr * g / eps``, and
        it wrecked about half of our 2-worker runs on 20 x 20 maps. Here the shared statistics
        are written in the opposite order (``v``, then ``m``) and read in program order (``m``,
        then ``v``), so a process that sees another's contribution in ``m`` also sees it in
        ``v`` (stores and loads are not reordered among themselves on x86-64; elsewhere the
        ordering is best effort). Only a lost update of two processes writing the same element
        at the same instant remains, as in any Hogwild scheme.
        """
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            lr, (beta1, beta2), eps = group["lr"], group["betas"], group["eps"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                grad = p.grad
                state = self.state[p]
                m, v = state["exp_avg"], state["exp_avg_sq"]
                state["step"] += 1  # shared; a lost increment only shifts the bias correction
                t = max(float(state["step"]), 1.0)
                v.mul_(beta2).addcmul_(grad, grad, value=1.0 - beta2)  # write v first ...
                m.lerp_(grad, 1.0 - beta1)  # ... then m
                m_now = m.clone()  # read m first ...
                denom = v.sqrt().div_(math.sqrt(1.0 - beta2**t)).add_(eps)  # ... then v
                p.addcdiv_(m_now, denom, value=-lr / (1.0 - beta1**t))
        return loss


class SharedRMSprop(torch.optim.Optimizer):
    """The paper's RMSProp with shared statistics (Mnih et al. 2016, Section 4, Eq. 8-9).

    ``g <- alpha g + (1 - alpha) dtheta^2`` and ``theta <- theta - eta dtheta / sqrt(g + eps)``,
    elementwise, with one ``g`` per parameter in shared memory for all actor-learners. Note
    ``eps`` sits *inside* the square root, as in the paper's Eq. 9 (``torch.optim.RMSprop`` adds
    it outside). Defaults alpha = 0.99, eps = 0.1, eta = 7e-4: the values of the A3C authors.
    """

    def __init__(
        self,
        params: Iterable[torch.nn.Parameter],
        lr: float = 7e-4,
        alpha: float = 0.99,
        eps: float = 0.1,
    ) -> None:
        if lr <= 0 or not 0.0 <= alpha < 1.0 or eps < 0:
            raise ConfigError(f"bad RMSProp settings lr={lr}, alpha={alpha}, eps={eps}")
        super().__init__(params, {"lr": lr, "alpha": alpha, "eps": eps})
        for group in self.param_groups:
            for p in group["params"]:
                state = self.state[p]
                state["step"] = torch.zeros((), dtype=torch.get_default_dtype())
                state["square_avg"] = torch.zeros_like(p, memory_format=torch.preserve_format)
        self.share_memory()

    def share_memory(self) -> SharedRMSprop:
        """Move every state tensor to shared memory (idempotent)."""
        _share_state(self)
        return self

    @torch.no_grad()
    def step(self, closure: Callable[[], float] | None = None) -> float | None:  # type: ignore[override]
        loss = None
        if closure is not None:
            with torch.enable_grad():
                loss = closure()
        for group in self.param_groups:
            lr, alpha, eps = group["lr"], group["alpha"], group["eps"]
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                g = state["square_avg"]
                g.mul_(alpha).addcmul_(p.grad, p.grad, value=1.0 - alpha)
                p.addcdiv_(p.grad, g.add(eps).sqrt_(), value=-lr)
                state["step"] += 1
        return loss


def make_shared_optimizer(
    model: ActorCritic, config: TrainConfig, optimizer: OptimizerName = "adam"
) -> torch.optim.Optimizer:
    """The shared optimiser over ``model``'s (shared) parameters, learning rate ``config.lr``."""
    if optimizer == "adam":
        return SharedAdam(model.parameters(), lr=config.lr)
    if optimizer == "rmsprop":
        return SharedRMSprop(model.parameters(), lr=config.lr)
    raise ConfigError(f"optimizer must be 'adam' or 'rmsprop', got {optimizer!r}")


# ---------------------------------------------------------------------------------------------
# One actor-learner
# ---------------------------------------------------------------------------------------------
@dataclass
class WorkerState:
    """What an actor-learner carries from one update to the next (its episode in progress)."""

    obs: NDArray[np.int64]
    """Current observation of the worker's environment."""
    base_map: GridMap
    """The training map (exploring starts move the start of a copy of it)."""
    rng: np.random.Generator
    """Generator of the exploring starts."""
    reachable: NDArray[np.int64]
    """Flat cells y * W + x from which the destination is reachable (exploring starts)."""
    episode_return: float = 0.0
    episode_length: int = 0
    episodes: int = 0
    """Episodes finished by this worker."""
    steps: int = 0
    """Environment steps taken by this worker."""
    updates: int = 0
    """Global updates applied by this worker."""
    recent_returns: list[float] = field(default_factory=list)
    """Returns of the last few finished episodes (at most 20)."""


def worker_seed(seed: int, rank: int) -> tuple[int, int]:
    """(torch seed of the action sampling, numpy seed of the exploring starts) of worker ``rank``."""
    s = np.random.SeedSequence([int(seed), int(rank)]).generate_state(2, dtype=np.uint64)
    return int(s[0] % (2**63)), int(s[1] % (2**63))


def new_worker_state(env: GridPathEnv, seed: int = 0, connectivity: int | None = None) -> WorkerState:
    """Reset ``env`` on its map and return a fresh :class:`WorkerState` (``seed`` seeds the
    exploring starts)."""
    gm = env.map
    conn = env.config.connectivity if connectivity is None else connectivity
    obs, _ = env.reset(options={"map": gm})
    reachable = np.flatnonzero(gm.distance_field(conn).ravel() > 0).astype(np.int64)
    return WorkerState(obs=obs, base_map=gm, rng=np.random.default_rng(seed), reachable=reachable)


def _reset_episode(env: GridPathEnv, state: WorkerState, config: TrainConfig) -> NDArray[np.int64]:
    """Start a new episode. Deviation (optional, off by default): exploring starts — with
    probability ``explore_start_prob`` the episode starts at a random cell that can reach the
    destination (a copy of the map with the start moved there), so the critic sees more of it."""
    gm = state.base_map
    p = config.explore_start_prob
    if p > 0.0 and state.reachable.size and state.rng.random() < p:
        cell = int(state.reachable[state.rng.integers(state.reachable.size)])
        moved = GridMap(gm.obstacles, (cell % gm.width, cell // gm.width), gm.goal, name=gm.name)
        obs, _ = env.reset(options={"map": moved})
    elif env.map is not gm:
        obs, _ = env.reset(options={"map": gm})
    else:
        obs, _ = env.reset()
    return obs


@torch.no_grad()
def sync_local(local_model: ActorCritic, global_model: ActorCritic) -> None:
    """theta' <- theta: copy the global (shared) parameters into the local copy."""
    for lp, gp in zip(local_model.parameters(), global_model.parameters(), strict=True):
        lp.copy_(gp)


def _as_obs(obs: NDArray[np.int64] | list[NDArray[np.int64]]) -> torch.Tensor:
    return torch.as_tensor(np.asarray(obs, dtype=np.int64)).reshape(1, -1, np.asarray(obs).shape[-1])


def worker_update(
    local_model: ActorCritic,
    global_model: ActorCritic,
    optimizer: torch.optim.Optimizer,
    env: GridPathEnv,
    state: WorkerState,
    config: TrainConfig,
    gen: torch.Generator,
    *,
    counter: Any = None,
) -> dict[str, float]:
    """One pass of Algorithm S3's loop: sync, a t_max-step rollout, one global update.

    Args:
        local_model: this worker's private copy (``n_models=1``).
        global_model: the shared network; its parameters are stepped in place.
        optimizer: a shared optimiser over ``global_model``'s parameters.
        env: this worker's environment; ``state`` holds its episode in progress.
        config: hyper-parameters (``n_steps`` is t_max).
        gen: generator of the action sampling.
        counter: optional shared ``mp.Array('q', 2)`` [global steps T, global updates]; this
            update's steps are added to it under its lock.

    Returns the steps taken and the loss parts of this update.

    Run it with one intra-op thread (``torch.set_num_threads(1)``, as the worker processes and
    :func:`train_a3c` do): on these single-observation tensors PyTorch's thread pool only adds
    overhead, milliseconds per op when the cores are busy.
    """
    # 1. Reset gradients; synchronise thread-specific parameters theta' = theta.
    local_model.zero_grad(set_to_none=True)
    sync_local(local_model, global_model)

    # 2. Act for t_max steps or until the episode ends (Algorithm S3 stops the rollout at a
    # terminal state; the next update starts the next episode).
    obs_l: list[NDArray[np.int64]] = []
    actions_l: list[int] = []
    rewards_l: list[float] = []
    terminated = truncated = False
    truncated_value = 0.0
    finished_returns: list[float] = []
    with torch.no_grad():
        for _ in range(config.n_steps):
            logits, _ = local_model(_as_obs(state.obs))
            probs = torch.softmax(logits.reshape(-1), dim=-1)
            action = int(torch.multinomial(probs, 1, generator=gen))
            next_obs, reward, terminated, truncated, _ = env.step(action)
            obs_l.append(state.obs)
            actions_l.append(action)
            rewards_l.append(reward)
            state.episode_return += reward
            state.episode_length += 1
            state.obs = next_obs
            if terminated or truncated:
                if truncated and not terminated:
                    # Deviation: the time limit T_max is not a terminal state of the task, so
                    # the return bootstraps from V of the state reached (Pardo et al. 2018);
                    # Algorithm S3 only knows true terminals.
                    _, v = local_model(_as_obs(next_obs))
                    truncated_value = float(v.reshape(()))
                finished_returns.append(state.episode_return)
                state.episodes += 1
                state.episode_return, state.episode_length = 0.0, 0
                state.obs = _reset_episode(env, state, config)
                break
        # 3. R = 0 for a terminal s_t, V(s_t; theta'_v) otherwise.
        _, boot = local_model(_as_obs(state.obs))
    t_len = len(rewards_l)
    rew = torch.tensor(rewards_l, dtype=torch.float32).reshape(t_len, 1)
    term = torch.zeros(t_len, 1, dtype=torch.bool)
    trunc = torch.zeros(t_len, 1, dtype=torch.bool)
    trunc_v = torch.zeros(t_len, 1)
    term[-1, 0] = bool(terminated)
    trunc[-1, 0] = bool(truncated and not terminated)
    trunc_v[-1, 0] = truncated_value
    returns = n_step_returns(rew, term, trunc, trunc_v, boot.reshape(1), config.gamma)

    # 4. Accumulate gradients wrt theta' and theta'_v. One batched forward of the rollout's
    # observations with the (unchanged) local parameters equals the per-step forwards.
    logits, values = local_model(_as_obs(obs_l))
    actions = torch.tensor(actions_l, dtype=torch.int64).reshape(1, t_len)
    loss, parts = actor_critic_loss(logits, values, actions, returns.reshape(1, t_len), config)
    # Deviation: mean over the rollout's steps (Algorithm S3 sums the per-step gradients), so
    # lr and max_grad_norm mean what they mean in the batched trainer.
    loss.mean().backward()
    # Deviation: gradient-norm clipping of the local gradient (not in Algorithm S3).
    grad_norm = torch.nn.utils.clip_grad_norm_(local_model.parameters(), config.max_grad_norm)

    # 5. Asynchronous update of theta and theta_v using the local gradients: hand the local
    # gradients to the global parameters and step the shared optimiser, with no lock (Hogwild).
    # The .grad of a shared parameter is private to each process; only the data is shared.
    for lp, gp in zip(local_model.parameters(), global_model.parameters(), strict=True):
        gp.grad = None if lp.grad is None else lp.grad.clone()
    optimizer.step()
    # Deviation: constant learning rate (the paper anneals it linearly to 0 over a fixed budget).
    for gp in global_model.parameters():
        gp.grad = None

    # 6. T <- T + t.
    state.steps += t_len
    state.updates += 1
    if counter is not None:
        with counter.get_lock():
            counter[0] += t_len
            counter[1] += 1
    if finished_returns:
        state.recent_returns = (state.recent_returns + finished_returns)[-20:]
    with torch.no_grad():
        return {
            "steps": float(t_len),
            "episodes_finished": float(len(finished_returns)),
            "losses/loss": float(loss.mean()),
            "losses/policy": float(parts["policy"].mean()),
            "losses/value": float(parts["value"].mean()),
            "losses/entropy": float(parts["entropy"].mean()),
            "grad_norm": float(grad_norm),
        }


def _local_copy(global_model: ActorCritic) -> ActorCritic:
    local = ActorCritic(global_model.config, n_models=1, env_config=global_model.env_config)
    sync_local(local, global_model)
    return local


def _check_optimizer_binding(optimizer: torch.optim.Optimizer, global_model: ActorCritic) -> None:
    """After unpickling in a worker, the optimiser must step the very tensors of the global model
    (they arrive in one pickle, so they are the same objects); rebind by position if not."""
    params = list(global_model.parameters())
    group_params = [p for g in optimizer.param_groups for p in g["params"]]
    if len(group_params) != len(params):
        raise ConfigError("the shared optimiser does not match the global model")
    if all(a is b for a, b in zip(group_params, params, strict=True)):
        return
    states = [optimizer.state[p] for p in group_params]
    optimizer.state.clear()
    i = 0
    for g in optimizer.param_groups:
        n = len(g["params"])
        g["params"] = params[i : i + n]
        i += n
    for p, st in zip(params, states, strict=True):
        optimizer.state[p] = st


def _worker_process(
    rank: int,
    global_model: ActorCritic,
    optimizer: torch.optim.Optimizer,
    gm: GridMap,
    env_config: EnvConfig,
    config: TrainConfig,
    counter: Any,
    stop: Any,
    max_global_steps: int,
    errors: Any,
) -> None:
    """Entry point of one actor-learner process: updates until the stop event or the budget."""
    try:
        torch.set_num_threads(1)
        _check_optimizer_binding(optimizer, global_model)
        torch_seed, np_seed = worker_seed(config.seed, rank)
        gen = torch.Generator().manual_seed(torch_seed)
        env = GridPathEnv(gm, env_config)
        state = new_worker_state(env, np_seed)
        local = _local_copy(global_model)
        while not stop.is_set():
            with counter.get_lock():
                done = counter[0] >= max_global_steps
            if done:
                break
            worker_update(local, global_model, optimizer, env, state, config, gen, counter=counter)
    except BaseException:  # report to the main process, then fail this process
        errors.put((rank, traceback.format_exc()))
        raise


# ---------------------------------------------------------------------------------------------
# Stop rule, bookkeeping, checkpoints (main process)
# ---------------------------------------------------------------------------------------------
class _Monitor:
    """Greedy evaluation of snapshots of the global model, the report, and checkpoints."""

    def __init__(
        self,
        gm: GridMap,
        env_config: EnvConfig,
        config: TrainConfig,
        global_model: ActorCritic,
        n_workers: int,
        checkpoint_dir: str | Path | None,
        checkpoint_every_s: float,
        progress: ProgressFn | None,
    ) -> None:
        self.gm, self.env_config, self.config = gm, env_config, config
        self.global_model = global_model
        self.n_workers = n_workers
        self.shortest = int(gm.shortest_path_length(env_config.connectivity))
        self.limit = max(int(math.floor(config.path_ratio * self.shortest)), 1)
        self.snapshot = ActorCritic(global_model.config, n_models=1, env_config=global_model.env_config)
        self.best: ActorCritic | None = None
        self.solved = False
        self.solved_at = -1
        self.path_length = -1
        self.steps = 0
        self.updates = 0
        self.history: list[dict[str, float]] = []
        self.checkpoint_dir = None if checkpoint_dir is None else Path(checkpoint_dir)
        self.checkpoint_every_s = checkpoint_every_s
        self.progress = progress
        self.t0 = time.perf_counter()
        self._last_checkpoint = self.t0
        self.startup_seconds: float | None = None
        """Seconds until the first global step was seen (process start-up, for timings)."""

    def seconds(self) -> float:
        return time.perf_counter() - self.t0

    def observe(self, steps: int, updates: int) -> None:
        """Record the shared counters (and when they first moved)."""
        if self.startup_seconds is None and steps > 0:
            self.startup_seconds = self.seconds()
        self.steps, self.updates = steps, updates

    def evaluate(self, steps: int, updates: int) -> bool:
        """Snapshot the global parameters (a read racing the workers' writes, as any Hogwild
        read; the snapshot itself is what is judged and returned) and test the stop rule."""
        sync_local(self.snapshot, self.global_model)
        self.observe(steps, updates)
        res = rollout(self.snapshot, [self.gm], self.env_config, max_steps=self.limit)
        reached = bool(res.reached[0])
        t_total = int(res.total_time[0])
        self.path_length = t_total if reached else -1
        if reached and t_total <= self.config.path_ratio * self.shortest and not self.solved:
            self.solved = True
            self.solved_at = updates
            self.best = _local_copy(self.snapshot)
        rec = {
            "update": float(updates),
            "samples": float(steps),
            "seconds": self.seconds(),
            "charts/solved_share": float(self.solved),
            "path_length": float(self.path_length),
            "startup_seconds": float(self.startup_seconds or 0.0),
        }
        self.history.append(rec)
        if self.progress is not None:
            self.progress(rec)
        return self.solved

    def report(self) -> TrainReport:
        return TrainReport(
            solved=np.array([self.solved]),
            solved_at_update=np.array([self.solved_at], dtype=np.int64),
            path_length=np.array([self.path_length], dtype=np.int64),
            shortest=np.array([self.shortest], dtype=np.int64),
            updates=int(self.updates),
            samples=int(self.steps),
            seconds=self.seconds(),
            history=list(self.history),
        )

    def result_model(self) -> ActorCritic:
        """The solved snapshot, or a private copy of the final global parameters."""
        return self.best if self.best is not None else _local_copy(self.global_model)

    def maybe_checkpoint(self, *, final: bool = False) -> None:
        if self.checkpoint_dir is None:
            return
        now = time.perf_counter()
        if not final and now - self._last_checkpoint < self.checkpoint_every_s:
            return
        self._last_checkpoint = now
        from gradband.agents.checkpoint import save_checkpoint  # lazy: optional dependency of a run

        model = self.result_model() if final else _local_copy(self.global_model)
        save_checkpoint(
            self.checkpoint_dir,
            model,
            [self.gm],
            self.env_config,
            train_config=self.config,
            report=self.report(),
            extra={
                "engine": "a3c",
                "n_workers": self.n_workers,
                "global_steps": int(self.steps),
                "global_updates": int(self.updates),
                "final": bool(final),
            },
        )


# ---------------------------------------------------------------------------------------------
# Public entry point
# ---------------------------------------------------------------------------------------------
def train_a3c(
    gm: GridMap,
    env_config: EnvConfig | None = None,
    train_config: TrainConfig | None = None,
    model_config: ModelConfig | None = None,
    n_workers: int = 2,
    max_global_steps: int | None = None,
    checkpoint_dir: str | Path | None = None,
    progress: ProgressFn | None = None,
    *,
    max_seconds: float | None = None,
    eval_every_steps: int | None = None,
    optimizer: OptimizerName = "adam",
    model: ActorCritic | None = None,
    start_method: str = "spawn",
    checkpoint_every_s: float = 30.0,
) -> tuple[ActorCritic, TrainReport]:
    """Train one A3C agent on ``gm`` with ``n_workers`` asynchronous actor-learners.

    Mnih et al. 2016, Algorithm S3; processes, shared optimiser, stop rule and deviations are in
    the module docstring.

    Args:
        gm: the map.
        env_config, train_config, model_config: as for :func:`gradband.agents.a2c.train_agents`
            (``TrainConfig.n_steps`` is t_max; ``n_envs`` and ``max_updates`` only enter the
            defaults below).
        n_workers: actor-learner processes; 1 runs in this process (deterministic).
        max_global_steps: budget T_max in environment steps over all workers; default
            ``max_updates * n_envs * n_steps`` (the batched trainer's samples per map).
        checkpoint_dir: if given, :func:`gradband.agents.checkpoint.save_checkpoint` writes the global
            model there every ``checkpoint_every_s`` seconds and the returned model at the end
            (each overwrites the last).
        progress: called in the main process with a record at each evaluation.
        max_seconds: wall-clock budget; default ``train_config.max_seconds``.
        eval_every_steps: global steps between greedy evaluations; default
            ``eval_every * n_envs * n_steps``.
        optimizer: ``"adam"`` (:class:`SharedAdam`, default) or ``"rmsprop"`` (the paper's
            :class:`SharedRMSprop`), both with learning rate ``train_config.lr``.
        model: continue training this single network (copied; the caller's is not changed)
            instead of a fresh one seeded with ``train_config.seed``.
        start_method: multiprocessing context for ``n_workers >= 2``.

    Returns:
        The trained network (``n_models=1``, private memory): the snapshot that met the
        well-trained bar, else the final parameters; and a :class:`~gradband.agents.a2c.TrainReport`
        with arrays of length 1 (``updates`` and ``samples`` count all workers).
    """
    if model is not None:  # continuing: the model's own settings (a different env_config is refused)
        env_config = agent_env_config(model, env_config)
    env_config = env_config if env_config is not None else EnvConfig()
    cfg = train_config if train_config is not None else TrainConfig()
    if n_workers < 1:
        raise ConfigError(f"n_workers must be at least 1, got {n_workers}")
    if cfg.stop != "first_success":
        raise ConfigError(
            f"the asynchronous A3C supports TrainConfig.stop='first_success' only, got {cfg.stop!r} "
            "(the batched trainer, gradband.agents.a2c, supports 'converged_critic')"
        )
    if env_config.shaping and abs(env_config.shaping_gamma - cfg.gamma) > 1e-12:
        raise ConfigError(
            f"shaping_gamma {env_config.shaping_gamma} differs from gamma {cfg.gamma}: "
            "potential-based shaping then changes the optimal policy"
        )
    if not gm.is_solvable(env_config.connectivity):
        raise ConfigError(f"the destination of {gm!r} cannot be reached from its start")
    budget = cfg.max_updates * cfg.n_envs * cfg.n_steps if max_global_steps is None else int(max_global_steps)
    if budget < 1:
        raise ConfigError(f"max_global_steps must be at least 1, got {budget}")
    seconds = cfg.max_seconds if max_seconds is None else float(max_seconds)
    eval_steps = cfg.eval_every * cfg.n_envs * cfg.n_steps if eval_every_steps is None else int(eval_every_steps)
    if eval_steps < 1:
        raise ConfigError(f"eval_every_steps must be at least 1, got {eval_steps}")

    h, w = gm.shape
    mc = model_config or ModelConfig(
        height=h, width=w, n_actions=env_config.n_actions, perceptive=env_config.observation == "perceptive"
    )
    global_model = ActorCritic(mc, n_models=1, seed=cfg.seed)
    if model is not None:
        if model.n_models != 1:
            raise ConfigError(f"A3C trains one network, the model holds {model.n_models}")
        global_model = ActorCritic(model.config, n_models=1)
        sync_local(global_model, model)
    mc = global_model.config
    if (mc.height, mc.width) != (h, w) or mc.n_actions != env_config.n_actions:
        raise ConfigError("model config does not match the map / environment")
    if mc.perceptive != (env_config.observation == "perceptive"):
        raise ConfigError("model config's perceptive flag does not match the observation preset")
    global_model.env_config = env_config  # the agent (and its copies) carry the settings
    global_model.share_memory()
    shared_opt = make_shared_optimizer(global_model, cfg, optimizer)

    # One intra-op thread in this process during training, restored afterwards: each
    # actor-learner is one CPU thread in the paper, and PyTorch's thread pool costs milliseconds
    # per tiny op (a batch of one observation) whenever the cores are busy.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        monitor = _Monitor(gm, env_config, cfg, global_model, n_workers, checkpoint_dir, checkpoint_every_s, progress)
        if not monitor.evaluate(0, 0):
            if n_workers == 1:
                _run_in_process(monitor, shared_opt, budget, seconds, eval_steps)
            else:
                _run_processes(monitor, shared_opt, budget, seconds, eval_steps, start_method)
        monitor.maybe_checkpoint(final=True)
        return monitor.result_model(), monitor.report()
    finally:
        torch.set_num_threads(threads)


def _run_in_process(
    monitor: _Monitor, optimizer: torch.optim.Optimizer, budget: int, seconds: float, eval_steps: int
) -> None:
    """One actor-learner in the calling process (no asynchrony; deterministic)."""
    cfg = monitor.config
    torch_seed, np_seed = worker_seed(cfg.seed, 0)
    gen = torch.Generator().manual_seed(torch_seed)
    env = GridPathEnv(monitor.gm, monitor.env_config)
    state = new_worker_state(env, np_seed)
    local = _local_copy(monitor.global_model)
    next_eval = eval_steps
    while state.steps < budget and monitor.seconds() < seconds:
        worker_update(local, monitor.global_model, optimizer, env, state, cfg, gen)
        if state.steps >= next_eval:
            next_eval += eval_steps
            if monitor.evaluate(state.steps, state.updates):
                return
        monitor.observe(state.steps, state.updates)
        monitor.maybe_checkpoint()
    monitor.evaluate(state.steps, state.updates)


def _run_processes(
    monitor: _Monitor,
    optimizer: torch.optim.Optimizer,
    budget: int,
    seconds: float,
    eval_steps: int,
    start_method: str,
) -> None:
    """``n_workers`` actor-learner processes; this process watches the counter and the clock."""
    ctx = mp.get_context(start_method)
    counter = ctx.Array("q", 2)  # [global steps T, global updates], with its own lock
    stop = ctx.Event()
    errors = ctx.SimpleQueue()
    procs = [
        ctx.Process(
            target=_worker_process,
            args=(
                rank,
                monitor.global_model,
                optimizer,
                monitor.gm,
                monitor.env_config,
                monitor.config,
                counter,
                stop,
                budget,
                errors,
            ),
            name=f"a3c-worker-{rank}",
            daemon=True,
        )
        for rank in range(monitor.n_workers)
    ]
    failure: str | None = None
    try:
        for p in procs:
            p.start()
        next_eval = eval_steps
        while True:
            stop.wait(POLL_SECONDS)
            with counter.get_lock():
                steps, updates = int(counter[0]), int(counter[1])
            monitor.observe(steps, updates)
            if not errors.empty():
                rank, tb = errors.get()
                failure = f"A3C worker {rank} failed:\n{tb}"
                break
            if any(p.exitcode not in (None, 0) for p in procs):
                bad = [(p.name, p.exitcode) for p in procs if p.exitcode not in (None, 0)]
                failure = f"A3C worker process(es) died: {bad}"
                break
            if steps >= next_eval:
                next_eval = (steps // eval_steps + 1) * eval_steps
                if monitor.evaluate(steps, updates):
                    break
            if steps >= budget or monitor.seconds() >= seconds:
                break
            if all(p.exitcode is not None for p in procs):
                break
            monitor.maybe_checkpoint()
    finally:
        stop.set()
        for p in procs:
            if p.pid is not None:
                p.join(timeout=30)
        for p in procs:
            if p.is_alive():  # pragma: no cover - a worker stuck past the join timeout
                p.terminate()
                p.join()
        for p in procs:
            if p.pid is not None:
                p.close()
    if failure is None and not errors.empty():
        rank, tb = errors.get()
        failure = f"A3C worker {rank} failed:\n{tb}"
    errors.close()
    if failure is not None:
        raise RuntimeError(failure)
    with counter.get_lock():
        steps, updates = int(counter[0]), int(counter[1])
    if monitor.solved:
        # The stop rule fired: the report keeps the snapshot's evaluation and counts all the
        # work done, including the updates in flight when the event was set.
        monitor.observe(steps, updates)
    else:
        monitor.evaluate(steps, updates)
