"""MuZero (Schrittwieser et al. 2020): learned latent dynamics searched by batched MCTS, in self-play.

The recipe composes the pieces below it and adds no search code::

    MuZeroNet (models: representation / dynamics / prediction, categorical h(x) heads)
        -> MuZeroSearch or GumbelMuZeroSearch (planners.mcts) over net.root / net.recurrent

What lives here: the value targets (:func:`n_step_targets`), the K-step unrolled loss
(:func:`muzero_loss`, dynamics gradient scaled by 1/2, each unrolled step's loss by 1/K), the replay of
searched games (:class:`MuZeroReplay`, prioritised optionally), self-play over ``num_envs`` environments
searched together in one batched search, evaluation (returns, or games against the perfect tic-tac-toe
player) and the run directory (:class:`~recede.algos.RunDir`: config, metrics, safetensors checkpoints,
one replay file per game, ``resume``).

Two-player games (``tictactoe``, ``connect4``) are played by one agent against itself; observations and rewards are
from the mover's point of view, the search runs with ``zero_sum=True``, and the value targets flip sign
per ply (:func:`n_step_targets` with ``zero_sum=True``).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F

from recede._io import load_checkpoint, save_checkpoint
from recede.algos._run import RunDir, register_recipe
from recede.data import ReplayBuffer
from recede.data._replay import Episode
from recede.envs import make as make_env
from recede.envs import names as env_names
from recede.models._muzero import MuZeroNet, MuZeroNetConfig, scalar_to_support, scale_gradient, support_to_scalar
from recede.planners.mcts import GumbelMuZeroSearch, MuZeroSearch, SearchResult

__all__ = ["MuZero", "MuZeroConfig", "muzero_preset", "MUZERO_PRESETS", "n_step_targets", "muzero_loss",
           "MuZeroReplay", "MuZeroBatch", "play_vs_expert", "play_vs_minimax", "evaluate_returns"]


# ------------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class MuZeroConfig:
    """Every setting of a MuZero run (kept in the run's ``config.json``).

    Attributes:
        env: ``"tictactoe"``, ``"connect4"``, ``"CartPole-v1"`` or another name of ``recede.envs`` / Gymnasium id with
            discrete actions.
        seed: seeds env resets, initialisation, batches and the search.
        zero_sum: a two-player game played against itself (values flip sign per ply).
        discount: ``γ`` per step (two-player games: 1).
        num_envs: environments played at once; their roots are searched in one batched search.
        env_steps: environment steps in total (all envs together).
        max_minutes: stop training after this wall time as well (None: no limit).
        search: ``"gumbel"`` (Gumbel MuZero, improved-policy targets) or ``"muzero"`` (pUCT, visit targets).
        num_simulations: simulations per self-play search.
        max_considered_actions: Gumbel's root candidates.
        dirichlet_alpha, dirichlet_fraction, temperature: pUCT's root noise and action temperature.
        eval_simulations: simulations per evaluation search (no noise, best action).
        unroll_steps: ``K``, dynamics steps unrolled in training.
        td_steps: ``n`` of the n-step value target.
        batch_size: positions per update.
        lr, weight_decay: Adam's settings (L2 as in MuZero).
        updates_per_step: gradient updates per environment step.
        warmup_steps: environment steps collected before the first update.
        replay_capacity: positions kept for sampling (the oldest games drop out).
        prioritized: prioritised replay on ``|root value - target|`` (with ``priority_alpha``, ``priority_beta``).
        value_loss_weight: the value loss's weight (MuZero Reanalyse: 0.25).
        reanalyse_value: bootstrap each sampled value target from the network's value of ``s_{t+n}`` at
            update time instead of the search's root value stored when the game was played (the value half of
            MuZero Reanalyse, without a new search; one extra forward pass per update).
        explore_moves: plies of each self-play episode whose action is the training search's noisy sample;
            later plies take its noise-free best (AlphaZero's temperature drop). None: every ply samples.
        augment: train on a random symmetry of each sampled position (the env's ``symmetries``: cell
            permutations ``[G, A]`` of a board whose cells are the actions, as tic-tac-toe's, or a pair of
            cell and move permutations, as Connect Four's mirror).
        lr_schedule: ``"constant"`` or ``"cosine"`` (from ``lr`` to ``lr * lr_final`` over ``env_steps``).
        lr_final: the cosine schedule's last learning rate, as a fraction of ``lr``.
        net: :class:`~recede.models.MuZeroNetConfig` fields other than shapes.
        max_episode_steps: cut episodes here (None: the env's own limit).
        report_every: env steps between metric rows, evaluations and checkpoints.
        eval_games: games (per side) or episodes of the periodic evaluation.
    """

    env: str
    seed: int = 0
    zero_sum: bool = False
    discount: float = 0.997
    num_envs: int = 16
    env_steps: int = 30_000
    max_minutes: float | None = None
    search: str = "gumbel"
    num_simulations: int = 16
    max_considered_actions: int = 16
    dirichlet_alpha: float = 0.3
    dirichlet_fraction: float = 0.25
    temperature: float = 1.0
    eval_simulations: int = 50
    unroll_steps: int = 5
    td_steps: int = 10
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    updates_per_step: float = 0.25
    warmup_steps: int = 1000
    replay_capacity: int = 100_000
    prioritized: bool = False
    priority_alpha: float = 0.6
    priority_beta: float = 0.4
    value_loss_weight: float = 0.25
    reanalyse_value: bool = False
    explore_moves: int | None = None
    augment: bool = False
    lr_schedule: str = "constant"
    lr_final: float = 0.1
    net: dict[str, Any] = field(default_factory=dict)
    max_episode_steps: int | None = None
    report_every: int = 2000
    eval_games: int = 20

    def __post_init__(self) -> None:
        if self.search not in ("gumbel", "muzero"):
            raise ValueError(f"search must be 'gumbel' or 'muzero', got {self.search!r}")
        for name in ("num_envs", "env_steps", "num_simulations", "eval_simulations", "unroll_steps", "td_steps",
                     "batch_size", "replay_capacity", "report_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {self.discount!r}")
        if self.updates_per_step < 0:
            raise ValueError(f"updates_per_step must be >= 0, got {self.updates_per_step!r}")
        if self.explore_moves is not None and (not isinstance(self.explore_moves, int) or self.explore_moves < 0):
            raise ValueError(f"explore_moves must be None or an int >= 0, got {self.explore_moves!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if not 0.0 <= self.lr_final <= 1.0:
            raise ValueError(f"lr_final must be in [0, 1], got {self.lr_final!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MuZeroConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


# smoke-test size for a board game (tests, `--preset debug`)
_BOARD_DEBUG: dict[str, Any] = dict(
    zero_sum=True, discount=1.0, num_envs=4, env_steps=80, search="gumbel", num_simulations=4, max_considered_actions=4,
    eval_simulations=4, unroll_steps=3, td_steps=9, batch_size=16, updates_per_step=0.25, warmup_steps=20,
    replay_capacity=1000, report_every=40, eval_games=2, net=dict(kind="conv", latent=8, hidden=16, blocks=1,
                                                                   support_size=3))

MUZERO_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "tictactoe": {
        "default": dict(zero_sum=True, discount=1.0, num_envs=32, env_steps=60_000, max_minutes=25.0,
                        search="gumbel", num_simulations=32, max_considered_actions=9, eval_simulations=50,
                        unroll_steps=5, td_steps=9, batch_size=128, lr=2e-3, lr_schedule="cosine",
                        updates_per_step=0.25, warmup_steps=2000, replay_capacity=50_000, value_loss_weight=1.0,
                        explore_moves=4, augment=True, report_every=10_000, eval_games=50,
                        net=dict(kind="conv", latent=16, hidden=64, blocks=1, support_size=3)),
        "debug": _BOARD_DEBUG,
    },
    # a starting point sized like tic-tac-toe's, not yet measured to a learning result on this CPU
    "connect4": {
        "default": dict(zero_sum=True, discount=1.0, num_envs=32, env_steps=300_000, max_minutes=60.0,
                        search="gumbel", num_simulations=32, max_considered_actions=7, eval_simulations=50,
                        unroll_steps=5, td_steps=42, batch_size=128, lr=2e-3, lr_schedule="cosine",
                        updates_per_step=0.25, warmup_steps=2000, replay_capacity=100_000, value_loss_weight=1.0,
                        explore_moves=6, augment=True, report_every=20_000, eval_games=20,
                        net=dict(kind="conv", latent=32, hidden=64, blocks=2, support_size=3)),
        "debug": {**_BOARD_DEBUG, "augment": True},
    },
    "CartPole-v1": {
        # pUCT, not Gumbel: with two actions, Gumbel's min-max rescaled Q turns every improved policy
        # into a near one-hot on whichever Q is higher, however slightly (noisy policy targets); and
        # gamma 0.997: at 0.97 the cart drifts off the track at ~220 steps, beyond the value's horizon;
        # value reanalyse: with the stored root values as bootstraps seed 1 stalled at 340-413 (benchmarks/README)
        "default": dict(discount=0.997, num_envs=8, env_steps=30_000, max_minutes=25.0, search="muzero",
                        num_simulations=25, max_considered_actions=2, eval_simulations=32, unroll_steps=5,
                        td_steps=10, batch_size=256, lr=1e-3, lr_schedule="cosine", updates_per_step=0.5,
                        warmup_steps=1000, replay_capacity=30_000, value_loss_weight=1.0, reanalyse_value=True,
                        report_every=2000,
                        eval_games=10, net=dict(kind="mlp", latent=64, hidden=128, blocks=1, support_size=20)),
        "debug": dict(discount=0.97, num_envs=2, env_steps=60, search="gumbel", num_simulations=4,
                      max_considered_actions=2, eval_simulations=4, unroll_steps=3, td_steps=5, batch_size=16,
                      updates_per_step=0.25, warmup_steps=20, replay_capacity=1000, report_every=30, eval_games=1,
                      max_episode_steps=30, net=dict(kind="mlp", latent=16, hidden=32, blocks=1, support_size=5)),
    },
}


def muzero_preset(env: str, preset: str = "default", *, seed: int = 0, **overrides: Any) -> MuZeroConfig:
    """The settings of ``preset`` (``"default"`` or ``"debug"``) for ``env``, with ``overrides``."""
    if env not in MUZERO_PRESETS:
        raise ValueError(f"env must be one of {', '.join(MUZERO_PRESETS)} for a MuZero preset, got {env!r}")
    if preset not in MUZERO_PRESETS[env]:
        raise ValueError(f"preset must be one of {', '.join(MUZERO_PRESETS[env])}, got {preset!r}")
    return MuZeroConfig(env=env, seed=seed, **{**MUZERO_PRESETS[env][preset], **overrides})


# ------------------------------------------------------------------------------------------ targets
def n_step_parts(rewards: np.ndarray, *, terminated: bool, discount: float, td_steps: int,
                 zero_sum: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The n-step value target of one episode in parts: ``z_t = part_t + weight_t * v[index_t]``.

    ``part [T + 1]`` float64 is the discounted reward sum ``Σ_{i<n} d^i r_{t+i}`` (cut at the end), ``index
    [T + 1]`` the step whose value bootstraps (``min(t + n, T)``) and ``weight [T + 1]`` its ``d^(index - t)``
    (0 where that step is the terminal state). ``d = γ`` (``-γ`` in a zero-sum game).
    """
    r = np.asarray(rewards, dtype=np.float64)
    T = r.shape[0]
    d = -discount if zero_sum else discount
    part = np.zeros(T + 1, dtype=np.float64)
    index = np.minimum(np.arange(T + 1) + td_steps, T).astype(np.int64)
    weight = np.zeros(T + 1, dtype=np.float64)
    for t in range(T + 1):
        acc, w = 0.0, 1.0
        for i in range(t, int(index[t])):
            acc += w * r[i]
            w *= d
        part[t] = acc
        weight[t] = 0.0 if terminated and index[t] == T else w
    return part, index, weight


def n_step_targets(rewards: np.ndarray, values: np.ndarray, *, terminated: bool, discount: float, td_steps: int,
                   zero_sum: bool = False) -> np.ndarray:
    """n-step bootstrapped value targets of one episode.

    ``z_t = Σ_{i<n} d^i r_{t+i} + d^n v_{t+n}`` with ``d = γ`` (``-γ`` in a zero-sum game, where every
    value is the mover's), truncated at the episode's end: after a terminal state rewards and values are
    0; a truncated episode bootstraps from ``values[T]`` (see :func:`n_step_parts`).

    Args:
        rewards: ``[T]`` the reward of each step (the mover's, in a two-player game).
        values: ``[T + 1]`` the search's root values; ``values[T]`` is the bootstrap of the final state
            (ignored when ``terminated``).
        terminated: the episode ended in a terminal state.

    Returns:
        ``[T + 1]`` targets (``z_T`` is 0 after a terminal, ``values[T]`` after a truncation).
    """
    T = np.asarray(rewards).shape[0]
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (T + 1,):
        raise ValueError(f"values must have shape [T + 1] = ({T + 1},), got {v.shape}")
    part, index, weight = n_step_parts(rewards, terminated=terminated, discount=discount, td_steps=td_steps,
                                       zero_sum=zero_sum)
    return (part + weight * v[index]).astype(np.float32)


# ------------------------------------------------------------------------------------------ replay
@dataclass(frozen=True)
class MuZeroBatch:
    """``N`` positions unrolled ``K`` steps: ``obs [N, ...]``, ``actions [N, K]``, ``rewards [N, K]``,
    ``values [N, K+1]``, ``policies [N, K+1, A]``, masks ``reward_mask [N, K]``, ``value_mask [N, K+1]``,
    ``policy_mask [N, K+1]``, importance ``weights [N]`` and where they came from (``index [N, 2]``)."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    values: torch.Tensor
    policies: torch.Tensor
    reward_mask: torch.Tensor
    value_mask: torch.Tensor
    policy_mask: torch.Tensor
    weights: torch.Tensor
    index: np.ndarray
    boot_obs: torch.Tensor | None = None
    boot_weight: torch.Tensor | None = None
    value_part: torch.Tensor | None = None

    def with_values(self, values: torch.Tensor) -> MuZeroBatch:
        return dataclasses.replace(self, values=values)


class MuZeroReplay:
    """Searched games, sampled as ``K``-step unrolls (optionally prioritised); persisted through ``ReplayBuffer``.

    Each game is stored as an :class:`~recede.data.Episode` (``action [T, 1]``) whose ``info`` holds the
    search's ``policy [T, A]`` and ``root_value [T + 1]`` (the last: the bootstrap of the final state).
    """

    def __init__(self, config: MuZeroConfig, num_actions: int, directory: str | os.PathLike | None = None,
                 symmetries: np.ndarray | None = None) -> None:
        self.c = config
        self.A = num_actions
        self.symmetries = self.action_symmetries = None
        if symmetries is not None:
            cells, acts = symmetries if isinstance(symmetries, tuple) else (symmetries, symmetries)
            cells, acts = np.asarray(cells, np.int64), np.asarray(acts, np.int64)
            if acts.ndim != 2 or acts.shape[1] != num_actions or cells.ndim != 2 or len(cells) != len(acts):
                raise ValueError(f"symmetries must be cell permutations [G, cells] whose moves are the cells "
                                 f"(A={num_actions}), or a pair (cell permutations [G, cells], move permutations "
                                 f"[G, A]); got shapes {cells.shape} and {acts.shape}")
            self.symmetries, self.action_symmetries = cells, acts
            self._inverse = np.argsort(acts, axis=1)
        self.buffer = ReplayBuffer(directory)
        self.games: list[dict[str, np.ndarray]] = []
        self.positions = 0
        self.max_priority = 1.0
        for ep in self.buffer.episodes:
            self._index(ep)

    def __len__(self) -> int:
        return self.positions

    def add(self, obs: np.ndarray, actions: np.ndarray, rewards: np.ndarray, policies: np.ndarray,
            root_values: np.ndarray, *, terminated: bool) -> None:
        """Store one game: ``obs [T+1, ...]``, ``actions [T]``, ``rewards [T]``, ``policies [T, A]``,
        ``root_values [T+1]``."""
        T = len(actions)
        term = np.zeros(T, dtype=bool)
        trunc = np.zeros(T, dtype=bool)
        if terminated:
            term[-1] = True
        else:
            trunc[-1] = True
        ep = Episode(np.asarray(obs, np.float32), np.asarray(actions, np.int64).reshape(T, 1),
                     np.asarray(rewards, np.float32), term, trunc,
                     info={"policy": np.asarray(policies, np.float32), "root_value": np.asarray(root_values,
                                                                                                  np.float32)})
        self.buffer.add(ep)
        self._index(ep)

    def _index(self, ep: Episode) -> None:
        T = len(ep)
        if T == 0:
            return
        terminated = bool(ep.terminated[-1])
        rv = np.asarray(ep.info["root_value"], np.float32)
        part, boot, bw = n_step_parts(ep.reward, terminated=terminated, discount=self.c.discount,
                                      td_steps=self.c.td_steps, zero_sum=self.c.zero_sum)
        z = (part + bw * rv.astype(np.float64)[boot]).astype(np.float32)
        game = dict(obs=ep.obs.astype(np.float32), action=ep.action[:, 0].astype(np.int64),
                    reward=ep.reward.astype(np.float32), policy=np.asarray(ep.info["policy"], np.float32).reshape(T,
                                                                                                            self.A),
                    z=z, terminated=np.array(terminated), part=part.astype(np.float32), boot=boot,
                    boot_weight=bw.astype(np.float32),
                    priority=np.full(T, self.max_priority, np.float64) if self.c.prioritized
                    else np.ones(T, np.float64))
        if self.c.prioritized:
            game["priority"] = np.maximum(np.abs(rv[:T] - z[:T]).astype(np.float64), 1e-3)
        self.games.append(game)
        self.positions += T
        while self.positions - len(self.games[0]["action"]) >= self.c.replay_capacity and len(self.games) > 1:
            self.positions -= len(self.games.pop(0)["action"])

    def sample(self, batch_size: int, rng: np.random.Generator) -> MuZeroBatch:
        """``batch_size`` positions (uniform or prioritised), unrolled ``unroll_steps`` steps."""
        K, A = self.c.unroll_steps, self.A
        lens = np.array([len(g["action"]) for g in self.games])
        if self.c.prioritized:
            pr = np.concatenate([g["priority"] for g in self.games]) ** self.c.priority_alpha
            p = pr / pr.sum()
            flat = rng.choice(len(p), size=batch_size, p=p)
            weights = (len(p) * p[flat]) ** (-self.c.priority_beta)
            weights = weights / weights.max()
        else:
            flat = rng.integers(0, lens.sum(), size=batch_size)
            weights = np.ones(batch_size)
        starts = np.concatenate([[0], np.cumsum(lens)[:-1]])
        gi = np.searchsorted(starts, flat, side="right") - 1
        ti = flat - starts[gi]
        obs = np.stack([self.games[g]["obs"][t] for g, t in zip(gi, ti, strict=True)])
        actions = rng.integers(0, A, size=(batch_size, K))
        rewards = np.zeros((batch_size, K), np.float32)
        values = np.zeros((batch_size, K + 1), np.float32)
        policies = np.full((batch_size, K + 1, A), 1.0 / A, np.float32)
        rmask = np.zeros((batch_size, K), np.float32)
        vmask = np.zeros((batch_size, K + 1), np.float32)
        pmask = np.zeros((batch_size, K + 1), np.float32)
        fresh = self.c.reanalyse_value
        if fresh:  # the bootstrap observations of every value target, valued afresh by the learner
            boot_obs = np.zeros((batch_size, K + 1) + obs.shape[1:], np.float32)
            boot_w = np.zeros((batch_size, K + 1), np.float32)
            part = np.zeros((batch_size, K + 1), np.float32)
        for n, (g, t) in enumerate(zip(gi, ti, strict=True)):
            game = self.games[g]
            T = len(game["action"])
            term = bool(game["terminated"])
            m = min(K, T - t)  # real steps available
            actions[n, :m] = game["action"][t:t + m]
            rewards[n, :m] = game["reward"][t:t + m]
            rmask[n, :m] = 1.0
            values[n, :m + 1] = game["z"][t:t + m + 1]
            vmask[n, :m + 1] = 1.0
            policies[n, :m] = game["policy"][t:t + m]
            pmask[n, :m] = 1.0
            if fresh:
                boot_obs[n, :m + 1] = game["obs"][game["boot"][t:t + m + 1]]
                boot_w[n, :m + 1] = game["boot_weight"][t:t + m + 1]
                part[n, :m + 1] = game["part"][t:t + m + 1]
            if term:  # an absorbing state after the end: reward 0 and value 0 are known targets
                rmask[n, m:] = 1.0
                vmask[n, m + 1:] = 1.0
        if self.symmetries is not None:
            obs, actions, policies = self._transform(obs, actions, policies, rng)
        t = torch.from_numpy
        extra = dict(boot_obs=t(boot_obs), boot_weight=t(boot_w), value_part=t(part)) if fresh else {}
        return MuZeroBatch(t(obs), t(actions), t(rewards), t(values), t(policies), t(rmask), t(vmask), t(pmask),
                           t(weights.astype(np.float32)), np.stack([gi, ti], 1), **extra)

    def _transform(self, obs: np.ndarray, actions: np.ndarray, policies: np.ndarray,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each sample under a random board symmetry: ``obs [N, C, H, W]`` cells, actions and policies alike."""
        N = obs.shape[0]
        g = rng.integers(0, len(self.symmetries), size=N)
        cells, perm, inv = self.symmetries[g], self.action_symmetries[g], self._inverse[g]  # [N, cells], [N, A]
        flat = obs.reshape(N, obs.shape[1], -1)
        obs = np.take_along_axis(flat, cells[:, None, :], axis=2).reshape(obs.shape)
        actions = np.take_along_axis(inv, actions, axis=1)
        policies = np.take_along_axis(policies, perm[:, None, :], axis=2)
        return np.ascontiguousarray(obs), actions, np.ascontiguousarray(policies)

    def update_priorities(self, index: np.ndarray, priorities: np.ndarray) -> None:
        if not self.c.prioritized:
            return
        for (g, t), p in zip(index, priorities, strict=True):
            self.games[g]["priority"][t] = max(float(p), 1e-3)
        self.max_priority = max(self.max_priority, float(np.max(priorities)))


# ------------------------------------------------------------------------------------------ loss
def muzero_loss(net: MuZeroNet, batch: MuZeroBatch, *, value_loss_weight: float = 0.25) -> tuple[torch.Tensor,
                                                                                                  dict[str, Any]]:
    """MuZero's K-step unrolled loss on ``batch``: ``(loss, info)``.

    Cross-entropy of the categorical reward and value against two-hot ``h``-transformed targets and of
    the policy against the search's policy, summed over the unroll; the gradient into each dynamics
    step is halved and each unrolled step's loss is scaled by ``1/K`` (MuZero's pseudocode). ``info``
    holds the parts and ``priority [N]`` (``|predicted value - target|`` at the root).
    """
    S = net.support_size
    K = batch.actions.shape[1]
    s = net.represent(batch.obs)
    logits, vlog = net.predict(s)

    def ce(lg: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        return -(target * F.log_softmax(lg, -1)).sum(-1)

    v_loss = ce(vlog, scalar_to_support(batch.values[:, 0], S)) * batch.value_mask[:, 0]
    p_loss = ce(logits, batch.policies[:, 0]) * batch.policy_mask[:, 0]
    r_loss = torch.zeros_like(v_loss)
    priority = (support_to_scalar(vlog.detach(), S) - batch.values[:, 0]).abs()
    for k in range(1, K + 1):
        s, rlog = net.dynamics(s, batch.actions[:, k - 1])
        s = scale_gradient(s, 0.5)
        logits, vlog = net.predict(s)
        r_loss = r_loss + ce(rlog, scalar_to_support(batch.rewards[:, k - 1], S)) * batch.reward_mask[:, k - 1] / K
        v_loss = v_loss + ce(vlog, scalar_to_support(batch.values[:, k], S)) * batch.value_mask[:, k] / K
        p_loss = p_loss + ce(logits, batch.policies[:, k]) * batch.policy_mask[:, k] / K
    per = value_loss_weight * v_loss + r_loss + p_loss
    loss = (per * batch.weights).mean()
    info = {"loss": float(loss.detach()), "value_loss": float(v_loss.detach().mean()),
            "reward_loss": float(r_loss.detach().mean()), "policy_loss": float(p_loss.detach().mean()),
            "priority": priority.numpy()}
    return loss, info


# ------------------------------------------------------------------------------------------ the agent
def _make(name: str, max_episode_steps: int | None = None) -> gym.Env:
    if name in env_names():
        env = make_env(name)
    else:
        try:
            env = gym.make(name)
        except gym.error.Error as e:
            raise ValueError(f"unknown environment {name!r} ({e}); valid recede names: {', '.join(env_names())}") \
                from None
    if not isinstance(env.action_space, gym.spaces.Discrete):
        raise ValueError(f"MuZero needs discrete actions; {name!r} has {env.action_space}")
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps)
    return env


def _legal(info: dict[str, Any], A: int) -> np.ndarray:
    m = info.get("action_mask")
    return np.ones(A, dtype=bool) if m is None else np.asarray(m, dtype=bool).reshape(A)


class MuZero:
    """The MuZero recipe: self-play with a batched tree search over a learned model, and its training.

    Args:
        env: the environment's name (overrides ``config.env`` when given).
        config: a :class:`MuZeroConfig` (default: ``muzero_preset(env)``).
        run_dir: a run directory to write (config, metrics, checkpoints, replay); None keeps everything
            in memory.
        resume: continue the run in ``run_dir`` from its last checkpoint (and all its stored games).
        tensorboard: also log to ``run_dir/tb``.
    """

    def __init__(self, env: str | None = None, *, config: MuZeroConfig | None = None,
                 run_dir: str | os.PathLike | None = None, resume: bool = False, tensorboard: bool = True) -> None:
        self.run: RunDir | None = None
        if run_dir is not None:
            self.run = RunDir(run_dir, resume=resume, tensorboard=tensorboard)
            if resume:
                config = MuZeroConfig.from_dict(self.run.read_config()["config"])
        if config is None:
            if env is None:
                raise ValueError("MuZero needs env or config")
            config = muzero_preset(env)
        elif env is not None and env != config.env and not resume:
            config = dataclasses.replace(config, env=env)
        self.config = c = config
        probe = _make(c.env, c.max_episode_steps)
        self.num_actions = int(probe.action_space.n)
        self.obs_shape = tuple(int(x) for x in probe.observation_space.shape)
        symmetries = getattr(probe.unwrapped, "symmetries", None) if c.augment else None
        if c.augment and symmetries is None:
            raise ValueError(f"augment=True needs an env with board symmetries; {c.env!r} has none")
        probe.close()
        torch.manual_seed(c.seed)
        self.net_config = MuZeroNetConfig(obs_shape=self.obs_shape, num_actions=self.num_actions, **c.net)
        self.net = MuZeroNet(self.net_config, discount=c.discount)
        self.optim = torch.optim.Adam(self.net.parameters(), lr=c.lr, weight_decay=c.weight_decay)
        self.rng = np.random.default_rng(c.seed)
        self.search_train = self._make_search(training=True, seed=c.seed)
        self.search_eval = self._make_search(training=False, seed=c.seed + 1)
        self.env_steps = self.updates = self.games = 0
        self.train_seconds = 0.0
        self._update_credit = 0.0
        self.last: dict[str, Any] = {}
        self.last_row: dict[str, Any] | None = None
        self.replay = MuZeroReplay(c, self.num_actions, None if self.run is None else self.run.replay_dir,
                                   symmetries=symmetries)
        if self.run is not None:
            if resume and self.run.has_checkpoint():
                tensors, state = self.run.load_checkpoint()
                self._load_state(tensors, state)
                self.run.set_rows(state.get("metrics_rows", []))
            elif not resume:
                self.run.write_config({"algo": "muzero", "env": c.env, "config": c.to_dict(),
                                       "net": self.net_config.to_dict()})

    # ------------------------------------------------------------------------------ search
    def _make_search(self, *, training: bool, seed: int, simulations: int | None = None) -> Any:
        c = self.config
        sims = simulations or (c.num_simulations if training else c.eval_simulations)
        if c.search == "gumbel":
            return GumbelMuZeroSearch(num_simulations=sims, max_considered_actions=c.max_considered_actions,
                                      gumbel_scale=1.0 if training else 0.0, zero_sum=c.zero_sum, seed=seed)
        return MuZeroSearch(num_simulations=sims, dirichlet_alpha=c.dirichlet_alpha,
                            dirichlet_fraction=c.dirichlet_fraction if training else 0.0,
                            temperature=c.temperature if training else 0.0, zero_sum=c.zero_sum, seed=seed)

    def search(self, obs: Any, legal: Any = None, *, training: bool = False, simulations: int | None = None,
               seed: int | None = None) -> SearchResult:
        """Search ``B`` roots from real observations ``obs [B, *obs_shape]``.

        Args:
            legal: ``[B, A]`` bool, True where a move is legal (None: all).
            training: the self-play search (root noise, sampled action) instead of the evaluation one.
            simulations, seed: a one-off evaluation search with these settings.
        """
        obs_t = torch.as_tensor(np.asarray(obs, np.float32))
        if obs_t.dim() == len(self.obs_shape):
            raise ValueError(f"obs must be batched: [B, {', '.join(map(str, self.obs_shape))}], "
                             f"got {tuple(obs_t.shape)}")
        self.net.eval()
        logits, value, state = self.net.root(obs_t)
        invalid = None if legal is None else ~torch.as_tensor(np.asarray(legal, bool))
        if simulations is not None or seed is not None:
            s = self._make_search(training=training, seed=self.config.seed + 1 if seed is None else seed,
                                  simulations=simulations)
        else:
            s = self.search_train if training else self.search_eval
        return s(self.net.recurrent, logits, value, state, invalid_actions=invalid)

    def act(self, obs: Any, legal: Any = None, *, simulations: int | None = None) -> np.ndarray:
        """The evaluation action ``[B]`` for observations ``obs [B, ...]`` (no noise)."""
        return self.search(obs, legal, simulations=simulations).action.numpy()

    # ------------------------------------------------------------------------------ training
    def update(self) -> dict[str, Any]:
        """One gradient step on a sampled batch; returns the loss parts."""
        self.net.train()
        lr = self.learning_rate()
        for group in self.optim.param_groups:
            group["lr"] = lr
        batch = self.replay.sample(self.config.batch_size, self.rng)
        if batch.boot_obs is not None:
            batch = batch.with_values(self.fresh_values(batch))
        loss, info = muzero_loss(self.net, batch, value_loss_weight=self.config.value_loss_weight)
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 5.0)
        self.optim.step()
        self.replay.update_priorities(batch.index, info.pop("priority"))
        self.updates += 1
        return info

    @torch.no_grad()
    def fresh_values(self, batch: MuZeroBatch) -> torch.Tensor:
        """``[N, K+1]`` value targets whose bootstrap ``v_{t+n}`` is the network's value now (value reanalyse):
        ``part + weight * v(boot_obs)``; targets past a terminal state stay 0."""
        N, K1 = batch.boot_weight.shape
        flat = batch.boot_obs.reshape((N * K1,) + tuple(batch.boot_obs.shape[2:]))
        _, vlog = self.net.predict(self.net.represent(flat))
        v = support_to_scalar(vlog, self.net.support_size).reshape(N, K1)
        return batch.value_part + batch.boot_weight * v

    def learning_rate(self) -> float:
        """The learning rate at the current env step (``lr_schedule``)."""
        c = self.config
        if c.lr_schedule == "constant":
            return c.lr
        frac = min(self.env_steps / c.env_steps, 1.0)
        return c.lr * (c.lr_final + (1.0 - c.lr_final) * 0.5 * (1.0 + math.cos(math.pi * frac)))

    def train(self, *, callback: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
        """Self-play and learn until ``config.env_steps`` (or ``max_minutes``); returns a summary.

        ``callback`` receives events: ``{"event": "step", "env_steps", "loss", ...}`` after each batched
        step and ``{"event": "report", ...}`` with each metrics row.
        """
        c = self.config
        B, A = c.num_envs, self.num_actions
        envs = [_make(c.env, c.max_episode_steps) for _ in range(B)]
        seed0 = c.seed * 100_003 + self.games
        cur: list[dict[str, list]] = []
        obs = np.zeros((B, *self.obs_shape), np.float32)
        legal = np.ones((B, A), bool)
        for i, e in enumerate(envs):
            o, info = e.reset(seed=seed0 + i)
            obs[i], legal[i] = o, _legal(info, A)
            cur.append({"obs": [o], "action": [], "reward": [], "policy": [], "value": []})
        next_seed = seed0 + B
        returns: list[float] = []
        lengths: list[int] = []
        losses: list[float] = []
        start = time.perf_counter()
        t0 = self.train_seconds
        next_report = (self.env_steps // c.report_every + 1) * c.report_every
        while self.env_steps < c.env_steps:
            if c.max_minutes is not None and self.train_seconds >= 60.0 * c.max_minutes:
                break
            res = self.search(obs, legal, training=True)
            acts = res.action.numpy()
            if c.explore_moves is not None:
                late = np.array([len(g["action"]) >= c.explore_moves for g in cur])
                if late.any():  # the noise-free best: the top improved policy among the most visited
                    visits = res.visit_counts
                    top = visits == visits.max(dim=1, keepdim=True).values
                    best = res.action_weights.masked_fill(~top, -1.0).argmax(dim=1).numpy()
                    acts = np.where(late, best, acts)
            pol = res.action_weights.numpy()
            rv = res.root_value.numpy()
            done_rows = []
            for i, e in enumerate(envs):
                o, r, term, trunc, info = e.step(int(acts[i]))
                g = cur[i]
                g["action"].append(int(acts[i]))
                g["reward"].append(float(r))
                g["policy"].append(pol[i])
                g["value"].append(float(rv[i]))
                g["obs"].append(o)
                if term or trunc:
                    done_rows.append((i, bool(term)))
                else:
                    obs[i], legal[i] = o, _legal(info, A)
            self.env_steps += B
            if done_rows:
                final = np.stack([cur[i]["obs"][-1] for i, _ in done_rows]).astype(np.float32)
                with torch.no_grad():
                    self.net.eval()
                    boot = self.net.root(torch.from_numpy(final))[1].numpy()
                for (i, term), bv in zip(done_rows, boot, strict=True):
                    g = cur[i]
                    self.replay.add(np.stack(g["obs"]), np.array(g["action"]), np.array(g["reward"]),
                                    np.stack(g["policy"]), np.array(g["value"] + [0.0 if term else float(bv)]),
                                    terminated=term)
                    self.games += 1
                    returns.append(float(np.sum(g["reward"])))
                    lengths.append(len(g["action"]))
                    o, info = envs[i].reset(seed=next_seed)
                    next_seed += 1
                    obs[i], legal[i] = o, _legal(info, A)
                    cur[i] = {"obs": [o], "action": [], "reward": [], "policy": [], "value": []}
            if self.env_steps >= c.warmup_steps and len(self.replay) > 0:
                self._update_credit += c.updates_per_step * B
                while self._update_credit >= 1.0:
                    self._update_credit -= 1.0
                    info = self.update()
                    losses.append(info["loss"])
                    self.last = info
            self.train_seconds = t0 + time.perf_counter() - start
            if callback is not None:
                callback({"event": "step", "env_steps": self.env_steps, "updates": self.updates,
                          "games": self.games, "loss": self.last.get("loss", float("nan")),
                          "return": float(np.mean(returns[-50:])) if returns else float("nan"),
                          "steps_per_s": self.env_steps / max(self.train_seconds, 1e-9)})
            if self.env_steps >= next_report or self.env_steps >= c.env_steps:
                next_report = (self.env_steps // c.report_every + 1) * c.report_every
                row = self._report(returns, lengths, losses)
                returns, lengths, losses = [], [], []
                if callback is not None:
                    callback({"event": "report", **row})
        for e in envs:
            e.close()
        reported = self.run.rows[-1] if self.run is not None and self.run.rows else self.last_row
        if reported is not None and reported.get("env_steps") == self.env_steps:
            row = dict(reported)  # nothing new since the last report (or a resumed run that was complete)
        else:
            row = self._report(returns, lengths, losses)
            if callback is not None:
                callback({"event": "report", **row})
        if self.run is not None:
            self.run.close()
        return row

    def _report(self, returns: list[float], lengths: list[int], losses: list[float]) -> dict[str, Any]:
        row: dict[str, Any] = {"env_steps": self.env_steps, "updates": self.updates, "games": self.games,
                               "wall_s": round(self.train_seconds, 1),
                               "train_return": float(np.mean(returns)) if returns else float("nan"),
                               "train_length": float(np.mean(lengths)) if lengths else float("nan"),
                               "loss": float(np.mean(losses)) if losses else float("nan")}
        for k in ("value_loss", "reward_loss", "policy_loss"):
            row[k] = self.last.get(k, float("nan"))
        row.update(self.evaluate(self.config.eval_games))
        self.last_row = row
        if self.run is not None:
            self.run.log(row, step=self.env_steps)
            self.save_checkpoint()
        return row

    # ------------------------------------------------------------------------------ evaluation
    def evaluate(self, games: int, *, simulations: int | None = None, seed: int = 12345) -> dict[str, Any]:
        """Board games: ``games`` games per side against the game's expert player (tic-tac-toe's perfect
        minimax, Connect Four's alpha-beta); otherwise the mean return of ``games`` episodes. Returns the
        figures as a dict."""
        if self.config.zero_sum and hasattr(_make(self.config.env).unwrapped, "expert_move"):
            first = play_vs_expert(self, games, agent_first=True, simulations=simulations, seed=seed)
            second = play_vs_expert(self, games, agent_first=False, simulations=simulations, seed=seed + 1)
            return {"eval_games": games, **{f"first_{k}": v for k, v in first.items()},
                    **{f"second_{k}": v for k, v in second.items()}}
        rets = evaluate_returns(self, games, simulations=simulations, seed=seed)
        return {"eval_return": float(np.mean(rets)), "eval_return_min": float(np.min(rets)), "eval_episodes": games}

    # ------------------------------------------------------------------------------ checkpoints
    def state_tensors(self) -> dict[str, torch.Tensor]:
        tensors = {f"net.{k}": v.detach().clone() for k, v in self.net.state_dict().items()}
        for i, st in self.optim.state_dict()["state"].items():
            for k, v in st.items():
                tensors[f"optim.{i}.{k}"] = torch.as_tensor(v).clone()
        tensors["rng.search_train"] = self.search_train.generator.get_state()
        tensors["rng.search_eval"] = self.search_eval.generator.get_state()
        return tensors

    def state_json(self) -> dict[str, Any]:
        groups = []
        for g in self.optim.state_dict()["param_groups"]:
            groups.append({k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()})
        return {"env_steps": self.env_steps, "updates": self.updates, "games": self.games,
                "train_seconds": self.train_seconds, "update_credit": self._update_credit,
                "rng": self.rng.bit_generator.state, "param_groups": groups, "config": self.config.to_dict(),
                "net": self.net_config.to_dict()}

    def save_checkpoint(self, path: str | os.PathLike | None = None) -> Path:
        """Write the weights, optimiser, counters and generators (``run_dir/checkpoints/latest`` by default)."""
        if path is None:
            if self.run is None:
                raise ValueError("save_checkpoint needs a path when the agent has no run directory")
            return self.run.save_checkpoint(self.state_tensors(), self.state_json())
        return save_checkpoint(path, self.state_tensors(), self.state_json())

    def _load_state(self, tensors: dict[str, torch.Tensor], state: dict[str, Any]) -> None:
        self.net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        opt_state: dict[int, dict[str, torch.Tensor]] = {}
        for k, v in tensors.items():
            if k.startswith("optim."):
                _, i, name = k.split(".", 2)
                opt_state.setdefault(int(i), {})[name] = v
        groups = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in state["param_groups"]]
        if opt_state:
            self.optim.load_state_dict({"state": opt_state, "param_groups": groups})
        self.search_train.generator.set_state(tensors["rng.search_train"])
        self.search_eval.generator.set_state(tensors["rng.search_eval"])
        self.env_steps, self.updates, self.games = state["env_steps"], state["updates"], state["games"]
        self.train_seconds = float(state["train_seconds"])
        self._update_credit = float(state.get("update_credit", 0.0))
        self.rng.bit_generator.state = state["rng"]

    @classmethod
    def load(cls, path: str | os.PathLike) -> MuZero:
        """Rebuild a trained agent from a run directory or a checkpoint folder (no training state needed)."""
        path = Path(path)
        ckpt = path / "checkpoints" / "latest" if (path / "config.json").is_file() else path
        tensors, state = load_checkpoint(ckpt)
        agent = cls(config=MuZeroConfig.from_dict(state["config"]))
        agent._load_state(tensors, state)
        agent.net.eval()
        return agent


def _load_run(path: str | os.PathLike, **_: Any) -> MuZero:
    return MuZero.load(path)


register_recipe("muzero", _load_run)


# ------------------------------------------------------------------------------------------ evaluation
def play_vs_expert(agent: MuZero, games: int, *, agent_first: bool, simulations: int | None = None,
                   seed: int = 0) -> dict[str, int]:
    """``games`` games of ``agent`` against its board game's expert player (``env.expert_move``: the perfect
    minimax player of tic-tac-toe, the alpha-beta player of Connect Four; seeded random among its best
    moves), played side by side with one batched search per agent move.

    Returns ``{"wins", "draws", "losses"}`` from the agent's side.
    """
    rng = np.random.default_rng(seed)
    envs = [_make(agent.config.env).unwrapped for _ in range(games)]
    if not hasattr(envs[0], "expert_move"):
        raise ValueError(f"{agent.config.env!r} has no expert player to play against (a board game's expert_move)")
    obs = np.zeros((games, *agent.obs_shape), np.float32)
    legal = np.ones((games, agent.num_actions), bool)
    for i, e in enumerate(envs):
        obs[i], info = e.reset()
        legal[i] = info["action_mask"]
    agent_player = 0 if agent_first else 1
    result = {"wins": 0, "draws": 0, "losses": 0}
    live = list(range(games))
    while live:
        to_agent = [i for i in live if envs[i].to_play == agent_player]
        if to_agent:
            acts = agent.search(obs[to_agent], legal[to_agent], simulations=simulations).action.numpy()
            moves = dict(zip(to_agent, acts.tolist(), strict=True))
        else:
            moves = {}
        still = []
        for i in live:
            e = envs[i]
            a = moves[i] if i in moves else e.expert_move(rng)
            o, _, term, _, info = e.step(a)
            if term:
                w = info["winner"]
                result["draws" if w == -1 else ("wins" if w == agent_player else "losses")] += 1
            else:
                obs[i], legal[i] = o, info["action_mask"]
                still.append(i)
        live = still
    return result


play_vs_minimax = play_vs_expert  # tic-tac-toe's expert is the perfect minimax player


def evaluate_returns(agent: MuZero, episodes: int, *, simulations: int | None = None, seed: int = 0) -> list[float]:
    """Undiscounted returns of ``episodes`` evaluation episodes (played side by side, no search noise)."""
    c = agent.config
    envs = [_make(c.env, c.max_episode_steps) for _ in range(episodes)]
    A = agent.num_actions
    obs = np.zeros((episodes, *agent.obs_shape), np.float32)
    legal = np.ones((episodes, A), bool)
    for i, e in enumerate(envs):
        o, info = e.reset(seed=seed + i)
        obs[i], legal[i] = o, _legal(info, A)
    rets = [0.0] * episodes
    live = list(range(episodes))
    while live:
        acts = agent.search(obs[live], legal[live], simulations=simulations).action.numpy()
        still = []
        for i, a in zip(live, acts.tolist(), strict=True):
            o, r, term, trunc, info = envs[i].step(a)
            rets[i] += float(r)
            if not (term or trunc):
                obs[i], legal[i] = o, _legal(info, A)
                still.append(i)
        live = still
    for e in envs:
        e.close()
    return rets
