"""The one place where the return of an imagined action sequence is defined.

``Objective(model, horizon=H, ...)`` is built once per model; ``objective.bind(state)`` fixes the start
states and gives the callable every shooting planner optimises::

    f = objective.bind(state)          # state: leading dims [B]
    returns = f(actions)               # actions [B, N, H, A] -> returns [B, N]

The return of one candidate, averaged over ``P`` particles::

    R = sum_t γ^t·alive_t·(r_t − λ·u_t) + γ^H·alive_H·V(s_H)

with ``alive_0 = 1`` and ``alive_{t+1} = alive_t·(1 − d(s_{t+1}))``: the reward of the transition
into a terminal state counts (as in Gymnasium), nothing after it does, and the bootstrap is masked.
A non-finite return becomes ``-inf`` (so it can never be an elite) and planners count it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from recede._shapes import check_positive, check_range, check_rank
from recede._tree import leading_shape, tree_map
from recede.models._protocol import State, WorldModel

__all__ = ["Objective", "BoundObjective", "Trajectory"]


@dataclass(frozen=True)
class Trajectory:
    """An imagined rollout, for plotting and diagnostics.

    Attributes:
        states: the states ``s_0 .. s_H``, each a state with leading dims ``[B, N, P]``.
        rewards: ``[B, N, P, H]`` predicted rewards.
        alive: ``[B, N, P, H + 1]`` probability that the trajectory has not terminated before step t.
        uncertainty: ``[B, N, P, H]`` per-step uncertainty (zeros where the model has none).
        terminal_value: ``[B, N, P]`` V(s_H) (zeros where not used).
        returns: ``[B, N]`` the objective's value of each candidate.
    """

    states: list[State]
    rewards: torch.Tensor
    alive: torch.Tensor
    uncertainty: torch.Tensor
    terminal_value: torch.Tensor
    returns: torch.Tensor


_PRECISIONS = ("float32", "bfloat16")


class Objective:
    """Discounted predicted return of action sequences under a world model.

    Args:
        model: a :class:`~recede.models.WorldModel`.
        horizon: ``H``, the number of imagined steps.
        discount: ``γ`` in [0, 1].
        terminal_value: ``True`` bootstraps with ``model.value`` when the model has one; ``False``
            never bootstraps; a callable ``V(state) -> [...]`` overrides the model's value.
        uncertainty_penalty: ``λ >= 0`` times ``model.uncertainty(s_t, a_t)`` is subtracted per step
            (ignored, with no cost, where the model has no uncertainty).
        particles: ``P``, rollouts per candidate (for stochastic models); returns are averaged.
        compile: fuse the horizon loop with ``torch.compile`` (worth it for small models where Python
            overhead dominates; the first call at each new shape pays the compile time).
        precision: ``"float32"`` (the default) or ``"bfloat16"``: the rollout runs under ``torch.autocast`` in
            bfloat16, so a network model's matrix products use the CPU's AMX / the GPU's tensor cores; the
            return is accumulated and handed back in float32. For learned (network) models; an exact
            oracle's elementwise arithmetic gains nothing from it.
    """

    def __init__(
        self,
        model: WorldModel,
        *,
        horizon: int,
        discount: float = 0.99,
        terminal_value: bool | Callable[[State], torch.Tensor] = True,
        uncertainty_penalty: float = 0.0,
        particles: int = 1,
        compile: bool = False,
        precision: str = "float32",
    ) -> None:
        if precision not in _PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(_PRECISIONS)}, got {precision!r}")
        if not hasattr(model, "step") or not hasattr(model, "reward"):
            raise TypeError("Objective: model must provide step(state, action) and reward(state, action, next)")
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        check_range("discount", discount, 0.0, 1.0)
        check_positive("uncertainty_penalty", uncertainty_penalty, allow_zero=True)
        if not isinstance(particles, int) or particles < 1:
            raise ValueError(f"particles must be an int >= 1, got {particles!r}")
        self.model = model
        self.horizon = horizon
        self.discount = float(discount)
        self.particles = particles
        self.uncertainty_penalty = float(uncertainty_penalty)
        if callable(terminal_value):
            self._value = terminal_value
        elif terminal_value is True:
            self._value = getattr(model, "value", None)
        elif terminal_value is False:
            self._value = None
        else:
            raise TypeError(f"terminal_value must be True, False or a callable, got {terminal_value!r}")
        self._terminated = getattr(model, "terminated", None)
        self._uncertainty = getattr(model, "uncertainty", None) if uncertainty_penalty > 0 else None
        self._action_mask = getattr(model, "action_mask", None)
        rollout = self._rollout_returns if precision == "float32" else self._autocast(self._rollout_returns)
        self._returns = torch.compile(rollout) if compile else rollout
        self.compiled = compile
        self.precision = precision

    @staticmethod
    def _autocast(fn: Callable[[State, torch.Tensor], torch.Tensor]) -> Callable[[State, torch.Tensor], torch.Tensor]:
        """``fn`` run under bfloat16 autocast on the actions' device, its returns cast back to float32."""

        def run(state: State, actions: torch.Tensor) -> torch.Tensor:
            with torch.autocast(device_type=actions.device.type, dtype=torch.bfloat16):
                return fn(state, actions).float()

        return run

    @property
    def has_policy(self) -> bool:
        """Whether the model has a proposal policy (for planners that mix in policy samples)."""
        return getattr(self.model, "policy", None) is not None

    def bind(self, state: State) -> BoundObjective:
        """Fix the start states (leading dims ``[B]``) and return ``f(actions[B,N,H,A]) -> [B,N]``."""
        leading_shape(state)
        return BoundObjective(self, state)

    # ------------------------------------------------------------------ the rollout
    def _expand(self, state: State, n: int) -> State:
        p = self.particles

        def grow(x: torch.Tensor) -> torch.Tensor:
            b = x.shape[0]
            return x.reshape(b, 1, 1, *x.shape[1:]).expand(b, n, p, *x.shape[1:])

        return tree_map(grow, state)

    def _rollout(self, state: State, actions: torch.Tensor, keep_states: bool) -> Trajectory:
        b, n, h, _ = actions.shape
        model, p = self.model, self.particles
        s = self._expand(state, n)
        acts = actions.unsqueeze(2).expand(b, n, p, h, actions.shape[-1])
        alive = actions.new_ones(b, n, p)
        ret = actions.new_zeros(b, n, p)
        gamma_t = 1.0
        rewards, alives, uncs, states = [], [alive], [], [s]
        for t in range(h):
            a = acts[:, :, :, t]
            s_next = model.step(s, a)
            r = model.reward(s, a, s_next)
            gain = r
            if self._uncertainty is not None:
                u = self._uncertainty(s, a)
                gain = r - self.uncertainty_penalty * u
                uncs.append(u)
            if self._terminated is not None:
                # what the model imagines after a termination never reaches the return, not even as NaN
                gain = torch.where(alive > 0, gain, torch.zeros_like(gain))
            if self._terminated is not None:
                ret = ret + gamma_t * alive * gain
                alive = alive * (1.0 - self._terminated(s_next).to(alive.dtype))
            elif t == 0:  # alive stays exactly 1 (and γ^0 = 1): the sum starts at the first gain
                ret = gain.to(actions.dtype).expand(b, n, p)
            else:  # one fused kernel per step: ret + γ^t·gain
                ret = torch.add(ret, gain, alpha=gamma_t)
            gamma_t *= self.discount
            s = s_next
            if keep_states:
                rewards.append(r)
                alives.append(alive)
                states.append(s)
        v = self._value(s) if self._value is not None else ret.new_zeros(())
        if self._value is not None and self._terminated is not None:
            v = torch.where(alive > 0, v, torch.zeros_like(v))
        ret = ret + (gamma_t * alive * v if self._terminated is not None else gamma_t * v)
        returns = ret.mean(dim=2)
        returns = torch.where(torch.isfinite(returns), returns, torch.full_like(returns, float("-inf")))
        if not keep_states:
            return returns  # type: ignore[return-value]
        zeros = ret.new_zeros(b, n, p, h)
        return Trajectory(
            states=states,
            rewards=torch.stack(rewards, dim=-1),
            alive=torch.stack(alives, dim=-1),
            uncertainty=torch.stack(uncs, dim=-1) if uncs else zeros,
            terminal_value=v.expand(b, n, p) if self._value is not None else ret.new_zeros(b, n, p),
            returns=returns,
        )

    def _rollout_returns(self, state: State, actions: torch.Tensor) -> torch.Tensor:
        return self._rollout(state, actions, keep_states=False)  # type: ignore[return-value]

    def returns(self, state: State, actions: torch.Tensor) -> torch.Tensor:
        """``actions [B, N, H, A]`` from start ``state`` (leading ``[B]``) -> returns ``[B, N]``."""
        self._check(state, actions)
        return self._returns(state, actions)

    def rollout(self, state: State, actions: torch.Tensor) -> Trajectory:
        """Like :meth:`returns` but keeps the imagined states, rewards and masks (not compiled)."""
        self._check(state, actions)
        return self._rollout(state, actions, keep_states=True)

    def _check(self, state: State, actions: torch.Tensor) -> None:
        check_rank("actions", actions, 4, "B, N, H, A")
        if actions.shape[2] != self.horizon:
            raise ValueError(f"actions must have horizon H={self.horizon} in dim 2, got shape {tuple(actions.shape)}")
        b = leading_shape(state)[0]
        if actions.shape[0] != b:
            raise ValueError(f"actions has B={actions.shape[0]} rows but the start state has {b}")


class BoundObjective:
    """An :class:`Objective` with its start states fixed: ``f(actions [B,N,H,A]) -> returns [B,N]``.

    This is all a shooting planner sees. ``horizon`` and ``batch_size`` let planners check their settings;
    ``action_mask`` is ``None``, or ``[B, A]`` where the model has that capability: 1 for an action dim in use,
    0 for one to keep at exactly zero in every candidate (the padding of a smaller embodiment).
    """

    def __init__(self, objective: Objective, state: State) -> None:
        self.objective = objective
        self.state = state
        self.horizon = objective.horizon
        self.batch_size = leading_shape(state)[0]
        self.action_mask: torch.Tensor | None = None
        if objective._action_mask is not None:
            mask = objective._action_mask(state)
            if mask.dim() != 2 or mask.shape[0] != self.batch_size:
                raise ValueError(f"model.action_mask(state) must be [B, A] for B={self.batch_size} start states, "
                                 f"got {tuple(mask.shape)}")
            self.action_mask = mask

    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        return self.objective.returns(self.state, actions)

    def rollout(self, actions: torch.Tensor) -> Trajectory:
        """The imagined trajectory of ``actions [B, N, H, A]`` (for plots and diagnostics)."""
        return self.objective.rollout(self.state, actions)

    @property
    def has_policy(self) -> bool:
        return self.objective.has_policy

    def propose(self, count: int, generator: torch.Generator | None = None) -> torch.Tensor:
        """Sequences ``[B, count, H, A]`` from rolling the model's policy prior forward (TD-MPC)."""
        obj = self.objective
        model = obj.model
        if model.policy is None:
            raise ValueError("propose: the model has no policy prior (model.policy is None)")
        s = tree_map(lambda x: x.reshape(x.shape[0], 1, 1, *x.shape[1:]).expand(
            x.shape[0], count, 1, *x.shape[1:]), self.state)
        acts = []
        for t in range(obj.horizon):
            a = model.policy(s, generator)
            acts.append(a)
            if t + 1 < obj.horizon:  # the state after the last action is not needed
                s = model.step(s, a)
        return torch.stack(acts, dim=3)[:, :, 0]

