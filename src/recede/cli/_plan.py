"""``recede plan``: MPC with an exact (oracle) model on the real Gymnasium environment."""

from __future__ import annotations

import time

import click
import numpy as np
import torch

from recede.cli._common import emit_json, progress, set_threads
from recede.control import MPC
from recede.envs import make as make_env
from recede.models.oracles import oracle_for, oracle_names
from recede.planners import make_planner, planner_names

# Per-task budget that plans well at interactive speed; every entry can be overridden by a flag.
_TASK_DEFAULTS = {
    "Pendulum-v1": dict(horizon=20, samples=1000, discount=1.0),
    "MountainCarContinuous-v0": dict(horizon=40, samples=500, discount=1.0),
    "cartpole-balance": dict(horizon=15, samples=500, discount=1.0),
    "cartpole-swingup": dict(horizon=30, samples=500, discount=1.0),
}
_PLANNER_DEFAULTS = {
    "rs": dict(iterations=1), "cem": dict(iterations=5), "icem": dict(iterations=4), "mppi": dict(iterations=1),
    "gradient": dict(iterations=30, samples=8),
}


def _env_names() -> list[str]:
    return sorted(oracle_names())


@click.command()
@click.option("--env", "env_name", default="Pendulum-v1", show_default=True, type=click.Choice(_env_names()),
              help="Task (its exact model is planned through).")
@click.option("--planner", "planner_name", default="mppi", show_default=True, type=click.Choice(planner_names()))
@click.option("--episodes", default=3, show_default=True, type=click.IntRange(min=1))
@click.option("--seed", default=0, show_default=True, type=int, help="Seeds the env resets and the planner.")
@click.option("--samples", type=click.IntRange(min=1), default=None, help="Candidate sequences per iteration.")
@click.option("--horizon", type=click.IntRange(min=1), default=None, help="Planning horizon H.")
@click.option("--iterations", type=click.IntRange(min=1), default=None, help="Planner iterations per step.")
@click.option("--max-steps", type=click.IntRange(min=1), default=None, help="Cut episodes short.")
@click.option("--compile/--no-compile", "compile_", default=True, show_default=True,
              help="Fuse the horizon loop with torch.compile (pays ~10 s once).")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="torch intra-op threads.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Save the last episode's states, actions and predicted returns as a PNG.")
def plan(env_name: str, planner_name: str, episodes: int, seed: int, samples: int | None, horizon: int | None,
         iterations: int | None, max_steps: int | None, compile_: bool, threads: int | None,
         plot_path: str | None) -> None:
    """Run MPC with the exact model of ENV on the real environment and report episode returns."""
    set_threads(threads)
    task = dict(_TASK_DEFAULTS.get(env_name, dict(horizon=20, samples=500, discount=1.0)))
    base = planner_name.split("+")[0]
    budget = dict(horizon=task["horizon"], samples=task["samples"], **_PLANNER_DEFAULTS.get(base, {}))
    for key, value in (("horizon", horizon), ("samples", samples), ("iterations", iterations)):
        if value is not None:
            budget[key] = value
    if base == "gradient" and samples is None:
        budget["samples"] = _PLANNER_DEFAULTS["gradient"]["samples"]
    if base in ("cem", "icem"):
        budget["elites"] = max(1, min(budget["samples"] // 10, 100))
    env = make_env(env_name)
    model = oracle_for(env_name)
    low, high = env.action_space.low, env.action_space.high
    planner = make_planner(planner_name, action_low=low, action_high=high, seed=seed, **budget)
    mpc = MPC(model, planner, discount=task["discount"], compile=compile_)

    returns, step_times, steps_total, nonfinite = [], [], 0, 0
    record: dict[str, list] = {}
    limit = max_steps or env.spec.max_episode_steps or 1000
    with progress() as bar:
        task_id = bar.add_task(f"{env_name} / {planner_name}", total=episodes * limit, info="")
        for episode in range(episodes):
            obs, _ = env.reset(seed=seed + episode)
            mpc.reset()
            total, done, t = 0.0, False, 0
            record = {"obs": [], "action": [], "predicted": [], "reward": []}
            while not done and t < limit:
                start = time.perf_counter()
                result = mpc.plan(np.asarray(obs, dtype=np.float32))
                action = result.action[0].cpu().numpy()
                nonfinite += int(result.nonfinite.sum())
                if episode > 0 or t > 0:  # the first call pays for compilation
                    step_times.append(time.perf_counter() - start)
                obs_next, reward, terminated, truncated, _ = env.step(action)
                for key, value in (("obs", obs), ("action", action), ("reward", reward),
                                   ("predicted", float(result.predicted_return[0]))):
                    record[key].append(value)
                obs, total, done, t = obs_next, total + float(reward), terminated or truncated, t + 1
                bar.update(task_id, advance=1, info=f"episode {episode + 1}: return {total:8.1f}")
            steps_total += t
            bar.update(task_id, total=bar.tasks[task_id].total - (limit - t))
            returns.append(total)
            bar.console.print(f"episode {episode + 1}: return {total:.1f} ({t} steps)")
    if plot_path:
        from recede._plots import plot_episode

        plot_episode(plot_path, record, title=f"{env_name}: {planner_name}, return {returns[-1]:.1f}")
    ms = 1000 * float(np.median(step_times)) if step_times else float("nan")
    emit_json({"env": env_name, "planner": planner_name, "returns": [round(r, 3) for r in returns],
               "mean_return": round(float(np.mean(returns)), 3), "ms_per_step": round(ms, 3), "steps": steps_total,
               "nonfinite": nonfinite, "seed": seed, **{k: v for k, v in budget.items()},
               "torch_threads": torch.get_num_threads(),
               **({"plot": plot_path} if plot_path else {})})
