"""``recede eval RUN_DIR``: replay a saved agent, report its returns, optionally write a GIF."""

from __future__ import annotations

import click
import numpy as np

from recede.cli._common import emit_json, progress, set_threads

__all__ = ["eval_cmd"]


@click.command("eval")
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--episodes", default=5, show_default=True, type=click.IntRange(min=1))
@click.option("--seed", default=12_345, show_default=True, type=int, help="Seeds the env resets and planning.")
@click.option("--video", type=click.Path(dir_okay=False), default=None, help="Write the first episode as a GIF.")
@click.option("--max-steps", type=click.IntRange(min=1), default=None, help="Cut episodes short.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="torch intra-op threads.")
def eval_cmd(run_dir: str, episodes: int, seed: int, video: str | None, max_steps: int | None,
             threads: int | None) -> None:
    """Replay the agent saved in RUN_DIR (its latest checkpoint) and report episode returns."""
    import recede.algos  # noqa: F401  (registers the recipes)
    from recede._io import UnsafeCheckpointError
    from recede.algos import load_agent
    from recede.algos._eval import evaluate

    set_threads(threads)
    try:
        agent = load_agent(run_dir)
    except (FileNotFoundError, ValueError, UnsafeCheckpointError) as e:
        raise click.UsageError(f"RUN_DIR: {e}") from None
    limit = max_steps or agent.env.spec.max_episode_steps or 1000
    with progress() as bar:
        task = bar.add_task(f"eval {agent.config.env}", total=episodes * limit, info="")

        def cb(ep: int, t: int, total: float) -> None:
            bar.update(task, completed=ep * limit + t, info=f"episode {ep + 1}: return {total:7.1f}")

        res = evaluate(agent, episodes=episodes, seed=seed, video=video, max_steps=max_steps, callback=cb)
        bar.update(task, completed=episodes * limit)
    for i, (r, n) in enumerate(zip(res["returns"], res["lengths"], strict=True)):
        click.echo(f"episode {i + 1}: return {r:.1f} ({n} steps)", err=True)
    emit_json({"run_dir": run_dir, "env": agent.config.env, "returns": [round(r, 3) for r in res["returns"]],
               "mean_return": round(float(np.mean(res["returns"])), 3), "lengths": res["lengths"],
               "seed": seed, **({"video": res["video"]} if res["video"] else {})})
