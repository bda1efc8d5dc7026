"""What every oracle shares: shape checks, action bounds, and the bridge to the real Gymnasium env."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from recede.models._protocol import WorldModel

__all__ = ["OracleModel", "angle_normalize"]


def angle_normalize(x: torch.Tensor) -> torch.Tensor:
    """Wrap angles to ``[-pi, pi)`` as Gymnasium's ``angle_normalize`` (gradient 1 almost everywhere)."""
    return torch.remainder(x + torch.pi, 2 * torch.pi) - torch.pi


class OracleModel(WorldModel):
    """Base of the exact models of classic tasks: a tensor state ``[..., S]``, actions ``[..., A]``.

    Attributes:
        state_dim: ``S``, the size of the latent (physical) state.
        obs_dim: the size of the environment's observation.
        action_dim: ``A``.
        action_low, action_high: the env's action bounds, buffers ``[A]`` (float32).

    Subclasses implement ``_step``, ``_reward``, ``env_state``/``state_from_env``/``set_env_state`` and,
    where state and observation differ, ``encode``/``observation``.
    """

    state_dim: int
    obs_dim: int
    action_dim: int

    def __init__(self, action_low: float, action_high: float) -> None:
        super().__init__()
        self.register_buffer("action_low", torch.full((self.action_dim,), float(action_low)))
        self.register_buffer("action_high", torch.full((self.action_dim,), float(action_high)))

    # -- shape checks at the public entry points -------------------------------------------------------
    def _check_state(self, state: torch.Tensor, name: str = "state") -> None:
        if not isinstance(state, torch.Tensor):
            raise TypeError(f"{type(self).__name__}: {name} must be a torch.Tensor [..., {self.state_dim}], "
                            f"got {type(state).__name__}")
        if state.dim() < 1 or state.shape[-1] != self.state_dim:
            raise ValueError(f"{type(self).__name__}: {name} must have shape [..., {self.state_dim}], "
                             f"got {tuple(state.shape)}")

    def _check_action(self, action: torch.Tensor) -> None:
        if not isinstance(action, torch.Tensor):
            raise TypeError(f"{type(self).__name__}: action must be a torch.Tensor [..., {self.action_dim}], "
                            f"got {type(action).__name__}")
        if action.dim() < 1 or action.shape[-1] != self.action_dim:
            raise ValueError(f"{type(self).__name__}: action must have shape [..., {self.action_dim}], "
                             f"got {tuple(action.shape)}")

    def _check_obs(self, obs: torch.Tensor) -> None:
        if not isinstance(obs, torch.Tensor):
            raise TypeError(f"{type(self).__name__}: obs must be a torch.Tensor [..., {self.obs_dim}], "
                            f"got {type(obs).__name__}")
        if obs.dim() < 1 or obs.shape[-1] != self.obs_dim:
            raise ValueError(f"{type(self).__name__}: obs must have shape [..., {self.obs_dim}], "
                             f"got {tuple(obs.shape)}")

    # -- the protocol ------------------------------------------------------------------------------------
    def step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``state [..., S]``, ``action [..., A]`` (leading dims broadcast) -> next state ``[..., S]``."""
        self._check_state(state)
        self._check_action(action)
        return self._step(state, action)

    def reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """The env's reward ``[...]`` for ``state [..., S] --action [..., A]--> next_state [..., S]``."""
        self._check_state(state)
        self._check_action(action)
        self._check_state(next_state, "next_state")
        return self._reward(state, action, next_state)

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """Observation ``[..., obs_dim]`` -> state ``[..., S]``; the default: they are the same."""
        self._check_obs(obs)
        return obs

    def observation(self, state: torch.Tensor) -> torch.Tensor:
        """State ``[..., S]`` -> the observation ``[..., obs_dim]`` the env shows in that state."""
        self._check_state(state)
        return state

    def _step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    # -- the bridge to the Gymnasium env -----------------------------------------------------------------
    def env_state(self, state: torch.Tensor) -> np.ndarray:
        """One state ``[S]`` -> the env's internal ``env.unwrapped.state`` (float64 numpy)."""
        self._check_state(state)
        if state.dim() != 1:
            raise ValueError(f"{type(self).__name__}.env_state takes one state [S], got {tuple(state.shape)}")
        return state.detach().to("cpu", torch.float64).numpy().copy()

    def state_from_env(self, env: Any, *, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """Read the env's internal state (unwrapping wrappers) as a model state ``[S]``."""
        return torch.as_tensor(np.asarray(env.unwrapped.state, dtype=np.float64), dtype=dtype)

    def set_env_state(self, env: Any, state: torch.Tensor) -> np.ndarray:
        """Put the env (already reset) into model state ``[S]``; returns the observation it would emit.

        Wrappers (e.g. ``TimeLimit``'s step count) are left as they are: reset the env first.
        """
        env.unwrapped.state = self.env_state(state)
        return np.asarray(self.observation(state.detach().to(torch.float64)), dtype=np.float32)
