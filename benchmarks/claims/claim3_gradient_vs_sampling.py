"""Claim 3 (exact-model part): gradient planning falls into local optima that a population escapes (issue 16).

    python benchmarks/claims/claim3_gradient_vs_sampling.py            # full: seeds 0 1 2
    python benchmarks/claims/claim3_gradient_vs_sampling.py --quick    # smoke run (seconds)

Three measurements with exact models, all through the public API:

1. **Equal budgets, many starts**: Pendulum-v1 from 16 random start states a seed (θ ~ U(−π, π),
   θ̇ ~ U(−1, 1)), 100 steps closed loop through one batched ``recede.MPC`` (B = 16, the exact model
   simulating itself), H 20, ≈ 400 forward rollouts per step each: ``GradientPlanner`` 8 starts × 50
   evaluations (49 Adam steps), CEM 80 × 5 (8 elites), MPPI 400 × 1 (λ 1), ``GradientRefined(CEM 77 × 5,
   10 steps)``. Return, the first step's predicted return and wall time (shared machine) per step. A gradient
   step is also a backward pass.
2. **Gradient norm vs horizon**: ``‖∂R/∂a_0‖`` of the undiscounted H-step return (``recede.Objective``) on
   the exact Pendulum, at 64 uniform random action sequences from each of the 16 start states, H ∈ {5, 10,
   20, 40, 80}: median and 10–90 % quantiles.
3. **Action dimension 2 → 20**: a point mass in d dimensions (double integrator per axis, dt 0.1, Q = diag(1
   position, 0.1 velocity), R = 0.01, bounds ±5) as ``recede.models.LinearQuadratic``; one open-loop plan
   of H 20 from 16 random starts ``x ~ N(0, 1)`` (velocity 0), CEM / MPPI / GradientPlanner at ≈ 400 rollouts;
   reported: the plan's cost ÷ the exact H-step optimum (Riccati), 1 is optimal.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from _plot import figure
from _run import Counted, parser, publish, start, write

import recede


def planners(budget: int, horizon: int, bound: float, seed: int, dim: int = 1) -> dict:
    kw = dict(horizon=horizon, action_low=[-bound] * dim, action_high=[bound] * dim, seed=seed)
    n = budget // 5
    return {"GradientPlanner": recede.GradientPlanner(samples=8, iterations=budget // 8 - 1, **kw),
            "CEM": recede.CEM(samples=n, iterations=5, elites=max(n // 10, 2), **kw),
            "MPPI": recede.MPPI(samples=budget, temperature=1.0, **kw),
            "GradientRefined(CEM)": recede.GradientRefined(
                recede.CEM(samples=(budget - 11) // 5, iterations=5, elites=max(n // 10, 2), **kw), steps=10)}


def pendulum_starts(seed: int, n: int = 16) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return recede.models.PendulumModel.make_state((torch.rand(n, generator=g) * 2 - 1) * math.pi,
                                                  torch.rand(n, generator=g) * 2 - 1)


def many_starts(name: str, seed: int, steps: int, budget: int) -> dict:
    model = recede.models.PendulumModel()
    counted = Counted(model)
    mpc = recede.MPC(counted.model, planners(budget, 20, 2.0, seed)[name], discount=1.0, terminal_value=False)
    state, total, predicted, t0 = pendulum_starts(seed), 0.0, None, time.perf_counter()
    for _ in range(steps):
        result = mpc.plan(model.observation(state))
        predicted = result.predicted_return if predicted is None else predicted
        nxt = model.step(state, result.action)
        total = total + model.reward(state, result.action, nxt)
        state = nxt
    return {"returns": total.tolist(), "first_predicted_return": predicted.tolist(),
            "rollouts_per_step": counted.calls / steps / 20 / 16,
            "wall_s_per_step_shared_machine": (time.perf_counter() - t0) / steps}


def gradient_norms(horizons: list[int], seed: int, n: int = 64) -> dict:
    model, starts = recede.models.PendulumModel(), pendulum_starts(seed)
    g = torch.Generator().manual_seed(seed)
    out = {}
    for h in horizons:
        objective = recede.Objective(model, horizon=h, discount=1.0, terminal_value=False).bind(starts)
        actions = (torch.rand(16, n, h, 1, generator=g) * 4 - 2).requires_grad_(True)
        objective(actions).sum().backward()
        norms = actions.grad[:, :, 0].norm(dim=-1).flatten().numpy()
        out[h] = {q: float(np.quantile(norms, p)) for q, p in (("q10", 0.1), ("median", 0.5), ("q90", 0.9))}
    return out


def point_mass(d: int, dt: float = 0.1) -> recede.models.LinearQuadratic:
    eye, zero = torch.eye(d), torch.zeros(d, d)
    A = torch.cat([torch.cat([eye, dt * eye], 1), torch.cat([zero, eye], 1)])
    B = torch.cat([0.5 * dt * dt * eye, dt * eye])
    Q = torch.diag(torch.cat([torch.ones(d), 0.1 * torch.ones(d)]))
    return recede.models.LinearQuadratic(A, B, Q, 0.01 * eye)


def dimension_toy(dims: list[int], seed: int, budget: int, horizon: int = 20) -> dict:
    g = torch.Generator().manual_seed(seed)
    out = {}
    for d in dims:
        lq = point_mass(d)
        x0 = torch.cat([torch.randn(16, d, generator=g), torch.zeros(16, d)], 1)
        objective = recede.Objective(lq, horizon=horizon, discount=1.0).bind(x0)
        optimum = lq.optimal_return(x0.double(), horizon).float()
        for name, p in planners(budget, horizon, 5.0, seed, dim=d).items():
            actions = p.plan(objective, p.init(16)).actions
            ratio = objective(actions[:, None])[:, 0] / optimum  # both negative: cost ÷ optimal cost
            out.setdefault(name, []).append(float(ratio.mean()))
    return out


def main() -> None:
    args = parser(__doc__).parse_args()
    start(args)
    steps, budget = (3, 80) if args.quick else (100, 400)
    horizons, dims = ([5, 10], [2, 4]) if args.quick else ([5, 10, 20, 40, 80], [2, 5, 10, 20])
    names = list(planners(budget, 20, 2.0, 0))
    starts = {n: [many_starts(n, s, steps, budget) for s in args.seeds] for n in names}
    for n, rs in starts.items():
        print(f"{n:22s} return {np.mean([r['returns'] for r in rs]):8.1f}  predicted (step 0) "
              f"{np.mean([r['first_predicted_return'] for r in rs]):8.1f}  rollouts/step "
              f"{rs[0]['rollouts_per_step']:.0f}", flush=True)
    norms = {s: gradient_norms(horizons, s) for s in args.seeds}
    print("median ‖∂R/∂a_0‖ vs H:", {h: round(norms[args.seeds[0]][h]["median"], 4) for h in horizons}, flush=True)
    toy = {s: dimension_toy(dims, s, budget) for s in args.seeds}
    for n in names:
        print(f"cost ÷ optimum vs d {dims}: {n:22s}", np.round(np.mean([toy[s][n] for s in args.seeds], 0), 3))
    caption = (f"exact models; Pendulum 16 starts × {steps} steps, H 20, ≈{budget} forward rollouts/step "
               f"(Gradient 8×{budget // 8 - 1} Adam steps); point mass H 20, open loop; seeds {args.seeds}")
    png = write("claim3", args, {
        "budget": caption, "many_starts": starts, "gradient_norm_vs_horizon": norms, "dimension_toy": {
            "dims": dims, "cost_over_optimum": toy}, "todo": ["the same on a PETS ensemble and TD-MPC2's latent model",
                                                             "exact cartpole swing-up (H 50) from many starts"]})
    per_seed = [[float(np.mean(starts[n][i]["returns"])) for i in range(len(args.seeds))] for n in names]
    figure(png, [
        {"title": "Pendulum, 16 starts: return at equal budget", "xlabel": "planner",
         "ylabel": f"return ({steps} steps)",
         "series": {"mean over 16 starts": (list(range(len(names))), np.array(per_seed).T)},
         "xticks": names, "styles": {"mean over 16 starts": ""}},
        {"title": "‖∂R/∂a_0‖ vs horizon (exact Pendulum)", "xlabel": "horizon H", "ylabel": "median gradient norm",
         "logx": True, "logy": True,
         "series": {"median": (horizons, [[norms[s][h]["median"] for h in horizons] for s in args.seeds])}},
        {"title": "point mass in d dims: cost ÷ optimum", "xlabel": "action dimension d", "ylabel": "cost ÷ optimum",
         "logy": True, "series": {n: (dims, [toy[s][n] for s in args.seeds]) for n in names},
         "hline": (1.0, "optimum")}], caption=caption)
    publish(png, args)


if __name__ == "__main__":
    main()
