"""The world-model protocol every planner searches through (via an objective).

A model maps observations to latent states and imagines forward. All methods are batched: every
tensor carries arbitrary leading batch dimensions ``[...]``; during imagination the objective calls
them with leading dims ``[B, N, P]`` (problems, candidates, particles). A state may be a tensor
``[..., S]`` or any structure (dict, tuple, dataclass-free pytree) of tensors with the same leading dims.

Optional capabilities (``value``, ``terminated``, ``uncertainty``, ``policy``, ``action_mask``) are ``None`` on the base
class; a model that has one defines the method. Consumers test ``model.value is not None`` once, when
they are built, so that the hot loop has no branches.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

__all__ = ["WorldModel", "State"]

State = Any  # a tensor [..., S] or a pytree of tensors with the same leading dims


class WorldModel(torch.nn.Module):
    """Base class for world models.

    Subclasses must implement :meth:`step` and :meth:`reward`; they may override :meth:`encode`
    (default: the observation is the state) and :meth:`observe` (the posterior/filter update;
    default: ``encode(obs)``, i.e. a fully observed system), and define any of the optional
    capabilities:

    - ``value(state) -> [...]``: the value of a state, bootstrapped at the horizon.
    - ``terminated(state) -> [...]``: whether (bool) or how likely (probability in [0, 1]) a state is
      terminal; imagined reward after a termination is masked.
    - ``uncertainty(state, action) -> [...]``: epistemic uncertainty of the step (e.g. ensemble
      disagreement), penalised by the objective.
    - ``policy(state, generator) -> action [..., A]``: a sample from a proposal policy.
    - ``action_mask(state) -> [..., A]``: which action dims the model acts through in ``state``: 1 for a dim in
      use, 0 for one that must stay exactly zero (the padding of a smaller embodiment in a multi-task model).
      Planners that support masks (:class:`~recede.planners.MPPI`) keep those dims at zero in every sample; the
      others refuse such a model.
    """

    value: Callable[[State], torch.Tensor] | None = None
    terminated: Callable[[State], torch.Tensor] | None = None
    uncertainty: Callable[[State, torch.Tensor], torch.Tensor] | None = None
    policy: Callable[..., torch.Tensor] | None = None
    action_mask: Callable[[State], torch.Tensor] | None = None

    def encode(self, obs: torch.Tensor) -> State:
        """Observation ``[..., *obs_shape]`` -> latent state with the same leading dims."""
        return obs

    def observe(self, state: State, action: torch.Tensor, obs: torch.Tensor) -> State:
        """Posterior update after executing ``action [..., A]`` in ``state`` and seeing ``obs``."""
        return self.encode(obs)

    def step(self, state: State, action: torch.Tensor) -> State:
        """Imagine one step: ``state``, ``action [..., A]`` -> next state."""
        raise NotImplementedError

    def reward(self, state: State, action: torch.Tensor, next_state: State) -> torch.Tensor:
        """Reward ``[...]`` of the transition ``state --action--> next_state``."""
        raise NotImplementedError

    def forward(self, state: State, action: torch.Tensor) -> State:  # nn.Module hook
        return self.step(state, action)
