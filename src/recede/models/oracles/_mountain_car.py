"""The exact dynamics, reward and termination of Gymnasium's MountainCarContinuous-v0 in batched torch."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from recede.models.oracles._base import OracleModel

__all__ = ["MountainCarContinuousModel"]


class MountainCarContinuousModel(OracleModel):
    """Gymnasium ``MountainCarContinuous-v0``, exactly, batched over any leading dims ``[...]``.

    **State** = **observation** ``[..., 2] = (position, velocity)``. **Action** ``[..., 1]``: the force,
    clipped to ``[-1, 1]`` inside :meth:`step`.

    ``step``: ``v' = clip(v + 0.0015 a - 0.0025 cos(3 p), +-0.07)``, ``p' = clip(p + v', [-1.2, 0.6])``,
    and ``v' = 0`` where the car hits the left wall (``p' = -1.2`` and ``v' < 0``).
    ``reward``: ``100 * terminated(next_state) - 0.1 a^2``, where, as in Gymnasium, ``a`` is the action
    *as given* (not clipped). ``terminated``: ``p >= 0.45 and v >= goal_velocity``.

    Args:
        goal_velocity: Gymnasium's ``goal_velocity`` (default 0).
    """

    state_dim = 2
    obs_dim = 2
    action_dim = 1

    min_position = -1.2
    max_position = 0.6
    max_speed = 0.07
    goal_position = 0.45
    power = 0.0015

    def __init__(self, *, goal_velocity: float = 0.0) -> None:
        self.goal_velocity = float(goal_velocity)
        super().__init__(-1.0, 1.0)

    def _step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        position, velocity = state[..., 0], state[..., 1]
        force = action[..., 0].clamp(-1.0, 1.0)
        velocity = velocity + force * self.power - 0.0025 * torch.cos(3 * position)
        velocity = velocity.clamp(-self.max_speed, self.max_speed)
        position = (position + velocity).clamp(self.min_position, self.max_position)
        at_wall = (position <= self.min_position) & (velocity < 0)
        velocity = torch.where(at_wall, torch.zeros_like(velocity), velocity)
        return torch.stack(torch.broadcast_tensors(position, velocity), dim=-1)

    def terminated(self, state: torch.Tensor) -> torch.Tensor:
        """Bool ``[...]``: the car is at the goal (``position >= 0.45`` and ``velocity >= goal_velocity``)."""
        self._check_state(state)
        return (state[..., 0] >= self.goal_position) & (state[..., 1] >= self.goal_velocity)

    def _reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        goal = self.terminated(next_state).to(next_state.dtype)
        return 100.0 * goal - 0.1 * action[..., 0] ** 2

    def env_state(self, state: torch.Tensor) -> np.ndarray:
        """One state ``[2]`` -> ``env.unwrapped.state`` (float32, as Gymnasium stores it after a step)."""
        return super().env_state(state).astype(np.float32)

    def set_env_state(self, env: Any, state: torch.Tensor) -> np.ndarray:
        """Put the env (already reset) into state ``[2]``; returns the observation it would emit."""
        env.unwrapped.state = self.env_state(state)
        return env.unwrapped.state.copy()
