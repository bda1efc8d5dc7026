"""``recede train tdmpc2``: TD-MPC2 into a run directory (config, metrics, checkpoints, replay, plots)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import click

from recede._settings import parse_settings
from recede.cli._common import emit_json, progress, set_threads

__all__ = ["tdmpc2", "run_tdmpc2"]


def _default_out(env: str) -> str:
    return str(Path("runs") / f"tdmpc2-{env.replace('/', '_').replace(':', '_')}-{time.strftime('%Y%m%d-%H%M%S')}")


def run_tdmpc2(*, env: str, steps: int | None, out: str | None, resume: bool, seed: int, preset: str,
               size: str | None = None, device: str = "cpu", compile: bool = False, threads: int | None = None,
               eval_every: int | None = None, eval_episodes: int | None = None, seed_steps: int | None = None,
               samples: int | None = None, horizon: int | None = None, execute: str | None = None,
               tau: float | None = None, action_repeat: int | None = None, settings: dict[str, Any] | None = None,
               tensorboard: bool = True) -> dict[str, Any]:
    import torch

    from recede.algos import TDMPC2, tdmpc2_preset
    from recede.algos.tdmpc2 import summary
    from recede.envs import names

    set_threads(threads)
    if env not in names():
        raise click.UsageError(f"--env: unknown environment {env!r}; valid: {', '.join(names())}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise click.UsageError(f"--device {device}: CUDA is not available on this machine; use --device cpu")
    out = out or _default_out(env)
    named = dict(size=size, eval_every=eval_every, eval_episodes=eval_episodes, seed_steps=seed_steps,
                 samples=samples, horizon=horizon, execute=execute, tau=tau, action_repeat=action_repeat)
    for name in settings or {}:
        if name in {*named, "env", "seed", "steps", "compile"}:
            raise click.UsageError(f"--set {name}=...: {name} has its own option, use --{name.replace('_', '-')}")
    overrides = {**(settings or {}), **{k: v for k, v in named.items() if v is not None}}
    if steps is not None:
        overrides["steps"] = steps
    if compile:
        overrides["compile"] = True
    try:
        config = tdmpc2_preset(env, preset, seed=seed, **overrides)
        agent = TDMPC2(env, config=config, run_dir=out, resume=resume, tensorboard=tensorboard, device=device)
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        raise click.UsageError(str(e)) from None
    except ImportError as e:
        raise click.ClickException(str(e)) from None
    c = agent.config
    total = steps if steps is not None else c.steps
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
            elif e["event"] == "eval":
                live["eval"] = e["ret"]
                bar.console.print(f"evaluation at {e['env_steps']} env steps: return {e['ret']:.1f}")

        rows = agent.learn(total, callback=callback)
    agent.close()
    wall = time.perf_counter() - start
    done = agent.env_steps - start_steps
    record = {"algo": "tdmpc2", "env": env, "run_dir": out, **summary(rows), "wall_s": round(wall, 1),
              "env_steps_per_s": round(done / wall, 2) if wall > 0 else None, "updates": agent.updates,
              "seed": c.seed, "size": c.size, "device": str(agent.device), "resumed": resume}
    click.echo(f"results in {out}: config.json, metrics.csv, checkpoints/latest, replay/, plots/learning_curve.png",
               err=True)
    emit_json(record)
    return record


@click.command("tdmpc2")
@click.option("--env", "env_name", default="dmc:cartpole-balance", show_default=True,
              help="A recede.envs name (dmc:cartpole-balance, dmc:reacher-easy, cartpole-balance, ...).")
@click.option("--steps", type=click.IntRange(min=1), default=None,
              help="Environment steps in total (agent steps x action repeat). Default: the preset's.")
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Run directory (default runs/tdmpc2-ENV-TIME).")
@click.option("--resume", is_flag=True, help="Continue the run in --out (after a crash or kill).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--preset", default="small", show_default=True, type=click.Choice(["small", "default", "debug"]),
              help="small: ~1M-parameter model for a CPU; default: the paper's 5M model (GPU); debug: tests.")
@click.option("--size", type=click.Choice(["debug", "small", "default"]), default=None, help="Override the model size.")
@click.option("--device", default="cpu", show_default=True, help="torch device: cpu, cuda, cuda:1, mps ...")
@click.option("--compile", "compile_", is_flag=True, help="torch.compile the planning rollout and the update.")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="torch intra-op threads (1 is fastest for the small model on a shared CPU).")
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
@click.option("--set", "set_", metavar="NAME=VALUE", multiple=True,
              help="Any other TDMPC2Config setting, repeatable: --set lr=1e-3 --set std_min_start=0.5 "
                   "(values read as JSON, else text).")
@click.option("--no-tensorboard", is_flag=True)
def tdmpc2(env_name: str, steps: int | None, out: str | None, resume: bool, seed: int, preset: str, size: str | None,
           device: str, compile_: bool, threads: int | None, eval_every: int | None, eval_episodes: int | None,
           seed_steps: int | None, samples: int | None, horizon: int | None, execute: str | None,
           tau: float | None, action_repeat: int | None, set_: tuple[str, ...], no_tensorboard: bool) -> None:
    """TD-MPC2: a decoder-free latent model planned with MPPI, policy-prior samples and a value bootstrap."""
    if resume and out is None:
        raise click.UsageError("--resume needs --out RUN_DIR (the run to continue)")
    try:
        settings = parse_settings(set_)
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    run_tdmpc2(env=env_name, steps=steps, out=out, resume=resume, seed=seed, preset=preset, size=size, device=device,
               compile=compile_, threads=threads, eval_every=eval_every, eval_episodes=eval_episodes,
               seed_steps=seed_steps, samples=samples, horizon=horizon, execute=execute, tau=tau,
               action_repeat=action_repeat, settings=settings, tensorboard=not no_tensorboard)
