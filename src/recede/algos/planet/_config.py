"""PlaNet's settings and presets, and the env and planner they build."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from recede.algos._config import RecipeConfig
from recede.envs import make as make_env
from recede.models._rssm import RSSM_SIZES
from recede.planners import CEM

__all__ = ["PlaNetConfig", "PLANET_PRESETS", "planet_preset", "planet_planner", "planet_env"]

_PRECISIONS = ("float32", "bfloat16")


@dataclass(frozen=True)
class PlaNetConfig(RecipeConfig):
    """Every setting of a PlaNet run (kept in the run's ``config.json``); defaults are the paper's.

    Attributes:
        env: the ``recede.envs`` name of a pixel task (``"dmc:cartpole-swingup"``, ``"pendulum-pixels"``); it is
            built with ``pixels`` equal to the model's frame size.
        seed: seeds env resets, random actions, initialisation, batches, model and planning noise.
        size: the RSSM, a key of ``recede.models.RSSM_SIZES`` (``"paper"`` 64 x 64, ``"small"`` 32 x 32,
            ``"debug"`` 16 x 16); it fixes the frame size.
        steps: environment steps to train for (agent steps x action repeat).
        action_repeat: physics steps per agent step (``None``: the env's own; PlaNet's per domain for ``dmc:*``).
        max_episode_steps: cut episodes to this many agent steps (``None``: the env's own limit).
        seed_episodes: episodes of uniform random actions before the first update (PlaNet: 5).
        updates_per_episode: ``C``, gradient updates before each collected episode (PlaNet: 100).
        batch_size, chunk_length: ``B`` sequences of ``L`` steps per update (PlaNet: 50 x 50).
        lr, adam_eps: Adam's learning rate and epsilon (PlaNet: 1e-3, 1e-4).
        grad_clip_norm: the model's gradient norm is clipped to this (PlaNet: 1000).
        free_nats: the KL term is clamped below at this many nats per step (PlaNet: 3).
        kl_scale, reward_scale: weights of the KL and reward terms of the loss (PlaNet's code: 1 and 10; with 10
            the reward predictions stay better than a constant twice as far open-loop, benchmarks/README.md §10).
        overshooting: latent overshooting distance (0: off, PlaNet's choice for the RSSM).
        horizon, samples, iterations, elites: CEM's search (PlaNet: 12, 1000, 10, 100).
        warm_start: start each step's search from the shifted last plan; ``False`` (PlaNet) from ``N(0, 1)``.
        return_best: execute the first action of the best sequence CEM evaluated; ``False`` (PlaNet) that of
            its final mean. With a sampled prior every candidate's return carries its own imagination noise, so
            the best of ``samples x iterations`` is partly the luckiest draw (on a balance model the mean scored
            +79 paired, benchmarks/README.md §10). The ``small`` preset keeps ``True``, what its recorded figures
            were made with, until its swing-up seeds settle it; a run saved before the setting loads with ``True``.
        sample_prior: imagine with samples of the prior (PlaNet); ``False``: with its mean.
        explore_std: Gaussian noise added to executed actions while collecting, in units of the action
            range's half-width (PlaNet: 0.3 on ``[-1, 1]``), then clipped to the bounds.
        precision: ``"float32"`` or ``"bfloat16"``, the arithmetic of the planning rollouts (training: float32).
        image_every: add the reconstruction / open-loop picture to TensorBoard every this many episodes (0: never).
        eval_every: evaluate (noise-free, ``eval_episodes`` episodes) every this many env steps (0: never): a
            ``kind="eval"`` row without ``final`` at the end of the episode that reaches the next multiple (one
            evaluation however many multiples the episode crosses), before its checkpoint, so a resumed run repeats
            none; its episodes reset from seeds 2 000 000 + i, apart from the final evaluation's 1 000 000 + i. At
            the end of training the final evaluation takes its place. ``benchmarks/planet.py`` runs 10 000 with 5
            episodes (dm_control's episodes are 1000 env steps: each evaluation sees the agent at a multiple).
        eval_episodes: episodes per periodic evaluation.
        final_eval_episodes: noise-free episodes of the evaluation that ends training (0: none).
        checkpoint_every: write ``checkpoints/latest`` every this many episodes (and at the end).
        keep_every: also keep the checkpoint at the end of the episode that reaches the next multiple of this many
            env steps, as ``checkpoints/at<env_steps>/`` (``load_agent(run, checkpoint="at10000")``; 0: only
            ``latest``).
    """

    env: str
    seed: int = 0
    size: str = "paper"
    steps: int = 1_000_000
    action_repeat: int | None = None
    max_episode_steps: int | None = None
    seed_episodes: int = 5
    updates_per_episode: int = 100
    batch_size: int = 50
    chunk_length: int = 50
    lr: float = 1e-3
    adam_eps: float = 1e-4
    grad_clip_norm: float = 1000.0
    free_nats: float = 3.0
    kl_scale: float = 1.0
    reward_scale: float = 10.0
    overshooting: int = 0
    horizon: int = 12
    samples: int = 1000
    iterations: int = 10
    elites: int = 100
    warm_start: bool = False
    return_best: bool = False
    sample_prior: bool = True
    explore_std: float = 0.3
    precision: str = "float32"
    image_every: int = 10
    eval_every: int = 0
    eval_episodes: int = 5
    final_eval_episodes: int = 10
    checkpoint_every: int = 1
    keep_every: int = 0

    RECIPE: ClassVar[str] = "PlaNet"
    RESUMABLE: ClassVar[tuple[str, ...]] = ("steps", "eval_every", "eval_episodes", "final_eval_episodes",
                                            "checkpoint_every", "keep_every", "image_every")
    PLANNING: ClassVar[tuple[str, ...]] = ("horizon", "samples", "iterations", "elites", "warm_start", "return_best",
                                           "sample_prior", "precision")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PlaNetConfig:
        # a run saved before return_best existed executed CEM's best sequence
        return super().from_dict({"return_best": True, **d})

    @property
    def image_size(self) -> int:
        return int(RSSM_SIZES[self.size].get("image_size", 64))

    def validate(self) -> None:
        if self.size not in RSSM_SIZES:
            raise ValueError(f"size must be one of {', '.join(RSSM_SIZES)}, got {self.size!r}")
        self.check_positive_ints(self, "steps", "seed_episodes", "updates_per_episode", "batch_size",
                                 "chunk_length", "horizon", "samples", "iterations", "elites", "checkpoint_every",
                                 "eval_episodes")
        for name in ("final_eval_episodes", "image_every", "overshooting", "eval_every", "keep_every"):
            v = getattr(self, name)
            if v < 0:
                raise ValueError(f"{name} must be an int >= 0, got {v!r}")
        for name in ("action_repeat", "max_episode_steps"):
            v = getattr(self, name)
            if v is not None and v < 1:
                raise ValueError(f"{name} must be None or an int >= 1, got {v!r}")
        if self.elites > self.samples:
            raise ValueError(f"elites must be <= samples={self.samples}, got {self.elites}")
        for name in ("lr", "adam_eps", "grad_clip_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("free_nats", "kl_scale", "reward_scale", "explore_std"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if self.precision not in _PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(_PRECISIONS)}, got {self.precision!r}")


# "paper": PlaNet's networks and budgets (a GPU's work); "small": the CPU default, sized on a 2-core machine so
# that 50k env steps of dmc:cartpole-swingup take about an hour (benchmarks/planet.py); "debug": tests.
PLANET_PRESETS: dict[str, dict[str, Any]] = {
    "paper": dict(size="paper"),
    "small": dict(size="small", steps=50_000, updates_per_episode=50, batch_size=16, chunk_length=32,
                  samples=400, iterations=5, elites=40, warm_start=True, return_best=True),
    # debug: the tests' thresholds were set with reward_scale 1 and the best sequence executed
    "debug": dict(size="debug", steps=800, seed_episodes=2, updates_per_episode=5, batch_size=4, chunk_length=8,
                  horizon=6, samples=32, iterations=2, elites=4, image_every=2, final_eval_episodes=1,
                  max_episode_steps=50, reward_scale=1.0, return_best=True),
}


def planet_preset(env: str, preset: str = "small", **overrides: Any) -> PlaNetConfig:
    """The :class:`PlaNetConfig` of ``preset`` (``"paper"``, ``"small"``, ``"debug"``) for ``env``."""
    if preset not in PLANET_PRESETS:
        raise ValueError(f"unknown PlaNet preset {preset!r}; valid: {', '.join(PLANET_PRESETS)}")
    return PlaNetConfig(env=env, **PLANET_PRESETS[preset]).replace(**overrides)


def planet_env(config: PlaNetConfig, **kwargs: Any) -> Any:
    """The run's pixel env: ``config.env`` at the model's frame size, with ``action_repeat`` when set."""
    if config.action_repeat is not None:
        kwargs["action_repeat"] = config.action_repeat
    return make_env(config.env, pixels=config.image_size, **kwargs)


def planet_planner(config: PlaNetConfig, low: Any, high: Any) -> CEM:
    """PlaNet's search: CEM over ``horizon`` steps within the action bounds ``[low, high]`` (``[A]`` each),
    refitting to the ``elites`` best of ``samples``, ``iterations`` times; a fresh search starts from the
    bounds' centre with half their width as std (PlaNet's ``N(0, 1)`` on ``[-1, 1]``)."""
    c = config
    low, high = np.asarray(low, np.float32).reshape(-1), np.asarray(high, np.float32).reshape(-1)
    return CEM(horizon=c.horizon, samples=c.samples, iterations=c.iterations, elites=c.elites, action_low=low,
               action_high=high, action_dim=len(low), init_std=(high - low) / 2, return_best=c.return_best,
               seed=c.seed)
