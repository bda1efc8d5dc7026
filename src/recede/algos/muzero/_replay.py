"""The replay of searched games, sampled as K-step unrolls (optionally prioritised, with board symmetries)."""


from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import numpy as np
import torch

from recede.algos.muzero._config import MuZeroConfig
from recede.algos.muzero._targets import n_step_parts
from recede.data import ReplayBuffer
from recede.data._replay import Episode

__all__ = ["MuZeroReplay", "MuZeroBatch"]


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


