"""``recede train muzero`` (tic-tac-toe, Connect Four or CartPole-v1) and ``recede play RUN_DIR`` (a board game
against the trained agent in the terminal)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import click

from recede.cli._common import emit_json, progress, set_threads

__all__ = ["muzero", "play", "run_muzero"]

_ENVS = ("tictactoe", "connect4", "CartPole-v1")
_BOARDS = {"tictactoe": "cell", "connect4": "column"}  # what a move names


def run_muzero(*, env: str, out: str | None, resume: bool, seed: int, preset: str, env_steps: int | None = None,
               minutes: float | None = None, simulations: int | None = None, num_envs: int | None = None,
               prioritized: bool = False, threads: int | None = None, tensorboard: bool = True) -> dict[str, Any]:
    from recede.algos import MuZero, muzero_preset

    set_threads(threads)
    out = out or str(Path("runs") / f"muzero-{env}-{time.strftime('%Y%m%d-%H%M%S')}")
    overrides: dict[str, Any] = {k: v for k, v in dict(env_steps=env_steps, max_minutes=minutes,
                                                        num_simulations=simulations, num_envs=num_envs).items()
                                 if v is not None}
    if prioritized:
        overrides["prioritized"] = True
    try:
        config = muzero_preset(env, preset, seed=seed, **overrides)
        agent = MuZero(config=config, run_dir=out, resume=resume, tensorboard=tensorboard)
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        raise click.UsageError(str(e)) from None
    c = agent.config
    with progress() as bar:
        task = bar.add_task(f"MuZero {c.env}", total=c.env_steps, completed=agent.env_steps, info="")

        def callback(e: dict[str, Any]) -> None:
            if e["event"] == "step":
                bar.update(task, completed=e["env_steps"],
                           info=f"loss {e['loss']:6.3f} | games {e['games']} | {e['steps_per_s']:6.1f} steps/s")
            elif e["event"] == "report":
                if "first_losses" in e:
                    msg = (f"vs the expert: first {e['first_wins']}W/{e['first_draws']}D/{e['first_losses']}L, "
                           f"second {e['second_wins']}W/{e['second_draws']}D/{e['second_losses']}L")
                else:
                    msg = f"eval return {e['eval_return']:.1f}"
                bar.console.print(f"{e['env_steps']} env steps, {e['updates']} updates, {e['wall_s']} s: {msg}")

        row = agent.train(callback=callback)
    record = {"command": "train muzero", "run_dir": out, **row}
    emit_json(record)
    return record


@click.command("muzero")
@click.option("--env", "env_name", default="tictactoe", show_default=True, type=click.Choice(_ENVS))
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Run directory (default runs/muzero-ENV-TIME).")
@click.option("--resume", is_flag=True, help="Continue the run in --out (after a crash or kill).")
@click.option("--seed", default=0, show_default=True, type=int)
@click.option("--preset", default="default", show_default=True, type=click.Choice(["default", "debug"]))
@click.option("--env-steps", type=click.IntRange(min=1), default=None, help="Environment steps in total.")
@click.option("--minutes", type=click.FloatRange(min=0), default=None, help="Training wall-time limit.")
@click.option("--simulations", type=click.IntRange(min=1), default=None, help="Simulations per self-play search.")
@click.option("--num-envs", type=click.IntRange(min=1), default=None, help="Games played side by side.")
@click.option("--prioritized", is_flag=True, help="Prioritised replay.")
@click.option("--threads", type=click.IntRange(min=1), default=None, help="torch intra-op threads.")
@click.option("--no-tensorboard", is_flag=True)
def muzero(env_name: str, out: str | None, resume: bool, seed: int, preset: str, env_steps: int | None,
           minutes: float | None, simulations: int | None, num_envs: int | None, prioritized: bool,
           threads: int | None, no_tensorboard: bool) -> None:
    """MuZero: a learned model searched by batched (Gumbel) MCTS, trained in self-play."""
    if resume and out is None:
        raise click.UsageError("--resume needs --out RUN_DIR (the run to continue)")
    run_muzero(env=env_name, out=out, resume=resume, seed=seed, preset=preset, env_steps=env_steps, minutes=minutes,
               simulations=simulations, num_envs=num_envs, prioritized=prioritized, threads=threads,
               tensorboard=not no_tensorboard)


@click.command("play")
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--second", is_flag=True, help="Let the agent move first (you play O).")
@click.option("--simulations", type=click.IntRange(min=1), default=None, help="Agent's simulations per move.")
def play(run_dir: str, second: bool, simulations: int | None) -> None:
    """Play a board game (tic-tac-toe or Connect Four) against the MuZero agent trained in RUN_DIR (moves from
    stdin, numbered from 1)."""
    import numpy as np

    from recede.algos import MuZero
    from recede.envs import make

    try:
        agent = MuZero.load(run_dir)
    except (FileNotFoundError, ValueError, KeyError) as e:
        raise click.UsageError(f"RUN_DIR {run_dir}: {e}") from None
    if agent.config.env not in _BOARDS:
        raise click.UsageError(f"RUN_DIR {run_dir} holds a {agent.config.env} agent; play needs a board game run "
                               f"({', '.join(_BOARDS)})")
    env = make(agent.config.env)
    what, n = _BOARDS[agent.config.env], env.num_actions
    obs, info = env.reset()
    human = 1 if second else 0
    moves: list[int] = []
    click.echo(f"You are {'O' if second else 'X'}. Name a {what} 1-{n}"
               + (" (left to right, top to bottom)." if what == "cell" else " (left to right)."))
    while True:
        if env.to_play == human:
            click.echo(env.render_board())
            while True:
                move = click.prompt("your move", type=click.IntRange(1, n), err=True)
                if info["action_mask"][move - 1]:
                    break
                click.echo(f"{what} {move} is full; choose another" if what == "column" else
                           f"cell {move} is taken; choose an empty cell", err=True)
            a = move - 1
        else:
            a = int(agent.act(obs[None], np.asarray(info["action_mask"])[None], simulations=simulations)[0])
            click.echo(f"agent plays {a + 1}")
        moves.append(a + 1)
        obs, _, term, _, info = env.step(a)
        if term:
            break
    click.echo(env.render_board())
    w = info["winner"]
    outcome = "draw" if w == -1 else ("you win" if w == human else "agent wins")
    click.echo(outcome)
    emit_json({"command": "play", "run_dir": run_dir, "moves": moves, "result": outcome})
