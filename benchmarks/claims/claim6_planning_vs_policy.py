"""Claim 6: planning vs an amortised policy on the same learned model and data (Dreamer's answer) (issue 16).

    python benchmarks/claims/claim6_planning_vs_policy.py                  # both parts, seeds 0 1 2
    python benchmarks/claims/claim6_planning_vs_policy.py --parts tdmpc2   # one part (the other's results are kept)
    python benchmarks/claims/claim6_planning_vs_policy.py --quick          # smoke run (debug models)
    python benchmarks/claims/claim6_planning_vs_policy.py --parts planet --planet-tasks balance --planet-variant medium

- ``planet``: on each trained PlaNet RSSM of ``benchmarks/planet.py`` (small preset, dm_control cartpole from
  pixels, 50k env steps), a Dreamer-style actor and value (``recede.algos.planet.LatentActorCritic``: 2 × 200 ELU,
  imagination horizon 15, λ-returns with γ 0.99, λ 0.95, backpropagated through the frozen RSSM) are trained
  offline in imagination from the run's own replay (16 chunks × 32 steps of posterior starts per update). Then, on
  the same evaluation episodes: the actor's mode (one forward pass per action) against CEM planning on the same
  RSSM (the recipe's: H 12, 400 candidates × 5 iterations) — return and ms per action. The actor is also evaluated
  along its training (return vs updates): how much offline gradient training a policy needs to match online
  sampling. The runs are found under ``--runs`` (:func:`planet_run`: a sweep's seed or a single run, finished);
  ``--planet-variant medium`` takes those of ``benchmarks/planet.py --variant medium`` (64 × 64 frames) instead,
  kept apart in the results as ``cartpole-TASK [medium]``; tasks and seeds of earlier runs of this part are kept
  (``--planet-tasks balance --seeds 1`` adds one). ``--quick``: a debug pixel pendulum.
- ``tdmpc2``: TD-MPC2's own amortised policy, the policy prior that its update trains beside the model (to
  maximise Q), against its MPPI planning on the same model, at each checkpoint kept along training
  (``claims/_tdmpc2.py``'s runs, shared with claim 2: ``benchmarks/tdmpc2.py``'s reacher-easy by default, small
  preset, 20k env steps, a checkpoint every 4k): ``agent.evaluate``'s episodes with ``plan=False`` (the prior's
  mean, one pass of encoder and policy) and with planning (512 samples × 6 it., H 3, 24 of them from the prior,
  γ^H·Q at the horizon), ``--tdmpc2-episodes`` noise-free episodes each, the same for both and every checkpoint
  (reset seeds 1 000 000 + i, the runs' final-evaluation seeds) — return and ms per action.
  Processes of different ``--seeds`` may run side by side (their seeds add up in the result file; each
  trains its own runs).
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from pathlib import Path

import numpy as np
import torch
from _run import HERE, parser, previous, stamped, start
from _tdmpc2 import QUICK_MAX_STEPS, add_arguments, episode_count, evaluate_episodes, run_parts, runs

RUNS = HERE.parent / "results" / "runs"
TASKS = ("swingup", "balance")


def actor_returns(agent, ac, episodes: int, seed: int, max_steps: int | None = None) -> tuple[list[float], float]:
    """Noise-free episodes of the actor's mode with the RSSM's posterior as its state; (returns, ms per action)."""
    model, env = agent.model, agent.make_env()
    limit = min(max_steps or agent.episode_limit, agent.episode_limit)
    returns, times = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        model.reseed(seed + i)
        state, a, total = None, None, 0.0
        for _ in range(limit):
            t0 = time.perf_counter()
            with torch.no_grad():
                frame = torch.as_tensor(np.asarray(obs))[None]
                state = model.encode(frame) if state is None else model.observe(state, a[None], frame)
                a = ac.act(state)[0]
            times.append(time.perf_counter() - t0)
            obs, r, term, trunc, _ = env.step(a.numpy())
            total += float(r)
            if term or trunc:
                break
        returns.append(total)
    env.close()
    return returns, 1000 * float(np.median(times))


def planner_returns(agent, episodes: int, seed: int, max_steps: int | None = None) -> tuple[list[float], float]:
    ms = []
    res = agent.evaluate(episodes, seed=seed, max_steps=max_steps,
                         callback=lambda ep, t, ret: ms.append(time.perf_counter()))
    per_action = 1000 * float(np.median(np.diff(ms))) if len(ms) > 1 else float("nan")
    return [float(r) for r in res.returns], per_action


def one(agent, *, updates: int, checkpoints: int, episodes: int, seed: int, quick: bool) -> dict:
    from recede.algos.planet import LatentActorCritic, posterior_starts

    ac = LatentActorCritic(agent.model, agent.low.cpu().numpy(), agent.high.cpu().numpy(),
                           hidden=32 if quick else 200, seed=seed)
    rng = np.random.default_rng(seed)
    steps = 10 if quick else None
    curve, t0, last = [], time.perf_counter(), {}
    every = max(updates // checkpoints, 1)
    for u in range(1, updates + 1):
        seq = agent.buffer.sample_sequences(4 if quick else 16, 8 if quick else 32, rng=rng)
        last = ac.update(posterior_starts(agent.model, seq.obs, seq.action))
        if u % every == 0 or u == updates:
            rets, _ = actor_returns(agent, ac, 1 if quick else 2, 6_000_000, steps)
            curve.append({"updates": u, "return": float(np.mean(rets)), "imagined_return": last["imagined_return"]})
            print(f"  actor after {u} updates: return {np.mean(rets):7.1f} (imagined {last['imagined_return']:.1f})",
                  flush=True)
    train_s = time.perf_counter() - t0
    actor, actor_ms = actor_returns(agent, ac, episodes, 7_000_000, steps)
    planned, plan_ms = planner_returns(agent, episodes, 7_000_000, steps)
    return {"actor_returns": actor, "planner_returns": planned, "actor_ms_per_action": actor_ms,
            "planner_ms_per_action": plan_ms, "actor_train_s_shared_machine": train_s, "curve": curve}


def planet_run(runs: Path, task: str, seed: int, variant: str | None = None) -> Path | None:
    """The newest finished run (final evaluation done) of seed ``seed`` of ``benchmarks/planet.py`` on
    cartpole-``task`` under ``runs``: the preset's (``variant`` ``None``) or a variant's (``--variant`` there), a
    sweep's seed (``planet_TASK[_VARIANT]_sweep_s*/dmc_cartpole-TASK/*/seed-N``) or a single run
    (``planet_TASK[_VARIANT]_sN``); ``None``: none."""
    stem = f"planet_{task}" + (f"_{variant}" if variant else "")
    candidates = [*runs.glob(f"{stem}_sweep_s*/dmc_cartpole-{task}/*/seed-{seed}"), runs / f"{stem}_s{seed}"]
    done = []
    for d in candidates:
        state = d / "checkpoints" / "latest" / "state.json"
        if state.is_file() and json.loads(state.read_text()).get("final_eval_at") is not None:
            done.append(d)
    return max(done, key=lambda d: (d / "checkpoints" / "latest" / "state.json").stat().st_mtime) if done else None


def task_key(task: str, variant: str | None) -> str:
    """The result file's name of a task's runs: ``cartpole-TASK``, with ``[VARIANT]`` for a variant's."""
    return f"cartpole-{task}" + (f" [{variant}]" if variant else "")


def merge_tasks(previous: dict | None, part: dict) -> dict:
    """``part`` with the tasks and seeds of ``previous`` (the planet part of the last result file) that it did not
    rerun, where both trained and evaluated alike (``updates``, ``episodes``), and its budget said for all of them:
    runs of other tasks, variants or seeds add up."""
    alike = previous and all(previous.get(k) == part[k] for k in ("updates", "episodes"))
    tasks = {task: dict(by_seed) for task, by_seed in (previous["tasks"] if alike else {}).items()}
    for task, by_seed in part["tasks"].items():
        tasks[task] = dict(sorted({**tasks.get(task, {}), **by_seed}.items(), key=lambda kv: int(kv[0])))
    seeds = "; ".join(f"{task} seeds {', '.join(by_seed)}" for task, by_seed in tasks.items())
    budget = (f"PlaNet RSSMs of benchmarks/planet.py (small preset, 50k env steps; [medium]: 64 × 64 frames); "
              f"actor-critic {part['updates']} updates in imagination (H 15, 16×32 posterior starts); CEM H 12 × "
              f"400 × 5 it.; {part['episodes']} evaluation episodes each; {seeds}")
    return {**part, "tasks": tasks, "budget": budget}


def planet_part(args: argparse.Namespace) -> dict | None:
    """The actor trained in imagination vs CEM on each PlaNet run found (``None``: none found)."""
    from recede.algos import PlaNet, load_agent, planet_preset
    from recede.data import ReplayBuffer

    results: dict = {}
    if args.quick:
        agent = PlaNet(config=planet_preset("pendulum-pixels", "debug", steps=400, final_eval_episodes=0))
        agent.learn()
        results["pendulum-pixels (debug)"] = {"0": one(agent, updates=4, checkpoints=2, episodes=1, seed=0,
                                                        quick=True)}
    else:
        for task in args.planet_tasks:
            for seed in args.seeds:
                d = planet_run(args.runs, task, seed, args.planet_variant)
                key = task_key(task, args.planet_variant)
                if d is None:
                    print(f"{key} seed {seed}: no finished run of benchmarks/planet.py in {args.runs}, skipped",
                          flush=True)
                    continue
                print(f"{key} seed {seed}: {d}", flush=True)
                agent = load_agent(d)
                agent.buffer = ReplayBuffer(d / "replay", obs_dtype=np.uint8)  # a loaded agent holds no replay
                r = one(agent, updates=args.updates, checkpoints=6, episodes=args.episodes, seed=seed, quick=False)
                r["run"], r["size"], r["frame_size"] = str(d), agent.config.size, agent.config.image_size
                agent.close()
                results.setdefault(key, {})[str(seed)] = r
                print(f"  actor {np.mean(r['actor_returns']):.1f} ({r['actor_ms_per_action']:.1f} ms/action) vs "
                      f"CEM {np.mean(r['planner_returns']):.1f} ({r['planner_ms_per_action']:.0f} ms/action)",
                      flush=True)
    if not results:
        return None
    part = stamped({"tasks": results, "updates": args.updates, "episodes": args.episodes}, args)
    return merge_tasks(None if args.quick else previous("claim6", args).get("parts", {}).get("planet"), part)


def tdmpc2_part(args: argparse.Namespace) -> dict:
    """The policy prior alone vs MPPI planning at each checkpoint of each seed's run."""
    from recede.algos import load_agent

    max_steps, count = QUICK_MAX_STEPS if args.quick else None, episode_count(args)
    seeds = {}
    for seed, run in runs(args).items():
        points = []
        for name, steps in run["checkpoints"]:
            agent = load_agent(run["run"], checkpoint=name)
            point = {"checkpoint": name, "env_steps": steps, "updates": agent.updates}
            for label, act in (("prior", functools.partial(agent.act, plan=False)), ("mppi", agent.act)):
                point[label] = evaluate_episodes(agent, act, agent.reset, count=count, max_steps=max_steps)
            agent.close()
            points.append(point)
            print(f"TD-MPC2 seed {seed} at {steps} env steps ({point['updates']} updates): prior alone "
                  f"{np.mean(point['prior']['returns']):7.1f} ({point['prior']['ms_per_action']:.1f} ms/action), "
                  f"MPPI {np.mean(point['mppi']['returns']):7.1f} ({point['mppi']['ms_per_action']:.0f} ms/action)",
                  flush=True)
        seeds[str(seed)] = {"run": str(run["run"]), "config": agent.config.to_dict(), "points": points}
    settings = {"task": args.tdmpc2_task, "episodes": count, "max_steps": max_steps}
    return stamped({"settings": settings, "by_seed": seeds}, args)


def planet_panels(part: dict) -> list[dict]:
    panels = []
    for task, by_seed in part["tasks"].items():
        seeds = sorted(by_seed)
        x = [c["updates"] for c in by_seed[seeds[0]]["curve"]]
        curves = [[c["return"] for c in by_seed[s]["curve"]] for s in seeds]
        planned = [np.mean(by_seed[s]["planner_returns"]) for s in seeds]
        panels.append({"title": f"{task}: actor vs CEM on its RSSM", "xlabel": "actor-critic updates",
                       "ylabel": "return", "series": {"actor (mode)": (x, curves)},
                       "hline": (float(np.mean(planned)), f"CEM planning on the same RSSM ({np.mean(planned):.0f})")})
    return panels


def panels(parts: dict) -> list[dict]:
    out = planet_panels(parts["planet"]) if "planet" in parts else []
    return out + ([tdmpc2_panel(parts["tdmpc2"])] if "tdmpc2" in parts else [])


def tdmpc2_panel(part: dict) -> dict:
    """Return vs env steps, the prior alone and MPPI, at the checkpoints that every seed has."""
    by_seed = list(part["by_seed"].values())
    common = sorted(set.intersection(*({p["env_steps"] for p in s["points"]} for s in by_seed)))
    series, horizon = {}, by_seed[0]["config"]["horizon"]
    for key, label in (("prior", "policy prior alone (its mean)"), ("mppi", f"MPPI planning (H {horizon} + γ^H·Q)")):
        ys = [[np.mean(p[key]["returns"]) for p in s["points"] if p["env_steps"] in common] for s in by_seed]
        ms = np.median([p[key]["ms_per_action"] for s in by_seed for p in s["points"]])
        series[f"{label}, {ms:.3g} ms/action"] = (common, ys)
    env = by_seed[0]["config"]["env"]
    return {"title": f"TD-MPC2 {env}: its policy prior vs its planning", "xlabel": "env steps of training",
            "ylabel": f"return ({part['settings']['episodes']} episodes)", "series": series}


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--parts", nargs="*", choices=("planet", "tdmpc2"), default=["planet", "tdmpc2"],
                   help="parts to run (default: both; the other is kept from the last result file; none: redraw "
                        "the figure from it)")
    p.add_argument("--updates", type=int, default=3000, help="PlaNet: actor-critic updates in imagination")
    p.add_argument("--episodes", type=int, default=3, help="PlaNet: evaluation episodes per method")
    p.add_argument("--runs", type=Path, default=RUNS, help="where benchmarks/planet.py's run directories are")
    p.add_argument("--planet-tasks", nargs="+", choices=TASKS, default=list(TASKS), help="PlaNet: the tasks")
    p.add_argument("--planet-variant", default=None,
                   help="PlaNet: the runs of benchmarks/planet.py's --variant NAME (default: the preset's); their "
                        "results are kept apart, as cartpole-TASK [NAME]")
    add_arguments(p, episodes=10)
    args = p.parse_args()
    start(args)
    run_parts("claim6", args, {"planet": planet_part, "tdmpc2": tdmpc2_part}, panels)


if __name__ == "__main__":
    main()
