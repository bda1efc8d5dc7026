"""Claim 2: a short horizon is myopic; a value at the horizon fixes it (issue 16).

    python benchmarks/claims/claim2_horizon_value.py                  # both parts, H in {1,3,5,10,20}, seeds 0 1 2
    python benchmarks/claims/claim2_horizon_value.py --parts tdmpc2   # one part (the other's results are kept)
    python benchmarks/claims/claim2_horizon_value.py --quick          # smoke run (seconds)

Return vs planning horizon ``H``, with and without the terminal value ``γ^H·V(s_H)`` in the objective
(``recede.MPC(..., terminal_value=V | True | False)``):

- ``exact``: Pendulum-v1 from hanging down, 200 steps, closed loop through ``recede.MPC`` with the exact model,
  the objective undiscounted; V is the exact stationary value of ``benchmarks/pendulum_value.py`` (value iteration
  on a 720×481 grid). Budgets (benchmarks/README §2's workload B): CEM 1 000 samples × 5 iterations, 100 elites;
  MPPI 1 000 samples × 1 iteration, temperature 1, noise std 1.
- ``tdmpc2``: a learned value, TD-MPC2's ``V(z) = Q(z, π(z))``, on the final model of each of ``claims/_tdmpc2.py``'s
  runs (shared with claim 6: ``benchmarks/tdmpc2.py``'s reacher-easy by default, small preset, 20k env steps;
  trained with H 3): TD-MPC2's planner (``tdmpc2_planner``: MPPI 512 samples × 6 it., 24 from the policy prior,
  the run's std floor and discount) at horizon H, with the Q bootstrap (``terminal_value=True``, the recipe's
  objective) and without it (``False``: discounted predicted reward over H only), ``--tdmpc2-episodes``
  noise-free episodes per point, the same episodes for every point (at H 3 with Q these are the agent's own
  ``evaluate``). Processes of different ``--seeds`` may run side by side (their seeds add up in the result
  file); two that would train the same missing run may not (train with claim 6 first, or one seed each).
"""

from __future__ import annotations

import argparse

import numpy as np
from _run import PENDULUM_OPTIMUM, episode, parser, stamped, start
from _tdmpc2 import QUICK_MAX_STEPS, add_arguments, episode_count, evaluate_episodes, run_parts, runs, tdmpc2_mpc
from pendulum_value import pendulum_value

import recede

HORIZONS = [1, 3, 5, 10, 20]
VALUE = {True: "MPPI + γ^H·Q(s_H) (TD-MPC2's objective)", False: "MPPI, no terminal value"}


def planner(name: str, horizon: int, samples: int, seed: int):
    kw = dict(horizon=horizon, samples=samples, action_low=-2.0, action_high=2.0, seed=seed)
    if name == "CEM":
        return recede.CEM(iterations=5, elites=samples // 10, **kw)
    return recede.MPPI(iterations=1, temperature=1.0, noise_std=1.0, **kw)


def exact_part(args: argparse.Namespace) -> dict:
    horizons, samples, steps = ([1, 5], 100, 30) if args.quick else (HORIZONS, 1000, 200)
    value = pendulum_value(verbose=False)
    runs_ = {}
    for name in ("CEM", "MPPI"):
        for use_v in (False, True):
            label = f"{name} + V(s_H)" if use_v else name
            rows = [[episode("pendulum", planner(name, h, samples, s), seed=s, steps=steps,
                             terminal_value=value if use_v else False) for h in horizons] for s in args.seeds]
            runs_[label] = {"returns": [[r["return"] for r in row] for row in rows],
                            "rollouts_per_step": rows[0][0]["rollouts_per_step"],
                            "wall_s_shared_machine": [[r["wall_s_shared_machine"] for r in row] for row in rows]}
            means = np.mean(runs_[label]["returns"], 0)
            print(label, " ".join(f"H{h}: {m:.1f}" for h, m in zip(horizons, means, strict=True)), flush=True)
    budget = (f"Pendulum-v1 from hanging down, {steps} steps, exact model; CEM {samples}×5 it. "
              f"(elites {samples // 10}), MPPI {samples}×1 it. (λ 1, σ 1); seeds {args.seeds}")
    return stamped({"task": "Pendulum-v1 from hanging down (theta = pi, thetadot = 0)", "steps": steps,
                    "horizons": horizons, "budget": budget, "optimum_from_hanging_down": PENDULUM_OPTIMUM,
                    "runs": runs_, "value": {k: v for k, v in value.info.items() if k != "history"}}, args)


def tdmpc2_part(args: argparse.Namespace) -> dict:
    from recede.algos import load_agent

    horizons = [1, 3] if args.quick else HORIZONS
    max_steps, count = QUICK_MAX_STEPS if args.quick else None, episode_count(args)
    by_seed = {}
    for seed, run in runs(args).items():
        agent = load_agent(run["run"])
        out = {"run": str(run["run"]), "config": agent.config.to_dict(), "updates": agent.updates,
               "std_floor": agent.std_floor(), "returns": {}, "ms_per_action": {}}
        for use_v, label in VALUE.items():
            points = []
            for h in horizons:
                mpc, reset = tdmpc2_mpc(agent, h, use_v)
                points.append(evaluate_episodes(agent, mpc.act, reset, count=count, max_steps=max_steps))
            out["returns"][label] = [p["returns"] for p in points]
            out["ms_per_action"][label] = [p["ms_per_action"] for p in points]
            print(f"TD-MPC2 seed {seed}, {label}: " + "  ".join(
                f"H{h}: {np.mean(p['returns']):.1f}" for h, p in zip(horizons, points, strict=True)), flush=True)
        agent.close()
        by_seed[str(seed)] = out
    settings = {"task": args.tdmpc2_task, "episodes": count, "max_steps": max_steps, "horizons": horizons}
    return stamped({"settings": settings, "horizons": horizons, "by_seed": by_seed}, args)


def panels(parts: dict) -> list[dict]:
    out = []
    if "exact" in parts:
        exact = parts["exact"]
        series = {k: (exact["horizons"], v["returns"]) for k, v in exact["runs"].items()}
        out.append({"title": "Pendulum: return vs horizon, with and without V(s_H)", "xlabel": "horizon H",
                    "ylabel": f"return ({exact['steps']} steps)", "logx": True, "series": series,
                    "styles": {k: "--" for k in series if "V" in k},
                    "hline": (PENDULUM_OPTIMUM, "optimum −299")})
    if "tdmpc2" in parts:
        part = parts["tdmpc2"]
        seeds = list(part["by_seed"].values())
        series = {label: (part["horizons"], [[np.mean(r) for r in s["returns"][label]] for s in seeds])
                  for label in VALUE.values()}
        c = seeds[0]["config"]
        out.append({"title": f"TD-MPC2 {c['env']}: learned Q at the horizon",
                    "xlabel": f"planning horizon H (trained with H {c['horizon']})",
                    "ylabel": f"return ({part['settings']['episodes']} episodes)",
                    "logx": True, "series": series, "styles": {VALUE[True]: "--"}})
    return out


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--parts", nargs="+", choices=("exact", "tdmpc2"), default=["exact", "tdmpc2"])
    add_arguments(p, episodes=5)
    args = p.parse_args()
    start(args)
    run_parts("claim2", args, {"exact": exact_part, "tdmpc2": tdmpc2_part}, panels)

if __name__ == "__main__":
    main()
