"""PlaNet (Hafner et al. 2019): an RSSM learned from pixels, planned with CEM in its latent space.

The recipe composes the pieces below it and adds no search or return code::

    RSSM (models) -> Objective, undiscounted reward sum, no terminal value (objectives)
        -> CEM (planners) -> MPC(obs_ndim=3) (control)

The data loop (:meth:`PlaNet.learn`): ``seed_episodes`` episodes of uniform random actions, then repeat
``updates_per_episode`` updates of :meth:`~recede.models.RSSM.loss` on ``batch_size x chunk_length`` chunks,
then one episode with the MPC action plus Gaussian exploration noise (the noisy action is what the posterior
is updated with). ``steps`` and ``env_steps`` count environment steps, agent steps times the env's action
repeat. Each control step reads one frame into the posterior and plans with the prior and the reward head
alone: no frame is decoded while acting.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from recede._io import save_checkpoint
from recede.algos._agent import Agent, check_finite_losses, read_saved_agent, summary
from recede.algos._run import open_run, optimizer_tensors, register_recipe, restore_optimizer
from recede.algos._video import save_gif
from recede.algos.planet._config import PlaNetConfig, planet_env, planet_planner, planet_preset
from recede.algos.planet._video import triptych_frames, triptych_strip
from recede.control import MPC
from recede.data import ReplayBuffer
from recede.models._rssm import RSSM, RSSM_SIZES, RSSMConfig, rssm_optimizer

__all__ = ["PlaNet", "summary"]

Callback = Callable[[dict[str, Any]], None]


class PlaNet(Agent):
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
    video_renders = False  # the video is drawn from the observations and the model (see _write_video)

    def __init__(self, env: str | None = None, *, config: PlaNetConfig | None = None,
                 run_dir: str | os.PathLike | None = None, resume: bool = False, tensorboard: bool = True,
                 device: torch.device | str = "cpu", preset: str | None = None, **overrides: Any) -> None:
        if env is not None:
            overrides = {"env": env, **overrides}
        if config is None and not resume:
            if env is None:
                raise ValueError("PlaNet: pass a recede.envs name (env=...) or a config")
            config = planet_preset(env)
        self.run, config = open_run(run_dir, algo=self.algo, config_cls=PlaNetConfig, config=config,
                                    changes=overrides, resume=resume, tensorboard=tensorboard, preset=preset)
        self.config = c = config
        self.device = torch.device(device)
        self.env = planet_env(c)
        self._build(c)
        self.updates, self.nonfinite = 0, 0
        self._final_eval_at = -1  # env steps at which the final evaluation ran (-1: not yet)
        self._rows: list[dict[str, Any]] = []
        self.buffer = ReplayBuffer(None if self.run is None else self.run.replay_dir, obs_dtype=np.uint8,
                                   flush_every=50)
        if self.run is not None:
            if resume:
                self._restore_run()
            else:
                self.run.write_config({"algo": self.algo, "env": c.env, "config": c.to_dict(),
                                       "model": self.model_config.to_dict(), "device": str(self.device)})
        self.reset()

    def _build(self, c: PlaNetConfig) -> None:
        """The model, planner, controller and optimiser of config ``c`` for ``self.env``."""
        space = self.env.action_space
        self.low = torch.as_tensor(space.low, dtype=torch.float32, device=self.device)
        self.high = torch.as_tensor(space.high, dtype=torch.float32, device=self.device)
        self.action_dim = int(np.prod(space.shape))
        self.action_repeat = int(getattr(self.env.unwrapped, "action_repeat", 1))
        self.episode_limit = int(c.max_episode_steps or getattr(self.env.unwrapped, "max_episode_steps", None)
                                 or getattr(getattr(self.env, "spec", None), "max_episode_steps", None) or 1000)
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
    @property
    def agent_steps(self) -> int:
        return self.buffer.num_transitions

    @property
    def env_steps(self) -> int:
        return self.agent_steps * self.action_repeat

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
        metric rows so far (one per episode; the final evaluation as a ``kind="eval"`` row).
        """
        steps = self.config.steps if steps is None else int(steps)
        while self.env_steps < steps:
            row = self._iteration(steps, callback)
            self._log(row)
            if callback is not None:
                callback({"event": "episode", **row})
            if self.run is not None and (self._episodes_done() % self.config.checkpoint_every == 0
                                         or self.env_steps >= steps):
                self._checkpoint()
                self._plot([r for r in self.run.rows if r.get("kind") != "eval"])
        c = self.config
        if self.env_steps >= c.steps and c.final_eval_episodes and self._final_eval_at != self.env_steps:
            self._final_evaluation(callback)
        return self.metrics

    def _iteration(self, steps: int, callback: Callback | None) -> dict[str, Any]:
        """``C`` updates (after the seed episodes), then one episode; its metrics row."""
        c = self.config
        index = self._episodes_done()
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
        c = self.config
        draw = len(self.buffer)
        obs, _ = self.env.reset(seed=c.seed * 100_003 + draw)
        rng = np.random.default_rng([c.seed, draw])
        self.reset(c.seed * 1_000 + draw)
        writer = self.buffer.start_episode(obs, info={"kind": kind, "episode": index})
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
            obs, reward, terminated, truncated, _ = self.env.step(action)
            t += 1
            out_of_budget = (self.agent_steps + t) * self.action_repeat >= steps
            truncated = bool(truncated) or t >= self.episode_limit or out_of_budget
            writer.add(action, float(reward), obs, bool(terminated), truncated, flush=self.run is not None)
            total += float(reward)
            done = bool(terminated) or truncated
            if callback is not None:
                callback({"event": "step", "episode": index, "t": t, "return": total,
                          "env_steps": (self.agent_steps + t) * self.action_repeat})
        writer.finish()
        wall = time.perf_counter() - start
        return dict(episode=index, kind=kind, ret=total, length=t, env_steps=self.env_steps,
                    agent_steps=self.agent_steps, nonfinite=self.nonfinite - nonfinite0,
                    plan_ms=1000 * plan_s / t if kind == "mpc" and t else math.nan, episode_s=wall)

    def _final_evaluation(self, callback: Callback | None) -> None:
        """The evaluation that ends training (``final_eval_episodes`` noise-free episodes), logged as an eval row."""
        n = self.config.final_eval_episodes
        if callback is not None:
            callback({"event": "final_eval_start", "episodes": n, "limit": self.episode_limit})
        step = None if callback is None else (
            lambda ep, t, ret: callback({"event": "eval_step", "episode": ep, "t": t, "return": ret}))
        rets = list(self.evaluate(n, seed=1_000_000, callback=step).returns)
        erow = dict(episode=max(self._episodes_done() - 1, 0), kind="eval", ret=float(np.mean(rets)), length=0,
                    env_steps=self.env_steps, agent_steps=self.agent_steps, eval_episodes=n, final=True)
        self._final_eval_at = self.env_steps
        self._log(erow)
        if self.run is not None:
            self._checkpoint()
        if callback is not None:
            callback({"event": "eval", **erow})

    def _log(self, row: dict[str, Any]) -> None:
        if self.run is not None:
            self.run.log(row, step=int(row["env_steps"]))
        else:
            self._rows.append(row)

    @property
    def metrics(self) -> list[dict[str, Any]]:
        return list(self.run.rows) if self.run is not None else list(self._rows)

    def _episodes_done(self) -> int:
        return sum(1 for e in self.buffer if not e.info.get("interrupted"))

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
    def _tensors_and_state(self, with_optim: bool) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        tensors = {f"model.{k}": v for k, v in self.model.state_dict().items()}
        state: dict[str, Any] = {"algo": self.algo, "config": self.config.to_dict(),
                                 "model": self.model_config.to_dict(), "updates": self.updates,
                                 "agent_steps": self.agent_steps, "env_steps": self.env_steps}
        if with_optim:
            t, meta = optimizer_tensors("optim", self.optim)
            tensors.update(t)
            tensors["rng.gen"] = self._gen.get_state()
            state.update(optim=meta, final_eval_at=self._final_eval_at, nonfinite=self.nonfinite)
        return tensors, state

    def _checkpoint(self) -> None:
        assert self.run is not None
        self.run.save_checkpoint(*self._tensors_and_state(with_optim=True))

    def _load_tensors(self, tensors: dict[str, torch.Tensor], state: dict[str, Any], with_optim: bool) -> None:
        self.model.load_state_dict({k[6:]: v.to(self.device) for k, v in tensors.items() if k.startswith("model.")})
        self.updates = int(state.get("updates", 0))
        if with_optim and "optim" in state:
            restore_optimizer("optim", self.optim, tensors, state["optim"])
            self._gen.set_state(tensors["rng.gen"].to(torch.uint8).cpu())
            self._final_eval_at = int(state.get("final_eval_at", -1))
            self.nonfinite = int(state.get("nonfinite", 0))

    def _restore_run(self) -> None:
        assert self.run is not None
        rows: list[dict[str, Any]] = []
        if self.run.has_checkpoint():
            tensors, state = self.run.load_checkpoint()
            self._load_tensors(tensors, state, with_optim=True)
            rows = list(state.get("metrics_rows", []))
        self.run.set_rows(rows)

    def save(self, path: str | os.PathLike) -> Path:
        """Write the agent (weights as safetensors, settings as JSON) to folder ``path``."""
        return save_checkpoint(path, *self._tensors_and_state(with_optim=False))

    @classmethod
    def load(cls, path: str | os.PathLike, *, device: torch.device | str = "cpu") -> PlaNet:
        """Rebuild an agent saved with :meth:`save`, or the latest checkpoint of a run directory; it plans
        exactly as the saved one did after ``reset()``."""
        tensors, state = read_saved_agent(path, cls.algo)
        agent = cls(config=PlaNetConfig.from_dict(state["config"]), device=device)
        agent._load_tensors(tensors, state, with_optim=False)
        agent.reset()
        return agent


def _load_run(path: str | os.PathLike, **kwargs: Any) -> PlaNet:
    return PlaNet.load(path, **kwargs)


register_recipe("planet", _load_run)

