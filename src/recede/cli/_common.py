"""What every command shares: the closing JSON line, progress bars, torch's thread setting, and the plumbing of
``recede train RECIPE`` (its common options, opening the run, training under a progress bar)."""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from typing import Any

import click
import torch
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from recede._io import json_safe

__all__ = ["emit_json", "progress", "set_threads", "set_option", "recipe_changes", "open_agent", "train_guarded",
           "THREADS_HELP", "run_options", "steps_option", "require_out", "check_env_device", "run_target",
           "train_for_steps", "steps_record"]


def emit_json(record: dict[str, Any]) -> None:
    """Print the one closing JSON line a script can parse (non-finite floats become null)."""
    sys.stdout.write(json.dumps(json_safe(record)) + "\n")
    sys.stdout.flush()


def progress() -> Progress:
    """A progress bar on stderr, so that stdout stays parseable."""
    from rich.console import Console

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TextColumn("{task.fields[info]}"), console=Console(stderr=True), transient=False)


def set_threads(threads: int | None) -> None:
    """Set torch's intra-op threads (None: leave torch's default)."""
    if threads is not None:
        torch.set_num_threads(threads)


# ------------------------------------------------------------------------------------------ recipes
THREADS_HELP = ("torch intra-op threads (default 1: recede's CPU recipes are small models, and a second thread "
                "stalls whenever the other core is busy)")


def set_option(f: Any) -> Any:
    """The ``--set NAME=VALUE`` option every ``recede train`` recipe takes (values read as JSON, else text)."""
    return click.option("--set", "set_", metavar="NAME=VALUE", multiple=True,
                        help="Any other setting of the recipe's config, repeatable: --set lr=1e-3 (values read "
                             "as JSON, else text).")(f)


def run_options(algo: str, *, resume_help: str = "Continue the run in --out (after a crash or kill, or to extend "
                                                    "it).") -> Callable[[Any], Any]:
    """The ``--out``, ``--resume`` and ``--seed`` options of ``recede train ALGO``, in that order."""
    options = [click.option("--out", type=click.Path(file_okay=False), default=None,
                            help=f"Run directory (default runs/{algo}-ENV-TIME)."),
               click.option("--resume", is_flag=True, help=resume_help),
               click.option("--seed", default=None, type=int, help="Default 0.")]

    def decorate(f: Any) -> Any:
        for option in reversed(options):
            f = option(f)
        return f

    return decorate


def steps_option(f: Any) -> Any:
    """The ``--steps`` budget of a recipe trained for a number of environment steps."""
    return click.option("--steps", type=click.IntRange(min=1), default=None,
                        help="Environment steps in total (agent steps x action repeat). Default: the preset's; on "
                             "--resume: extends the run.")(f)


def require_out(resume: bool, out: str | None) -> None:
    """``--resume`` continues the run named by ``--out``: a usage error without one."""
    if resume and out is None:
        raise click.UsageError("--resume needs --out RUN_DIR (the run to continue)")


def check_env_device(env: str | None, device: str, *, several: bool = False) -> None:
    """Usage errors for an ``--env`` that ``recede.envs`` does not know and a ``--device cuda`` without CUDA.

    ``several``: ``--env`` may be a comma-separated list (a multi-task run); each name is checked."""
    from recede.envs import names

    if env is not None:
        for name in (env.split(",") if several else [env]):
            if name.strip() not in names():
                what = f" in --env {env!r}" if several and "," in env else ""
                raise click.UsageError(f"--env: unknown environment {name.strip()!r}{what}; "
                                       f"valid: {', '.join(names())}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise click.UsageError(f"--device {device}: CUDA is not available on this machine; use --device cpu")


def run_target(algo: str, env: str | None, out: str | None, *, resume: bool, default_env: str
               ) -> tuple[str | None, str]:
    """``(env, out)`` of a run: a new one trains ``default_env`` unless told otherwise (a resumed one keeps its
    own, ``None`` here); ``out`` defaults to ``runs/ALGO-ENV-TIME``."""
    from recede.algos._agent import default_run_dir

    if not resume:
        env = env or default_env
    return env, out or default_run_dir(algo, env or "run")


def recipe_changes(options: dict[str, Any], pairs: tuple[str, ...], *, flags: dict[str, str]) -> dict[str, Any]:
    """The settings a user gave: ``options`` that are not ``None`` and the ``--set`` pairs.

    ``flags`` maps a setting to its own option (``{"horizon": "--horizon"}``); ``--set`` of such a setting is a
    usage error naming the option.
    """
    from recede._settings import parse_settings

    try:
        settings = parse_settings(pairs)
    except ValueError as e:
        raise click.UsageError(str(e)) from None
    for name in settings:
        if name in flags:
            raise click.UsageError(f"--set {name}=...: {name} has its own option, use {flags[name]}")
    return {**settings, **{k: v for k, v in options.items() if v is not None}}


def open_agent(cls: Any, preset_fn: Any, *, env: str | None, preset: str | None, default_preset: str,
               out: str, resume: bool, given: dict[str, Any], flags: dict[str, str], **kwargs: Any) -> Any:
    """Build a recipe's agent for ``recede train``: a new run from ``preset_fn(env, preset, **given)``, or a
    resumed one where ``given`` must be budgets or equal the saved settings (one error otherwise)."""
    from recede.algos import ResumeError

    try:
        if resume:
            return cls(env, run_dir=out, resume=True, preset=preset, **given, **kwargs)
        p = preset or default_preset
        return cls(config=preset_fn(env, p, **given), run_dir=out, preset=p, **kwargs)
    except ResumeError as e:
        flag = flags.get(e.name, "--env" if e.name == "env" else "--preset" if e.name == "preset"
                         else f"--set {e.name}=")
        raise click.UsageError(f"{flag} {e.given!r} differs from the run's saved {e.name}={e.saved!r}: a resumed "
                               f"run keeps its settings (it can change only its budgets). Drop {flag.split()[0]}, "
                               f"or start a new run in another --out") from None
    except (FileExistsError, FileNotFoundError, ValueError) as e:
        raise click.UsageError(str(e)) from None
    except ImportError as e:
        raise click.ClickException(str(e)) from None


def train_guarded(agent: Any, learn: Any) -> Any:
    """Run ``learn()``; a non-finite loss ends the command with one message (the last checkpoint is kept)."""
    from recede.algos import NonFiniteLossError

    try:
        return learn()
    except NonFiniteLossError as e:
        run = getattr(agent, "run", None)
        where = f" ({run.path}/checkpoints/latest)" if run is not None else ""
        raise click.ClickException(f"{e}{where}") from None
    finally:
        agent.close()


# ------------------------------------------------------------------------------------ step-budget recipes
def train_for_steps(agent: Any, label: str, show: Callable[[Any, Any, dict[str, Any], float | None], None]
                    ) -> tuple[list[dict[str, Any]], float, int]:
    """Train ``agent`` to its config's ``steps`` env steps under a progress bar: ``(rows, wall s, env steps done)``.

    The bar follows the final evaluation and prints each evaluation's line itself; ``show(bar, task, event, sps)``
    shows the recipe's events, evaluations included (``sps``: env steps per second of this command, on ``"step"``
    events; else ``None``).
    """
    c = agent.config
    start, start_steps = time.perf_counter(), agent.env_steps
    eval_total = [0]
    with progress() as bar:
        task = bar.add_task(f"{label} {c.env}", total=c.steps, completed=agent.env_steps, info="")

        def callback(e: dict[str, Any]) -> None:
            if e["event"] == "final_eval_start":
                eval_total[0] = e["episodes"] * e["limit"]
                of = f" of {e['task']}" if e.get("task") else ""
                bar.update(task, description=f"final evaluation{of}, {e['episodes']} episodes", total=eval_total[0],
                           completed=0)
            elif e["event"] == "eval_step":
                bar.update(task, completed=e["episode"] * eval_total[0] // max(c.final_eval_episodes, 1) + e["t"],
                           info=f"episode {e['episode'] + 1}: return {e['return']:7.1f}")
            elif e["event"] == "eval":
                what = f"final evaluation ({e['eval_episodes']} episodes)" if e.get("final") else "evaluation"
                of = f" of {e['task']}" if e.get("task") else ""
                bar.console.print(f"{what}{of} at {e['env_steps']} env steps: return {e['ret']:.1f}")
                show(bar, task, e, None)
            else:
                sps = ((e["env_steps"] - start_steps) / max(time.perf_counter() - start, 1e-9)
                       if e["event"] == "step" else None)
                show(bar, task, e, sps)

        rows = train_guarded(agent, lambda: agent.learn(c.steps, callback=callback))
    return rows, time.perf_counter() - start, agent.env_steps - start_steps


def steps_record(command: str, agent: Any, out: str, rows: list[dict[str, Any]], wall: float, done: int, *,
                 resume: bool, **settings: Any) -> dict[str, Any]:
    """The closing JSON record of a step-budget recipe's ``recede train`` (``settings`` go after ``size``).

    Besides the summary: ``train_s`` (the run's training time over all its invocations, the final evaluation not
    counted), ``stopped_by`` (``"max_minutes"`` when the wall-clock stop ended it short of its budget) and
    ``final_eval_returns`` (the final evaluation's episode returns; a multi-task run: ``{task: [...]}``)."""
    from recede.algos._agent import summary

    c = agent.config
    finals = agent.final_eval_returns
    return {"command": command, "algo": agent.algo, "env": c.env, "run_dir": out, **summary(rows),
            "final_eval_returns": finals if len(finals) > 1 else next(iter(finals.values()), []),
            "train_s": round(agent.train_seconds, 1), "stopped_by": agent.stopped_by,
            "wall_s": round(wall, 1), "env_steps_per_s": round(done / wall, 2) if wall > 0 else None,
            "updates": agent.updates, "eval_episodes": c.final_eval_episodes, "action_repeat": agent.action_repeat,
            "nonfinite": int(sum(int(r.get("nonfinite", 0) or 0) for r in rows)), "seed": c.seed, "size": c.size,
            **settings, "device": str(agent.device), "resumed": resume}
