"""The shared runner of the claims scripts: a closed-loop episode of planner P on task T with exact model M.

``episode(task, planner, seed=s)`` runs ``recede.MPC`` with the task's exact (oracle) model on the real
environment and returns the env's return, the executed actions, the first step's predicted return and the
model evaluations the planner spent per control step. Evaluations are counted, not computed from the
settings: the model is wrapped in a ``recede.FunctionModel`` whose ``step`` counts the rows it is given, so
"rollouts per step" is (one-step evaluations per control step) ÷ horizon, forward passes only (a gradient
planner's backward passes come on top).

``episode(..., model=agent.model, particles=P)`` plans through any other model instead (a learned one); the
evaluations are then counted per candidate sequence (one-step rows ÷ horizon ÷ particles), so the axis means the
same as with the exact model, and each candidate's rollout runs ``P`` times. ``trained_pets(seed, quick)`` is the
PETS ensemble that claims 3, 5 and 7 plan with: the recipe's Pendulum-v1 agent after its usual few episodes (claim
1's "4 episodes" model), kept on disk after a full run so the three claims use the same ensembles.

Tasks (as ``benchmarks/planner_defaults.py``):

- ``pendulum``: Gymnasium ``Pendulum-v1`` from hanging down (θ = π, θ̇ = 0), 200 steps, torque ±2.
- ``cartpole-swingup``: ``recede.envs.make("cartpole-swingup")`` from its seeded start near hanging down,
  500 steps (ends early if the cart leaves the track), force ±1.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

import recede

HERE = Path(__file__).resolve().parent
RESULTS = Path(os.environ.get("RECEDE_CLAIMS_RESULTS", HERE.parent / "results" / "claims"))
DOCS_ASSETS = HERE.parents[1] / "docs" / "assets" / "claims"  # the full runs' figures, as docs/claims.md shows them
sys.path.insert(0, str(HERE.parent))
from _provenance import provenance  # noqa: E402

TASKS = {"pendulum": dict(steps=200, bound=2.0), "cartpole-swingup": dict(steps=500, bound=1.0)}
PENDULUM_OPTIMUM = -299.0  # value iteration from hanging down, benchmarks/README §2


class Counted:
    """``model`` as a ``recede.FunctionModel`` that counts the (state, action) rows ``step`` is given (particles
    included: ``[B, N, P]`` rows per imagined step)."""

    def __init__(self, model: Any):
        self.calls = 0

        def step(state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
            self.calls += action.shape[:-1].numel()
            return model.step(state, action)

        self.model = recede.FunctionModel(step=step, reward=model.reward, encode=model.encode,
                                          terminated=getattr(model, "terminated", None),
                                          uncertainty=getattr(model, "uncertainty", None))


def exact_model(task: str) -> Any:
    return recede.models.PendulumModel() if task == "pendulum" else recede.models.CartPoleModel(task="swingup")


def episode(task: str, planner: Any, *, seed: int, steps: int | None = None, terminal_value: Any = False,
            warm_start: bool = True, discount: float = 1.0, replan_every: int = 1, model: Any = None,
            particles: int = 1) -> dict:
    """One closed-loop episode; ``terminal_value`` is ``MPC``'s (``False``: none, or a callable ``V(s_H)``).

    ``model``: plan through it instead of the task's exact model (its imagination noise reseeded from ``seed``
    first, where it has any), with ``particles`` rollouts per candidate; ``rollouts_per_step`` counts candidates.
    """
    if model is None:
        model = exact_model(task)
    elif hasattr(model, "reseed"):
        model.reseed(seed)
    counted = Counted(model)
    mpc = recede.MPC(counted.model, planner, discount=discount, terminal_value=terminal_value,
                     warm_start=warm_start, replan_every=replan_every, particles=particles)
    out = closed_loop(mpc, task, seed=seed, steps=steps)
    out["rollouts_per_step"] = counted.calls / out["steps"] / planner.horizon / particles
    return out


def closed_loop(mpc: Any, task: str, *, seed: int, steps: int | None = None) -> dict:
    """One episode of ``mpc`` (any model) on the real ``task`` from its claims start state (see above)."""
    mpc.reset()
    env = recede.envs.make("Pendulum-v1" if task == "pendulum" else task)
    obs, _ = env.reset(seed=seed)
    if task == "pendulum":
        env.unwrapped.state = np.array([math.pi, 0.0])
        obs = np.array([-1.0, 0.0, 0.0], dtype=np.float32)
    total, actions, predicted, t0, cpu0 = 0.0, [], None, time.perf_counter(), time.process_time()
    for _ in range(steps or TASKS[task]["steps"]):
        result = mpc.plan(np.asarray(obs, dtype=np.float32))
        predicted = float(result.predicted_return[0]) if predicted is None else predicted
        action = result.action[0].numpy()
        obs, reward, terminated, truncated, _ = env.step(action)
        total += float(reward)
        actions.append(float(action[0]))
        if terminated or truncated:
            break
    env.close()
    return {"return": total, "actions": actions, "steps": len(actions), "first_predicted_return": predicted,
            "wall_s_shared_machine": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0}


PETS_RUNS = HERE.parent / "results" / "runs"  # git-ignored: the trained ensembles of full runs
PETS_EPISODES = 4  # 1 random + 3 of PETS: the recipe's usual few, enough to swing up (claim 1's "4 episodes")


def pets_agent(seed: int, quick: bool) -> Any:
    """The PETS recipe's Pendulum-v1 agent, untrained: its ``default`` preset (5 members of 3 × 128, TS-∞, 5
    particles, the known reward; iCEM H 20, 200 × 3), or a smoke-sized fit and planner with ``quick``."""
    from recede.algos import PETS, pets_preset

    overrides = dict(seed=seed, max_epochs=3, samples=40, planner_elites=4) if quick else dict(seed=seed)
    return PETS(config=pets_preset("Pendulum-v1", "default", **overrides))


def trained_pets(seed: int, quick: bool, episodes: int = PETS_EPISODES) -> tuple[Any, dict]:
    """``(agent, record)``: :func:`pets_agent` trained by the recipe for ``episodes`` episodes (``quick``: 2), then
    fitted on all of them; its ensemble's parameters frozen (planning differentiates only the actions).

    A full run keeps the agent in ``results/runs/claims_pets_pendulum_s<seed>_<episodes>ep`` and loads it from
    there next time if its config is the same (delete the folder to retrain), so claims 3, 5 and 7 plan with the
    same ensembles; run one script first, so the others do not train them again side by side. ``record``: the
    training episodes' returns, the last fit, where it was kept and whether it was loaded."""
    from recede.algos import PETS

    episodes = 2 if quick else episodes
    agent = pets_agent(seed, quick)
    where = None if quick else PETS_RUNS / f"claims_pets_pendulum_s{seed}_{episodes}ep"
    info = where / "claims_record.json" if where is not None else None
    if info is not None and info.is_file() and json.loads(info.read_text())["config"] == agent.config.to_dict():
        agent.close()
        agent = PETS.load(where)
        record = {**json.loads(info.read_text()), "loaded_from": str(where)}
    else:
        t0 = time.process_time()
        agent.learn(episodes)
        fit = agent.fit_model()
        record = {"config": agent.config.to_dict(), "episodes": episodes, "env_steps": agent.env_steps,
                  "training_returns": [float(r["ret"]) for r in agent.metrics], "last_fit": fit,
                  "train_cpu_s": time.process_time() - t0}
        if where is not None:
            agent.save(where)
            tmp = info.with_name(info.name + f".tmp{os.getpid()}")
            tmp.write_text(json.dumps(record, indent=1) + "\n")
            os.replace(tmp, info)
            record["kept_in"] = str(where)
    agent.model.requires_grad_(False)
    print(f"PETS seed {seed}: {episodes} episodes (returns "
          + ", ".join(f"{r:.0f}" for r in record["training_returns"])
          + f"), held-out MSE {record['last_fit']['holdout_mse']:.2e}"
          + (f"; loaded from {where}" if "loaded_from" in record else ""), flush=True)
    return agent, record


def smoothness(actions: list[float], *, cutoff: float = 0.25) -> dict:
    """Mean ``|a_t − a_{t−1}|`` and the share of the (mean-removed) action signal's power above ``cutoff`` ×
    the Nyquist frequency (a one-sided periodogram of the executed actions)."""
    a = np.asarray(actions, dtype=float)
    power = np.abs(np.fft.rfft(a - a.mean())) ** 2
    freq = np.fft.rfftfreq(a.size)  # cycles per step; Nyquist = 0.5
    return {"mean_abs_change": float(np.abs(np.diff(a)).mean()),
            "high_freq_share": float(power[freq > cutoff * 0.5].sum() / max(power.sum(), 1e-12))}


def parser(doc: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=doc.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="planner and env seeds")
    p.add_argument("--quick", action="store_true", help="smoke run in seconds (writes claimN_quick.*)")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    return p


def add_parts(p: argparse.ArgumentParser, parts: tuple[str, ...]) -> None:
    """``--parts``: which halves to run; the JSON keeps the others from the previous run (:func:`previous`)."""
    p.add_argument("--parts", nargs="+", choices=parts, default=list(parts),
                   help="parts to run (default: all); the others are kept from the previous results file")


def kept(old: dict, keys: tuple[str, ...], part: str = "exact") -> dict:
    """Part ``part`` of the previous results ``old`` (its ``keys``), with the run that made it as ``<part>_run``
    (``command`` and ``seeds``; a file of the scripts' first version lacks it: its top-level ones)."""
    out = {k: old[k] for k in keys if k in old}
    if out:
        out[f"{part}_run"] = old.get(f"{part}_run") or {"command": old.get("command"), "seeds": old.get("seeds")}
    return out


def this_run(args: argparse.Namespace) -> dict:
    """The command and seeds of this run (each part records its own: parts of one file may come from several)."""
    return {"command": command(), "seeds": args.seeds}


def start(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    RESULTS.mkdir(parents=True, exist_ok=True)


def command() -> str:
    """The command line that ran this script, from the repository root."""
    return "python " + shlex.join([f"benchmarks/claims/{Path(sys.argv[0]).name}", *sys.argv[1:]])


def previous(name: str, args: argparse.Namespace) -> dict:
    """The last ``results/claims/<name>[_quick].json`` (``{}``: none): the parts that a run of other parts keeps.
    Read it just before :func:`write`, so that runs of the same script in parallel (other parts, other seeds)
    lose none of each other's results."""
    path = RESULTS / f"{name}{'_quick' if args.quick else ''}.json"
    return json.loads(path.read_text()) if path.is_file() else {}


def stamped(part: dict, args: argparse.Namespace) -> dict:
    """``part`` of a result file with what made it (its command, seeds and provenance), which outlive a later run
    of the script's other parts."""
    return {**part, "command": command(), "seeds": args.seeds, "provenance": provenance()}


def write(name: str, args: argparse.Namespace, data: dict) -> Path:
    """``results/claims/<name>[_quick].json`` with provenance and the command that regenerates it."""
    stem = name + ("_quick" if args.quick else "")
    command_ = command()
    out = {"claim": name, "command": command_, "quick": args.quick, "seeds": args.seeds,
           "note": "wall times are from a shared, loaded 2-core machine: not a speed measurement",
           **data, "provenance": provenance()}
    path = RESULTS / f"{stem}.json"
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(out, indent=1) + "\n")
    os.replace(tmp, path)
    print(f"wrote {path} and {stem}.png; regenerate with:\n  {command_}")
    return RESULTS / f"{stem}.png"


def publish(png: Path, args: argparse.Namespace) -> None:
    """Copy a full run's figure to docs/assets/claims/ (the docs site only sees files under docs/)."""
    if not args.quick and "RECEDE_CLAIMS_RESULTS" not in os.environ:
        DOCS_ASSETS.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(png, DOCS_ASSETS / png.name)
