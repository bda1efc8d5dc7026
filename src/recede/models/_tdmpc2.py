"""TD-MPC2's world model (Hansen, Su & Wang 2024) behind the :class:`~recede.models.WorldModel` protocol.

A decoder-free latent model: it is trained only to predict rewards, values and its own next latent
(the losses live in :mod:`recede.algos.tdmpc2`). Pieces, for state observations::

    encode:   obs [..., O]            -> z [..., L]       MLP, SimNorm output
    step:     z, a [..., A]           -> z' [..., L]      MLP, SimNorm output
    reward:   z, a                    -> r [...]          two-hot logits over symlog bins, decoded
    Q:        z, a                    -> [Q, ..., bins]   Q heads, one vmapped call (+ EMA targets)
    policy:   z, generator            -> a in [-1, 1]     tanh-Gaussian sample (the planner's prior)
    value:    z                       -> Q(z, tanh μ(z))  mean of the decoded Q heads
    terminated (only with ``episodic``): z -> 1[p(done | z) > 0.5]

**Several tasks** (``config.tasks``, two or more names; Hansen et al. 2024's multi-task model): observations are
zero-padded to ``O`` and actions to ``A``, the largest sizes over the tasks. Every method then takes ``task`` (an
index, a name or a LongTensor broadcastable to the leading dims), and

- a learned task embedding ``nn.Embedding(tasks, task_dim, max_norm=1)`` is concatenated to the encoder's input
  and to ``z`` at the dynamics, reward, policy, Q and termination heads (``task_dim=0``: none);
- with ``action_dims`` (each task's true action count), the policy's mean, log-std and noise are multiplied by the
  task's action mask, so its padded dims are exactly 0, and they count nothing in its log-probability;
- with ``per_task_input``, the encoder's first layer is one per task (not TD-MPC2's; an option).

:meth:`TDMPC2Model.for_task` binds a task and returns an ordinary :class:`~recede.models.WorldModel` (states are
plain ``z``) with the optional ``action_mask`` capability, which the planners keep padded dims at zero with. A
one-task model (``tasks`` of at most one name) has no embedding and no mask, the same parameters and outputs as
before multi-task existed; it is its own task's model.

The spine's :class:`~recede.objectives.Objective` turns these into ``Σ γ^t r_t + γ^H V(z_H)``; the
model adds no return code. ``value`` uses the policy's mean action and the mean of a fixed pair of Q
heads (``value_heads``): TD-MPC2 averages a randomly chosen pair at a sampled action; the heads are
exchangeable, so a fixed pair has the same cost and distribution without randomness that no
generator could seed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from recede.models._protocol import WorldModel
from recede.models._tdmpc2_layers import QEnsemble, SimNorm, TaskNormedLinear, TwoHot, init_weights, mlp

__all__ = ["TDMPC2Model", "TDMPC2ModelConfig", "TDMPC2TaskModel", "TDMPC2_SIZES"]


@dataclass(frozen=True)
class TDMPC2ModelConfig:
    """The architecture of a :class:`TDMPC2Model`.

    Attributes:
        obs_dim: ``O``, the flattened observation size.
        action_dim: ``A``; actions live in ``[-1, 1]^A``.
        latent_dim: ``L``, a multiple of ``simnorm_dim``.
        enc_dim: width of the encoder's hidden layers.
        enc_layers: layers of the encoder (hidden layers = ``max(enc_layers - 1, 1)``).
        mlp_dim: width of the hidden layers of dynamics, reward, policy and Q heads (two each).
        num_q: Q heads in the ensemble (TD-MPC2: 5).
        num_bins: bins of the two-hot regression of reward and value.
        vmin, vmax: the range of the bins in symlog space.
        simnorm_dim: group size of SimNorm.
        dropout: dropout after the first layer of each Q head.
        log_std_min, log_std_max: range of the policy's log-std.
        value_heads: how many Q heads ``value`` averages (the first ``k``; TD-MPC2 averages a random pair at
            planning, whose cost this matches; ``num_q`` averages all of them).
        episodic: learn a termination head (tasks that terminate, e.g. Gymnasium's Hopper); without it
            the model never predicts a termination (dm_control tasks only truncate).
        tasks: the names of the tasks of a multi-task model (two or more); ``()`` or one name: a one-task model.
        action_dims: each task's true action count (``<= action_dim``, aligned with ``tasks``): the action mask;
            ``()``: no mask (every task uses all ``A`` dims).
        task_dim: width of the learned task embedding of a multi-task model (TD-MPC2: 96; 0: none). A one-task
            model has none, whatever this says.
        per_task_input: a multi-task model's encoder has one first layer per task (its own weights over the padded
            observation, the rest of the encoder shared), so one task's observation columns do not share weights
            with another embodiment's different quantities that zero-padding put in the same columns. ``False``
            (TD-MPC2's): one shared first layer. A one-task model: the same either way.
    """

    obs_dim: int
    action_dim: int
    latent_dim: int = 512
    enc_dim: int = 256
    enc_layers: int = 2
    mlp_dim: int = 512
    num_q: int = 5
    num_bins: int = 101
    vmin: float = -10.0
    vmax: float = 10.0
    simnorm_dim: int = 8
    dropout: float = 0.01
    log_std_min: float = -10.0
    log_std_max: float = 2.0
    value_heads: int = 2
    episodic: bool = False
    tasks: tuple[str, ...] = ()
    action_dims: tuple[int, ...] = ()
    task_dim: int = 96
    per_task_input: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "tasks", tuple(self.tasks))
        object.__setattr__(self, "action_dims", tuple(self.action_dims))
        if not all(isinstance(t, str) and t for t in self.tasks) or len(set(self.tasks)) != len(self.tasks):
            raise ValueError(f"TDMPC2ModelConfig.tasks must be distinct non-empty names, got {self.tasks!r}")
        if self.action_dims:
            if len(self.action_dims) != len(self.tasks):
                raise ValueError(f"TDMPC2ModelConfig.action_dims must have one entry per task ({len(self.tasks)}), "
                                 f"got {self.action_dims!r}")
            if not all(isinstance(d, int) and not isinstance(d, bool) and 1 <= d <= self.action_dim
                       for d in self.action_dims):
                raise ValueError(f"TDMPC2ModelConfig.action_dims must be ints in [1, action_dim={self.action_dim}], "
                                 f"got {self.action_dims!r}")
        if not isinstance(self.task_dim, int) or isinstance(self.task_dim, bool) or self.task_dim < 0:
            raise ValueError(f"TDMPC2ModelConfig.task_dim must be an int >= 0, got {self.task_dim!r}")
        if not isinstance(self.per_task_input, bool):
            raise ValueError(f"TDMPC2ModelConfig.per_task_input must be a bool, got {self.per_task_input!r}")
        for name in ("obs_dim", "action_dim", "latent_dim", "enc_dim", "enc_layers", "mlp_dim", "num_q"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"TDMPC2ModelConfig.{name} must be an int >= 1, got {v!r}")
        if self.num_q < 2:
            raise ValueError(f"TDMPC2ModelConfig.num_q must be >= 2 (TD targets take the min of two), got {self.num_q}")
        if not 1 <= self.value_heads <= self.num_q:
            raise ValueError(f"value_heads must be in [1, num_q={self.num_q}], got {self.value_heads}")
        if self.latent_dim % self.simnorm_dim:
            raise ValueError(f"latent_dim={self.latent_dim} must be a multiple of simnorm_dim={self.simnorm_dim}")

    @property
    def multitask(self) -> bool:
        """Whether the model has two or more tasks (and so takes ``task`` in every method)."""
        return len(self.tasks) > 1

    def replace(self, **changes: Any) -> TDMPC2ModelConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# Sizes: "small" (~1M parameters, sized for a CPU) and "default" (the paper's single-task 5M model).
# ``task_dim`` matters only to a multi-task model (TD-MPC2's 96 at every size).
TDMPC2_SIZES: dict[str, dict[str, Any]] = {
    "small": dict(latent_dim=128, enc_dim=256, enc_layers=2, mlp_dim=256, num_q=5, task_dim=96),
    "default": dict(latent_dim=512, enc_dim=256, enc_layers=2, mlp_dim=512, num_q=5, task_dim=96),
    "debug": dict(latent_dim=16, enc_dim=32, enc_layers=2, mlp_dim=32, num_q=2, num_bins=21, task_dim=8),
}


class TDMPC2Model(WorldModel):
    """TD-MPC2's latent world model with a policy prior, Q ensemble and EMA target Qs.

    Args:
        config: a :class:`TDMPC2ModelConfig`.
        device: where the parameters live (``"cpu"``, ``"cuda"``, ...).
        seed: seeds the parameter initialisation (``None``: torch's global generator).
    """

    def __init__(self, config: TDMPC2ModelConfig, *, device: torch.device | str = "cpu", seed: int | None = 0) -> None:
        super().__init__()
        c = self.config = config
        with torch.random.fork_rng(devices=[]):
            if seed is not None:
                torch.manual_seed(seed)
            L, A, M = c.latent_dim, c.action_dim, c.mlp_dim
            D = c.task_dim if c.multitask else 0  # the embedding's width beside each head's input
            self._encoder = mlp(c.obs_dim + D, [c.enc_dim] * max(c.enc_layers - 1, 1), L,
                                act=SimNorm(c.simnorm_dim))
            self._dynamics = mlp(L + D + A, [M, M], L, act=SimNorm(c.simnorm_dim))
            self._reward = mlp(L + D + A, [M, M], c.num_bins)
            self._pi = mlp(L + D, [M, M], 2 * A)
            self._termination = mlp(L + D, [M, M], 1) if c.episodic else None
            self.apply(init_weights)
            heads = [mlp(L + D + A, [M, M], c.num_bins, dropout=c.dropout) for _ in range(c.num_q)]
            for h in heads:
                h.apply(init_weights)
                nn.init.zeros_(h[-1].weight)  # TD-MPC2 starts reward and Q predictions at zero
            self._Qs = QEnsemble(heads)
            self._target_Qs = QEnsemble(heads)  # same start; then an EMA of the online heads
            self._target_Qs.requires_grad_(False)
            nn.init.zeros_(self._reward[-1].weight)
            # made last, so that the other layers draw the same initialisation as a one-task model's
            self._task_emb = nn.Embedding(len(c.tasks), D, max_norm=1) if D else None
            if self._task_emb is not None:
                nn.init.uniform_(self._task_emb.weight, -0.02, 0.02)  # TD-MPC2's initialisation
            if c.multitask and c.per_task_input:  # the first layer, one per task (after the rest, as the embedding)
                self._encoder[0] = TaskNormedLinear(len(c.tasks), c.obs_dim + D, c.enc_dim)
        self._action_masks: torch.Tensor | None
        if c.multitask and c.action_dims:
            masks = (torch.arange(A)[None, :] < torch.tensor(c.action_dims)[:, None]).float()  # [tasks, A]
            # derived from the config, so not saved: a checkpoint holds what a one-task model's does, plus the
            # embedding
            self.register_buffer("_action_masks", masks, persistent=False)
            self.register_buffer("_action_shares", torch.tensor(c.action_dims, dtype=torch.float32) / A,
                                 persistent=False)
        else:
            self._action_masks = self._action_shares = None
        self.two_hot = TwoHot(c.num_bins, c.vmin, c.vmax)
        self.terminated = self._terminated if c.episodic else None  # optional capability
        self.to(device)

    # ------------------------------------------------------------------------------------ tasks
    @property
    def num_tasks(self) -> int:
        """How many tasks the model plans for (1: a one-task model)."""
        return max(len(self.config.tasks), 1)

    def task_index(self, task: int | str) -> int:
        """The index of ``task`` (an index or one of ``config.tasks``); a bad one raises naming the valid tasks."""
        names = self.config.tasks
        if isinstance(task, str):
            if task in names:
                return names.index(task)
        elif isinstance(task, int) and not isinstance(task, bool) and 0 <= task < self.num_tasks:
            return task
        valid = ", ".join(names) if names else "0 (a one-task model)"
        raise ValueError(f"TDMPC2Model: unknown task {task!r}; valid: {valid}")

    def _task(self, task: int | str | torch.Tensor | None) -> int | torch.Tensor | None:
        """``task`` as an index or a LongTensor on the model's device; ``None`` for a one-task model."""
        if not self.config.multitask:
            if task is not None and not isinstance(task, torch.Tensor):
                self.task_index(task)  # 0 (or its one name) is fine, anything else raises
            return None
        if task is None:
            raise ValueError(f"TDMPC2Model: this model has {self.num_tasks} tasks ({', '.join(self.config.tasks)}): "
                             "pass task= (an index, a name or a LongTensor), or plan through model.for_task(task)")
        if isinstance(task, torch.Tensor):
            return task.to(self.device, torch.long)
        return self.task_index(task)

    def _cat(self, x: torch.Tensor, task: int | torch.Tensor | None, *rest: torch.Tensor) -> torch.Tensor:
        """``[x, task embedding, *rest]`` along the last dim (no embedding: ``[x, *rest]``)."""
        if self._task_emb is None:
            return torch.cat([x, *rest], dim=-1) if rest else x
        idx = torch.as_tensor(task, device=x.device, dtype=torch.long)
        emb = self._task_emb(idx).to(x.dtype)
        emb = emb.expand(*x.shape[:-1], emb.shape[-1])
        return torch.cat([x, emb, *rest], dim=-1)

    def task_action_mask(self, task: int | str | torch.Tensor | None = None) -> torch.Tensor | None:
        """The action mask of ``task``: ``[A]`` (``[..., A]`` for a LongTensor ``[...]``), 1 for the task's true
        action dims and 0 for its padding; ``None`` where the model has no mask (one task, or ``action_dims=()``)."""
        t = self._task(task)
        return None if self._action_masks is None else self._action_masks[t]

    def task_action_share(self, task: int | str | torch.Tensor | None = None) -> torch.Tensor | None:
        """``A_task / A`` (``[...]`` for a LongTensor), the weight of a task's policy entropy; ``None`` without a
        mask."""
        t = self._task(task)
        return None if self._action_shares is None else self._action_shares[t]

    def for_task(self, task: int | str, *, plan_mask: bool = True) -> WorldModel:
        """The model of one task: a :class:`~recede.models.WorldModel` over plain latents ``z`` whose every head
        sees ``task``'s embedding, with ``action_mask(z) -> [..., A]`` where the model has a mask (pass it to
        :class:`~recede.control.MPC` with an :class:`~recede.planners.MPPI`) and ``plan_mask`` (``False``: the
        view offers planners no mask, while its policy stays masked). A one-task model is its own task's model
        (returned as it is)."""
        index = self.task_index(task)
        if not self.config.multitask:
            return self
        return TDMPC2TaskModel(self, index, plan_mask=plan_mask)

    # ------------------------------------------------------------------------------------ protocol
    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def encode(self, obs: torch.Tensor, task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """``obs [..., O]`` -> latent ``z [..., L]`` (on the simplices of SimNorm)."""
        if obs.shape[-1] != self.config.obs_dim:
            raise ValueError(f"TDMPC2Model.encode: obs must end in O={self.config.obs_dim}, got {tuple(obs.shape)}")
        obs = obs.to(self.device, torch.float32)
        t = self._task(task)
        x = self._cat(obs, t)
        first = self._encoder[0]
        if not isinstance(first, TaskNormedLinear):
            return self._encoder(x)
        x = first(x, t)
        for layer in self._encoder[1:]:
            x = layer(x)
        return x

    def step(self, state: torch.Tensor, action: torch.Tensor,
             task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """``z [..., L]``, ``a [..., A]`` -> ``z' [..., L]``."""
        return self._dynamics(self._cat(state, self._task(task), action))

    def reward_logits(self, state: torch.Tensor, action: torch.Tensor,
                      task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """``z, a`` -> reward logits ``[..., bins]``."""
        return self._reward(self._cat(state, self._task(task), action))

    def reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor,
               task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """The predicted reward ``[...]`` of ``z --a-->`` (``next_state`` is not needed)."""
        return self.two_hot.value(self.reward_logits(state, action, task))

    def q_logits(self, state: torch.Tensor, action: torch.Tensor, *, target: bool = False,
                 heads: int | torch.Tensor | None = None,
                 task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """Every Q head's logits ``[Q, ..., bins]`` (``target``: the EMA target heads; ``heads=k``: the first k;
        ``heads=idx`` a LongTensor: those heads)."""
        ensemble = self._target_Qs if target else self._Qs
        return ensemble(self._cat(state, self._task(task), action), heads)

    def q_values(self, state: torch.Tensor, action: torch.Tensor, *, target: bool = False,
                 heads: int | torch.Tensor | None = None,
                 task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """Every Q head's decoded value ``[Q, ...]``."""
        return self.two_hot.value(self.q_logits(state, action, target=target, heads=heads, task=task))

    def pi(self, state: torch.Tensor, generator: torch.Generator | None = None,
           task: int | str | torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The tanh-Gaussian policy: ``(tanh μ [..., A], sample [..., A], log-prob of the sample [...])``.

        The sample is reparameterised (gradients flow to the policy through it). With an action mask, the mean,
        log-std and noise are masked (TD-MPC2's multi-task policy): a padded dim's mean and sample are exactly 0
        and it adds nothing to the log-probability, which is then over the task's own dims.
        """
        c = self.config
        t = self._task(task)
        mu, log_std = self._pi(self._cat(state, t)).chunk(2, dim=-1)
        log_std = c.log_std_min + 0.5 * (c.log_std_max - c.log_std_min) * (torch.tanh(log_std) + 1)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        if self._action_masks is None:
            pre = mu + eps * log_std.exp()
            log_prob = (-0.5 * eps.pow(2) - log_std - 0.9189385175704956).sum(-1)
            action = torch.tanh(pre)
            log_prob = log_prob - torch.log(F.relu(1 - action.pow(2)) + 1e-6).sum(-1)
            return torch.tanh(mu), action, log_prob
        mask = self._action_masks[t].to(mu.dtype)
        mu, log_std, eps = mu * mask, log_std * mask, eps * mask
        pre = mu + eps * log_std.exp()
        log_prob = ((-0.5 * eps.pow(2) - log_std - 0.9189385175704956) * mask).sum(-1)
        action = torch.tanh(pre)
        log_prob = log_prob - (torch.log(F.relu(1 - action.pow(2)) + 1e-6) * mask).sum(-1)
        return torch.tanh(mu), action, log_prob

    def policy(self, state: torch.Tensor, generator: torch.Generator | None = None,  # type: ignore[override]
               task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """A sample ``[..., A]`` in ``[-1, 1]`` from the policy prior (the planner's proposals)."""
        return self.pi(state, generator, task)[1]

    def policy_mean(self, state: torch.Tensor, task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """The policy prior's mean action ``tanh μ(z)`` ``[..., A]`` (masked: a padded dim is exactly 0), as
        :meth:`pi`'s first output but drawing no noise (no generator, global or given, is advanced)."""
        t = self._task(task)
        mu = self._pi(self._cat(state, t)).chunk(2, dim=-1)[0]
        if self._action_masks is not None:
            mu = mu * self._action_masks[t].to(mu.dtype)
        return torch.tanh(mu)

    def value(self, state: torch.Tensor, task: int | str | torch.Tensor | None = None  # type: ignore[override]
              ) -> torch.Tensor:
        """``V(z) = mean_q Q_q(z, tanh μ(z))`` ``[...]`` over the first ``value_heads`` heads: the bootstrap."""
        t = self._task(task)
        return self.q_values(state, self.policy_mean(state, t), heads=self.config.value_heads, task=t).mean(0)

    def termination_logits(self, state: torch.Tensor, task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        """``z [..., L]`` -> the logit ``[...]`` that ``z`` is terminal (``episodic`` models only)."""
        if self._termination is None:
            raise ValueError("termination_logits: this model is not episodic (config.episodic=False)")
        return self._termination(self._cat(state, self._task(task))).squeeze(-1)

    def _terminated(self, state: torch.Tensor, task: int | str | torch.Tensor | None = None) -> torch.Tensor:
        return (self.termination_logits(state, task) > 0).to(state.dtype)

    # ------------------------------------------------------------------------------------ training helpers
    def model_parameters(self) -> list[nn.Parameter]:
        """Everything the model loss trains except the encoder: dynamics, reward, Qs, termination, task embedding."""
        mods = [self._dynamics, self._reward, self._Qs] + ([self._termination] if self._termination is not None else [])
        if self._task_emb is not None:
            mods.append(self._task_emb)
        return [p for m in mods for p in m.parameters()]

    def encoder_parameters(self) -> list[nn.Parameter]:
        return list(self._encoder.parameters())

    def policy_parameters(self) -> list[nn.Parameter]:
        return list(self._pi.parameters())

    @torch.no_grad()
    def update_targets(self, tau: float) -> None:
        """EMA ``θ' <- (1 − τ)·θ' + τ·θ`` of the target Q heads."""
        torch._foreach_lerp_(list(self._target_Qs.params), list(self._Qs.params), tau)

    def num_parameters(self, *, trainable_only: bool = True) -> int:
        """Parameters of the model (the EMA targets excluded by default)."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)

    def extra_repr(self) -> str:
        tasks = f", tasks={self.num_tasks}" if self.config.multitask else ""
        return f"params={self.num_parameters():,}, latent={self.config.latent_dim}, num_q={self.config.num_q}{tasks}"


class TDMPC2TaskModel(WorldModel):
    """One task of a multi-task :class:`TDMPC2Model` (:meth:`TDMPC2Model.for_task`): the protocol over plain
    latents ``z [..., L]``, every head given the task's embedding, and ``action_mask(z) -> [..., A]`` (1: the task's
    own dims, 0: its padding, which planners hold at zero) where the model has a mask and ``plan_mask`` is set.

    It owns no parameters: it is a view of ``model`` (training the model changes it)."""

    def __init__(self, model: TDMPC2Model, task: int, *, plan_mask: bool = True) -> None:
        super().__init__()
        self.model = model
        self.task = model.task_index(task)
        self.name = model.config.tasks[self.task]
        self.config = model.config
        self.two_hot = model.two_hot
        self.terminated = self._terminated if model.config.episodic else None
        self.action_mask = self._action_mask if plan_mask and model._action_masks is not None else None

    @property
    def device(self) -> torch.device:
        return self.model.device

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs [..., O]`` (zero-padded to the model's ``O``) -> ``z [..., L]``."""
        return self.model.encode(obs, self.task)

    def step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return self.model.step(state, action, self.task)

    def reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        return self.model.reward(state, action, next_state, self.task)

    def value(self, state: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        return self.model.value(state, self.task)

    def policy(self, state: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:  # type: ignore[override]
        return self.model.policy(state, generator, self.task)

    def pi(self, state: torch.Tensor, generator: torch.Generator | None = None
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.model.pi(state, generator, self.task)

    def policy_mean(self, state: torch.Tensor) -> torch.Tensor:
        return self.model.policy_mean(state, self.task)

    def q_values(self, state: torch.Tensor, action: torch.Tensor, **kwargs: Any) -> torch.Tensor:
        return self.model.q_values(state, action, task=self.task, **kwargs)

    def _terminated(self, state: torch.Tensor) -> torch.Tensor:
        return self.model._terminated(state, self.task)

    def _action_mask(self, state: torch.Tensor) -> torch.Tensor:
        mask = self.model.task_action_mask(self.task)
        assert mask is not None
        return mask.expand(*state.shape[:-1], mask.shape[-1])

    def extra_repr(self) -> str:
        return f"task={self.task} ({self.name!r}) of {self.model.num_tasks}"
