"""What every command shares: the closing JSON line, progress bars, and torch's thread setting."""

from __future__ import annotations

import json
import sys
from typing import Any

import click
import torch
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from recede._io import json_safe

__all__ = ["emit_json", "progress", "set_threads", "set_option", "recipe_changes", "open_agent", "train_guarded",
           "THREADS_HELP"]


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
