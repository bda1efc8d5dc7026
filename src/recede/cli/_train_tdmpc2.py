"""``recede train tdmpc2``: TD-MPC2 into a run directory (config, metrics, checkpoints, replay, plots)."""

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

__all__ = ["tdmpc2", "run_tdmpc2"]


_FLAGS = {k: "--" + k.replace("_", "-") for k in ("steps", "seed", "size", "eval_every", "eval_episodes",
                                                   "seed_steps", "samples", "horizon", "execute", "tau",
                                                   "action_repeat", "compile", "env")}


def run_tdmpc2(*, env: str | None, steps: int | None, out: str | None, resume: bool, seed: int | None,
               preset: str | None, size: str | None = None, device: str = "cpu", compile: bool = False,
               threads: int | None = 1, eval_every: int | None = None, eval_episodes: int | None = None,
               seed_steps: int | None = None, samples: int | None = None, horizon: int | None = None,
               execute: str | None = None, tau: float | None = None, action_repeat: int | None = None,
               settings: tuple[str, ...] = (), tensorboard: bool = True) -> dict[str, Any]:
    import torch

    from recede.algos import TDMPC2, tdmpc2_preset
    from recede.algos._agent import default_run_dir
    from recede.algos.tdmpc2 import summary
    from recede.envs import names

    set_threads(threads)
    if env is not None and env not in names():
        raise click.UsageError(f"--env: unknown environment {env!r}; valid: {', '.join(names())}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise click.UsageError(f"--device {device}: CUDA is not available on this machine; use --device cpu")
    given = recipe_changes(dict(steps=steps, seed=seed, size=size, eval_every=eval_every, eval_episodes=eval_episodes,
                                seed_steps=seed_steps, samples=samples, horizon=horizon, execute=execute, tau=tau,
                                action_repeat=action_repeat, compile=compile or None), settings, flags=_FLAGS)
    if not resume:
        env = env or "dmc:cartpole-balance"
    out = out or default_run_dir("tdmpc2", env or "run")
    agent = open_agent(TDMPC2, tdmpc2_preset, env=env, preset=preset, default_preset="small", out=out,
                       resume=resume, given=given, flags=_FLAGS, tensorboard=tensorboard, device=device)
    c = agent.config
    env = c.env
    total = c.steps
    start = time.perf_counter()
    start_steps = agent.env_steps
    live: dict[str, Any] = {"last": float("nan"), "loss": float("nan"), "eval": float("nan")}
    with progress() as bar:
        task = bar.add_task(f"TD-MPC2 {env}", total=total, completed=agent.env_steps, info="")

        def callback(e: dict[str, Any]) -> None:
            if e["event"] == "step":
                sps = (e["env_steps"] - start_steps) / max(time.perf_counter() - start, 1e-9)
                bar.update(task, completed=e["env_steps"],
                           info=f"return {e['return']:7.1f} | last {live['last']:7.1f} | eval {live['eval']:7.1f} | "
                                f"loss {live['loss']:6.3f} | {sps:5.1f} env steps/s")
            elif e["event"] == "pretrain":
                bar.update(task, info=f"pre-training: {e['updates']} updates on the seed data ...")
            elif e["event"] == "episode":
                live["last"] = e["ret"]
                live["loss"] = e.get("loss", float("nan"))
                bar.console.print(f"episode {e['episode'] + 1} ({e['kind']}): return {e['ret']:.1f}, "
                                  f"{e['env_steps']} env steps, {e['agent_steps_per_s']:.1f} agent steps/s")
            elif e["event"] == "final_eval_start":
                live["eval_total"] = e["episodes"] * e["limit"]
                bar.update(task, description=f"final evaluation, {e['episodes']} episodes", total=live["eval_total"],
                           completed=0)
            elif e["event"] == "eval_step":
                bar.update(task, completed=e["episode"] * live["eval_total"] // max(c.final_eval_episodes, 1) + e["t"],
                           info=f"episode {e['episode'] + 1}: return {e['return']:7.1f}")
            elif e["event"] == "eval":
                live["eval"] = e["ret"]
                what = f"final evaluation ({e['eval_episodes']} episodes)" if e.get("final") else "evaluation"
                bar.console.print(f"{what} at {e['env_steps']} env steps: return {e['ret']:.1f}")

        rows = train_guarded(agent, lambda: agent.learn(total, callback=callback))
    wall = time.perf_counter() - start
    done = agent.env_steps - start_steps
    record = {"command": "train tdmpc2", "algo": "tdmpc2", "env": env, "run_dir": out, **summary(rows),
              "wall_s": round(wall, 1),
              "env_steps_per_s": round(done / wall, 2) if wall > 0 else None, "updates": agent.updates,
              "eval_episodes": c.final_eval_episodes, "action_repeat": agent.action_repeat,
              "nonfinite": int(sum(int(r.get("nonfinite", 0) or 0) for r in rows)),
              "seed": c.seed, "size": c.size, "device": str(agent.device), "resumed": resume}
    click.echo(f"results in {out}: config.json, metrics.csv, checkpoints/latest, replay/, plots/learning_curve.png",
               err=True)
    emit_json(record)
    return record


@click.command("tdmpc2")
@click.option("--env", "env_name", default=None,
              help="A recede.envs name (default dmc:cartpole-balance; dmc:reacher-easy, cartpole-balance, ...).")
@click.option("--steps", type=click.IntRange(min=1), default=None,
              help="Environment steps in total (agent steps x action repeat). Default: the preset's; on --resume: "
                   "extends the run.")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Run directory (default runs/tdmpc2-ENV-TIME).")
@click.option("--resume", is_flag=True, help="Continue the run in --out (after a crash or kill).")
@click.option("--seed", default=None, type=int, help="Default 0.")
@click.option("--preset", default=None, type=click.Choice(["small", "default", "debug"]),
              help="small (the default): ~1M-parameter model for a CPU; default: the paper's 5M model (GPU); "
                   "debug: tests.")
@click.option("--size", type=click.Choice(["debug", "small", "default"]), default=None, help="Override the model size.")
@click.option("--device", default="cpu", show_default=True, help="torch device: cpu, cuda, cuda:1, mps ...")
@click.option("--compile", "compile_", is_flag=True, help="torch.compile the planning rollout and the update.")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True, help=THREADS_HELP)
@click.option("--eval-every", type=click.IntRange(min=0), default=None, help="Evaluate every N env steps (0: never).")
@click.option("--eval-episodes", type=click.IntRange(min=1), default=None)
@click.option("--seed-steps", type=click.IntRange(min=1), default=None, help="Random agent steps before training.")
@click.option("--samples", type=click.IntRange(min=2), default=None, help="MPPI samples per iteration.")
@click.option("--horizon", type=click.IntRange(min=1), default=None)
@click.option("--execute", type=click.Choice(["sample", "mean"]), default=None,
              help="Act with MPPI's weighted mean (the default) or with an elite drawn by its weight (TD-MPC2).")
@click.option("--tau", type=click.FloatRange(min=0, max=1, min_open=True), default=None,
              help="EMA rate of the target Q heads (small preset 0.05, the paper's 0.01).")
@click.option("--action-repeat", type=click.IntRange(min=1), default=None,
              help="Physics steps per agent step of a dmc:* task (default 2, TD-MPC2's; TD-MPC's curves use 4).")
@set_option
@click.option("--no-tensorboard", is_flag=True)
def tdmpc2(env_name: str | None, steps: int | None, out: str | None, resume: bool, seed: int | None,
           preset: str | None, size: str | None, device: str, compile_: bool, threads: int, eval_every: int | None,
           eval_episodes: int | None,
           seed_steps: int | None, samples: int | None, horizon: int | None, execute: str | None,
           tau: float | None, action_repeat: int | None, set_: tuple[str, ...], no_tensorboard: bool) -> None:
    """TD-MPC2: a decoder-free latent model planned with MPPI, policy-prior samples and a value bootstrap."""
    if resume and out is None:
        raise click.UsageError("--resume needs --out RUN_DIR (the run to continue)")
    run_tdmpc2(env=env_name, steps=steps, out=out, resume=resume, seed=seed, preset=preset, size=size, device=device,
               compile=compile_, threads=threads, eval_every=eval_every, eval_episodes=eval_episodes,
               seed_steps=seed_steps, samples=samples, horizon=horizon, execute=execute, tau=tau,
               action_repeat=action_repeat, settings=set_, tensorboard=not no_tensorboard)
