"""``recede train tdmpc2``: TD-MPC2 into a run directory (config, metrics, checkpoints, replay, plots)."""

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

__all__ = ["tdmpc2", "run_tdmpc2"]


_FLAGS = {**{k: "--" + k.replace("_", "-") for k in ("steps", "seed", "size", "eval_every", "eval_episodes",
                                                      "seed_steps", "samples", "horizon", "execute", "tau",
                                                      "action_repeat", "compile", "env")},
          "max_minutes": "--minutes"}


def run_tdmpc2(*, env: str | None, steps: int | None, out: str | None, resume: bool, seed: int | None,
               preset: str | None, size: str | None = None, device: str = "cpu", compile: bool = False,
               threads: int | None = 1, eval_every: int | None = None, eval_episodes: int | None = None,
               seed_steps: int | None = None, samples: int | None = None, horizon: int | None = None,
               execute: str | None = None, tau: float | None = None, action_repeat: int | list | None = None,
               minutes: float | None = None, settings: tuple[str, ...] = (), tensorboard: bool = True
               ) -> dict[str, Any]:
    from recede.algos import TDMPC2, tdmpc2_preset

    set_threads(threads)
    check_env_device(env, device, several=True)
    given = recipe_changes(dict(steps=steps, seed=seed, size=size, eval_every=eval_every, eval_episodes=eval_episodes,
                                seed_steps=seed_steps, samples=samples, horizon=horizon, execute=execute, tau=tau,
                                action_repeat=action_repeat, compile=compile or None, max_minutes=minutes), settings,
                           flags=_FLAGS)
    env, out = run_target("tdmpc2", env, out, resume=resume, default_env="dmc:cartpole-balance")
    agent = open_agent(TDMPC2, tdmpc2_preset, env=env, preset=preset, default_preset="small", out=out,
                       resume=resume, given=given, flags=_FLAGS, tensorboard=tensorboard, device=device)
    rows, wall, done = train_for_steps(agent, "TD-MPC2", _progress_view())
    several = {"tasks": list(agent.tasks), "action_repeats": list(agent.action_repeats)} if len(agent.tasks) > 1 else {}
    record = steps_record("train tdmpc2", agent, out, rows, wall, done, resume=resume, **several)
    if agent.stopped_by:
        click.echo(f"stopped by --minutes {agent.config.max_minutes:g} at {agent.env_steps} of {agent.config.steps} "
                   f"env steps (then the final evaluation): this result is not the budget's", err=True)
    click.echo(f"results in {out}: config.json, metrics.csv, checkpoints/latest, replay/, plots/learning_curve.png",
               err=True)
    emit_json(record)
    return record


def _progress_view() -> Any:
    """The progress bar's view of :meth:`TDMPC2.learn`'s events (the final evaluation's aside)."""
    live: dict[str, Any] = {"last": float("nan"), "loss": float("nan"), "eval": float("nan")}

    def show(bar: Any, task: Any, e: dict[str, Any], sps: float | None) -> None:
        if e["event"] == "step":
            bar.update(task, completed=e["env_steps"],
                       info=f"return {e['return']:7.1f} | last {live['last']:7.1f} | eval {live['eval']:7.1f} | "
                            f"loss {live['loss']:6.3f} | {sps:5.1f} env steps/s")
        elif e["event"] == "pretrain":
            bar.update(task, info=f"pre-training: {e['updates']} updates on the seed data ...")
        elif e["event"] == "episode":
            live["last"] = e["ret"]
            live["loss"] = e.get("loss", float("nan"))
            where = f" in {e['task']}" if e.get("task") else ""
            bar.console.print(f"episode {e['episode'] + 1} ({e['kind']}{where}): return {e['ret']:.1f}, "
                              f"{e['env_steps']} env steps, {e['agent_steps_per_s']:.1f} agent steps/s")
        elif e["event"] == "eval":
            live["eval"] = e["ret"]

    return show


def _repeats(value: str | None) -> int | list[int] | None:
    """``--action-repeat``: ``N`` or ``N,N,...`` (one per task) as an int or a list of ints >= 1."""
    if value is None:
        return None
    try:
        got = [int(v) for v in value.split(",")]
    except ValueError:
        got = []
    if not got or min(got) < 1:
        raise click.BadParameter(f"{value!r}: an int >= 1, or comma-separated ints (one per task)")
    return got[0] if len(got) == 1 else got


@click.command("tdmpc2")
@click.option("--env", "env_name", default=None,
              help="A recede.envs name (default dmc:cartpole-balance; dmc:reacher-easy, cartpole-balance, ...), or "
                   "several, comma-separated: one multi-task model (dmc:cartpole-balance,dmc:reacher-easy).")
@steps_option
@run_options("tdmpc2", resume_help="Continue the run in --out (after a crash or kill).")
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
@click.option("--action-repeat", callback=lambda ctx, param, value: _repeats(value), default=None,
              metavar="N[,N...]",
              help="Physics steps per agent step of a dmc:* task (default 2, TD-MPC2's; TD-MPC's curves use 4); a "
                   "multi-task run: one for all its tasks or one per task (2,4).")
@click.option("--minutes", type=click.FloatRange(min=0, min_open=True), default=None,
              help="A wall-clock stop (off by default): stop before an episode that would end after this many "
                   "minutes of training, then the final evaluation; a run it cuts short says so (stopped_by).")
@set_option
@click.option("--no-tensorboard", is_flag=True)
def tdmpc2(env_name: str | None, steps: int | None, out: str | None, resume: bool, seed: int | None,
           preset: str | None, size: str | None, device: str, compile_: bool, threads: int, eval_every: int | None,
           eval_episodes: int | None,
           seed_steps: int | None, samples: int | None, horizon: int | None, execute: str | None,
           tau: float | None, action_repeat: int | list | None, minutes: float | None, set_: tuple[str, ...],
           no_tensorboard: bool) -> None:
    """TD-MPC2: a decoder-free latent model planned with MPPI, policy-prior samples and a value bootstrap."""
    require_out(resume, out)
    run_tdmpc2(env=env_name, steps=steps, out=out, resume=resume, seed=seed, preset=preset, size=size, device=device,
               compile=compile_, threads=threads, eval_every=eval_every, eval_episodes=eval_episodes,
               seed_steps=seed_steps, samples=samples, horizon=horizon, execute=execute, tau=tau,
               action_repeat=action_repeat, minutes=minutes, settings=set_, tensorboard=not no_tensorboard)
