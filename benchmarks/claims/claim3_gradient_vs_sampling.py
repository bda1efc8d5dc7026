"""Claim 3: gradient planning falls into local optima that a population escapes (issue 16).

    python benchmarks/claims/claim3_gradient_vs_sampling.py                  # full: all parts, seeds 0 1 2
    python benchmarks/claims/claim3_gradient_vs_sampling.py --parts tdmpc2   # TD-MPC2's latent model (claim 6's runs)
    python benchmarks/claims/claim3_gradient_vs_sampling.py --parts pets     # the PETS part alone (exact kept)
    python benchmarks/claims/claim3_gradient_vs_sampling.py --parts cartpole # the exact cartpole swing-up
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

The ``cartpole`` part repeats 1 and 2 on the exact cartpole swing-up (``recede.models.CartPoleModel``, dm_control's
smooth reward, force ±1): 16 random starts a seed (x ~ U(−0.5, 0.5) at rest, θ ~ U(−π, π), θ̇ ~ U(−1, 1)), 200 steps
(4 s) closed loop, H 50, the same ≈ 400 rollouts per step (Gradient 8 × 49 Adam steps through 50 steps); reward
stops where the cart leaves the track; gradient norms at H ∈ {5, 10, 20, 50, 100}.

The ``pets`` part repeats 1 and 2 through a learned model: the PETS recipe's Pendulum-v1 ensemble after its usual 4
episodes (TS-∞, 5 particles, the known reward; ``_run.trained_pets``). The four planners search it with the same
settings (a rollout is one candidate sequence, run for 5 particles; the gradient is that of the particles' mean
return), the same 16 starts a seed are simulated by the exact Pendulum (the real dynamics), and the gradient
norms are those of the ensemble's H-step return.

The ``tdmpc2`` part repeats 1 and 2 through TD-MPC2's decoder-free latent model: the final model of each of
``claims/_tdmpc2.py``'s runs (shared with claims 2 and 6: ``benchmarks/tdmpc2.py``'s reacher-easy by default, small
preset, 20k env steps). The four planners search its objective (discounted predicted reward over the run's horizon
H 3 plus ``γ^H·Q(z_H, π(z_H))``) with as many rollouts per step each as one iteration of TD-MPC2's own MPPI (512 of its
512 × 6, plus 24 prior samples), which plays the same episodes as a reference at its own, 6× budget. Closed loop on the
real task, ``--tdmpc2-episodes`` noise-free episodes (reset seeds 1 000 000 + i): return, the first plan's
predicted return (the same start states for every planner: which optimiser climbs the objective highest) and ms
per action; gradient norms of the H-step predicted reward from 16 evaluation starts' latents, H ∈ {1, 3, 5, 10,
20}. ``--parts`` runs some parts and keeps the others from the JSON (result layout: ``parts.<name>``, as claims 2
and 6).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import torch
from _run import Counted, parser, stamped, start, trained_pets
from _tdmpc2 import (
    EVAL_SEED,
    QUICK_MAX_STEPS,
    add_arguments,
    episode_count,
    evaluate_episodes,
    run_parts,
    runs,
    tdmpc2_mpc,
)

import recede

PARTS = ("exact", "cartpole", "pets", "tdmpc2")
OWN = "TD-MPC2's own MPPI"  # the reference at its own budget (samples × iterations, plus prior samples)


def planners(budget: int, horizon: int, bound: float, seed: int, dim: int = 1) -> dict:
    kw = dict(horizon=horizon, action_low=[-bound] * dim, action_high=[bound] * dim, seed=seed)
    n = budget // 5
    return {"GradientPlanner": recede.GradientPlanner(samples=8, iterations=budget // 8 - 1, **kw),
            "CEM": recede.CEM(samples=n, iterations=5, elites=max(n // 10, 2), **kw),
            "MPPI": recede.MPPI(samples=budget, temperature=1.0, **kw),
            "GradientRefined(CEM)": recede.GradientRefined(
                recede.CEM(samples=(budget - 11) // 5, iterations=5, elites=max(n // 10, 2), **kw), steps=10)}


NAMES = list(planners(80, 20, 2.0, 0))


def pendulum_starts(seed: int, n: int = 16) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return recede.models.PendulumModel.make_state((torch.rand(n, generator=g) * 2 - 1) * math.pi,
                                                  torch.rand(n, generator=g) * 2 - 1)


def cartpole_starts(seed: int, n: int = 16) -> torch.Tensor:
    """``[n, 4]`` swing-up starts: x ~ U(−0.5, 0.5) at rest, θ ~ U(−π, π), θ̇ ~ U(−1, 1) (θ 0 = upright)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(n, generator=g) - 0.5
    theta = (torch.rand(n, generator=g) * 2 - 1) * math.pi
    theta_dot = torch.rand(n, generator=g) * 2 - 1
    return torch.stack([x, torch.zeros(n), theta, theta_dot], dim=-1)


# the closed-loop problems of the many-starts measurement: exact model, starts, horizon, action bound
PROBLEMS = {"pendulum": dict(model=recede.models.PendulumModel, starts=pendulum_starts, horizon=20, bound=2.0),
            "cartpole-swingup": dict(model=lambda: recede.models.CartPoleModel(task="swingup"),
                                     starts=cartpole_starts, horizon=50, bound=1.0)}


def many_starts(name: str, seed: int, steps: int, budget: int, *, problem: str = "pendulum", model=None,
                particles: int = 1) -> dict:
    """``name`` closed loop from the problem's 16 starts (B 16), its exact model simulating (reward stops at a
    termination); the planner searches ``model`` (default: the exact one) with ``particles`` rollouts per
    candidate."""
    spec = PROBLEMS[problem]
    exact = spec["model"]()
    if model is None:
        model = exact
    elif hasattr(model, "reseed"):
        model.reseed(seed)
    counted = Counted(model)
    horizon = spec["horizon"]
    mpc = recede.MPC(counted.model, planners(budget, horizon, spec["bound"], seed)[name], discount=1.0,
                     terminal_value=False, particles=particles)
    state = spec["starts"](seed)
    total, alive, predicted = torch.zeros(len(state)), torch.ones(len(state), dtype=torch.bool), None
    t0, cpu0 = time.perf_counter(), time.process_time()
    for _ in range(steps):
        result = mpc.plan(exact.observation(state))
        predicted = result.predicted_return if predicted is None else predicted
        nxt = exact.step(state, result.action)
        total = total + exact.reward(state, result.action, nxt) * alive
        if getattr(exact, "terminated", None) is not None:
            alive = alive & ~exact.terminated(nxt)
        state = nxt
    return {"returns": total.tolist(), "first_predicted_return": predicted.tolist(),
            "rollouts_per_step": counted.calls / steps / horizon / len(state) / particles,
            "wall_s_per_step_shared_machine": (time.perf_counter() - t0) / steps,
            "cpu_s": time.process_time() - cpu0}


def gradient_norms(horizons: list[int], seed: int, n: int = 64, *, problem: str = "pendulum", model=None,
                   particles: int = 1) -> dict:
    """Quantiles of ``‖∂R/∂a_0‖`` at ``n`` uniform random sequences (within the action bounds) from each of the
    problem's starts, through ``model`` (default: its exact one; a learned one is given the starts' observations)."""
    spec = PROBLEMS[problem]
    exact, starts = spec["model"](), spec["starts"](seed)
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
        actions = ((torch.rand(len(starts), n, h, 1, generator=g) * 2 - 1) * spec["bound"]).requires_grad_(True)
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


def report(starts: dict, label: str) -> None:
    for n, rs in starts.items():
        print(f"{label} {n:22s} return {np.mean([r['returns'] for r in rs]):8.1f}  predicted (step 0) "
              f"{np.mean([r['first_predicted_return'] for r in rs]):8.1f}  rollouts/step "
              f"{rs[0]['rollouts_per_step']:.0f}", flush=True)


def sizes(args: argparse.Namespace) -> tuple[int, int, list[int]]:
    """``(steps, budget, horizons)`` of the Pendulum parts: closed-loop steps, rollouts per step, gradient-norm H."""
    return (3, 80, [5, 10]) if args.quick else (100, 400, [5, 10, 20, 40, 80])


def exact_part(args: argparse.Namespace) -> dict:
    steps, budget, horizons = sizes(args)
    dims = [2, 4] if args.quick else [2, 5, 10, 20]
    starts = {n: [many_starts(n, s, steps, budget) for s in args.seeds] for n in NAMES}
    report(starts, "exact")
    norms = {s: gradient_norms(horizons, s) for s in args.seeds}
    print("median ‖∂R/∂a_0‖ vs H:", {h: round(norms[args.seeds[0]][h]["median"], 4) for h in horizons}, flush=True)
    toy = {s: dimension_toy(dims, s, budget) for s in args.seeds}
    for n in NAMES:
        print(f"cost ÷ optimum vs d {dims}: {n:22s}", np.round(np.mean([toy[s][n] for s in args.seeds], 0), 3))
    caption = (f"exact models; Pendulum 16 starts × {steps} steps, H 20, ≈{budget} forward rollouts/step "
               f"(Gradient 8×{budget // 8 - 1} Adam steps); point mass H 20, open loop; seeds {args.seeds}")
    return stamped({"budget": caption, "many_starts": starts, "gradient_norm_vs_horizon": norms,
                    "dimension_toy": {"dims": dims, "cost_over_optimum": toy}}, args)


def cartpole_part(args: argparse.Namespace) -> dict:
    """Measurements 1 and 2 on the exact cartpole swing-up: 16 random starts a seed, H 50."""
    steps, budget, horizons = (3, 80, [5, 10]) if args.quick else (200, 400, [5, 10, 20, 50, 100])
    starts = {n: [many_starts(n, s, steps, budget, problem="cartpole-swingup") for s in args.seeds] for n in NAMES}
    report(starts, "cartpole")
    norms = {s: gradient_norms(horizons, s, problem="cartpole-swingup") for s in args.seeds}
    print("cartpole median ‖∂R/∂a_0‖ vs H:", {h: round(norms[args.seeds[0]][h]["median"], 4) for h in horizons},
          flush=True)
    caption = (f"exact cartpole swing-up 16 starts × {steps} steps, H {PROBLEMS['cartpole-swingup']['horizon']}, "
               f"≈{budget} forward rollouts/step, "
               f"seeds {args.seeds}")
    return stamped({"budget": caption, "steps": steps, "horizons": horizons, "many_starts": starts,
                    "gradient_norm_vs_horizon": norms}, args)


def pets_part(args: argparse.Namespace) -> dict:
    steps, budget, horizons = sizes(args)
    starts, norms, records = {n: [] for n in NAMES}, {}, []
    for seed in args.seeds:
        agent, record = trained_pets(seed, args.quick)
        records.append(record)
        particles = agent.config.particles
        for n in NAMES:
            starts[n].append(many_starts(n, seed, steps, budget, model=agent.model, particles=particles))
        norms[seed] = gradient_norms(horizons, seed, model=agent.model, particles=particles)
        agent.close()
    report(starts, "PETS ")
    print("PETS median ‖∂R/∂a_0‖ vs H:", {h: round(norms[args.seeds[0]][h]["median"], 4) for h in horizons},
          flush=True)
    caption = (f"PETS: the recipe's Pendulum ensemble after {records[0]['episodes']} episodes (TS-∞, {particles} "
               f"particles), the same planners and starts, {steps} steps, seeds {args.seeds}")
    return stamped({"budget": caption, "steps": steps, "particles": particles, "horizons": horizons,
                    "many_starts": starts, "gradient_norm_vs_horizon": norms, "models": records}, args)


def latent_gradient_norms(agent, horizons: list[int], seed: int, n: int = 64, starts: int = 16) -> dict:
    """Quantiles of ``‖∂R/∂a_0‖`` of the undiscounted H-step predicted reward (no bootstrap) through TD-MPC2's
    latent model, at ``n`` uniform random sequences from the latents of ``starts`` evaluation start states."""
    env = agent.make_env()
    obs = np.stack([env.reset(seed=EVAL_SEED + i)[0] for i in range(starts)]).astype(np.float32)
    env.close()
    with torch.no_grad():
        z = agent.model.encode(torch.as_tensor(obs, device=agent.device))
    g = torch.Generator().manual_seed(seed)
    out = {}
    for h in horizons:
        objective = recede.Objective(agent.model, horizon=h, discount=1.0, terminal_value=False).bind(z)
        actions = (torch.rand(starts, n, h, agent.action_dim, generator=g) * 2 - 1).requires_grad_(True)
        objective(actions).sum().backward()
        norms = actions.grad[:, :, 0].norm(dim=-1).flatten().numpy()
        out[h] = {q: float(np.quantile(norms, p)) for q, p in (("q10", 0.1), ("median", 0.5), ("q90", 0.9))}
    return out


def tdmpc2_part(args: argparse.Namespace) -> dict:
    """The four planners at equal budgets on each run's final TD-MPC2 model (its reward, γ^H·Q at its horizon),
    closed loop on the real task, beside the agent's own planner at its (larger) budget."""
    from recede.algos import load_agent

    horizons = [1, 3] if args.quick else [1, 3, 5, 10, 20]
    max_steps, count = QUICK_MAX_STEPS if args.quick else None, episode_count(args)
    by_seed = {}
    for seed, run in runs(args).items():
        agent = load_agent(run["run"])
        agent.model.requires_grad_(False)  # the planners differentiate the actions only
        c = agent.config
        budget = c.samples  # each planner's rollouts per step: one iteration of the agent's own MPPI
        own = f"MPPI {c.samples}×{c.iterations} it. + {c.policy_samples} prior samples"
        out = {"run": str(run["run"]), "config": c.to_dict(), "updates": agent.updates, "returns": {},
               "first_predicted_return": {}, "ms_per_action": {}}
        searches = {**planners(budget, c.horizon, 1.0, seed, dim=agent.action_dim), OWN: None}
        for name, search in searches.items():
            mpc, reset_mpc = tdmpc2_mpc(agent, c.horizon, True, search)
            predicted: list[float] = []  # each episode's first plan's predicted return (same starts for all)
            fresh = [False]

            def reset(seed: int, reset_mpc=reset_mpc, fresh=fresh) -> None:
                reset_mpc(seed)
                fresh[0] = True

            def act(obs: np.ndarray, mpc=mpc, predicted=predicted, fresh=fresh) -> np.ndarray:
                result = mpc.plan(obs)
                if fresh[0]:
                    predicted.append(float(result.predicted_return[0]))
                    fresh[0] = False
                return result.action[0].cpu().numpy()

            got = evaluate_episodes(agent, act, reset, count=count, max_steps=max_steps)
            out["returns"][name] = got["returns"]
            out["ms_per_action"][name] = got["ms_per_action"]
            out["first_predicted_return"][name] = float(np.mean(predicted))
            print(f"TD-MPC2 seed {seed} {name:22s} return {np.mean(got['returns']):7.1f}  predicted "
                  f"{np.mean(predicted):7.2f}  {got['ms_per_action']:.0f} ms/action", flush=True)
        out["gradient_norm_vs_horizon"] = latent_gradient_norms(agent, horizons, seed)
        print("TD-MPC2 median ‖∂R/∂a_0‖ vs H:",
              {h: round(v["median"], 4) for h, v in out["gradient_norm_vs_horizon"].items()}, flush=True)
        agent.close()
        by_seed[str(seed)] = out
    settings = {"task": args.tdmpc2_task, "episodes": count, "max_steps": max_steps, "budget": budget,
                "horizons": horizons,
                "planners": f"≈{budget} rollouts/step each (Gradient 8×{budget // 8 - 1} Adam steps), H of the run "
                            f"with γ^H·Q; {OWN}: {own}"}
    return stamped({"settings": settings, "horizons": horizons, "by_seed": by_seed}, args)


def _mean_return_per_seed(many: dict) -> np.ndarray:
    """``[seeds, planners]``: a seed's mean over its starts, per planner of :data:`NAMES`."""
    return np.array([[float(np.mean(r["returns"])) for r in many[n]] for n in NAMES]).T


def panels(parts: dict) -> list[dict]:
    out, per_model = [], {}
    if "exact" in parts:
        per_model["exact model"] = _mean_return_per_seed(parts["exact"]["many_starts"])
    if "pets" in parts:
        per_model["PETS ensemble"] = _mean_return_per_seed(parts["pets"]["many_starts"])
    if per_model:  # one point a seed: the mean over its 16 starts
        out.append({"title": "Pendulum, 16 starts: return at equal budget", "xlabel": "planner",
                    "ylabel": "return (mean over 16 starts)", "xticks": NAMES,
                    "styles": {label: "" for label in per_model},
                    "series": {label: (list(range(len(NAMES))), ys) for label, ys in per_model.items()}})
    if "cartpole" in parts:
        ys = _mean_return_per_seed(parts["cartpole"]["many_starts"])
        out.append({"title": "cartpole swing-up (H 50), 16 starts: return at equal budget", "xlabel": "planner",
                    "ylabel": "return (mean over 16 starts)", "xticks": NAMES, "styles": {"exact model": ""},
                    "series": {"exact model": (list(range(len(NAMES))), ys)}})
    if "tdmpc2" in parts:
        seeds = list(parts["tdmpc2"]["by_seed"].values())
        names = [*NAMES, OWN]
        ys = np.array([[float(np.mean(s["returns"][n])) for n in names] for s in seeds])
        out.append({"title": f"TD-MPC2 {seeds[0]['config']['env']}: return at equal budget", "xlabel": "planner",
                    "ylabel": f"return ({parts['tdmpc2']['settings']['episodes']} episodes)", "xticks": names,
                    "styles": {"latent model": ""}, "series": {"latent model": (list(range(len(names))), ys)}})
    norm_series = {}
    for label, key in (("exact Pendulum", "exact"), ("exact cartpole swing-up", "cartpole"),
                       ("PETS ensemble", "pets")):
        norms = parts.get(key, {}).get("gradient_norm_vs_horizon")
        if norms:
            hs = sorted(int(h) for h in next(iter(norms.values())))
            norm_series[label] = (hs, [[r[str(h)]["median"] if str(h) in r else r[h]["median"] for h in hs]
                                       for r in norms.values()])
    if "tdmpc2" in parts:
        seeds = list(parts["tdmpc2"]["by_seed"].values())
        hs = parts["tdmpc2"]["horizons"]
        norm_series["TD-MPC2 latent model"] = (hs, [[s["gradient_norm_vs_horizon"][str(h)]["median"]
                                                     if str(h) in s["gradient_norm_vs_horizon"]
                                                     else s["gradient_norm_vs_horizon"][h]["median"] for h in hs]
                                                    for s in seeds])
    if norm_series:
        out.append({"title": "‖∂R/∂a_0‖ vs horizon", "xlabel": "horizon H", "ylabel": "median gradient norm",
                    "logx": True, "logy": True, "series": norm_series})
    if "exact" in parts and "dimension_toy" in parts["exact"]:
        dims, toy = parts["exact"]["dimension_toy"]["dims"], parts["exact"]["dimension_toy"]["cost_over_optimum"]
        out.append({"title": "point mass in d dims: cost ÷ optimum", "xlabel": "action dimension d",
                    "ylabel": "cost ÷ optimum", "logy": True, "hline": (1.0, "optimum"),
                    "series": {n: (dims, [t[n] for t in toy.values()]) for n in NAMES}})
    return out


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--parts", nargs="+", choices=PARTS, default=list(PARTS),
                   help="parts to run (default: all); the others are kept from the previous results file")
    add_arguments(p, episodes=5)
    args = p.parse_args()
    start(args)
    run_parts("claim3", args, {"exact": exact_part, "cartpole": cartpole_part, "pets": pets_part,
                               "tdmpc2": tdmpc2_part}, panels)


if __name__ == "__main__":
    main()
