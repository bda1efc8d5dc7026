"""Learning curves of recipe runs (matplotlib, headless, written atomically)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from recede._plots import save_figure

__all__ = ["plot_learning_curve"]


def plot_learning_curve(path: str | os.PathLike, rows: Sequence[dict[str, Any]], *, title: str = "",
                        reference: float | None = None, reference_label: str = "oracle-model MPC",
                        curves: dict[str, Sequence[Sequence[float]]] | None = None, key: str = "ret",
                        ylabel: str = "return") -> None:
    """``row[key]`` (the episode return) against environment steps (seed episodes marked), with an optional
    reference line.

    ``curves`` (optional) maps a label to several seeds' return-per-episode lists, drawn as mean ± range.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    # a multi-task run's rows name their task: one line per task
    tasks = list(dict.fromkeys(r.get("task") for r in rows)) if rows else []
    for task in tasks:
        mine = [r for r in rows if r.get("task") == task]
        steps = np.array([float(r["env_steps"]) for r in mine])
        rets = np.array([float(r[key]) if r.get(key) is not None else np.nan for r in mine])
        seed = np.array([r.get("kind") == "seed" for r in mine])
        ax.plot(steps, rets, "-o", label=ylabel if task is None else f"{ylabel}: {task}", ms=4)
        if seed.any():
            ax.plot(steps[seed], rets[seed], "s", color="grey",
                    label="random seed episodes" if task is None or task == tasks[0] else None)
    for label, runs in (curves or {}).items():
        n = min(len(r) for r in runs)
        arr = np.array([list(r)[:n] for r in runs], dtype=float)
        x = np.arange(1, n + 1)
        ax.plot(x, arr.mean(0), "-o", ms=3, label=f"{label} (mean of {len(runs)})")
        ax.fill_between(x, arr.min(0), arr.max(0), alpha=0.2)
    if reference is not None:
        ax.axhline(reference, ls="--", color="k", label=reference_label)
    ax.set_xlabel("environment steps" if not curves else "episode")
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    save_figure(fig, path)
    plt.close(fig)
