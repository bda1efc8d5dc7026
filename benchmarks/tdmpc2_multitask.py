"""Multi-task TD-MPC2 benchmark (issue 18): one ``small`` model for dm_control tasks of different embodiments, 20k
environment steps per task, beside the one-task runs at the same per-task budget (benchmarks/tdmpc2.py).

    python benchmarks/tdmpc2_multitask.py --seed 0                          # balance + reacher, the full model
    python benchmarks/tdmpc2_multitask.py --seed 0 --set per_task_input=false  # TD-MPC2's shared first encoder layer
    python benchmarks/tdmpc2_multitask.py --seed 0 --ablation no-mask       # padded action dims left free
    python benchmarks/tdmpc2_multitask.py --seed 0 --ablation no-embedding  # no task embedding (task_dim=0)
    python benchmarks/tdmpc2_multitask.py --seed 0 --ablation policy-mask   # the mask in the policy alone
    python benchmarks/tdmpc2_multitask.py --seed 0 --tasks balance,reacher,pendulum   # a third embodiment
    python benchmarks/tdmpc2_multitask.py --report                 # merge -> results/tdmpc2_multitask.{json,md,png}
    python benchmarks/tdmpc2_multitask.py --seed 0 --run-dir runs/mt_s0   # durable: the same command resumes it

Tasks (observation / action sizes): ``balance`` = dmc:cartpole-balance (5 / 1), ``reacher`` = dmc:reacher-easy (6 / 2),
``pendulum`` = dmc:pendulum-swingup (3 / 1), ``cup`` = dmc:cup-catch (8 / 2). Targets (issue 18): balance >= 850,
reacher >= 500 at 20k env steps per task, 3 seeds; the third task has none (it is run once the two-task run meets
its targets). cup-catch's one-task figure is ``benchmarks/tdmpc2.py --task cup`` (this script's settings, alone).

Settings: the ``small`` preset, each task at the action repeat of its one-task figure (balance 2, reacher 4; the
third tasks TD-MPC2's 2), and the reacher figure's learning rate 1e-3 and std-floor schedule 0.5 -> 0.05 (one
setting for the whole model; balance's one-task 950 is at 3e-4 without the schedule, 935 with the schedule).
Episodes alternate between the tasks (round-robin), so each task gets 20k env steps, its own one-task agent
steps (balance 10k, reacher 5k) and one update per agent step; the seed phase is each task's one-task one (5
episodes), in all. Batches are drawn uniformly over all stored steps, so a task's share of them is its share of the
agent steps (balance 2/3, reacher 1/3): each task gets as many sampled sequences as in its one-task run.
``--set NAME=VALUE`` changes any other setting (kept in the result and its name).

Each task's figure is the mean of ``--final-eval`` (10) noise-free episodes at the end, as in benchmarks/tdmpc2.py.
The full model is recede's default, whose encoder has one first layer per task (``per_task_input``); with
``--set per_task_input=false`` it has TD-MPC2's one shared layer (the report's "shared" rows; the runs made before
the option existed had it, the ablations below among them). Ablations on the same seeds: ``no-mask``
(``action_mask=False``: the policy, MPPI and the seed actions leave a smaller embodiment's padded dims free, the env
ignores them), ``no-embedding`` (``task_dim=0``: tasks told apart
only by their observations) and ``policy-mask`` (``action_mask="policy"``, the mask's parts apart: the policy's mean,
std, noise and entropy masked as in the full model, MPPI's samples, the executed and the seed actions free, so the
replay's padded dims vary as without the mask). ``--report`` puts every variant beside the one-task figures of
results/tdmpc2.json (the same settings' groups).
"""

from __future__ import annotations

import argparse
import glob
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402

from recede._io import atomic_write_json
from recede._settings import parse_settings

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

# name -> env, action repeat, target at 20k env steps, and the benchmarks/tdmpc2.py group of its one-task figure
TASKS = {
    "balance": dict(env="dmc:cartpole-balance", action_repeat=2, target=850.0,
                    single=dict(task="balance", action_repeat=2, tau=0.05, execute="mean", other="–")),
    "reacher": dict(env="dmc:reacher-easy", action_repeat=4, target=500.0,
                    single=dict(task="reacher", action_repeat=4, tau=0.05, execute="mean",
                                other="lr=0.001, std_min_start=0.5")),
    "pendulum": dict(env="dmc:pendulum-swingup", action_repeat=2, target=None, single=None),
    "cup": dict(env="dmc:cup-catch", action_repeat=2, target=None,
                single=dict(task="cup", action_repeat=2, tau=0.05, execute="mean",
                            other="lr=0.001, std_min_start=0.5")),
}
DEFAULT_TASKS = ("balance", "reacher")
SETTINGS = dict(lr=1e-3, std_min_start=0.5)  # the reacher figure's, for the whole model
ABLATIONS = {"none": {}, "no-mask": dict(action_mask=False), "no-embedding": dict(task_dim=0),
             "policy-mask": dict(action_mask="policy")}
EVAL_SEED = 1_000_000  # TDMPC2.evaluate's default: episode i starts from seed EVAL_SEED + i
STEPS_PER_TASK = 20_000
TARGET_SEEDS = 3  # the targets hold over this many seeds (issue 18)
# results marked ``"std_floor_clock": "all tasks"`` were made before commit b4e0545, when the std-floor schedule
# counted the env steps of all tasks (so it fell twice as fast in a two-task run); their rows are kept, labelled
OLD_FLOOR = "std floor on all tasks' steps (before b4e0545)"


def run(tasks: tuple[str, ...], seed: int, steps_per_task: int, *, ablation: str = "none", preset: str = "small",
        threads: int = 1, time_limit_min: float | None = None, final_eval: int = 10, device: str = "cpu",
        settings: dict | None = None, run_dir: str | Path | None = None) -> dict:
    """One multi-task run; with ``run_dir`` it is durable (a checkpoint after every episode) and a later call with
    the same ``run_dir`` and settings resumes it where it stopped (``wall_s`` is then this call's only)."""
    from recede.algos import TDMPC2, tdmpc2_preset

    torch.set_num_threads(threads)
    env = ",".join(TASKS[t]["env"] for t in tasks)
    steps = steps_per_task * len(tasks)
    base = tdmpc2_preset(env, preset).to_dict()
    given = {**SETTINGS, **(settings or {})}
    other = {k: v for k, v in given.items() if k not in base or v != base[k]}
    overrides = dict(seed=seed, steps=steps, action_repeat=[TASKS[t]["action_repeat"] for t in tasks],
                     final_eval_episodes=0, **other, **ABLATIONS[ablation])
    config = tdmpc2_preset(env, preset, **overrides)
    resume = run_dir is not None and (Path(run_dir) / "config.json").is_file()
    agent = TDMPC2(config=None if resume else config, run_dir=run_dir, resume=resume, tensorboard=False,
                   device=device)
    if resume and agent.config.to_dict() != config.to_dict():
        differ = sorted(k for k, v in config.to_dict().items() if agent.config.to_dict().get(k) != v)
        agent.close()
        raise SystemExit(f"--run-dir {run_dir}: holds a run of other settings ({', '.join(differ)}); "
                         "give another folder or the same settings")
    resumed_at = agent.env_steps
    if resume:
        print(f"resuming {run_dir} at {resumed_at} of {steps} env steps", flush=True)
    start = time.perf_counter()
    deadline = None if time_limit_min is None else start + 60 * time_limit_min
    stopped_early = False
    while agent.env_steps < steps:
        # one episode at a time so that a wall-clock limit ends between episodes
        nxt = len(agent.buffer) % len(tasks)
        agent.learn(min(steps, agent.env_steps + agent.episode_limits[nxt] * agent.action_repeats[nxt]))
        r = agent.metrics[-1]
        print(f"[{time.perf_counter() - start:7.1f}s] {r['kind']:5s} ep {r['episode']} {r['task']:22s} return "
              f"{r['ret']:7.1f} env steps {r['env_steps']} ({r.get('agent_steps_per_s', float('nan')):.2f} agent "
              f"steps/s)", flush=True)
        if deadline is not None and time.perf_counter() + r.get("episode_s", 0.0) > deadline:
            stopped_early = agent.env_steps < steps
            break
    wall = time.perf_counter() - start
    per_task = {}
    for name, key in zip(agent.tasks, tasks, strict=True):
        evals = agent.evaluate_returns(final_eval, seed=EVAL_SEED, task=name) if final_eval else []
        train = [r for r in agent.metrics if r["kind"] != "eval" and r["task"] == name]
        mpc = [r for r in train if r["kind"] == "mpc"]
        # the agent's count from its replay, not the metrics rows: an episode cut short by a stop (kept, marked
        # interrupted, and counted in the run's env steps) has no row
        index = agent.tasks.index(name)
        env_steps = agent.task_env_steps()[index]
        agent_steps = env_steps // agent.action_repeats[index]
        final = float(np.mean(evals or [r["ret"] for r in train[-2:]])) if evals or train else float("nan")
        per_task[key] = dict(env=name, env_steps=env_steps, agent_steps=agent_steps,
                             action_repeat=agent.action_repeats[index],
                             discount=agent.discounts[index], final_return=final,
                             final_eval_returns=evals,
                             final_return_source="eval" if evals else "mean of last 2 training episodes",
                             target=TASKS[key]["target"],
                             plan_ms=float(np.nanmean([r["plan_ms"] for r in mpc])) if mpc else None)
        print(f"{name}: final return {final:.1f} ({evals})", flush=True)
    res = {
        "tasks": list(tasks), "envs": list(agent.tasks), "seed": seed, "preset": preset, "ablation": ablation,
        "steps_per_task": steps_per_task, "settings": dict(sorted(other.items())), "config": agent.config.to_dict(),
        "env_steps": agent.env_steps, "agent_steps": agent.agent_steps, "updates": agent.updates,
        "seed_steps": agent.seed_steps, "stopped_early": stopped_early, "resumed_at_env_steps": resumed_at,
        "per_task": per_task,
        "wall_s": wall, "env_steps_per_s": (agent.env_steps - resumed_at) / wall if wall > 0 else None,
        "params": agent.model.num_parameters(), "rows": agent.metrics,
        "machine": {"cpu": platform.processor() or platform.machine(), "threads": threads, "torch": torch.__version__,
                    "device": device},
        "provenance": provenance(),
    }
    agent.close()
    return res


def result_path(tasks: tuple[str, ...] | list[str], ablation: str, seed: int, settings: dict | None = None,
                preset: str = "small") -> Path:
    """``results/tdmpc2_multitask_TASK+TASK_ABLATION[_NAMEVALUE...][_PRESET]_sS.json``."""
    other = "".join(f"_{k}{v:g}" if isinstance(v, float) else f"_{k}{v}" for k, v in sorted((settings or {}).items()))
    size = "" if preset == "small" else f"_{preset}"
    return RESULTS / f"tdmpc2_multitask_{'+'.join(tasks)}_{ablation}{other}{size}_s{seed}.json"


def per_task_input(res: dict) -> bool:
    """Whether a result's model had one first encoder layer per task: ``None`` (the default) or ``True`` in its
    config; a result made before the option existed has none there and had the shared layer."""
    return res["config"].get("per_task_input", False) is not False


def result_file(res: dict) -> Path:
    """The result's path: its settings other than the benchmark's in the name, a per-task first layer as
    ``per_task_inputTrue`` whether given or the default (so that the shared-layer results keep their names)."""
    extra = {k: v for k, v in res["settings"].items() if SETTINGS.get(k) != v and k != "per_task_input"}
    if per_task_input(res):
        extra["per_task_input"] = True
    return result_path(res["tasks"], res["ablation"], res["seed"], extra, res["preset"])


def _single_task_figures() -> dict[str, dict]:
    """The one-task figure of each task from results/tdmpc2.json (its group of the same settings), if any."""
    path = RESULTS / "tdmpc2.json"
    if not path.is_file():
        return {}
    groups = json.loads(path.read_text()).get("settings", [])
    out = {}
    for key, spec in TASKS.items():
        want = spec["single"]
        if want is None:
            continue
        for g in groups:
            if all(g.get(k) == v for k, v in want.items()) and g.get("seed_steps") is None:
                out[key] = dict(mean_return=g["mean_return"], seeds=g["seeds"])
    return out


def _train_s(res: dict) -> float:
    """Seconds a result's training took: ``wall_s``, or for a resumed run (whose ``wall_s`` is its last call's only)
    the sum of its episodes' times over every call."""
    if not res.get("resumed_at_env_steps"):
        return res["wall_s"]
    return float(sum(r.get("episode_s") or 0.0 for r in res["rows"] if r["kind"] != "eval"))


def report() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [json.loads(Path(p).read_text()) for p in sorted(glob.glob(str(RESULTS / "tdmpc2_multitask_*_s*.json")))]
    if not runs:
        raise SystemExit("no results/tdmpc2_multitask_*_s*.json yet: run a seed first")
    single = _single_task_figures()
    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        other = ", ".join(f"{k}={v}" for k, v in r["settings"].items()
                          if SETTINGS.get(k) != v and k != "per_task_input") or "–"
        if r.get("std_floor_clock", "per task") != "per task":  # results made before commit b4e0545
            other = OLD_FLOOR if other == "–" else f"{other}, {OLD_FLOOR}"
        first = "per task" if per_task_input(r) else "shared"
        groups.setdefault(("+".join(r["tasks"]), r["ablation"], first, other, r["preset"]), []).append(r)
    table = []
    for (tasks, ablation, first, other, preset), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        for key in tasks.split("+"):
            rets = [r["per_task"][key]["final_return"] for r in rs]
            table.append(dict(tasks=tasks, ablation=ablation, first_layer=first, other=other, preset=preset, task=key,
                              seeds=[r["seed"] for r in rs], returns=rets, mean_return=float(np.mean(rets)),
                              min_return=float(np.min(rets)), max_return=float(np.max(rets)),
                              target=TASKS[key]["target"], single_task=single.get(key, {}).get("mean_return"),
                              single_task_seeds=single.get(key, {}).get("seeds"),
                              env_steps=[r["per_task"][key]["env_steps"] for r in rs],
                              wall_min=float(np.mean([_train_s(r) for r in rs])) / 60,
                              stopped_early=any(r["stopped_early"] for r in rs)))
    # what an ablation costs: the return of the model without it minus its own, paired by seed (the same tasks,
    # other settings and preset), over the seeds both have: an ablation's against the full model of the same first
    # encoder layer, the shared layer's against the per-task one
    full = {(t["tasks"], t["first_layer"], t["other"], t["preset"], t["task"]):
            dict(zip(t["seeds"], t["returns"], strict=True)) for t in table if t["ablation"] == "none"}
    for t in table:
        if t["ablation"] != "none":
            ref = full.get((t["tasks"], t["first_layer"], t["other"], t["preset"], t["task"]), {})
        elif t["first_layer"] == "shared":
            ref = full.get((t["tasks"], "per task", t["other"], t["preset"], t["task"]), {})
        else:
            ref = {}
        paired = [(s, ref[s] - r) for s, r in zip(t["seeds"], t["returns"], strict=True) if s in ref]
        t["cost_seeds"] = [s for s, _ in paired]
        t["cost"] = float(np.mean([c for _, c in paired])) if paired else None
    atomic_write_json(RESULTS / "tdmpc2_multitask.json", {"runs": table})

    def f(x: float | None, nd: int = 1) -> str:
        return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"

    def met(t: dict) -> str:
        if t["target"] is None:
            return "–"
        if t["mean_return"] < t["target"]:
            return "missed"
        n = len(t["seeds"])  # the targets are over TARGET_SEEDS seeds
        return "met" if n >= TARGET_SEEDS else f"above, {n} of {TARGET_SEEDS} seeds"

    def cost_seeds(t: dict) -> str:
        return f" (seeds {', '.join(map(str, t['cost_seeds']))})" if t["cost"] is not None else ""

    lines = ["| tasks | ablation | first encoder layer | other settings | task | seeds | mean return | min | max | "
             "target | | one-task (seeds) | ablation costs | wall min |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in table:
        lines.append(f"| {t['tasks']} | {t['ablation']} | {t['first_layer']} | {t['other']} | {t['task']} | "
                     f"{', '.join(map(str, t['seeds']))} | **{f(t['mean_return'])}** | {f(t['min_return'])} | "
                     f"{f(t['max_return'])} | {f(t['target'], 0)} | {met(t)} | {f(t['single_task'])} "
                     f"({', '.join(map(str, t['single_task_seeds'] or [])) or '–'}) | {f(t['cost'])}{cost_seeds(t)} | "
                     f"{f(t['wall_min'])} |")
    (RESULTS / "tdmpc2_multitask.md").write_text(
        "# Multi-task TD-MPC2, small preset, CPU\n\nOne model for all the tasks of a row group, 20k env steps per task "
        "(episodes round-robin), each task's return the mean of 10 noise-free evaluation episodes at the end; "
        "the one-task column is benchmarks/tdmpc2.py's figure at the same per-task budget and action repeat. "
        "The full model's encoder has one first layer per task (recede's default); `shared` is TD-MPC2's one "
        "shared first layer (`per_task_input=false`). Ablations: `no-mask` leaves a smaller embodiment's padded "
        "action dims free; `no-embedding` has no task embedding; `policy-mask` masks the policy alone (planned, "
        "executed and seed actions free); their cost is the return of the full model of the same first layer minus "
        "theirs, the shared layer's cost the per-task layer's return minus its own, paired by seed (the seeds in "
        "brackets).\n\n"
        + "\n".join(lines)
        + "\n\n![curves](tdmpc2_multitask.png)\n")
    keys = list(dict.fromkeys(t["task"] for t in table))
    fig, axes = plt.subplots(1, len(keys), figsize=(6 * len(keys), 4))
    for ax, key in zip(np.atleast_1d(axes), keys, strict=True):
        for (tasks, ablation, first, other, _preset), rs in groups.items():
            if key not in tasks.split("+"):
                continue
            for r in rs:
                train = [x for x in r["rows"] if x["kind"] != "eval" and x.get("task") == TASKS[key]["env"]]
                # the task's own env steps: its episodes' lengths times its action repeat
                repeat = r["per_task"][key]["action_repeat"]
                xs = np.cumsum([x["length"] * repeat for x in train])
                ax.plot(xs, [x["ret"] for x in train], lw=0.8, alpha=0.7,
                        label=f"{tasks} {ablation}, {first} first layer{'' if other == '–' else ' ' + other}, "
                              f"seed {r['seed']}")
        if TASKS[key]["target"] is not None:
            ax.axhline(TASKS[key]["target"], color="grey", lw=0.8, label="target")
        if key in single:
            ax.axhline(single[key]["mean_return"], color="k", ls="--", lw=0.8, label="one-task (mean of seeds)")
        ax.set_title(f"{TASKS[key]['env']} (action repeat {TASKS[key]['action_repeat']})")
        ax.set_xlabel("the task's environment steps")
        ax.set_ylabel("training episode return")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(RESULTS / "tdmpc2_multitask.png", dpi=110)
    print("\n".join(lines))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", default=",".join(DEFAULT_TASKS),
                   help=f"comma-separated, of {', '.join(TASKS)} (default {','.join(DEFAULT_TASKS)})")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps-per-task", type=int, default=STEPS_PER_TASK)
    p.add_argument("--ablation", choices=sorted(ABLATIONS), default="none")
    p.add_argument("--final-eval", type=int, default=10, help="noise-free evaluation episodes per task at the end")
    p.add_argument("--time-limit", type=float, default=None,
                   help="stop training before an episode that would end after this many minutes")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--preset", default="small", choices=["small", "default", "debug"])
    p.add_argument("--device", default="cpu")
    p.add_argument("--run-dir", default=None,
                   help="keep the run in this folder (a checkpoint after every episode); rerunning the same command "
                        "resumes it")
    p.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="any other TDMPC2Config setting (e.g. --set tau=0.01); kept in the result and its file name")
    p.add_argument("--report", action="store_true")
    a = p.parse_args()
    if a.report:
        report()
        return
    tasks = tuple(t.strip() for t in a.tasks.split(","))
    unknown = [t for t in tasks if t not in TASKS]
    if unknown or len(set(tasks)) != len(tasks) or len(tasks) < 2:
        p.error(f"--tasks: two or more distinct of {', '.join(TASKS)}, got {a.tasks!r}")
    try:
        settings = parse_settings(a.set)
    except ValueError as e:
        p.error(str(e))
    res = run(tasks, a.seed, a.steps_per_task, ablation=a.ablation, preset=a.preset, threads=a.threads,
              time_limit_min=a.time_limit, final_eval=a.final_eval, device=a.device, settings=settings,
              run_dir=a.run_dir)
    atomic_write_json(result_file(res), res)
    print(json.dumps({k: v for k, v in res.items() if k != "rows"}))


if __name__ == "__main__":
    main()
