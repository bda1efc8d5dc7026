"""Figures people would rather look at than read (matplotlib, headless)."""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from recede._io import atomic_write_bytes

__all__ = ["plot_episode", "save_figure"]


def save_figure(fig: Any, path: str | os.PathLike) -> None:
    """Write ``fig`` to ``path`` atomically (the format follows the suffix; PNG by default)."""
    path = Path(path)
    buffer = io.BytesIO()
    fig.savefig(buffer, format=(path.suffix.lstrip(".") or "png"), dpi=110, bbox_inches="tight")
    atomic_write_bytes(path, buffer.getvalue())


def plot_episode(path: str | os.PathLike, record: dict[str, Sequence[Any]], *, title: str = "") -> None:
    """One episode of MPC: observations, actions, and the predicted return against the realised one.

    ``record`` holds per-step lists ``obs [T, S]``, ``action [T, A]``, ``reward [T]`` and
    ``predicted [T]`` (the planner's predicted return over its horizon at each step).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    obs = np.asarray(record["obs"], dtype=float)
    act = np.asarray(record["action"], dtype=float).reshape(len(obs), -1)
    rew = np.asarray(record["reward"], dtype=float)
    pred = np.asarray(record["predicted"], dtype=float)
    t = np.arange(len(obs))
    fig, axes = plt.subplots(3, 1, figsize=(8, 7.5), sharex=True)
    for i in range(obs.shape[1]):
        axes[0].plot(t, obs[:, i], label=f"obs[{i}]")
    axes[0].set_ylabel("observation")
    axes[0].legend(loc="upper right", fontsize=8, ncol=min(obs.shape[1], 5))
    for i in range(act.shape[1]):
        axes[1].step(t, act[:, i], where="post", label=f"action[{i}]")
    axes[1].set_ylabel("action")
    axes[1].legend(loc="upper right", fontsize=8)
    axes[2].plot(t, pred, label="predicted return over the horizon")
    axes[2].plot(t, rew, label="reward received", alpha=0.7)
    axes[2].set_ylabel("return / reward")
    axes[2].set_xlabel("step")
    axes[2].legend(loc="lower right", fontsize=8)
    if title:
        fig.suptitle(title)
    save_figure(fig, path)
    plt.close(fig)
