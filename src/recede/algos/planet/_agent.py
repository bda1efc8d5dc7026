"""PlaNet (Hafner et al. 2019): an RSSM learned from pixels, planned with CEM in its latent space.

The recipe composes the pieces below it and adds no search or return code::

    RSSM (models) -> Objective, undiscounted reward sum, no terminal value (objectives)
        -> CEM (planners) -> MPC(obs_ndim=3) (control)

The data loop (:meth:`PlaNet.learn`): ``seed_episodes`` episodes of uniform random actions, then repeat
``updates_per_episode`` updates of :meth:`~recede.models.RSSM.loss` on ``batch_size x chunk_length`` chunks,
then one episode with the MPC action plus Gaussian exploration noise (the noisy action is what the posterior
is updated with), with a noise-free evaluation every ``eval_every`` env steps. ``steps`` and ``env_steps`` count
environment steps, agent steps times the env's action repeat. Each control step reads one frame into the
posterior and plans with the prior and the reward head alone: no frame is decoded while acting.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from recede.algos._agent import check_finite_losses, summary
from recede.algos._online import Callback, StepBudgetAgent, env_limits
from recede.algos._run import register_recipe
from recede.algos._video import save_gif
from recede.algos.planet._config import PlaNetConfig, planet_env, planet_planner, planet_preset
from recede.algos.planet._video import triptych_frames, triptych_strip
from recede.control import MPC
from recede.data import ReplayBuffer
from recede.models._rssm import RSSM, RSSM_SIZES, RSSMConfig, rssm_optimizer

__all__ = ["PlaNet", "summary"]


class PlaNet(StepBudgetAgent):
    """The PlaNet agent and its training loop (``PlaNet("dmc:cartpole-swingup").learn()``).

    Args:
        env: a ``recede.envs`` name of a task that renders pixels (``pixels=S``).
        config: a :class:`PlaNetConfig` (default: the ``"small"`` preset of the env).
        run_dir: where to keep the run; ``None``: memory only.
        resume: continue the run in ``run_dir`` (its ``config.json`` wins over ``config``).
        tensorboard: also log to ``run_dir/tb`` (scalars and image summaries).
        device: where the model lives and planning runs.
        preset: the preset's name, recorded in the run (checked on resume).
        **overrides: settings replacing the config's.
    """

    algo = "planet"
    config_cls = PlaNetConfig
    video_renders = False  # the video is drawn from the observations and the model (see _write_video)

    def __init__(self, env: str | None = None, *, config: PlaNetConfig | None = None,
                 run_dir: str | os.PathLike | None = None, resume: bool = False, tensorboard: bool = True,
                 device: torch.device | str = "cpu", preset: str | None = None, **overrides: Any) -> None:
        self.config = c = self._open_run(env, config, overrides, preset_fn=planet_preset,
                                         missing="PlaNet: pass a recede.envs name (env=...) or a config",
                                         run_dir=run_dir, resume=resume, tensorboard=tensorboard, preset=preset)
        self.device = torch.device(device)
        self.env = planet_env(c)
        self._build(c)
        self.updates, self.nonfinite = 0, 0
        self._final_eval_at = -1  # env steps at which the final evaluation ran (-1: not yet)
        self.buffer = ReplayBuffer(None if self.run is None else self.run.replay_dir, obs_dtype=np.uint8,
                                   flush_every=50)
        self._start_run(resume, {"algo": self.algo, "env": c.env, "config": c.to_dict(),
                                 "model": self.model_config.to_dict(), "device": str(self.device)})

    def _build(self, c: PlaNetConfig) -> None:
        """The model, planner, controller and optimiser of config ``c`` for ``self.env``."""
        space = self.env.action_space
        self.low = torch.as_tensor(space.low, dtype=torch.float32, device=self.device)
        self.high = torch.as_tensor(space.high, dtype=torch.float32, device=self.device)
        self.action_dim = int(np.prod(space.shape))
        self.action_repeat, self.episode_limit = env_limits(self.env, c.max_episode_steps)
        if c.chunk_length > self.episode_limit:
            raise ValueError(f"chunk_length={c.chunk_length} exceeds the episode length {self.episode_limit} of "
                             f"{c.env}: no chunk could be sampled")
        self.model_config = RSSMConfig(action_dim=self.action_dim, **RSSM_SIZES[c.size])
        self.model = RSSM(self.model_config, sample_prior=c.sample_prior, seed=c.seed, device=self.device)
        self.model.eval()
        self.planner = planet_planner(c, space.low, space.high)
        self.mpc = MPC(self.model, self.planner, discount=1.0, terminal_value=False, obs_ndim=3,
                       precision=c.precision, warm_start=c.warm_start, device=self.device)
        self.optim = rssm_optimizer(self.model, lr=c.lr, eps=c.adam_eps)
        self._gen = torch.Generator(device=self.device).manual_seed(c.seed + 17)
        self._noise = torch.Generator(device=self.device)

    # ------------------------------------------------------------------------------------ acting
    def make_env(self, *, render_mode: str | None = None) -> Any:
        """A fresh env of the run's task at the model's frame size and the run's action repeat."""
        return planet_env(self.config, **({} if render_mode is None else {"render_mode": render_mode}))

    def reset(self, seed: int | None = None) -> None:
        """Forget the belief and warm start; restart planning, model and exploration noise from ``seed``."""
        seed = self.config.seed if seed is None else int(seed)
        self.mpc.reset()
        self.planner.reseed(seed)
        self.model.reseed(seed + 2)
        self._noise.manual_seed(seed + 1)

    @torch.no_grad()
    def act(self, obs: Any, *, action_mask: Any = None, explore: bool = False) -> np.ndarray:
        """The MPC action ``[A]`` for one frame ``[3, S, S]`` uint8, ``[B, A]`` for a batch ``[B, 3, S, S]``
        (the belief carries over between calls); ``explore``: plus ``explore_std`` Gaussian noise, clipped to
        the bounds (and fed to the next posterior update). ``action_mask`` is ignored."""
        x = np.asarray(obs)
        result = self.mpc.plan(x)
        self.nonfinite += int(result.nonfinite.sum())
        action = result.action.float()
        if explore and self.config.explore_std > 0:
            noise = torch.randn(action.shape, generator=self._noise, device=action.device)
            action = torch.maximum(torch.minimum(action + noise * self.config.explore_std * (self.high - self.low) / 2,
                                                 self.high), self.low)
            self.mpc.executed(action)
        return (action[0] if x.ndim == 3 else action).cpu().numpy().astype(np.float32)

    # ------------------------------------------------------------------------------------ training
    def update(self) -> dict[str, float]:
        """One PlaNet update on ``batch_size`` chunks of ``chunk_length`` steps; the loss terms as floats."""
        c = self.config
        seq = self.buffer.sample_sequences(c.batch_size, c.chunk_length, rng=np.random.default_rng([c.seed,
                                                                                                 self.updates]))
        self.model.train()
        out = self.model.loss(torch.from_numpy(seq.obs), torch.from_numpy(seq.action).float(),
                              torch.from_numpy(seq.reward).float(), free_nats=c.free_nats, kl_scale=c.kl_scale,
                              reward_scale=c.reward_scale, overshooting=c.overshooting, generator=self._gen)
        terms = {"loss": out.total, "image_loss": -out.image, "reward_loss": -out.reward, "kl": out.kl}
        check_finite_losses("PlaNet", self.updates, terms)
        self.optim.zero_grad(set_to_none=True)
        out.total.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), c.grad_clip_norm)
        self.optim.step()
        self.model.eval()
        self.updates += 1
        return {**{k: float(v.detach()) for k, v in terms.items()}, "kl_raw": float(out.kl_raw.detach()),
                "grad_norm": float(grad_norm)}

    def learn(self, steps: int | None = None, *, callback: Callback | None = None) -> list[dict[str, Any]]:
        """Train until ``steps`` environment steps in total (default: the config's ``steps``).

        ``callback(event)`` receives ``{"event": "step" | "updates" | "episode" | "eval", ...}`` dicts. Returns the
        metric rows so far (one per episode; the evaluations every ``eval_every`` env steps and the final one as
        ``kind="eval"`` rows, the final one with ``final=True``).
        """
        return self._learn(steps, callback)

    def _episode(self, steps: int, callback: Callback | None) -> dict[str, Any]:
        """``C`` updates (after the seed episodes), then one episode; its metrics row."""
        c = self.config
        index = self.episodes_done
        kind = "seed" if index < c.seed_episodes else "mpc"
        losses: dict[str, list[float]] = {}
        start = time.perf_counter()
        if kind == "mpc" and any(len(e) >= c.chunk_length for e in self.buffer):
            if callback is not None:
                callback({"event": "updates", "updates": c.updates_per_episode})
            for _ in range(c.updates_per_episode):
                for k, v in self.update().items():
                    losses.setdefault(k, []).append(v)
        update_s = time.perf_counter() - start
        row = self._collect(index, kind, steps, callback)
        n = len(losses.get("loss", []))
        row.update(updates=self.updates, update_ms=1000 * update_s / n if n else math.nan,
                   **{k: float(np.mean(v)) for k, v in losses.items()})
        if c.image_every and kind == "mpc" and self.run is not None and index % c.image_every == 0:
            ep = self.buffer.episodes[-1]
            self.run.log_image("openloop/real_recon_pred", triptych_strip(self.model, ep.obs, ep.action),
                               step=self.env_steps)
        return row

    def _collect(self, index: int, kind: str, steps: int, callback: Callback | None) -> dict[str, Any]:
        """One episode into the replay (``kind``: ``"seed"`` uniform random actions, ``"mpc"`` exploring MPC)."""
        obs, rng, writer = self._start_episode(index, kind)
        total, t, done, plan_s = 0.0, 0, False, 0.0
        nonfinite0, start = self.nonfinite, time.perf_counter()
        low, high = self.env.action_space.low, self.env.action_space.high
        while not done:
            if kind == "seed":
                action = rng.uniform(low, high).astype(np.float32)
            else:
                t0 = time.perf_counter()
                action = self.act(obs, explore=True)
                plan_s += time.perf_counter() - t0
            t += 1
            obs, reward, done, _ = self._env_step(writer, action, t, steps)
            total += reward
            self._step_event(callback, index, t, total)
        writer.finish()
        wall = time.perf_counter() - start
        return dict(episode=index, kind=kind, ret=total, length=t, env_steps=self.env_steps,
                    agent_steps=self.agent_steps, nonfinite=self.nonfinite - nonfinite0,
                    plan_ms=1000 * plan_s / t if kind == "mpc" and t else math.nan, episode_s=wall)

    # ------------------------------------------------------------------------------------ pictures
    def _write_video(self, path: str | os.PathLike, frames: list[np.ndarray], observations: list[Any],
                     actions: list[Any], *, fps: int) -> Path:
        """The evaluation episode as ``real | posterior reconstruction | open-loop prior prediction`` per step
        (the prior imagines from a 5-frame context with the executed actions)."""
        if not actions:
            raise ValueError("--video: the evaluation episode has no steps")
        shown = triptych_frames(self.model, np.stack(observations), np.stack(actions))
        return save_gif(path, shown, fps=fps, stride=2 if len(shown) > 300 else 1)

    # ------------------------------------------------------------------------------------ persistence
    def _optimizers(self) -> tuple[tuple[str, torch.optim.Optimizer], ...]:
        return (("optim", self.optim),)

    def _resume_state(self) -> dict[str, Any]:
        return {**super()._resume_state(), "nonfinite": self.nonfinite}

    def _restore_state(self, state: dict[str, Any], resuming: bool) -> None:
        super()._restore_state(state, resuming)
        if resuming:
            self.nonfinite = int(state.get("nonfinite", 0))

    @classmethod
    def load(cls, path: str | os.PathLike, *, device: torch.device | str = "cpu",
             planning: Mapping[str, Any] | None = None) -> PlaNet:
        """Rebuild an agent saved with :meth:`save`, or the latest checkpoint of a run directory; it plans
        exactly as the saved one did after ``reset()``, or with the ``planning`` settings changed
        (``PlaNetConfig.PLANNING``: ``{"horizon": 6}``)."""
        return cls._load_saved(path, device=device, planning=planning)


def _load_run(path: str | os.PathLike, **kwargs: Any) -> PlaNet:
    return PlaNet.load(path, **kwargs)


register_recipe("planet", _load_run)

