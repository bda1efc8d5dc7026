"""A linear system with quadratic reward, and its exact finite-horizon optimum (discrete Riccati)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from recede.models._protocol import WorldModel

__all__ = ["LinearQuadratic", "RiccatiSolution"]


@dataclass(frozen=True)
class RiccatiSolution:
    """The finite-horizon LQR solution for horizon ``H``.

    Attributes:
        gains: ``[H, A, S]``; the optimal action at step ``t`` is ``u_t = -gains[t] @ x_t``.
        cost_to_go: ``[H + 1, S, S]``; the optimal cost from ``x`` with ``H - t`` steps left is
            ``x' cost_to_go[t] x`` (``cost_to_go[H] = Qf``, or zeros without a terminal cost).
    """

    gains: torch.Tensor
    cost_to_go: torch.Tensor


def _matrix(name: str, m: torch.Tensor | list, rows: int | None, cols: int | None) -> torch.Tensor:
    m = torch.as_tensor(m, dtype=torch.float64)
    if m.dim() != 2:
        raise ValueError(f"LinearQuadratic: {name} must be a matrix, got shape {tuple(m.shape)}")
    if (rows is not None and m.shape[0] != rows) or (cols is not None and m.shape[1] != cols):
        raise ValueError(f"LinearQuadratic: {name} must have shape [{rows}, {cols}], got {tuple(m.shape)}")
    if not torch.isfinite(m).all():
        raise ValueError(f"LinearQuadratic: {name} must be finite")
    return m


def _check_psd(name: str, m: torch.Tensor, *, strict: bool) -> None:
    if not torch.allclose(m, m.T, atol=1e-10, rtol=1e-8):
        raise ValueError(f"LinearQuadratic: {name} must be symmetric")
    low = torch.linalg.eigvalsh(m).min().item()
    if (strict and low <= 0) or (not strict and low < -1e-10):
        kind = "positive definite" if strict else "positive semi-definite"
        raise ValueError(f"LinearQuadratic: {name} must be {kind} (smallest eigenvalue {low:.3g})")


class LinearQuadratic(WorldModel):
    """``x' = A x + B u`` with reward ``-(x^T Q x + u^T R u)`` and, given ``Qf``, value ``-x^T Qf x``.

    The reward of a step is paid on the state *before* it, so the ``H``-step return plus the terminal
    value is minus the classic LQR cost ``sum_{t<H} (x_t^T Q x_t + u_t^T R u_t) + x_H^T Qf x_H``, whose
    exact maximum :meth:`optimal_return` gives (discount 1). Actions are unbounded.

    Shapes: state ``[..., S]``, action ``[..., A]``; leading dims broadcast. Computations run in the
    dtype of the state (the matrices, float64 buffers, are cast to it); the Riccati recursion runs in
    float64.

    Args:
        A: ``[S, S]`` dynamics.
        B: ``[S, A]`` input matrix.
        Q: ``[S, S]`` symmetric positive semi-definite state cost.
        R: ``[A, A]`` symmetric positive definite action cost.
        Qf: optional ``[S, S]`` symmetric PSD terminal cost; when given the model has ``value``.
    """

    def __init__(
        self,
        A: torch.Tensor | list,
        B: torch.Tensor | list,
        Q: torch.Tensor | list,
        R: torch.Tensor | list,
        Qf: torch.Tensor | list | None = None,
    ) -> None:
        super().__init__()
        A = _matrix("A", A, None, None)
        s = A.shape[0]
        if A.shape[1] != s:
            raise ValueError(f"LinearQuadratic: A must be square, got {tuple(A.shape)}")
        B = _matrix("B", B, s, None)
        a = B.shape[1]
        Q = _matrix("Q", Q, s, s)
        R = _matrix("R", R, a, a)
        _check_psd("Q", Q, strict=False)
        _check_psd("R", R, strict=True)
        if Qf is not None:
            Qf = _matrix("Qf", Qf, s, s)
            _check_psd("Qf", Qf, strict=False)
        self.state_dim, self.action_dim = s, a
        # float64 buffers, cast to the state's dtype per call: a float64 rollout then reproduces the
        # Riccati answer to round-off, and a float32 one costs a cast of a few tiny matrices.
        self.register_buffer("A", A)
        self.register_buffer("B", B)
        self.register_buffer("Q", Q)
        self.register_buffer("R", R)
        self.register_buffer("Qf", Qf)
        if Qf is not None:
            object.__setattr__(self, "value", self._value)

    @classmethod
    def double_integrator(
        cls, *, dt: float = 0.1, q: float = 1.0, r: float = 0.1, qf: float | None = None
    ) -> LinearQuadratic:
        """A point mass on a line: state ``(position, velocity)``, action a force (``S = 2``, ``A = 1``).

        ``A = [[1, dt], [0, 1]]``, ``B = [[dt^2 / 2], [dt]]``, ``Q = q I``, ``R = r I`` and, if ``qf`` is
        given, ``Qf = qf I``.
        """
        A = [[1.0, dt], [0.0, 1.0]]
        B = [[0.5 * dt * dt], [dt]]
        eye = torch.eye(2, dtype=torch.float64)
        return cls(A, B, q * eye, [[r]], None if qf is None else qf * eye)

    def extra_repr(self) -> str:
        has_value = self.Qf is not None
        return f"state_dim={self.state_dim}, action_dim={self.action_dim}, terminal_value={has_value}"

    def _check(self, state: torch.Tensor, action: torch.Tensor | None = None) -> None:
        if not isinstance(state, torch.Tensor) or state.dim() < 1 or state.shape[-1] != self.state_dim:
            got = tuple(state.shape) if isinstance(state, torch.Tensor) else type(state).__name__
            raise ValueError(f"LinearQuadratic: state must have shape [..., {self.state_dim}], got {got}")
        if action is not None and (
            not isinstance(action, torch.Tensor) or action.dim() < 1 or action.shape[-1] != self.action_dim
        ):
            got = tuple(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__
            raise ValueError(f"LinearQuadratic: action must have shape [..., {self.action_dim}], got {got}")

    @staticmethod
    def _quad(x: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
        return ((x @ M.to(x.dtype)) * x).sum(-1)

    def step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``state [..., S]``, ``action [..., A]`` -> ``A x + B u`` ``[..., S]``."""
        self._check(state, action)
        dt = state.dtype
        return state @ self.A.to(dt).T + action.to(dt) @ self.B.to(dt).T

    def reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """``-(x^T Q x + u^T R u)`` ``[...]`` of the state before the step and the action."""
        self._check(state, action)
        return -(self._quad(state, self.Q) + self._quad(action.to(state.dtype), self.R))

    def _value(self, state: torch.Tensor) -> torch.Tensor:
        """Terminal value ``-x^T Qf x`` ``[...]`` of ``state [..., S]``."""
        self._check(state)
        return -self._quad(state, self.Qf)

    def riccati(self, horizon: int, *, dtype: torch.dtype | None = None) -> RiccatiSolution:
        """The finite-horizon discrete Riccati recursion (in float64; returned in ``dtype``, default float64).

        ``P_H = Qf``; ``K_t = (R + B^T P_{t+1} B)^{-1} B^T P_{t+1} A``; ``P_t = Q + A^T P_{t+1} (A - B K_t)``.
        """
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        A, B, Q, R = (m.double() for m in (self.A, self.B, self.Q, self.R))
        P = torch.zeros_like(Q) if self.Qf is None else self.Qf.double()
        gains, costs = [], [P]
        for _ in range(horizon):
            K = torch.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
            P = Q + A.T @ P @ (A - B @ K)
            P = 0.5 * (P + P.T)
            gains.append(K)
            costs.append(P)
        dtype = torch.float64 if dtype is None else dtype
        return RiccatiSolution(
            gains=torch.stack(gains[::-1]).to(dtype), cost_to_go=torch.stack(costs[::-1]).to(dtype)
        )

    def optimal_return(self, x0: torch.Tensor, horizon: int) -> torch.Tensor:
        """The exact maximum over action sequences of the ``horizon``-step return plus value, ``[...]``.

        Equals ``-x0^T P_0 x0`` for ``x0 [..., S]``; computed in ``x0``'s dtype.
        """
        self._check(x0)
        P0 = self.riccati(horizon).cost_to_go[0]
        return -self._quad(x0, P0)

    def optimal_actions(self, x0: torch.Tensor, horizon: int) -> torch.Tensor:
        """The optimal open-loop action sequence ``[..., H, A]`` from ``x0 [..., S]`` (``u_t = -K_t x_t``)."""
        self._check(x0)
        gains = self.riccati(horizon).gains.to(x0.dtype)
        x, actions = x0, []
        for t in range(horizon):
            u = -(x @ gains[t].T)
            actions.append(u)
            x = self.step(x, u)
        return torch.stack(actions, dim=-2)
