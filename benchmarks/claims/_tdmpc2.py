"""The trained TD-MPC2 agents that claims 2 and 6 measure (one run directory per seed, found or trained, shared),
and the parts machinery of those two scripts.

``runs(args)`` gives ``{seed: {"run": dir, "checkpoints": [(name, env steps), ...]}}``: the run
``tdmpc2_<task>_s<seed>`` under ``--tdmpc2-runs`` (default ``benchmarks/results/runs/``) as it is where it has
reached its steps, resumed where it stopped early, trained where it is missing. A run is ``benchmarks/tdmpc2.py``'s
task (its env, action repeat and settings; reacher-easy: action repeat 4, learning rate 1e-3, std floor 0.5 → 0.05
over 100k env steps) with the ``small`` preset, 20k env steps, no evaluations of its own, and a checkpoint kept every
``KEEP_EVERY`` env steps (``checkpoints/at<N>``: the models along training). ``--quick`` trains the ``debug`` preset
for 400 env steps in a temporary folder (or under ``--tdmpc2-runs`` as ``tdmpc2_<task>_debug_s<seed>``).

``evaluate_episodes(agent, act, reset, ...)`` plays noise-free episodes on fresh envs of the agent's task, timing each
action; both claims evaluate on the same episodes (reset seeds ``EVAL_SEED + i``, those of a run's final
evaluation). ``run_parts`` runs a script's ``--parts``, keeps the other parts of its last result file and adds up
the seeds of a ``tdmpc2`` part measured with the same settings (so one process per seed, run side by side once
the runs are trained, gives one result).
"""

from __future__ import annotations

import argparse
import atexit
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from _plot import figure
from _run import HERE, previous, publish, write
from tdmpc2 import TASKS  # benchmarks/tdmpc2.py's tasks: env, action repeat, settings

RUNS = HERE.parent / "results" / "runs"
KEEP_EVERY = 4_000
EVAL_SEED = 1_000_000
QUICK_STEPS, QUICK_KEEP_EVERY, QUICK_MAX_STEPS = 400, 200, 10


def add_arguments(p: argparse.ArgumentParser, *, episodes: int) -> None:
    p.add_argument("--tdmpc2-task", choices=sorted(TASKS), default="reacher",
                   help="benchmarks/tdmpc2.py's task (reacher: dmc:reacher-easy; balance: dmc:cartpole-balance)")
    p.add_argument("--tdmpc2-runs", type=Path, default=None,
                   help=f"where the runs tdmpc2_<task>_s<seed> are found or trained (default {RUNS}; --quick: a "
                        "temporary folder)")
    p.add_argument("--tdmpc2-episodes", type=int, default=episodes, help="evaluation episodes per point")


def config(task: str, seed: int, quick: bool) -> Any:
    from recede.algos import tdmpc2_preset

    spec = TASKS[task]
    size = dict(steps=QUICK_STEPS, keep_every=QUICK_KEEP_EVERY) if quick else dict(keep_every=KEEP_EVERY)
    return tdmpc2_preset(spec["env"], "debug" if quick else "small", seed=seed, action_repeat=spec["action_repeat"],
                         eval_every=0, final_eval_episodes=0, **size, **spec["settings"])


def runs(args: argparse.Namespace) -> dict[int, dict]:
    """``{seed: {"run": run directory, "checkpoints": [(name, env steps), ...]}}`` for every seed in
    ``args.seeds``, each run found finished, resumed or trained. The checkpoints are the models along training:
    the kept ``at<N>`` ones, and ``latest`` where it is later than the last of them."""
    from recede.algos import TDMPC2

    where = args.tdmpc2_runs
    if where is None and args.quick:
        where = Path(tempfile.mkdtemp(prefix="claims_tdmpc2_"))
        atexit.register(shutil.rmtree, where, ignore_errors=True)
    where = where or RUNS
    out = {}
    for seed in args.seeds:
        d = where / f"tdmpc2_{args.tdmpc2_task}{'_debug' if args.quick else ''}_s{seed}"
        resume = (d / "config.json").is_file()
        agent = TDMPC2(config=None if resume else config(args.tdmpc2_task, seed, args.quick), run_dir=d,
                       resume=resume)
        if agent.env_steps < agent.config.steps:
            print(f"TD-MPC2 seed {seed}: {'resuming' if resume else 'training'} {d} at {agent.env_steps} of "
                  f"{agent.config.steps} env steps", flush=True)
            t0 = time.perf_counter()
            agent.learn()
            print(f"  trained in {time.perf_counter() - t0:.0f} s", flush=True)
        kept = [(n, int(n[2:])) for n in agent.run.checkpoints() if n.startswith("at") and n[2:].isdigit()]
        if not kept or agent.env_steps > kept[-1][1]:
            kept.append(("latest", agent.env_steps))
        agent.close()
        out[seed] = {"run": d, "checkpoints": kept}
    return out


def tdmpc2_mpc(agent: Any, horizon: int, terminal_value: bool, search: Any = None) -> tuple[Any, Callable[[int], None]]:
    """``(mpc, reset(seed))``: ``recede.MPC`` on the agent's model and objective (its discount, with or without the
    ``γ^H·Q`` bootstrap) searched by ``search`` (default: the agent's own planner at ``horizon``, its std floor at
    the run's last step). With the defaults at the agent's horizon and the bootstrap it plans as ``agent.act`` /
    ``agent.reset`` do."""
    import recede
    from recede.algos import tdmpc2_planner

    if search is None:
        search = tdmpc2_planner(agent.config.replace(horizon=horizon), agent.action_dim)
        search.std_min = agent.std_floor()  # the run's floor at its last step (a schedule may have moved it)
    mpc = recede.MPC(agent.model, search, discount=agent.discount, terminal_value=terminal_value,
                     device=agent.device, precision=agent.config.precision)

    def reset(seed: int) -> None:
        mpc.reset()
        search.reseed(seed)

    return mpc, reset


def episode_count(args: argparse.Namespace) -> int:
    """``--tdmpc2-episodes``, at most 2 in a ``--quick`` run."""
    return min(args.tdmpc2_episodes, 2) if args.quick else args.tdmpc2_episodes


def evaluate_episodes(agent: Any, act: Callable[[np.ndarray], np.ndarray], reset: Callable[[int], None], *, count: int,
             max_steps: int | None = None) -> dict:
    """``count`` noise-free episodes of ``act(obs) -> action`` on fresh envs of ``agent``'s task (reset seeds
    ``EVAL_SEED + i``, ``reset(EVAL_SEED + i)`` first, as ``agent.evaluate`` does): the returns and the median
    milliseconds per ``act`` call."""
    env = agent.make_env()
    limit = min(max_steps or agent.episode_limit, agent.episode_limit)
    returns, times = [], []
    for i in range(count):
        obs, _ = env.reset(seed=EVAL_SEED + i)
        reset(EVAL_SEED + i)
        total = 0.0
        for _ in range(limit):
            t0 = time.perf_counter()
            action = act(obs)
            times.append(time.perf_counter() - t0)
            obs, r, term, trunc, _ = env.step(action)
            total += float(r)
            if term or trunc:
                break
        returns.append(total)
    env.close()
    return {"returns": returns, "ms_per_action": 1000 * float(np.median(times))}


def merge_seeds(previous: dict | None, part: dict) -> dict:
    """``part`` with the seeds of ``previous`` (the same part of the last result file) that it did not rerun, where
    both were measured with the same ``settings``: runs of different seeds (e.g. one process per core) add up."""
    seeds = dict(part["by_seed"])
    if previous and previous.get("settings") == part["settings"]:
        seeds = {**previous.get("by_seed", {}), **seeds}
    seeds = dict(sorted(seeds.items(), key=lambda kv: int(kv[0])))
    return {**part, "by_seed": seeds, "seeds": [int(s) for s in seeds]}


def merged_parts(name: str, args: argparse.Namespace, new: dict) -> dict:
    """The parts of the last ``<name>`` result file with those of ``new`` in their place, a ``tdmpc2`` part's seeds
    merged (:func:`merge_seeds`) and its budget said (:func:`runs_budget`)."""
    parts = previous(name, args).get("parts", {})
    if "tdmpc2" in new:
        part = merge_seeds(parts.get("tdmpc2"), new["tdmpc2"])
        new = {**new, "tdmpc2": {**part, "budget": runs_budget(part)}}
    return {**parts, **new}


def run_parts(name: str, args: argparse.Namespace, parts: dict[str, Callable[[argparse.Namespace], dict | None]],
              panels: Callable[[dict], list[dict]], todo: tuple[str, ...] = ()) -> None:
    """A claims script with parts: run those of ``args.parts`` (``parts[part](args)``; ``None``: nothing measured,
    the last result kept), merge them into the last result file's (:func:`merged_parts`), write it and draw its
    figure (``panels(parts)``), captioned with every part's budget; ``todo``: what the script does not measure yet."""
    new = {part: run(args) for part, run in parts.items() if part in args.parts}
    merged = merged_parts(name, args, {part: result for part, result in new.items() if result is not None})
    caption = "; ".join(part["budget"] for part in merged.values())
    png = write(name, args, {"budget": caption, "parts": merged, "todo": list(todo)})
    drawn = panels(merged)
    if drawn:
        figure(png, drawn, caption=caption)
        publish(png, args)
    else:
        print(f"{name}: nothing measured yet, no figure", flush=True)


def runs_budget(part: dict) -> str:
    """The budget of ``part``: its runs' training (from their configs) and its evaluation episodes."""
    c = next(iter(part["by_seed"].values()))["config"]
    return (f"TD-MPC2 {c['env']} ({c['size']} model, {c['steps']} env steps, action repeat {c['action_repeat']}, "
            f"MPPI {c['samples']} × {c['iterations']} it.; seeds {', '.join(part['by_seed'])}), "
            f"{part['settings']['episodes']} noise-free episodes per point"
            + (f", {part['settings']['planners']}" if part["settings"].get("planners") else ""))
