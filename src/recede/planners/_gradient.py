"""Gradient planning: Adam on the action sequence through the differentiable objective, and hybrids."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import torch

from recede.planners._base import BestTracker, Callback, GaussianState, Objective, PlanResult, ShootingPlanner
from recede.planners._scale import absolute_or_relative

__all__ = ["GradientPlanner", "GradientRefined", "ascend", "RELATIVE_LR"]

# Adam's default step on actions measured in half-ranges of the bounds (so 0.025 of the half-range per
# step): the absolute lr of 0.05 that was the default before, on Pendulum-v1's torque range [-2, 2].
RELATIVE_LR = 0.025


def ascend(objective: Objective, start: torch.Tensor, *, steps: int, lr: float, low: torch.Tensor,
           high: torch.Tensor, unit: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Projected Adam ascent on ``start [B, N, H, A]``; returns the best sequence per problem seen
    (``[B, H, A]``), its return ``[B]`` and the count of non-finite evaluations ``[B]``.

    Adam runs on ``actions / unit`` (``unit [A]``, default 1): its steps, about ``lr`` per coordinate
    whatever the gradient's scale, are then ``lr · unit`` in action units. Adam is elementwise and each
    row's return depends only on its own actions, so rows stay independent. A non-finite gradient entry
    is zeroed (that candidate stays put).
    """
    unit = torch.ones_like(low) if unit is None else unit.to(low)
    x = (start.detach() / unit).requires_grad_(True)
    x_low, x_high = low / unit, high / unit
    opt = torch.optim.Adam([x], lr=lr)
    best = BestTracker(start[:, 0].detach())
    nonfinite = torch.zeros(start.shape[0], dtype=torch.long, device=start.device)
    for step in range(steps + 1):
        with torch.enable_grad():
            actions = torch.clamp(x * unit, low, high)  # x·unit may round one ulp past a bound; grad 1 inside
            returns = objective(actions)
            finite = torch.isfinite(returns)
            nonfinite += (~finite).sum(dim=1)
            clean = torch.where(finite, returns, torch.zeros_like(returns))
        best.update(actions.detach(), torch.where(finite, returns, torch.full_like(returns, float("-inf"))).detach())
        if step == steps or not returns.requires_grad:
            break  # done, or the return does not depend on the actions (e.g. a constant reward)
        opt.zero_grad(set_to_none=True)
        (-clean.sum()).backward()
        with torch.no_grad():
            x.grad.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)
        opt.step()
        with torch.no_grad():
            x.copy_(torch.maximum(torch.minimum(x, x_high), x_low))
    return best.actions, best.returns, nonfinite


def adam_step(lr: float | None, relative_lr: float | None, low: torch.Tensor,
              high: torch.Tensor) -> tuple[float | None, float | None, float, torch.Tensor]:
    """Resolve ``lr`` (action units) or ``relative_lr`` (half-ranges of the bounds, the default) into
    ``(lr, relative_lr, Adam's lr, unit [A])`` for :func:`ascend`: Adam then steps about
    ``relative_lr · (high − low) / 2`` per coordinate, or ``lr`` when that is given."""
    lr, relative_lr = absolute_or_relative(("lr", lr), ("relative_lr", relative_lr),
                                            default_relative=RELATIVE_LR)
    if lr is not None:
        return lr, None, lr, torch.ones_like(low)
    return None, relative_lr, relative_lr, (high - low) / 2


class GradientPlanner(ShootingPlanner):
    """Plan by gradient ascent on the predicted return (the objective must be differentiable).

    ``samples`` sequences start from the warm-start mean (the first exactly, the others perturbed by
    ``init_std`` noise) and each takes ``iterations`` projected Adam steps; the best sequence evaluated
    on the way is returned.

    Takes :class:`ShootingPlanner`'s settings, and:

    Args:
        lr: Adam's learning rate on the actions themselves (action units); giving it opts out of
            ``relative_lr``.
        relative_lr: Adam's learning rate on actions measured in half-ranges of the bounds (default
            :data:`RELATIVE_LR` = 0.025, used when ``lr`` is not given): each step moves an action by about
            ``relative_lr · (high − low) / 2``, so the search covers the same share of the bounds at any
            scale, per action dimension.
    """

    def __init__(
        self,
        *,
        horizon: int,
        samples: int = 8,
        iterations: int = 50,
        lr: float | None = None,
        relative_lr: float | None = None,
        action_low: float | Sequence[float] | torch.Tensor,
        action_high: float | Sequence[float] | torch.Tensor,
        action_dim: int | None = None,
        init_std: float | Sequence[float] | torch.Tensor | None = None,
        seed: int | None = 0,
        callback: Callback | None = None,
    ) -> None:
        super().__init__(horizon=horizon, samples=samples, iterations=iterations, action_low=action_low,
                         action_high=action_high, action_dim=action_dim, init_std=init_std, seed=seed,
                         callback=callback)
        self.lr, self.relative_lr, self._adam_lr, self._unit = adam_step(lr, relative_lr, self.action_low,
                                                                         self.action_high)

    def plan(self, objective: Objective, state: GaussianState) -> PlanResult:
        """Search: ``objective(actions [B,N,H,A]) -> [B,N]`` (differentiable) from warm start ``state``."""
        b, mean = self._check(objective, state)
        noise = self._randn((b, self.samples, self.horizon, self.action_dim), mean) * state.std[:, None]
        noise[:, 0] = 0.0
        start = self.clip(mean[:, None] + noise)
        low, high = self._bounds(mean)
        actions, returns, nonfinite = ascend(objective, start, steps=self.iterations, lr=self._adam_lr, low=low,
                                             high=high, unit=self._unit)
        actions = self._finite_or(actions, mean)
        self._notify(self.iterations, best_return=returns)
        return PlanResult(action=actions[:, 0], actions=actions, predicted_return=returns, nonfinite=nonfinite,
                          evaluations=self.samples * (self.iterations + 1),
                          state=GaussianState(mean=actions, std=state.std))


class GradientRefined:
    """A hybrid: run ``planner``, then refine its sequence with ``steps`` projected Adam steps (``lr`` in
    action units, or ``relative_lr`` in half-ranges of the planner's bounds, the default: see
    :class:`GradientPlanner`).

    The refined sequence replaces the planner's only where its return is higher than that of the
    planner's sequence (evaluated exactly, as the ascent's first step: a planner's own predicted return
    may be an estimate, as MPPI's is), and becomes the mean of the planner's next warm start. Same
    ``init``/``plan``/``shift`` as any planner.
    """

    def __init__(self, planner: ShootingPlanner, *, steps: int = 10, lr: float | None = None,
                 relative_lr: float | None = None) -> None:
        if not isinstance(planner, ShootingPlanner):
            raise TypeError(f"planner must be a ShootingPlanner, got {type(planner).__name__}")
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}")
        self.planner, self.steps = planner, steps
        self.lr, self.relative_lr, self._adam_lr, self._unit = adam_step(lr, relative_lr, planner.action_low,
                                                                         planner.action_high)
        self.horizon, self.action_dim = planner.horizon, planner.action_dim
        self.action_low, self.action_high = planner.action_low, planner.action_high

    def init(self, batch_size: int, **kwargs: Any) -> Any:
        return self.planner.init(batch_size, **kwargs)

    def shift(self, state: Any) -> Any:
        return self.planner.shift(state)

    def reseed(self, seed: int | None) -> None:
        self.planner.reseed(seed)

    def reset_rows(self, state: Any, rows: torch.Tensor) -> Any:
        return self.planner.reset_rows(state, rows)

    def plan(self, objective: Objective, state: Any) -> PlanResult:
        """Plan with the inner planner, then refine ``actions [B, H, A]`` by gradient ascent."""
        first = self.planner.plan(objective, state)
        low, high = self.planner._bounds(first.actions)
        refined, returns, nonfinite = ascend(objective, first.actions[:, None], steps=self.steps, lr=self._adam_lr,
                                             low=low, high=high, unit=self._unit)
        # the ascent's best includes its start, the planner's sequence, evaluated exactly: it is never worse
        better = torch.isfinite(returns)
        actions = torch.where(better[:, None, None], refined, first.actions)
        actions = self.planner._finite_or(actions, first.actions)
        predicted = torch.where(better, returns, first.predicted_return)
        inner = first.state
        if hasattr(inner, "mean"):
            inner = dataclasses.replace(inner, mean=actions)
        return PlanResult(action=actions[:, 0], actions=actions, predicted_return=predicted,
                          nonfinite=first.nonfinite + nonfinite, evaluations=first.evaluations + self.steps + 1,
                          state=inner)
