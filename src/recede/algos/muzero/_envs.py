"""The environments MuZero plays: recede names or Gymnasium ids with discrete actions."""


from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from recede.envs import make as make_env
from recede.envs import names as env_names

__all__ = ["make_discrete_env", "legal_mask"]


def make_discrete_env(name: str, max_episode_steps: int | None = None, *, render_mode: str | None = None) -> gym.Env:
    """``name`` (a recede name or a Gymnasium id) with discrete actions, cut at ``max_episode_steps`` if given."""
    kwargs = {} if render_mode is None else {"render_mode": render_mode}
    if name in env_names():
        env = make_env(name, **kwargs)
    else:
        try:
            env = gym.make(name, **kwargs)
        except gym.error.Error as e:
            raise ValueError(f"unknown environment {name!r} ({e}); valid recede names: {', '.join(env_names())}") \
                from None
    if not isinstance(env.action_space, gym.spaces.Discrete):
        raise ValueError(f"MuZero needs discrete actions; {name!r} has {env.action_space}")
    if max_episode_steps is not None:
        env = gym.wrappers.TimeLimit(env, max_episode_steps)
    return env


def legal_mask(info: dict[str, Any], A: int) -> np.ndarray:
    """bool ``[A]``: the env's ``info["action_mask"]``, or all True."""
    m = info.get("action_mask")
    return np.ones(A, dtype=bool) if m is None else np.asarray(m, dtype=bool).reshape(A)


