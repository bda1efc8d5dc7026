"""MuZero's settings and the presets of its tasks."""


from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from recede.algos._config import RecipeConfig

__all__ = ["MuZeroConfig", "muzero_preset", "MUZERO_PRESETS"]


# ------------------------------------------------------------------------------------------ config
@dataclass(frozen=True)
class MuZeroConfig(RecipeConfig):
    """Every setting of a MuZero run (kept in the run's ``config.json``).

    Attributes:
        env: ``"tictactoe"``, ``"connect4"``, ``"CartPole-v1"`` or another name of ``recede.envs`` / Gymnasium id with
            discrete actions.
        seed: seeds env resets, initialisation, batches and the search.
        zero_sum: a two-player game played against itself (values flip sign per ply).
        discount: ``γ`` per step (two-player games: 1).
        num_envs: environments played at once; their roots are searched in one batched search.
        env_steps: environment steps in total (all envs together).
        max_minutes: a wall-time safety stop (None, every preset's: no limit). The budget is ``env_steps``, so a
            result does not depend on how busy the machine is; a run this stops says so (``stopped_by``).
        search: ``"gumbel"`` (Gumbel MuZero, improved-policy targets) or ``"muzero"`` (pUCT, visit targets).
        num_simulations: simulations per self-play search.
        max_considered_actions: Gumbel's root candidates.
        dirichlet_alpha, dirichlet_fraction, temperature: pUCT's root noise and action temperature.
        eval_simulations: simulations per evaluation search (no noise, best action).
        unroll_steps: ``K``, dynamics steps unrolled in training.
        td_steps: ``n`` of the n-step value target.
        batch_size: positions per update.
        lr, weight_decay: Adam's settings (L2 as in MuZero).
        updates_per_step: gradient updates per environment step.
        warmup_steps: environment steps collected before the first update.
        replay_capacity: positions kept for sampling (the oldest games drop out).
        prioritized: prioritised replay on ``|root value - target|`` (with ``priority_alpha``, ``priority_beta``).
        value_loss_weight: the value loss's weight (MuZero Reanalyse: 0.25).
        reanalyse_value: bootstrap each sampled value target from the network's value of ``s_{t+n}`` at
            update time instead of the search's root value stored when the game was played (the value half of
            MuZero Reanalyse, without a new search; one extra forward pass per update).
        explore_moves: plies of each self-play episode whose action is the training search's noisy sample;
            later plies take its noise-free best (AlphaZero's temperature drop). None: every ply samples.
        augment: train on a random symmetry of each sampled position (the env's ``symmetries``: cell
            permutations ``[G, A]`` of a board whose cells are the actions, as tic-tac-toe's, or a pair of
            cell and move permutations, as Connect Four's mirror).
        lr_schedule: ``"constant"`` or ``"cosine"`` (from ``lr`` to ``lr * lr_final`` over ``env_steps``).
        lr_final: the cosine schedule's last learning rate, as a fraction of ``lr``.
        net: :class:`~recede.models.MuZeroNetConfig` fields other than shapes.
        max_episode_steps: cut episodes here (None: the env's own limit).
        report_every: env steps between metric rows, evaluations and checkpoints.
        eval_games: games (per side) or episodes of the periodic evaluation.
    """

    env: str
    seed: int = 0
    zero_sum: bool = False
    discount: float = 0.997
    num_envs: int = 16
    env_steps: int = 30_000
    max_minutes: float | None = None
    search: str = "gumbel"
    num_simulations: int = 16
    max_considered_actions: int = 16
    dirichlet_alpha: float = 0.3
    dirichlet_fraction: float = 0.25
    temperature: float = 1.0
    eval_simulations: int = 50
    unroll_steps: int = 5
    td_steps: int = 10
    batch_size: int = 128
    lr: float = 1e-3
    weight_decay: float = 1e-4
    updates_per_step: float = 0.25
    warmup_steps: int = 1000
    replay_capacity: int = 100_000
    prioritized: bool = False
    priority_alpha: float = 0.6
    priority_beta: float = 0.4
    value_loss_weight: float = 0.25
    reanalyse_value: bool = False
    explore_moves: int | None = None
    augment: bool = False
    lr_schedule: str = "constant"
    lr_final: float = 0.1
    net: dict[str, Any] = field(default_factory=dict)
    max_episode_steps: int | None = None
    report_every: int = 2000
    eval_games: int = 20

    RECIPE: ClassVar[str] = "MuZero"
    RESUMABLE: ClassVar[tuple[str, ...]] = ("env_steps", "max_minutes", "report_every", "eval_games")
    PLANNING: ClassVar[tuple[str, ...]] = ("eval_simulations", "search", "max_considered_actions")

    def validate(self) -> None:
        if self.search not in ("gumbel", "muzero"):
            raise ValueError(f"search must be 'gumbel' or 'muzero', got {self.search!r}")
        self.check_positive_ints(self, "num_envs", "env_steps", "num_simulations", "eval_simulations", "unroll_steps",
                                 "td_steps", "batch_size", "replay_capacity", "report_every", "eval_games",
                                 "max_considered_actions")
        if self.max_minutes is not None and self.max_minutes <= 0:
            raise ValueError(f"max_minutes must be None or > 0, got {self.max_minutes!r}")
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(f"discount must be in (0, 1], got {self.discount!r}")
        if self.updates_per_step < 0:
            raise ValueError(f"updates_per_step must be >= 0, got {self.updates_per_step!r}")
        if self.explore_moves is not None and (not isinstance(self.explore_moves, int) or self.explore_moves < 0):
            raise ValueError(f"explore_moves must be None or an int >= 0, got {self.explore_moves!r}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {self.lr_schedule!r}")
        if not 0.0 <= self.lr_final <= 1.0:
            raise ValueError(f"lr_final must be in [0, 1], got {self.lr_final!r}")


# smoke-test size for a board game (tests, `--preset debug`)
_BOARD_DEBUG: dict[str, Any] = dict(
    zero_sum=True, discount=1.0, num_envs=4, env_steps=80, search="gumbel", num_simulations=4, max_considered_actions=4,
    eval_simulations=4, unroll_steps=3, td_steps=9, batch_size=16, updates_per_step=0.25, warmup_steps=20,
    replay_capacity=1000, report_every=40, eval_games=2, net=dict(kind="conv", latent=8, hidden=16, blocks=1,
                                                                   support_size=3))

MUZERO_PRESETS: dict[str, dict[str, dict[str, Any]]] = {
    "tictactoe": {
        "default": dict(zero_sum=True, discount=1.0, num_envs=32, env_steps=60_000,
                        search="gumbel", num_simulations=32, max_considered_actions=9, eval_simulations=50,
                        unroll_steps=5, td_steps=9, batch_size=128, lr=2e-3, lr_schedule="cosine",
                        updates_per_step=0.25, warmup_steps=2000, replay_capacity=50_000, value_loss_weight=1.0,
                        explore_moves=4, augment=True, report_every=10_000, eval_games=100,
                        net=dict(kind="conv", latent=16, hidden=64, blocks=1, support_size=3)),
        "debug": _BOARD_DEBUG,
    },
    # a starting point sized like tic-tac-toe's, not yet measured to a learning result on this CPU
    "connect4": {
        "default": dict(zero_sum=True, discount=1.0, num_envs=32, env_steps=300_000,
                        search="gumbel", num_simulations=32, max_considered_actions=7, eval_simulations=50,
                        unroll_steps=5, td_steps=42, batch_size=128, lr=2e-3, lr_schedule="cosine",
                        updates_per_step=0.25, warmup_steps=2000, replay_capacity=100_000, value_loss_weight=1.0,
                        explore_moves=6, augment=True, report_every=20_000, eval_games=20,
                        net=dict(kind="conv", latent=32, hidden=64, blocks=2, support_size=3)),
        "debug": {**_BOARD_DEBUG, "augment": True},
    },
    "CartPole-v1": {
        # pUCT, not Gumbel: with two actions, Gumbel's min-max rescaled Q turns every improved policy
        # into a near one-hot on whichever Q is higher, however slightly (noisy policy targets); and
        # gamma 0.997: at 0.97 the cart drifts off the track at ~220 steps, beyond the value's horizon;
        # value reanalyse: with the stored root values as bootstraps one seed stalled (benchmarks/README)
        "default": dict(discount=0.997, num_envs=8, env_steps=30_000, search="muzero",
                        num_simulations=25, max_considered_actions=2, eval_simulations=32, unroll_steps=5,
                        td_steps=10, batch_size=256, lr=1e-3, lr_schedule="cosine", updates_per_step=0.5,
                        warmup_steps=1000, replay_capacity=30_000, value_loss_weight=1.0, reanalyse_value=True,
                        report_every=2000,
                        eval_games=10, net=dict(kind="mlp", latent=64, hidden=128, blocks=1, support_size=20)),
        "debug": dict(discount=0.97, num_envs=2, env_steps=60, search="gumbel", num_simulations=4,
                      max_considered_actions=2, eval_simulations=4, unroll_steps=3, td_steps=5, batch_size=16,
                      updates_per_step=0.25, warmup_steps=20, replay_capacity=1000, report_every=30, eval_games=1,
                      max_episode_steps=30, net=dict(kind="mlp", latent=16, hidden=32, blocks=1, support_size=5)),
    },
}


def muzero_preset(env: str, preset: str = "default", *, seed: int = 0, **overrides: Any) -> MuZeroConfig:
    """The settings of ``preset`` (``"default"`` or ``"debug"``) for ``env``, with ``overrides``."""
    if env not in MUZERO_PRESETS:
        raise ValueError(f"env must be one of {', '.join(MUZERO_PRESETS)} for a MuZero preset, got {env!r}")
    if preset not in MUZERO_PRESETS[env]:
        raise ValueError(f"preset must be one of {', '.join(MUZERO_PRESETS[env])}, got {preset!r}")
    return MuZeroConfig(env=env, seed=seed, **MUZERO_PRESETS[env][preset]).replace(**overrides)


