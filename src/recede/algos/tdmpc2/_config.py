"""TD-MPC2's settings, presets and the small functions derived from them (planner, env, discount)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from recede.algos._config import RecipeConfig
from recede.envs import make as make_env
from recede.models._tdmpc2 import TDMPC2_SIZES
from recede.planners import MPPI

__all__ = ["TDMPC2Config", "TDMPC2_PRESETS", "tdmpc2_preset", "tdmpc2_planner", "heuristic_discount", "task_names"]


def task_names(env: str) -> tuple[str, ...]:
    """The tasks of a run's ``env`` setting: ``"dmc:cartpole-balance,dmc:reacher-easy"`` -> both names (one name:
    a one-task run). Blank or repeated names raise, naming them."""
    names = tuple(n.strip() for n in env.split(","))
    if not all(names):
        raise ValueError(f"env: a comma-separated list of recede.envs names without blanks, got {env!r}")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise ValueError(f"env: each task once, got {', '.join(repeated)} more than once in {env!r}")
    return names


@dataclass(frozen=True)
class TDMPC2Config(RecipeConfig):
    """Every setting of a TD-MPC2 run (kept in the run's ``config.json``); defaults are the paper's.

    Attributes:
        env: the ``recede.envs`` name of the task (``"dmc:cartpole-balance"``), or comma-separated names of several
            (``"dmc:cartpole-balance,dmc:reacher-easy"``): a multi-task run, one model for all of them, episodes
            collected round-robin over the tasks into one replay (see :class:`~recede.algos.TDMPC2`).
        seed: seeds env resets, random actions, initialisation, batches and planning noise.
        size: model size, a key of ``recede.models.TDMPC2_SIZES`` (``"small"`` ~1M, ``"default"`` ~5M).
        steps: environment steps to train for (agent steps × action repeat), over all tasks of a multi-task run
            (:func:`tdmpc2_preset` gives such a run its preset's budget per task).
        action_repeat: physics-control steps per agent step, passed to the env when it is built by name
            (``None``: the env's own, 2 for ``dmc:*``). TD-MPC2 repeats 2 on every dm_control task; TD-MPC
            repeats 4 by default (8 on cartpole, 2 on walker), which is the setting of its published curves.
            A multi-task run takes one value for all its (``dmc:*``) tasks or a list, one per task (``None`` entries:
            that env's own).
        bounded_angles: observe the unlimited hinge angles that a ``dmc:*`` task reports raw (reacher's shoulder) as
            (cos, sin) pairs (``recede.envs.DMCEnv``'s setting; ``False``: the suite's observation, as TD-MPC2). A
            multi-task run applies it to its ``dmc:*`` tasks.
        seed_steps: agent steps of random actions before the first update (``None``: max(1000, 5 episodes)).
        max_episode_steps: cut episodes to this many agent steps (``None``: the env's own limit).
        episodic: learn a termination head (``None``: no for ``dmc:*`` tasks, yes otherwise).
        batch_size: sequences per update.
        horizon: ``H``, both the unrolled training horizon and the planning horizon.
        lr: Adam learning rate (the encoder's is ``lr * enc_lr_scale``). TD-MPC2's 3e-4; TD-MPC's 1e-3 did
            better on dm_control reacher-easy at 20k env steps (benchmarks/README §6), the only task measured at it.
        enc_lr_scale: scale of the encoder's learning rate.
        grad_clip_norm: max gradient norm of the model and of the policy update.
        rho: ``ρ``, the per-step weight ``ρ^t`` of the losses over the unrolled horizon.
        consistency_coef, reward_coef, value_coef, termination_coef: weights of the model loss terms.
        entropy_coef: weight of the policy's entropy bonus.
        tau: EMA rate of the target Q heads (and of the Q scale of the policy loss); TD-MPC2's 0.01. The
            ``small`` preset uses 0.05: its 20k-step budget is 10k updates, after which the value at 0.01 has
            propagated to only part of the return, too little to see rewards beyond the 3-step horizon (measured
            in benchmarks/README §6).
        discount: ``γ`` (``None``: TD-MPC2's heuristic from the episode length, see :func:`heuristic_discount`).
        samples, policy_samples, elites, iterations: MPPI's budget (TD-MPC2: 512, 24, 64, 6).
        temperature: MPPI's ``λ`` (weights ``∝ exp(R/λ)``): TD-MPC2's 0.5 multiplier is 2.0 here.
        std_min, std_max: clamp of MPPI's refit std; a fresh step starts at ``std_max``.
        std_min_start: ``None`` keeps the floor at ``std_min`` (TD-MPC2). Otherwise the floor starts here and falls
            linearly to ``std_min`` over ``std_min_decay_steps`` env steps, in planning, in the exploration
            noise (the refit std) and in evaluation alike: TD-MPC's schedule is 0.5 → 0.05 over 25k agent
            steps (100k env steps at its action repeat 4). It helped on dm_control reacher-easy and not on
            cartpole-balance (benchmarks/README §6), so the presets keep TD-MPC2's constant floor.
        std_min_decay_steps: env steps over which the floor falls from ``std_min_start`` to ``std_min`` (each task of a
            multi-task run counts its own).
        execute: ``"mean"`` acts with MPPI's weighted mean; ``"sample"`` with one elite drawn by its weight
            (TD-MPC2, also when evaluating). The mean is the default, with which the ``small`` preset's results
            were measured; neither was clearly better (benchmarks/README §6).
        explore: add ``std``-scaled Gaussian noise to executed actions while training.
        eval_every: evaluate (noise-free, ``eval_episodes`` episodes) every this many env steps (0: never), once
            updates have begun: a ``kind="eval"`` row without ``final`` at the end of the episode that reaches the
            next multiple (one evaluation however many multiples the episode crosses), before its checkpoint, so a
            resumed run repeats none; its episodes reset from seeds 1 000 000 + i, as the final evaluation's do, and
            one falling at the end of training runs beside the final evaluation.
        eval_episodes: episodes per periodic evaluation.
        keep_every: also keep the checkpoint at the end of the episode that reaches the next multiple of this many
            env steps, as ``checkpoints/at<env_steps>/`` (``load_agent(run, checkpoint="at10000")``; 0: only
            ``latest``).
        final_eval_episodes: noise-free episodes of the evaluation that ends training (the figure a run reports:
            TD-MPC2's protocol is 10; 0: none).
        max_minutes: a wall-clock stop (``None``, every preset's: none): training stops before an episode that
            would end after this many minutes of training (the last episode's length predicts it; the final
            evaluation is not counted, and a resumed run's clock goes on from where it stopped), then ends with
            the final evaluation at the env steps it reached. The budget is ``steps``, so a result does not depend
            on how busy the machine is unless this cuts it short, which the run says (``stopped_by``).
        compile: ``torch.compile`` the planning rollout and the update (the first calls pay compile time, ~20 s on
            CPU, which needs a C++ compiler). On CPU it depends on the chip: 1.44x faster planning and 1.14x faster
            updates on an AVX2 AMD EPYC, slower planning on an AVX-512 Xeon (``benchmarks/tdmpc2_step_speed.py``).
        precision: ``"float32"`` or ``"bfloat16"``: the arithmetic of planning's latent rollouts (training stays
            float32). bfloat16 pays only on hardware with fast bfloat16 matmuls (GPUs, CPUs with AMX or AVX512-BF16);
            on an AVX2 CPU it is ~50x slower.
        checkpoint_every: write ``checkpoints/latest`` every this many episodes (1: after each).
        task_dim: width of a multi-task model's task embedding (``None``: the size's, TD-MPC2's 96; 0: no embedding,
            an ablation). One-task runs have none.
        per_task_input: give a multi-task run's encoder one first layer per task (the rest shared), so that the
            observation columns zero-padding shares between embodiments (reacher's offset to its target where
            balance has its pole's angle) do not share weights. ``None``: on in a multi-task run (recede's
            default; what it changes: benchmarks/README.md, multi-task TD-MPC2); ``False``: TD-MPC2's one shared
            layer (the ablation); ``True`` is refused in a one-task run.
        action_mask: in a multi-task run of different action sizes, hold each task's padded action dims at zero in
            the policy (its mean, std and noise; its entropy scaled to the task's own dims), in MPPI's samples and
            in random seed actions (``True``: TD-MPC2's); ``False`` is the ablation that leaves them free (the env
            ignores them); ``"policy"`` masks the policy alone, so MPPI's Gaussian samples, the executed actions,
            the seed actions and so the replay's padded dims are free (the ablation of the mask's parts).
        q_scale: the scale of Q in the policy loss: ``"shared"`` (TD-MPC2's: one running 5–95 percentile range
            over every task's samples) or ``"task"`` (one per task, so a sparse-reward task's Q is not divided by
            a dense one's range). One-task runs: the same either way.
        task_sampling: how a multi-task batch is drawn from the one replay: ``"transitions"`` (TD-MPC2's: every
            stored window alike, so each task in proportion to its stored agent steps) or ``"tasks"`` (each task
            an equal share of the batch in expectation, however long its episodes). One-task runs: the same.
    """

    env: str
    seed: int = 0
    size: str = "default"
    steps: int = 100_000
    action_repeat: int | list | None = None
    bounded_angles: bool = False
    seed_steps: int | None = None
    max_episode_steps: int | None = None
    episodic: bool | None = None
    batch_size: int = 256
    horizon: int = 3
    lr: float = 3e-4
    enc_lr_scale: float = 0.3
    grad_clip_norm: float = 20.0
    rho: float = 0.5
    consistency_coef: float = 20.0
    reward_coef: float = 0.1
    value_coef: float = 0.1
    termination_coef: float = 1.0
    entropy_coef: float = 1e-4
    tau: float = 0.01
    discount: float | None = None
    samples: int = 512
    policy_samples: int = 24
    elites: int = 64
    iterations: int = 6
    temperature: float = 2.0
    std_min: float = 0.05
    std_max: float = 2.0
    std_min_start: float | None = None
    std_min_decay_steps: int = 100_000
    execute: str = "mean"
    explore: bool = True
    eval_every: int = 0
    eval_episodes: int = 1
    final_eval_episodes: int = 10
    max_minutes: float | None = None
    compile: bool = False
    precision: str = "float32"
    checkpoint_every: int = 1
    keep_every: int = 0
    task_dim: int | None = None
    per_task_input: bool | None = None
    action_mask: bool | str = True
    q_scale: str = "shared"
    task_sampling: str = "transitions"

    RECIPE: ClassVar[str] = "TD-MPC2"
    RESUMABLE: ClassVar[tuple[str, ...]] = ("steps", "eval_every", "eval_episodes", "final_eval_episodes",
                                            "checkpoint_every", "keep_every", "max_minutes")
    PLANNING: ClassVar[tuple[str, ...]] = ("horizon", "samples", "policy_samples", "elites", "iterations",
                                           "temperature", "execute", "precision", "compile")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TDMPC2Config:
        # a run saved before per_task_input existed has TD-MPC2's one shared first encoder layer
        return super().from_dict({"per_task_input": False, **d})

    def validate(self) -> None:
        if self.size not in TDMPC2_SIZES:
            raise ValueError(f"size must be one of {', '.join(TDMPC2_SIZES)}, got {self.size!r}")
        self.check_positive_ints(self, "steps", "batch_size", "horizon", "samples", "elites", "iterations",
                                 "checkpoint_every", "eval_episodes", "std_min_decay_steps")
        for name in ("final_eval_episodes", "eval_every", "keep_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 0:
                raise ValueError(f"{name} must be an int >= 0, got {v!r}")
        m = self.max_minutes
        if m is not None and (not isinstance(m, (int, float)) or isinstance(m, bool) or not m > 0):
            raise ValueError(f"max_minutes must be None or a number > 0, got {m!r}")
        tasks = task_names(self.env)
        repeats = self.action_repeat if isinstance(self.action_repeat, (list, tuple)) else [self.action_repeat]
        if isinstance(self.action_repeat, (list, tuple)) and len(repeats) != len(tasks):
            raise ValueError(f"action_repeat: a list needs one entry per task ({len(tasks)}: {', '.join(tasks)}), "
                             f"got {list(self.action_repeat)!r}")
        for r in repeats:
            if r is not None and (not isinstance(r, int) or isinstance(r, bool) or r < 1):
                raise ValueError(f"action_repeat must be None or an int >= 1 (or a list of them, one per task), "
                                 f"got {self.action_repeat!r}")
        if self.bounded_angles and not any(t.startswith("dmc:") for t in tasks):
            raise ValueError(f"bounded_angles is a setting of the dmc:* tasks; {self.env!r} has none")
        if self.task_dim is not None and (not isinstance(self.task_dim, int) or self.task_dim < 0):
            raise ValueError(f"task_dim must be None or an int >= 0, got {self.task_dim!r}")
        if self.per_task_input and len(tasks) < 2:
            raise ValueError(f"per_task_input is a setting of multi-task runs (a comma-separated env); {self.env!r} "
                             "is one task")
        if self.action_mask not in (True, False, "policy"):  # an int is refused by its type already
            raise ValueError(f"action_mask must be True, False or 'policy', got {self.action_mask!r}")
        if self.q_scale not in ("shared", "task"):
            raise ValueError(f"q_scale must be 'shared' or 'task', got {self.q_scale!r}")
        if self.task_sampling not in ("transitions", "tasks"):
            raise ValueError(f"task_sampling must be 'transitions' or 'tasks', got {self.task_sampling!r}")
        if not 0 <= self.policy_samples < self.samples:
            raise ValueError(f"policy_samples must be in [0, samples={self.samples}), got {self.policy_samples}")
        if not 0 < self.rho <= 1:
            raise ValueError(f"rho must be in (0, 1], got {self.rho}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0 < self.std_min <= self.std_max:
            raise ValueError(f"need 0 < std_min <= std_max, got std_min={self.std_min}, std_max={self.std_max}")
        if self.std_min_start is not None and not self.std_min <= self.std_min_start <= self.std_max:
            raise ValueError(f"std_min_start must be None or in [std_min={self.std_min}, std_max={self.std_max}], "
                             f"got {self.std_min_start}")
        if self.execute not in ("sample", "mean"):
            raise ValueError(f"execute must be 'sample' or 'mean', got {self.execute!r}")



# "small" is sized for 2 CPU cores and 20k env steps (benchmarks/tdmpc2.py): a smaller model and faster
# target heads; "default" is the paper's; "debug" for tests and smoke runs.
TDMPC2_PRESETS: dict[str, dict[str, Any]] = {
    "default": dict(size="default"),
    "small": dict(size="small", steps=20_000, tau=0.05),
    "debug": dict(size="debug", steps=400, seed_steps=60, batch_size=16, samples=32, policy_samples=4, elites=8,
                  iterations=2, max_episode_steps=50, final_eval_episodes=1),
}


def tdmpc2_preset(env: str, preset: str = "small", **overrides: Any) -> TDMPC2Config:
    """The :class:`TDMPC2Config` of ``preset`` (``"default"``, ``"small"``, ``"debug"``) for ``env``.

    A preset's ``steps`` is a budget per task: a multi-task ``env`` of ``n`` tasks gets ``n`` times it (unless
    ``steps`` is among ``overrides``)."""
    if preset not in TDMPC2_PRESETS:
        raise ValueError(f"unknown TD-MPC2 preset {preset!r}; valid: {', '.join(TDMPC2_PRESETS)}")
    settings = dict(TDMPC2_PRESETS[preset])
    n = len(task_names(env)) if isinstance(env, str) else 1
    if n > 1:
        settings["steps"] = n * settings.get("steps", TDMPC2Config.__dataclass_fields__["steps"].default)
    return TDMPC2Config(env=env, **settings).replace(**overrides)


def tdmpc2_planner(config: TDMPC2Config, action_dim: int) -> MPPI:
    """TD-MPC2's search as the spine's MPPI: elites, refit std in ``[std_min, std_max]`` starting at
    ``std_max`` each step, ``policy_samples`` of the ``samples`` from the policy prior, actions in ``[-1, 1]``."""
    c = config
    return MPPI(horizon=c.horizon, samples=c.samples, iterations=c.iterations, temperature=c.temperature,
                noise_std=c.std_max, action_low=-1.0, action_high=1.0, action_dim=action_dim, elites=c.elites,
                update_std=True, std_min=c.std_min, std_max=c.std_max, policy_samples=c.policy_samples,
                execute=c.execute, seed=c.seed)


def _make_env(name: str, action_repeat: int | None, bounded_angles: bool = False, **kwargs: Any) -> Any:
    """``recede.envs.make(name, **kwargs)``, with ``action_repeat`` passed on when set (``dmc:*`` tasks only) and
    ``bounded_angles`` to the ``dmc:*`` tasks."""
    dmc = name.startswith("dmc:")
    if action_repeat is not None:
        if not dmc:
            raise ValueError(f"action_repeat is a setting of the dmc:* tasks; {name!r} has none (leave it None)")
        kwargs["action_repeat"] = action_repeat
    if bounded_angles and dmc:
        kwargs["bounded_angles"] = True
    return make_env(name, **kwargs)


def heuristic_discount(episode_length: int, *, denom: float = 5.0, low: float = 0.95, high: float = 0.995) -> float:
    """TD-MPC2's discount from the episode length ``T``: ``clip((T/5 − 1)/(T/5), 0.95, 0.995)`` (0.99 at T=500)."""
    frac = episode_length / denom
    return float(min(max((frac - 1) / frac, low), high))


