"""Padding wrappers: one observation and action size for tasks of different embodiments (multi-task models).

A multi-task TD-MPC2 (Hansen et al. 2024) sees every task through the largest sizes: observations zero-padded to
``[O]`` and actions of ``[A]`` whose first ``A_task`` entries drive the task (the rest are ignored; the model's
action mask keeps them at zero). ``pad_env(env, obs_dim=O, action_dim=A)`` applies both wrappers.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["ZeroPadObservation", "PadAction", "pad_env"]


def _box_1d(space: Any, what: str, wrapper: str) -> gym.spaces.Box:
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"{wrapper}: the env's {what} space must be a 1-D Box, got {space}")
    return space


class ZeroPadObservation(gym.ObservationWrapper):
    """Vector observations ``[S]`` zero-padded at the end to ``[size]`` (``size >= S``; the padding is always 0)."""

    def __init__(self, env: gym.Env, size: int) -> None:
        super().__init__(env)
        space = _box_1d(env.observation_space, "observation", "ZeroPadObservation")
        s = space.shape[0]
        if not isinstance(size, int) or isinstance(size, bool) or size < s:
            raise ValueError(f"ZeroPadObservation: size must be an int >= the observation size {s}, got {size!r}")
        self.size, self.pad = size, size - s
        zeros = np.zeros(self.pad, dtype=space.dtype)
        self.observation_space = gym.spaces.Box(np.concatenate([space.low, zeros]), np.concatenate([space.high, zeros]),
                                                dtype=space.dtype)

    def observation(self, observation: Any) -> np.ndarray:
        obs = np.asarray(observation)
        return np.concatenate([obs, np.zeros(self.pad, dtype=obs.dtype)]) if self.pad else obs


class PadAction(gym.ActionWrapper):
    """Actions ``[size]`` of which the env receives the first ``A`` (its own action size); the padded dims are
    ignored. They are given the bounds ``[low, high]`` (default ``[-1, 1]``, where 0 lies) so that the action space
    is one box; ``action_mask [size]`` (bool) says which dims reach the env."""

    def __init__(self, env: gym.Env, size: int, *, low: float = -1.0, high: float = 1.0) -> None:
        super().__init__(env)
        space = _box_1d(env.action_space, "action", "PadAction")
        a = space.shape[0]
        if not isinstance(size, int) or isinstance(size, bool) or size < a:
            raise ValueError(f"PadAction: size must be an int >= the action size {a}, got {size!r}")
        if not low <= 0 <= high:
            raise ValueError(f"PadAction: the padded dims' bounds must contain 0, got [{low}, {high}]")
        self.size, self.env_action_dim = size, a
        pad = size - a
        self.action_space = gym.spaces.Box(np.concatenate([space.low, np.full(pad, low, space.dtype)]),
                                           np.concatenate([space.high, np.full(pad, high, space.dtype)]),
                                           dtype=space.dtype)
        self.action_mask = np.arange(size) < a

    def action(self, action: Any) -> np.ndarray:
        act = np.asarray(action)
        if act.shape != (self.size,):
            raise ValueError(f"PadAction: actions must have shape ({self.size},), got {act.shape}")
        return act[: self.env_action_dim]


def pad_env(env: gym.Env, *, obs_dim: int | None = None, action_dim: int | None = None) -> gym.Env:
    """``env`` seen through ``obs_dim`` observations and ``action_dim`` actions (each ``None``, or already the env's
    own size: that side unwrapped)."""
    if obs_dim is not None and obs_dim != _box_1d(env.observation_space, "observation", "pad_env").shape[0]:
        env = ZeroPadObservation(env, obs_dim)
    if action_dim is not None and action_dim != _box_1d(env.action_space, "action", "pad_env").shape[0]:
        env = PadAction(env, action_dim)
    return env
