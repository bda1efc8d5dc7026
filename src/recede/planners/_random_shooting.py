"""Random shooting: uniform sequences inside the bounds, keep the best (the baseline every planner beats)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from recede.planners._base import BestTracker, Callback, GaussianState, Objective, PlanResult, ShootingPlanner

__all__ = ["RandomShooting"]


class RandomShooting(ShootingPlanner):
    """Uniform random sequences inside the bounds; the best evaluated one wins.

    The shifted previous best is always among the candidates, so replanning never forgets a good plan.
    """

    def __init__(
        self,
        *,
        horizon: int,
        samples: int = 1000,
        iterations: int = 1,
        action_low: float | Sequence[float] | torch.Tensor,
        action_high: float | Sequence[float] | torch.Tensor,
        action_dim: int | None = None,
        seed: int | None = 0,
        callback: Callback | None = None,
    ) -> None:
        super().__init__(horizon=horizon, samples=samples, iterations=iterations, action_low=action_low,
                         action_high=action_high, action_dim=action_dim, seed=seed, callback=callback)

    @torch.no_grad()
    def plan(self, objective: Objective, state: GaussianState) -> PlanResult:
        """Search: ``objective(actions [B,N,H,A]) -> [B,N]`` from warm start ``state`` (mean/std ``[B,H,A]``)."""
        b, mean = self._check(objective, state)
        low, high = self._bounds(mean)
        best = BestTracker(self.clip(mean))
        nonfinite = torch.zeros(b, dtype=torch.long, device=mean.device)
        g = self.generator(mean.device)
        for i in range(self.iterations):
            u = torch.rand((b, self.samples, self.horizon, self.action_dim), generator=g, device=mean.device,
                           dtype=mean.dtype)
            samples = low + (high - low) * u
            if i == 0:
                samples[:, 0] = best.actions
            returns = self._evaluate(objective, samples)
            nonfinite += (returns == float("-inf")).sum(dim=1)
            best.update(samples, returns)
            self._notify(i, returns=returns, best_return=best.returns)
        actions = self._finite_or(best.actions, mean)
        return PlanResult(action=actions[:, 0], actions=actions, predicted_return=best.returns, nonfinite=nonfinite,
                          evaluations=self.samples * self.iterations, state=GaussianState(mean=actions, std=state.std))
