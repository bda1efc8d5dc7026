"""Claim 5: CEM needs hundreds to thousands of rollouts per action; iCEM and MPPI spend fewer (issue 16).

    python benchmarks/claims/claim5_sample_efficiency.py --parts exact --tasks pendulum    # E 30 .. 10 000 (8 min)
    python benchmarks/claims/claim5_sample_efficiency.py --parts exact --tasks cartpole-swingup \
        --budgets 30 100 300 1000
    python benchmarks/claims/claim5_sample_efficiency.py --parts pets       # PETS ensemble, Pendulum (the rest kept)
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

The ``pets`` part is the same on Pendulum-v1 (``--pets-budgets``, default E 30 … 3 000) through a learned model:
the PETS recipe's ensemble after its usual 4 episodes (1 random + 3 of PETS; 5 members of 3 × 128, TS-∞, 5
particles, the known reward; ``_run.trained_pets``), real env return. An evaluation is one candidate sequence's
rollout of the horizon; through the ensemble each is run for 5 particles (5 × the network rows), as PETS does.
``--parts`` runs some parts and keeps the others from the previous JSON.
"""

from __future__ import annotations

import math

import numpy as np
from _plot import figure
from _run import PENDULUM_OPTIMUM, add_parts, episode, parser, previous, publish, start, this_run, trained_pets, write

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


def sweep(task: str, s: dict, budgets: list[int], seeds: list[int], *, models: dict | None = None,
          particles: int = 1) -> dict:
    """Every planner at every budget and seed, closed loop on ``task`` (``models``: seed -> the model to plan
    through, else the exact one)."""
    res = {"setup": s, "planners": {}}
    for name in NAMES:
        runs = [[episode(task, planner(name, b, horizon=s["horizon"], bound=s["bound"], seed=seed), seed=seed,
                         steps=s["steps"], model=None if models is None else models[seed], particles=particles)
                 for b in budgets] for seed in seeds]
        res["planners"][name] = {
            "budget": budgets, "returns": [[r["return"] for r in row] for row in runs],
            "rollouts_per_step": np.mean([[r["rollouts_per_step"] for r in row] for row in runs], 0).tolist(),
            "wall_s_shared_machine": [[r["wall_s_shared_machine"] for r in row] for row in runs],
            "cpu_s": [[r["cpu_s"] for r in row] for row in runs]}
        print(task, "PETS" if models else "exact", name, " ".join(
            f"{b}: {m:.1f}" for b, m in zip(budgets, np.mean(res["planners"][name]["returns"], 0), strict=True)),
            flush=True)
    return res


def pets_part(args, budgets: list[int], steps: int) -> dict:
    agents, records = {}, []
    for seed in args.seeds:
        agents[seed], record = trained_pets(seed, args.quick)
        records.append(record)
    particles = agents[args.seeds[0]].config.particles
    res = sweep("pendulum", dict(horizon=20, bound=2.0, steps=steps, particles=particles), budgets, args.seeds,
                models={seed: a.model for seed, a in agents.items()}, particles=particles)
    for a in agents.values():
        a.close()
    res.update(run=this_run(args), models=records)
    analyse("pendulum, PETS", res)
    return res


def main() -> None:
    p = parser(__doc__)
    add_parts(p, ("exact", "pets"))
    p.add_argument("--tasks", nargs="+", default=["pendulum", "cartpole-swingup"], help="the exact part's tasks")
    p.add_argument("--swingup-steps", type=int, default=200)
    p.add_argument("--report", action="store_true", help="only redo the analysis and the figure from the JSON")
    p.add_argument("--budgets", type=int, nargs="+", default=[30, 100, 300, 1000, 3000, 10000],
                   help="rollouts per control step (the exact part)")
    p.add_argument("--pets-budgets", type=int, nargs="+", default=[30, 100, 300, 1000, 3000],
                   help="rollouts per control step (the PETS part; each rollout is 5 particles)")
    args = p.parse_args()
    start(args)
    budgets = [30, 100] if args.quick else args.budgets
    setup = {"pendulum": dict(horizon=20, bound=2.0, steps=20 if args.quick else 200),
             "cartpole-swingup": dict(horizon=10 if args.quick else 50, bound=1.0,
                                      steps=10 if args.quick else args.swingup_steps)}
    old = previous("claim5", args)  # the parts and tasks this run leaves out are kept
    for r in old.get("tasks", {}).values():
        r.setdefault("seeds", old.get("seeds"))  # the scripts' first version wrote the seeds once, at the top
    run_exact = "exact" in args.parts and not args.report
    results = {t: r for t, r in old.get("tasks", {}).items()
               if not run_exact or (t not in args.tasks and r["seeds"] == args.seeds)}
    pets = old.get("pets")
    if args.report:
        for task, res in results.items():
            analyse(task, res)
        if pets:
            analyse("pendulum, PETS", pets)
    for task in args.tasks if run_exact else ():
        res = results[task] = sweep(task, setup[task], budgets, args.seeds)
        res.update(command=this_run(args)["command"], seeds=args.seeds)
        analyse(task, res)
    if "pets" in args.parts and not args.report:
        pets = pets_part(args, [30, 100] if args.quick else args.pets_budgets, 20 if args.quick else 200)
    panels = []
    for task, res in results.items():
        s = res["setup"]
        panel = {"title": f"{task} (H {s['horizon']}, {s['steps']} steps)", "xlabel": "model evaluations per step",
                 "ylabel": "return", "logx": True,
                 "series": {n: (e["rollouts_per_step"], e["returns"]) for n, e in res["planners"].items()}}
        panel["hline"] = (res["level"], f"90 % level {res['level']:.0f}")
        panels.append(panel)
    if pets:
        s = pets["setup"]
        panels.append({"title": f"pendulum, PETS ensemble (H {s['horizon']}, {s['steps']} steps)",
                       "xlabel": f"model evaluations per step (each × {s['particles']} particles)", "ylabel": "return",
                       "logx": True, "hline": (pets["level"], f"90 % level {pets['level']:.0f}"),
                       "series": {n: (e["rollouts_per_step"], e["returns"]) for n, e in pets["planners"].items()}})
    budgets_of = "; ".join(f"{t} {r['planners']['CEM']['budget']} (seeds {r['seeds']})" for t, r in results.items())
    caption = (f"closed loop; exact models, budgets (rollouts/step) {budgets_of}; CEM 5 it., iCEM 4 decaying, MPPI "
               f"and RS 1; Pendulum optimum {PENDULUM_OPTIMUM:g}")
    if pets:
        caption += (f"; PETS: Pendulum through the recipe's ensemble after {pets['models'][0]['episodes']} episodes "
                    f"(TS-∞, {pets['setup']['particles']} particles), budgets {pets['planners']['CEM']['budget']}, "
                    f"real return, seeds {pets['run']['seeds']}")
    todo = ["a learned model on the cartpole swing-up (PETS's swing-up ensemble, H 50): only Pendulum has one"]
    if not pets:
        todo.insert(0, "the same on a learned model (PETS ensemble): --parts pets")
    png = write("claim5", args, {"caption": caption, "tasks": results, **({"pets": pets} if pets else {}),
                                 "todo": todo})
    figure(png, panels, caption=caption)
    publish(png, args)


if __name__ == "__main__":
    main()
