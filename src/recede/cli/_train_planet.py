"""``recede train planet``: PlaNet from pixels into a run directory (config, metrics, checkpoints, replay, plots)."""

from __future__ import annotations

from typing import Any

import click

from recede.cli._common import (
    THREADS_HELP,
    check_env_device,
    emit_json,
    open_agent,
    recipe_changes,
    require_out,
    run_options,
    run_target,
    set_option,
    set_threads,
    steps_option,
    steps_record,
    train_for_steps,
)

__all__ = ["planet", "run_planet"]

_FLAGS = {k: "--" + k.replace("_", "-") for k in ("steps", "seed", "size", "seed_episodes", "samples", "horizon",
                                                   "action_repeat", "precision", "eval_every", "eval_episodes",
                                                   "env")}


def run_planet(*, env: str | None, steps: int | None, out: str | None, resume: bool, seed: int | None,
               preset: str | None, size: str | None = None, device: str = "cpu", threads: int | None = 1,
               seed_episodes: int | None = None, samples: int | None = None, horizon: int | None = None,
               action_repeat: int | None = None, precision: str | None = None, eval_every: int | None = None,
               eval_episodes: int | None = None, settings: tuple[str, ...] = (),
               tensorboard: bool = True) -> dict[str, Any]:
    from recede.algos import PlaNet, planet_preset

    set_threads(threads)
    check_env_device(env, device)
    given = recipe_changes(dict(steps=steps, seed=seed, size=size, seed_episodes=seed_episodes, samples=samples,
                                horizon=horizon, action_repeat=action_repeat, precision=precision,
                                eval_every=eval_every, eval_episodes=eval_episodes), settings,
                           flags=_FLAGS)
    env, out = run_target("planet", env, out, resume=resume, default_env="dmc:cartpole-swingup")
    agent = open_agent(PlaNet, planet_preset, env=env, preset=preset, default_preset="small", out=out,
                       resume=resume, given=given, flags=_FLAGS, tensorboard=tensorboard, device=device)
    rows, wall, done = train_for_steps(agent, "PlaNet", _progress_view())
    record = steps_record("train planet", agent, out, rows, wall, done, resume=resume,
                          precision=agent.config.precision)
    click.echo(f"results in {out}: config.json, metrics.csv, checkpoints/latest, replay/, plots/learning_curve.png "
               f"(the picture: recede eval {out} --video openloop.gif)", err=True)
    emit_json(record)
    return record


def _progress_view() -> Any:
    """The progress bar's view of :meth:`PlaNet.learn`'s events (the final evaluation's aside)."""
    live: dict[str, Any] = {"last": float("nan"), "loss": float("nan"), "plan": float("nan")}

    def show(bar: Any, task: Any, e: dict[str, Any], sps: float | None) -> None:
        if e["event"] == "step":
            bar.update(task, completed=e["env_steps"],
                       info=f"return {e['return']:7.1f} | last {live['last']:7.1f} | loss {live['loss']:7.2f} | "
                            f"plan {live['plan']:5.0f} ms | {sps:5.1f} env steps/s")
        elif e["event"] == "updates":
            bar.update(task, info=f"{e['updates']} model updates ...")
        elif e["event"] == "episode":
            live.update(last=e["ret"], loss=e.get("loss", float("nan")), plan=e.get("plan_ms", float("nan")))
            bar.console.print(f"episode {e['episode'] + 1} ({e['kind']}): return {e['ret']:.1f}, "
                              f"{e['env_steps']} env steps, {e['episode_s']:.1f} s")

    return show


@click.command("planet")
@click.option("--env", "env_name", default=None,
              help="A recede.envs pixel task (default dmc:cartpole-swingup; pendulum-pixels for a quick run).")
@steps_option
@run_options("planet")
@click.option("--preset", default=None, type=click.Choice(["small", "paper", "debug"]),
              help="small (the default): 32 x 32 frames and a CPU-sized search; paper: PlaNet's 64 x 64 networks and "
                   "budgets (GPU); debug: tests.")
@click.option("--size", type=click.Choice(["debug", "small", "medium", "paper"]), default=None,
              help="Override the RSSM size (medium: 64 x 64 frames, half the paper's channels).")
@click.option("--device", default="cpu", show_default=True, help="torch device: cpu, cuda, cuda:1, mps ...")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True, help=THREADS_HELP)
@click.option("--seed-episodes", type=click.IntRange(min=1), default=None, help="Random episodes before training.")
@click.option("--samples", type=click.IntRange(min=2), default=None, help="CEM candidates per iteration.")
@click.option("--horizon", type=click.IntRange(min=1), default=None, help="CEM's planning horizon.")
@click.option("--action-repeat", type=click.IntRange(min=1), default=None,
              help="Physics steps per agent step (default: the task's; PlaNet's per dm_control domain).")
@click.option("--precision", type=click.Choice(["float32", "bfloat16"]), default=None,
              help="Arithmetic of the planning rollouts (default float32; training stays float32).")
@click.option("--eval-every", type=click.IntRange(min=0), default=None,
              help="Evaluate noise-free every N env steps (0: never, the default).")
@click.option("--eval-episodes", type=click.IntRange(min=1), default=None,
              help="Episodes per evaluation of --eval-every (default 5).")
@set_option
@click.option("--no-tensorboard", is_flag=True)
def planet(env_name: str | None, steps: int | None, out: str | None, resume: bool, seed: int | None,
           preset: str | None, size: str | None, device: str, threads: int, seed_episodes: int | None,
           samples: int | None, horizon: int | None, action_repeat: int | None, precision: str | None,
           eval_every: int | None, eval_episodes: int | None, set_: tuple[str, ...], no_tensorboard: bool) -> None:
    """PlaNet: a recurrent state-space model learned from pixels, planned with CEM in its latent space."""
    require_out(resume, out)
    run_planet(env=env_name, steps=steps, out=out, resume=resume, seed=seed, preset=preset, size=size, device=device,
               threads=threads, seed_episodes=seed_episodes, samples=samples, horizon=horizon,
               action_repeat=action_repeat, precision=precision, eval_every=eval_every, eval_episodes=eval_episodes,
               settings=set_, tensorboard=not no_tensorboard)
