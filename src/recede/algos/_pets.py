"""PETS (Chua et al. 2018): a probabilistic ensemble, particles, and CEM/iCEM through it, in a data loop.

The recipe composes the pieces below it and adds no search or return code::

    EnsembleModel (models) -> Objective with particles (objectives) -> CEM / iCEM (planners) -> MPC (control)

Loop: ``seed_episodes`` episodes of uniformly random actions; then, per episode, fit the ensemble on
all data, run MPC through it for one episode, store the episode. With ``run_dir`` every step is
durable (see :class:`~recede.algos.RunDir`) and a killed run continues with ``resume=True``.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from recede.algos._agent import NonFiniteLossError
from recede.algos._config import RecipeConfig
from recede.algos._online import OnlineAgent
from recede.algos._run import register_recipe
from recede.control import MPC
from recede.data import ReplayBuffer
from recede.envs import make as make_env
from recede.models._ensemble import EnsembleModel, known_reward
from recede.planners import make_planner

__all__ = ["PETS", "PETSConfig", "pets_preset", "PRESETS"]

_ENV_ALIASES = {"recede/CartPoleBalance-v0": "cartpole-balance", "recede/CartPoleSwingUp-v0": "cartpole-swingup"}


@dataclass(frozen=True)
class PETSConfig(RecipeConfig):
    """Every setting of a PETS run (kept in the run's ``config.json``).

    Attributes:
        env: the ``recede.envs`` name of the task.
        seed: seeds env resets, random actions, model initialisation, planning noise.
        episodes: episodes to train for in total (seed episodes included).
        seed_episodes: episodes of uniformly random actions before the first fit.
        max_episode_steps: cut episodes to this many steps (``None``: the env's own limit).
        members: ensemble members ``E``.
        elites: members kept for imagination ``K`` (chosen on held-out error).
        hidden: width of the hidden layers.
        layers: hidden layers.
        propagation: ``"ts_inf"``, ``"ts1"`` or ``"expectation"``.
        learned_reward: learn the reward (else the task's known reward and termination are used).
        max_epochs: epochs per fit at most (early stopping usually ends sooner).
        max_steps: gradient steps per fit at most (``None``: no cap).
        min_steps: gradient steps per fit at least (early stopping waits for them; epochs on little
            data are only a step or two long).
        batch_size: minibatch per member.
        lr: Adam learning rate.
        holdout: fraction of transitions held out for elites and early stopping.
        patience: epochs without a 1 % improvement before the fit stops.
        planner: ``"cem"`` or ``"icem"`` (any name of ``recede.planners.make_planner`` works).
        horizon: planning horizon ``H``.
        samples: candidate sequences ``N`` per iteration.
        iterations: planner iterations per step.
        planner_elites: elites that refit the planner's Gaussian.
        particles: ``P`` particles per candidate.
        discount: ``γ`` of the planned return.
        uncertainty_penalty: ``λ`` times the ensemble's disagreement is subtracted per imagined step.
        precision: ``"float32"`` or ``"bfloat16"``: the arithmetic of planning's rollouts through the ensemble
            (:class:`~recede.objectives.Objective`); training stays float32.
    """

    env: str
    seed: int = 0
    episodes: int = 10
    seed_episodes: int = 1
    max_episode_steps: int | None = None
    members: int = 5
    elites: int = 5
    hidden: int = 200
    layers: int = 3
    propagation: str = "ts_inf"
    learned_reward: bool = False
    max_epochs: int = 50
    max_steps: int | None = 1500
    min_steps: int = 150
    batch_size: int = 64
    lr: float = 1e-3
    holdout: float = 0.15
    patience: int = 5
    planner: str = "icem"
    horizon: int = 20
    samples: int = 200
    iterations: int = 3
    planner_elites: int = 20
    particles: int = 5
    discount: float = 1.0
    uncertainty_penalty: float = 0.0
    precision: str = "float32"

    RECIPE: ClassVar[str] = "PETS"
    RESUMABLE: ClassVar[tuple[str, ...]] = ("episodes",)
    PLANNING: ClassVar[tuple[str, ...]] = ("planner", "horizon", "samples", "iterations", "planner_elites", "particles",
                                           "discount", "uncertainty_penalty", "precision")

    def validate(self) -> None:
        self.check_positive_ints(self, "episodes", "members", "elites", "hidden", "layers", "max_epochs", "batch_size",
                                 "horizon", "samples", "iterations", "planner_elites", "particles", "patience")
        if self.elites > self.members:
            raise ValueError(f"elites must be <= members={self.members}, got {self.elites}")
        if self.planner_elites > self.samples:
            raise ValueError(f"planner_elites must be <= samples={self.samples}, got {self.planner_elites}")
        if self.propagation not in ("ts_inf", "ts1", "expectation"):
            raise ValueError(f"propagation must be 'ts_inf', 'ts1' or 'expectation', got {self.propagation!r}")
        if self.seed_episodes < 0 or self.min_steps < 0:
            raise ValueError("seed_episodes and min_steps must be >= 0")
        if not 0.0 < self.holdout < 1.0:
            raise ValueError(f"holdout must be in (0, 1), got {self.holdout}")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {self.discount}")
        if self.uncertainty_penalty < 0 or self.lr <= 0:
            raise ValueError("uncertainty_penalty must be >= 0 and lr > 0")


# Budgets sized for 2 CPU cores (see benchmarks/pets.py); "debug" is for tests and smoke runs.
PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "default": {
        "cartpole-balance": dict(horizon=15, samples=150, iterations=3, planner_elites=15, hidden=128),
        "cartpole-swingup": dict(horizon=50, samples=100, iterations=3, planner_elites=10, hidden=64),
        "Pendulum-v1": dict(horizon=20, samples=200, iterations=3, planner_elites=20, hidden=128),
    },
    "debug": {
        "*": dict(members=3, elites=2, hidden=16, layers=2, max_epochs=3, max_steps=30, min_steps=0, horizon=5,
                  samples=16, iterations=2, planner_elites=4, particles=2, max_episode_steps=20),
    },
}


def pets_preset(env: str, size: str = "default", **overrides: Any) -> PETSConfig:
    """The :class:`PETSConfig` of preset ``size`` (``"default"`` or ``"debug"``) for ``env``, with overrides."""
    if size not in PRESETS:
        raise ValueError(f"unknown PETS preset {size!r}; valid: {', '.join(PRESETS)}")
    table = PRESETS[size]
    base = dict(table.get(env, table.get("*", {})))
    return PETSConfig(env=env, **base).replace(**overrides)


def _env_name(env: Any) -> str:
    spec = getattr(env, "spec", None)
    name = getattr(spec, "id", None)
    if name is None:
        raise ValueError("PETS: pass the environment's recede.envs name (a string) or an env with a spec id")
    return _ENV_ALIASES.get(name, name)


class PETS(OnlineAgent):
    """The PETS agent and its training loop (SB3-like: ``PETS(env).learn(episodes=10)``).

    Args:
        env: a ``recede.envs`` name (``"cartpole-swingup"``) or a Gymnasium env made by ``recede.envs.make``.
        config: a :class:`PETSConfig` (default: the ``"default"`` preset of the env).
        run_dir: where to keep the run (config, metrics, checkpoints, replay, plots); ``None``: memory only.
        resume: continue the run in ``run_dir`` (its ``config.json`` wins over ``config``).
        tensorboard: also log to ``run_dir/tb``.
        **overrides: settings replacing the config's (``PETS("Pendulum-v1", horizon=30)``).
    """

    algo = "pets"
    config_cls = PETSConfig

    def __init__(
        self,
        env: str | Any | None = None,
        *,
        config: PETSConfig | None = None,
        run_dir: str | os.PathLike | None = None,
        resume: bool = False,
        tensorboard: bool = True,
        preset: str | None = None,
        **overrides: Any,
    ) -> None:
        self.env = None if env is None or isinstance(env, str) else env
        env_name = env if env is None or isinstance(env, str) else _env_name(env)
        self.config = config = self._open_run(env_name, config, overrides, preset_fn=pets_preset,
                                              missing="PETS: pass the task (a recede.envs name or env) or a config",
                                              run_dir=run_dir, resume=resume, tensorboard=tensorboard,
                                              preset=preset)
        env_name = config.env
        if self.env is None:
            self.env = self.make_env()
        c = self.config
        space = self.env.action_space
        self.action_low = np.asarray(space.low, dtype=np.float32)
        self.action_high = np.asarray(space.high, dtype=np.float32)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self.action_dim = int(np.prod(space.shape))
        self.model = self._build_model()
        self.planner = make_planner(c.planner, horizon=c.horizon, samples=c.samples, iterations=c.iterations,
                                    elites=c.planner_elites, action_low=self.action_low,
                                    action_high=self.action_high, seed=c.seed)
        self.mpc = MPC(self.model, self.planner, discount=c.discount, particles=c.particles,
                       uncertainty_penalty=c.uncertainty_penalty, precision=c.precision)
        self.buffer = ReplayBuffer(None if self.run is None else self.run.replay_dir)
        self.fitted_on = 0  # transitions the model was last fitted on
        self.nonfinite = 0  # rollouts with a non-finite return in every search so far
        self.last_fit: dict[str, Any] = {}
        self._start_run(resume, {"algo": "pets", "env": env_name, "config": c.to_dict()})

    # ------------------------------------------------------------------------------------ pieces
    def _build_model(self) -> EnsembleModel:
        c = self.config
        reward_fn = terminated_fn = None
        if not c.learned_reward:
            try:
                known = known_reward(c.env)
            except ValueError:
                raise ValueError(f"PETS: environment {c.env!r} has no known reward; use learned_reward=True") from None
            reward_fn, terminated_fn = known, known.terminated
        return EnsembleModel(self.obs_dim, self.action_dim, members=c.members, elites=c.elites, hidden=c.hidden,
                             layers=c.layers, propagation=c.propagation, reward_fn=reward_fn,
                             terminated_fn=terminated_fn, learned_reward=c.learned_reward, seed=c.seed)

    def reset(self, seed: int | None = None) -> None:
        """Forget the MPC warm start and restart planning noise from ``seed`` (default: the config's)."""
        seed = self.config.seed if seed is None else int(seed)
        self.mpc.reset()
        self.planner.reseed(seed)
        self.model.reseed(seed)

    def make_env(self, *, render_mode: str | None = None) -> Any:
        """A fresh env of the run's task (``render_mode="rgb_array"`` for frames)."""
        return make_env(self.config.env, **({} if render_mode is None else {"render_mode": render_mode}))

    @property
    def episode_limit(self) -> int:  # type: ignore[override]
        c = self.config
        return c.max_episode_steps or getattr(getattr(self.env, "spec", None), "max_episode_steps", None) or 1000

    def act(self, obs: Any, *, action_mask: Any = None) -> np.ndarray:
        """The MPC action ``[A]`` for one observation ``[S]``, ``[B, A]`` for a batch ``[B, S]`` (the warm start
        carries over between calls). ``action_mask`` is for discrete tasks and is ignored."""
        result = self.mpc.plan(np.asarray(obs, dtype=np.float32))
        self.nonfinite += int(result.nonfinite.sum())
        action = result.action if np.ndim(obs) == 2 else result.action[0]
        return action.cpu().numpy().astype(np.float32)

    @property
    def env_steps(self) -> int:
        return self.buffer.num_transitions

    # ------------------------------------------------------------------------------------ training
    def fit_model(self) -> dict[str, Any]:
        """Fit the ensemble on every stored transition; returns the fit's summary."""
        c = self.config
        data = self.buffer.transitions()
        start = time.perf_counter()
        rep = self.model.fit(data.obs, data.action, data.next_obs, data.reward if c.learned_reward else None,
                             max_epochs=c.max_epochs, max_steps=c.max_steps, min_steps=c.min_steps,
                             batch_size=c.batch_size, lr=c.lr,
                             holdout=c.holdout, patience=c.patience, seed=c.seed * 7919 + len(self.buffer))
        if not (math.isfinite(rep.final_loss) and math.isfinite(rep.final_holdout_mse)):
            raise NonFiniteLossError(f"PETS: the ensemble's fit on {self.buffer.num_transitions} transitions ended "
                                     f"with training loss {rep.final_loss} and held-out MSE {rep.final_holdout_mse} "
                                     f"(update {rep.steps} of the fit); the run stops here, and its last checkpoint "
                                     f"(written before this fit) stays loadable")
        self.fitted_on = self.buffer.num_transitions
        self.last_fit = dict(model_loss=rep.final_loss, holdout_mse=rep.final_holdout_mse, fit_epochs=rep.epochs,
                             fit_steps=rep.steps, fit_s=time.perf_counter() - start, elites=rep.elites)
        return self.last_fit

    def learn(self, episodes: int | None = None, *, callback: Callable[[dict[str, Any]], None] | None = None
              ) -> list[dict[str, Any]]:
        """Collect episodes until ``episodes`` complete ones exist in total (seed episodes included).

        ``callback(event)`` receives ``{"event": "fit" | "step" | "episode", ...}`` dicts (live figures
        for a progress bar). Returns the metric rows of all episodes so far.
        """
        episodes = self.config.episodes if episodes is None else episodes
        if not isinstance(episodes, int) or episodes < 1:
            raise ValueError(f"episodes must be an int >= 1, got {episodes!r}")
        c = self.config
        limit = self.episode_limit
        while self.episodes_done < episodes:
            index = self.episodes_done
            kind = "seed" if index < c.seed_episodes else "mpc"
            fit: dict[str, Any] = {}
            if kind == "mpc" and self.fitted_on != self.buffer.num_transitions:
                if callback is not None:
                    callback({"event": "fit_start", "episode": index})
                fit = self.fit_model()
                if callback is not None:
                    callback({"event": "fit", "episode": index, **fit})
            row = self._episode(index, kind, limit, callback)
            row.update({k: v for k, v in (fit or {}).items() if k != "elites"})
            self._log(row, step=index)
            if self.run is not None:
                self._checkpoint()
                self._plot()
            if callback is not None:
                callback({"event": "episode", **row})
        return self.metrics

    def _episode(self, index: int, kind: str, limit: int, callback: Callable | None) -> dict[str, Any]:
        c = self.config
        draw = len(self.buffer)  # episodes stored, interrupted ones included: a fresh seed after a resume
        obs, _ = self.env.reset(seed=c.seed * 100_003 + draw)
        rng = np.random.default_rng(c.seed * 100_003 + draw)
        self.reset(c.seed * 1_000 + draw)
        writer = self.buffer.start_episode(obs, info={"kind": kind, "episode": index})
        total, t, done = 0.0, 0, False
        start = time.perf_counter()
        plan_time = 0.0
        nonfinite0 = self.nonfinite
        while not done and t < limit:
            if kind == "seed":
                action = rng.uniform(self.action_low, self.action_high).astype(np.float32)
            else:
                t0 = time.perf_counter()
                action = self.act(obs)
                plan_time += time.perf_counter() - t0
            obs, reward, terminated, truncated, _ = self.env.step(action)
            t += 1
            truncated = bool(truncated) or t >= limit
            writer.add(action, float(reward), obs, bool(terminated), truncated)
            total += float(reward)
            done = bool(terminated) or truncated
            if callback is not None:
                callback({"event": "step", "episode": index, "t": t, "return": total, "limit": limit})
        writer.finish()
        wall = time.perf_counter() - start
        return dict(episode=index, kind=kind, ret=total, length=t, env_steps=self.env_steps,
                    nonfinite=self.nonfinite - nonfinite0,
                    plan_ms=1000 * plan_time / t if kind == "mpc" and t else float("nan"), episode_s=wall)

    # ------------------------------------------------------------------------------------ persistence
    def _state(self) -> dict[str, Any]:
        return {"algo": "pets", "config": self.config.to_dict(), "model": self.model.config(),
                "fitted_on": self.fitted_on, "episodes_done": self.episodes_done, "env_steps": self.env_steps,
                "last_fit": self.last_fit}

    def _tensors_and_state(self, with_optim: bool) -> tuple[dict[str, Any], dict[str, Any]]:
        return self.model.state_dict(), self._state()  # the fit starts afresh each episode: no optimiser state

    def _load_tensors(self, tensors: dict[str, Any], state: dict[str, Any], with_optim: bool) -> None:
        self.model.load_state_dict(tensors)
        self.fitted_on = int(state.get("fitted_on", 0))
        self.last_fit = dict(state.get("last_fit", {}))

    def _resumed_rows(self, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
        """Episodes stored after the last checkpoint (a kill in between) get their rows back from the data."""
        complete = [e for e in self.buffer if not e.info.get("interrupted")]
        steps = 0
        by_index = {int(r["episode"]): r for r in rows}
        rebuilt = []
        for e in self.buffer:
            steps += len(e)
            if e.info.get("interrupted"):
                continue
            i = len(rebuilt)
            rebuilt.append(by_index.get(i, dict(episode=i, kind=e.info.get("kind", "?"), ret=e.total_reward,
                                                length=len(e), env_steps=steps)))
        assert len(rebuilt) == len(complete)
        return rebuilt

    @classmethod
    def load(cls, path: str | os.PathLike, *, env: Any = None, planning: Mapping[str, Any] | None = None) -> PETS:
        """Rebuild an agent saved with :meth:`save`, or the latest checkpoint of a run directory.

        The agent plans exactly as the saved one did after ``reset()``, or with the ``planning`` settings changed
        (``PETSConfig.PLANNING``: ``{"samples": 1000}``). ``env`` defaults to a fresh ``recede.envs.make`` of the
        saved task.
        """
        return cls._load_saved(path, env=env, planning=planning)


def _load_run(path: str | os.PathLike, **kwargs: Any) -> PETS:
    return PETS.load(path, **kwargs)


register_recipe("pets", _load_run)


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """A small summary of metric rows: final and best return, env steps, and the evaluation figure.

    PETS acts without exploration noise, so its published figure is the return of the MPC episodes
    themselves: ``eval_return`` is the last MPC episode's (one episode, as PETS reports per episode).
    """
    rets = [float(r["ret"]) for r in rows]
    mpc = [float(r["ret"]) for r in rows if r.get("kind") == "mpc"]
    return {"episodes": len(rows), "final_return": rets[-1] if rets else math.nan,
            "best_return": max(rets) if rets else math.nan,
            "eval_return": mpc[-1] if mpc else math.nan, "eval_episodes": 1 if mpc else 0,
            "nonfinite": int(sum(int(r.get("nonfinite", 0) or 0) for r in rows)),
            "env_steps": int(rows[-1]["env_steps"]) if rows else 0}


__all__ += ["summary"]
