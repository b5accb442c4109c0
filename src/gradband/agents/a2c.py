"""Batched A2C: one independent actor-critic agent per map, many maps trained at once.

The paper trains one A3C agent (Mnih et al. 2016, "Asynchronous Methods for Deep Reinforcement
Learning", Algorithm S3) per map. This trainer keeps A3C's loss — n-step returns, advantage
policy gradient, value regression, entropy bonus, gradient clipping — and replaces the
asynchronous actor-learners by synchronous batches (A2C, which is A3C without the asynchrony;
the faithful asynchronous version is :mod:`gradband.agents.a3c`). Each map ``m`` has its own network
(slice ``m`` of the stacked weights of :class:`~gradband.agents.models.ActorCritic`) and its own
``n_envs`` environments; losses are summed over maps, so every network receives exactly the
gradient of its own map's loss, and the optimiser (Adam, elementwise) and the gradient clipping
(per map) never mix maps.

Stop rule ("well trained", issue 3): every ``eval_every`` updates the greedy policy of each map is
rolled out; a map is *solved* when it reaches the destination within ``path_ratio`` x its BFS
shortest path. A solved map's network is frozen at that moment (its weights are copied out and
its loss is masked), so the returned agent meets the bar by construction; once at most half of
the batch is unsolved, the solved agents leave it (``TrainConfig.drop_solved``), so a long tail
of hard maps does not pay for the easy ones (opt-in, ``TrainConfig.tail_max_envs``: the agents
left get more environments in the room the others left). Training ends when all maps are
solved or a budget (updates, samples, seconds) ends; unsolved maps are reported.

Beyond the paper (``TrainConfig.stop = "converged_critic"``, opt-in): an agent frozen at its first
greedy success has a critic trained for only a few dozen updates, and CDG reads that critic as a
white box. In this mode an agent keeps training after its first success until, at one
evaluation, its greedy path is well trained and its critic's mean error against the exact value
of its own greedy policy (:func:`gradband.agents.critic_quality.critic_error`) is at most
``TrainConfig.critic_tol``; it is frozen there. At every evaluation where its path is well
trained its weights are kept as a snapshot, so when the budget ends first it returns to its last
well-trained snapshot (reported as not converged): the returned agent meets the well-trained bar
in both modes.

The hot loop — the rollout's forward passes, the loss's gradient and the lookup table's Adam
step — runs as compiled kernels (:mod:`gradband.agents.fused`, ``TrainConfig.kernels``) that compute
what the PyTorch operations compute (to float32 rounding; tested against them), in one pass
per sample instead of one pass per operation.

Deviations from A3C, each commented where it happens: synchronous updates; Adam instead of shared
RMSProp (lazy on the lookup table's rows); optional exploring starts; a training horizon;
optionally, the number of environments (A3C's actor-learners) of an agent grows once other
agents are solved.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray

from gradband.agents.config import ModelConfig, TrainConfig
from gradband.agents.determinism import DenseAdam, fast_math
from gradband.agents.evaluate import rollout
from gradband.agents.models import ActorCritic, agent_env_config
from gradband.agents.row_adam import RowAdam
from gradband.errors import ConfigError
from gradband.world.env import EnvConfig
from gradband.world.maps import GridMap, bfs_distance
from gradband.world.vec_env import VecGridEnv


@dataclass
class TrainReport:
    """What a training run did, per map."""

    solved: NDArray[np.bool_]
    """(M,) met the well-trained criterion."""
    solved_at_update: NDArray[np.int64]
    """(M,) update count when solved (-1 if never)."""
    path_length: NDArray[np.int64]
    """(M,) greedy path length at the last evaluation (-1 if the destination was not reached)."""
    shortest: NDArray[np.int64]
    """(M,) BFS shortest path length."""
    updates: int
    """Updates done."""
    samples: int
    """Environment steps used for training (all maps)."""
    seconds: float
    """Wall time."""
    history: list[dict[str, float]] = field(default_factory=list)
    """Per evaluation: update, samples, seconds, solved share, losses."""
    frozen_at_update: NDArray[np.int64] | None = None
    """(M,) update of the returned snapshot (-1 if never well trained: the final weights are
    returned). ``solved_at_update`` in 'first_success' mode; None given: that."""
    critic_error: NDArray[np.float64] | None = None
    """(M,) critic error of the returned snapshot (:func:`gradband.agents.critic_quality.critic_error`,
    on the agent's first map), measured when it was taken; NaN if never well trained. None: not
    measured (the faithful A3C)."""
    critic_converged: NDArray[np.bool_] | None = None
    """(M,) ``critic_error <= TrainConfig.critic_tol`` for the returned snapshot."""
    converged_at_update: NDArray[np.int64] | None = None
    """(M,) update at which the agent was frozen with a converged critic (-1: never)."""

    def __post_init__(self) -> None:
        m = self.solved.size
        if self.frozen_at_update is None:
            self.frozen_at_update = self.solved_at_update.copy()
        if self.critic_converged is None:
            self.critic_converged = np.zeros(m, dtype=np.bool_)
        if self.converged_at_update is None:
            self.converged_at_update = np.full(m, -1, dtype=np.int64)

    @property
    def path_ratio(self) -> NDArray[np.float64]:
        """Greedy path length / shortest (inf where the destination was not reached)."""
        with np.errstate(divide="ignore"):
            return np.where(self.path_length >= 0, self.path_length / self.shortest, np.inf)

    def summary(self) -> str:
        m = self.solved.size
        return (
            f"{int(self.solved.sum())}/{m} maps well trained in {self.updates} updates, "
            f"{self.samples:,} samples, {self.seconds:.1f} s ({self.samples / max(self.seconds, 1e-9):,.0f} samples/s)"
        )


def n_step_returns(
    rewards: torch.Tensor,
    terminated: torch.Tensor,
    truncated: torch.Tensor,
    truncated_value: torch.Tensor,
    bootstrap: torch.Tensor,
    gamma: float,
) -> torch.Tensor:
    """n-step returns R_t = r_t + gamma R_{t+1}, cut at episode ends (Mnih et al. 2016, S3).

    All inputs are (T, ...); ``bootstrap`` is V(s_T) (...,). A terminated step has R_t = r_t; a
    truncated step (T_max) bootstraps from the value of the state it reached, ``truncated_value``.
    """
    out = torch.empty_like(rewards)
    ret = bootstrap
    for t in range(rewards.shape[0] - 1, -1, -1):
        cont = torch.where(truncated[t], truncated_value[t], ret)
        ret = rewards[t] + gamma * torch.where(terminated[t], torch.zeros_like(ret), cont)
        out[t] = ret
    return out


def actor_critic_loss(
    logits: torch.Tensor,
    values: torch.Tensor,
    actions: torch.Tensor,
    returns: torch.Tensor,
    config: TrainConfig,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """A3C's loss per sample: -log pi(a|s) A - beta H(pi(.|s)) + c_v (R - V)^2 / 2.

    Shapes: logits (..., A), values/actions/returns (...). Returns the per-sample loss (...) and
    its parts (each per sample) for logging.
    """
    # log-softmax written out: torch.log_softmax over a last dimension of 4 to 8 actions was
    # measured 3 x slower, forward and backward (same numbers; the shift is a constant).
    shifted = logits - logits.detach().amax(-1, keepdim=True)
    logp = shifted - shifted.exp().sum(-1, keepdim=True).log()
    logp_a = logp.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    advantage = (returns - values).detach()
    entropy = -(logp.exp() * logp).sum(-1)
    policy_loss = -logp_a * advantage
    value_loss = 0.5 * (returns - values) ** 2
    loss = policy_loss - config.entropy_coef * entropy + config.value_coef * value_loss
    return loss, {"policy": policy_loss, "value": value_loss, "entropy": entropy}


def clip_grad_norm_per_model(
    model: ActorCritic,
    max_norm: float,
    table_rows: torch.Tensor | None = None,
    table_grad: torch.Tensor | None = None,
) -> torch.Tensor:
    """Clip the gradient of each stacked network to ``max_norm`` separately; returns the norms.

    Dense gradients are (n_models, ...) (the flat lookup table's, when it has one, rows
    ``m * rows_per_model ...`` of network m); ``table_grad`` (U, hidden), the gradient of the
    table rows ``table_rows`` (:meth:`ActorCritic.compact_rows`), is attributed to networks by
    row and scaled in place.
    """
    sq = torch.zeros(model.n_models)
    dense = [p for p in model.parameters() if p.grad is not None]
    for p in dense:
        sq += p.grad.detach().pow(2).reshape(model.n_models, -1).sum(1)  # type: ignore[union-attr]
    owner = None
    if table_grad is not None:
        if table_rows is None:
            raise ConfigError("table_grad needs its table_rows")
        owner = table_rows // model.rows_per_model
        sq.index_add_(0, owner, table_grad.pow(2).sum(1))
    norms = sq.sqrt()
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for p in dense:
        p.grad.view(model.n_models, -1).mul_(scale.unsqueeze(1))  # type: ignore[union-attr]
    if table_grad is not None and owner is not None:
        table_grad.mul_(scale[owner].unsqueeze(1))
    return norms


def _gumbel(shape: tuple[int, ...], gen: torch.Generator) -> torch.Tensor:
    """Gumbel(0, 1) noise: ``argmax(logits + noise)`` samples the softmax policy (Gumbel-max
    trick); seeded."""
    u = torch.rand(shape, generator=gen).clamp_(1e-12, 1.0)
    return u.log_().neg_().log_().neg_()


ProgressFn = Callable[[dict[str, float]], None]


def default_model_config(height: int, width: int, env_config: EnvConfig) -> ModelConfig:
    """The default network for maps of this size and this environment.

    (Scaling the value head by the potential's range, ``value_scale = shaping_scale (H + W)``,
    was measured and did not help the blind preset at 100 x 100; it stays 1.)
    """
    return ModelConfig(
        height=height,
        width=width,
        n_actions=env_config.n_actions,
        perceptive=env_config.observation == "perceptive",
    )


class BatchedTrainer:
    """Trains one agent per map, all maps of one size together (module docstring).

    Args:
        maps: M maps of one size, one agent each; or M lists of maps: agent ``m`` then trains
            on mixed episodes over its list (its environments cycle through the list) and is
            well trained when it meets the criterion on every map of its list (traditional
            adversarial training uses this).
        env_config: environment settings (observation preset, collision rule, rewards).
        train_config: hyper-parameters.
        model_config: network shape; default from the maps and env_config.
        model: continue training these networks (one per map) instead of fresh ones; this is
            how the adversarial training module retrains an agent "without any modification".
    """

    def __init__(
        self,
        maps: Sequence[GridMap] | Sequence[Sequence[GridMap]],
        env_config: EnvConfig | None = None,
        train_config: TrainConfig | None = None,
        model_config: ModelConfig | None = None,
        model: ActorCritic | None = None,
    ) -> None:
        if not maps:
            raise ConfigError("BatchedTrainer needs at least one map")
        self.agent_maps = [[gm] if isinstance(gm, GridMap) else list(gm) for gm in maps]
        if any(not lst for lst in self.agent_maps):
            raise ConfigError("every agent needs at least one map")
        self.maps = [lst[0] for lst in self.agent_maps]
        if model is not None:  # continuing: the model's own settings (a different env_config is refused)
            self.env_config = agent_env_config(model, env_config)
        else:
            self.env_config = env_config if env_config is not None else EnvConfig()
        self.config = train_config if train_config is not None else TrainConfig()
        if self.env_config.shaping and abs(self.env_config.shaping_gamma - self.config.gamma) > 1e-12:
            raise ConfigError(
                f"shaping_gamma {self.env_config.shaping_gamma} differs from gamma {self.config.gamma}: "
                "potential-based shaping then changes the optimal policy"
            )
        h, w = self.maps[0].shape
        if model is not None:
            if model.n_models != len(self.maps):
                raise ConfigError(f"model has {model.n_models} networks for {len(self.maps)} maps")
            self.model = model
        else:
            mc = model_config or default_model_config(h, w, self.env_config)
            self.model = ActorCritic(mc, n_models=len(self.maps), seed=self.config.seed)
        mc = self.model.config
        if (mc.height, mc.width) != (h, w) or mc.n_actions != self.env_config.n_actions:
            raise ConfigError("model config does not match the maps / environment")
        if mc.perceptive != (self.env_config.observation == "perceptive"):
            raise ConfigError("model config's perceptive flag does not match the observation preset")
        self.model.env_config = self.env_config  # the agent carries its settings (not the training horizon's)
        # Map slots: all maps of all agents (the evaluation walks them); environment j of agent
        # m walks slot first[m] + (j mod K_m) of agent m's K_m maps.
        self.n_envs = self.config.envs_for(h, w)
        self.slots: list[GridMap] = [gm for lst in self.agent_maps for gm in lst]
        self._first_slot = np.cumsum([0] + [len(lst) for lst in self.agent_maps])[:-1]
        self.slot_agent = np.repeat(np.arange(len(self.agent_maps)), [len(lst) for lst in self.agent_maps])
        shapes = {gm.shape for gm in self.slots}
        if len(shapes) > 1:
            raise ConfigError(f"all maps of a BatchedTrainer must have one size, got {sorted(shapes)}")
        # BFS distance to the destination on every slot's map, all maps in one batched pass.
        dist = bfs_distance(
            np.stack([gm.free for gm in self.slots]),
            np.array([gm.goal for gm in self.slots]),
            self.env_config.connectivity,
        )
        self._slot_distance = dist
        starts = np.array([gm.start for gm in self.slots])
        self.slot_shortest = dist[np.arange(len(self.slots)), starts[:, 1], starts[:, 0]].astype(np.int64)
        if (self.slot_shortest < 0).any():
            raise ConfigError("every training map must be solvable (destination reachable)")
        self.shortest = self.slot_shortest[self._first_slot]
        # Exploring starts: the free cells from which the destination is reachable, per map.
        # Flat, concatenated over map slots: slot k's cells are _reach_cells[_reach_at[k]:][:_reach_n[k]].
        reach = [np.flatnonzero(d.ravel() > 0) for d in dist]
        self._reach_n = np.array([r.size for r in reach], dtype=np.int64)
        self._reach_at = np.concatenate([[0], np.cumsum(self._reach_n)[:-1]]).astype(np.int64)
        self._reach_cells = np.concatenate(reach).astype(np.int64)
        # Deviation (measured, BENCHMARKS.md): training episodes end after episode_horizon steps
        # and bootstrap from the critic, so that exploring starts recur; T_max is unchanged for
        # evaluation and for the stop rule.
        self._train_env = self.env_config
        if self.config.episode_horizon is not None:
            self._train_env = self._train_env.with_(max_steps=self.config.episode_horizon)
        # The lookup table gets a lazy Adam on the rows each update touches (RowAdam, the
        # update of torch.optim.SparseAdam; deviation from Adam: moments of untouched rows are
        # not decayed); the other parameters a dense Adam.
        dense = [p for n, p in self.model.named_parameters() if n != "emb"]
        # With the fused kernels, the dense Adam is one too: torch.optim.Adam rounds differently
        # on x86-64 without AVX2 (gradband.agents.determinism).
        self.optimizer: torch.optim.Optimizer | DenseAdam = (
            DenseAdam(dense, lr=self.config.lr)
            if self.config.kernels == "fused" and not fast_math()
            else torch.optim.Adam(dense, lr=self.config.lr, fused=True)
        )
        self.row_optimizer = (
            RowAdam(self.model.emb, lr=self.config.lr, kernel=self.config.kernels)
            if self.model.rows_per_model
            else None
        )
        # Fused kernels (TrainConfig.kernels): the rollout's forward passes need a lookup
        # encoding; the fused gradient is that of this class's loss, so a subclass that changes
        # the objective (BatchedTrainer.loss) keeps autograd.
        self._fused_rollout = self.config.kernels == "fused" and self.model.has_fused_heads
        self._fused_loss = self._fused_rollout and type(self).loss is BatchedTrainer.loss
        self.gen = torch.Generator().manual_seed(self.config.seed + 1)
        self.rng = np.random.default_rng(self.config.seed + 2)
        m = len(self.maps)
        self.solved = np.zeros(m, dtype=np.bool_)
        self.solved_at = np.full(m, -1, dtype=np.int64)
        self.path_length = np.full(m, -1, dtype=np.int64)
        self._frozen: dict[int, dict[str, torch.Tensor]] = {}
        # The stop rule: ``done`` agents are frozen for good (their losses masked, they leave the
        # batch); in 'first_success' mode that is ``solved``; in 'converged_critic' mode a solved
        # agent trains on until its critic converges (module docstring).
        self._converged_mode = self.config.stop == "converged_critic"
        self.done = np.zeros(m, dtype=np.bool_)
        self.frozen_at = np.full(m, -1, dtype=np.int64)
        self.converged_at = np.full(m, -1, dtype=np.int64)
        self.critic_err = np.full(m, np.nan)
        self._snap_path = np.full(m, -1, dtype=np.int64)
        self._restored: set[int] = set()  # agents returned to their snapshot by train()
        self.updates = 0
        self.samples = 0
        self.seconds = 0.0
        self.history: list[dict[str, float]] = []
        # Episode statistics for the progress records (ours): the running return and length per
        # environment, and the sums over the episodes ended since the last record.
        self.track_episodes = False
        """Add ``charts/episodic_return`` / ``charts/episodic_length`` to the progress records
        (off by default: it costs time every update, BENCHMARKS.md; ``gradband train
        --tensorboard`` turns it on)."""
        self._ep_return: NDArray[np.float64] | None = None
        self._ep_length: NDArray[np.int64] | None = None
        self._ended = [0.0, 0.0, 0]  # return sum, length sum, episodes
        self.last_rows: torch.Tensor | None = None
        # fused.compact_rows' scratch, one entry per table row, all -1 between calls.
        self._pos_scratch = np.full(self.model.emb.shape[0] if self.model.rows_per_model else 0, -1, dtype=np.int64)
        self._set_batch(np.arange(m))

    def _set_batch(self, agents: NDArray[np.integer]) -> None:
        """Step and train only ``agents`` (ascending ids) from now on: a vectorised env over
        their maps, ``envs_per_agent`` environments each (``n_envs``, or a multiple of it up to
        ``tail_max_envs`` once agents have left); environments of agents already in the batch
        keep their state. Network ids are agent ids (``self.nets``), in the one full stack."""
        agents = np.asarray(agents, dtype=np.int64)
        old_batch = getattr(self, "batch", None)
        old_venv = getattr(self, "venv", None)
        old_e = getattr(self, "envs_per_agent", self.n_envs)
        # Deviation (opt-in, measured, BENCHMARKS.md): A3C's number of actor-learners is fixed;
        # here an agent's environments may grow into the room solved agents left (the first
        # batch holds every agent, so the room is counted against all agents' environments).
        cap = self.config.tail_max_envs
        room = len(self.agent_maps) // agents.size
        growth = 1 if cap is None else max(1, min(cap // self.n_envs, room))
        e = self.envs_per_agent = self.n_envs * growth
        # This batch's slots, and each environment's position in them.
        self._batch_slots = np.concatenate([self._first_slot[a] + np.arange(len(self.agent_maps[a])) for a in agents])
        local_first = np.cumsum([0] + [len(self.agent_maps[a]) for a in agents])[:-1]
        env_slot = np.concatenate(
            [local_first[i] + np.arange(e) % len(self.agent_maps[a]) for i, a in enumerate(agents)]
        )
        self.venv = VecGridEnv(
            [self.slots[k] for k in self._batch_slots],
            config=self._train_env,
            map_index=env_slot,
            distances=self._slot_distance[self._batch_slots],
        )
        if old_batch is not None and old_venv is not None:
            pos = {int(a): i for i, a in enumerate(old_batch)}
            for i, a in enumerate(agents):
                j = pos.get(int(a))
                if j is not None:
                    k = min(e, old_e)  # new environments (growth) start fresh episodes
                    self.venv.cell[i * e : i * e + k] = old_venv.cell[j * old_e : j * old_e + k]
                    self.venv.steps[i * e : i * e + k] = old_venv.steps[j * old_e : j * old_e + k]
        self.batch = agents
        self.nets = torch.from_numpy(agents)
        self.env_agent = np.repeat(agents, e)
        self._obs = self.venv.observe()

    # -- one update ----------------------------------------------------------------------------
    def _explore_starts(self, done: NDArray[np.bool_]) -> None:
        """Deviation from the paper's A3C (on by default, measured): exploring starts — some fresh episodes begin at
        a random cell that can reach the destination, so the critic sees the whole map."""
        p = self.config.explore_start_prob
        if p <= 0.0 or not done.any():
            return
        pick = np.flatnonzero(done & (self.rng.random(done.size) < p))
        slot = self._batch_slots[self.venv.map_index[pick]]
        n = self._reach_n[slot]
        pick, slot, n = pick[n > 0], slot[n > 0], n[n > 0]
        if pick.size:
            r = np.minimum((self.rng.random(pick.size) * n).astype(np.int64), n - 1)
            self.venv.cell[pick] = self._reach_cells[self._reach_at[slot] + r]
            self._obs = self.venv.observe()

    def collect(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One rollout of n_steps in every environment, without autograd.

        Returns observations (K, T*E, obs_dim), actions and n-step returns (K, T*E) — all
        samples of one agent side by side for its network, the K agents of ``self.batch`` in
        order — and the rewards (T, K, E). With a lookup encoding, the observations' rows of
        the network's table are computed from the environments' cells (``self.last_rows``,
        (K, T*E, L), reused by :meth:`update`; None otherwise).
        """
        cfg, venv, model = self.config, self.venv, self.model
        m, e, t_len, b = len(self.batch), self.envs_per_agent, cfg.n_steps, self.venv.num_envs
        lookup = model.has_fused_heads
        obs_buf = np.empty((t_len, b, venv.obs_dim), dtype=np.int64)
        rows_buf = np.empty((t_len, b, model.n_lookups), dtype=np.int64) if lookup else None
        act_buf = torch.empty(t_len, m, e, dtype=torch.int64)
        rew = np.empty((t_len, b), dtype=np.float32)
        term = np.empty((t_len, b), dtype=np.bool_)
        trunc = np.empty((t_len, b), dtype=np.bool_)
        trunc_v = torch.zeros(t_len, m, e)
        cut_at: list[NDArray[np.int64]] = []  # flat (t, env) positions of truncated steps
        cut_obs: list[NDArray[np.int64]] = []
        # Gumbel-max sampling: the noise of the whole rollout in one draw.
        n_act = model.config.n_actions
        gumbel = _gumbel((t_len, m, e, n_act), self.gen)
        kernel = model.kernel_params() if self._fused_rollout else None
        noise = gumbel.numpy().reshape(t_len, b, n_act)
        with torch.no_grad():
            for t in range(t_len):
                obs_buf[t] = self._obs
                if rows_buf is not None:
                    model.rows_of_cells(venv.cell, venv.blocked(), self.env_agent, out=rows_buf[t])
                if kernel is not None and rows_buf is not None:
                    act = torch.from_numpy(model.fused_actions(rows_buf[t], self.env_agent, noise[t], kernel)).view(
                        m, e
                    )
                else:
                    rows = None if rows_buf is None else torch.from_numpy(rows_buf[t]).view(m, e, -1)
                    logits, _ = model(torch.from_numpy(obs_buf[t]).view(m, e, -1), self.nets, rows)
                    act = (logits + gumbel[t]).argmax(-1)
                res = venv.step(act.view(-1).numpy())
                act_buf[t] = act
                rew[t], term[t], trunc[t] = res.reward, res.terminated, res.truncated
                if res.truncated.any():
                    idx = np.flatnonzero(res.truncated)
                    cut_at.append(t * b + idx)
                    cut_obs.append(res.final_obs[idx].astype(np.int64))
                self._obs = res.obs
                self._explore_starts(res.terminated | res.truncated)
            if cut_at:
                # Truncated episodes bootstrap from the value of the state they reached, all in
                # one batched call (the weights do not change during the rollout).
                at = np.concatenate(cut_at)
                cut, cut_net = torch.from_numpy(np.concatenate(cut_obs)), torch.from_numpy(self.env_agent[at % b])
                if kernel is not None:
                    v = torch.from_numpy(
                        model.fused_heads(model.rows(cut, cut_net).numpy(), cut_net.numpy(), kernel)[:, n_act]
                    )
                else:
                    _, v = model.forward_indexed(cut, cut_net)
                trunc_v.view(-1)[torch.from_numpy(at)] = v
            last_rows = model.rows_of_cells(venv.cell, venv.blocked(), self.env_agent) if lookup else None
            if kernel is not None and last_rows is not None:
                boot = torch.from_numpy(
                    np.ascontiguousarray(model.fused_heads(last_rows, self.env_agent, kernel)[:, n_act])
                ).view(m, e)
            else:
                last = torch.from_numpy(self._obs).to(torch.int64).view(m, e, -1)
                _, boot = model(
                    last, self.nets, None if last_rows is None else torch.from_numpy(last_rows).view(m, e, -1)
                )
            shape = (t_len, m, e)
            if kernel is not None:
                from gradband.agents import fused  # on first use (module docstring of gradband.agents.fused)

                returns = torch.empty(shape)
                fused.n_step_returns(
                    rew,
                    term,
                    trunc,
                    trunc_v.numpy().reshape(t_len, b),
                    boot.reshape(-1).numpy(),
                    cfg.gamma,
                    returns.numpy().reshape(t_len, b),
                )
            else:
                returns = n_step_returns(
                    torch.from_numpy(rew).view(shape),
                    torch.from_numpy(term).view(shape),
                    torch.from_numpy(trunc).view(shape),
                    trunc_v,
                    boot,
                    cfg.gamma,
                )
        if self.track_episodes:
            self._track_episodes(rew, term, trunc)
        per_agent = lambda x: x.reshape(t_len, m, e, -1).permute(1, 0, 2, 3).reshape(m, t_len * e, -1)  # noqa: E731
        obs_all = per_agent(torch.from_numpy(obs_buf))
        self.last_rows = None if rows_buf is None else per_agent(torch.from_numpy(rows_buf))
        flat = lambda x: x.permute(1, 0, 2).reshape(m, t_len * e)  # noqa: E731
        return obs_all, flat(act_buf), flat(returns), torch.from_numpy(rew).view(shape)

    def _track_episodes(self, rew: NDArray[np.float32], term: NDArray[np.bool_], trunc: NDArray[np.bool_]) -> None:
        """Add the rollout's ``(T, B)`` rewards to each environment's running episode and count
        the episodes that ended (terminated, or truncated at the episode horizon or T_max). The
        return is the training reward's undiscounted sum (shaped: paper deviation, see
        :class:`gradband.world.env.EnvConfig`). A change of the batch's environments (agents
        leaving it, growing ones) restarts the running episodes: those are not counted."""
        b = rew.shape[1]
        if self._ep_return is None or self._ep_length is None or self._ep_return.shape[0] != b:
            self._ep_return, self._ep_length = np.zeros(b), np.zeros(b, dtype=np.int64)
        t_len = rew.shape[0]
        cum = np.cumsum(rew, axis=0, dtype=np.float64)  # (T, B) return since the rollout began
        ended = term | trunc
        if ended.any():
            # For each step, the last step at or before it where an episode ended (-1: none).
            last_end = np.maximum.accumulate(np.where(ended, np.arange(t_len)[:, None], -1), axis=0)
            ts, bs = np.nonzero(ended)
            prev = np.where(ts > 0, last_end[np.maximum(ts - 1, 0), bs], -1)  # the end before this one
            first = prev < 0  # the environment's first end in this rollout: its running episode carries
            ep_return = cum[ts, bs] - np.where(first, 0.0, cum[np.maximum(prev, 0), bs])
            ep_return += np.where(first, self._ep_return[bs], 0.0)
            ep_length = ts - prev + np.where(first, self._ep_length[bs], 0)
            self._ended[0] += float(ep_return.sum())
            self._ended[1] += float(ep_length.sum())
            self._ended[2] += int(ts.size)
            tail = last_end[-1]  # the last end per environment; the episode after it runs on
            cols = np.arange(rew.shape[1])
            has = tail >= 0
            self._ep_return = np.where(has, cum[-1] - cum[np.maximum(tail, 0), cols], self._ep_return + cum[-1])
            self._ep_length = np.where(has, t_len - 1 - tail, self._ep_length + t_len)
        else:
            self._ep_return = self._ep_return + cum[-1]
            self._ep_length = self._ep_length + t_len

    def _episode_record(self) -> dict[str, float]:
        """``charts/episodic_return`` and ``charts/episodic_length`` (CleanRL's names): means over
        the episodes ended since the last call (nothing when none ended); the sums restart."""
        total, length, n = self._ended
        self._ended = [0.0, 0.0, 0]
        if not n:
            return {}
        return {"charts/episodic_return": total / n, "charts/episodic_length": length / n}

    def _fused_gradients(
        self, actions: torch.Tensor, returns: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, dict[str, float]]:
        """The clipped gradient of :meth:`loss`, summed over the unsolved agents, by the fused
        kernels (:func:`gradband.agents.fused.actor_critic_grads`, what ``backward`` gives to rounding,
        then :func:`gradband.agents.fused.clip_per_network`, what :func:`clip_grad_norm_per_model`
        does): sets the dense parameters' ``.grad``; returns the table rows used (distinct, in
        order of first use), their gradient, and the loss parts' means."""
        from gradband.agents import fused

        mod, cfg = self.model, self.config
        assert self.last_rows is not None
        rows = self.last_rows.reshape(-1, self.last_rows.shape[-1]).numpy()
        used, index = np.empty(rows.size, dtype=np.int64), np.empty_like(rows)
        used = used[: fused.compact_rows(rows, self._pos_scratch, used, index)]
        emb, b1, w_t, b_head, scale = mod.kernel_params()
        g_table = np.zeros((used.size, emb.shape[1]), dtype=np.float32)
        g_b1, g_w_t, g_b_head = np.zeros_like(b1), np.zeros_like(w_t), np.zeros_like(b_head)
        sums = np.zeros((len(self.batch), 3))
        weight = (~self.finished[self.batch]).astype(np.float32)
        fused.actor_critic_grads(
            emb,
            rows,
            index,
            self.batch,
            b1,
            w_t,
            b_head,
            actions.reshape(-1).numpy(),
            returns.reshape(-1).numpy(),
            weight,
            cfg.entropy_coef,
            cfg.value_coef,
            scale,
            g_table,
            g_b1,
            g_w_t,
            g_b_head,
            sums,
        )
        fused.clip_per_network(
            g_table, used, mod.rows_per_model, g_b1, g_w_t, g_b_head, cfg.max_grad_norm, np.empty(mod.n_models)
        )
        mod.b1.grad = torch.from_numpy(g_b1).view(mod.b1.shape)
        mod.w_head.grad = torch.from_numpy(g_w_t).transpose(1, 2).contiguous()
        mod.b_head.grad = torch.from_numpy(g_b_head).view(mod.b_head.shape)
        n = actions.numel()
        means = {"policy": sums[:, 0].sum() / n, "value": sums[:, 1].sum() / n, "entropy": sums[:, 2].sum() / n}
        return torch.from_numpy(used), torch.from_numpy(g_table), means

    def loss(
        self, obs: torch.Tensor, actions: torch.Tensor, returns: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Per-agent loss (K,) of the agents of ``self.batch`` (networks ``self.nets``): the mean
        over each agent's samples of A3C's per-sample loss, and the per-sample parts for
        logging. Subclasses change the objective here (e.g. gradient regularisation adds an
        input-gradient penalty)."""
        logits, values = self.model(obs, self.nets)
        loss, parts = actor_critic_loss(logits, values, actions, returns, self.config)
        return loss.mean(dim=1), parts

    def update(self) -> dict[str, float]:
        """One rollout of n_steps in every environment, then one gradient step for every map.

        The rollout runs without autograd; the loss then re-evaluates all n_steps x n_envs
        observations of each map in one batched forward pass (same numbers as keeping the
        rollout's graph, in far fewer and larger operations), differentiated by autograd or, with
        ``TrainConfig.kernels = "fused"``, by :func:`gradband.agents.fused.actor_critic_grads`.
        """
        cfg = self.config
        obs_all, actions, returns, rew = self.collect()
        self.optimizer.zero_grad(set_to_none=True)
        rows = table = table_grad = None
        if self._fused_loss:
            rows, table_grad, means = self._fused_gradients(actions, returns)  # clipped
        else:
            with contextlib.ExitStack() as stack:
                if self.row_optimizer is not None:
                    rows, table = stack.enter_context(self.model.compact_rows(obs_all, self.nets, self.last_rows))
                per_map, parts = self.loss(obs_all, actions, returns)
                # Summed over maps: every network gets its own map's gradient. Done maps are
                # masked (their weights were frozen).
                active = torch.from_numpy(~self.finished[self.batch]).to(per_map.dtype)
                (per_map * active).sum().backward()
            table_grad = None if table is None else table.grad
            with torch.no_grad():
                means = {k: float(v.mean()) for k, v in parts.items()}
            clip_grad_norm_per_model(self.model, cfg.max_grad_norm, rows, table_grad)
        self.optimizer.step()
        if self.row_optimizer is not None and rows is not None and table_grad is not None:
            self.row_optimizer.step(rows, table_grad, current=table)
        self.updates += 1
        self.samples += len(self.batch) * self.envs_per_agent * cfg.n_steps
        return {**{f"losses/{k}": v for k, v in means.items()}, "charts/reward_per_step": float(rew.mean())}

    # -- stop rule -----------------------------------------------------------------------------
    @property
    def finished(self) -> NDArray[np.bool_]:
        """(M,) agents whose training is over (losses masked, out of the batch): ``solved`` in
        'first_success' mode (as it always was: a caller may mark agents solved), ``done`` in
        'converged_critic' mode."""
        return self.done if self._converged_mode else self.solved

    def critic_errors(self, agents: NDArray[np.integer]) -> NDArray[np.float64]:
        """Critic error (:func:`gradband.agents.critic_quality.critic_error`) of ``agents`` on
        their first maps (an agent trained on a list of maps, as in traditional adversarial
        training, is judged on the first: the clean map when it is in the list)."""
        from gradband.agents.critic_quality import critic_error

        agents = np.asarray(agents, dtype=np.int64)
        if agents.size == 0:
            return np.zeros(0)
        maps = [self.maps[int(i)] for i in agents]
        return critic_error(self.model, maps, self.env_config, self.config.gamma, net=agents)

    def _freeze(self, agents: NDArray[np.integer]) -> None:
        """Snapshot ``agents`` (well trained now) with their critic error; 'first_success': they
        are done; 'converged_critic': done when the error is at most ``critic_tol``."""
        if agents.size == 0:
            return
        errors = self.critic_errors(agents)
        for i, err in zip(agents.tolist(), errors.tolist()):
            if not self.solved[i]:
                self.solved[i] = True
                self.solved_at[i] = self.updates
            self._frozen[i] = self.model.network_state(i)
            self.frozen_at[i] = self.updates
            self._snap_path[i] = self.path_length[i]
            self.critic_err[i] = err
            converged = err <= self.config.critic_tol
            if converged and self.converged_at[i] < 0:
                self.converged_at[i] = self.updates
            if converged or not self._converged_mode:
                self.done[i] = True

    def evaluate(self) -> NDArray[np.bool_]:
        """Greedy rollout of every agent still training on each of its maps; newly well-trained
        agents are snapshotted (and, by the stop rule, frozen). Returns solved (per agent).

        Agents marked solved from outside without a success of their own (``solved_at`` -1; a
        subclass holding the stop rule off, as the defences' retraining does) are skipped."""
        if self._converged_mode:
            todo_agents = ~self.done & ~(self.solved & (self.solved_at < 0))
            # An agent train() returned to its last snapshot is that snapshot: not judged again.
            todo_agents[list(self._restored)] = False
        else:
            todo_agents = ~self.solved
        todo_slots = np.flatnonzero(todo_agents[self.slot_agent])
        if todo_slots.size == 0:
            return self.solved
        short = self.slot_shortest[todo_slots]
        limit = int(math.floor(self.config.path_ratio * int(short.max())))
        res = rollout(
            self.model,
            [self.slots[i] for i in todo_slots],
            self.env_config,
            net=self.slot_agent[todo_slots],
            max_steps=max(limit, 1),
        )
        slot_ok = res.reached & (res.total_time <= self.config.path_ratio * short)
        agents = self.slot_agent[todo_slots]
        todo = np.unique(agents)
        # An agent is solved when every one of its maps passes.
        failed = np.unique(agents[~slot_ok])
        ok = ~np.isin(todo, failed)
        primary = np.isin(todo_slots, self._first_slot)
        self.path_length[agents[primary]] = np.where(res.reached[primary], res.total_time[primary], -1)
        self._freeze(todo[ok])
        return self.solved

    def train(self, progress: ProgressFn | None = None) -> TrainReport:
        """Update until every map is solved or a budget ends; restores the frozen networks."""
        cfg = self.config
        t0 = time.perf_counter() - self.seconds
        self._restored.clear()
        self.evaluate()
        last: dict[str, float] = {}
        self._episode_record()  # counts from an earlier train() call do not carry over
        while not self.finished.all() and self.updates < cfg.max_updates:
            if time.perf_counter() - t0 >= cfg.max_seconds:
                break
            last = self.update()
            evaluated = self.updates % cfg.eval_every == 0
            if evaluated:
                self.evaluate()
                todo = self.batch[~self.finished[self.batch]]
                if cfg.drop_solved and 0 < 2 * todo.size <= self.batch.size:
                    self._set_batch(todo)
            logged = progress is not None and self.updates % cfg.log_every == 0
            if evaluated or logged:
                self.seconds = time.perf_counter() - t0
                rec = {
                    "update": float(self.updates),
                    "samples": float(self.samples),
                    "seconds": self.seconds,
                    "charts/solved_share": float(self.solved.mean()),
                    "charts/done_share": float(self.done.mean()),
                    **last,
                }
                if evaluated:
                    self.history.append(rec)  # the history keeps the evaluations' records only
                if progress is not None:
                    progress({**rec, **self._episode_record()})
        self.seconds = time.perf_counter() - t0
        for i, state in self._frozen.items():
            self.model.load_network_state(i, state)
            self.path_length[i] = self._snap_path[i]  # the returned snapshot's greedy path
        self._restored = set(self._frozen)
        return self.report()

    def report(self) -> TrainReport:
        return TrainReport(
            solved=self.solved.copy(),
            solved_at_update=self.solved_at.copy(),
            path_length=self.path_length.copy(),
            shortest=self.shortest.copy(),
            updates=self.updates,
            samples=self.samples,
            seconds=self.seconds,
            history=list(self.history),
            frozen_at_update=self.frozen_at.copy(),
            critic_error=self.critic_err.copy(),
            critic_converged=self.critic_err <= self.config.critic_tol,
            converged_at_update=self.converged_at.copy(),
        )


def train_agents(
    maps: Sequence[GridMap],
    env_config: EnvConfig | None = None,
    train_config: TrainConfig | None = None,
    model_config: ModelConfig | None = None,
    progress: ProgressFn | None = None,
) -> tuple[ActorCritic, TrainReport]:
    """Train one agent per map (batched A2C) until well trained or out of budget."""
    trainer = BatchedTrainer(maps, env_config, train_config, model_config)
    report = trainer.train(progress)
    return trainer.model, report
