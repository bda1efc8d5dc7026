"""``recede train``: train a recipe into a run directory (``recede train`` alone runs the default job).

``recede train`` with no subcommand runs PETS on the continuous CartPole swing-up, sized to finish in
about 5 minutes on 2 CPU cores; ``recede train pets ...`` sets everything. Later recipes add
subcommands to the ``train`` group.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import click

from recede.cli._common import emit_json, progress, set_threads

__all__ = ["train", "DEFAULT_JOB"]

# The embedded default job: PETS on cartpole-swingup at the 2-core preset (one torch thread: the small
# ensemble gains little from a second, and a second thread on a busy machine can cost 5x).
DEFAULT_JOB: dict[str, Any] = dict(env="cartpole-swingup", episodes=8, preset="default", seed=0, threads=1)
_PETS_ENVS = ("cartpole-balance", "cartpole-swingup", "Pendulum-v1", "MountainCarContinuous-v0")


def _default_out(algo: str, env: str) -> str:
    return str(Path("runs") / f"{algo}-{env.replace('/', '_')}-{time.strftime('%Y%m%d-%H%M%S')}")


def run_pets(*, env: str, episodes: int, out: str | None, resume: bool, seed: int, preset: str,
             planner: str | None = None, propagation: str | None = None, particles: int | None = None,
             horizon: int | None = None, samples: int | None = None, uncertainty_penalty: float | None = None,
             learned_reward: bool = False, threads: int | None = None, tensorboard: bool = True) -> None:
    from recede.algos import PETS, pets_preset
    from recede.algos._pets import summary

    set_threads(threads)
    out = out or _default_out("pets", env)
    if resume and (Path(out) / "config.json").is_file():
        from recede._io import read_json

        env = read_json(Path(out) / "config.json").get("env", env)  # the run's own task, whatever --env says
    overrides = {k: v for k, v in dict(planner=planner, propagation=propagation, particles=particles,
                                       horizon=horizon, samples=samples,
                                       uncertainty_penalty=uncertainty_penalty).items() if v is not None}
    if learned_reward:
        overrides["learned_reward"] = True
    try:
        config = pets_preset(env, preset, seed=seed, **overrides)
        agent = PETS(env, config=config, run_dir=out, resume=resume, tensorboard=tensorboard)
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        raise click.UsageError(str(e)) from None
    c = agent.config
    limit = c.max_episode_steps or agent.env.spec.max_episode_steps or 1000
    start = time.perf_counter()
    live: dict[str, Any] = {"loss": float("nan"), "last": float("nan")}
    with progress() as bar:
        todo = max(episodes - agent.episodes_done, 0)
        task = bar.add_task(f"PETS {env}", total=todo * limit, info="")
        done_steps = [0]

        def info(ret: float, ep: int) -> str:
            sps = done_steps[0] / max(time.perf_counter() - start, 1e-9)
            return (f"ep {ep + 1}/{episodes} return {ret:7.1f} | last {live['last']:7.1f} | "
                    f"model loss {live['loss']:6.3f} | {sps:5.1f} steps/s")

        def callback(e: dict[str, Any]) -> None:
            if e["event"] == "fit_start":
                bar.update(task, info=f"ep {e['episode'] + 1}/{episodes}: fitting the ensemble ...")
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

        rows = agent.learn(episodes, callback=callback) if todo else agent.metrics
    agent.close()
    wall = time.perf_counter() - start
    s = summary(rows)
    click.echo(f"results in {out}: config.json, metrics.csv, checkpoints/latest, replay/, "
               f"plots/learning_curve.png (evaluate: recede eval {out})", err=True)
    emit_json({"algo": "pets", "env": env, "run_dir": out, **s, "wall_s": round(wall, 1),
               "returns": [round(float(r["ret"]), 2) for r in rows], "seed": c.seed, "resumed": resume})


@click.group(invoke_without_command=True)
@click.pass_context
def train(ctx: click.Context) -> None:
    """Train a recipe. Alone, runs the default job: PETS on cartpole-swingup (~5 minutes on 2 cores)."""
    if ctx.invoked_subcommand is None:
        run_pets(env=DEFAULT_JOB["env"], episodes=DEFAULT_JOB["episodes"], out=None, resume=False,
                 seed=DEFAULT_JOB["seed"], preset=DEFAULT_JOB["preset"], threads=DEFAULT_JOB["threads"])


@train.command("pets")
@click.option("--env", "env_name", default="cartpole-swingup", show_default=True, type=click.Choice(_PETS_ENVS))
@click.option("--episodes", default=10, show_default=True, type=click.IntRange(min=1),
              help="Episodes in total (random seed episodes included).")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Run directory (default runs/pets-ENV-TIME).")
@click.option("--resume", is_flag=True, help="Continue the run in --out (after a crash or kill).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--preset", default="default", show_default=True, type=click.Choice(["default", "debug"]))
@click.option("--planner", type=click.Choice(["cem", "icem"]), default=None, help="Default: the preset's (icem).")
@click.option("--propagation", type=click.Choice(["ts_inf", "ts1", "expectation"]), default=None)
@click.option("--particles", type=click.IntRange(min=1), default=None)
@click.option("--horizon", type=click.IntRange(min=1), default=None)
@click.option("--samples", type=click.IntRange(min=1), default=None)
@click.option("--uncertainty-penalty", type=click.FloatRange(min=0), default=None)
@click.option("--learned-reward", is_flag=True, help="Learn the reward instead of using the task's known reward.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="torch intra-op threads.")
@click.option("--no-tensorboard", is_flag=True)
def pets(env_name: str, episodes: int, out: str | None, resume: bool, seed: int, preset: str, planner: str | None,
         propagation: str | None, particles: int | None, horizon: int | None, samples: int | None,
         uncertainty_penalty: float | None, learned_reward: bool, threads: int | None, no_tensorboard: bool) -> None:
    """PETS: a probabilistic ensemble, particles, and CEM/iCEM through it."""
    if resume and out is None:
        raise click.UsageError("--resume needs --out RUN_DIR (the run to continue)")
    run_pets(env=env_name, episodes=episodes, out=out, resume=resume, seed=seed, preset=preset, planner=planner,
             propagation=propagation, particles=particles, horizon=horizon, samples=samples,
             uncertainty_penalty=uncertainty_penalty, learned_reward=learned_reward, threads=threads,
             tensorboard=not no_tensorboard)


from recede.cli._muzero import muzero as _muzero_cmd  # noqa: E402

train.add_command(_muzero_cmd)
