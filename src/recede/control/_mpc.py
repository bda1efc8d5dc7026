"""The receding-horizon loop: update the belief, plan, act, shift the warm start, repeat."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from recede._tree import tree_map, tree_where
from recede.models._protocol import State, WorldModel
from recede.objectives._rollout import Objective
from recede.planners._base import PlanResult

__all__ = ["MPC", "MPCResult"]


@dataclass(frozen=True)
class MPCResult:
    """One control step for ``B`` environments.

    Attributes:
        action: ``[B, A]`` to execute now.
        actions: ``[B, H, A]`` the planned sequence.
        predicted_return: ``[B]``.
        nonfinite: ``[B]`` rollouts with a non-finite return during this step's search.
        state: the latent state (posterior) that was planned from, leading dims ``[B]``.
        plan: the planner's full :class:`~recede.planners.PlanResult` (for a held plan, the one made ``age``
            steps ago).
        age: control steps since ``plan`` was made: 0 on a step that planned; ``j`` on the ``j``-th step that
            executes an older plan (``replan_every > 1``), whose ``actions`` are then the rest ``[B, H - j, A]``.
    """

    action: torch.Tensor
    actions: torch.Tensor
    predicted_return: torch.Tensor
    nonfinite: torch.Tensor
    state: State
    plan: PlanResult
    age: int = 0


class MPC:
    """Model-predictive control with any shooting planner over any world model.

    ``MPC(model, planner, discount=0.99)`` builds one :class:`~recede.objectives.Objective` (the
    planner's horizon) and keeps, per environment, the latent state and the planner's warm start.

    - The first observation after :meth:`reset` is encoded (``model.encode``); later ones update the
      posterior with the action that was executed (``model.observe(state, action, obs)``).
    - Observations may be one environment's (``[*obs_shape]``, e.g. ``[S]``) or a batch from a
      Gymnasium vector env (``[B, *obs_shape]``); ``obs_ndim`` (default 1: vector observations) tells
      them apart. Actions come back in the same form (NumPy for NumPy input).
    - ``reset(rows)`` restarts only some environments (vector envs that auto-reset).

    Args:
        model: the world model.
        planner: a shooting planner (``init``/``plan``/``shift``) whose bounds fit the environment.
        discount: the objective's setting (:class:`~recede.objectives.Objective`), as are the next five.
        terminal_value: the objective's setting.
        uncertainty_penalty: the objective's setting.
        particles: the objective's setting.
        compile: the objective's setting.
        precision: the objective's setting.
        obs_ndim: rank of one observation (1 for vectors, 3 for images).
        warm_start: start each step's search from the shifted last plan (``planner.shift``); ``False``
            starts every step afresh (``planner.init``), which can help a myopic planner that would
            otherwise keep committing to an old plan.
        replan_every: plan every this many control steps (``1 <= k <= H``, default 1: every step) and execute
            the plan's next action in between; the belief is still updated at every step, the warm start is
            shifted ``k`` steps, and a step after any :meth:`reset` always plans. ``k = H`` is open loop
            within each plan.
        device: where the model and planning run.
    """

    def __init__(
        self,
        model: WorldModel,
        planner: Any,
        *,
        discount: float = 0.99,
        terminal_value: bool | Callable[[State], torch.Tensor] = True,
        uncertainty_penalty: float = 0.0,
        particles: int = 1,
        compile: bool = False,
        precision: str = "float32",
        obs_ndim: int = 1,
        warm_start: bool = True,
        replan_every: int = 1,
        device: torch.device | str = "cpu",
    ) -> None:
        for name in ("init", "plan", "shift", "reset_rows"):
            if not callable(getattr(planner, name, None)):
                raise TypeError("planner must have init/plan/shift/reset_rows methods; "
                                f"{type(planner).__name__} lacks {name}")
        self.model, self.planner = model, planner
        self.replan_every = replan_every
        self.objective = Objective(model, horizon=planner.horizon, discount=discount, terminal_value=terminal_value,
                                   uncertainty_penalty=uncertainty_penalty, particles=particles, compile=compile,
                                   precision=precision)
        self.obs_ndim, self.warm_start, self.device = obs_ndim, warm_start, torch.device(device)
        self.reset()

    @property
    def replan_every(self) -> int:
        """Plan every this many control steps (settable between steps; takes effect at the next search)."""
        return self._replan_every

    @replan_every.setter
    def replan_every(self, k: int) -> None:
        h = self.planner.horizon
        if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= h:
            raise ValueError(f"replan_every must be an int in [1, horizon={h}], got {k!r}")
        self._replan_every = k

    def reset(self, rows: Any = None) -> None:
        """Forget every environment (``rows=None``) or only ``rows`` (indices or a bool mask ``[B]``)."""
        if rows is None:
            self._state, self._warm, self._action, self._fresh = None, None, None, None
            self._held, self._age = None, 0
            return
        if self._fresh is None:
            return
        mask = torch.zeros_like(self._fresh)
        mask[torch.as_tensor(rows, device=mask.device)] = True
        self._fresh = self._fresh | mask

    def _as_batch(self, obs: Any) -> tuple[torch.Tensor, bool, bool]:
        is_numpy = not isinstance(obs, torch.Tensor)
        x = torch.as_tensor(np.asarray(obs) if is_numpy else obs, device=self.device)
        if x.is_floating_point():
            x = x.to(torch.float32)
        if x.dim() == self.obs_ndim:
            return x.unsqueeze(0), False, is_numpy
        if x.dim() == self.obs_ndim + 1:
            return x, True, is_numpy
        raise ValueError(f"obs must have {self.obs_ndim} dims (one env) or {self.obs_ndim + 1} (a batch), "
                         f"got shape {tuple(x.shape)}")

    @torch.no_grad()
    def _belief(self, obs: torch.Tensor) -> State:
        b = obs.shape[0]
        if self._state is None:
            self._fresh = torch.zeros(b, dtype=torch.bool, device=self.device)
            self._warm = self.planner.init(b, device=self.device)
            return self.model.encode(obs)
        if self._fresh.shape[0] != b:
            raise ValueError(f"got a batch of {b} observations after {self._fresh.shape[0]}; call reset() first")
        posterior = self.model.observe(self._state, self._action, obs)
        if self._fresh.any():
            posterior = tree_where(self._fresh, self.model.encode(obs), posterior)
            self._warm = self.planner.reset_rows(self._warm, self._fresh)
            self._fresh = torch.zeros_like(self._fresh)
        return posterior

    def plan(self, obs: Any) -> MPCResult:
        """Update the belief with ``obs``, plan, and advance: returns the step's :class:`MPCResult`.

        The returned action is the one assumed executed at the next call's posterior update.
        """
        return self._plan_batch(self._as_batch(obs)[0])

    def _plan_batch(self, x: torch.Tensor) -> MPCResult:
        must_plan = self._state is None or bool(self._fresh.any()) or self._age >= self.replan_every
        state = self._belief(x)
        self._state = tree_map(lambda t: t.detach(), state)
        if not must_plan:
            return self._hold()
        result = self.planner.plan(self.objective.bind(state), self._warm)
        self._action, self._held, self._age = result.action, result, 1
        self._warm = self._next_warm(result.state)
        return MPCResult(action=result.action, actions=result.actions, predicted_return=result.predicted_return,
                         nonfinite=result.nonfinite, state=self._state, plan=result)

    def _hold(self) -> MPCResult:
        """The next action of the plan made ``age`` steps ago (``replan_every > 1``)."""
        held, j = self._held, self._age
        self._action, self._age = held.actions[:, j], j + 1
        self._warm = self._next_warm(self._warm)
        return MPCResult(action=self._action, actions=held.actions[:, j:], predicted_return=held.predicted_return,
                         nonfinite=torch.zeros_like(held.nonfinite), state=self._state, plan=held, age=j)

    def _next_warm(self, state: Any) -> Any:
        """The warm start one step on: ``state`` shifted, or a fresh start without warm starting."""
        if self.warm_start:
            return self.planner.shift(state)
        return self.planner.init(self._held.action.shape[0], device=self.device)

    def executed(self, action: Any) -> None:
        """Record that ``action [B, A]`` (e.g. the plan's plus exploration noise) was executed instead of the
        planned one: the next posterior update (``model.observe``) reads it."""
        if self._action is None:
            raise RuntimeError("MPC.executed: no step was planned since reset()")
        a = torch.as_tensor(np.asarray(action) if not isinstance(action, torch.Tensor) else action,
                            device=self.device, dtype=self._action.dtype).reshape(self._action.shape)
        self._action = a

    def act(self, obs: Any) -> Any:
        """The action for ``obs``: ``[A]`` for one env, ``[B, A]`` for a batch; NumPy in, NumPy out."""
        x, batched, is_numpy = self._as_batch(obs)
        action = self._plan_batch(x).action
        out = action if batched else action[0]
        return out.cpu().numpy() if is_numpy else out
