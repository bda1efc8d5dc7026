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
from recede.models._tdmpc2_layers import QEnsemble, SimNorm, TwoHot, init_weights, mlp

__all__ = ["TDMPC2Model", "TDMPC2ModelConfig", "TDMPC2_SIZES"]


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

    def __post_init__(self) -> None:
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

    def replace(self, **changes: Any) -> TDMPC2ModelConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# Sizes: "small" (~1M parameters, sized for a CPU) and "default" (the paper's single-task 5M model).
TDMPC2_SIZES: dict[str, dict[str, Any]] = {
    "small": dict(latent_dim=128, enc_dim=256, enc_layers=2, mlp_dim=256, num_q=5),
    "default": dict(latent_dim=512, enc_dim=256, enc_layers=2, mlp_dim=512, num_q=5),
    "debug": dict(latent_dim=16, enc_dim=32, enc_layers=2, mlp_dim=32, num_q=2, num_bins=21),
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
            self._encoder = mlp(c.obs_dim, [c.enc_dim] * max(c.enc_layers - 1, 1), L, act=SimNorm(c.simnorm_dim))
            self._dynamics = mlp(L + A, [M, M], L, act=SimNorm(c.simnorm_dim))
            self._reward = mlp(L + A, [M, M], c.num_bins)
            self._pi = mlp(L, [M, M], 2 * A)
            self._termination = mlp(L, [M, M], 1) if c.episodic else None
            self.apply(init_weights)
            heads = [mlp(L + A, [M, M], c.num_bins, dropout=c.dropout) for _ in range(c.num_q)]
            for h in heads:
                h.apply(init_weights)
                nn.init.zeros_(h[-1].weight)  # TD-MPC2 starts reward and Q predictions at zero
            self._Qs = QEnsemble(heads)
            self._target_Qs = QEnsemble(heads)  # same start; then an EMA of the online heads
            self._target_Qs.requires_grad_(False)
            nn.init.zeros_(self._reward[-1].weight)
        self.two_hot = TwoHot(c.num_bins, c.vmin, c.vmax)
        self.terminated = self._terminated if c.episodic else None  # optional capability
        self.to(device)

    # ------------------------------------------------------------------------------------ protocol
    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs [..., O]`` -> latent ``z [..., L]`` (on the simplices of SimNorm)."""
        if obs.shape[-1] != self.config.obs_dim:
            raise ValueError(f"TDMPC2Model.encode: obs must end in O={self.config.obs_dim}, got {tuple(obs.shape)}")
        return self._encoder(obs.to(self.device, torch.float32))

    def step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``z [..., L]``, ``a [..., A]`` -> ``z' [..., L]``."""
        return self._dynamics(torch.cat([state, action], dim=-1))

    def reward_logits(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``z, a`` -> reward logits ``[..., bins]``."""
        return self._reward(torch.cat([state, action], dim=-1))

    def reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """The predicted reward ``[...]`` of ``z --a-->`` (``next_state`` is not needed)."""
        return self.two_hot.value(self.reward_logits(state, action))

    def q_logits(self, state: torch.Tensor, action: torch.Tensor, *, target: bool = False,
                 heads: int | torch.Tensor | None = None) -> torch.Tensor:
        """Every Q head's logits ``[Q, ..., bins]`` (``target``: the EMA target heads; ``heads=k``: the first k;
        ``heads=idx`` a LongTensor: those heads)."""
        ensemble = self._target_Qs if target else self._Qs
        return ensemble(torch.cat([state, action], dim=-1), heads)

    def q_values(self, state: torch.Tensor, action: torch.Tensor, *, target: bool = False,
                 heads: int | torch.Tensor | None = None) -> torch.Tensor:
        """Every Q head's decoded value ``[Q, ...]``."""
        return self.two_hot.value(self.q_logits(state, action, target=target, heads=heads))

    def pi(self, state: torch.Tensor, generator: torch.Generator | None = None
           ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The tanh-Gaussian policy: ``(tanh μ [..., A], sample [..., A], log-prob of the sample [...])``.

        The sample is reparameterised (gradients flow to the policy through it).
        """
        c = self.config
        mu, log_std = self._pi(state).chunk(2, dim=-1)
        log_std = c.log_std_min + 0.5 * (c.log_std_max - c.log_std_min) * (torch.tanh(log_std) + 1)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        pre = mu + eps * log_std.exp()
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.9189385175704956).sum(-1)
        action = torch.tanh(pre)
        log_prob = log_prob - torch.log(F.relu(1 - action.pow(2)) + 1e-6).sum(-1)
        return torch.tanh(mu), action, log_prob

    def policy(self, state: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:  # type: ignore[override]
        """A sample ``[..., A]`` in ``[-1, 1]`` from the policy prior (the planner's proposals)."""
        return self.pi(state, generator)[1]

    def value(self, state: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        """``V(z) = mean_q Q_q(z, tanh μ(z))`` ``[...]`` over the first ``value_heads`` heads: the bootstrap."""
        mean_action = torch.tanh(self._pi(state).chunk(2, dim=-1)[0])
        return self.q_values(state, mean_action, heads=self.config.value_heads).mean(0)

    def termination_logits(self, state: torch.Tensor) -> torch.Tensor:
        """``z [..., L]`` -> the logit ``[...]`` that ``z`` is terminal (``episodic`` models only)."""
        if self._termination is None:
            raise ValueError("termination_logits: this model is not episodic (config.episodic=False)")
        return self._termination(state).squeeze(-1)

    def _terminated(self, state: torch.Tensor) -> torch.Tensor:
        return (self.termination_logits(state) > 0).to(state.dtype)

    # ------------------------------------------------------------------------------------ training helpers
    def model_parameters(self) -> list[nn.Parameter]:
        """Everything the model loss trains except the encoder: dynamics, reward, Qs, termination."""
        mods = [self._dynamics, self._reward, self._Qs] + ([self._termination] if self._termination is not None else [])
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
        return f"params={self.num_parameters():,}, latent={self.config.latent_dim}, num_q={self.config.num_q}"
