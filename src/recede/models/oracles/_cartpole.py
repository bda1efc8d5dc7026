"""The exact dynamics, reward and termination of recede's continuous CartPole tasks in batched torch."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from recede.envs import _cartpole as cp
from recede.models.oracles._base import OracleModel

__all__ = ["CartPoleModel"]

_TASKS = ("balance", "swingup")


class CartPoleModel(OracleModel):
    """``cartpole-balance`` / ``cartpole-swingup`` (see ``recede.envs``), exactly, batched over ``[...]``.

    **State** ``[..., 4] = (x, x_dot, theta, theta_dot)``, the env's internal physical state (``theta``
    unwrapped, 0 = upright). **Action** ``[..., 1]`` in ``[-1, 1]``, clipped inside :meth:`step`; the force
    is ``10 a``. Dynamics: Gymnasium CartPole's explicit Euler step (tau 0.02).

    ``task="balance"``: observation = state; reward 1 for every step, the terminating one included (as
    the env pays; what follows a termination is masked by the objective, not by the reward);
    ``terminated``: ``|x| > 2.4`` or ``|theta| > 12 deg``.

    ``task="swingup"``: observation ``[..., 5] = (x, x_dot, cos theta, sin theta, theta_dot)``,
    :meth:`encode` recovers ``theta = atan2(sin, cos)``; reward in ``[0, 1]``, dm_control's smooth
    swing-up reward of the state *after* the step and the clipped action (the formula is in
    ``recede.envs._cartpole``); ``terminated``: the cart left the track, ``|x| > 2.4``.
    """

    state_dim = 4
    action_dim = 1

    def __init__(self, task: str = "balance") -> None:
        if task not in _TASKS:
            raise ValueError(f"task must be one of {_TASKS}, got {task!r}")
        self.task = task
        self.obs_dim = 4 if task == "balance" else 5
        super().__init__(-1.0, 1.0)

    def extra_repr(self) -> str:
        return f"task={self.task!r}"

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Observation ``[..., 4]`` (balance) or ``[..., 5]`` (swing-up) -> state ``[..., 4]``."""
        self._check_obs(obs)
        if self.task == "balance":
            return obs
        theta = torch.atan2(obs[..., 3], obs[..., 2])
        return torch.stack([obs[..., 0], obs[..., 1], theta, obs[..., 4]], dim=-1)

    def observation(self, state: torch.Tensor) -> torch.Tensor:
        """State ``[..., 4]`` -> observation ``[..., 4]`` (balance) or ``[..., 5]`` (swing-up)."""
        self._check_state(state)
        if self.task == "balance":
            return state
        x, x_dot, theta, theta_dot = state.unbind(-1)
        return torch.stack([x, x_dot, torch.cos(theta), torch.sin(theta), theta_dot], dim=-1)

    def _step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x, x_dot, theta, theta_dot = state.unbind(-1)
        force = cp.FORCE_MAG * action[..., 0].clamp(-1.0, 1.0)
        costheta, sintheta = torch.cos(theta), torch.sin(theta)
        temp = (force + cp.POLEMASS_LENGTH * theta_dot**2 * sintheta) / cp.TOTAL_MASS
        thetaacc = (cp.GRAVITY * sintheta - costheta * temp) / (
            cp.LENGTH * (4.0 / 3.0 - cp.MASSPOLE * costheta**2 / cp.TOTAL_MASS)
        )
        xacc = temp - cp.POLEMASS_LENGTH * thetaacc * costheta / cp.TOTAL_MASS
        nxt = (
            x + cp.TAU * x_dot,
            x_dot + cp.TAU * xacc,
            theta + cp.TAU * theta_dot,
            theta_dot + cp.TAU * thetaacc,
        )
        return torch.stack(torch.broadcast_tensors(*nxt), dim=-1)

    def terminated(self, state: torch.Tensor) -> torch.Tensor:
        """Bool ``[...]``: off the track (``|x| > 2.4``) or (balance only) fallen (``|theta| > 12 deg``)."""
        self._check_state(state)
        off_track = state[..., 0].abs() > cp.X_THRESHOLD
        if self.task == "swingup":
            return off_track
        return off_track | (state[..., 2].abs() > cp.THETA_THRESHOLD_RADIANS)

    def _reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        if self.task == "balance":
            shape = torch.broadcast_shapes(state.shape[:-1], action.shape[:-1], next_state.shape[:-1])
            return torch.ones(shape, dtype=state.dtype, device=state.device)
        a = action[..., 0].clamp(-1.0, 1.0)
        x, theta, theta_dot = next_state[..., 0], next_state[..., 2], next_state[..., 3]
        ln_v = math.log(cp.SWINGUP_VALUE_AT_MARGIN)  # v ** d2 == exp(ln v * d2), smooth in d
        upright = (1.0 + torch.cos(theta)) / 2.0
        centered = (1.0 + torch.exp(ln_v * (x / cp.SWINGUP_X_MARGIN) ** 2)) / 2.0
        control = (4.0 + (1.0 - a**2)) / 5.0
        slow = (1.0 + torch.exp(ln_v * (theta_dot / cp.SWINGUP_THETADOT_MARGIN) ** 2)) / 2.0
        return upright * centered * control * slow

    def set_env_state(self, env: Any, state: torch.Tensor) -> np.ndarray:
        """Put the env (already reset) into state ``[4]``; returns the observation it would emit."""
        inner = env.unwrapped
        inner.state = self.env_state(state)
        if hasattr(inner, "steps_beyond_terminated"):
            inner.steps_beyond_terminated = None
        return inner._obs()
