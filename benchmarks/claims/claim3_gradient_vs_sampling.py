"""Claim 3: gradient planning falls into local optima that a population escapes (issue 16).

    python benchmarks/claims/claim3_gradient_vs_sampling.py                  # full: both parts, seeds 0 1 2
    python benchmarks/claims/claim3_gradient_vs_sampling.py --parts pets     # the PETS part alone (exact kept)
    python benchmarks/claims/claim3_gradient_vs_sampling.py --quick          # smoke run (seconds)

Three measurements with exact models (the ``exact`` part), all through the public API:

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

The ``pets`` part repeats 1 and 2 through a learned model: the PETS recipe's Pendulum-v1 ensemble after its usual 4
episodes (TS-∞, 5 particles, the known reward; ``_run.trained_pets``). The four planners search it with the same
settings (a rollout is one candidate sequence, run for 5 particles; the gradient is that of the particles' mean
return), the same 16 starts a seed are simulated by the exact Pendulum (the real dynamics), and the gradient
norms are those of the ensemble's H-step return. ``--parts`` runs some parts and keeps the others from the JSON.
"""

from __future__ import annotations

import math
import time

import numpy as np
import torch
from _plot import figure
from _run import Counted, add_parts, kept, parser, previous, publish, start, this_run, trained_pets, write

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


def many_starts(name: str, seed: int, steps: int, budget: int, *, model=None, particles: int = 1) -> dict:
    """``name`` closed loop from :func:`pendulum_starts` (B 16), the exact Pendulum simulating; the planner searches
    ``model`` (default: the exact one) with ``particles`` rollouts per candidate."""
    exact = recede.models.PendulumModel()
    if model is None:
        model = exact
    elif hasattr(model, "reseed"):
        model.reseed(seed)
    counted = Counted(model)
    mpc = recede.MPC(counted.model, planners(budget, 20, 2.0, seed)[name], discount=1.0, terminal_value=False,
                     particles=particles)
    state, total, predicted, t0, cpu0 = pendulum_starts(seed), 0.0, None, time.perf_counter(), time.process_time()
    for _ in range(steps):
        result = mpc.plan(exact.observation(state))
        predicted = result.predicted_return if predicted is None else predicted
        nxt = exact.step(state, result.action)
        total = total + exact.reward(state, result.action, nxt)
        state = nxt
    return {"returns": total.tolist(), "first_predicted_return": predicted.tolist(),
            "rollouts_per_step": counted.calls / steps / 20 / 16 / particles,
            "wall_s_per_step_shared_machine": (time.perf_counter() - t0) / steps,
            "cpu_s": time.process_time() - cpu0}


def gradient_norms(horizons: list[int], seed: int, n: int = 64, *, model=None, particles: int = 1) -> dict:
    """Quantiles of ``‖∂R/∂a_0‖`` at ``n`` uniform random sequences from each start, through ``model`` (default:
    the exact Pendulum; a learned one is given the starts' observations)."""
    exact, starts = recede.models.PendulumModel(), pendulum_starts(seed)
    if model is None:
        model = exact
    else:
        starts = model.encode(exact.observation(starts))
        if hasattr(model, "reseed"):
            model.reseed(seed)
    g = torch.Generator().manual_seed(seed)
    out = {}
    for h in horizons:
        objective = recede.Objective(model, horizon=h, discount=1.0, terminal_value=False,
                                     particles=particles).bind(starts)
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


EXACT_KEYS = ("budget", "many_starts", "gradient_norm_vs_horizon", "dimension_toy")


def report(starts: dict, label: str) -> None:
    for n, rs in starts.items():
        print(f"{label} {n:22s} return {np.mean([r['returns'] for r in rs]):8.1f}  predicted (step 0) "
              f"{np.mean([r['first_predicted_return'] for r in rs]):8.1f}  rollouts/step "
              f"{rs[0]['rollouts_per_step']:.0f}", flush=True)


def exact_part(args, steps: int, budget: int, horizons: list[int], names: list[str]) -> dict:
    dims = [2, 4] if args.quick else [2, 5, 10, 20]
    starts = {n: [many_starts(n, s, steps, budget) for s in args.seeds] for n in names}
    report(starts, "exact")
    norms = {s: gradient_norms(horizons, s) for s in args.seeds}
    print("median ‖∂R/∂a_0‖ vs H:", {h: round(norms[args.seeds[0]][h]["median"], 4) for h in horizons}, flush=True)
    toy = {s: dimension_toy(dims, s, budget) for s in args.seeds}
    for n in names:
        print(f"cost ÷ optimum vs d {dims}: {n:22s}", np.round(np.mean([toy[s][n] for s in args.seeds], 0), 3))
    caption = (f"exact models; Pendulum 16 starts × {steps} steps, H 20, ≈{budget} forward rollouts/step "
               f"(Gradient 8×{budget // 8 - 1} Adam steps); point mass H 20, open loop; seeds {args.seeds}")
    return {"budget": caption, "many_starts": starts, "gradient_norm_vs_horizon": norms,
            "dimension_toy": {"dims": dims, "cost_over_optimum": toy}, "exact_run": this_run(args)}


def pets_part(args, steps: int, budget: int, horizons: list[int], names: list[str]) -> dict:
    starts, norms, records = {n: [] for n in names}, {}, []
    for seed in args.seeds:
        agent, record = trained_pets(seed, args.quick)
        records.append(record)
        particles = agent.config.particles
        for n in names:
            starts[n].append(many_starts(n, seed, steps, budget, model=agent.model, particles=particles))
        norms[seed] = gradient_norms(horizons, seed, model=agent.model, particles=particles)
        agent.close()
    report(starts, "PETS ")
    print("PETS median ‖∂R/∂a_0‖ vs H:", {h: round(norms[args.seeds[0]][h]["median"], 4) for h in horizons},
          flush=True)
    return {"steps": steps, "particles": particles, "horizons": horizons, "many_starts": starts,
            "gradient_norm_vs_horizon": norms, "models": records, "run": this_run(args)}


def main() -> None:
    p = parser(__doc__)
    add_parts(p, ("exact", "pets"))
    args = p.parse_args()
    start(args)
    steps, budget = (3, 80) if args.quick else (100, 400)
    horizons = [5, 10] if args.quick else [5, 10, 20, 40, 80]
    names = list(planners(budget, 20, 2.0, 0))
    old = previous("claim3", args)
    data = exact_part(args, steps, budget, horizons, names) if "exact" in args.parts else kept(old, EXACT_KEYS)
    pets = pets_part(args, steps, budget, horizons, names) if "pets" in args.parts else old.get("pets")
    caption = data.get("budget", "")  # the exact part's; the PETS part's is added
    if pets:
        caption += (f"; PETS: the recipe's Pendulum ensemble after {pets['models'][0]['episodes']} episodes (TS-∞, "
                    f"{pets['particles']} particles), the same planners and starts, {pets['steps']} steps, seeds "
                    f"{pets['run']['seeds']}")
    todo = ["the same on TD-MPC2's latent model", "exact cartpole swing-up (H 50) from many starts"]
    if not pets:
        todo.insert(0, "the same on a PETS ensemble: --parts pets")
    png = write("claim3", args, {**data, "caption": caption, **({"pets": pets} if pets else {}), "todo": todo})
    panels, per_model = [], {}
    if "many_starts" in data:
        per_model["exact model"] = data["many_starts"]
    if pets:
        per_model["PETS ensemble"] = pets["many_starts"]
    if per_model:  # one point a seed: the mean over its 16 starts
        panels.append({"title": "Pendulum, 16 starts: return at equal budget", "xlabel": "planner",
                       "ylabel": "return (mean over 16 starts)", "xticks": names,
                       "styles": {label: "" for label in per_model},
                       "series": {label: (list(range(len(names))),
                                          np.array([[float(np.mean(r["returns"])) for r in ms[n]] for n in names]).T)
                                  for label, ms in per_model.items()}})
    norm_series = {}
    for label, part in (("exact Pendulum", data), ("PETS ensemble", pets or {})):
        norms = part.get("gradient_norm_vs_horizon")
        if norms:
            hs = sorted(int(h) for h in next(iter(norms.values())))
            norm_series[label] = (hs, [[r[str(h)]["median"] if str(h) in r else r[h]["median"] for h in hs]
                                       for r in norms.values()])
    if norm_series:
        panels.append({"title": "‖∂R/∂a_0‖ vs horizon", "xlabel": "horizon H", "ylabel": "median gradient norm",
                       "logx": True, "logy": True, "series": norm_series})
    if "dimension_toy" in data:
        dims, toy = data["dimension_toy"]["dims"], data["dimension_toy"]["cost_over_optimum"]
        panels.append({"title": "point mass in d dims: cost ÷ optimum", "xlabel": "action dimension d",
                       "ylabel": "cost ÷ optimum", "logy": True, "hline": (1.0, "optimum"),
                       "series": {n: (dims, [t[n] for t in toy.values()]) for n in names}})
    figure(png, panels, caption=caption)
    publish(png, args)


if __name__ == "__main__":
    main()
