"""``recede train``: train a recipe into a run directory (``recede train`` alone runs the default job).

``recede train`` with no subcommand runs PETS on the continuous CartPole swing-up, sized to finish in
about 5 minutes on 2 CPU cores; ``recede train pets ...`` sets everything. Later recipes add
subcommands to the ``train`` group.
"""

from __future__ import annotations

import time
from typing import Any

import click

from recede.cli._common import (
    THREADS_HELP,
    emit_json,
    open_agent,
    progress,
    recipe_changes,
    require_out,
    run_options,
    run_target,
    set_option,
    set_threads,
    train_guarded,
)

__all__ = ["train", "DEFAULT_JOB"]

# The embedded default job: PETS on cartpole-swingup at the 2-core preset (one torch thread: the small
# ensemble gains little from a second, and a second thread on a busy machine can cost 5x).
DEFAULT_JOB: dict[str, Any] = dict(env="cartpole-swingup", episodes=8, preset="default", seed=0, threads=1)
_PETS_ENVS = ("cartpole-balance", "cartpole-swingup", "Pendulum-v1", "MountainCarContinuous-v0")


_PETS_FLAGS = {"episodes": "--episodes", "seed": "--seed", "planner": "--planner", "propagation": "--propagation",
               "particles": "--particles", "horizon": "--horizon", "samples": "--samples",
               "uncertainty_penalty": "--uncertainty-penalty", "learned_reward": "--learned-reward", "env": "--env"}


def run_pets(*, env: str | None, episodes: int | None, out: str | None, resume: bool, seed: int | None,
             preset: str | None, planner: str | None = None, propagation: str | None = None,
             particles: int | None = None, horizon: int | None = None, samples: int | None = None,
             uncertainty_penalty: float | None = None, learned_reward: bool = False, threads: int | None = 1,
             settings: tuple[str, ...] = (), tensorboard: bool = True) -> dict[str, Any]:
    from recede.algos import PETS, pets_preset
    from recede.algos._pets import summary

    set_threads(threads)
    given = recipe_changes(dict(episodes=episodes, seed=seed, planner=planner, propagation=propagation,
                                particles=particles, horizon=horizon, samples=samples,
                                uncertainty_penalty=uncertainty_penalty, learned_reward=learned_reward or None),
                           settings, flags=_PETS_FLAGS)
    env, out = run_target("pets", env, out, resume=resume, default_env="cartpole-swingup")
    agent = open_agent(PETS, pets_preset, env=env, preset=preset, default_preset="default", out=out, resume=resume,
                       given=given, flags=_PETS_FLAGS, tensorboard=tensorboard)
    c = agent.config
    env = c.env
    limit = agent.episode_limit
    start = time.perf_counter()
    live: dict[str, Any] = {"loss": float("nan"), "last": float("nan")}
    with progress() as bar:
        todo = max(c.episodes - agent.episodes_done, 0)
        task = bar.add_task(f"PETS {env}", total=todo * limit, info="")
        done_steps = [0]

        def info(ret: float, ep: int) -> str:
            sps = done_steps[0] / max(time.perf_counter() - start, 1e-9)
            return (f"ep {ep + 1}/{c.episodes} return {ret:7.1f} | last {live['last']:7.1f} | "
                    f"model loss {live['loss']:6.3f} | {sps:5.1f} steps/s")

        def callback(e: dict[str, Any]) -> None:
            if e["event"] == "fit_start":
                bar.update(task, info=f"ep {e['episode'] + 1}/{c.episodes}: fitting the ensemble ...")
            elif e["event"] == "fit":
                live["loss"] = e["model_loss"]
            elif e["event"] == "step":
                done_steps[0] += 1
                bar.update(task, advance=1, info=info(e["return"], e["episode"]))
            elif e["event"] == "episode":
                live["last"] = e["ret"]
                short = limit - e["length"]
                if short:
                    bar.update(task, total=bar.tasks[task].total - short)
                bar.console.print(f"episode {e['episode'] + 1} ({e['kind']}): return {e['ret']:.1f}, "
                                  f"{e['length']} steps, {e['env_steps']} env steps in total")

        rows = train_guarded(agent, lambda: agent.learn(callback=callback) if todo else agent.metrics)
    wall = time.perf_counter() - start
    s = summary(rows)
    click.echo(f"results in {out}: config.json, metrics.csv, checkpoints/latest, replay/, "
               f"plots/learning_curve.png (evaluate: recede eval {out})", err=True)
    record = {"command": "train pets", "algo": "pets", "env": env, "run_dir": out, **s, "wall_s": round(wall, 1),
              "returns": [round(float(r["ret"]), 2) for r in rows], "seed": c.seed, "resumed": resume}
    emit_json(record)
    return record


@click.group(invoke_without_command=True)
@click.pass_context
def train(ctx: click.Context) -> None:
    """Train a recipe. Alone, runs the default job: PETS on cartpole-swingup (~5 minutes on 2 cores)."""
    if ctx.invoked_subcommand is None:
        run_pets(env=DEFAULT_JOB["env"], episodes=DEFAULT_JOB["episodes"], out=None, resume=False,
                 seed=DEFAULT_JOB["seed"], preset=DEFAULT_JOB["preset"], threads=DEFAULT_JOB["threads"])


@train.command("pets")
@click.option("--env", "env_name", default=None, type=click.Choice(_PETS_ENVS),
              help="The task (default cartpole-swingup; a resumed run keeps its own).")
@click.option("--episodes", default=None, type=click.IntRange(min=1),
              help="Episodes in total, random seed episodes included (default 10; on --resume: extends the run).")
@run_options("pets")
@click.option("--preset", default=None, type=click.Choice(["default", "debug"]), help="Default: default.")
@click.option("--planner", type=click.Choice(["cem", "icem"]), default=None, help="Default: the preset's (icem).")
@click.option("--propagation", type=click.Choice(["ts_inf", "ts1", "expectation"]), default=None)
@click.option("--particles", type=click.IntRange(min=1), default=None)
@click.option("--horizon", type=click.IntRange(min=1), default=None)
@click.option("--samples", type=click.IntRange(min=1), default=None)
@click.option("--uncertainty-penalty", type=click.FloatRange(min=0), default=None)
@click.option("--learned-reward", is_flag=True, help="Learn the reward instead of using the task's known reward.")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True, help=THREADS_HELP)
@set_option
@click.option("--no-tensorboard", is_flag=True)
def pets(env_name: str | None, episodes: int | None, out: str | None, resume: bool, seed: int | None,
         preset: str | None, planner: str | None, propagation: str | None, particles: int | None,
         horizon: int | None, samples: int | None, uncertainty_penalty: float | None, learned_reward: bool,
         threads: int, set_: tuple[str, ...], no_tensorboard: bool) -> None:
    """PETS: a probabilistic ensemble, particles, and CEM/iCEM through it."""
    require_out(resume, out)
    run_pets(env=env_name, episodes=episodes, out=out, resume=resume, seed=seed, preset=preset, planner=planner,
             propagation=propagation, particles=particles, horizon=horizon, samples=samples,
             uncertainty_penalty=uncertainty_penalty, learned_reward=learned_reward, threads=threads,
             settings=set_, tensorboard=not no_tensorboard)


from recede.cli._muzero import muzero as _muzero_cmd  # noqa: E402

train.add_command(_muzero_cmd)
