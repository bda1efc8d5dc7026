"""What every command shares: the closing JSON line, progress bars, and torch's thread setting."""

from __future__ import annotations

import json
import sys
from typing import Any

import torch
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from recede._io import json_safe

__all__ = ["emit_json", "progress", "set_threads"]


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
