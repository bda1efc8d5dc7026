"""Model-predictive path integral control (Williams et al.), with TD-MPC's elites and policy samples."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import torch

from recede.planners._base import Callback, GaussianState, Objective, PlanResult, ShootingPlanner, take
from recede.planners._scale import absolute_or_relative

__all__ = ["MPPI", "mppi_weights", "normalized_mppi_weights", "RELATIVE_TEMPERATURE"]

# A unitless temperature that matches the greediness of Williams' λ = 1 on Pendulum-v1's returns (λ / std R
# measured over an episode from hanging down). Opt-in, not the default (benchmarks/README.md §1d).
RELATIVE_TEMPERATURE = 0.1


def _finite_rows(returns: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``returns [B, N]`` with non-finite entries as ``-inf`` (rows with none finite: all 0), and the finite mask."""
    finite = torch.isfinite(returns)
    safe = torch.where(finite, returns, torch.full_like(returns, float("-inf")))
    all_bad = ~finite.any(dim=1, keepdim=True)
    return torch.where(all_bad, torch.zeros_like(safe), safe), finite


def mppi_weights(returns: torch.Tensor, temperature: float) -> torch.Tensor:
    """Path-integral weights ``softmax(returns / temperature)`` over candidates, computed stably
    (Williams et al.'s form: ``temperature`` is ``λ`` in the units of the return).

    ``returns [B, N]`` -> weights ``[B, N]`` summing to 1 per row. The max is subtracted before the
    exponential (so very negative returns never underflow to 0/0 = NaN); ``-inf`` returns get weight 0,
    and a row whose returns are all ``-inf`` gets uniform weights.
    """
    safe, _ = _finite_rows(returns)
    return torch.softmax(safe / temperature, dim=1)


def normalized_mppi_weights(returns: torch.Tensor, temperature: float) -> torch.Tensor:
    """Scale-free path-integral weights ``softmax((R − max R) / (temperature · std R))`` over candidates.

    ``returns [B, N]`` -> weights ``[B, N]`` summing to 1 per row. Dividing by the spread of the row's
    finite returns makes ``temperature`` unitless: the weights do not change when the reward is scaled
    by any positive factor or shifted by a constant (PI²'s normalisation, Theodorou et al. 2010, which
    divides by the range ``max − min``; the standard deviation depends less on the worst candidate).
    ``-inf`` returns get weight 0; a row whose finite returns are all equal, or that has none, gets
    uniform weights over its finite candidates (over all, if none is finite).
    """
    safe, finite = _finite_rows(returns)
    kept = torch.where(finite, returns, torch.zeros_like(returns))
    count = finite.sum(dim=1, keepdim=True).clamp_min(1)
    centred = torch.where(finite, returns - kept.sum(dim=1, keepdim=True) / count, torch.zeros_like(returns))
    spread = (centred.square().sum(dim=1, keepdim=True) / count).sqrt()
    top = safe.max(dim=1, keepdim=True).values
    scale = (temperature * spread).clamp_min(torch.finfo(returns.dtype).tiny)  # all equal: 0 / tiny = 0
    return torch.softmax((safe - top) / scale, dim=1)


class MPPI(ShootingPlanner):
    """MPPI over action sequences: a return-weighted average of Gaussian perturbations of the mean.

    Takes :class:`ShootingPlanner`'s settings, and:

    Args:
        temperature: Williams' ``λ > 0`` in the units of the return (default 1 when ``relative_temperature`` is
            not given): weights ``∝ exp(R / λ)``, lower is greedier (TD-MPC2's ``temperature`` multiplies the
            returns instead: ours is ``1 /`` theirs).
        relative_temperature: ``τ > 0``, unitless, instead of ``temperature``: weights
            ``∝ exp((R − max R) / (τ · std R))`` over each problem's candidates (:func:`normalized_mppi_weights`),
            the same for any positive scale of the reward; :data:`RELATIVE_TEMPERATURE` = 0.1 is Pendulum's
            tuned greediness. For a problem whose return scale is unknown; not the default, because it lost
            the exact cartpole swing-up on some seeds (benchmarks/README.md §1d).
        noise_std: ``σ`` of the perturbations, scalar or ``[A]`` (default: a quarter of the bound range).
            It is the warm start's std; with ``update_std`` the std is refit each iteration.
        elites: weight only the ``K`` best samples (TD-MPC's variant); ``None`` weights all of them.
        update_std: refit the std to the weighted samples each iteration (TD-MPC); else ``σ`` is fixed.
        std_min: lower clamp on the refit std (TD-MPC2: 0.05).
        std_max: upper clamp on the refit std (TD-MPC2: 2).
        policy_samples: how many of the ``samples`` candidates come from rolling the model's policy prior
            (the objective's ``propose``); they are drawn once per step and re-evaluated each iteration.
        execute: what the plan's ``action``/``actions`` are: ``"mean"``, the weighted mean (MPPI), or
            ``"sample"``, one candidate of the last iteration drawn with probability equal to its weight
            (TD-MPC2 acts so). The warm start (``state``) is the weighted mean either way.

    Action masks: where the objective has an ``action_mask [B, A]`` (its model's capability, e.g. one task of a
    multi-task TD-MPC2), every candidate (Gaussian and policy samples), the mean and the std are multiplied by it
    in every iteration, as TD-MPC2's multi-task planner does: a masked dim is exactly 0 in every sample, in the
    plan and in its std (so exploration noise scaled by the std leaves it at 0 too).
    """

    _std_name = "noise_std"
    masks_actions = True

    def __init__(
        self,
        *,
        horizon: int,
        samples: int = 500,
        iterations: int = 1,
        temperature: float | None = None,
        relative_temperature: float | None = None,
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
        self.temperature, self.relative_temperature = absolute_or_relative(
            ("temperature", temperature), ("relative_temperature", relative_temperature), default_absolute=1.0)
        self._weights = (functools.partial(mppi_weights, temperature=self.temperature) if self.temperature is not None
                         else functools.partial(normalized_mppi_weights, temperature=self.relative_temperature))
        if elites is not None and (not isinstance(elites, int) or not 1 <= elites <= samples):
            raise ValueError(f"elites must be None or an int in [1, samples={samples}], got {elites!r}")
        if not isinstance(policy_samples, int) or not 0 <= policy_samples < samples:
            raise ValueError(f"policy_samples must be an int in [0, samples={samples}), got {policy_samples!r}")
        if not 0 < std_min <= std_max:
            raise ValueError(f"need 0 < std_min <= std_max, got std_min={std_min}, std_max={std_max}")
        if execute not in ("mean", "sample"):
            raise ValueError(f"execute must be 'mean' or 'sample', got {execute!r}")
        self.elites, self.update_std = elites, update_std
        self.execute = execute
        self.std_min, self.std_max, self.policy_samples = float(std_min), float(std_max), policy_samples

    @torch.no_grad()
    def plan(self, objective: Objective, state: GaussianState) -> PlanResult:
        """Search: ``objective(actions [B,N,H,A]) -> [B,N]`` from warm start ``state`` (mean/std ``[B,H,A]``)."""
        b, mean = self._check(objective, state)
        std = state.std
        mask = self._action_mask(objective, mean)  # [B, 1, A] or None
        if mask is not None:
            mean, std = mean * mask, std * mask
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
            if mask is not None:
                samples = samples * mask[:, None]
            returns = self._evaluate(objective, samples)
            nonfinite += (returns == float("-inf")).sum(dim=1)
            if self.elites is not None:
                returns, idx = returns.topk(self.elites, dim=1)
                samples = take(samples, idx)
            w = self._weights(returns)
            new_mean = (w[:, :, None, None] * samples).sum(dim=1)
            mean = torch.where(torch.isfinite(new_mean), new_mean, mean)
            if self.update_std:
                var = (w[:, :, None, None] * (samples - mean[:, None]) ** 2).sum(dim=1)
                std = var.sqrt().clamp(self.std_min, self.std_max)
            if mask is not None:
                mean, std = mean * mask, std * mask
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
