"""Model-predictive path integral control (Williams et al.), with TD-MPC's elites and policy samples."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from recede._shapes import check_positive
from recede.planners._base import Callback, GaussianState, Objective, PlanResult, ShootingPlanner, take

__all__ = ["MPPI", "mppi_weights"]


def mppi_weights(returns: torch.Tensor, temperature: float) -> torch.Tensor:
    """Path-integral weights ``softmax(returns / temperature)`` over candidates, computed stably.

    ``returns [B, N]`` -> weights ``[B, N]`` summing to 1 per row. The max is subtracted before the
    exponential (so very negative returns never underflow to 0/0 = NaN); ``-inf`` returns get weight 0,
    and a row whose returns are all ``-inf`` gets uniform weights.
    """
    finite = torch.isfinite(returns)
    safe = torch.where(finite, returns, torch.full_like(returns, float("-inf")))
    all_bad = ~finite.any(dim=1, keepdim=True)
    safe = torch.where(all_bad, torch.zeros_like(safe), safe)
    return torch.softmax(safe / temperature, dim=1)


class MPPI(ShootingPlanner):
    """MPPI over action sequences: a return-weighted average of Gaussian perturbations of the mean.

    Args (beyond :class:`ShootingPlanner`'s):
        temperature: ``λ > 0``; weights ``∝ exp(R / λ)``: lower is greedier. (TD-MPC2's
            ``temperature`` multiplies the returns instead: ours is ``1 /`` theirs.)
        noise_std: ``σ`` of the perturbations, scalar or ``[A]`` (default: a quarter of the bound range).
            It is the warm start's std; with ``update_std`` the std is refit each iteration.
        elites: weight only the ``K`` best samples (TD-MPC's variant); ``None`` weights all of them.
        update_std: refit the std to the weighted samples each iteration (TD-MPC); else ``σ`` is fixed.
        std_min, std_max: clamp on the refit std (TD-MPC2: 0.05 and 2).
        policy_samples: how many of the ``samples`` candidates come from rolling the model's policy prior
            (the objective's ``propose``); they are drawn once per step and re-evaluated each iteration.
        execute: what the plan's ``action``/``actions`` are: ``"mean"``, the weighted mean (MPPI), or
            ``"sample"``, one candidate of the last iteration drawn with probability equal to its weight
            (TD-MPC2 acts so). The warm start (``state``) is the weighted mean either way.
    """

    _std_name = "noise_std"

    def __init__(
        self,
        *,
        horizon: int,
        samples: int = 500,
        iterations: int = 1,
        temperature: float = 1.0,
        noise_std: float | Sequence[float] | torch.Tensor | None = None,
        action_low: float | Sequence[float] | torch.Tensor,
        action_high: float | Sequence[float] | torch.Tensor,
        action_dim: int | None = None,
        elites: int | None = None,
        update_std: bool = False,
        std_min: float = 0.05,
        std_max: float = 2.0,
        policy_samples: int = 0,
        execute: str = "mean",
        seed: int | None = 0,
        callback: Callback | None = None,
    ) -> None:
        super().__init__(horizon=horizon, samples=samples, iterations=iterations, action_low=action_low,
                         action_high=action_high, action_dim=action_dim, init_std=noise_std, seed=seed,
                         callback=callback)
        check_positive("temperature", temperature)
        if elites is not None and (not isinstance(elites, int) or not 1 <= elites <= samples):
            raise ValueError(f"elites must be None or an int in [1, samples={samples}], got {elites!r}")
        if not isinstance(policy_samples, int) or not 0 <= policy_samples < samples:
            raise ValueError(f"policy_samples must be an int in [0, samples={samples}), got {policy_samples!r}")
        if not 0 < std_min <= std_max:
            raise ValueError(f"need 0 < std_min <= std_max, got std_min={std_min}, std_max={std_max}")
        if execute not in ("mean", "sample"):
            raise ValueError(f"execute must be 'mean' or 'sample', got {execute!r}")
        self.temperature, self.elites, self.update_std = float(temperature), elites, update_std
        self.execute = execute
        self.std_min, self.std_max, self.policy_samples = float(std_min), float(std_max), policy_samples

    @torch.no_grad()
    def plan(self, objective: Objective, state: GaussianState) -> PlanResult:
        """Search: ``objective(actions [B,N,H,A]) -> [B,N]`` from warm start ``state`` (mean/std ``[B,H,A]``)."""
        b, mean = self._check(objective, state)
        std = state.std
        fixed = None
        if self.policy_samples:
            propose = getattr(objective, "propose", None)
            if propose is None or not getattr(objective, "has_policy", False):
                raise ValueError("policy_samples > 0 needs an objective whose model has a policy prior")
            fixed = self.clip(propose(self.policy_samples, self.generator(mean.device)))
        n = self.samples - self.policy_samples
        nonfinite = torch.zeros(b, dtype=torch.long, device=mean.device)
        predicted = mean.new_full((b,), float("-inf"))
        for i in range(self.iterations):
            samples = self._gaussian(mean, std, n)
            if fixed is not None:
                samples = torch.cat([fixed, samples], dim=1)
            returns = self._evaluate(objective, samples)
            nonfinite += (returns == float("-inf")).sum(dim=1)
            if self.elites is not None:
                returns, idx = returns.topk(self.elites, dim=1)
                samples = take(samples, idx)
            w = mppi_weights(returns, self.temperature)
            new_mean = (w[:, :, None, None] * samples).sum(dim=1)
            mean = torch.where(torch.isfinite(new_mean), new_mean, mean)
            if self.update_std:
                var = (w[:, :, None, None] * (samples - mean[:, None]) ** 2).sum(dim=1)
                std = var.sqrt().clamp(self.std_min, self.std_max)
            predicted = (w * torch.where(torch.isfinite(returns), returns, torch.zeros_like(returns))).sum(dim=1)
            predicted = torch.where(torch.isfinite(returns).any(dim=1), predicted,
                                    torch.full_like(predicted, float("-inf")))
            self._notify(i, returns=returns, weights=w, mean=mean, std=std)
        chosen = mean
        if self.execute == "sample":
            pick = torch.multinomial(w, 1, generator=self.generator(mean.device))  # [B, 1]
            chosen = take(samples, pick)[:, 0]
        actions = self._finite_or(chosen, state.mean)
        return PlanResult(action=actions[:, 0], actions=actions, predicted_return=predicted, nonfinite=nonfinite,
                          evaluations=self.samples * self.iterations, state=GaussianState(mean=mean, std=std))

    def shift(self, state: GaussianState) -> GaussianState:
        """Shift the mean one step; the std returns to ``noise_std`` (also when it was refit)."""
        return super().shift(state)
