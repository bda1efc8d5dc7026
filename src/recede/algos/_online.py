"""The plumbing of the online recipes, written once.

- :class:`OnlineAgent` (PETS, PlaNet, TD-MPC2): a recipe that collects whole episodes into a replay buffer and
  keeps its run in a :class:`~recede.algos.RunDir`: metric rows, checkpoints, ``save`` / ``load``, resuming.
- :class:`StepBudgetAgent` (PlaNet, TD-MPC2): one that trains until a budget of environment steps. It owns
  the loop around the recipe's episode (:meth:`StepBudgetAgent._episode`), the periodic evaluations
  (``eval_every``), the final evaluation, the checkpoint history (``keep_every``), the seeding and stepping of an
  episode, and the checkpoint's layout (model, optimisers, generator, counters).
"""

from __future__ import annotations

import abc
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from recede._io import save_checkpoint
from recede.algos._agent import Agent, read_saved_agent
from recede.algos._run import open_run, optimizer_tensors, restore_optimizer

__all__ = ["OnlineAgent", "StepBudgetAgent", "env_limits"]

Callback = Callable[[dict[str, Any]], None]


def env_limits(env: Any, max_episode_steps: int | None) -> tuple[int, int]:
    """``(action_repeat, episode_limit)`` of ``env``: physics steps per agent step, and the agent steps after
    which an episode is cut (``max_episode_steps``, else the env's own limit, else 1000)."""
    repeat = int(getattr(env.unwrapped, "action_repeat", 1))
    limit = int(max_episode_steps or getattr(env.unwrapped, "max_episode_steps", None)
                or getattr(getattr(env, "spec", None), "max_episode_steps", None) or 1000)
    return repeat, limit


class OnlineAgent(Agent):
    """An agent that collects episodes into ``buffer`` and keeps its run in ``run`` (``None``: memory only).

    Subclasses set ``config_cls``, open the run with :meth:`_open_run`, build ``buffer``, call :meth:`_start_run`
    last in ``__init__``, and implement :meth:`_tensors_and_state` and :meth:`_load_tensors`.
    """

    config_cls: ClassVar[type]

    def _open_run(self, env: str | None, config: Any, overrides: dict[str, Any], *,
                  preset_fn: Callable[[str], Any], missing: str, run_dir: str | os.PathLike | None, resume: bool,
                  tensorboard: bool, preset: str | None) -> Any:
        """Open the run (``self.run``, see :func:`~recede.algos._run.open_run`) and return its config: ``config``
        (``None``: ``preset_fn(env)``) with ``env`` and ``overrides`` applied, or a resumed run's own.

        Neither a config nor an env for a new run raises ``ValueError(missing)``.
        """
        if env is not None:
            overrides = {"env": env, **overrides}
        if config is None and not resume:
            if env is None:
                raise ValueError(missing)
            config = preset_fn(env)
        self.run, config = open_run(run_dir, algo=self.algo, config_cls=self.config_cls, config=config,
                                    changes=overrides, resume=resume, tensorboard=tensorboard, preset=preset)
        return config

    def _start_run(self, resume: bool, config_json: dict[str, Any]) -> None:
        """Restore the run directory (``resume``) or write its ``config.json``; then :meth:`reset`."""
        self._rows: list[dict[str, Any]] = []
        if self.run is not None:
            if resume:
                self._restore_run()
            else:
                self.run.write_config(config_json)
        self.reset()

    @property
    def metrics(self) -> list[dict[str, Any]]:
        """The metric rows so far: one per episode (evaluations as ``kind="eval"`` rows)."""
        return list(self.run.rows) if self.run is not None else list(self._rows)

    @property
    def episodes_done(self) -> int:
        """Complete episodes collected (an interrupted episode's data is kept but not counted)."""
        return sum(1 for e in self.buffer if not e.info.get("interrupted"))

    def _log(self, row: dict[str, Any], *, step: int | None = None) -> None:
        """Keep a metrics row: in the run (TensorBoard ``step``, default the row's env steps) or in memory."""
        if self.run is not None:
            self.run.log(row, step=int(row["env_steps"]) if step is None else step)
        else:
            self._rows.append(row)

    # ------------------------------------------------------------------------------------ persistence
    @abc.abstractmethod
    def _tensors_and_state(self, with_optim: bool) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        """The agent as safetensors-ready tensors and JSON state; ``with_optim``: also what a resume needs."""

    @abc.abstractmethod
    def _load_tensors(self, tensors: dict[str, torch.Tensor], state: dict[str, Any], with_optim: bool) -> None:
        """Load what :meth:`_tensors_and_state` wrote."""

    def _checkpoint(self, keep: str | None = None) -> None:
        """Write the run's ``checkpoints/latest`` (``keep``: also as ``checkpoints/<keep>``, in the history)."""
        assert self.run is not None
        self.run.save_checkpoint(*self._tensors_and_state(with_optim=True), keep=keep)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the agent (weights as safetensors, settings as JSON) to folder ``path``."""
        return save_checkpoint(path, *self._tensors_and_state(with_optim=False))

    def _restore_run(self) -> None:
        """Continue the run from its latest checkpoint (before the first one: from no rows)."""
        assert self.run is not None
        rows: list[dict[str, Any]] = []
        if self.run.has_checkpoint():
            tensors, state = self.run.load_checkpoint()
            self._load_tensors(tensors, state, with_optim=True)
            rows = list(state.get("metrics_rows", []))
        self.run.set_rows(self._resumed_rows(rows))

    def _resumed_rows(self, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """The metric rows a resumed run continues with, given the checkpoint's ``rows``."""
        return rows

    @classmethod
    def _load_saved(cls, path: str | os.PathLike, *, planning: Mapping[str, Any] | None = None, **kwargs: Any) -> Any:
        """:meth:`load`'s body: the agent saved in ``path`` (or a run's latest checkpoint), built with
        ``kwargs``; it plans exactly as the saved one did after ``reset()``, or with the ``planning`` settings
        (:meth:`RecipeConfig.with_planning`) changed."""
        tensors, state = read_saved_agent(path, cls.algo)
        agent = cls(config=cls.config_cls.from_dict(state["config"]).with_planning(planning), **kwargs)
        agent._load_tensors(tensors, state, with_optim=False)
        agent.reset()
        return agent


class StepBudgetAgent(OnlineAgent):
    """An :class:`OnlineAgent` that trains until ``steps`` environment steps (agent steps x action repeat).

    Subclasses also set ``env``, ``device``, ``action_repeat`` and ``episode_limit`` (:func:`env_limits`),
    ``model`` / ``model_config``, ``updates``, ``_gen`` (the updates' generator) and ``_final_eval_at = -1``, and
    implement :meth:`_episode` and :meth:`_optimizers`; their config has ``steps``, ``seed``, ``checkpoint_every``,
    ``eval_every``, ``eval_episodes``, ``keep_every`` and ``final_eval_episodes``.

    **Periodic evaluations** (``eval_every`` > 0): at the end of the episode during which the env steps reach the
    next multiple of ``eval_every``, ``eval_episodes`` noise-free episodes on fresh envs (reset seeds
    :attr:`periodic_eval_seed` ``+ i``), logged as a ``kind="eval"`` row without ``final`` (the final evaluation's
    row has ``final=True``), before that episode's checkpoint, which counts it: a resumed run repeats none. When
    the episode's env steps are a multiple of ``eval_every`` (e.g. dm_control's 1000-step episodes and
    ``eval_every=10_000``) the evaluation sees the agent exactly at that multiple. One episode crossing several
    multiples gives one evaluation. At the end of training the final evaluation takes the place of a periodic one.
    A recipe may change these rules (TD-MPC2 keeps its own: see :meth:`_periodic_eval_due` and
    ``_final_replaces_periodic``).

    **Checkpoint history** (``keep_every`` > 0): at the end of the episode during which the env steps reach the
    next multiple of ``keep_every``, the checkpoint is also kept as ``checkpoints/at<env_steps>/``
    (``load_agent(run_dir, checkpoint="at10000")``).

    **Wall-clock stop** (a recipe whose :meth:`_time_limit_s` is not ``None``, e.g. TD-MPC2's ``max_minutes``):
    training stops before an episode that would end past the limit (the last episode's length predicts it), sets
    :attr:`stopped_by` and ends with the final evaluation, as at the end of the budget. The clock is
    :attr:`train_seconds`, which a resumed run continues.
    """

    #: reset seeds of the periodic evaluations' episodes (``+ i``), apart from the final evaluation's 1_000_000
    periodic_eval_seed: ClassVar[int] = 2_000_000
    #: at the end of training the final evaluation takes the place of a periodic one that falls there
    _final_replaces_periodic: ClassVar[bool] = True
    _evals_done = 0  # periodic evaluations done: env steps // eval_every when the last one ran
    _keeps_done = 0  # likewise for the checkpoints kept (keep_every)
    #: seconds spent in :meth:`_learn`'s loop (episodes, periodic evaluations, checkpoints; not the final
    #: evaluation), over every invocation of the run: the clock of the wall-clock stop
    train_seconds: float = 0.0
    #: why the last ``learn`` ended short of its budget: ``"max_minutes"`` (the wall-clock stop), else ``None``
    stopped_by: str | None = None
    #: the returns of the final evaluation's episodes, ``{task: [return, ...]}`` (empty before it ran)
    final_eval_returns: dict[str, list[float]] = {}

    #: agent steps of the checkpoint a loaded agent came from (it holds no replay to count them in)
    _loaded_agent_steps: int = 0

    @property
    def agent_steps(self) -> int:
        """Agent steps trained on: the replay's transitions (a loaded agent: its checkpoint's count)."""
        return self.buffer.num_transitions or self._loaded_agent_steps

    @property
    def env_steps(self) -> int:
        return self.agent_steps * self.action_repeat

    # ------------------------------------------------------------------------------------ the loop
    @abc.abstractmethod
    def _episode(self, steps: int, callback: Callback | None) -> dict[str, Any]:
        """Collect (and train during or before) one episode, cut at ``steps`` env steps; its metrics row."""

    def _after_episode(self, row: dict[str, Any], callback: Callback | None) -> None:
        """What follows an episode's row before the checkpoint: the periodic evaluation when one is due."""
        c = self.config
        if self._periodic_eval_due():
            self._evals_done = self.env_steps // c.eval_every
            if not (self.env_steps >= c.steps and c.final_eval_episodes and self._final_replaces_periodic):
                self._periodic_evaluation(row, callback)

    def _periodic_eval_due(self) -> bool:
        """Whether the episode just collected reached the next multiple of ``eval_every`` env steps."""
        every = self.config.eval_every
        return bool(every) and self.env_steps // every > self._evals_done

    def _periodic_evaluation(self, row: dict[str, Any], callback: Callback | None) -> None:
        """``eval_episodes`` noise-free episodes (seeds :attr:`periodic_eval_seed` ``+ i``) after episode ``row``,
        logged as an eval row; an agent of several tasks evaluates each, one row per task with its name in
        ``task``."""
        n = self.config.eval_episodes
        for name in self.tasks:
            rets = self.for_task(name).evaluate(n, seed=self.periodic_eval_seed).returns
            erow = dict(episode=row["episode"], kind="eval", ret=float(np.mean(rets)), length=0,
                        env_steps=self.env_steps, agent_steps=self.agent_steps)
            if len(self.tasks) > 1:
                erow["task"] = name
            self._log(erow)
            if callback is not None:
                callback({"event": "eval", **erow})

    def _time_limit_s(self) -> float | None:
        """Seconds of :attr:`train_seconds` after which training stops (``None``: no wall-clock stop)."""
        return None

    def _keep_due(self) -> bool:
        """Whether the episode just collected reached the next multiple of ``keep_every`` env steps."""
        every = self.config.keep_every
        return bool(every) and self.env_steps // every > self._keeps_done

    def _learn(self, steps: int | None, callback: Callback | None) -> list[dict[str, Any]]:
        """``learn``'s loop: episodes until ``steps`` env steps (each followed by a periodic evaluation when one is
        due), checkpoints (kept in the history when one is due), then the final evaluation. The wall-clock stop
        (:meth:`_time_limit_s`) ends the loop early, before an episode it predicts would end past the limit."""
        steps = self.config.steps if steps is None else int(steps)
        limit = self._time_limit_s()
        start, before = time.perf_counter(), self.train_seconds
        last = next((r for r in reversed(self.metrics) if r.get("kind") != "eval"), {})
        last_s = float(last.get("episode_s") or 0.0)  # the last episode's length predicts the next one's
        self.stopped_by = None
        while self.env_steps < steps:
            self.train_seconds = before + time.perf_counter() - start
            if limit is not None and self.train_seconds + last_s > limit:
                self.stopped_by = "max_minutes"
                break
            row = self._episode(steps, callback)
            self._log(row)
            if callback is not None:
                callback({"event": "episode", **row})
            self._after_episode(row, callback)
            self.train_seconds = before + time.perf_counter() - start
            last_s = float(row.get("episode_s") or 0.0)
            keep = self.run is not None and self._keep_due()
            if keep:
                self._keeps_done = self.env_steps // self.config.keep_every
            if self.run is not None and (self.episodes_done % self.config.checkpoint_every == 0
                                         or self.env_steps >= steps or keep):
                self._checkpoint(keep=f"at{self.env_steps}" if keep else None)
                self._plot([r for r in self.run.rows if r.get("kind") != "eval"])
        self.train_seconds = before + time.perf_counter() - start
        c = self.config
        ends = self.env_steps >= c.steps or self.stopped_by is not None
        if ends and c.final_eval_episodes and self._final_eval_at != self.env_steps:
            self._final_evaluation(callback)
        return self.metrics

    def _final_evaluation(self, callback: Callback | None) -> None:
        """The evaluation that ends training (``final_eval_episodes`` noise-free episodes), logged as an eval row;
        an agent of several tasks evaluates each (:meth:`for_task`), one row per task with its name in ``task``."""
        n = self.config.final_eval_episodes
        step = None if callback is None else (
            lambda ep, t, ret: callback({"event": "eval_step", "episode": ep, "t": t, "return": ret}))
        rows, returns = [], {}
        for name in self.tasks:
            agent = self.for_task(name)
            if callback is not None:
                callback({"event": "final_eval_start", "episodes": n, "limit": agent.episode_limit,
                          **({"task": name} if len(self.tasks) > 1 else {})})
            rets = [float(r) for r in agent.evaluate(n, seed=1_000_000, callback=step).returns]
            returns[name] = rets
            erow = dict(episode=max(self.episodes_done - 1, 0), kind="eval", ret=float(np.mean(rets)), length=0,
                        env_steps=self.env_steps, agent_steps=self.agent_steps, eval_episodes=n, final=True)
            if len(self.tasks) > 1:
                erow["task"] = name
            rows.append(erow)
        self._final_eval_at = self.env_steps
        self.final_eval_returns = returns
        for erow in rows:
            self._log(erow)
        if self.run is not None:
            self._checkpoint()
        if callback is not None:
            for erow in rows:
                callback({"event": "eval", **erow})

    # ------------------------------------------------------------------------------------ an episode
    def _start_episode(self, index: int, kind: str, info: dict[str, Any] | None = None
                       ) -> tuple[Any, np.random.Generator, Any]:
        """Reset the env and the agent for episode ``index`` and open its replay writer: ``(obs, rng, writer)``.

        Seeds follow the episodes stored (interrupted ones included), so a resumed run draws fresh ones;
        ``rng`` draws the random actions of seed episodes. ``info`` goes into the episode's stored ``info``
        beside its kind and number (e.g. a multi-task run's ``task``).
        """
        c = self.config
        draw = len(self.buffer)
        obs, _ = self.env.reset(seed=c.seed * 100_003 + draw)
        rng = np.random.default_rng([c.seed, draw])
        self.reset(c.seed * 1_000 + draw)
        return obs, rng, self.buffer.start_episode(obs, info={"kind": kind, "episode": index, **(info or {})})

    def _env_step(self, writer: Any, action: np.ndarray, t: int, steps: int) -> tuple[Any, float, bool, bool]:
        """Step the env with ``action`` (the episode's step ``t``, from 1) and write the transition, cut at the
        episode limit and at ``steps`` env steps: ``(obs, reward, done, out_of_budget)``."""
        obs, reward, terminated, truncated, _ = self.env.step(action)
        out_of_budget = self.env_steps + t * self.action_repeat >= steps
        truncated = bool(truncated) or t >= self.episode_limit or out_of_budget
        writer.add(action, float(reward), obs, bool(terminated), truncated, flush=self.run is not None)
        return obs, float(reward), bool(terminated) or truncated, out_of_budget

    def _step_event(self, callback: Callback | None, index: int, t: int, total: float) -> None:
        """Tell ``callback`` that episode ``index`` reached step ``t`` with return ``total``."""
        if callback is not None:
            callback({"event": "step", "episode": index, "t": t, "return": total,
                      "env_steps": self.env_steps + t * self.action_repeat})

    # ------------------------------------------------------------------------------------ persistence
    @abc.abstractmethod
    def _optimizers(self) -> tuple[tuple[str, torch.optim.Optimizer], ...]:
        """``(prefix, optimiser)`` pairs a checkpoint keeps."""

    def _saved_state(self) -> dict[str, Any]:
        """Recipe state beyond the counters that every save keeps."""
        return {}

    def _resume_state(self) -> dict[str, Any]:
        """Recipe state that only a run's checkpoint keeps (what a resume needs)."""
        return {"evals_done": self._evals_done, "final_eval_at": self._final_eval_at, "keeps_done": self._keeps_done,
                "train_seconds": self.train_seconds, "final_eval_returns": self.final_eval_returns}

    def _restore_state(self, state: dict[str, Any], resuming: bool) -> None:
        """Read back :meth:`_saved_state` (and, ``resuming``, :meth:`_resume_state`) from ``state``."""
        if resuming:
            self._final_eval_at = int(state.get("final_eval_at", -1))
            self._evals_done = int(state.get("evals_done", 0))
            self._keeps_done = int(state.get("keeps_done", 0))
            self.train_seconds = float(state.get("train_seconds", 0.0))
            self.final_eval_returns = {k: [float(x) for x in v]
                                       for k, v in state.get("final_eval_returns", {}).items()}

    def _tensors_and_state(self, with_optim: bool) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        state: dict[str, Any] = {"algo": self.algo, "config": self.config.to_dict(),
                                 "model": self.model_config.to_dict(), "updates": self.updates,
                                 "agent_steps": self.agent_steps, "env_steps": self.env_steps, **self._saved_state()}
        if with_optim:
            for prefix, opt in self._optimizers():
                t, meta = optimizer_tensors(prefix, opt)
                tensors.update(t)
                state[prefix] = meta
            tensors["rng.gen"] = self._gen.get_state()
            state.update(self._resume_state())
        return tensors, state

    def _load_tensors(self, tensors: dict[str, torch.Tensor], state: dict[str, Any], with_optim: bool) -> None:
        self.model.load_state_dict({k[6:]: v.to(self.device) for k, v in tensors.items() if k.startswith("model.")})
        self.updates = int(state.get("updates", 0))
        resuming = with_optim and "optim" in state
        if resuming:
            for prefix, opt in self._optimizers():
                restore_optimizer(prefix, opt, tensors, state[prefix])
            self._gen.set_state(tensors["rng.gen"].to(torch.uint8).cpu())
        self._restore_state(state, resuming)
        if not resuming:
            self._loaded_agent_steps = int(state.get("agent_steps", 0))
