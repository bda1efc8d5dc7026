"""What every shooting planner shares: settings, bounds, seeded sampling, results and the warm start.

A shooting planner sees only an objective ``f(actions [B, N, H, A]) -> returns [B, N]`` and its own
warm-start state; it never imports a model. Its life cycle::

    state = planner.init(batch_size=B)       # fresh warm start
    result = planner.plan(f, state)          # PlanResult (frozen)
    state = planner.shift(result.state)      # after executing result.action
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import torch

from recede._shapes import as_bounds

__all__ = ["PlanResult", "GaussianState", "ShootingPlanner", "Objective", "Callback"]

Objective = Callable[[torch.Tensor], torch.Tensor]  # actions [B, N, H, A] -> returns [B, N]
Callback = Callable[[int, dict[str, Any]], None]  # (iteration, diagnostics)


@dataclass(frozen=True)
class GaussianState:
    """A Gaussian over action sequences: ``mean [B, H, A]``, ``std [B, H, A]``."""

    mean: torch.Tensor
    std: torch.Tensor


@dataclass(frozen=True)
class PlanResult:
    """The outcome of one planning step.

    Attributes:
        action: ``[B, A]`` the first action, to execute now.
        actions: ``[B, H, A]`` the whole planned sequence.
        predicted_return: ``[B]`` the objective's value of ``actions`` (for MPPI: the weighted
            mean of the sampled returns, an estimate).
        nonfinite: ``[B]`` how many evaluated rollouts had a non-finite return (mapped to ``-inf``).
        evaluations: candidate sequences evaluated per problem.
        state: the distribution the search ended on (pass it to ``shift`` for the next step).
    """

    action: torch.Tensor
    actions: torch.Tensor
    predicted_return: torch.Tensor
    nonfinite: torch.Tensor
    evaluations: int
    state: Any


def _sequence(name: str, value: float | Sequence[float] | torch.Tensor | None, a: int) -> torch.Tensor | None:
    if value is None:
        return None
    t = torch.as_tensor(value, dtype=torch.float32).reshape(-1)
    if t.numel() not in (1, a):
        raise ValueError(f"{name} must be a scalar or have {a} values (one per action dim), got {t.numel()}")
    if not (torch.isfinite(t).all() and (t > 0).all()):
        raise ValueError(f"{name} must be finite and > 0, got {t.tolist()}")
    return t.expand(a).clone()


class ShootingPlanner:
    """Base of the sampling and gradient planners: settings shared and spelled alike by all of them.

    Args:
        horizon: ``H``, the length of the planned sequence.
        samples: ``N``, candidate sequences evaluated per iteration (and per problem).
        iterations: refinement iterations per planning step.
        action_low: lower bound, a scalar or ``[A]``; every returned action lies inside the bounds.
        action_high: upper bound, a scalar or ``[A]``.
        action_dim: ``A``; needed only when both bounds are scalars and ``A > 1``.
        init_std: the spread a fresh warm start has, scalar or ``[A]``
            (default: a quarter of the bound range).
        seed: seeds the planner's ``torch.Generator``: same seed, same plans.
        callback: optional ``callback(iteration, diagnostics)`` called after each iteration.
    """

    _std_name = "init_std"  # what a subclass's constructor calls ``init_std``, for its error messages
    #: whether :meth:`plan` keeps the objective's ``action_mask`` (dims to hold at zero); one that does not refuses
    #: an objective that has a mask, rather than plan actions the model never acts through
    masks_actions = False

    def __init__(
        self,
        *,
        horizon: int,
        samples: int,
        iterations: int,
        action_low: float | Sequence[float] | torch.Tensor,
        action_high: float | Sequence[float] | torch.Tensor,
        action_dim: int | None = None,
        init_std: float | Sequence[float] | torch.Tensor | None = None,
        seed: int | None = 0,
        callback: Callback | None = None,
    ) -> None:
        for name, v in (("horizon", horizon), ("samples", samples), ("iterations", iterations)):
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        self.horizon, self.samples, self.iterations = horizon, samples, iterations
        self.action_low, self.action_high = as_bounds(action_low, action_high, action_dim)
        self.action_dim = self.action_low.numel()
        std = _sequence(self._std_name, init_std, self.action_dim)
        self.init_std = (self.action_high - self.action_low) / 4 if std is None else std
        self.seed = seed
        self.callback = callback
        self._generators: dict[torch.device, torch.Generator] = {}

    # ------------------------------------------------------------------ randomness
    def generator(self, device: torch.device | str = "cpu") -> torch.Generator:
        """The planner's generator on ``device`` (created from ``seed`` on first use)."""
        device = torch.device(device)
        if device not in self._generators:
            g = torch.Generator(device=device)
            if self.seed is None:
                g.seed()
            else:
                g.manual_seed(self.seed)
            self._generators[device] = g
        return self._generators[device]

    def reseed(self, seed: int | None) -> None:
        """Restart the random stream from ``seed``."""
        self.seed = seed
        self._generators.clear()

    def _randn(self, shape: Sequence[int], like: torch.Tensor) -> torch.Tensor:
        return torch.randn(tuple(shape), generator=self.generator(like.device), device=like.device, dtype=like.dtype)

    # ------------------------------------------------------------------ bounds
    def _bounds(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.action_low.to(like), self.action_high.to(like)

    def clip(self, actions: torch.Tensor) -> torch.Tensor:
        """Clamp ``actions [..., A]`` into the bounds."""
        low, high = self._bounds(actions)
        return torch.clamp(actions, low, high)

    def _gaussian(self, mean: torch.Tensor, std: torch.Tensor, n: int,
                  scales: torch.Tensor | None = None) -> torch.Tensor:
        """``n`` clipped Gaussian sequences per problem around ``mean, std [B, H, A]`` -> ``[B, n, H, A]``;
        with ``scales [n]``, candidate ``i``'s std is multiplied by ``scales[i]``.

        Done in place on the noise (one fused multiply-add, one clamp): at B = 64 problems these
        elementwise passes cost as much as the rollout itself.
        """
        low, high = self._bounds(mean)
        eps = self._randn((mean.shape[0], n, *mean.shape[1:]), mean)
        if scales is not None:
            eps.mul_(scales.to(eps)[None, :, None, None])
        return torch.addcmul(mean[:, None], std[:, None], eps, out=eps).clamp_(low, high)

    def _action_mask(self, objective: Objective, like: torch.Tensor) -> torch.Tensor | None:
        """The objective's action mask as ``[B, 1, A]`` (broadcasts over ``[B, H, A]``; ``[:, None]`` over
        ``[B, N, H, A]``), or ``None``; a masked dim whose bounds exclude 0 raises."""
        mask = getattr(objective, "action_mask", None)
        if mask is None:
            return None
        mask = mask.to(like)
        if mask.shape != (like.shape[0], self.action_dim):
            raise ValueError(f"action_mask must be [B, A] = {(like.shape[0], self.action_dim)}, "
                             f"got {tuple(mask.shape)}")
        low, high = self._bounds(like)
        if bool(((mask == 0) & ((low > 0) | (high < 0))).any()):
            raise ValueError(f"action_mask holds action dims at 0, outside the bounds [{low.tolist()}, "
                             f"{high.tolist()}]")
        return mask[:, None, :]

    def _finite_or(self, actions: torch.Tensor, fallback: torch.Tensor) -> torch.Tensor:
        """Guarantee that no non-finite value reaches an action: replace it with ``fallback``'s."""
        return self.clip(torch.where(torch.isfinite(actions), actions, fallback))

    # ------------------------------------------------------------------ warm start
    def init(self, batch_size: int, *, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Any:
        """A fresh warm start for ``batch_size`` problems: mean at the centre of the bounds."""
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        like = torch.empty((), device=device, dtype=dtype)
        low, high = self._bounds(like)
        shape = (batch_size, self.horizon, self.action_dim)
        mean = ((low + high) / 2).expand(shape).clone()
        return GaussianState(mean=mean, std=self.init_std.to(like).expand(shape).clone())

    def shift(self, state: Any) -> Any:
        """Next step's warm start: the mean moves one step earlier and its last action is repeated;
        the spread starts fresh.

        Repeating (rather than appending the bounds' centre) keeps the shifted plan as good as it was
        where the end of the horizon matters, e.g. against a terminal value with a sharp ridge: on
        Pendulum with an exact value at H = 5, CEM gets -298 this way and -399 with the centre.
        """
        fresh = self.init(state.mean.shape[0], device=state.mean.device, dtype=state.mean.dtype)
        mean = torch.cat([state.mean[:, 1:], state.mean[:, -1:]], dim=1)
        return dataclasses.replace(fresh, mean=mean)

    def reset_rows(self, state: Any, rows: torch.Tensor) -> Any:
        """The warm start with the problems where ``rows [B]`` (bool) is true started afresh."""
        fresh = self.init(rows.shape[0], device=rows.device, dtype=state.mean.dtype)
        m = rows[:, None, None]
        return dataclasses.replace(state, mean=torch.where(m, fresh.mean, state.mean),
                                   std=torch.where(m, fresh.std, state.std))

    def _check(self, objective: Objective, state: Any) -> tuple[int, torch.Tensor]:
        if not callable(objective):
            raise TypeError("objective must be callable actions[B,N,H,A] -> returns[B,N], "
                            f"got {type(objective).__name__}")
        if getattr(objective, "action_mask", None) is not None and not self.masks_actions:
            raise ValueError(f"{type(self).__name__} does not keep an action mask (the objective's model holds some "
                             "action dims at zero, e.g. one task of a multi-task TD-MPC2); plan with MPPI")
        h = getattr(objective, "horizon", self.horizon)
        if h != self.horizon:
            raise ValueError(f"the objective's horizon ({h}) differs from the planner's horizon ({self.horizon})")
        mean = state.mean
        if mean.dim() != 3 or mean.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(f"warm-start mean must have shape [B, {self.horizon}, {self.action_dim}], "
                             f"got {tuple(mean.shape)}")
        return mean.shape[0], mean

    @staticmethod
    def _evaluate(objective: Objective, actions: torch.Tensor) -> torch.Tensor:
        returns = objective(actions)
        if returns.shape != actions.shape[:2]:
            raise ValueError(f"objective must return [B, N] = {tuple(actions.shape[:2])}, got {tuple(returns.shape)}")
        return torch.where(torch.isfinite(returns), returns, torch.full_like(returns, float("-inf")))

    def _notify(self, iteration: int, **info: Any) -> None:
        if self.callback is not None:
            self.callback(iteration, info)


def refit(elites: torch.Tensor, mean: torch.Tensor, std: torch.Tensor, *, momentum: float,
          min_std: float) -> tuple[torch.Tensor, torch.Tensor]:
    """CEM's update: move ``mean, std [B, H, A]`` towards the statistics of ``elites [B, K, H, A]``.

    ``new = momentum·old + (1 − momentum)·elite statistic``; the std is floored at ``min_std``.
    """
    a = momentum
    new_mean = a * mean + (1 - a) * elites.mean(dim=1)
    new_std = (a * std + (1 - a) * elites.std(dim=1, unbiased=False)).clamp_min(min_std)
    return new_mean, new_std


def take(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Gather candidates: ``x [B, N, H, A]``, ``idx [B, K]`` -> ``[B, K, H, A]``."""
    return torch.gather(x, 1, idx[:, :, None, None].expand(-1, -1, *x.shape[2:]))


class BestTracker:
    """Keeps the best sequence seen so far per problem (``[B, H, A]``, return ``[B]``)."""

    def __init__(self, initial: torch.Tensor) -> None:
        self.actions = initial.clone()
        self.returns = initial.new_full(initial.shape[:1], float("-inf"))

    def update(self, candidates: torch.Tensor, returns: torch.Tensor) -> None:
        """``candidates [B, N, H, A]``, ``returns [B, N]``."""
        r, i = returns.max(dim=1)
        better = r > self.returns
        self.actions = torch.where(better[:, None, None], take(candidates, i[:, None])[:, 0], self.actions)
        self.returns = torch.where(better, r, self.returns)
