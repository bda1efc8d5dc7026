"""Cross-entropy method (PlaNet's planner): refit a Gaussian to the elite sequences each iteration."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch

from recede._shapes import check_range
from recede.planners._base import (
    BestTracker,
    Callback,
    GaussianState,
    Objective,
    PlanResult,
    ShootingPlanner,
    refit,
    take,
)
from recede.planners._scale import mixture_scales

__all__ = ["CEM"]


class CEM(ShootingPlanner):
    """CEM over action sequences.

    Samples are drawn from ``N(mean, std)`` and clipped to the bounds (a clipped normal: the spread
    does not narrow at the bounds, which fails swing-up tasks); the ``elites`` best refit the Gaussian.

    Takes :class:`ShootingPlanner`'s settings, and:

    Args:
        elites: ``K``, how many best samples refit the Gaussian.
        momentum: ``α`` in [0, 1): ``new = α·old + (1 − α)·elite statistics`` (0: plain CEM).
        min_std: floor on the std, scalar or ``[A]`` (keeps a little exploration).
        return_best: return the best sequence evaluated (exact predicted return); ``False`` returns
            the final mean, with the mean elite return of the last iteration as predicted return.
        scale_mixture: fraction of the first iteration's samples whose std is scaled down, evenly in log
            from 1 to ``1 / scale_range`` (:func:`~recede.planners._scale.mixture_scales`); 0 (the default)
            draws them all at the warm start's std. With 0.1, a warm-started plan is refined at the scale
            the problem needs rather than the bounds' (a large gain where the actions needed are a small
            fraction of the bounds); it is opt-in because it commits more to the shifted plan, which cost a
            little on Pendulum-v1 (benchmarks/README.md §1d).
        scale_range: the smallest factor of the mixture is ``1 / scale_range``.
    """

    def __init__(
        self,
        *,
        horizon: int,
        samples: int = 500,
        iterations: int = 5,
        elites: int = 50,
        action_low: float | Sequence[float] | torch.Tensor,
        action_high: float | Sequence[float] | torch.Tensor,
        action_dim: int | None = None,
        init_std: float | Sequence[float] | torch.Tensor | None = None,
        momentum: float = 0.0,
        min_std: float = 1e-3,
        return_best: bool = True,
        scale_mixture: float = 0.0,
        scale_range: float = 64.0,
        seed: int | None = 0,
        callback: Callback | None = None,
    ) -> None:
        super().__init__(horizon=horizon, samples=samples, iterations=iterations, action_low=action_low,
                         action_high=action_high, action_dim=action_dim, init_std=init_std, seed=seed,
                         callback=callback)
        if not isinstance(elites, int) or not 1 <= elites <= samples:
            raise ValueError(f"elites must be an int in [1, samples={samples}], got {elites!r}")
        check_range("momentum", momentum, 0.0, 0.999)
        self.elites, self.momentum, self.min_std = elites, float(momentum), float(min_std)
        self.return_best = return_best
        self.scale_mixture, self.scale_range = float(scale_mixture), float(scale_range)
        scales = mixture_scales(samples, scale_mixture, scale_range)
        self._first_draw = self._gaussian if scales is None else functools.partial(self._gaussian, scales=scales)

    @torch.no_grad()
    def plan(self, objective: Objective, state: GaussianState) -> PlanResult:
        """Search: ``objective(actions [B,N,H,A]) -> [B,N]`` from warm start ``state`` (mean/std ``[B,H,A]``)."""
        b, mean = self._check(objective, state)
        std = state.std
        best = BestTracker(self.clip(mean))
        nonfinite = torch.zeros(b, dtype=torch.long, device=mean.device)
        elite_mean_return = None
        for i in range(self.iterations):
            samples = (self._first_draw if i == 0 else self._gaussian)(mean, std, self.samples)
            if i == 0:
                samples[:, 0] = best.actions  # the shifted plan of the last step stays a candidate
            returns = self._evaluate(objective, samples)
            nonfinite += (returns == float("-inf")).sum(dim=1)
            top, idx = returns.topk(self.elites, dim=1)
            elites = take(samples, idx)
            mean, std = refit(elites, mean, std, momentum=self.momentum, min_std=self.min_std)
            best.update(samples, returns)
            elite_mean_return = top.mean(dim=1)
            self._notify(i, returns=returns, mean=mean, std=std, best_return=best.returns)
        if self.return_best:
            actions, predicted = best.actions, best.returns
        else:
            actions, predicted = self.clip(mean), elite_mean_return
        actions = self._finite_or(actions, best.actions)
        return PlanResult(action=actions[:, 0], actions=actions, predicted_return=predicted, nonfinite=nonfinite,
                          evaluations=self.samples * self.iterations, state=GaussianState(mean=mean, std=std))
