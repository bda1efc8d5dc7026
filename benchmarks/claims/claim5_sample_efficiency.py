"""Claim 5: CEM needs hundreds to thousands of rollouts per action; iCEM and MPPI spend fewer (issue 16).

    python benchmarks/claims/claim5_sample_efficiency.py --tasks pendulum    # Pendulum, E 30 .. 10 000 (8 min)
    python benchmarks/claims/claim5_sample_efficiency.py --tasks cartpole-swingup --budgets 30 100 300 1000
    python benchmarks/claims/claim5_sample_efficiency.py --report            # redo the analysis and the figure
    python benchmarks/claims/claim5_sample_efficiency.py --quick             # smoke run (seconds)

Return vs model evaluations (rollouts of the horizon) per control step, closed loop through ``recede.MPC``
with the exact model, for a budget ``E ∈ {30, 100, 300, 1000, 3000, 10000}``: RandomShooting ``E`` samples;
CEM ``E/5`` samples × 5 iterations (a tenth elites); iCEM ``E/2.95`` samples × 4 iterations (its population
decays by 1.25 each; 10 elites or fewer); MPPI ``E`` samples × 1 iteration (λ 1, σ a quarter of the range).
The x axis is the *counted* evaluations per step. Tasks: Pendulum-v1 from hanging down (200 steps, H 20) and
the cartpole swing-up (H 50, ``--swingup-steps``, default 200 of its 500 for the budget; its full E sweep to
10 000 would take hours on a 2-core machine, so the recorded run stops at 1 000). Each run of some tasks keeps
the other tasks' results in the JSON. The "evaluations to
reach" a level are interpolated (in log E) on the mean curve; the level is 90 % of the way from the worst
to the best mean return any planner reached on the task (80 % and 95 % are reported too).
"""

from __future__ import annotations

import json
import math

import numpy as np
from _plot import figure
from _run import PENDULUM_OPTIMUM, RESULTS, command, episode, parser, publish, start, write

import recede

NAMES = ["RandomShooting", "CEM", "iCEM", "MPPI"]


def planner(name: str, budget: int, *, horizon: int, bound: float, seed: int):
    kw = dict(horizon=horizon, action_low=-bound, action_high=bound, seed=seed)
    if name == "RandomShooting":
        return recede.RandomShooting(samples=budget, **kw)
    if name == "CEM":
        n = max(budget // 5, 4)
        return recede.CEM(samples=n, iterations=5, elites=max(n // 10, 2), **kw)
    if name == "iCEM":
        n = max(round(budget / 2.95), 8)
        return recede.ICEM(samples=n, elites=min(10, max(n // 5, 2)), **kw)
    return recede.MPPI(samples=budget, **kw)


def evals_to_reach(evals: list[float], means: list[float], level: float) -> float | None:
    """First crossing of ``level`` by the mean curve, interpolated in log(evaluations); None if never."""
    for i, m in enumerate(means):
        if m >= level:
            if i == 0:
                return evals[0]
            f = (level - means[i - 1]) / (m - means[i - 1])
            return math.exp(math.log(evals[i - 1]) + f * (math.log(evals[i]) - math.log(evals[i - 1])))
    return None


FRACTIONS = (0.8, 0.9, 0.95)  # return levels: this share of the way from the worst to the best mean return


def analyse(task: str, res: dict) -> None:
    """Adds the return levels, the evaluations each planner needs to reach them and CEM ÷ iCEM to ``res``."""
    means = {n: np.mean(e["returns"], 0).tolist() for n, e in res["planners"].items()}
    best, worst = max(max(m) for m in means.values()), min(min(m) for m in means.values())
    res["levels"] = {}
    for stale in ("evals_to_reach_level", "cem_over_icem"):  # written by the first version of this script
        res.pop(stale, None)
    for f in FRACTIONS:
        level = worst + f * (best - worst)
        reach = {n: evals_to_reach(res["planners"][n]["rollouts_per_step"], means[n], level) for n in NAMES}
        ratio = reach["CEM"] / reach["iCEM"] if reach["CEM"] and reach["iCEM"] else None
        res["levels"][f"{f:g}"] = {"level": level, "evals_to_reach": reach, "cem_over_icem": ratio}
        print(f"{task}: level {level:.1f} ({f:.0%} of the way from worst to best): evaluations to reach it",
              {n: None if v is None else round(v) for n, v in reach.items()},
              "CEM ÷ iCEM", None if ratio is None else round(ratio, 1), flush=True)
    res["level"] = res["levels"]["0.9"]["level"]


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--tasks", nargs="+", default=["pendulum", "cartpole-swingup"])
    p.add_argument("--swingup-steps", type=int, default=200)
    p.add_argument("--report", action="store_true", help="only redo the analysis and the figure from the JSON")
    p.add_argument("--budgets", type=int, nargs="+", default=[30, 100, 300, 1000, 3000, 10000],
                   help="rollouts per control step")
    args = p.parse_args()
    start(args)
    budgets = [30, 100] if args.quick else args.budgets
    setup = {"pendulum": dict(horizon=20, bound=2.0, steps=20 if args.quick else 200),
             "cartpole-swingup": dict(horizon=10 if args.quick else 50, bound=1.0,
                                      steps=10 if args.quick else args.swingup_steps)}
    old = RESULTS / ("claim5_quick.json" if args.quick else "claim5.json")  # a run of other tasks is kept
    old = json.loads(old.read_text()) if old.exists() else {}
    same_seeds = old.get("seeds") == args.seeds
    results = {t: r for t, r in old.get("tasks", {}).items() if same_seeds and (args.report or t not in args.tasks)}
    for task, res in results.items() if args.report else ():
        analyse(task, res)
    for task in [] if args.report else args.tasks:
        s = setup[task]
        res = results[task] = {"setup": s, "command": command(), "planners": {}}
        for name in NAMES:
            runs = [[episode(task, planner(name, b, horizon=s["horizon"], bound=s["bound"], seed=seed), seed=seed,
                             steps=s["steps"]) for b in budgets] for seed in args.seeds]
            res["planners"][name] = {
                "budget": budgets, "returns": [[r["return"] for r in row] for row in runs],
                "rollouts_per_step": np.mean([[r["rollouts_per_step"] for r in row] for row in runs], 0).tolist(),
                "wall_s_shared_machine": [[r["wall_s_shared_machine"] for r in row] for row in runs]}
            print(task, name, " ".join(f"{b}: {m:.1f}" for b, m in
                                       zip(budgets, np.mean(res["planners"][name]["returns"], 0), strict=True)),
                  flush=True)
        analyse(task, res)
    panels = []
    for task, res in results.items():
        s = res["setup"]
        panel = {"title": f"{task} (H {s['horizon']}, {s['steps']} steps)", "xlabel": "model evaluations per step",
                 "ylabel": "return", "logx": True,
                 "series": {n: (e["rollouts_per_step"], e["returns"]) for n, e in res["planners"].items()}}
        panel["hline"] = (res["level"], f"90 % level {res['level']:.0f}")
        panels.append(panel)
    budgets_of = "; ".join(f"{t} {r['planners']['CEM']['budget']}" for t, r in results.items())
    caption = (f"exact models, closed loop; budgets (rollouts/step) {budgets_of}; CEM 5 it., iCEM 4 decaying, MPPI "
               f"and RS 1; seeds {args.seeds}; Pendulum optimum {PENDULUM_OPTIMUM:g}")
    png = write("claim5", args, {"caption": caption, "tasks": results,
                                 "todo": ["the same on a learned model (PETS ensemble)"]})
    figure(png, panels, caption=caption)
    publish(png, args)


if __name__ == "__main__":
    main()
