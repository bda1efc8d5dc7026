"""The run directory every recipe writes, the same for all of them, and resuming it after a kill.

Layout::

    RUN/
      config.json          the resolved settings ({"algo": ..., "env": ..., ...})
      metrics.csv          one row per episode (rewritten atomically)
      tb/                  TensorBoard event files (optional)
      checkpoints/latest/  weights.safetensors + state.json (recipe state, counters, metric rows)
      checkpoints/atN/     the same at N env steps, where the run keeps a history (``keep_every``)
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

import torch

from recede._io import atomic_write_json, atomic_write_text, load_checkpoint, read_json, save_checkpoint
from recede.algos._config import RecipeConfig, ResumeError, resume_config

__all__ = ["RunDir", "register_recipe", "load_agent", "recipe_names", "open_run", "saved_config",
           "optimizer_tensors", "restore_optimizer", "checkpoint_names", "checkpoint_path"]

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
        self.meta: dict[str, Any] = {}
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
        """Write ``config.json`` (with the run's ``meta``, e.g. the preset it was started from)."""
        atomic_write_json(self.path / CONFIG, {**config, **getattr(self, "meta", {})})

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

    def log_image(self, tag: str, image: Any, *, step: int) -> None:
        """Add ``image [H, W, 3]`` uint8 to TensorBoard (nothing without it)."""
        if self._tb_enabled:
            tb = self._writer()
            tb.add_image(tag, image, step, dataformats="HWC")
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
    def save_checkpoint(self, tensors: dict[str, Any], state: dict[str, Any], *, keep: str | None = None) -> Path:
        """Write ``checkpoints/latest`` (the metric rows go along, so a resume restores them).

        ``keep``: also write it as ``checkpoints/<keep>/`` (e.g. ``at10000``), first: a kill between the two leaves
        the previous ``latest``, from which a resumed run collects the episode and keeps its checkpoint again.
        """
        state = {**state, "metrics_rows": self.rows}
        if keep is not None:
            save_checkpoint(checkpoint_path(self.path, keep), tensors, state)
        return save_checkpoint(self.checkpoint_dir, tensors, state)

    def has_checkpoint(self) -> bool:
        return (self.checkpoint_dir / "state.json").is_file()

    def checkpoints(self) -> list[str]:
        """The names of the run's checkpoints (``latest``, then the kept ``atN`` by ``N``)."""
        return checkpoint_names(self.path)

    def load_checkpoint(self) -> tuple[dict[str, Any], dict[str, Any]]:
        tensors, state = load_checkpoint(self.checkpoint_dir)
        return tensors, state


# ---------------------------------------------------------------------------------------- checkpoints
def checkpoint_names(run_dir: str | os.PathLike) -> list[str]:
    """The checkpoints of run directory ``run_dir``: ``latest`` (where written), then the history ``atN`` by
    ``N`` (``keep_every``)."""
    folder = Path(run_dir) / "checkpoints"
    if not folder.is_dir():
        return []
    names = [p.name for p in folder.iterdir() if (p / "state.json").is_file() and not p.name.startswith(".")]
    kept = sorted((n for n in names if n.startswith("at") and n[2:].isdigit()), key=lambda n: int(n[2:]))
    return (["latest"] if "latest" in names else []) + kept + sorted(set(names) - {"latest", *kept})


def checkpoint_path(run_dir: str | os.PathLike, name: str) -> Path:
    """``run_dir/checkpoints/<name>`` (``name`` one folder name: ``latest``, ``at10000``, ...)."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or name.startswith("."):
        raise ValueError(f"checkpoint must be the name of one of a run's checkpoints (latest, at10000, ...), "
                         f"got {name!r}")
    return Path(run_dir) / "checkpoints" / name


# ---------------------------------------------------------------------------------------- opening a run
def saved_config(path: str | os.PathLike, algo: str, config_cls: type[RecipeConfig]) -> RecipeConfig:
    """The recipe config stored in run directory ``path`` (``config.json``), checked to be ``algo``'s."""
    saved = read_json(Path(path) / CONFIG)
    if saved.get("algo") != algo:
        raise ValueError(f"--resume: {path} is a {saved.get('algo')!r} run, not a {algo!r} run")
    return config_cls.from_dict(saved.get("config", saved.get(algo)))


def open_run(run_dir: str | os.PathLike | None, *, algo: str, config_cls: type[RecipeConfig],
             config: RecipeConfig | None, changes: dict[str, Any], resume: bool, tensorboard: bool,
             preset: str | None = None) -> tuple[RunDir | None, RecipeConfig | None]:
    """Open a recipe's run directory and settle its config, the same way for every recipe.

    A new run: ``config`` with ``changes`` applied (``config`` may be ``None``: the recipe picks its preset).
    A resumed run: the saved config, with what the caller gave (``changes``, and every field of ``config``
    when one is passed) applied when it is a budget and refused (:class:`ResumeError`) when it differs
    otherwise; the applied budgets are written back to ``config.json``. ``preset`` is recorded on a new run
    and must match on a resumed one.
    """
    if run_dir is None:
        if resume:
            raise ValueError("resume=True needs a run_dir to resume")
        return None, (config.replace(**changes) if config is not None and changes else config)
    run = RunDir(run_dir, resume=resume, tensorboard=tensorboard)
    if not resume:
        run.meta = {"preset": preset} if preset is not None else {}
        return run, (config.replace(**changes) if config is not None and changes else config)
    stored = run.read_config()
    saved = saved_config(run.path, algo, config_cls)
    if preset is not None and stored.get("preset") is not None and preset != stored["preset"]:
        raise ResumeError("preset", stored["preset"], preset, saved.RESUMABLE)
    given = {**(config.to_dict() if config is not None else {}), **changes}
    resolved = resume_config(saved, given)
    run.meta = {"preset": stored["preset"]} if stored.get("preset") is not None else {}
    if resolved != saved:
        run.write_config({**stored, "config": resolved.to_dict()})
    return run, resolved


# ---------------------------------------------------------------------------------------- optimisers
def optimizer_tensors(prefix: str, opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """An optimiser's state as safetensors-ready tensors ``{prefix.i.name}`` and JSON metadata."""
    sd = opt.state_dict()
    tensors, meta = {}, {"param_groups": sd["param_groups"], "state": {}}
    for idx, st in sd["state"].items():
        meta["state"][str(idx)] = []
        for k, v in st.items():
            tensors[f"{prefix}.{idx}.{k}"] = torch.as_tensor(v)
            meta["state"][str(idx)].append(k)
    return tensors, meta


def restore_optimizer(prefix: str, opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor], meta: dict) -> None:
    """Load what :func:`optimizer_tensors` wrote back into ``opt``."""
    state = {int(i): {k: tensors[f"{prefix}.{i}.{k}"] for k in keys} for i, keys in meta["state"].items()}
    groups = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in meta["param_groups"]]
    opt.load_state_dict({"state": state, "param_groups": groups})


# ---------------------------------------------------------------------------------------- recipes
_RECIPES: dict[str, Callable[..., Any]] = {}


def register_recipe(name: str, loader: Callable[..., Any]) -> None:
    """Make ``load_agent`` able to rebuild runs whose ``config.json`` says ``"algo": name``."""
    _RECIPES[name] = loader


def recipe_names() -> tuple[str, ...]:
    return tuple(sorted(_RECIPES))


def load_agent(run_dir: str | os.PathLike, *, checkpoint: str | None = None, **kwargs: Any) -> Any:
    """Rebuild the trained agent of a run directory (the recipe named in its ``config.json``).

    ``checkpoint``: one of the run's checkpoints by name (``"latest"``, the default; ``"at10000"``: the one kept
    at 10 000 env steps, see ``keep_every``); the agent then holds no replay data. ``planning={"horizon": 6}``
    plans with other search settings than the saved ones (the recipe config's ``PLANNING``; any other raises
    :class:`PlanningError` naming it).
    """
    path = Path(run_dir)
    if not (path / CONFIG).is_file():
        raise FileNotFoundError(f"{path} holds no {CONFIG}; it is not a recede run directory")
    algo = read_json(path / CONFIG).get("algo")
    if algo not in _RECIPES:
        known = ", ".join(recipe_names())
        raise ValueError(f"run {path} was made by recipe {algo!r}, which is not known; known: {known}")
    if checkpoint is None:
        return _RECIPES[algo](path, **kwargs)
    where = checkpoint_path(path, checkpoint)
    if not (where / "state.json").is_file():
        have = ", ".join(checkpoint_names(path)) or "none"
        raise FileNotFoundError(f"run {path} has no checkpoint {checkpoint!r}; its checkpoints: {have}")
    return _RECIPES[algo](where, **kwargs)
