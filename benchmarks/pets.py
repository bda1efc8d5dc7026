"""PETS learning benchmarks on 2 CPU cores: returns after a stated number of environment steps.

    python benchmarks/pets.py --task balance --seeds 0 1 2       # -> results/pets_balance_s{0,1,2}.json
    python benchmarks/pets.py --task swingup --seeds 0 --oracle  # also the oracle-model MPC ceiling
    python benchmarks/pets.py --report                           # merge every results/pets_*_s*.json -> pets.json/.md

Tasks and their targets (issue 3):

- ``balance``: continuous CartPole balance (mbrl-lib's task, 200 steps max): return >= 190 by episode 5
  (episode 1 is the random seed episode).
- ``swingup``: continuous CartPole swing-up (500 steps): learning curve and final return, beside
  the return of MPC with the exact (oracle) model at the same planner budget (``--oracle``).
- ``pendulum``: Gymnasium Pendulum-v1: mean return >= -200 over the last 3 of 15 episodes.

Each run uses the ``default`` preset of ``recede.algos.pets_preset`` (budgets chosen for 2 cores) and
``--threads`` torch threads (default 1). The seeds train as a ``recede sweep`` (``recede.sweep``): each is ``recede
train pets --env ENV --seed N --preset default --episodes E --no-tensorboard`` (each ``--set NAME=VALUE`` passed
on as that recipe's own option where it has one, else as ``--set``) in a run directory of its own, under
``benchmarks/results/runs/pets_TASK_sweep_sSEEDS/`` (``--out`` to choose; an existing sweep there is resumed,
``--workers 2`` trains two seeds at once, ``--executor ray`` on Ray). Each seed's result file is then written from
its run directory (its metric rows and config, the run's wall time, which covers model fitting, planning and env
steps); ``--oracle`` measures the oracle-model MPC here, after the sweep. A run with ``--set`` or ``--episodes``
writes ``results/custom_pets_TASK_sN.json`` instead, which ``--report`` leaves out.
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402
from _sweep import add_sweep_options, check_done, latest_state, sweep_name, train_sweep  # noqa: E402

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

TASKS = {
    "balance": dict(env="cartpole-balance", episodes=6, target="episode-5 return >= 190"),
    "swingup": dict(env="cartpole-swingup", episodes=8, target="learning curve + final return vs oracle MPC"),
    "pendulum": dict(env="Pendulum-v1", episodes=15, target="mean of last 3 of 15 episodes >= -200"),
}


def oracle_return(env_name: str, config, episodes: int = 1, seed: int = 0) -> float:
    """MPC with the exact model (1 particle) at the PETS planner budget on the real env."""
    from recede.control import MPC
    from recede.envs import make
    from recede.models.oracles import oracle_for
    from recede.planners import make_planner

    env = make(env_name)
    planner = make_planner(config.planner, horizon=config.horizon, samples=config.samples,
                           iterations=config.iterations, elites=config.planner_elites,
                           action_low=env.action_space.low, action_high=env.action_space.high, seed=seed)
    mpc = MPC(oracle_for(env_name), planner, discount=config.discount)
    rets = []
    for ep in range(episodes):
        obs, _ = env.reset(seed=10_000 + ep)
        mpc.reset()
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(mpc.act(np.asarray(obs, np.float32)))
            total += float(r)
            done = term or trunc
        rets.append(total)
    return float(np.mean(rets))


# set by the script itself for every seed (``--set`` of these would change what its own flags say)
_OWN = {"episodes": "--episodes", "seed": "--seeds", "env": "--task"}


def train_seeds(task: str, seeds: list[int], episodes: int | None, oracle: bool, overrides: dict, *,
                threads: int = 1, preset: str = "default", out: Path | None = None, workers: int = 1,
                executor: str = "local") -> list[dict]:
    """Train every seed through ``recede sweep``'s library, each run ``recede train pets --env ENV --seed N
    --preset PRESET --episodes E --no-tensorboard`` plus ``overrides`` (the recipe's own option where it has one,
    else ``--set``) in a run directory of its own; then write each seed's result file from its run directory.
    ``out``: the sweep directory (default ``RESULTS/runs/[custom_]pets_TASK_sweep_sSEEDS``; an existing sweep there
    is resumed). ``preset`` other than ``default`` is for smoke tests."""
    from recede.algos import pets_preset

    spec = TASKS[task]
    for name in overrides:
        if name in _OWN:
            raise SystemExit(f"--set {name}=...: use {_OWN[name]}")
    try:  # a bad setting fails here, before any run starts
        pets_preset(spec["env"], preset, **overrides)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    custom = bool(overrides) or episodes is not None or preset != "default"
    episodes = episodes or spec["episodes"]
    stem = f"custom_pets_{task}" if custom else f"pets_{task}"
    where = out if out is not None else RESULTS / "runs" / sweep_name(stem, seeds)
    flags = ["--preset", preset, "--episodes", str(episodes), "--no-tensorboard"]
    result = train_sweep("pets", spec["env"], seeds, flags, where, settings=overrides, threads=threads,
                         workers=workers, executor=executor)
    torch.set_num_threads(threads)
    records = []
    for seed, r in zip(seeds, result.runs, strict=True):
        if r.state == "done":
            res = {**seed_result(task, seed, Path(r.run_dir), r.result or {}, oracle=oracle, threads=threads),
                   "provenance": provenance()}
            RESULTS.mkdir(parents=True, exist_ok=True)
            (RESULTS / f"{stem}_s{seed}.json").write_text(json.dumps(res, indent=2) + "\n")
            records.append(res)
    check_done(result)
    return records


def seed_result(task: str, seed: int, run_dir: Path, closing: dict, *, oracle: bool, threads: int) -> dict:
    """One seed's result (the keys the script has always written) from its run directory: the metric rows and
    config of its latest checkpoint; ``closing``: ``recede train pets``'s closing JSON (its wall time)."""
    from recede.algos import PETSConfig

    spec = TASKS[task]
    state = latest_state(run_dir)
    rows = [r for r in state["metrics_rows"] if r.get("kind") != "eval"]
    config = PETSConfig.from_dict(state["config"])
    rets = [float(r["ret"]) for r in rows]
    out = dict(task=task, env=spec["env"], seed=seed, episodes=len(rows), env_steps=int(rows[-1]["env_steps"]),
               wall_s=round(float(closing["wall_s"]), 1), returns=[round(r, 2) for r in rets],
               plan_ms=[None if r.get("plan_ms") is None or not np.isfinite(r["plan_ms"])
                        else round(float(r["plan_ms"]), 1) for r in rows],
               fit_s=[round(float(r.get("fit_s", 0.0) or 0.0), 2) for r in rows], config=config.to_dict(),
               torch_threads=threads, run_dir=str(run_dir))
    if task == "balance":
        out["episode5_return"] = rets[4] if len(rets) >= 5 else None
        out["pass"] = bool(len(rets) >= 5 and max(rets[:5]) >= 190 and rets[4] >= 190)
    elif task == "pendulum":
        out["last3_mean"] = float(np.mean(rets[-3:]))
        out["pass"] = bool(len(rets) >= 15 and out["last3_mean"] >= -200)
    else:
        out["final_return"] = rets[-1]
        out["best_return"] = max(rets)
    if oracle:
        t0 = time.perf_counter()
        out["oracle_return"] = round(oracle_return(spec["env"], config), 2)
        out["oracle_wall_s"] = round(time.perf_counter() - t0, 1)
    return out


NOTES = [
    "Notes:",
    "",
    "- Balance, Pendulum and swing-up seeds 0-1 ran while the machine's 2 cores were shared with other jobs "
    "(load average 4-7), two runs side by side, so their wall times are pessimistic; swing-up seed 2 ran on a "
    "quiet machine (216 s), and `recede train` (the same preset and seed 0, identical returns) took 288 s "
    "there against 785 s shared. Every run used 1 torch thread.",
    "- Swing-up needs a long horizon at this budget: MPC with the *exact* model fails (the cart leaves the "
    "track) at horizon 25-40 with 100-200 samples and succeeds at 50, so the preset plans 50 steps ahead.",
    "- Oracle-model MPC: one episode of the real env with the exact model (1 particle) and the same iCEM budget.",
    "- Planning speed against mbrl-lib's PETS agent: `pets_planning_speed.py` -> `pets_planning_speed.md`.",
]


def report() -> None:
    runs = [json.loads(Path(p).read_text()) for p in sorted(glob.glob(str(RESULTS / "pets_*_s*.json")))]
    by_task: dict[str, list[dict]] = {}
    for r in runs:
        by_task.setdefault(r["task"], []).append(r)
    summary = {"machine": f"{platform.machine()}, {os.cpu_count()} cores (shared)", "runs": runs, "tasks": {}}
    lines = ["# PETS benchmarks (recede, CPU)", "",
             f"Machine: {summary['machine']}; torch {torch.__version__}. Each row is one seed; wall time covers "
             "fitting, planning and env steps. Episode 1 is the random seed episode.", "",
             "| task | target | seed | episodes | env steps | wall (s) | plan ms/step (median) | result | pass |",
             "|---|---|---|---|---|---|---|---|---|"]
    for task, rs in sorted(by_task.items()):
        for r in sorted(rs, key=lambda r: r["seed"]):
            if task == "balance":
                res = f"episode 5: {r['episode5_return']:.0f}; returns {r['returns']}"
            elif task == "pendulum":
                res = f"last-3 mean {r['last3_mean']:.1f}; returns {[round(x) for x in r['returns']]}"
            else:
                res = (f"final {r['final_return']:.1f}, best {r['best_return']:.1f}"
                       + (f"; oracle MPC {r['oracle_return']:.1f}" if "oracle_return" in r else "")
                       + f"; returns {[round(x) for x in r['returns']]}")
            ok = r.get("pass")
            ms = [m for m in r["plan_ms"] if m is not None]
            med = f"{float(np.median(ms)):.0f}" if ms else "-"
            lines.append(f"| {task} | {TASKS[task]['target']} | {r['seed']} | {r['episodes']} | {r['env_steps']} | "
                         f"{r['wall_s']} | {med} | {res} | {'yes' if ok else ('no' if ok is not None else '-')} |")
        summary["tasks"][task] = {"seeds": sorted(r["seed"] for r in rs)}
    lines += ["", "Budgets (the `default` preset of `recede.algos.pets_preset`; iCEM, TS-inf, 5 members, "
              "5 particles, known reward and termination):", ""]
    for task, rs in sorted(by_task.items()):
        c = rs[0]["config"]
        lines.append(f"- {task}: horizon {c['horizon']}, {c['samples']} samples x {c['iterations']} iterations, "
                     f"{c['particles']} particles, ensemble {c['members']} x {c['layers']} hidden layers of "
                     f"{c['hidden']}, fit: batch {c['batch_size']}, {c.get('min_steps', 0)}-{c['max_steps']} steps "
                     f"(early stopping), "
                     f"{c['seed_episodes']} random seed episode, torch threads {rs[0]['torch_threads']}.")
    lines += ["", "Summary over seeds:", ""]
    for task, rs in sorted(by_task.items()):
        if task == "balance":
            vals = [r["episode5_return"] for r in rs]
            lines.append(f"- balance: episode-5 return mean {np.mean(vals):.1f} over {len(rs)} seed(s); "
                         f"{sum(bool(r['pass']) for r in rs)}/{len(rs)} pass")
        elif task == "pendulum":
            vals = [r["last3_mean"] for r in rs]
            lines.append(f"- pendulum: last-3 mean {np.mean(vals):.1f} over {len(rs)} seed(s); "
                         f"{sum(bool(r['pass']) for r in rs)}/{len(rs)} pass")
        else:
            vals = [r["final_return"] for r in rs]
            orc = [r["oracle_return"] for r in rs if "oracle_return" in r]
            lines.append(f"- swingup: final return mean {np.mean(vals):.1f} over {len(rs)} seed(s) after "
                         f"{rs[0]['episodes']} episodes; oracle-model MPC at the same budget "
                         f"{np.mean(orc):.1f}" if orc else "")
    lines += ["", *NOTES]
    (RESULTS / "pets.json").write_text(json.dumps(summary, indent=2) + "\n")
    (RESULTS / "pets.md").write_text("\n".join(lines) + "\n")
    swing = by_task.get("swingup")
    if swing:
        sys.path.insert(0, str(HERE.parent / "src"))
        from recede.algos._plots import plot_learning_curve

        ref = next((r["oracle_return"] for r in swing if "oracle_return" in r), None)
        plot_learning_curve(RESULTS / "pets_swingup_curve.png", [], title="PETS, cartpole-swingup",
                            reference=ref, curves={"PETS": [r["returns"] for r in swing]})
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", choices=sorted(TASKS))
    add_sweep_options(ap, out="results/runs/pets_TASK_sweep_sSEEDS, custom_pets_... with --set or --episodes")
    ap.add_argument("--episodes", type=int, default=None, help="episodes in total (default: the task's)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of each run")
    ap.add_argument("--oracle", action="store_true", help="also measure oracle-model MPC (swing-up ceiling)")
    ap.add_argument("--set", nargs="*", default=[], help="preset overrides KEY=VALUE (the runs' --set, or the "
                    "option of recede train pets of that name)")
    ap.add_argument("--preset", choices=("default", "debug"), default="default", help=argparse.SUPPRESS)  # tests
    ap.add_argument("--results", type=Path, default=None, help=argparse.SUPPRESS)  # tests
    ap.add_argument("--report", action="store_true")
    args = ap.parse_args(argv)
    if args.results is not None:
        global RESULTS
        RESULTS = args.results
    if args.report:
        report()
        return
    if args.task is None:
        ap.error("--task is required unless --report")
    from recede._settings import parse_settings

    try:
        overrides = parse_settings(args.set)
    except ValueError as e:
        ap.error(str(e))
    records = train_seeds(args.task, args.seeds, args.episodes, args.oracle, overrides, threads=args.threads,
                          preset=args.preset, out=args.out, workers=args.workers, executor=args.executor)
    print(json.dumps([{k: v for k, v in r.items() if k not in ("config", "provenance")} for r in records]))


if __name__ == "__main__":
    main()
