"""``recede train muzero`` (tic-tac-toe, Connect Four or CartPole-v1) and ``recede play RUN_DIR`` (a board game
against the trained agent in the terminal)."""

from __future__ import annotations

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

__all__ = ["muzero", "play", "run_muzero"]

_ENVS = ("tictactoe", "connect4", "CartPole-v1")
_BOARDS = {"tictactoe": "cell", "connect4": "column"}  # what a move names


_FLAGS = {"env_steps": "--env-steps", "max_minutes": "--minutes", "num_simulations": "--simulations",
          "num_envs": "--num-envs", "prioritized": "--prioritized", "seed": "--seed", "env": "--env"}


def run_muzero(*, env: str | None, out: str | None, resume: bool, seed: int | None, preset: str | None,
               env_steps: int | None = None, minutes: float | None = None, simulations: int | None = None,
               num_envs: int | None = None, prioritized: bool = False, threads: int | None = 1,
               settings: tuple[str, ...] = (), tensorboard: bool = True) -> dict[str, Any]:
    from recede.algos import MuZero, muzero_preset

    set_threads(threads)
    given = recipe_changes(dict(env_steps=env_steps, max_minutes=minutes, num_simulations=simulations,
                                num_envs=num_envs, prioritized=prioritized or None, seed=seed), settings, flags=_FLAGS)
    env, out = run_target("muzero", env, out, resume=resume, default_env="tictactoe")
    agent = open_agent(MuZero, muzero_preset, env=env, preset=preset, default_preset="default", out=out,
                       resume=resume, given=given, flags=_FLAGS, tensorboard=tensorboard)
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

        row = train_guarded(agent, lambda: agent.train(callback=callback))
    if row.get("stopped_by"):
        click.echo(f"stopped by --minutes {c.max_minutes} at {row['env_steps']} of {c.env_steps} env steps: "
                   f"this result is not the preset's (its budget is env steps)", err=True)
    record = {"command": "train muzero", "algo": "muzero", "env": c.env, "run_dir": out, "seed": c.seed,
              "resumed": resume, **row}
    emit_json(record)
    return record


@click.command("muzero")
@click.option("--env", "env_name", default=None, type=click.Choice(_ENVS),
              help="The task (default tictactoe; a resumed run keeps its own).")
@run_options("muzero", resume_help="Continue the run in --out (after a crash or kill).")
@click.option("--preset", default=None, type=click.Choice(["default", "debug"]), help="Default: default.")
@click.option("--env-steps", type=click.IntRange(min=1), default=None,
              help="Environment steps in total (the preset's budget; on --resume: extends the run).")
@click.option("--minutes", type=click.FloatRange(min=0, min_open=True), default=None,
              help="A wall-time safety stop (off by default); a run it cuts short says so.")
@click.option("--simulations", type=click.IntRange(min=1), default=None, help="Simulations per self-play search.")
@click.option("--num-envs", type=click.IntRange(min=1), default=None, help="Games played side by side.")
@click.option("--prioritized", is_flag=True, help="Prioritised replay.")
@click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True, help=THREADS_HELP)
@set_option
@click.option("--no-tensorboard", is_flag=True)
def muzero(env_name: str | None, out: str | None, resume: bool, seed: int | None, preset: str | None,
           env_steps: int | None, minutes: float | None, simulations: int | None, num_envs: int | None,
           prioritized: bool, threads: int, set_: tuple[str, ...], no_tensorboard: bool) -> None:
    """MuZero: a learned model searched by batched (Gumbel) MCTS, trained in self-play."""
    require_out(resume, out)
    run_muzero(env=env_name, out=out, resume=resume, seed=seed, preset=preset, env_steps=env_steps, minutes=minutes,
               simulations=simulations, num_envs=num_envs, prioritized=prioritized, threads=threads, settings=set_,
               tensorboard=not no_tensorboard)


def _read_move(what: str, n: int, legal: Any) -> int:
    """Prompt until the user names a legal move 1..n (``q`` quits); returns it 0-based."""
    while True:
        text = click.prompt(f"your move ({what} 1-{n}, q to quit)", type=str, err=True).strip().lower()
        if text in ("q", "quit", "exit"):
            raise click.Abort()
        if not text.isdigit() or not 1 <= int(text) <= n:
            click.echo(f"type a {what} number from 1 to {n} (or q to quit), not {text!r}", err=True)
            continue
        if legal[int(text) - 1]:
            return int(text) - 1
        click.echo(f"{what} {text} is full; choose another" if what == "column" else
                   f"cell {text} is taken; choose an empty cell", err=True)


@click.command("play")
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False))
@click.option("--second", is_flag=True, help="Let the agent move first (you play O).")
@click.option("--simulations", type=click.IntRange(min=1), default=None, help="Agent's simulations per move.")
def play(run_dir: str, second: bool, simulations: int | None) -> None:
    """Play a board game (tic-tac-toe or Connect Four) against the agent trained in RUN_DIR (moves from
    stdin, numbered from 1)."""
    from recede._io import UnsafeCheckpointError
    from recede.algos import load_agent

    try:
        agent = load_agent(run_dir)
    except (FileNotFoundError, ValueError, KeyError, UnsafeCheckpointError) as e:
        raise click.UsageError(f"RUN_DIR {run_dir}: {e}") from None
    env = agent.make_env()
    board = env.unwrapped
    if agent.env_name not in _BOARDS or not hasattr(board, "render_board"):
        raise click.UsageError(f"RUN_DIR {run_dir} holds a {agent.env_name} agent; play needs a board game run "
                               f"({', '.join(_BOARDS)})")
    what, n = _BOARDS[agent.env_name], env.action_space.n
    obs, info = env.reset()
    human = 1 if second else 0
    moves: list[int] = []
    click.echo(f"You are {'O' if second else 'X'}. Name a {what} 1-{n}"
               + (" (left to right, top to bottom)." if what == "cell" else " (left to right)."))
    while True:
        if board.to_play == human:
            click.echo(board.render_board())
            a = _read_move(what, n, info["action_mask"])
        else:
            kwargs = {} if simulations is None else {"simulations": simulations}
            a = int(agent.act(obs, action_mask=info["action_mask"], **kwargs))
            click.echo(f"agent plays {a + 1}")
        moves.append(a + 1)
        obs, _, term, _, info = env.step(a)
        if term:
            break
    click.echo(board.render_board())
    w = info["winner"]
    outcome = "draw" if w == -1 else ("you win" if w == human else "agent wins")
    click.echo(outcome)
    emit_json({"command": "play", "run_dir": run_dir, "moves": moves, "result": outcome})
