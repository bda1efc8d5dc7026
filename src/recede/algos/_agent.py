"""The agent protocol every recipe implements, and the plumbing the recipes share.

``recede eval``, ``recede play`` and sweeps call only this protocol (in the spirit of SB3's
``learn / predict / save / load``), never a recipe's own attributes:

- ``env_name`` and :meth:`Agent.make_env`: the task the agent acts in, built with the run's own settings
  (action repeat, time limit, render mode), so an evaluation runs in the conditions of training.
- :meth:`Agent.reset` (``seed``): forget warm starts and restart the agent's randomness.
- :meth:`Agent.act`: the action for one observation ``[*obs_shape]`` or a batch ``[B, *obs_shape]``
  (discrete tasks take the legal-move mask ``action_mask`` ``[A]`` / ``[B, A]``).
- :meth:`Agent.evaluate`: noise-free episodes on a fresh env, an :class:`EvalResult` (board games: games
  against the task's expert as first and as second player), optionally a GIF.
- :meth:`Agent.save` / :meth:`Agent.load`: safetensors weights + JSON, never a pickle.
- :meth:`Agent.learn`: train until a budget (each recipe's unit: episodes or env steps).
"""

from __future__ import annotations

import abc
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

__all__ = ["Agent", "EvalResult", "NonFiniteLossError", "check_finite_losses", "default_run_dir", "read_saved_agent",
           "summary"]


class NonFiniteLossError(FloatingPointError):
    """A training loss became NaN or inf; the run stops before the bad update reaches a checkpoint."""


def check_finite_losses(recipe: str, update: int, losses: dict[str, Any]) -> None:
    """Raise :class:`NonFiniteLossError` naming the first non-finite entry of ``losses`` (scalars or tensors)."""
    for name, value in losses.items():
        v = float(value.detach().float().mean()) if hasattr(value, "detach") else float(value)
        if not math.isfinite(v):
            raise NonFiniteLossError(f"{recipe}: the {name} is {v} at update {update}; the run stops here, and its "
                                     f"last checkpoint (written before this update) stays loadable")


@dataclass(frozen=True)
class EvalResult:
    """What :meth:`Agent.evaluate` measured.

    Attributes:
        returns: the undiscounted return of each episode (board games: the agent's score per game, +1 a
            win, 0 a draw, -1 a loss).
        lengths: agent steps of each episode.
        env_steps: environment (physics) steps in all, ``sum(lengths) * action_repeat``.
        action_repeat: physics steps per agent step of the env that was evaluated.
        video: the GIF written, or ``None``.
        games: board games only: ``{"first": {"wins", "draws", "losses"}, "second": {...}}`` against the expert.
    """

    returns: tuple[float, ...]
    lengths: tuple[int, ...]
    env_steps: int
    action_repeat: int = 1
    video: str | None = None
    games: dict[str, dict[str, int]] | None = field(default=None)

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns)) if self.returns else math.nan

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"returns": [round(float(r), 3) for r in self.returns],
                               "mean_return": round(self.mean_return, 3), "lengths": list(self.lengths),
                               "env_steps": self.env_steps, "action_repeat": self.action_repeat}
        if self.games is not None:
            out["games"] = self.games
        if self.video is not None:
            out["video"] = self.video
        return out


class Agent(abc.ABC):
    """The protocol of a trained (or training) recipe agent; see the module's docstring.

    Subclasses set ``algo`` (the ``config.json`` name), ``config`` (a :class:`~recede.algos.RecipeConfig`
    with an ``env`` field) and implement the abstract methods. :meth:`evaluate` is shared.
    """

    algo: ClassVar[str]
    config: Any

    @property
    def env_name(self) -> str:
        """The ``recede.envs`` name of the task."""
        return str(self.config.env)

    @property
    def tasks(self) -> tuple[str, ...]:
        """The ``recede.envs`` names of the tasks the agent acts in (one for most agents; a multi-task TD-MPC2
        has several, each reached through :meth:`for_task`)."""
        return (self.env_name,)

    def for_task(self, task: int | str) -> Agent:
        """The agent of one of :attr:`tasks` (a name or an index); an agent of one task is its own."""
        tasks = self.tasks
        if task in tasks:
            return self
        if isinstance(task, int) and not isinstance(task, bool) and 0 <= task < len(tasks):
            return self
        raise ValueError(f"unknown task {task!r}; this agent's tasks: {', '.join(tasks)}")

    @abc.abstractmethod
    def make_env(self, *, render_mode: str | None = None) -> Any:
        """A fresh env of the task with the run's own settings (action repeat, time limit)."""

    #: agent steps after which an episode is cut (the run's time limit); recipes set their own
    episode_limit: int = 1000

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> None:
        """Forget warm starts and restart the agent's randomness from ``seed``."""

    @abc.abstractmethod
    def act(self, obs: Any, *, action_mask: Any = None) -> np.ndarray:
        """The noise-free action for ``obs [*obs_shape]`` (one env) or ``[B, *obs_shape]`` (a batch)."""

    @abc.abstractmethod
    def save(self, path: str | os.PathLike) -> Path:
        """Write the agent to folder ``path`` (safetensors + JSON)."""

    @classmethod
    @abc.abstractmethod
    def load(cls, path: str | os.PathLike, **kwargs: Any) -> Agent:
        """Rebuild an agent from :meth:`save`'s folder or a run directory's latest checkpoint."""

    def _plot(self, rows: list[dict[str, Any]] | None = None, *, key: str = "ret", ylabel: str = "episode return",
              reference: float | None = None) -> None:
        """Write the run's ``plots/learning_curve.png`` (``row[key]`` against env steps)."""
        run = getattr(self, "run", None)
        if run is None:
            return
        from recede.algos._plots import plot_learning_curve

        plot_learning_curve(run.plots_dir / "learning_curve.png", run.rows if rows is None else rows, key=key,
                            ylabel=ylabel, title=f"{type(self).__name__} on {self.env_name}", reference=reference)

    def close(self) -> None:
        """Release files the agent holds open (its run's TensorBoard writer)."""
        run = getattr(self, "run", None)
        if run is not None:
            run.close()

    def evaluate(self, episodes: int = 5, *, seed: int = 12_345, video: str | os.PathLike | None = None,
                 max_steps: int | None = None, callback: Callable[[int, int, float], None] | None = None,
                 **act_kwargs: Any) -> EvalResult:
        """``episodes`` noise-free episodes on fresh envs of the task (reset seeds ``seed + i``).

        ``video``: write the first episode's frames there as a GIF. ``max_steps`` cuts episodes shorter than
        the run's limit. ``callback(episode, t, return_so_far)`` is called after every step; ``act_kwargs``
        go to :meth:`act` (a recipe's own options, e.g. TD-MPC2's ``explore``).
        """
        if not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
        renders = video is not None and self.video_renders
        env = self.make_env(render_mode="rgb_array" if renders else None)
        limit = min(max_steps or self.episode_limit, self.episode_limit)
        returns, lengths, frames, seen, done_actions = [], [], [], [], []
        for ep in range(episodes):
            obs, info = env.reset(seed=seed + ep)
            self.reset(seed + ep)
            total, t, done = 0.0, 0, False
            record = video is not None and ep == 0
            if record:
                frames.append(env.render() if renders else None)
                seen.append(obs)
            while not done and t < limit:
                action = self.act(obs, action_mask=info.get("action_mask"), **act_kwargs)
                obs, r, term, trunc, info = env.step(action)
                total, t, done = total + float(r), t + 1, bool(term or trunc)
                if record:
                    frames.append(env.render() if renders else None)
                    seen.append(obs)
                    done_actions.append(action)
                if callback is not None:
                    callback(ep, t, total)
            returns.append(total)
            lengths.append(t)
        repeat = int(getattr(env.unwrapped, "action_repeat", 1))
        out = None
        if video is not None:
            shown = [f for f in frames if f is not None]
            out = str(self._write_video(video, shown, seen, done_actions, fps=env.metadata.get("render_fps", 30)))
        env.close()
        self.reset()
        return EvalResult(tuple(returns), tuple(lengths), sum(lengths) * repeat, repeat, out)

    #: :meth:`evaluate`'s video shows the env's rendered frames (``False``: the recipe draws its own from the
    #: observations, see :meth:`_write_video`, and the env is built without a render mode)
    video_renders: ClassVar[bool] = True

    def _write_video(self, path: str | os.PathLike, frames: list[np.ndarray], observations: list[Any],
                     actions: list[Any], *, fps: int) -> Path:
        """Write the first evaluation episode's GIF: ``frames`` (``[H, W, 3]`` renders, when
        ``video_renders``), ``observations`` (``T + 1``) and the executed ``actions`` (``T``)."""
        from recede.algos._video import save_gif

        if not frames:
            raise ValueError(f"--video: {self.env_name} renders no frames")
        return save_gif(path, frames, fps=fps, stride=2 if len(frames) > 300 else 1)


def read_saved_agent(path: str | os.PathLike, algo: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """``(tensors, state)`` of an agent saved with ``save`` in folder ``path``, or of a run directory's latest
    checkpoint; raises ``ValueError`` when it is another recipe's."""
    from recede._io import load_checkpoint

    path = Path(path)
    if (path / "config.json").is_file():  # a run directory
        path = path / "checkpoints" / "latest"
    tensors, state = load_checkpoint(path)
    if state.get("algo", algo) != algo:
        raise ValueError(f"{path} is a {state.get('algo')!r} checkpoint, not a {algo!r} one")
    return tensors, state


def default_run_dir(algo: str, env: str) -> str:
    """``runs/ALGO-ENV-YYYYmmdd-HHMMSS`` (``/`` and ``:`` of env names made safe, the commas of a multi-task run's
    list ``+``)."""
    import time

    safe = env.replace("/", "_").replace(":", "_").replace(",", "+")
    return str(Path("runs") / f"{algo}-{safe}-{time.strftime('%Y%m%d-%H%M%S')}")


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """A run's metric rows (``kind="eval"`` rows are evaluations) -> episodes, final and best training return,
    the last evaluation's return, env steps. Rows of a multi-task run (a ``task`` column on its evaluations): also
    ``eval_returns`` ``{task: its last evaluation}``, and ``eval_return`` is their mean."""
    train = [r for r in rows if r.get("kind") != "eval"]
    evals = [r for r in rows if r.get("kind") == "eval"]
    rets = [float(r["ret"]) for r in train]
    out = {"episodes": len(train), "final_return": rets[-1] if rets else math.nan,
           "best_return": max(rets) if rets else math.nan,
           "eval_return": float(evals[-1]["ret"]) if evals else math.nan,
           "env_steps": int(rows[-1]["env_steps"]) if rows else 0}
    by_task: dict[str, float] = {}
    for r in evals:  # a multi-task run's rows name their task: the last evaluation of each
        if r.get("task") is not None:
            by_task[str(r["task"])] = float(r["ret"])
    if by_task:
        out["eval_return"] = float(np.mean(list(by_task.values())))
        out["eval_returns"] = by_task
    return out
