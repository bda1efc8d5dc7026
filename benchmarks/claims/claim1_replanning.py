"""Claim 1: replanning makes MPC robust to a mediocre model (issue 16).

    python benchmarks/claims/claim1_replanning.py                      # every part, seeds 0 1 2
    python benchmarks/claims/claim1_replanning.py --parts planet       # one part (the others are kept)
    python benchmarks/claims/claim1_replanning.py --quick              # smoke run (seconds)

Each plan's first ``k`` actions are executed before the next search (``recede.MPC(replan_every=k)``; the belief
is updated at every step, the warm start shifted ``k`` steps), ``k ∈ {1, 2, 4, 8, H}`` (``k = H``: open loop
within each plan), with the same planner for every model of a panel:

- ``exact``: Pendulum-v1 from hanging down, 200 steps, the exact model, iCEM H 20, 200 samples × 3 it.
  (PETS's Pendulum planner).
- ``pets``: the same task and planner through a PETS ensemble (5 members, TS-∞, 5 particles) fitted on one
  episode of random actions (200 transitions: a mediocre model), then on 4 episodes (1 random + 3 of PETS).
- ``planet``: PlaNet on dm_control cartpole-swingup from pixels (``benchmarks/planet.py``'s runs, small
  preset, CEM H 12): the model after 10k env steps (early: the run's ``checkpoints/at10000``, kept by the run
  itself, or the copy ``planet_swingup_sN_at10000`` that the script made before it ran its seeds as a sweep) and
  after 50k (late: ``checkpoints/at50000``, else the run's latest), 2 noise-free episodes each; a seed without
  both is skipped. Every sweep of ``benchmarks/planet.py`` on swing-up is searched (``planet_swingup_*sweep_*``,
  variants too); of several, the one whose latest checkpoint is newest.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from _plot import figure
from _run import HERE, add_parts, closed_loop, episode, parser, pets_agent, previous, publish, start, write

import recede

KS = (1, 2, 4, 8)
PLANET_RUNS = HERE.parent / "results" / "runs"


def icem(seed: int, quick: bool) -> recede.ICEM:
    return recede.ICEM(horizon=20, samples=40 if quick else 200, iterations=3, elites=20 if not quick else 4,
                       action_low=-2.0, action_high=2.0, seed=seed)


def ks(horizon: int) -> list[int]:
    return [*KS, horizon]


def exact_part(seeds: list[int], quick: bool, steps: int) -> dict:
    out = {"k": ks(20), "returns": []}
    for seed in seeds:
        out["returns"].append([episode("pendulum", icem(seed, quick), seed=seed, steps=steps, replan_every=k)["return"]
                               for k in out["k"]])
        print(f"exact  seed {seed}: " + "  ".join(f"k={k}: {r:7.1f}" for k, r in zip(out["k"], out["returns"][-1],
                                                                                   strict=True)), flush=True)
    return out


def pets_part(seeds: list[int], quick: bool, steps: int) -> dict:
    out = {"k": ks(20), "models": {"1 episode (random)": [], "4 episodes": []}}
    for seed in seeds:
        agent = pets_agent(seed, quick)
        for label, episodes in (("1 episode (random)", 1), ("4 episodes", 2 if quick else 4)):
            agent.learn(episodes)
            agent.fit_model()
            mpc = recede.MPC(agent.model, icem(seed, quick), discount=1.0, particles=agent.config.particles)
            rets = []
            for k in out["k"]:
                mpc.replan_every = k
                rets.append(closed_loop(mpc, "pendulum", seed=seed, steps=steps)["return"])
            out["models"][label].append(rets)
            print(f"pets {label:18s} seed {seed}: " + "  ".join(f"k={k}: {r:7.1f}" for k, r in
                                                               zip(out["k"], rets, strict=True)), flush=True)
    return out


def planet_part(seeds: list[int], quick: bool, runs: Path, episodes: int = 2) -> dict:
    from recede.algos import load_agent

    out = {"k": ks(12), "models": {"early (10k env steps)": [], "late (50k env steps)": []}, "seeds": [],
           "runs": []}
    for seed in seeds:
        models = planet_models(runs, seed)
        if models is None:
            print(f"planet seed {seed}: no run with a model at 10k env steps in {runs}, skipped", flush=True)
            continue
        out["seeds"].append(seed)
        for label, (d, checkpoint) in zip(out["models"], models, strict=True):
            agent = load_agent(d, checkpoint=checkpoint)
            out["runs"].append({"seed": seed, "model": label, "run": str(d), "checkpoint": checkpoint,
                                "env_steps": agent.env_steps, "config": agent.config.to_dict()})
            rets = []
            for k in out["k"]:
                agent.mpc.replan_every = k
                r = agent.evaluate(1 if quick else episodes, seed=4_000_000, max_steps=10 if quick else None)
                rets.append(float(np.mean(r.returns)))
            agent.close()
            out["models"][label].append(rets)
            print(f"planet {label:22s} seed {seed}: " + "  ".join(f"k={k}: {r:6.1f}" for k, r in
                                                                 zip(out["k"], rets, strict=True)), flush=True)
    return out


def planet_models(runs: Path, seed: int, early_steps: int = 10_000, late_steps: int = 50_000
                  ) -> tuple[tuple[Path, str | None], tuple[Path, str | None]] | None:
    """``((run, checkpoint), (run, checkpoint))`` of seed ``seed``'s early (``early_steps`` env steps) and late
    models for :func:`~recede.algos.load_agent`: the newest run of ``benchmarks/planet.py``'s sweeps under ``runs``
    (any variant) that kept ``checkpoints/at<early_steps>``, late at ``at<late_steps>`` where kept (a run resumed
    past it), else its latest; failing that, the run and its ``_at10000`` copy that the script wrote before it ran
    its seeds as a sweep (``None``: neither)."""
    kept, late = f"at{early_steps}", f"at{late_steps}"
    candidates = [*runs.glob(f"planet_swingup_*sweep_*/dmc_cartpole-swingup/*/seed-{seed}"),
                  *runs.glob(f"planet_swingup_*_s{seed}")]  # sweeps, and single runs that keep checkpoints
    swept = [d for d in candidates
             if (d / "checkpoints" / kept / "state.json").is_file()
             and (d / "checkpoints" / "latest" / "state.json").is_file()]
    if swept:
        d = max(swept, key=lambda d: (d / "checkpoints" / "latest" / "state.json").stat().st_mtime)
        return (d, kept), (d, late if (d / "checkpoints" / late / "state.json").is_file() else None)
    early, late = runs / f"planet_swingup_s{seed}_{kept}", runs / f"planet_swingup_s{seed}"
    if (early / "config.json").is_file() and (late / "config.json").is_file():
        return (early, None), (late, None)
    return None


def main() -> None:
    p = parser(__doc__)
    add_parts(p, ("exact", "pets", "planet"))
    p.add_argument("--planet-runs", type=Path, default=PLANET_RUNS, help="where benchmarks/planet.py's runs are")
    p.add_argument("--planet-episodes", type=int, default=2, help="evaluation episodes per PlaNet point")
    args = p.parse_args()
    start(args)
    steps = 20 if args.quick else 200
    new = {}
    if "exact" in args.parts:
        new["exact"] = exact_part(args.seeds, args.quick, steps)
    if "pets" in args.parts:
        new["pets"] = pets_part(args.seeds, args.quick, steps)
    if "planet" in args.parts:
        new["planet"] = planet_part(args.seeds, args.quick, args.planet_runs, args.planet_episodes)
    parts = {**previous("claim1", args).get("parts", {}), **new}
    budget = (f"Pendulum-v1 from hanging down, {steps} steps, iCEM H 20 × 200 samples × 3 it. for the exact model "
              "and PETS (5 members, TS-∞, 5 particles); PlaNet on cartpole-swingup from pixels (runs and configs in "
              f"the JSON), CEM H 12 × 400 × 5 it., {args.planet_episodes} episodes per point; seeds "
              + ", ".join(map(str, args.seeds)))
    png = write("claim1", args, {"budget": budget, "parts": parts})
    panels = []
    if "exact" in parts or "pets" in parts:
        series = {}
        if "exact" in parts:
            series["exact model"] = (parts["exact"]["k"], parts["exact"]["returns"])
        for label, ys in parts.get("pets", {}).get("models", {}).items():
            series[f"PETS, {label}"] = (parts["pets"]["k"], ys)
        panels.append({"title": "Pendulum: return vs actions per plan", "xlabel": "k, actions per plan (20: open loop)",
                       "ylabel": "return", "logx": True, "series": series})
    planet = parts.get("planet", {})
    if any(planet.get("models", {}).values()):
        panels.append({"title": f"PlaNet cartpole-swingup (seeds {planet['seeds']})",
                       "xlabel": "k, actions per plan (12: open loop)", "ylabel": "return", "logx": True,
                       "series": {label: (planet["k"], ys) for label, ys in planet["models"].items() if ys}})
    figure(png, panels, caption=budget)
    publish(png, args)


if __name__ == "__main__":
    main()
