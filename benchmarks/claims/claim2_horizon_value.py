"""Claim 2: a short horizon is myopic; a value at the horizon fixes it (issue 16).

    python benchmarks/claims/claim2_horizon_value.py              # full: H in {1,3,5,10,20}, seeds 0 1 2
    python benchmarks/claims/claim2_horizon_value.py --quick      # smoke run (seconds)

Pendulum-v1 from hanging down, 200 steps, closed loop through ``recede.MPC`` with the exact model, the
objective undiscounted, with and without the terminal value ``V(s_H)`` (``MPC(..., terminal_value=V)``):
V is the exact stationary value of ``benchmarks/pendulum_value.py`` (value iteration on a 720×481 grid).
Budgets (benchmarks/README §2's workload B): CEM 1 000 samples × 5 iterations, 100 elites; MPPI
1 000 samples × 1 iteration, temperature 1, noise std 1. The learned-value half (TD-MPC2's Q) is a TODO.
"""

from __future__ import annotations

import numpy as np
from _plot import figure
from _run import PENDULUM_OPTIMUM, episode, parser, publish, start, write
from pendulum_value import pendulum_value

import recede


def planner(name: str, horizon: int, samples: int, seed: int):
    kw = dict(horizon=horizon, samples=samples, action_low=-2.0, action_high=2.0, seed=seed)
    if name == "CEM":
        return recede.CEM(iterations=5, elites=samples // 10, **kw)
    return recede.MPPI(iterations=1, temperature=1.0, noise_std=1.0, **kw)


def main() -> None:
    args = parser(__doc__).parse_args()
    start(args)
    horizons, samples, steps = ([1, 5], 100, 30) if args.quick else ([1, 3, 5, 10, 20], 1000, 200)
    value = pendulum_value(verbose=False)
    runs = {}
    for name in ("CEM", "MPPI"):
        for use_v in (False, True):
            label = f"{name} + V(s_H)" if use_v else name
            rows = [[episode("pendulum", planner(name, h, samples, s), seed=s, steps=steps,
                             terminal_value=value if use_v else False) for h in horizons] for s in args.seeds]
            runs[label] = {"returns": [[r["return"] for r in row] for row in rows],
                           "rollouts_per_step": rows[0][0]["rollouts_per_step"],
                           "wall_s_shared_machine": [[r["wall_s_shared_machine"] for r in row] for row in rows]}
            means = np.mean(runs[label]["returns"], 0)
            print(label, " ".join(f"H{h}: {m:.1f}" for h, m in zip(horizons, means, strict=True)), flush=True)
    budget = (f"Pendulum-v1 from hanging down, {steps} steps, exact model; CEM {samples}×5 it. "
              f"(elites {samples // 10}), MPPI {samples}×1 it. (λ 1, σ 1); seeds {args.seeds}")
    png = write("claim2", args, {
        "task": "Pendulum-v1 from hanging down (theta = pi, thetadot = 0)", "steps": steps, "horizons": horizons,
        "budget": budget, "optimum_from_hanging_down": PENDULUM_OPTIMUM, "runs": runs,
        "value": {k: v for k, v in value.info.items() if k != "history"},
        "todo": ["learned value: TD-MPC2's Q on cartpole-balance or reacher-easy (needs a trained agent)"]})
    series = {k: (horizons, v["returns"]) for k, v in runs.items()}
    figure(png, [{"title": "Pendulum: return vs horizon, with and without V(s_H)", "xlabel": "horizon H",
                  "ylabel": "return (200 steps)", "logx": True, "series": series,
                  "styles": {k: "--" for k in series if "V" in k},
                  "hline": (PENDULUM_OPTIMUM, "optimum −299")}], caption=budget)
    publish(png, args)


if __name__ == "__main__":
    main()
