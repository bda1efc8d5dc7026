"""Claim 6: planning vs an amortised policy on the same learned model and data (Dreamer's answer) (issue 16).

    python benchmarks/claims/claim6_planning_vs_policy.py            # the PlaNet runs found, seeds 0 1 2
    python benchmarks/claims/claim6_planning_vs_policy.py --quick    # smoke run on a debug pixel pendulum

On each trained PlaNet RSSM of ``benchmarks/planet.py`` (small preset, dm_control cartpole from pixels, 50k env
steps), a Dreamer-style actor and value (``recede.algos.planet.LatentActorCritic``: 2 × 200 ELU, imagination
horizon 15, λ-returns with γ 0.99, λ 0.95, backpropagated through the frozen RSSM) are trained offline in
imagination from the run's own replay (16 chunks × 32 steps of posterior starts per update). Then, on the same
evaluation episodes: the actor's mode (one forward pass per action) against CEM planning on the same RSSM (the
recipe's: H 12, 400 candidates × 5 iterations) — return and ms per action. The actor is also evaluated along its
training (return vs updates): how much offline gradient training a policy needs to match online sampling.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch
from _plot import figure
from _run import HERE, parser, publish, start, write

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


def main() -> None:
    p = parser(__doc__)
    p.add_argument("--updates", type=int, default=3000, help="actor-critic updates in imagination")
    p.add_argument("--episodes", type=int, default=3, help="evaluation episodes per method")
    p.add_argument("--runs", type=Path, default=RUNS, help="where benchmarks/planet.py's run directories are")
    args = p.parse_args()
    start(args)
    from recede.algos import PlaNet, load_agent, planet_preset
    from recede.data import ReplayBuffer

    results: dict = {}
    if args.quick:
        agent = PlaNet(config=planet_preset("pendulum-pixels", "debug", steps=400, final_eval_episodes=0))
        agent.learn()
        results["pendulum-pixels (debug)"] = {"0": one(agent, updates=4, checkpoints=2, episodes=1, seed=0,
                                                        quick=True)}
    else:
        for task in TASKS:
            for seed in args.seeds:
                d = args.runs / f"planet_{task}_s{seed}"
                if not (d / "checkpoints" / "latest" / "state.json").is_file():
                    print(f"{d}: no finished run, skipped", flush=True)
                    continue
                print(f"cartpole-{task} seed {seed}", flush=True)
                agent = load_agent(d)
                agent.buffer = ReplayBuffer(d / "replay", obs_dtype=np.uint8)  # a loaded agent holds no replay
                r = one(agent, updates=args.updates, checkpoints=6, episodes=args.episodes, seed=seed, quick=False)
                agent.close()
                results.setdefault(f"cartpole-{task}", {})[str(seed)] = r
                print(f"  actor {np.mean(r['actor_returns']):.1f} ({r['actor_ms_per_action']:.1f} ms/action) vs "
                      f"CEM {np.mean(r['planner_returns']):.1f} ({r['planner_ms_per_action']:.0f} ms/action)",
                      flush=True)
    budget = (f"PlaNet small RSSMs (50k env steps); actor-critic {args.updates} updates in imagination (H 15, "
              f"16×32 posterior starts); CEM H 12 × 400 × 5 it.; {args.episodes} evaluation episodes each; seeds "
              + ", ".join(sorted({s for r in results.values() for s in r})))
    png = write("claim6", args, {"budget": budget, "planet": results,
                                 "todo": ["TD-MPC2: its policy prior alone vs MPPI planning along training"]})
    panels = []
    for task, by_seed in results.items():
        seeds = sorted(by_seed)
        x = [c["updates"] for c in by_seed[seeds[0]]["curve"]]
        curves = [[c["return"] for c in by_seed[s]["curve"]] for s in seeds]
        planned = [np.mean(by_seed[s]["planner_returns"]) for s in seeds]
        panels.append({"title": f"{task}: actor trained in imagination vs CEM", "xlabel": "actor-critic updates",
                       "ylabel": "return", "series": {"actor (mode)": (x, curves)},
                       "hline": (float(np.mean(planned)), f"CEM planning on the same RSSM ({np.mean(planned):.0f})")})
    figure(png, panels, caption=budget)
    publish(png, args)


if __name__ == "__main__":
    main()
