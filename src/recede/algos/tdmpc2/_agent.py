"""TD-MPC2 (Hansen, Su & Wang 2024): a decoder-free latent model planned with MPPI, in a data loop.

The recipe composes the pieces below it and adds no search or return code::

    TDMPC2Model (models) -> Objective with value bootstrap γ^H·V(z_H) (objectives)
        -> MPPI with elites, refit std and policy-prior samples (planners) -> MPC (control)

What lives here: TD-MPC2's losses (:func:`tdmpc2_losses`, :func:`td_targets`, :func:`policy_loss`), the
update (:meth:`TDMPC2.update`) and the data loop (:meth:`TDMPC2.learn`): ``seed_steps`` agent steps of
uniform random actions, then ``seed_steps`` updates at once, then one update per agent step. With
``run_dir`` every step is durable (:class:`~recede.algos.RunDir`) and ``resume=True`` continues a run.

Two conventions worth knowing:

- **Steps.** ``steps`` and ``env_steps`` count environment (physics-control) steps, i.e. agent steps times
  the env's ``action_repeat`` (2 for ``dmc:*``), as TD-MPC's published curves do; ``agent_steps`` is
  logged beside them.
- **Temperature.** Our MPPI weighs ``exp(R / temperature)``; TD-MPC2's ``temperature=0.5`` multiplies the
  advantage, so the same search is ``temperature=2.0`` here.

**Several tasks** (``env="dmc:cartpole-balance,dmc:reacher-easy"``, Hansen et al. 2024's multi-task model, online):
one :class:`~recede.models.TDMPC2Model` for all tasks, observations zero-padded and actions of the largest size
(:func:`~recede.envs.pad_env`), a task embedding and per-task action masks in the model, one MPC (planner, warm
start, discount from the task's episode length) per task over ``model.for_task(i)``. Episodes are collected
round-robin over the tasks into one replay, each tagged ``info["task"]``; batches are drawn across all of them,
with each sequence's task and discount; evaluations write one row per task (``task`` column).
:meth:`TDMPC2.for_task` gives the agent of one task in its own sizes (``recede eval RUN --task NAME``). A one-task
run is the one-task case of the same code, with the same numbers as before multi-task existed.

The recipe acts with MPPI's weighted mean (``execute="mean"``) plus ``std``-scaled exploration noise while
training; ``execute="sample"`` acts as TD-MPC2 does, with one elite drawn by its weight (the warm start is the
weighted mean either way). The mean is the default, the setting the ``small`` preset's results were measured
with (see ``execute``). ``act(obs, plan=False)`` and ``evaluate(n, plan=False)`` act with the policy prior alone
(its mean, no search): the amortised policy that the update trains, against which the planning is measured
(``benchmarks/claims/claim6_planning_vs_policy.py``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from recede.algos._agent import Agent, check_finite_losses, summary
from recede.algos._online import Callback, StepBudgetAgent, env_limits
from recede.algos._run import register_recipe
from recede.algos.tdmpc2._config import (
    TDMPC2Config,
    _make_env,
    heuristic_discount,
    task_names,
    tdmpc2_planner,
    tdmpc2_preset,
)
from recede.algos.tdmpc2._losses import RunningScale, policy_loss, tdmpc2_losses
from recede.control import MPC
from recede.data import ReplayBuffer
from recede.envs import pad_env
from recede.models._tdmpc2 import TDMPC2_SIZES, TDMPC2Model, TDMPC2ModelConfig

__all__ = ["TDMPC2", "TDMPC2Task", "summary"]


# ------------------------------------------------------------------------------------------------ agent
class TDMPC2(StepBudgetAgent):
    """The TD-MPC2 agent and its training loop (``TDMPC2("dmc:cartpole-balance").learn()``).

    Args:
        env: a ``recede.envs`` name or a Gymnasium env (actions in ``[-1, 1]``); comma-separated names: one model for
            several tasks (see the module docstring), whose ``act``, ``make_env`` and ``evaluate`` then take ``task``
            and whose :meth:`for_task` gives one task's agent.
        config: a :class:`TDMPC2Config` (default: the ``"small"`` preset of the env).
        run_dir: where to keep the run; ``None``: memory only.
        resume: continue the run in ``run_dir`` (its ``config.json`` wins over ``config``).
        tensorboard: also log to ``run_dir/tb``.
        device: where the model lives and planning runs (``"cpu"``, ``"cuda"``, ...).
        **overrides: settings replacing the config's.
    """

    algo = "tdmpc2"
    config_cls = TDMPC2Config

    def __init__(self, env: str | Any | None = None, *, config: TDMPC2Config | None = None,
                 run_dir: str | os.PathLike | None = None, resume: bool = False, tensorboard: bool = True,
                 device: torch.device | str = "cpu", preset: str | None = None, **overrides: Any) -> None:
        self.env = None if env is None or isinstance(env, str) else env
        env_name = env if isinstance(env, str) else getattr(getattr(env, "spec", None), "id", None)
        if env_name is None and env is not None and config is None:
            raise ValueError("TDMPC2: pass a recede.envs name, or a config naming the env")
        self.config = c = self._open_run(env_name, config, overrides, preset_fn=tdmpc2_preset,
                                         missing="TDMPC2: pass a recede.envs name (env=...) or a config",
                                         run_dir=run_dir, resume=resume, tensorboard=tensorboard, preset=preset)
        env_name = c.env
        self._tasks = task_names(env_name)
        n = len(self.tasks)
        if n > 1 and self.env is not None:
            raise ValueError("TDMPC2: a multi-task run builds its envs from their names; pass env names, not an env")
        repeats = c.action_repeat if isinstance(c.action_repeat, (list, tuple)) else [c.action_repeat] * n
        if self.env is None:
            envs = [_make_env(name, r, c.bounded_angles) for name, r in zip(self.tasks, repeats, strict=True)]
        else:
            envs = [self.env]
        self.device = torch.device(device)
        for name, e in zip(self.tasks, envs, strict=True):
            space = e.action_space
            if not (np.allclose(space.low, -1) and np.allclose(space.high, 1)):
                raise ValueError(f"TDMPC2 needs actions in [-1, 1]; {name} has [{space.low}, {space.high}] "
                                 f"(wrap it with gymnasium.wrappers.RescaleAction)")
        #: each task's own observation and action sizes; the model sees the largest (the rest zero-padded)
        self.obs_dims = tuple(int(np.prod(e.observation_space.shape)) for e in envs)
        self.action_dims = tuple(int(np.prod(e.action_space.shape)) for e in envs)
        self.obs_dim, self.action_dim = max(self.obs_dims), max(self.action_dims)
        limits = [env_limits(e, c.max_episode_steps) for e in envs]
        self.action_repeats = tuple(r for r, _ in limits)
        self.episode_limits = tuple(lim for _, lim in limits)
        for want, got in zip(repeats, self.action_repeats, strict=True):
            if want is not None and want != got:
                raise ValueError(f"action_repeat={want} in the config, but the env given repeats "
                                 f"{got}; build the env with the same action repeat")
        # one discount per task, from its episode length (TD-MPC2's per-task discount)
        self.discounts = tuple(c.discount if c.discount is not None else heuristic_discount(lim)
                               for lim in self.episode_limits)
        self.seed_steps = (c.seed_steps if c.seed_steps is not None
                           else sum(max(1000, 5 * lim) for lim in self.episode_limits))
        episodic = c.episodic if c.episodic is not None else any(not t.startswith("dmc:") for t in self.tasks)
        size = dict(TDMPC2_SIZES[c.size])
        if c.task_dim is not None:
            size["task_dim"] = c.task_dim
        multi = (dict(tasks=self.tasks, action_dims=self.action_dims if c.action_mask else (),
                      per_task_input=c.per_task_input is not False) if n > 1 else {})
        self.model_config = TDMPC2ModelConfig(obs_dim=self.obs_dim, action_dim=self.action_dim, episodic=episodic,
                                              **multi, **size)
        self.model = TDMPC2Model(self.model_config, device=self.device, seed=c.seed)
        self.model.eval()
        if n > 1:  # every task seen through the largest sizes
            envs = [pad_env(e, obs_dim=self.obs_dim, action_dim=self.action_dim) for e in envs]
        self.envs = tuple(envs)
        # one planner and one MPC per task: each its own warm start, discount and (through the model's task view)
        # task embedding and action mask
        self.planners = tuple(tdmpc2_planner(c, self.action_dim) for _ in self.tasks)
        # the whole mask (True) also holds planned and seed actions; "policy" masks the model's policy alone
        whole = n > 1 and c.action_mask is True
        self.mpcs = tuple(MPC(self.model.for_task(i, plan_mask=whole), planner, discount=self.discounts[i],
                              compile=c.compile, device=self.device, precision=c.precision)
                          for i, planner in enumerate(self.planners))
        self._masks = [(np.arange(self.action_dim) < a).astype(np.float32) if whole else None
                       for a in self.action_dims]
        self._set_task(0)
        self.optim = torch.optim.Adam([
            {"params": self.model.encoder_parameters(), "lr": c.lr * c.enc_lr_scale},
            {"params": self.model.model_parameters(), "lr": c.lr},
        ], lr=c.lr)
        self.pi_optim = torch.optim.Adam(self.model.policy_parameters(), lr=c.lr, eps=1e-5)
        self.scale = RunningScale(c.tau, tasks=n if n > 1 and c.q_scale == "task" else 0, device=self.device)
        self.updates = 0
        self.nonfinite = 0  # rollouts with a non-finite return in every search so far
        self._final_eval_at = -1  # env steps at which the final evaluation ran (-1: not yet)
        self._task_env_steps_at_load = [0] * n  # a loaded agent holds no replay data: its schedules continue here
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(c.seed + 17)
        self._noise = torch.Generator(device=self.device)
        self._losses = self._compiled_losses() if c.compile else tdmpc2_losses
        self._discount_t = torch.tensor(self.discounts, dtype=torch.float32, device=self.device)
        self.buffer = ReplayBuffer(None if self.run is None else self.run.replay_dir)
        extra = {} if n == 1 else {"tasks": list(self.tasks), "discounts": list(self.discounts),
                                   "obs_dims": list(self.obs_dims), "action_dims": list(self.action_dims)}
        self._start_run(resume, {"algo": "tdmpc2", "env": env_name, "config": c.to_dict(),
                                 "model": self.model_config.to_dict(), "discount": self.discount,
                                 "seed_steps": self.seed_steps, "device": str(self.device), **extra})

    # ------------------------------------------------------------------------------------ tasks
    @property
    def tasks(self) -> tuple[str, ...]:
        """The run's tasks: its env's name, or the names of a multi-task run's envs (``config.env``'s list)."""
        return self._tasks

    def _set_task(self, index: int) -> None:
        """Make task ``index`` the one the training loop collects in (its env, planner, MPC and limits)."""
        self.task = index
        self.env, self.planner, self.mpc = self.envs[index], self.planners[index], self.mpcs[index]
        self.action_repeat, self.episode_limit = self.action_repeats[index], self.episode_limits[index]
        self.discount = self.discounts[index]

    def _task_index(self, task: int | str | None) -> int:
        """The index of ``task`` (a name of :attr:`tasks` or an index); ``None``: the only task of a one-task run."""
        if task is None:
            if len(self.tasks) > 1:
                raise ValueError(f"this TD-MPC2 agent has {len(self.tasks)} tasks: pass task= one of "
                                 f"{', '.join(self.tasks)} (or use agent.for_task(NAME))")
            return 0
        if isinstance(task, str) and task in self.tasks:
            return self.tasks.index(task)
        if isinstance(task, int) and not isinstance(task, bool) and 0 <= task < len(self.tasks):
            return task
        raise ValueError(f"unknown task {task!r}; this agent's tasks: {', '.join(self.tasks)}")

    def for_task(self, task: int | str) -> Any:
        """The agent of one task (the agent protocol: ``env_name``, ``make_env``, ``act``, ``evaluate``, ...) in the
        task's own observation and action sizes, planning with this agent's model. A one-task agent is its own."""
        i = self._task_index(task)
        return self if len(self.tasks) == 1 else TDMPC2Task(self, i)

    @property
    def env_steps(self) -> int:
        """Environment steps collected, over all tasks (each task's agent steps times its action repeat)."""
        if len(self.tasks) == 1:
            return super().env_steps
        return sum(self.task_env_steps())

    def task_env_steps(self) -> list[int]:
        """Environment steps collected per task, in :attr:`tasks` order (a one-task agent: ``[env_steps]``)."""
        if len(self.tasks) == 1:
            return [self.env_steps]
        steps = [0] * len(self.tasks)
        for e in self.buffer:
            i = int(e.info.get("task", 0))
            steps[i] += len(e) * self.action_repeats[i]
        return steps

    def _compiled_losses(self) -> Callable[..., Any]:
        return torch.compile(tdmpc2_losses)

    # ------------------------------------------------------------------------------------ acting
    def reset(self, seed: int | None = None, *, task: int | str | None = None) -> None:
        """Forget the warm start; restart planning and exploration noise from ``seed`` (default: the config's).

        A multi-task agent resets every task's planner (``task``: only that one's)."""
        seed = self.config.seed if seed is None else int(seed)
        which = range(len(self.tasks)) if task is None else [self._task_index(task)]
        for i in which:
            self.mpcs[i].reset()
            self.planners[i].reseed(seed)
        self._noise.manual_seed(seed + 1)

    def std_floor(self, task: int | str | None = None) -> float:
        """MPPI's std floor at this point of training: ``std_min``, or its schedule from ``std_min_start`` over the
        env steps of ``task`` (required for a multi-task agent): each task's floor falls with its own experience,
        as in its one-task run, however many tasks share the model."""
        c = self.config
        if c.std_min_start is None:
            return c.std_min
        i = self._task_index(task)
        done = min(1.0, max(self.task_env_steps()[i], self._task_env_steps_at_load[i]) / c.std_min_decay_steps)
        return (1.0 - done) * c.std_min_start + done * c.std_min

    def make_env(self, *, render_mode: str | None = None, task: int | str | None = None) -> Any:
        """A fresh env of the run's task with its action repeat (``render_mode="rgb_array"`` for frames).

        A multi-task agent needs ``task`` and gives that task's env padded to the model's sizes (observations
        zero-padded, actions of the largest size); ``for_task(task).make_env()`` gives it in its own sizes."""
        kwargs = {} if render_mode is None else {"render_mode": render_mode}
        if len(self.tasks) == 1:
            return _make_env(self.config.env, self.config.action_repeat, self.config.bounded_angles, **kwargs)
        return pad_env(self._task_env(self._task_index(task), **kwargs), obs_dim=self.obs_dim,
                       action_dim=self.action_dim)

    def _task_env(self, index: int, **kwargs: Any) -> Any:
        """A fresh env of task ``index`` in its own sizes."""
        r = self.config.action_repeat
        return _make_env(self.tasks[index], r[index] if isinstance(r, (list, tuple)) else r, self.config.bounded_angles,
                         **kwargs)

    @torch.no_grad()
    def act(self, obs: Any, *, action_mask: Any = None, explore: bool = False, plan: bool = True,
            task: int | str | None = None) -> np.ndarray:
        """The MPC action ``[A]`` for one observation ``[S]``, ``[B, A]`` for a batch ``[B, S]`` (the warm start
        carries over between calls); ``explore``: plus the planner's std times Gaussian noise.
        ``action_mask`` is for discrete tasks and is ignored.

        ``plan=False`` acts with the policy prior alone, the amortised policy that TD-MPC2 trains beside its model:
        the prior's mean ``tanh μ(z)`` at the encoded observation, one pass of the encoder and the policy, no search
        (``explore``: a sample of the prior, with the prior's own std, instead). It neither reads nor moves the
        planner's warm start, so an episode should act one way throughout (``evaluate(..., plan=False)``).

        A multi-task agent plans for ``task`` (required): observations shorter than the model's are zero-padded,
        and the action has the model's size ``A``, its padded dims 0 (``for_task(task).act`` returns the task's own);
        the prior is the task's (its embedding and action mask)."""
        i = self._task_index(task)
        x = np.asarray(obs, dtype=np.float32)
        if x.shape[-1] < self.obs_dim:
            x = np.concatenate([x, np.zeros((*x.shape[:-1], self.obs_dim - x.shape[-1]), np.float32)], axis=-1)
        if not plan:
            return self._prior_action(x, i, explore)
        planner = self.planners[i]
        planner.std_min = self.std_floor(i)
        result = self.mpcs[i].plan(x)
        self.nonfinite += int(result.nonfinite.sum())
        single = x.ndim == 1
        action = result.action[0] if single else result.action
        if explore:
            std = result.plan.state.std[0, 0] if single else result.plan.state.std[:, 0]
            noise = torch.randn(action.shape, generator=self._noise, device=action.device, dtype=action.dtype)
            action = (action + std * noise).clamp(-1, 1)
        return action.cpu().numpy().astype(np.float32)

    def _prior_action(self, x: np.ndarray, task: int, explore: bool) -> np.ndarray:
        """The policy prior's action for (padded) observations ``x [S]`` / ``[B, S]`` in task ``task``."""
        model = self.mpcs[task].model  # the task's view of a multi-task model (embedding, action mask)
        z = model.encode(torch.as_tensor(x, device=self.device))
        action = model.pi(z, self._noise)[1] if explore else model.policy_mean(z)
        return action.cpu().numpy().astype(np.float32)

    def evaluate(self, episodes: int = 5, *, task: int | str | None = None, **kwargs: Any) -> Any:
        """:meth:`Agent.evaluate <recede.algos.Agent.evaluate>`; a multi-task agent evaluates one ``task``
        (required) in its own sizes. ``plan=False`` evaluates the policy prior alone (see :meth:`act`)."""
        i = self._task_index(task)
        if len(self.tasks) == 1:
            return super().evaluate(episodes, **kwargs)
        return self.for_task(i).evaluate(episodes, **kwargs)

    # ------------------------------------------------------------------------------------ training
    def _batch(self) -> tuple[torch.Tensor, ...]:
        c = self.config
        rng = np.random.default_rng([c.seed, self.updates])
        seq = self.buffer.sample_sequences(c.batch_size, c.horizon, rng=rng, weights=self._task_weights())
        dev = self.device

        def t(x: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.as_tensor(np.swapaxes(x, 0, 1), dtype=dtype).to(dev)  # time first

        out = t(seq.obs.reshape(*seq.obs.shape[:2], -1)), t(seq.action), t(seq.reward), t(seq.terminated)
        if len(self.tasks) == 1:
            return out
        # each sequence's task, from its episode (batches are drawn across all tasks' episodes alike)
        task = torch.as_tensor([int(self.buffer.episodes[e].info.get("task", 0)) for e in seq.episode],
                               dtype=torch.long, device=dev)
        return (*out, task)

    def _task_weights(self) -> np.ndarray | None:
        """Per-episode sampling weights ``[N]`` for ``task_sampling="tasks"``: each episode's windows weigh the
        inverse of its task's stored windows, so every task with data gets an equal share (else ``None``)."""
        if len(self.tasks) == 1 or self.config.task_sampling == "transitions":
            return None
        h = self.config.horizon
        task = np.array([int(e.info.get("task", 0)) for e in self.buffer.episodes])
        windows = np.array([max(len(e) - h + 1, 0) for e in self.buffer.episodes], dtype=np.float64)
        per_task = np.bincount(task, weights=windows, minlength=len(self.tasks))
        return 1.0 / np.maximum(per_task[task], 1.0)  # an episode of a task without windows has none itself

    def update(self) -> dict[str, float]:
        """One TD-MPC2 update: model (consistency, reward, value[, termination]), then policy, then EMA."""
        c = self.config
        obs, action, reward, terminated, *task = self._batch()
        devices = [self.device] if self.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            # dropout draws from torch's global generator: seed it per update (and leave it as it was)
            torch.manual_seed(c.seed * 1_000_003 + self.updates)
            return self._update(obs, action, reward, terminated, task[0] if task else None)

    def _update(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
                terminated: torch.Tensor, task: torch.Tensor | None = None) -> dict[str, float]:
        c, m = self.config, self.model
        m.train()
        discount = self.discount if task is None else self._discount_t[task]  # [B]: each sequence's task's
        loss, zs, info = self._losses(m, obs, action, reward, terminated, discount=discount, rho=c.rho,
                                      consistency_coef=c.consistency_coef, reward_coef=c.reward_coef,
                                      value_coef=c.value_coef, termination_coef=c.termination_coef,
                                      generator=self._gen, task=task)
        check_finite_losses("TD-MPC2", self.updates, {**info, "model loss": loss})
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(m.encoder_parameters() + m.model_parameters(), c.grad_clip_norm)
        self.optim.step()
        q_params = list(m._Qs.parameters())
        if m._task_emb is not None:  # the policy sees the task embedding too, but its loss trains only the policy
            q_params += list(m._task_emb.parameters())
        for p in q_params:
            p.requires_grad_(False)  # the policy loss moves only the policy
        try:
            pi_loss, pi_info = policy_loss(m, zs.detach(), self.scale, rho=c.rho, entropy_coef=c.entropy_coef,
                                           generator=self._gen, task=task)
            check_finite_losses("TD-MPC2", self.updates, {"policy loss": pi_loss})
            self.pi_optim.zero_grad(set_to_none=True)
            pi_loss.backward()
            torch.nn.utils.clip_grad_norm_(m.policy_parameters(), c.grad_clip_norm)
            self.pi_optim.step()
        finally:
            for p in q_params:
                p.requires_grad_(True)
        m.update_targets(c.tau)
        m.eval()
        self.updates += 1
        out = {k: float(v.mean()) for k, v in {**info, **pi_info}.items()}
        out.update(loss=float(loss.detach()), grad_norm=float(grad_norm))
        return out

    def learn(self, steps: int | None = None, *, callback: Callback | None = None) -> list[dict[str, Any]]:
        """Train until ``steps`` environment steps in total (default: the config's ``steps``).

        ``callback(event)`` receives ``{"event": "step" | "pretrain" | "episode" | "eval", ...}`` dicts.
        Returns the metric rows so far (one per episode, evaluations as ``kind="eval"`` rows).
        """
        return self._learn(steps, callback)

    #: the periodic evaluations reset their episodes from the final evaluation's seeds (as this recipe always has)
    periodic_eval_seed = 1_000_000
    #: a periodic evaluation that falls at the end of training runs beside the final one (as it always has)
    _final_replaces_periodic = False

    def _time_limit_s(self) -> float | None:
        """``max_minutes`` in seconds: the wall-clock stop (:class:`StepBudgetAgent`)."""
        m = self.config.max_minutes
        return None if m is None else 60.0 * m

    def _periodic_eval_due(self) -> bool:
        """:meth:`StepBudgetAgent._periodic_eval_due`, once updates have begun (an evaluation due before then runs at
        the end of the first episode with updates)."""
        return self.updates > 0 and super()._periodic_eval_due()

    def _episode(self, steps: int, callback: Callback | None) -> dict[str, Any]:
        """One episode, seed actions until ``seed_steps`` agent steps, updating as it goes; its metrics row."""
        c = self.config
        index = self.episodes_done
        kind = "seed" if self.agent_steps < self.seed_steps else "mpc"
        multi = len(self.tasks) > 1
        if multi:  # round-robin over the tasks, by the episodes stored (so a resumed run goes on with the next)
            self._set_task(len(self.buffer) % len(self.tasks))
        obs, rng, writer = self._start_episode(index, kind, info={"task": self.task} if multi else None)
        mask = self._masks[self.task]
        total, t, done = 0.0, 0, False
        start = time.perf_counter()
        plan_s = update_s = 0.0
        nonfinite0 = self.nonfinite
        losses: dict[str, list[float]] = {}
        while not done and t < self.episode_limit:
            in_seed = self.agent_steps + t < self.seed_steps
            if in_seed:
                action = rng.uniform(-1, 1, size=self.action_dim).astype(np.float32)
                if mask is not None:  # a task's padded dims are 0 in the replay, as the planner keeps them
                    action = action * mask
            else:
                t0 = time.perf_counter()
                action = self.act(obs, explore=c.explore, task=self.task if multi else None)
                plan_s += time.perf_counter() - t0
            t += 1
            obs, reward, done, out_of_budget = self._env_step(writer, action, t, steps)
            total += reward
            # the buffer holds finished episodes only: the one being collected joins at its end, so with
            # seed_steps shorter than an episode the pre-training waits for the first episode to finish
            n_updates = 0
            if self.agent_steps + t >= self.seed_steps and self.buffer.num_transitions > 0:
                n_updates = self.seed_steps if self.updates == 0 else 1
            if n_updates and self._trainable():
                t0 = time.perf_counter()
                if n_updates > 1 and callback is not None:
                    callback({"event": "pretrain", "updates": n_updates})
                for _ in range(n_updates):
                    for k, v in self.update().items():
                        losses.setdefault(k, []).append(v)
                update_s += time.perf_counter() - t0
            self._step_event(callback, index, t, total)
            if out_of_budget:
                break
        writer.finish()
        wall = time.perf_counter() - start
        row = dict(episode=index, kind=kind, ret=total, length=t, env_steps=self.env_steps,
                   agent_steps=self.agent_steps, updates=self.updates, nonfinite=self.nonfinite - nonfinite0,
                   plan_ms=1000 * plan_s / t if kind == "mpc" and t else float("nan"),
                   update_ms=1000 * update_s / max(len(losses.get("loss", [])), 1) if losses else float("nan"),
                   agent_steps_per_s=t / wall if wall > 0 else float("nan"), episode_s=wall)
        if multi:
            row["task"] = self.tasks[self.task]
        row.update({k: float(np.mean(v)) for k, v in losses.items()})
        return row

    def _trainable(self) -> bool:
        return any(len(e) >= self.config.horizon for e in self.buffer)

    def evaluate_returns(self, episodes: int = 1, *, seed: int = 1_000_000, explore: bool = False,
                         task: int | str | None = None) -> list[float]:
        """Returns of ``episodes`` MPC episodes on a fresh env (seeds ``seed + i``): the training's evaluations
        (a multi-task agent: of ``task``)."""
        return list(self.evaluate(episodes, seed=seed, explore=explore, task=task).returns)

    # ------------------------------------------------------------------------------------ persistence
    def _optimizers(self) -> tuple[tuple[str, torch.optim.Optimizer], ...]:
        return (("optim", self.optim), ("pi_optim", self.pi_optim))

    def _saved_state(self) -> dict[str, Any]:
        out = {"q_scale": self.scale.value.tolist(), "discount": self.discount}
        if len(self.tasks) > 1:
            out.update(tasks=list(self.tasks), discounts=list(self.discounts), task_env_steps=self.task_env_steps())
        return out

    def _restore_state(self, state: dict[str, Any], resuming: bool) -> None:
        super()._restore_state(state, resuming)
        # checkpoints of multi-task runs before per-task counts: the total for every task (as their floor was)
        total = int(state.get("env_steps", 0))
        self._task_env_steps_at_load = [int(x) for x in state.get("task_env_steps", [total] * len(self.tasks))]
        saved = torch.as_tensor(state.get("q_scale", 1.0), dtype=self.scale.value.dtype)
        if saved.shape != self.scale.value.shape:
            raise ValueError(f"this checkpoint's Q scale has shape {tuple(saved.shape)}, the agent's "
                             f"{tuple(self.scale.value.shape)} (config q_scale={self.config.q_scale!r})")
        self.scale.value.copy_(saved)

    @classmethod
    def load(cls, path: str | os.PathLike, *, env: Any = None, device: torch.device | str = "cpu",
             planning: Mapping[str, Any] | None = None) -> TDMPC2:
        """Rebuild an agent saved with :meth:`save`, or the latest checkpoint of a run directory.

        The agent plans exactly as the saved one did after ``reset()``, or with the ``planning`` settings changed
        (``TDMPC2Config.PLANNING``: ``{"horizon": 5, "samples": 1024}``).
        """
        return cls._load_saved(path, env=env, device=device, planning=planning)


class TDMPC2Task(Agent):
    """One task of a multi-task :class:`TDMPC2` agent (:meth:`TDMPC2.for_task`), behind the agent protocol in the
    task's own sizes: ``make_env`` builds the task's env as it is, ``act`` takes its observation ``[S_task]`` and
    returns its action ``[A_task]`` (the padding is the multi-task model's business). It plans with the agent's
    model, planner and warm start of that task: a view, not a copy."""

    algo = "tdmpc2"

    def __init__(self, agent: TDMPC2, task: int) -> None:
        self.agent, self.task = agent, task
        self.config = agent.config

    @property
    def env_name(self) -> str:
        return self.agent.tasks[self.task]

    @property
    def tasks(self) -> tuple[str, ...]:
        return (self.env_name,)

    def for_task(self, task: int | str) -> TDMPC2Task:
        if task not in (0, self.env_name):
            raise ValueError(f"unknown task {task!r}; this agent's task: {self.env_name}")
        return self

    @property
    def episode_limit(self) -> int:  # type: ignore[override]
        return self.agent.episode_limits[self.task]

    @property
    def action_repeat(self) -> int:
        return self.agent.action_repeats[self.task]

    @property
    def discount(self) -> float:
        return self.agent.discounts[self.task]

    @property
    def model(self) -> Any:
        """The multi-task model bound to this task (:meth:`TDMPC2Model.for_task`)."""
        return self.agent.mpcs[self.task].model

    @property
    def mpc(self) -> MPC:
        return self.agent.mpcs[self.task]

    def make_env(self, *, render_mode: str | None = None) -> Any:
        kwargs = {} if render_mode is None else {"render_mode": render_mode}
        return self.agent._task_env(self.task, **kwargs)

    def reset(self, seed: int | None = None) -> None:
        self.agent.reset(seed, task=self.task)

    def act(self, obs: Any, *, action_mask: Any = None, explore: bool = False, plan: bool = True) -> np.ndarray:
        """The action ``[A_task]`` (``[B, A_task]``) for the task's observation ``[S_task]`` (``[B, S_task]``);
        ``plan=False``: the task's policy prior alone (:meth:`TDMPC2.act`)."""
        action = self.agent.act(obs, explore=explore, plan=plan, task=self.task)
        return action[..., : self.agent.action_dims[self.task]]

    def save(self, path: str | os.PathLike) -> Path:
        """Save the whole multi-task agent (all its tasks) to folder ``path``."""
        return self.agent.save(path)

    @classmethod
    def load(cls, path: str | os.PathLike, *, task: int | str, **kwargs: Any) -> TDMPC2Task:
        """``TDMPC2.load(path, **kwargs).for_task(task)``."""
        return TDMPC2.load(path, **kwargs).for_task(task)



def _load_run(path: str | os.PathLike, **kwargs: Any) -> TDMPC2:
    return TDMPC2.load(path, **kwargs)


register_recipe("tdmpc2", _load_run)

