"""``recede eval RUN_DIR``: replay any recipe's saved agent in its run's own env settings, report its returns
(board games: games against the expert as first and as second player), optionally write a GIF; ``--set`` plans
with other search settings than the saved ones (a longer horizon, more samples) without retraining."""

from __future__ import annotations

import click

from recede.cli._common import emit_json, progress, set_threads

__all__ = ["eval_cmd"]


@click.command("eval")
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--episodes", default=5, show_default=True, type=click.IntRange(min=1),
              help="Episodes (board games: games per side against the expert).")
@click.option("--seed", default=12_345, show_default=True, type=int, help="Seeds the env resets and planning.")
@click.option("--video", type=click.Path(dir_okay=False), default=None, help="Write the first episode as a GIF.")
@click.option("--max-steps", type=click.IntRange(min=1), default=None, help="Cut episodes short.")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True, help="torch intra-op threads.")
@click.option("--task", "task_name", default=None,
              help="The task to evaluate, for a run of several (one of its --env names).")
@click.option("--checkpoint", default=None, metavar="NAME",
              help="One of the run's checkpoints (default latest; at10000: the one kept at 10 000 env steps, see the "
                   "keep_every setting).")
@click.option("--set", "set_", metavar="NAME=VALUE", multiple=True,
              help="Plan with another search setting than the saved one, repeatable: --set horizon=6 --set "
                   "samples=1000 (the recipe's planning settings only; values read as JSON, else text).")
def eval_cmd(run_dir: str, episodes: int, seed: int, video: str | None, max_steps: int | None, threads: int,
             task_name: str | None, checkpoint: str | None, set_: tuple[str, ...]) -> None:
    """Replay the agent saved in RUN_DIR (its latest checkpoint, or --checkpoint) and report episode returns (a
    multi-task run: of one --task); --set NAME=VALUE plans with other search settings (horizon, samples, ...)."""
    from gymnasium.error import DependencyNotInstalled

    from recede._io import UnsafeCheckpointError
    from recede._settings import parse_settings
    from recede.algos import PlanningError, load_agent

    set_threads(threads)
    try:
        planning = parse_settings(set_)
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    try:
        agent = load_agent(run_dir, checkpoint=checkpoint, planning=planning)
    except PlanningError as e:
        raise click.UsageError(f"--set: {e}") from None
    except (FileNotFoundError, ValueError, KeyError, UnsafeCheckpointError) as e:
        flag = "--checkpoint" if checkpoint is not None and "checkpoint" in str(e) else "RUN_DIR"
        raise click.UsageError(f"{flag}: {e}") from None
    tasks = agent.tasks
    if task_name is None and len(tasks) > 1:
        raise click.UsageError(f"--task: {run_dir} is a run of {len(tasks)} tasks; evaluate one with --task NAME, "
                               f"NAME one of {', '.join(tasks)}")
    if task_name is not None:
        if task_name not in tasks:
            raise click.UsageError(f"--task: unknown task {task_name!r} of {run_dir}; valid: {', '.join(tasks)}")
        agent = agent.for_task(task_name)
    if video is not None and not video.lower().endswith(".gif"):
        raise click.UsageError(f"--video {video}: write a .gif file (e.g. --video episode.gif)")
    limit = min(max_steps or agent.episode_limit, agent.episode_limit)
    with progress() as bar:
        task = bar.add_task(f"eval {agent.env_name}", total=episodes * limit, info="")

        def cb(ep: int, t: int, total: float) -> None:
            bar.update(task, completed=ep * limit + t, info=f"episode {ep + 1}: return {total:7.1f}")

        try:
            res = agent.evaluate(episodes, seed=seed, video=video, max_steps=max_steps, callback=cb)
        except ValueError as e:
            raise click.UsageError(str(e)) from None
        except DependencyNotInstalled as e:
            raise click.ClickException(f"--video: rendering {agent.env_name} needs a package that is missing: {e}") \
                from None
        bar.update(task, completed=episodes * limit)
    if res.games is not None:
        for side, g in res.games.items():
            click.echo(f"as {side} player: {g['wins']} won, {g['draws']} drawn, {g['losses']} lost", err=True)
    else:
        for i, (r, n) in enumerate(zip(res.returns, res.lengths, strict=True)):
            click.echo(f"episode {i + 1}: return {r:.1f} ({n} steps)", err=True)
    emit_json({"command": "eval", "run_dir": run_dir, "algo": agent.algo, "env": agent.env_name, **res.to_dict(),
               "seed": seed, **({"task": task_name} if task_name is not None else {}),
               **({"checkpoint": checkpoint} if checkpoint is not None else {}),
               **({"planning": planning} if planning else {})})
