"""iCEM (Pinneri et al. 2020): CEM with colored noise, a shrinking population and elites carried over."""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch

from recede._shapes import check_positive, check_range
from recede.planners._base import BestTracker, Callback, Objective, PlanResult, ShootingPlanner, refit, take
from recede.planners._scale import mixture_scales

__all__ = ["ICEM", "ICEMState", "colored_noise"]


def colored_noise(shape: Sequence[int], beta: float, *, generator: torch.Generator | None = None,
                  device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """Unit-variance Gaussian noise with power spectrum ``∝ 1 / f^β`` along the last axis.

    ``shape [..., H]``; ``beta = 0`` is white noise, larger ``beta`` gives smoother (more correlated)
    sequences. Made in the frequency domain, as the ``colorednoise`` package does.
    """
    *lead, h = shape
    f = torch.fft.rfftfreq(h, dtype=torch.float64)
    f[0] = 1.0 / h
    scale = f.pow(-beta / 2.0)
    # The exact variance of every output sample: the DC term (real, magnitude sqrt(2)) and, for even
    # ``h``, the Nyquist term (real, unpaired) count 2·s², every other frequency (paired with its
    # conjugate) 4·s². (The colorednoise package leaves the DC term out, giving a variance of 1.2–1.4.)
    terms = torch.full_like(scale, 4.0)
    terms[0] = 2.0
    if h % 2 == 0 and h > 1:
        terms[-1] = 2.0
    sigma = torch.sqrt((terms * scale**2).sum()) / h
    scale = scale.to(device=device, dtype=dtype)
    k = scale.numel()
    real = torch.randn((*lead, k), generator=generator, device=device, dtype=dtype) * scale
    imag = torch.randn((*lead, k), generator=generator, device=device, dtype=dtype) * scale
    imag[..., 0] = 0.0
    real[..., 0] *= math.sqrt(2.0)
    if h % 2 == 0 and h > 1:
        imag[..., -1] = 0.0
        real[..., -1] *= math.sqrt(2.0)
    return torch.fft.irfft(torch.complex(real, imag), n=h) / float(sigma)


@dataclass(frozen=True)
class ICEMState:
    """iCEM's warm start: the Gaussian ``mean, std [B, H, A]`` and elites kept from the last step ``[B, K', H, A]``."""

    mean: torch.Tensor
    std: torch.Tensor
    elites: torch.Tensor


class ICEM(ShootingPlanner):
    """Improved CEM.

    Takes :class:`ShootingPlanner`'s settings, and:

    Args:
        elites: ``K`` best samples that refit the Gaussian.
        noise_beta: colored-noise exponent ``β`` over time (0: white, 2–4: smooth, as in the paper).
        population_decay: ``γ``: iteration ``i`` draws ``max(samples·γ^-i, 2K)`` samples.
        keep_elites: fraction ``ξ`` of elites carried to the next iteration and (shifted) to the next step.
        momentum: ``α``: ``new = α·old + (1 − α)·elite statistics``.
        min_std: floor on the std.
        scale_mixture: as :class:`~recede.planners.CEM`'s (with ``scale_range``): a fraction of the first
            iteration's samples drawn at stds scaled down to ``1 / scale_range`` (0, the default: none;
            0.1 took iCEM on the ±100 linear-quadratic problem from 2.9× to 1.16× the optimum and
            benchmarks/README §2's Pendulum-v1 H 20 figure from −363.7 to −364.9).
        scale_range: as :class:`~recede.planners.CEM`'s: the smallest factor of the mixture is
            ``1 / scale_range``.

    The shifted mean is evaluated as a candidate in the last iteration; the best sequence evaluated is
    returned (its return is exact).
    """

    def __init__(
        self,
        *,
        horizon: int,
        samples: int = 500,
        iterations: int = 4,
        elites: int = 10,
        action_low: float | Sequence[float] | torch.Tensor,
        action_high: float | Sequence[float] | torch.Tensor,
        action_dim: int | None = None,
        init_std: float | Sequence[float] | torch.Tensor | None = None,
        noise_beta: float = 2.0,
        population_decay: float = 1.25,
        keep_elites: float = 0.3,
        momentum: float = 0.1,
        min_std: float = 1e-3,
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
        check_positive("noise_beta", noise_beta, allow_zero=True)
        if population_decay < 1.0:
            raise ValueError(f"population_decay must be >= 1, got {population_decay!r}")
        check_range("keep_elites", keep_elites, 0.0, 1.0)
        check_range("momentum", momentum, 0.0, 0.999)
        self.elites, self.noise_beta, self.population_decay = elites, float(noise_beta), float(population_decay)
        self.kept = int(round(keep_elites * elites))
        self.momentum, self.min_std = float(momentum), float(min_std)
        self.populations = [max(int(samples * population_decay ** (-i)), 2 * elites, 1) for i in range(iterations)]
        self.populations = [min(p, samples) for p in self.populations]
        self.scale_mixture, self.scale_range = float(scale_mixture), float(scale_range)
        scales = mixture_scales(self.populations[0], scale_mixture, scale_range)
        self._first_noise = self._noise if scales is None else functools.partial(self._scaled_noise, scales=scales)

    def init(self, batch_size: int, *, device: torch.device | str = "cpu",
             dtype: torch.dtype = torch.float32) -> ICEMState:
        g = super().init(batch_size, device=device, dtype=dtype)
        return ICEMState(mean=g.mean, std=g.std, elites=g.mean.new_zeros(batch_size, 0, self.horizon, self.action_dim))

    def shift(self, state: ICEMState) -> ICEMState:
        """Shift mean and kept elites one step, repeating their last action; reset the std."""
        g = super().shift(state)
        elites = torch.cat([state.elites[:, :, 1:], state.elites[:, :, -1:]], dim=2)
        return ICEMState(mean=g.mean, std=g.std, elites=elites)

    def reset_rows(self, state: ICEMState, rows: torch.Tensor) -> ICEMState:
        """Restart rows ``[B]``: their Gaussian is fresh and their kept elites become the bounds' centre."""
        g = super().reset_rows(state, rows)
        centre = self.init(rows.shape[0], device=rows.device, dtype=state.mean.dtype).mean[:, None]
        elites = torch.where(rows[:, None, None, None], centre.expand_as(state.elites), state.elites)
        return ICEMState(mean=g.mean, std=g.std, elites=elites)

    def _noise(self, n: int, b: int, like: torch.Tensor) -> torch.Tensor:
        if self.noise_beta == 0.0:
            return self._randn((b, n, self.horizon, self.action_dim), like)
        e = colored_noise((b, n, self.action_dim, self.horizon), self.noise_beta,
                          generator=self.generator(like.device), device=like.device, dtype=like.dtype)
        return e.transpose(2, 3)

    def _scaled_noise(self, n: int, b: int, like: torch.Tensor, *, scales: torch.Tensor) -> torch.Tensor:
        return self._noise(n, b, like).mul_(scales.to(like)[None, :, None, None])

    @torch.no_grad()
    def plan(self, objective: Objective, state: ICEMState) -> PlanResult:
        """Search: ``objective(actions [B,N,H,A]) -> [B,N]`` from warm start ``state``."""
        b, mean = self._check(objective, state)
        std, carried = state.std, state.elites
        best = BestTracker(self.clip(mean))
        nonfinite = torch.zeros(b, dtype=torch.long, device=mean.device)
        evaluations = 0
        for i, n in enumerate(self.populations):
            noise = (self._first_noise if i == 0 else self._noise)(n, b, mean)
            parts = [self.clip(mean[:, None] + std[:, None] * noise), carried[:, : self.kept]]
            if i == self.iterations - 1:
                parts.append(self.clip(mean)[:, None])
            samples = torch.cat(parts, dim=1)
            returns = self._evaluate(objective, samples)
            evaluations += samples.shape[1]
            nonfinite += (returns == float("-inf")).sum(dim=1)
            _, idx = returns.topk(min(self.elites, samples.shape[1]), dim=1)
            elites = take(samples, idx)
            mean, std = refit(elites, mean, std, momentum=self.momentum, min_std=self.min_std)
            best.update(samples, returns)
            carried = elites
            self._notify(i, returns=returns, mean=mean, std=std, best_return=best.returns)
        actions = self._finite_or(best.actions, state.mean)
        return PlanResult(action=actions[:, 0], actions=actions, predicted_return=best.returns, nonfinite=nonfinite,
                          evaluations=evaluations,
                          state=ICEMState(mean=mean, std=std, elites=carried[:, : self.kept]))
