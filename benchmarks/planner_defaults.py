"""Do the planners' default settings carry over to problems of another scale? (issue 14, section 5)

    python benchmarks/planner_defaults.py --tag before            # full run, recorded under "before"
    python benchmarks/planner_defaults.py --tag after
    python benchmarks/planner_defaults.py --tag fresh --seeds 100 101 102 103 104
    python benchmarks/planner_defaults.py --quick                 # smoke run (planner_defaults_quick.*)
    python benchmarks/planner_defaults.py --report                # rewrite the table and figure from the JSON

Every planner runs with its DEFAULT settings: only the horizon, the samples and the action bounds are given
(the gradient planner keeps its own default of 8 ascents, its ``samples`` are starts of Adam ascents, not
candidates, and 1 000 of them would cost 50× the evaluations of the others). Closed loop, warm-started by
the planner's own ``shift``, through ``recede.MPC`` with the exact model, ``discount=1.0``:

- **lq±5, lq±20, lq±100** — the issue's linear-quadratic problem written through ``recede.FunctionModel``:
  a double integrator ``x' = Ax + Bu`` (dt 0.1), ``Q = diag(1, 0.1)``, ``R = 0.01``, ``x0 = (1, 0)``, 60 steps,
  horizon 25, 1 000 samples, bounds ±5 / ±20 / ±100 (the unconstrained optimum's largest action is 7.6).
  Reported: closed-loop cost ÷ the 60-step LQR optimum (Riccati, ``LinearQuadratic.optimal_return``);
  1 is optimal, lower is better.
- **pendulum** — Gymnasium's Pendulum-v1 from hanging down (θ = π, θ̇ = 0, as benchmarks/README §2),
  200 steps, ``PendulumModel``, horizon 20, 1 000 samples, torque ±2. Return, higher is better
  (the optimum from hanging down is about −299).
- **cartpole-swingup** — ``recede.envs.make("cartpole-swingup")`` (its own seeded start near hanging down),
  500 steps, ``CartPoleModel(task="swingup")``, horizon 50 (the PETS swing-up preset's; at ``recede plan``'s
  30 every planner runs the cart off the track within ~50 steps: from hanging down 0.6 s shows no reward),
  500 samples, force ±1. Return, higher is better (at most 500).

Two rows are not defaults: ``CEM`` / ``iCEM`` with ``scale_mixture=0.1`` (a tenth of the first iteration's
samples drawn at stds scaled down evenly in log to 1/64), an opt-in setting measured here so that its
trade-off is on record.

Beside them, the **tuned** rows: the Pendulum closed loop of benchmarks/README §2 with the settings given
there (``_peers.RecedeAdapter``, workload B: MPPI temperature 1 and noise std 1, CEM/iCEM 5 iterations and
100 elites, 1 000 samples; H 20 without a value and H 5 with the exact value table of ``pendulum_value.py``),
seeds 0–2 as that section used, so that a change of defaults shows what it does to the recorded figures
(and the same four CEM/iCEM rows with ``scale_mixture=0.1``).

Each ``--tag`` is stored in ``results/planner_defaults.json`` next to the others (a rerun of a tag replaces
it); the Markdown table and the figure show every tag side by side: mean ± standard deviation over seeds.
No timing is reported (the machine is shared): the measurements are costs and returns.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE))

PLANNERS = ["RandomShooting", "CEM", "iCEM", "MPPI", "GradientPlanner", "GradientRefined(CEM)",
            "CEM scale_mixture=0.1", "iCEM scale_mixture=0.1",  # opt-in settings, not defaults: the last three
            "MPPI relative_temperature=0.1"]
MIXTURE = dict(scale_mixture=0.1)
LQ_BOUNDS = (5.0, 20.0, 100.0)
TASKS = [f"lq±{b:g}" for b in LQ_BOUNDS] + ["pendulum", "cartpole-swingup"]
# The gradient planners are left out of the swing-up: at horizon 50 one 500-step episode of 51 Adam
# evaluations per step (forward and backward through 50 steps) took over an hour on the shared 2-core machine.
# CEM with the mixture is left out there too (CEM's episode is the slowest of the samplers').
SKIP = {("cartpole-swingup", "GradientPlanner"), ("cartpole-swingup", "GradientRefined(CEM)"),
        ("cartpole-swingup", "CEM scale_mixture=0.1")}
TUNED = ["MPPI H20", "CEM H20", "iCEM H20", "MPPI H5+V", "CEM H5+V", "iCEM H5+V",
         "CEM H20 scale_mixture=0.1", "iCEM H20 scale_mixture=0.1", "CEM H5+V scale_mixture=0.1",
         "iCEM H5+V scale_mixture=0.1"]
LOWER_IS_BETTER = {t: t.startswith("lq") for t in [*TASKS, "tuned"]}


# ------------------------------------------------------------------------------------------ planners
def make(name: str, *, horizon: int, samples: int, low: float, high: float, seed: int) -> Any:
    """``name`` at its default settings: only horizon, samples (not for the gradient planner) and bounds."""
    import recede

    kw = dict(horizon=horizon, action_low=low, action_high=high, seed=seed)
    if name == "RandomShooting":
        return recede.RandomShooting(samples=samples, **kw)
    if name == "CEM":
        return recede.CEM(samples=samples, **kw)
    if name == "iCEM":
        return recede.ICEM(samples=samples, **kw)
    if name == "MPPI":
        return recede.MPPI(samples=samples, **kw)
    if name == "GradientPlanner":
        return recede.GradientPlanner(**kw)
    if name == "GradientRefined(CEM)":
        return recede.GradientRefined(recede.CEM(samples=samples, **kw))
    if name == "CEM scale_mixture=0.1":
        return recede.CEM(samples=samples, **kw, **MIXTURE)
    if name == "iCEM scale_mixture=0.1":
        return recede.ICEM(samples=samples, **kw, **MIXTURE)
    if name == "MPPI relative_temperature=0.1":
        return recede.MPPI(samples=samples, relative_temperature=0.1, **kw)
    raise KeyError(name)


# --------------------------------------------------------------------------------------------- tasks
def lq_problem():
    """The issue's double integrator as a ``LinearQuadratic`` (for its Riccati optimum)."""
    from recede.models.oracles import LinearQuadratic

    dt = 0.1
    return LinearQuadratic([[1.0, dt], [0.0, 1.0]], [[0.5 * dt * dt], [dt]], [[1.0, 0.0], [0.0, 0.1]], [[0.01]])


def lq_episode(planner: Any, *, steps: int = 60) -> dict:
    """Closed-loop cost ÷ the ``steps``-step LQR optimum from ``x0 = (1, 0)``, the model a ``FunctionModel``."""
    import recede

    lq = lq_problem()
    x0 = torch.tensor([1.0, 0.0], dtype=torch.float64)
    optimum = -float(lq.optimal_return(x0, steps))
    mpc = recede.MPC(recede.FunctionModel(step=lq.step, reward=lq.reward), planner, discount=1.0)
    x, cost, actions = x0.float(), 0.0, []
    for _ in range(steps):
        u = mpc.act(x)
        cost -= float(lq.reward(x.double(), u.double(), None))
        actions.append(float(u[0]))
        x = lq.step(x, u)
    return {"value": cost / optimum, "cost": cost, "optimum": optimum,
            "max_abs_action": max(abs(a) for a in actions),
            "mean_abs_action_change": float(np.mean(np.abs(np.diff(actions))))}


def pendulum_episode(planner: Any, *, seed: int, steps: int = 200) -> dict:
    """Pendulum-v1 from hanging down (θ = π, θ̇ = 0), as benchmarks/README §2; the env's return."""
    import gymnasium as gym

    import recede
    from recede.models.oracles import PendulumModel

    env = gym.make("Pendulum-v1")
    env.reset(seed=seed)
    env.unwrapped.state = np.array([math.pi, 0.0])
    obs = np.array([-1.0, 0.0, 0.0], dtype=np.float32)
    mpc = recede.MPC(PendulumModel(), planner, discount=1.0)
    total = 0.0
    for _ in range(steps):
        obs, r, _, _, _ = env.step(mpc.act(obs))
        total += float(r)
    env.close()
    return {"value": total}


def cartpole_episode(planner: Any, *, seed: int, steps: int = 500) -> dict:
    """``cartpole-swingup`` from its seeded start; the env's return (it ends early if the cart leaves)."""
    import recede
    from recede.models.oracles import CartPoleModel

    env = recede.envs.make("cartpole-swingup")
    obs, _ = env.reset(seed=seed)
    mpc = recede.MPC(CartPoleModel(task="swingup"), planner, discount=1.0)
    total, t = 0.0, 0
    for t in range(steps):  # noqa: B007
        obs, r, term, trunc, _ = env.step(mpc.act(np.asarray(obs, np.float32)))
        total += float(r)
        if term or trunc:
            break
    env.close()
    return {"value": total, "steps": t + 1}


def run_one(task: str, planner: str, seed: int, quick: bool) -> dict:
    """One closed-loop episode of ``planner`` on ``task`` (a row of the table) with planner seed ``seed``."""
    torch.set_num_threads(1)
    if task == "tuned":
        return tuned_episode(planner, seed=seed, steps=30 if quick else 200)
    if task.startswith("lq"):
        b = float(task.removeprefix("lq±"))
        return lq_episode(make(planner, horizon=25, samples=1000, low=-b, high=b, seed=seed), steps=20 if quick else 60)
    if task == "pendulum":
        return pendulum_episode(make(planner, horizon=20, samples=1000, low=-2.0, high=2.0, seed=seed), seed=seed,
                                steps=30 if quick else 200)
    if task == "cartpole-swingup":
        return cartpole_episode(make(planner, horizon=50, samples=500, low=-1.0, high=1.0, seed=seed), seed=seed,
                                steps=30 if quick else 500)
    raise KeyError(task)


def tuned_episode(label: str, *, seed: int, steps: int) -> dict:
    """A row of benchmarks/README §2, run by ``planner_speed.py``'s own closed loop and adapter."""
    import _peers
    import pendulum_value
    import planner_speed

    algo, budget, *extra = label.split()
    algo = {"iCEM": "ICEM"}.get(algo, algo)
    planner_kw = MIXTURE if extra else {}
    h = int(budget[1:].removesuffix("+V"))
    value = pendulum_value.pendulum_value(verbose=False) if budget.endswith("+V") else None
    wl = _peers.workloads()["B"]
    adapter = _peers.RecedeAdapter(wl, algo, seed=seed, compile=False, horizon=h, terminal_value=value, **planner_kw)
    return {"value": planner_speed.closed_loop_episode(adapter, steps=steps, seed=seed)["return"]}


# ---------------------------------------------------------------------------------------------- runs
def measure(seeds: list[int], *, quick: bool, jobs: int, tasks: list[str], planners: list[str], log,
            mixture: bool = True) -> dict:
    jobs_list = [(task, p, s) for task in tasks for p in (TUNED if task == "tuned" else planners) for s in seeds
                 if (task, p) not in SKIP and (mixture or "scale_mixture" not in p)]
    out: dict[str, dict[str, dict]] = {}
    t0 = time.perf_counter()
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as pool:
            futures = {pool.submit(run_one, t, p, s, quick): (t, p, s) for t, p, s in jobs_list}
            results = {}
            for fut in as_completed(futures):
                t, p, s = futures[fut]
                results[(t, p, s)] = fut.result()
                log(f"  {t:18s} {p:22s} seed {s:3d}: {results[(t, p, s)]['value']:.4g} "
                    f"({time.perf_counter() - t0:.0f} s)")
    else:
        results = {}
        for t, p, s in jobs_list:
            results[(t, p, s)] = run_one(t, p, s, quick)
            log(f"  {t:18s} {p:22s} seed {s:3d}: {results[(t, p, s)]['value']:.4g} "
                f"({time.perf_counter() - t0:.0f} s)")
    for (t, p, s), r in results.items():
        out.setdefault(t, {}).setdefault(p, {"seeds": [], "values": [], "episodes": []})
        e = out[t][p]
        e["seeds"].append(s)
        e["values"].append(r["value"])
        e["episodes"].append(r)
    for t in out:
        for e in out[t].values():
            v = e["values"]
            e["mean"] = statistics.fmean(v)
            e["std"] = statistics.pstdev(v) if len(v) > 1 else 0.0
    return out


def machine() -> dict:
    import importlib.metadata as md

    info = {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
            "cpus": os.cpu_count(), "torch_threads": 1}
    try:
        info["recede"] = md.version("recede")
        info["gymnasium"] = md.version("gymnasium")
    except md.PackageNotFoundError:
        pass
    return info


# -------------------------------------------------------------------------------------------- report
def _fmt(task: str, e: dict | None) -> str:
    if e is None:
        return ""
    digits = 3 if task.startswith("lq") else 1
    return f"{e['mean']:.{digits}f} ± {e['std']:.{digits}f}"


ORDER = ["before", "after", "before, fresh seeds", "after, fresh seeds"]


def _tags(data: dict) -> list[str]:
    return sorted(data["runs"], key=lambda t: ORDER.index(t) if t in ORDER else len(ORDER))


def markdown(data: dict) -> str:
    tags = _tags(data)
    L = ["# Planner defaults across scales (issue 14, §5)", "",
         "Written by `benchmarks/planner_defaults.py` (its docstring defines every task). Every planner at its "
         "default settings; only horizon, samples and bounds given. Mean ± standard deviation over the seeds of "
         "each run. lq±b: closed-loop cost ÷ LQR optimum (1 is optimal, lower is better); pendulum, "
         "cartpole-swingup, tuned: the environment's return (higher is better). The tuned rows are "
         "benchmarks/README §2's Pendulum settings.", "",
         "What changed between before and after (issue 14 §5): MPPI without an explicit `temperature` weighs "
         "`exp((R − max R) / (0.1 · std R))` (Williams' `softmax(R / λ)` when `temperature=λ` is given, as the "
         "tuned rows do); GradientPlanner / GradientRefined without an explicit `lr` take Adam steps of 0.025 "
         "half-ranges of the bounds (0.05 on Pendulum's ±2, the old absolute default); CEM and iCEM are "
         "unchanged, and `scale_mixture` is an opt-in setting.", ""]
    for tag in tags:
        run = data["runs"][tag]
        L.append(f"- **{tag}**: seeds {run['seeds']}, HEAD at the run `{run.get('commit', '?')}`"
                 + (" (QUICK: not a measurement)" if run.get("quick") else "") + f"; {run.get('note', '')}")
    L.append("")
    tasks = [t for t in [*TASKS, "tuned"] if any(t in data["runs"][g]["entries"] for g in tags)]
    for task in tasks:
        rows = TUNED if task == "tuned" else PLANNERS
        better = "lower is better" if LOWER_IS_BETTER[task] else "higher is better"
        L.append(f"## {task} ({better})")
        L.append("")
        L.append("| planner | " + " | ".join(tags) + " |")
        L.append("|---|" + "---:|" * len(tags))
        for p in rows:
            cells = [_fmt(task, data["runs"][g]["entries"].get(task, {}).get(p)) for g in tags]
            if any(cells):
                L.append(f"| {p} | " + " | ".join(cells) + " |")
        L.append("")
    return "\n".join(L)


def _short(name: str) -> str:
    for long, short in (("GradientRefined", "GR"), ("GradientPlanner", "Gradient"), ("RandomShooting", "RS"),
                        (" scale_mixture=0.1", " mix*")):
        name = name.replace(long, short)
    return name


def figure(data: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tags = _tags(data)
    tasks = [t for t in [*TASKS, "tuned"] if any(t in data["runs"][g]["entries"] for g in tags)]
    cols = 3
    rows = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.6 * rows), squeeze=False)
    width = 0.8 / max(len(tags), 1)
    for ax, task in zip(axes.flat, tasks, strict=False):
        names = TUNED if task == "tuned" else PLANNERS
        for j, tag in enumerate(tags):
            ent = data["runs"][tag]["entries"].get(task, {})
            xs = [i + (j - (len(tags) - 1) / 2) * width for i, p in enumerate(names) if p in ent]
            means = [ent[p]["mean"] for p in names if p in ent]
            stds = [ent[p]["std"] for p in names if p in ent]
            ax.bar(xs, means, width, yerr=stds, label=tag, capsize=2)
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels([_short(n) for n in names], rotation=30, ha="right", fontsize=8)
        if task.startswith("lq"):
            ax.set_yscale("log")
            ax.axhline(1.0, color="k", lw=0.8)
            ax.set_ylabel("cost ÷ LQR optimum")
        else:
            ax.set_ylabel("return")
            if task in ("pendulum", "tuned"):
                ax.axhline(-299.0, color="k", lw=0.8, ls="--")
        ax.set_title(task + ("  (mix*: opt-in scale_mixture=0.1)" if task != "cartpole-swingup" else ""), fontsize=9)
    for ax in list(axes.flat)[len(tasks):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + f".tmp{os.getpid()}.png")
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, path)
    plt.close(fig)


def _write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "?"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tag", default=None, help="name of this run in the results (default: 'run', quick: 'quick')")
    p.add_argument("--note", default="", help="a line describing the code measured, kept with the run")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="planner (and env) seeds (default 0 1 2)")
    p.add_argument("--quick", action="store_true", help="smoke run: 1 seed, 20 LQ / 30 env steps")
    p.add_argument("--tasks", default=",".join([*TASKS, "tuned"]), help="comma-separated subset")
    p.add_argument("--planners", default=",".join(PLANNERS), help="comma-separated subset")
    p.add_argument("--no-mixture", action="store_true",
                   help="leave out the scale_mixture rows (code from before the setting existed)")
    p.add_argument("--jobs", type=int, default=1, help="worker processes (one torch thread each)")
    p.add_argument("--report", action="store_true", help="only rewrite the table and figure from the JSON")
    p.add_argument("--out", default=None, help="output stem under benchmarks/results/")
    a = p.parse_args(argv)
    stem = a.out or ("planner_defaults_quick" if a.quick else "planner_defaults")
    path = RESULTS / f"{stem}.json"
    data = json.loads(path.read_text()) if path.exists() else {"runs": {}}

    def log(msg: str) -> None:
        print(msg, flush=True)

    if not a.report:
        tasks = [t for t in a.tasks.split(",") if t]
        planners = [x for x in a.planners.split(",") if x]
        unknown = [t for t in tasks if t not in [*TASKS, "tuned"]] + [x for x in planners if x not in PLANNERS]
        if unknown:
            p.error(f"unknown task or planner {unknown}; tasks: {[*TASKS, 'tuned']}; planners: {PLANNERS}")
        seeds = a.seeds or ([0] if a.quick else [0, 1, 2])
        tag = a.tag or ("quick" if a.quick else "run")
        t0 = time.perf_counter()
        entries = measure(seeds, quick=a.quick, jobs=a.jobs, tasks=tasks, planners=planners, log=log,
                          mixture=not a.no_mixture)
        data = json.loads(path.read_text()) if path.exists() else {"runs": {}}  # another run may have written
        old = data["runs"].get(tag, {}).get("entries", {}) if data["runs"].get(tag, {}).get("seeds") == seeds else {}
        for t, per in entries.items():  # a partial rerun (--tasks/--planners) replaces only what it measured
            old.setdefault(t, {}).update(per)
        for t, p_ in SKIP:
            old.get(t, {}).pop(p_, None)
        data["runs"][tag] = {"seeds": seeds, "quick": a.quick, "commit": _commit(), "note": a.note,
                             "machine": machine(), "wall_s": time.perf_counter() - t0, "entries": old}
        RESULTS.mkdir(parents=True, exist_ok=True)
        _write(path, json.dumps(data, indent=1) + "\n")
    _write(path.with_suffix(".md"), markdown(data))
    figure(data, path.with_suffix(".png"))
    print(json.dumps({"results": str(path), "tags": list(data["runs"])}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
