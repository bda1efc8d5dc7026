"""Claim 7: MPPI's reward-weighted average gives smoother actions than CEM's hard elite cut (issue 16).

    python benchmarks/claims/claim7_smoothness.py                  # full: both parts, seeds 0 1 2
    python benchmarks/claims/claim7_smoothness.py --parts pets     # the PETS part alone (the exact one is kept)
    python benchmarks/claims/claim7_smoothness.py --quick          # smoke run (seconds)

Executed-action smoothness — mean ``|a_t − a_{t−1}|`` and the share of the action signal's power above
1/4 of the Nyquist frequency — beside the return, closed loop with the exact model (``recede.MPC``):

- Pendulum-v1 from hanging down, 200 steps, H 20: CEM 1 000 × 5 it. (100 elites), iCEM 1 000 (4 it., 100
  elites, colored noise β 2), MPPI 1 000 × 1 it. (``recede plan``'s defaults: λ 1, σ 1 = a quarter of the range).
- cartpole swing-up, 300 steps (shortened from 500 for the budget), H 50, ≈ 1 000 rollouts per step each:
  CEM 200 × 5 it. (20 elites), iCEM 400 (4 it., decaying population), MPPI 1 000 × 1 it.

Then the MPPI chatter of ``recede plan --plot`` on Pendulum: the same MPPI with one setting changed at a time
(temperature λ, noise σ, iterations, samples, no warm start, a warm start smoothed along the horizon),
measured after the swing-up (the last 100 steps: mean ``|Δa|`` and the std of ``a``).

The ``pets`` part: the same three Pendulum planners (same settings, 200 steps from hanging down) through a learned
model, the PETS recipe's ensemble after its usual 4 episodes (TS-∞, 5 particles, the known reward;
``_run.trained_pets``), on the real env. ``--parts`` runs some parts and keeps the others from the previous JSON.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from _plot import figure
from _run import add_parts, episode, kept, parser, previous, publish, smoothness, start, this_run, trained_pets, write

import recede


class SmoothedWarmStart:
    """Any shooting planner whose shifted warm-start mean is low-pass filtered along the horizon
    (a [¼, ½, ¼] kernel, ends repeated): the next step's samples then centre on a smooth sequence."""

    def __init__(self, planner):
        self.planner, self.horizon = planner, planner.horizon
        self.init, self.plan, self.reset_rows = planner.init, planner.plan, planner.reset_rows

    def shift(self, state):
        state = self.planner.shift(state)
        m = torch.cat([state.mean[:, :1], state.mean, state.mean[:, -1:]], dim=1)
        return dataclasses.replace(state, mean=0.25 * m[:, :-2] + 0.5 * m[:, 1:-1] + 0.25 * m[:, 2:])


def planners(task: str, seed: int, quick: bool) -> dict:
    if task == "pendulum":
        kw = dict(horizon=20, action_low=-2.0, action_high=2.0, seed=seed)
        n = 100 if quick else 1000
        return {"CEM": recede.CEM(samples=n, iterations=5, elites=n // 10, **kw),
                "iCEM": recede.ICEM(samples=n, elites=n // 10, **kw),
                "MPPI": recede.MPPI(samples=n, temperature=1.0, noise_std=1.0, **kw)}
    kw = dict(horizon=10 if quick else 50, action_low=-1.0, action_high=1.0, seed=seed)
    n = 20 if quick else 200
    return {"CEM": recede.CEM(samples=n, iterations=5, elites=n // 10, **kw), "iCEM": recede.ICEM(samples=2 * n, **kw),
            "MPPI": recede.MPPI(samples=5 * n, **kw)}


MPPI_VARIANTS = {  # label -> (MPPI settings changed from the default, MPC settings, smoothed warm start)
    "default (λ 1, σ 1, 1 it., 1000)": ({}, {}, False),
    "λ 0.1": ({"temperature": 0.1}, {}, False), "λ 10": ({"temperature": 10.0}, {}, False),
    "λ 100": ({"temperature": 100.0}, {}, False),
    "σ 0.5": ({"noise_std": 0.5}, {}, False), "σ 0.25": ({"noise_std": 0.25}, {}, False),
    "3 iterations": ({"iterations": 3}, {}, False), "5000 samples": ({"samples": 5000}, {}, False),
    "no warm start": ({}, {"warm_start": False}, False), "smoothed warm start": ({}, {}, True),
}


def mppi_variant(label: str, seed: int, quick: bool, steps: int) -> dict:
    changes, mpc_kw, smoothed = MPPI_VARIANTS[label]
    kw = dict(horizon=20, samples=100 if quick else 1000, temperature=1.0, noise_std=1.0, iterations=1,
              action_low=-2.0, action_high=2.0, seed=seed) | changes
    planner = recede.MPPI(**kw)
    r = episode("pendulum", SmoothedWarmStart(planner) if smoothed else planner, seed=seed, steps=steps, **mpc_kw)
    tail = np.asarray(r["actions"][-steps // 2:])
    return {"return": r["return"], "tail_mean_abs_change": float(np.abs(np.diff(tail)).mean()),
            "tail_action_std": float(tail.std()), **smoothness(r["actions"])}


EXACT_KEYS = ("steps", "budget", "cutoff", "planners", "mppi_variants", "traces_first_seed")


def compare(task: str, seeds: list[int], quick: bool, steps: int, *, models: dict | None = None,
            particles: int = 1) -> tuple[dict, dict]:
    """CEM, iCEM and MPPI closed loop on ``task`` (``models``: seed -> the model to plan through, else the exact
    one): ``({planner: returns, smoothness per seed}, {planner: the first seed's executed actions})``."""
    out, traces = {}, {}
    for seed in seeds:
        for name, p in planners(task, seed, quick).items():
            r = episode(task, p, seed=seed, steps=steps, model=None if models is None else models[seed],
                        particles=particles)
            e = out.setdefault(name, {"returns": [], "mean_abs_change": [], "high_freq_share": []})
            e["returns"].append(r["return"])
            for k, v in smoothness(r["actions"]).items():
                e[k].append(v)
            e["rollouts_per_step"] = r["rollouts_per_step"]
            e.setdefault("cpu_s", []).append(r["cpu_s"])
            if seed == seeds[0]:
                traces[name] = r["actions"]
    for name, e in out.items():
        print(f"{task:17s} {'PETS' if models else 'exact'} {name:5s} return {np.mean(e['returns']):7.1f}  mean|Δa| "
              f"{np.mean(e['mean_abs_change']):.3f}  power above Nyquist/4 {np.mean(e['high_freq_share']):.3f}",
              flush=True)
    return out, traces


def exact_part(args) -> dict:
    steps = {"pendulum": 20 if args.quick else 200, "cartpole-swingup": 10 if args.quick else 300}
    results, traces = {}, {}
    for task in steps:
        results[task], by_name = compare(task, args.seeds, args.quick, steps[task])
        traces.update({f"{task} {n}": a for n, a in by_name.items()})
    variants = {}
    for label in list(MPPI_VARIANTS)[:: 4 if args.quick else 1]:
        rs = [mppi_variant(label, s, args.quick, steps["pendulum"]) for s in args.seeds]
        variants[label] = {k: [r[k] for r in rs] for k in rs[0]}
        print(f"MPPI {label:32s} return {np.mean(variants[label]['return']):7.1f}  after swing-up: mean|Δa| "
              f"{np.mean(variants[label]['tail_mean_abs_change']):.3f}, std a "
              f"{np.mean(variants[label]['tail_action_std']):.3f}", flush=True)
    budget = ("exact model, closed loop; Pendulum 200 steps H 20, CEM 1000×5, iCEM 1000×4 (decaying), MPPI 1000×1; "
              f"swing-up {steps['cartpole-swingup']} steps H 50, ≈1000 rollouts/step; seeds {args.seeds}; "
              "high-frequency share: power above Nyquist/4")
    return {"steps": steps, "budget": budget, "cutoff": "1/4 of the Nyquist frequency", "planners": results,
            "mppi_variants": variants, "traces_first_seed": traces, "exact_run": this_run(args)}


def pets_part(args) -> dict:
    steps = 20 if args.quick else 200
    agents, records = {}, []
    for seed in args.seeds:
        agents[seed], record = trained_pets(seed, args.quick)
        records.append(record)
    particles = agents[args.seeds[0]].config.particles
    results, traces = compare("pendulum", args.seeds, args.quick, steps, particles=particles,
                              models={seed: a.model for seed, a in agents.items()})
    for a in agents.values():
        a.close()
    return {"steps": steps, "particles": particles, "planners": results, "traces_first_seed": traces,
            "models": records, "run": this_run(args)}


def main() -> None:
    p = parser(__doc__)
    add_parts(p, ("exact", "pets"))
    args = p.parse_args()
    start(args)
    old = previous("claim7", args)
    data = exact_part(args) if "exact" in args.parts else kept(old, EXACT_KEYS)
    pets = pets_part(args) if "pets" in args.parts else old.get("pets")
    caption = data.get("budget", "")  # the exact part's; the PETS part's is added
    if pets:
        caption += (f"; PETS: Pendulum {pets['steps']} steps through the recipe's ensemble after "
                   f"{pets['models'][0]['episodes']} episodes (TS-∞, {pets['particles']} particles), the same "
                   f"planners, seeds {pets['run']['seeds']}")
    todo = ["a learned model on the cartpole swing-up (PETS's swing-up ensemble, H 50): only Pendulum has one",
            "the MPPI settings sweep (λ, σ, warm start) through the PETS ensemble"]
    if not pets:
        todo.insert(0, "the same with a PETS ensemble (learned model): --parts pets")
    png = write("claim7", args, {**data, "caption": caption, **({"pets": pets} if pets else {}), "todo": todo})
    names = ("CEM", "iCEM", "MPPI")
    panels = []
    traces = {**data.get("traces_first_seed", {}),
              **{f"pendulum, PETS {n}": a for n, a in (pets or {}).get("traces_first_seed", {}).items()}}
    for task in [*data.get("steps", {}), *(["pendulum, PETS"] if pets else [])]:
        first = (pets["run"] if task.endswith("PETS") else data["exact_run"])["seeds"][0]
        panels.append({"title": f"{task}: executed action, seed {first}", "xlabel": "step", "ylabel": "action",
                       "series": {n: (np.arange(len(traces[f"{task} {n}"])), [traces[f"{task} {n}"]])
                                  for n in names}})
    variants = data.get("mppi_variants", {})
    if variants:
        n_seeds = len(next(iter(variants.values()))["return"])
        lam = ["λ 0.1", "default (λ 1, σ 1, 1 it., 1000)", "λ 10", "λ 100"]
        sig = ["σ 0.25", "σ 0.5", "default (λ 1, σ 1, 1 it., 1000)"]
        tail = {k: variants.get(k, {}).get("tail_mean_abs_change", [np.nan] * n_seeds) for k in MPPI_VARIANTS}
        panels.append({"title": "Pendulum MPPI after swing-up (last 100 steps)", "xlabel": "temperature λ (σ 1) / "
                       "noise σ (λ 1)", "ylabel": "mean |a_t − a_{t−1}|", "logx": True,
                       "series": {"vs λ": ([0.1, 1, 10, 100], np.array([tail[k] for k in lam]).T),
                                  "vs σ": ([0.25, 0.5, 1.0], np.array([tail[k] for k in sig]).T)}})
    pendulum = {"exact model": data.get("planners", {}).get("pendulum"), "PETS": (pets or {}).get("planners")}
    pendulum = {label: r for label, r in pendulum.items() if r}
    for key, ylabel in (("mean_abs_change", "mean |a_t − a_{t−1}|"),
                        ("high_freq_share", "power share above Nyquist/4")):
        panels.append({"title": f"Pendulum: {ylabel} by planner", "xlabel": "planner", "ylabel": ylabel,
                       "xticks": list(names), "styles": {label: "" for label in pendulum},
                       "series": {label: (list(range(len(names))), np.array([r[n][key] for n in names]).T)
                                  for label, r in pendulum.items()}})
    figure(png, panels, caption=caption)
    publish(png, args)


if __name__ == "__main__":
    main()
