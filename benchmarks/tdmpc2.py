"""TD-MPC2 learning benchmark on dm_control (``small`` preset, CPU): return at 20k environment steps.

    python benchmarks/tdmpc2.py --task balance --seeds 0 1 2    # results/tdmpc2_balance_mean_tau0.05_s{0,1,2}.json
    python benchmarks/tdmpc2.py --task balance --seeds 1 --execute sample --tau 0.01   # TD-MPC2's acting and τ
    python benchmarks/tdmpc2.py --task reacher --seeds 0 --time-limit 25   # stop after 25 min, record how far
    python benchmarks/tdmpc2.py --rescore RUN_DIR --final-eval 10  # more evaluation episodes of a finished run
    python benchmarks/tdmpc2.py --report                           # merge -> results/tdmpc2.{json,md,png}

Tasks and targets (issue 5); environment steps = agent steps x action repeat, as TD-MPC's curves count them:

- ``balance``: ``dmc:cartpole-balance``, return >= 900 at 20k steps (TD-MPC2 at 100k: 998). Action repeat 2
  (TD-MPC2's), the ``small`` preset as it is.
- ``reacher``: ``dmc:reacher-easy``, return >= 500 at 20k steps (TD-MPC at 20k: 536; TD-MPC2 at 100k: 937).
  TD-MPC's settings for the 20k figure the target comes from: action repeat 4, learning rate 1e-3 and its
  exploration schedule, MPPI's std floor falling from 0.5 to 0.05 over 100k env steps (TD-MPC2 repeats 2,
  learns at 3e-4 and keeps the floor at 0.05). ``--action-repeat 2 --set lr=3e-4 --set std_min_start=null``
  runs it as the balance task does.
- ``cup``: ``dmc:cup-catch``, no target of its own (TD-MPC at 20k: 376): the one-task run at the settings of the
  multi-task model that learns it with balance and reacher (``tdmpc2_multitask.py --tasks balance,reacher,cup``):
  action repeat 2, learning rate 1e-3, the std floor 0.5 -> 0.05.

``--set NAME=VALUE`` changes any other ``TDMPC2Config`` setting; each setting that differs from the preset lands
in the result's file name, and ``--report`` groups the runs by setting.

The seeds train as a ``recede sweep`` (``recede.sweep``): each is ``recede train tdmpc2 --env ENV --seed N --preset
PRESET --steps STEPS --eval-every E --execute X --action-repeat R --device D --set final_eval_episodes=F
--no-tensorboard`` (and ``--tau``, ``--seed-steps``, ``--minutes`` from ``--time-limit`` where given, the task's and
``--set``'s settings as the recipe's own options or ``--set``) in a run directory of its own, under
``benchmarks/results/runs/RESULT_sweep_sSEEDS/`` (RESULT: the result file's name without its seed; ``--out`` to
choose; an existing sweep there is resumed, ``--workers 2`` trains two seeds at once, ``--executor ray`` on Ray).
Each seed's result file is then written from its run directory, which also keeps its latest agent
(``checkpoints/latest``, rewritten after every episode).

The published curves come from /work/shared/reference-results/tdmpc2/ (the TD-MPC2 repository's results
folder, and TD-MPC's own curves as ``tdmpc1_*``). The "return at N steps" of a run is its last
noise-free evaluation (``--eval-every``, ``--final-eval``), else the mean of its last two training episodes (which carry
exploration noise). TD-MPC and TD-MPC2 evaluate 10 episodes; reacher's returns are all-or-nothing per episode
(~0 or ~950), so fewer episodes say little. ``--rescore DIR`` takes a finished run's directory (or an agent saved
with ``--save``) and evaluates its final agent on further episodes (seeds after those already recorded) up to
``--final-eval`` in all. Wall time (``wall_s``) is the run's training time: env steps, planning, updates and
periodic evaluations, not the final evaluation; each run sets ``torch.set_num_threads(--threads)``.
"""

from __future__ import annotations

import argparse
import csv
import glob
import json
import math
import os
import platform
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402
from _sweep import add_sweep_options, check_done, latest_state, sweep_name, train_sweep  # noqa: E402

from recede._io import atomic_write_json, load_checkpoint, read_json
from recede._settings import parse_settings

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
REFERENCE = Path(os.environ.get("RECEDE_REFERENCE", "/work/shared/reference-results/tdmpc2"))

TASKS = {
    "balance": dict(env="dmc:cartpole-balance", ref="cartpole-balance", target=900.0, action_repeat=2, settings={}),
    # TD-MPC's own settings for the figure the target comes from: action repeat 4, learning rate 1e-3 and its
    # exploration schedule (MPPI's std floor 0.5 -> 0.05 over 100k env steps)
    "reacher": dict(env="dmc:reacher-easy", ref="reacher-easy", target=500.0, action_repeat=4,
                    settings=dict(lr=1e-3, std_min_start=0.5)),
    # no issue target: the one-task run beside the multi-task model's cup-catch (tdmpc2_multitask.py), at that
    # model's settings (the reacher figure's, for the whole model) and action repeat 2
    "cup": dict(env="dmc:cup-catch", ref="cup-catch", target=None, action_repeat=2,
                settings=dict(lr=1e-3, std_min_start=0.5)),
}


# Seeds 0-4 are the ones settings were chosen on; from this seed on, runs check a choice on seeds nobody looked at.
FRESH_SEEDS = 5


# the script's own flags for these settings (``--set`` of one would contradict them)
_OWN = {"seed": "--seeds", "env": "--task", "steps": "--steps", "seed_steps": "--seed-steps",
        "eval_every": "--eval-every", "final_eval_episodes": "--final-eval", "max_minutes": "--time-limit",
        "execute": "--execute", "tau": "--tau", "action_repeat": "--action-repeat"}


def task_settings(task: str, preset: str, settings: dict | None = None) -> dict:
    """The task's settings with ``settings`` over them, less those equal to the preset's (one set to the preset's
    value is no other setting): what names a result and its runs' directories."""
    from recede.algos import tdmpc2_preset

    base = tdmpc2_preset(TASKS[task]["env"], preset).to_dict()
    return {k: v for k, v in sorted({**TASKS[task]["settings"], **(settings or {})}.items())
            if k not in base or v != base[k]}


def train_seeds(task: str, seeds: list[int], steps: int, threads: int, time_limit_min: float | None,
                seed_steps: int | None, eval_every: int, preset: str, device: str, final_eval: int = 0,
                execute: str = "mean", save: str | None = None, tau: float | None = None,
                action_repeat: int | None = None, settings: dict | None = None, *, out: Path | None = None,
                workers: int = 1, executor: str = "local") -> list[dict]:
    """Train every seed through ``recede sweep``'s library, each run ``recede train tdmpc2 --env ENV --seed N
    --preset PRESET --steps STEPS --eval-every E --execute X --action-repeat R --device D --set
    final_eval_episodes=F --no-tensorboard [--tau T] [--seed-steps K] [--minutes M]`` plus the task's and
    ``settings``' (the recipe's own option where it has one, else ``--set``) in a run directory of its own; then
    write each seed's result file from its run directory. ``out``: the sweep directory (default
    ``RESULTS/runs/RESULT_sweep_sSEEDS``; an existing sweep there is resumed). ``save``: also copy each seed's final
    agent there (``SAVE``, or ``SAVE/seed-N`` for several seeds), for ``--rescore``."""
    from recede.algos import tdmpc2_preset

    spec = TASKS[task]
    for name in settings or {}:
        if name in _OWN:
            raise SystemExit(f"--set {name}=...: use {_OWN[name]}")
    other = task_settings(task, preset, settings)
    repeat = spec["action_repeat"] if action_repeat is None else action_repeat
    flags = ["--preset", preset, "--steps", str(steps), "--eval-every", str(eval_every), "--execute", execute,
             "--action-repeat", str(repeat), "--device", device, "--set", f"final_eval_episodes={final_eval}",
             "--no-tensorboard"]
    if tau is not None:
        flags += ["--tau", f"{tau!r}"]
    if seed_steps is not None:
        flags += ["--seed-steps", str(seed_steps)]
    if time_limit_min is not None:
        flags += ["--minutes", f"{time_limit_min!r}"]
    given = dict(steps=steps, eval_every=eval_every, execute=execute, action_repeat=repeat,
                 final_eval_episodes=final_eval, max_minutes=time_limit_min, tau=tau, seed_steps=seed_steps)
    try:  # the runs' config: a bad setting fails here, before any run starts
        c = tdmpc2_preset(spec["env"], preset, **{k: v for k, v in given.items() if v is not None}, **other)
    except ValueError as e:
        raise SystemExit(str(e)) from None
    stem = result_path(task, execute, c.tau, 0, repeat, c.seed_steps, other).name.removesuffix("_s0.json")
    where = out if out is not None else RESULTS / "runs" / sweep_name(stem, seeds)
    result = train_sweep("tdmpc2", spec["env"], seeds, flags, where, settings=other, threads=threads,
                         workers=workers, executor=executor)
    records = []
    for seed, r in zip(seeds, result.runs, strict=True):
        if r.state != "done":
            continue
        res = seed_result(task, seed, Path(r.run_dir), preset=preset, steps=steps, threads=threads, device=device,
                          settings=other)
        atomic_write_json(result_file(res), res)
        records.append(res)
        if save:
            dest = Path(save) if len(seeds) == 1 else Path(save) / f"seed-{seed}"
            shutil.rmtree(dest, ignore_errors=True)
            shutil.copytree(Path(r.run_dir) / "checkpoints" / "latest", dest)
    check_done(result)
    return records


def seed_result(task: str, seed: int, run_dir: Path, *, preset: str, steps: int, threads: int, device: str,
                settings: dict) -> dict:
    """One seed's result (the keys the script has always written, and the run's directory and command) from its
    run directory: the metric rows, counters, training time and final evaluation of its latest checkpoint, and the
    model's size."""
    from recede.algos import TDMPC2

    spec = TASKS[task]
    state = latest_state(run_dir)
    agent = TDMPC2.load(run_dir)
    c = agent.config
    rows = state["metrics_rows"]  # as logged, non-finite numbers as null (as the result files have always had)
    final_evals = [float(x) for x in next(iter(state.get("final_eval_returns", {}).values()), [])]
    train = [r for r in rows if r["kind"] != "eval"]
    evals = [r for r in rows if r["kind"] == "eval"]
    mpc = [r for r in train if r["kind"] == "mpc"]
    final = float(evals[-1]["ret"]) if evals else float(np.mean([r["ret"] for r in train[-2:]]))
    wall = float(state["train_seconds"])
    env_steps = int(state["env_steps"])
    record = read_json(run_dir / "sweep_result.json") if (run_dir / "sweep_result.json").is_file() else {}
    return {
        "task": task, "env": spec["env"], "seed": seed, "preset": preset, "execute": c.execute, "steps_target": steps,
        "tau": c.tau, "action_repeat": agent.action_repeat, "seed_steps_setting": c.seed_steps,
        "seed_steps": agent.seed_steps, "settings": dict(sorted(settings.items())), "config": c.to_dict(),
        "env_steps": env_steps, "agent_steps": int(state["agent_steps"]), "updates": int(state["updates"]),
        "stopped_early": env_steps < steps, "final_return": final, "final_eval_returns": final_evals,
        "final_return_source": "eval" if evals else "mean of last 2 training episodes",
        "wall_s": wall, "env_steps_per_s": env_steps / wall,
        "planned_agent_steps_per_s": _mean(mpc, "agent_steps_per_s", skip_nan=False),
        "plan_ms": _mean(mpc, "plan_ms"), "update_ms": _mean(mpc, "update_ms"),
        "params": agent.model.num_parameters(), "target": spec["target"], "rows": rows,
        "machine": {"cpu": platform.processor() or platform.machine(), "threads": threads, "torch": torch.__version__,
                    "device": device},
        "run_dir": str(run_dir), "train_command": shlex.join(record.get("command", [])), "provenance": provenance(),
    }


def _mean(rows: list[dict], key: str, *, skip_nan: bool = True) -> float | None:
    """Mean of ``key`` over ``rows`` (``None`` without rows); null (non-finite) values are NaN, left out when
    ``skip_nan``."""
    if not rows:
        return None
    vals = [math.nan if r.get(key) is None else float(r[key]) for r in rows]
    return float(np.nanmean(vals) if skip_nan else np.mean(vals))


EVAL_SEED = 1_000_000  # TDMPC2.evaluate's default: episode i starts from seed EVAL_SEED + i


def result_path(task: str, execute: str, tau: float, seed: int, action_repeat: int = 2,
                seed_steps: int | None = None, settings: dict | None = None) -> Path:
    """``results/tdmpc2_TASK_ACTING_tauT[_arN][_seedK][_NAMEVALUE...]_sS.json``; action repeat 2, TD-MPC2's
    seed phase (``seed_steps=None``) and no other ``settings`` are left out of the name, as in the files that
    predate those options."""
    repeat = "" if action_repeat == 2 else f"_ar{action_repeat}"
    phase = "" if seed_steps is None else f"_seed{seed_steps}"
    other = "".join(f"_{k}{v:g}" if isinstance(v, float) else f"_{k}{v}" for k, v in sorted((settings or {}).items()))
    return RESULTS / f"tdmpc2_{task}_{execute}_tau{tau:g}{repeat}{phase}{other}_s{seed}.json"


def result_file(res: dict) -> Path:
    """Where the result ``res`` of :func:`run` is kept."""
    return result_path(res["task"], res["execute"], res["tau"], res["seed"], res["action_repeat"],
                       res["seed_steps_setting"], res.get("settings"))


def _result_of_agent(task: str, config: dict, action_repeat: int) -> Path:
    """The result file of the run whose agent has ``config``: the one recording that config, else (files that
    predate recording it) the one named by its seed, τ, acting, action repeat and seed phase."""
    for path in sorted(RESULTS.glob(f"tdmpc2_{task}_*_s{config['seed']}.json")):
        if json.loads(path.read_text()).get("config") == config:
            return path
    return result_path(task, config["execute"], config["tau"], config["seed"], action_repeat, config["seed_steps"])


def rescore(agent_dir: str, episodes: int, threads: int) -> dict:
    """Evaluate the final agent of a finished run (its run directory, or the agent saved with ``--save``) on more
    noise-free episodes.

    The agent must be the one the result file records (same env, seed, τ, acting, env steps and updates);
    episodes already recorded are kept and the new ones continue their seeds, so the result equals
    ``--final-eval episodes`` at the end of the run.
    """
    from recede.algos import TDMPC2

    torch.set_num_threads(threads)
    agent = TDMPC2.load(agent_dir)
    latest = Path(agent_dir) / "checkpoints" / "latest"  # a run directory's final agent
    # the step counts at saving (a loaded agent holds no replay data)
    saved = load_checkpoint(latest if latest.is_dir() else agent_dir)[1]
    c = agent.config
    task = next((t for t, spec in TASKS.items() if spec["env"] == c.env), None)
    if task is None:
        raise SystemExit(f"--rescore: {agent_dir} is an agent of {c.env!r}, not of a task here ({sorted(TASKS)})")
    path = _result_of_agent(task, c.to_dict(), agent.action_repeat)
    if not path.is_file():
        raise SystemExit(f"--rescore: no result file {path} for this agent ({c.env}, seed {c.seed}, τ {c.tau:g})")
    res = json.loads(path.read_text())
    if (res["env_steps"], res["updates"]) != (saved["env_steps"], saved["updates"]):
        raise SystemExit(f"--rescore: {path.name} records {res['env_steps']} env steps / {res['updates']} updates, "
                         f"the agent in {agent_dir} has {saved['env_steps']} / {saved['updates']}: "
                         "not the run's final agent")
    done = list(res["final_eval_returns"])
    if episodes <= len(done):
        raise SystemExit(f"--final-eval must exceed the {len(done)} episodes {path.name} already has, got {episodes}")
    start = time.perf_counter()
    more = agent.evaluate_returns(episodes - len(done), seed=EVAL_SEED + len(done))
    print(f"episodes {len(done)}..{episodes - 1}: {more}", flush=True)
    res["final_eval_returns"] = done + more
    res["final_return"] = float(np.mean(res["final_eval_returns"]))
    res["final_return_source"] = "eval"
    evals = [r for r in res["rows"] if r["kind"] == "eval"]
    if evals:
        evals[-1]["ret"] = res["final_return"]
    res["rescored"] = dict(agent=str(agent_dir), episodes_before=len(done), eval_s=time.perf_counter() - start)
    atomic_write_json(path, res)
    return res


def _reference(algo: str, task: str) -> tuple[np.ndarray, np.ndarray] | None:
    """Mean published return against env steps over seeds, or None if the file is absent."""
    names = {"tdmpc2": f"tdmpc2__{task}.csv", "tdmpc": f"tdmpc__{task}.csv", "tdmpc1": f"tdmpc1_{task}.csv"}
    path = REFERENCE / names[algo]
    if not path.is_file():
        return None
    by_step: dict[float, list[float]] = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            y = row.get("reward", row.get("return"))
            by_step.setdefault(float(row["step"]), []).append(float(y))
    xs = np.array(sorted(by_step))
    return xs, np.array([np.mean(by_step[x]) for x in xs])


def _at(ref: tuple[np.ndarray, np.ndarray] | None, step: float) -> float | None:
    if ref is None:
        return None
    xs, ys = ref
    near = np.abs(xs - step) <= 2_500  # a published point at (about) the same step, never an interpolation
    return float(ys[near][0]) if near.any() else None


def report() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recede.algos import tdmpc2_preset

    preset = tdmpc2_preset(TASKS["balance"]["env"], "small")
    found = [json.loads(Path(p).read_text()) for p in sorted(glob.glob(str(RESULTS / "tdmpc2_*_s*.json")))]
    runs = [r for r in found if "task" in r and "final_return" in r]  # not the other tdmpc2_* scripts' files
    if not runs:
        raise SystemExit("no results/tdmpc2_*_s*.json yet: run a task first")
    table = []
    fig, axes = plt.subplots(1, len(TASKS), figsize=(6 * len(TASKS), 4))
    for ax, (task, spec) in zip(np.atleast_1d(axes), TASKS.items(), strict=True):
        mine = [r for r in runs if r["task"] == task]
        refs = {a: _reference(a, spec["ref"]) for a in ("tdmpc2", "tdmpc", "tdmpc1")}
        for algo, ref in refs.items():
            if ref is not None:
                keep = ref[0] <= 110_000
                ax.plot(ref[0][keep], ref[1][keep], "--o", ms=4, label=f"{algo} (published points, mean of seeds)")
        # the preset as it is; runs at other settings are in the table only (they crowd the plot)
        current = [r for r in mine if r["tau"] == preset.tau and r["execute"] == preset.execute
                   and r.get("action_repeat", 2) == spec["action_repeat"] and r.get("seed_steps_setting") is None
                   and r.get("settings", {}) == spec["settings"]]
        for r in current:
            train = [x for x in r["rows"] if x["kind"] != "eval"]
            ax.plot([x["env_steps"] for x in train], [x["ret"] for x in train], "-o", ms=2, lw=0.8, alpha=0.7,
                    label=f"recede small, seed {r['seed']} (train episodes)")
            ev = [x for x in r["rows"] if x["kind"] == "eval"]
            if ev:
                ax.plot([x["env_steps"] for x in ev], [x["ret"] for x in ev], "k*", ms=7)
        if current:
            ax.plot([np.mean([r["env_steps"] for r in current])], [np.mean([r["final_return"] for r in current])],
                    "rD", ms=9, label=f"recede small, mean of {len(current)} seeds' evaluations")
        if spec["target"] is not None:
            ax.axhline(spec["target"], color="grey", lw=0.8, label=f"target {spec['target']:.0f} at 20k")
        ax.set_xlim(0, 105_000)
        extra = "".join(f", {k}={v:g}" for k, v in spec["settings"].items())
        ax.set_title(f"{spec['env']} (action repeat {spec['action_repeat']}{extra})")
        ax.set_xlabel(f"environment steps (recede: action repeat {spec['action_repeat']})")
        ax.set_ylabel("episode return")
        ax.legend(fontsize=7)
        for r in mine:
            table.append(dict(task=task, seed=r["seed"], execute=r["execute"], tau=r["tau"],
                              action_repeat=r.get("action_repeat", 2), seed_steps=r.get("seed_steps_setting"),
                              other=", ".join(f"{k}={v}" for k, v in r.get("settings", {}).items()) or "–",
                              env_steps=r["env_steps"],
                              final_return=r["final_return"], eval_episodes=len(r["final_eval_returns"]),
                              source=r["final_return_source"], target=spec["target"],
                              tdmpc2_published=_at(refs["tdmpc2"], r["env_steps"]),
                              tdmpc1_published=_at(refs["tdmpc1"], r["env_steps"]),
                              env_steps_per_s=r["env_steps_per_s"], plan_ms=r["plan_ms"], update_ms=r["update_ms"],
                              wall_min=r["wall_s"] / 60, stopped_early=r["stopped_early"]))
    fig.suptitle(f"TD-MPC2 (recede, small preset: τ={preset.tau:g}, acts with the {preset.execute}; CPU) beside the "
                 "published curves (TD-MPC2 repository results)")
    fig.tight_layout()
    fig.savefig(RESULTS / "tdmpc2.png", dpi=110)
    settings = _by_setting(table)
    atomic_write_json(RESULTS / "tdmpc2.json", {"settings": settings, "runs": table})

    def f(x: float | None, nd: int = 1) -> str:
        return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{nd}f}"

    def phase(n: int | None) -> str:
        return "TD-MPC2's" if n is None else f"{n} agent steps"

    head = ["| task | action repeat | seed phase | τ | acts with | other settings | seeds | mean return | min | max "
            "| target | TD-MPC published (mean of 5 seeds) |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for g in settings:
        head.append(f"| {g['task']} | {g['action_repeat']} | {phase(g['seed_steps'])} | {g['tau']:g} | {g['execute']} "
                    f"| {g['other']} | {', '.join(map(str, g['seeds']))} "
                    f"| **{f(g['mean_return'])}** | {f(g['min_return'])} | {f(g['max_return'])} "
                    f"| {f(g['target'], 0)} | {f(g['tdmpc1_published'])} |")
    lines = ["| task | action repeat | seed phase | τ | seed | acts with | other settings | env steps | return "
             "| (from) | eval episodes | target | TD-MPC2 published | TD-MPC published | env steps/s | plan ms "
             "| update ms | wall min | stopped early |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for t in sorted(table, key=_setting_order):
        lines.append(f"| {t['task']} | {t['action_repeat']} | {phase(t['seed_steps'])} | {t['tau']:g} | {t['seed']} "
                     f"| {t['execute']} | {t['other']} "
                     f"| {t['env_steps']} | {f(t['final_return'])} | {t['source']} | {t['eval_episodes']} | "
                     f"{f(t['target'], 0)} | {f(t['tdmpc2_published'])} | {f(t['tdmpc1_published'])} | "
                     f"{f(t['env_steps_per_s'], 2)} | {f(t['plan_ms'], 0)} | {f(t['update_ms'], 0)} | "
                     f"{f(t['wall_min'])} | {t['stopped_early']} |")
    (RESULTS / "tdmpc2.md").write_text(
        "# TD-MPC2, small preset, CPU\n\nPublished values (mean over seeds) at the same env steps from "
        "the TD-MPC2 repository's results (TD-MPC's own curves for the TD-MPC column); – where the "
        "published curve has no point within 2.5k steps (TD-MPC2's curves are sampled every 100k; TD-MPC's "
        "every 20k). Published: TD-MPC at 20k reacher-easy 536; TD-MPC2 at 100k reacher-easy 937, "
        "cartpole-balance 998. Acts with: `sample` = one elite drawn by its MPPI weight (TD-MPC2), `mean` = "
        "the weighted mean. τ: EMA rate of the target Q heads (TD-MPC2's 0.01; the small preset's 0.05). Action "
        "repeat: physics steps per agent step (env steps = agent steps × it). Seed phase: agent steps of random "
        "actions before the first update (TD-MPC2's: max(1000, 5 episodes)). Other settings: those that differ "
        "from the small preset (–: none).\n\n"
        "Each setting over its seeds (the published figures are means over seeds, each seed's the mean of 10 "
        "evaluation episodes):\n\n" + "\n".join(head) + "\n\nEach run:\n\n"
        + "\n".join(lines) + "\n\n![curves](tdmpc2.png)\n")
    print("\n".join(head + [""] + lines))


def _setting_order(t: dict) -> tuple:
    return (t["task"], -t["action_repeat"], t["seed_steps"] or 0, -t["tau"], t["execute"], t["other"], t["seed"])


def _by_setting(table: list[dict]) -> list[dict]:
    """Runs grouped by setting (task, action repeat, seed phase, τ, acting): the seeds, and the mean / min / max
    of their returns."""
    groups: dict[tuple, list[dict]] = {}
    for t in sorted(table, key=_setting_order):
        # seeds from FRESH_SEEDS on were never looked at while choosing settings: they are a group of their own
        other = t["other"] + (" (fresh seeds)" if t["seed"] >= FRESH_SEEDS else "")
        groups.setdefault((t["task"], t["action_repeat"], t["seed_steps"], t["tau"], t["execute"], other),
                          []).append(t)
    out = []
    for (task, repeat, seed_steps, tau, execute, other), runs in groups.items():
        rets = [r["final_return"] for r in runs]
        out.append(dict(task=task, action_repeat=repeat, seed_steps=seed_steps, tau=tau, execute=execute, other=other,
                        seeds=sorted(r["seed"] for r in runs),
                        mean_return=float(np.mean(rets)), min_return=float(np.min(rets)),
                        max_return=float(np.max(rets)), target=runs[0]["target"],
                        tdmpc1_published=runs[0]["tdmpc1_published"]))
    return out


def _parse_settings(parser: argparse.ArgumentParser, pairs: list[str]) -> dict:
    """``--set`` pairs as settings (:func:`recede._settings.parse_settings`); a malformed pair is a usage error."""
    try:
        return parse_settings(pairs)
    except ValueError as e:
        parser.error(str(e))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=sorted(TASKS))
    add_sweep_options(p, out="results/runs/RESULT_sweep_sSEEDS, RESULT the result file's name without _sN")
    p.add_argument("--steps", type=int, default=20_000, help="environment steps (agent steps x action repeat)")
    p.add_argument("--seed-steps", type=int, default=None, help="random agent steps first (default: TD-MPC2's)")
    p.add_argument("--eval-every", type=int, default=0, help="noise-free evaluation every N env steps (0: never)")
    p.add_argument("--final-eval", type=int, default=10,
                   help="noise-free evaluation episodes at the end (TD-MPC and TD-MPC2 evaluate 10; 0: none)")
    p.add_argument("--time-limit", type=float, default=None,
                   help="stop training before an episode that would end after this many minutes of the run's "
                        "training (recede train tdmpc2 --minutes), then the final evaluation")
    p.add_argument("--threads", type=int, default=1, help="torch threads of each run")
    p.add_argument("--preset", default="small", choices=["small", "default", "debug"])
    p.add_argument("--device", default="cpu")
    p.add_argument("--execute", default="mean", choices=["sample", "mean"],
                   help="act with an elite drawn by its MPPI weight (TD-MPC2) or with the weighted mean")
    p.add_argument("--save", default=None, help="also copy each seed's final agent here (SAVE/seed-N for several "
                   "seeds); its run directory keeps it anyway (checkpoints/latest)")
    p.add_argument("--action-repeat", type=int, default=None,
                   help="physics steps per agent step (default: the task's, see TASKS)")
    p.add_argument("--tau", type=float, default=None, help="EMA rate of the target Q heads (default: the preset's)")
    p.add_argument("--set", metavar="NAME=VALUE", action="append", default=[],
                   help="any other TDMPC2Config setting (e.g. --set lr=1e-3); kept in the result and its file name")
    p.add_argument("--rescore", metavar="DIR", default=None,
                   help="evaluate a finished run's final agent (its run directory, or DIR of --save) up to "
                        "--final-eval episodes in all")
    p.add_argument("--results", type=Path, default=None, help=argparse.SUPPRESS)  # tests
    p.add_argument("--report", action="store_true")
    a = p.parse_args(argv)
    if a.results is not None:
        global RESULTS
        RESULTS = a.results
    if a.report:
        report()
        return
    if a.rescore:
        res = rescore(a.rescore, a.final_eval, a.threads)
        print(json.dumps({k: v for k, v in res.items() if k != "rows"}))
        return
    if a.task is None:
        p.error("--task is required (or --report, --rescore)")
    records = train_seeds(a.task, a.seeds, a.steps, a.threads, a.time_limit, a.seed_steps, a.eval_every, a.preset,
                          a.device, a.final_eval, a.execute, a.save, a.tau, a.action_repeat,
                          _parse_settings(p, a.set), out=a.out, workers=a.workers, executor=a.executor)
    print(json.dumps([{k: v for k, v in r.items() if k not in ("rows", "config", "provenance")} for r in records]))


if __name__ == "__main__":
    main()
