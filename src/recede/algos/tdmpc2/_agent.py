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

The recipe acts with MPPI's weighted mean (``execute="mean"``) plus ``std``-scaled exploration noise while
training; ``execute="sample"`` acts as TD-MPC2 does, with one elite drawn by its weight (the warm start is the
weighted mean either way). The mean is the default, the setting the ``small`` preset's results were measured
with (see ``execute``).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from recede.algos._agent import check_finite_losses, summary
from recede.algos._online import Callback, StepBudgetAgent, env_limits
from recede.algos._run import register_recipe
from recede.algos.tdmpc2._config import TDMPC2Config, _make_env, heuristic_discount, tdmpc2_planner, tdmpc2_preset
from recede.algos.tdmpc2._losses import RunningScale, policy_loss, tdmpc2_losses
from recede.control import MPC
from recede.data import ReplayBuffer
from recede.models._tdmpc2 import TDMPC2_SIZES, TDMPC2Model, TDMPC2ModelConfig

__all__ = ["TDMPC2", "summary"]


# ------------------------------------------------------------------------------------------------ agent
class TDMPC2(StepBudgetAgent):
    """The TD-MPC2 agent and its training loop (``TDMPC2("dmc:cartpole-balance").learn()``).

    Args:
        env: a ``recede.envs`` name or a Gymnasium env (actions in ``[-1, 1]``).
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
        if self.env is None:
            self.env = _make_env(env_name, c.action_repeat)
        self.device = torch.device(device)
        space = self.env.action_space
        if not (np.allclose(space.low, -1) and np.allclose(space.high, 1)):
            raise ValueError(f"TDMPC2 needs actions in [-1, 1]; {env_name} has [{space.low}, {space.high}] "
                             f"(wrap it with gymnasium.wrappers.RescaleAction)")
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.action_dim = int(np.prod(space.shape))
        self.action_repeat, self.episode_limit = env_limits(self.env, c.max_episode_steps)
        if c.action_repeat is not None and c.action_repeat != self.action_repeat:
            raise ValueError(f"action_repeat={c.action_repeat} in the config, but the env given repeats "
                             f"{self.action_repeat}; build the env with the same action repeat")
        self.discount = c.discount if c.discount is not None else heuristic_discount(self.episode_limit)
        self.seed_steps = c.seed_steps if c.seed_steps is not None else max(1000, 5 * self.episode_limit)
        episodic = c.episodic if c.episodic is not None else not env_name.startswith("dmc:")
        self.model_config = TDMPC2ModelConfig(obs_dim=self.obs_dim, action_dim=self.action_dim, episodic=episodic,
                                              **TDMPC2_SIZES[c.size])
        self.model = TDMPC2Model(self.model_config, device=self.device, seed=c.seed)
        self.model.eval()
        self.planner = tdmpc2_planner(c, self.action_dim)
        self.mpc = MPC(self.model, self.planner, discount=self.discount, compile=c.compile, device=self.device,
                       precision=c.precision)
        self.optim = torch.optim.Adam([
            {"params": self.model.encoder_parameters(), "lr": c.lr * c.enc_lr_scale},
            {"params": self.model.model_parameters(), "lr": c.lr},
        ], lr=c.lr)
        self.pi_optim = torch.optim.Adam(self.model.policy_parameters(), lr=c.lr, eps=1e-5)
        self.scale = RunningScale(c.tau, device=self.device)
        self.updates = 0
        self.nonfinite = 0  # rollouts with a non-finite return in every search so far
        self._final_eval_at = -1  # env steps at which the final evaluation ran (-1: not yet)
        self._env_steps_at_load = 0  # a loaded agent holds no replay data: its schedules continue from here
        self._gen = torch.Generator(device=self.device)
        self._gen.manual_seed(c.seed + 17)
        self._noise = torch.Generator(device=self.device)
        self._losses = self._compiled_losses() if c.compile else tdmpc2_losses
        self.buffer = ReplayBuffer(None if self.run is None else self.run.replay_dir)
        self._start_run(resume, {"algo": "tdmpc2", "env": env_name, "config": c.to_dict(),
                                 "model": self.model_config.to_dict(), "discount": self.discount,
                                 "seed_steps": self.seed_steps, "device": str(self.device)})

    def _compiled_losses(self) -> Callable[..., Any]:
        return torch.compile(tdmpc2_losses)

    # ------------------------------------------------------------------------------------ acting
    def reset(self, seed: int | None = None) -> None:
        """Forget the warm start; restart planning and exploration noise from ``seed`` (default: the config's)."""
        seed = self.config.seed if seed is None else int(seed)
        self.mpc.reset()
        self.planner.reseed(seed)
        self._noise.manual_seed(seed + 1)

    def std_floor(self) -> float:
        """MPPI's std floor at this point of training: ``std_min``, or its schedule from ``std_min_start``."""
        c = self.config
        if c.std_min_start is None:
            return c.std_min
        done = min(1.0, max(self.env_steps, self._env_steps_at_load) / c.std_min_decay_steps)
        return (1.0 - done) * c.std_min_start + done * c.std_min

    def make_env(self, *, render_mode: str | None = None) -> Any:
        """A fresh env of the run's task with its action repeat (``render_mode="rgb_array"`` for frames)."""
        kwargs = {} if render_mode is None else {"render_mode": render_mode}
        return _make_env(self.config.env, self.config.action_repeat, **kwargs)

    @torch.no_grad()
    def act(self, obs: Any, *, action_mask: Any = None, explore: bool = False) -> np.ndarray:
        """The MPC action ``[A]`` for one observation ``[S]``, ``[B, A]`` for a batch ``[B, S]`` (the warm start
        carries over between calls); ``explore``: plus the planner's std times Gaussian noise.
        ``action_mask`` is for discrete tasks and is ignored."""
        self.planner.std_min = self.std_floor()
        x = np.asarray(obs, dtype=np.float32)
        result = self.mpc.plan(x)
        self.nonfinite += int(result.nonfinite.sum())
        single = x.ndim == 1
        action = result.action[0] if single else result.action
        if explore:
            std = result.plan.state.std[0, 0] if single else result.plan.state.std[:, 0]
            noise = torch.randn(action.shape, generator=self._noise, device=action.device, dtype=action.dtype)
            action = (action + std * noise).clamp(-1, 1)
        return action.cpu().numpy().astype(np.float32)

    # ------------------------------------------------------------------------------------ training
    def _batch(self) -> tuple[torch.Tensor, ...]:
        c = self.config
        rng = np.random.default_rng([c.seed, self.updates])
        seq = self.buffer.sample_sequences(c.batch_size, c.horizon, rng=rng)
        dev = self.device

        def t(x: np.ndarray, dtype: torch.dtype = torch.float32) -> torch.Tensor:
            return torch.as_tensor(np.swapaxes(x, 0, 1), dtype=dtype).to(dev)  # time first

        return t(seq.obs.reshape(*seq.obs.shape[:2], -1)), t(seq.action), t(seq.reward), t(seq.terminated)

    def update(self) -> dict[str, float]:
        """One TD-MPC2 update: model (consistency, reward, value[, termination]), then policy, then EMA."""
        c = self.config
        obs, action, reward, terminated = self._batch()
        devices = [self.device] if self.device.type == "cuda" else []
        with torch.random.fork_rng(devices=devices):
            # dropout draws from torch's global generator: seed it per update (and leave it as it was)
            torch.manual_seed(c.seed * 1_000_003 + self.updates)
            return self._update(obs, action, reward, terminated)

    def _update(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor,
                terminated: torch.Tensor) -> dict[str, float]:
        c, m = self.config, self.model
        m.train()
        loss, zs, info = self._losses(m, obs, action, reward, terminated, discount=self.discount, rho=c.rho,
                                      consistency_coef=c.consistency_coef, reward_coef=c.reward_coef,
                                      value_coef=c.value_coef, termination_coef=c.termination_coef,
                                      generator=self._gen)
        check_finite_losses("TD-MPC2", self.updates, {**info, "model loss": loss})
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(m.encoder_parameters() + m.model_parameters(), c.grad_clip_norm)
        self.optim.step()
        q_params = list(m._Qs.parameters())
        for p in q_params:
            p.requires_grad_(False)  # the policy loss moves only the policy
        try:
            pi_loss, pi_info = policy_loss(m, zs.detach(), self.scale, rho=c.rho, entropy_coef=c.entropy_coef,
                                           generator=self._gen)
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

    def _after_episode(self, row: dict[str, Any], callback: Callback | None) -> None:
        """The evaluation every ``eval_every`` env steps (once updates have begun), logged as an eval row."""
        c = self.config
        if c.eval_every and (self.env_steps // c.eval_every) > getattr(self, "_evals_done", 0) and self.updates > 0:
            self._evals_done = self.env_steps // c.eval_every
            ev = self.evaluate_returns(c.eval_episodes)
            erow = dict(episode=row["episode"], kind="eval", ret=float(np.mean(ev)), length=0,
                        env_steps=self.env_steps, agent_steps=self.agent_steps)
            self._log(erow)
            if callback is not None:
                callback({"event": "eval", **erow})

    def _episode(self, steps: int, callback: Callback | None) -> dict[str, Any]:
        """One episode, seed actions until ``seed_steps`` agent steps, updating as it goes; its metrics row."""
        c = self.config
        index = self.episodes_done
        kind = "seed" if self.agent_steps < self.seed_steps else "mpc"
        obs, rng, writer = self._start_episode(index, kind)
        total, t, done = 0.0, 0, False
        start = time.perf_counter()
        plan_s = update_s = 0.0
        nonfinite0 = self.nonfinite
        losses: dict[str, list[float]] = {}
        while not done and t < self.episode_limit:
            in_seed = self.agent_steps + t < self.seed_steps
            if in_seed:
                action = rng.uniform(-1, 1, size=self.action_dim).astype(np.float32)
            else:
                t0 = time.perf_counter()
                action = self.act(obs, explore=c.explore)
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
        row.update({k: float(np.mean(v)) for k, v in losses.items()})
        return row

    def _trainable(self) -> bool:
        return any(len(e) >= self.config.horizon for e in self.buffer)

    def evaluate_returns(self, episodes: int = 1, *, seed: int = 1_000_000, explore: bool = False) -> list[float]:
        """Returns of ``episodes`` MPC episodes on a fresh env (seeds ``seed + i``): the training's evaluations."""
        return list(self.evaluate(episodes, seed=seed, explore=explore).returns)

    # ------------------------------------------------------------------------------------ persistence
    def _optimizers(self) -> tuple[tuple[str, torch.optim.Optimizer], ...]:
        return (("optim", self.optim), ("pi_optim", self.pi_optim))

    def _saved_state(self) -> dict[str, Any]:
        return {"q_scale": float(self.scale.value), "discount": self.discount}

    def _resume_state(self) -> dict[str, Any]:
        return {"evals_done": getattr(self, "_evals_done", 0), **super()._resume_state()}

    def _restore_state(self, state: dict[str, Any], resuming: bool) -> None:
        super()._restore_state(state, resuming)
        self._env_steps_at_load = int(state.get("env_steps", 0))
        self.scale.value.fill_(float(state.get("q_scale", 1.0)))
        if resuming:
            self._evals_done = int(state.get("evals_done", 0))

    @classmethod
    def load(cls, path: str | os.PathLike, *, env: Any = None, device: torch.device | str = "cpu") -> TDMPC2:
        """Rebuild an agent saved with :meth:`save`, or the latest checkpoint of a run directory.

        The agent plans exactly as the saved one did after ``reset()``.
        """
        return cls._load_saved(path, env=env, device=device)



def _load_run(path: str | os.PathLike, **kwargs: Any) -> TDMPC2:
    return TDMPC2.load(path, **kwargs)


register_recipe("tdmpc2", _load_run)

