"""``recede train planet``: PlaNet from pixels into a run directory (config, metrics, checkpoints, replay, plots)."""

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
    set_option,
    set_threads,
    train_guarded,
)

__all__ = ["planet", "run_planet"]

_FLAGS = {k: "--" + k.replace("_", "-") for k in ("steps", "seed", "size", "seed_episodes", "samples", "horizon",
                                                   "action_repeat", "precision", "env")}


def run_planet(*, env: str | None, steps: int | None, out: str | None, resume: bool, seed: int | None,
               preset: str | None, size: str | None = None, device: str = "cpu", threads: int | None = 1,
               seed_episodes: int | None = None, samples: int | None = None, horizon: int | None = None,
               action_repeat: int | None = None, precision: str | None = None, settings: tuple[str, ...] = (),
               tensorboard: bool = True) -> dict[str, Any]:
    import torch

    from recede.algos import PlaNet, planet_preset
    from recede.algos._agent import default_run_dir, summary
    from recede.envs import names

    set_threads(threads)
    if env is not None and env not in names():
        raise click.UsageError(f"--env: unknown environment {env!r}; valid: {', '.join(names())}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise click.UsageError(f"--device {device}: CUDA is not available on this machine; use --device cpu")
    given = recipe_changes(dict(steps=steps, seed=seed, size=size, seed_episodes=seed_episodes, samples=samples,
                                horizon=horizon, action_repeat=action_repeat, precision=precision), settings,
                           flags=_FLAGS)
    if not resume:
        env = env or "dmc:cartpole-swingup"
    out = out or default_run_dir("planet", env or "run")
    agent = open_agent(PlaNet, planet_preset, env=env, preset=preset, default_preset="small", out=out,
                       resume=resume, given=given, flags=_FLAGS, tensorboard=tensorboard, device=device)
    c = agent.config
    start, start_steps = time.perf_counter(), agent.env_steps
    with progress() as bar:
        task = bar.add_task(f"PlaNet {c.env}", total=c.steps, completed=agent.env_steps, info="")
        rows = train_guarded(agent, lambda: agent.learn(c.steps, callback=_progress_callback(bar, task, c, start,
                                                                                            start_steps)))
    wall = time.perf_counter() - start
    done = agent.env_steps - start_steps
    record = {"command": "train planet", "algo": "planet", "env": c.env, "run_dir": out, **summary(rows),
              "wall_s": round(wall, 1), "env_steps_per_s": round(done / wall, 2) if wall > 0 else None,
              "updates": agent.updates, "eval_episodes": c.final_eval_episodes, "action_repeat": agent.action_repeat,
              "nonfinite": int(sum(int(r.get("nonfinite", 0) or 0) for r in rows)), "seed": c.seed, "size": c.size,
              "precision": c.precision, "device": str(agent.device), "resumed": resume}
    click.echo(f"results in {out}: config.json, metrics.csv, checkpoints/latest, replay/, plots/learning_curve.png "
               f"(the picture: recede eval {out} --video openloop.gif)", err=True)
    emit_json(record)
    return record


def _progress_callback(bar: Any, task: Any, c: Any, start: float, start_steps: int) -> Any:
    """The progress bar's view of :meth:`PlaNet.learn`'s events."""
    live: dict[str, Any] = {"last": float("nan"), "loss": float("nan"), "eval": float("nan"), "plan": float("nan")}

    def callback(e: dict[str, Any]) -> None:
        if e["event"] == "step":
            sps = (e["env_steps"] - start_steps) / max(time.perf_counter() - start, 1e-9)
            bar.update(task, completed=e["env_steps"],
                       info=f"return {e['return']:7.1f} | last {live['last']:7.1f} | loss {live['loss']:7.2f} | "
                            f"plan {live['plan']:5.0f} ms | {sps:5.1f} env steps/s")
        elif e["event"] == "updates":
            bar.update(task, info=f"{e['updates']} model updates ...")
        elif e["event"] == "episode":
            live.update(last=e["ret"], loss=e.get("loss", float("nan")), plan=e.get("plan_ms", float("nan")))
            bar.console.print(f"episode {e['episode'] + 1} ({e['kind']}): return {e['ret']:.1f}, "
                              f"{e['env_steps']} env steps, {e['episode_s']:.1f} s")
        elif e["event"] == "final_eval_start":
            live["eval_total"] = e["episodes"] * e["limit"]
            bar.update(task, description=f"final evaluation, {e['episodes']} episodes", total=live["eval_total"],
                       completed=0)
        elif e["event"] == "eval_step":
            bar.update(task, completed=e["episode"] * live["eval_total"] // max(c.final_eval_episodes, 1) + e["t"],
                       info=f"episode {e['episode'] + 1}: return {e['return']:7.1f}")
        elif e["event"] == "eval":
            bar.console.print(f"final evaluation ({e['eval_episodes']} episodes) at {e['env_steps']} env steps: "
                              f"return {e['ret']:.1f}")

    return callback


@click.command("planet")
@click.option("--env", "env_name", default=None,
              help="A recede.envs pixel task (default dmc:cartpole-swingup; pendulum-pixels for a quick run).")
@click.option("--steps", type=click.IntRange(min=1), default=None,
              help="Environment steps in total (agent steps x action repeat). Default: the preset's; on --resume: "
                   "extends the run.")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Run directory (default runs/planet-ENV-TIME).")
@click.option("--resume", is_flag=True, help="Continue the run in --out (after a crash or kill, or to extend it).")
@click.option("--seed", default=None, type=int, help="Default 0.")
@click.option("--preset", default=None, type=click.Choice(["small", "paper", "debug"]),
              help="small (the default): 32 x 32 frames and a CPU-sized search; paper: PlaNet's 64 x 64 networks and "
                   "budgets (GPU); debug: tests.")
@click.option("--size", type=click.Choice(["debug", "small", "paper"]), default=None, help="Override the RSSM size.")
@click.option("--device", default="cpu", show_default=True, help="torch device: cpu, cuda, cuda:1, mps ...")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True, help=THREADS_HELP)
@click.option("--seed-episodes", type=click.IntRange(min=1), default=None, help="Random episodes before training.")
@click.option("--samples", type=click.IntRange(min=2), default=None, help="CEM candidates per iteration.")
@click.option("--horizon", type=click.IntRange(min=1), default=None, help="CEM's planning horizon.")
@click.option("--action-repeat", type=click.IntRange(min=1), default=None,
              help="Physics steps per agent step (default: the task's; PlaNet's per dm_control domain).")
@click.option("--precision", type=click.Choice(["float32", "bfloat16"]), default=None,
              help="Arithmetic of the planning rollouts (default float32; training stays float32).")
@set_option
@click.option("--no-tensorboard", is_flag=True)
def planet(env_name: str | None, steps: int | None, out: str | None, resume: bool, seed: int | None,
           preset: str | None, size: str | None, device: str, threads: int, seed_episodes: int | None,
           samples: int | None, horizon: int | None, action_repeat: int | None, precision: str | None,
           set_: tuple[str, ...], no_tensorboard: bool) -> None:
    """PlaNet: a recurrent state-space model learned from pixels, planned with CEM in its latent space."""
    if resume and out is None:
        raise click.UsageError("--resume needs --out RUN_DIR (the run to continue)")
    run_planet(env=env_name, steps=steps, out=out, resume=resume, seed=seed, preset=preset, size=size, device=device,
               threads=threads, seed_episodes=seed_episodes, samples=samples, horizon=horizon,
               action_repeat=action_repeat, precision=precision, settings=set_, tensorboard=not no_tensorboard)
