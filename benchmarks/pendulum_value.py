"""Value iteration for gymnasium's Pendulum-v1 on a fine (theta, thetadot) grid of the true dynamics.

    python benchmarks/pendulum_value.py            # builds (or loads) the table, prints the estimates

``pendulum_value(...)`` returns a ``PendulumValue``: a torch-callable ``V(state[..., 2 or 3]) -> [...]``
(state ``(theta, thetadot)`` or the observation ``(cos, sin, thetadot)``) that interpolates the table
bilinearly (periodic in theta, clamped in thetadot), for use as a planner's terminal value.

The Bellman backup is ``V_k(s) = max_u [ r(s, u) + gamma * V_{k-1}(f(s, u)) ]`` with gymnasium's reward
``r(s, u) = -(angle_normalize(theta)^2 + 0.1 thetadot^2 + 0.001 u^2)`` (a function of the state before
the step), ``u`` from a discretised torque set (bang-bang included) and ``V_{k-1}(f(s, u))`` read by
bilinear interpolation. The default is undiscounted (gamma = 1): the upright rest state costs nothing
and can be held with u = 0, so the total cost to go from anywhere is finite and ``V_k`` converges; the
converged table is the stationary value used as terminal value. ``V_200(pi, 0)`` (200 backups from
V_0 = 0) is the grid estimate of the optimal 200-step return from hanging down; the return of the
greedy one-step-lookahead policy on the exact (un-gridded) dynamics is reported beside it, as an
achievable return.

The table is cached as ``benchmarks/results/pendulum_value_<grid>.npy`` (with a ``.json`` sidecar).
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

G, M, L, DT, MAX_SPEED, MAX_TORQUE = 10.0, 1.0, 1.0, 0.05, 8.0, 2.0
RESULTS = Path(__file__).resolve().parent / "results"


def _angle_normalize(x: torch.Tensor) -> torch.Tensor:
    return ((x + math.pi) % (2 * math.pi)) - math.pi


def _step(th: torch.Tensor, thdot: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    u = u.clamp(-MAX_TORQUE, MAX_TORQUE)
    newthdot = (thdot + (3 * G / (2 * L) * torch.sin(th) + 3.0 / (M * L**2) * u) * DT).clamp(-MAX_SPEED, MAX_SPEED)
    return th + newthdot * DT, newthdot


def _reward(th: torch.Tensor, thdot: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
    u = u.clamp(-MAX_TORQUE, MAX_TORQUE)
    return -(_angle_normalize(th) ** 2 + 0.1 * thdot**2 + 0.001 * u**2)


@dataclass(frozen=True)
class Grid:
    n_theta: int = 720  # periodic: theta_i = -pi + i * 2 pi / n_theta (even: theta = 0 is a grid point)
    n_thetadot: int = 481  # thetadot_j = -8 + j * 16 / (n_thetadot - 1) (odd: thetadot = 0 is one)
    n_torque: int = 21  # linspace(-2, 2, n_torque)
    gamma: float = 1.0

    @property
    def tag(self) -> str:
        return f"{self.n_theta}x{self.n_thetadot}_u{self.n_torque}_g{self.gamma:g}"

    def axes(self, dtype=torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
        th = -math.pi + torch.arange(self.n_theta, dtype=dtype) * (2 * math.pi / self.n_theta)
        thd = torch.linspace(-MAX_SPEED, MAX_SPEED, self.n_thetadot, dtype=dtype)
        return th, thd


def _corners(grid: Grid, th: torch.Tensor, thd: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Flat table indices [..., 4] and bilinear weights [..., 4] for states (th, thd)."""
    x = (_angle_normalize(th) + math.pi) * (grid.n_theta / (2 * math.pi))
    i0f = torch.floor(x)
    wx = x - i0f
    i0 = i0f.long() % grid.n_theta
    i1 = (i0 + 1) % grid.n_theta
    y = (thd.clamp(-MAX_SPEED, MAX_SPEED) + MAX_SPEED) * ((grid.n_thetadot - 1) / (2 * MAX_SPEED))
    j0 = torch.floor(y).clamp(0, grid.n_thetadot - 2)
    wy = (y - j0).clamp(0.0, 1.0)
    j0 = j0.long()
    j1 = j0 + 1
    n = grid.n_thetadot
    idx = torch.stack([i0 * n + j0, i0 * n + j1, i1 * n + j0, i1 * n + j1], dim=-1)
    w = torch.stack([(1 - wx) * (1 - wy), (1 - wx) * wy, wx * (1 - wy), wx * wy], dim=-1)
    return idx, w


class PendulumValue:
    """``V(state[..., 2 or 3]) -> [...]``: bilinear interpolation of a value table on ``grid``."""

    def __init__(self, table: np.ndarray, grid: Grid, info: dict | None = None):
        self.grid = grid
        self.table = torch.as_tensor(table, dtype=torch.float32).reshape(-1)
        self.info = dict(info or {})

    def __call__(self, state: torch.Tensor) -> torch.Tensor:
        if state.shape[-1] == 3:
            th, thd = torch.atan2(state[..., 1], state[..., 0]), state[..., 2]
        elif state.shape[-1] == 2:
            th, thd = state[..., 0], state[..., 1]
        else:
            raise ValueError(f"state must be [..., 2] (theta, thetadot) or [..., 3] (cos, sin, thetadot), "
                             f"got {tuple(state.shape)}")
        idx, w = _corners(self.grid, th, thd)
        table = self.table.to(state.device)
        return (table[idx] * w.to(table.dtype)).sum(-1).to(state.dtype)


def value_iteration(grid: Grid = Grid(), *, tol: float = 1e-5, max_iter: int = 3000, verbose: bool = True):
    """Returns (table [n_theta, n_thetadot] float64 numpy, info dict)."""
    t0 = time.perf_counter()
    th_ax, thd_ax = grid.axes()
    th, thd = torch.meshgrid(th_ax, thd_ax, indexing="ij")
    th, thd = th.reshape(-1), thd.reshape(-1)
    us = torch.linspace(-MAX_TORQUE, MAX_TORQUE, grid.n_torque, dtype=torch.float64)
    # successors and rewards for every (torque, grid point): [U, P]
    uu = us[:, None].expand(-1, th.numel())
    nth, nthd = _step(th[None].expand_as(uu), thd[None].expand_as(uu), uu)
    rew = _reward(th[None].expand_as(uu), thd[None].expand_as(uu), uu)
    idx, w = _corners(grid, nth, nthd)  # [U, P, 4]
    U, P = uu.shape
    # the backup's interpolation as one sparse [U*P, P] matrix (4 entries a row): Q = rew + gamma * T @ V
    rows = torch.arange(U * P).repeat_interleave(4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        T = torch.sparse_coo_tensor(torch.stack([rows, idx.reshape(-1)]), w.reshape(-1), (U * P, P))
        T = T.coalesce().to_sparse_csr()
    del rows, idx, w, nth, nthd, uu
    V = torch.zeros(P, dtype=torch.float64)
    # V at hanging-down (pi, 0), read by interpolation
    s_idx, s_w = _corners(grid, torch.tensor([math.pi], dtype=torch.float64), torch.tensor([0.0], dtype=torch.float64))
    v200 = None
    history = []
    for k in range(1, max_iter + 1):
        Q = rew + grid.gamma * (T @ V).reshape(U, P)
        Vn = Q.max(0).values
        delta = float((Vn - V).abs().max())
        V = Vn
        v_hang = float((V[s_idx] * s_w).sum())
        if k == 200:
            v200 = v_hang
        if k % 100 == 0:
            history.append((k, v_hang, delta))
            if verbose:
                print(f"  VI iter {k}: V(pi,0) = {v_hang:.2f}, max change {delta:.2e}", flush=True)
        if delta < tol and k >= 200:
            break
    info = dict(grid=grid.tag, n_theta=grid.n_theta, n_thetadot=grid.n_thetadot, n_torque=grid.n_torque,
                gamma=grid.gamma, iterations=k, final_max_change=delta, converged=delta < tol,
                V200_hanging=v200, Vinf_hanging=float((V[s_idx] * s_w).sum()), seconds=time.perf_counter() - t0,
                history=history)
    return V.reshape(grid.n_theta, grid.n_thetadot).numpy(), info


def greedy_return(value: PendulumValue, steps: int = 200, n_torque: int = 201) -> float:
    """Return of the one-step-lookahead policy argmax_u r + gamma V(f(s,u)) on the exact dynamics."""
    us = torch.linspace(-MAX_TORQUE, MAX_TORQUE, n_torque, dtype=torch.float64)
    th, thd = torch.tensor(math.pi, dtype=torch.float64), torch.tensor(0.0, dtype=torch.float64)
    total = 0.0
    for _ in range(steps):
        nth, nthd = _step(th.expand_as(us), thd.expand_as(us), us)
        q = _reward(th.expand_as(us), thd.expand_as(us), us) + value.grid.gamma * value(
            torch.stack([nth, nthd], -1).float()).double()
        u = us[int(q.argmax())]
        total += float(_reward(th, thd, u))
        th, thd = _step(th, thd, u)
    return total


def pendulum_value(grid: Grid = Grid(), *, cache: bool = True, verbose: bool = True) -> PendulumValue:
    """Builds (or loads from benchmarks/results/) the value table and returns the callable V."""
    path = RESULTS / f"pendulum_value_{grid.tag}.npy"
    side = path.with_suffix(".json")
    if cache and path.exists() and side.exists():
        return PendulumValue(np.load(path), grid, json.loads(side.read_text()))
    table, info = value_iteration(grid, verbose=verbose)
    value = PendulumValue(table, grid, info)
    info["greedy_200_step_return"] = greedy_return(value)
    value.info = info
    if cache:
        RESULTS.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + f".tmp{os.getpid()}.npy")
        np.save(tmp, table)
        os.replace(tmp, path)
        tmp = side.with_name(side.name + f".tmp{os.getpid()}")
        tmp.write_text(json.dumps(info, indent=1))
        os.replace(tmp, side)
    return value


if __name__ == "__main__":
    import argparse

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-theta", type=int, default=Grid.n_theta)
    p.add_argument("--n-thetadot", type=int, default=Grid.n_thetadot)
    p.add_argument("--n-torque", type=int, default=Grid.n_torque)
    p.add_argument("--gamma", type=float, default=Grid.gamma)
    p.add_argument("--no-cache", action="store_true")
    a = p.parse_args()
    torch.set_num_threads(2)
    v = pendulum_value(Grid(a.n_theta, a.n_thetadot, a.n_torque, a.gamma), cache=not a.no_cache)
    print(json.dumps({k: v.info[k] for k in v.info if k != "history"}))
