"""Gradient planning: Adam on the action sequence through the differentiable objective, and hybrids."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import torch

from recede._shapes import check_positive
from recede.planners._base import BestTracker, Callback, GaussianState, Objective, PlanResult, ShootingPlanner

__all__ = ["GradientPlanner", "GradientRefined", "ascend"]


def ascend(objective: Objective, start: torch.Tensor, *, steps: int, lr: float, low: torch.Tensor,
           high: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Projected Adam ascent on ``start [B, N, H, A]``; returns the best sequence per problem seen
    (``[B, H, A]``), its return ``[B]`` and the count of non-finite evaluations ``[B]``.

    Adam is elementwise and each row's return depends only on its own actions, so rows stay
    independent. A non-finite gradient entry is zeroed (that candidate stays put).
    """
    x = start.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=lr)
    best = BestTracker(start[:, 0].detach())
    nonfinite = torch.zeros(start.shape[0], dtype=torch.long, device=start.device)
    for step in range(steps + 1):
        with torch.enable_grad():
            returns = objective(x)
            finite = torch.isfinite(returns)
            nonfinite += (~finite).sum(dim=1)
            clean = torch.where(finite, returns, torch.zeros_like(returns))
        best.update(x.detach(), torch.where(finite, returns, torch.full_like(returns, float("-inf"))).detach())
        if step == steps or not returns.requires_grad:
            break  # done, or the return does not depend on the actions (e.g. a constant reward)
        opt.zero_grad(set_to_none=True)
        (-clean.sum()).backward()
        with torch.no_grad():
            x.grad.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)
        opt.step()
        with torch.no_grad():
            x.copy_(torch.maximum(torch.minimum(x, high), low))
    return best.actions, best.returns, nonfinite


class GradientPlanner(ShootingPlanner):
    """Plan by gradient ascent on the predicted return (the objective must be differentiable).

    ``samples`` sequences start from the warm-start mean (the first exactly, the others perturbed by
    ``init_std`` noise) and each takes ``iterations`` projected Adam steps with learning rate ``lr``;
    the best sequence evaluated on the way is returned.
    """

    def __init__(
        self,
        *,
        horizon: int,
        samples: int = 8,
        iterations: int = 50,
        lr: float = 0.05,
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
        check_positive("lr", lr)
        self.lr = float(lr)

    def plan(self, objective: Objective, state: GaussianState) -> PlanResult:
        """Search: ``objective(actions [B,N,H,A]) -> [B,N]`` (differentiable) from warm start ``state``."""
        b, mean = self._check(objective, state)
        noise = self._randn((b, self.samples, self.horizon, self.action_dim), mean) * state.std[:, None]
        noise[:, 0] = 0.0
        start = self.clip(mean[:, None] + noise)
        low, high = self._bounds(mean)
        actions, returns, nonfinite = ascend(objective, start, steps=self.iterations, lr=self.lr, low=low, high=high)
        actions = self._finite_or(actions, mean)
        self._notify(self.iterations, best_return=returns)
        return PlanResult(action=actions[:, 0], actions=actions, predicted_return=returns, nonfinite=nonfinite,
                          evaluations=self.samples * (self.iterations + 1),
                          state=GaussianState(mean=actions, std=state.std))


class GradientRefined:
    """A hybrid: run ``planner``, then refine its sequence with ``steps`` projected Adam steps.

    The refined sequence replaces the planner's only where its return is higher than that of the
    planner's sequence (evaluated exactly, as the ascent's first step: a planner's own predicted return
    may be an estimate, as MPPI's is), and becomes the mean of the planner's next warm start. Same
    ``init``/``plan``/``shift`` as any planner.
    """

    def __init__(self, planner: ShootingPlanner, *, steps: int = 10, lr: float = 0.05) -> None:
        if not isinstance(planner, ShootingPlanner):
            raise TypeError(f"planner must be a ShootingPlanner, got {type(planner).__name__}")
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}")
        check_positive("lr", lr)
        self.planner, self.steps, self.lr = planner, steps, float(lr)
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
        refined, returns, nonfinite = ascend(objective, first.actions[:, None], steps=self.steps, lr=self.lr,
                                             low=low, high=high)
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
