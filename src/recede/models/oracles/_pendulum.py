"""The exact dynamics and reward of Gymnasium's Pendulum-v1 in batched torch."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from recede.models.oracles._base import OracleModel, angle_normalize

__all__ = ["PendulumModel"]


class PendulumModel(OracleModel):
    """Gymnasium ``Pendulum-v1``, exactly, batched over any leading dims ``[...]``.

    **State** ``[..., 2] = (theta, theta_dot)``: Gymnasium's internal state (``theta`` is *not* wrapped,
    as in Gymnasium, where it winds freely; the reward wraps it). The **observation** is
    ``[cos theta, sin theta, theta_dot]``; :meth:`encode` maps it to the state with
    ``theta = atan2(sin, cos)`` (in ``(-pi, pi]``), which changes nothing the dynamics or the reward see.
    **Action** ``[..., 1]``: a torque, clipped to ``[-max_torque, max_torque]`` inside :meth:`step` and
    :meth:`reward`, as Gymnasium does.

    ``step``: ``theta_dot' = clip(theta_dot + (3 g / (2 l) sin theta + 3 / (m l^2) u) dt, +-max_speed)``,
    ``theta' = theta + theta_dot' dt``. ``reward``: ``-(angle_normalize(theta)^2 + 0.1 theta_dot^2 +
    0.001 u^2)`` of the state *before* the step (Gymnasium's order). Pendulum never terminates, so
    ``terminated`` is ``None``.

    Args:
        g: gravity (Gymnasium's ``Pendulum-v1`` default is 10.0; pass the same ``g`` to both).
        m: Gymnasium's constant (the mass).
        l: Gymnasium's constant (the length).
        dt: Gymnasium's constant (the time step).
        max_speed: Gymnasium's constant.
        max_torque: Gymnasium's constant.
    """

    state_dim = 2
    obs_dim = 3
    action_dim = 1

    def __init__(
        self,
        *,
        g: float = 10.0,
        m: float = 1.0,
        l: float = 1.0,
        dt: float = 0.05,
        max_speed: float = 8.0,
        max_torque: float = 2.0,
    ) -> None:
        self.g, self.m, self.l, self.dt = float(g), float(m), float(l), float(dt)
        self.max_speed, self.max_torque = float(max_speed), float(max_torque)
        super().__init__(-self.max_torque, self.max_torque)

    @staticmethod
    def make_state(
        theta: float | torch.Tensor,
        theta_dot: float | torch.Tensor = 0.0,
        *,
        dtype: torch.dtype = torch.float32,
    ) -> torch.Tensor:
        """State ``[..., 2]`` from ``theta`` and ``theta_dot`` (broadcast); ``theta = pi`` hangs down."""
        theta, theta_dot = torch.broadcast_tensors(
            torch.as_tensor(theta, dtype=dtype), torch.as_tensor(theta_dot, dtype=dtype)
        )
        return torch.stack([theta, theta_dot], dim=-1)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Observation ``[..., 3] = [cos, sin, theta_dot]`` -> state ``[..., 2]``, theta = atan2(sin, cos).

        ``theta`` comes back wrapped to ``(-pi, pi]``.
        """
        self._check_obs(obs)
        return torch.stack([torch.atan2(obs[..., 1], obs[..., 0]), obs[..., 2]], dim=-1)

    def observation(self, state: torch.Tensor) -> torch.Tensor:
        """State ``[..., 2]`` -> observation ``[..., 3] = [cos theta, sin theta, theta_dot]``."""
        self._check_state(state)
        th, thdot = state[..., 0], state[..., 1]
        return torch.stack([torch.cos(th), torch.sin(th), thdot], dim=-1)

    def _step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        th, thdot = state[..., 0], state[..., 1]
        u = action[..., 0].clamp(-self.max_torque, self.max_torque)
        g, m, l, dt = self.g, self.m, self.l, self.dt
        newthdot = thdot + (3 * g / (2 * l) * torch.sin(th) + 3.0 / (m * l**2) * u) * dt
        newthdot = newthdot.clamp(-self.max_speed, self.max_speed)
        newth = th + newthdot * dt
        return torch.stack(torch.broadcast_tensors(newth, newthdot), dim=-1)

    def _reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        th, thdot = state[..., 0], state[..., 1]
        u = action[..., 0].clamp(-self.max_torque, self.max_torque)
        return -(angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2)

    def set_env_state(self, env: Any, state: torch.Tensor) -> np.ndarray:
        """Put ``Pendulum-v1`` (already reset) into state ``[2]``; returns the observation it would emit."""
        env.unwrapped.state = self.env_state(state)
        return np.asarray(env.unwrapped._get_obs(), dtype=np.float32)
