"""The run directory every recipe writes, the same for all of them, and resuming it after a kill.

Layout::

    RUN/
      config.json          the resolved settings ({"algo": ..., "env": ..., ...})
      metrics.csv          one row per episode (rewritten atomically)
      tb/                  TensorBoard event files (optional)
      checkpoints/latest/  weights.safetensors + state.json (recipe state, counters, metric rows)
      replay/              episode_000000.npz ..., pending.npz while an episode is being collected
      plots/               learning_curve.png, ...

Every file is written atomically (``recede._io``), so after ``SIGKILL`` at any moment the directory
holds the last complete state and ``RunDir(path, resume=True)`` continues from it.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from recede._io import atomic_write_json, atomic_write_text, load_checkpoint, read_json, save_checkpoint

__all__ = ["RunDir", "register_recipe", "load_agent", "recipe_names"]

CONFIG = "config.json"
METRICS = "metrics.csv"


class RunDir:
    """A run directory: config, metrics (CSV + TensorBoard), checkpoints, replay data and plots.

    Args:
        path: the folder.
        resume: continue the run in ``path`` (it must hold a ``config.json``); without it, ``path``
            must not exist or be empty.
        tensorboard: also log metrics to ``tb/`` (imports tensorboard lazily).
    """

    def __init__(self, path: str | os.PathLike, *, resume: bool = False, tensorboard: bool = True) -> None:
        self.path = Path(path)
        self.resume = resume
        if resume:
            if not (self.path / CONFIG).is_file():
                raise FileNotFoundError(f"--resume: {self.path} holds no {CONFIG}; it is not a run directory")
        elif self.path.exists() and any(self.path.iterdir()):
            raise FileExistsError(f"run directory {self.path} already exists and is not empty; "
                                  f"pass --resume to continue it or choose another --out")
        self.path.mkdir(parents=True, exist_ok=True)
        for sub in ("checkpoints", "replay", "plots"):
            (self.path / sub).mkdir(exist_ok=True)
        self.rows: list[dict[str, Any]] = []
        self._tb_enabled = tensorboard
        self._tb: Any = None

    # ------------------------------------------------------------------------------------ folders
    @property
    def replay_dir(self) -> Path:
        return self.path / "replay"

    @property
    def plots_dir(self) -> Path:
        return self.path / "plots"

    @property
    def checkpoint_dir(self) -> Path:
        return self.path / "checkpoints" / "latest"

    # ------------------------------------------------------------------------------------ config
    def write_config(self, config: dict[str, Any]) -> None:
        atomic_write_json(self.path / CONFIG, config)

    def read_config(self) -> dict[str, Any]:
        return read_json(self.path / CONFIG)

    # ------------------------------------------------------------------------------------ metrics
    def log(self, row: dict[str, Any], *, step: int | None = None) -> None:
        """Append a metrics row; rewrite ``metrics.csv`` atomically and log numbers to TensorBoard."""
        self.rows.append(dict(row))
        self._write_csv()
        if self._tb_enabled:
            tb = self._writer()
            x = step if step is not None else len(self.rows)
            for k, v in row.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    tb.add_scalar(k, v, x)
            tb.flush()

    def set_rows(self, rows: list[dict[str, Any]]) -> None:
        """Replace the metric rows (on resume: the rows the checkpoint vouches for)."""
        self.rows = [dict(r) for r in rows]
        self._write_csv()

    def _write_csv(self) -> None:
        keys: list[str] = []
        for r in self.rows:
            keys += [k for k in r if k not in keys]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=keys)
        w.writeheader()
        for r in self.rows:
            w.writerow(r)
        atomic_write_text(self.path / METRICS, buf.getvalue())

    def _writer(self) -> Any:
        if self._tb is None:
            from torch.utils.tensorboard import SummaryWriter

            # purge_step drops events a killed run logged after its last checkpoint
            purge = len(self.rows) if self.resume else None
            self._tb = SummaryWriter(log_dir=str(self.path / "tb"), purge_step=purge)
        return self._tb

    def close(self) -> None:
        if self._tb is not None:
            self._tb.close()
            self._tb = None

    # ------------------------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, tensors: dict[str, Any], state: dict[str, Any]) -> Path:
        """Write ``checkpoints/latest`` (the metric rows go along, so a resume restores them)."""
        return save_checkpoint(self.checkpoint_dir, tensors, {**state, "metrics_rows": self.rows})

    def has_checkpoint(self) -> bool:
        return (self.checkpoint_dir / "state.json").is_file()

    def load_checkpoint(self) -> tuple[dict[str, Any], dict[str, Any]]:
        tensors, state = load_checkpoint(self.checkpoint_dir)
        return tensors, state


# ---------------------------------------------------------------------------------------- recipes
_RECIPES: dict[str, Callable[..., Any]] = {}


def register_recipe(name: str, loader: Callable[..., Any]) -> None:
    """Make ``load_agent`` able to rebuild runs whose ``config.json`` says ``"algo": name``."""
    _RECIPES[name] = loader


def recipe_names() -> tuple[str, ...]:
    return tuple(sorted(_RECIPES))


def load_agent(run_dir: str | os.PathLike, **kwargs: Any) -> Any:
    """Rebuild the trained agent of a run directory (the recipe named in its ``config.json``)."""
    path = Path(run_dir)
    if not (path / CONFIG).is_file():
        raise FileNotFoundError(f"{path} holds no {CONFIG}; it is not a recede run directory")
    algo = read_json(path / CONFIG).get("algo")
    if algo not in _RECIPES:
        known = ", ".join(recipe_names())
        raise ValueError(f"run {path} was made by recipe {algo!r}, which is not known; known: {known}")
    return _RECIPES[algo](path, **kwargs)
