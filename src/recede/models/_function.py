"""A world model assembled from plain callables, so a user's own dynamics plug in directly."""

from __future__ import annotations

from collections.abc import Callable

import torch

from recede.models._protocol import State, WorldModel

__all__ = ["FunctionModel"]


class FunctionModel(WorldModel):
    """World model from callables (all batched over arbitrary leading dims).

    Args:
        step: ``(state, action [..., A]) -> next_state``.
        reward: ``(state, action, next_state) -> [...]``.
        value: optional ``state -> [...]`` bootstrapped at the horizon.
        terminated: optional ``state -> [...]`` (bool or probability).
        encode: optional ``obs -> state``; default: the observation is the state.
        observe: optional ``(state, action, obs) -> state``; default: ``encode(obs)``.
        uncertainty: optional ``(state, action) -> [...]``.
        policy: optional ``(state, generator) -> action [..., A]``.

    Callables that are ``torch.nn.Module`` s are registered as submodules, so their parameters
    follow ``.to(device)`` and ``.parameters()``.
    """

    def __init__(
        self,
        *,
        step: Callable[[State, torch.Tensor], State],
        reward: Callable[[State, torch.Tensor, State], torch.Tensor],
        value: Callable[[State], torch.Tensor] | None = None,
        terminated: Callable[[State], torch.Tensor] | None = None,
        encode: Callable[[torch.Tensor], State] | None = None,
        observe: Callable[[State, torch.Tensor, torch.Tensor], State] | None = None,
        uncertainty: Callable[[State, torch.Tensor], torch.Tensor] | None = None,
        policy: Callable[..., torch.Tensor] | None = None,
    ) -> None:
        super().__init__()
        for name, fn in (("step", step), ("reward", reward)):
            if not callable(fn):
                raise TypeError(f"FunctionModel: {name} must be callable, got {type(fn).__name__}")
        optional = dict(value=value, terminated=terminated, encode=encode, observe=observe,
                        uncertainty=uncertainty, policy=policy)
        for name, fn in optional.items():
            if fn is not None and not callable(fn):
                raise TypeError(f"FunctionModel: {name} must be callable or None, got {type(fn).__name__}")
        # Callables live in the instance __dict__ (not nn.Module's registry) so that they shadow the
        # base class's `None` capabilities; modules among them are registered once, in `fns`.
        for name, fn in dict(_step=step, _reward=reward, _encode=encode, _observe=observe, value=value,
                             terminated=terminated, uncertainty=uncertainty, policy=policy).items():
            object.__setattr__(self, name, fn)
        modules = [f for f in (step, reward, *optional.values()) if isinstance(f, torch.nn.Module)]
        self.fns = torch.nn.ModuleList(modules)

    def step(self, state: State, action: torch.Tensor) -> State:
        return self._step(state, action)

    def reward(self, state: State, action: torch.Tensor, next_state: State) -> torch.Tensor:
        return self._reward(state, action, next_state)

    def encode(self, obs: torch.Tensor) -> State:
        return obs if self._encode is None else self._encode(obs)

    def observe(self, state: State, action: torch.Tensor, obs: torch.Tensor) -> State:
        if self._observe is None:
            return self.encode(obs)
        return self._observe(state, action, obs)
