"""MuZero's three networks (Schrittwieser et al. 2020) and the categorical value/reward heads.

- representation ``h``: observation ``[B, *obs_shape]`` -> latent ``[B, *latent_shape]``
- dynamics ``g``: (latent, action ``[B]``) -> (next latent, reward logits ``[B, 2S+1]``)
- prediction ``f``: latent -> (policy logits ``[B, A]``, value logits ``[B, 2S+1]``)

Vector observations use MLPs (latent ``[B, D]``); board observations ``[C, H, W]`` use a small
residual conv net (latent ``[B, C', H, W]``, the action given to the dynamics as a one-hot plane when
``A == H * W``, else as ``A`` constant planes). Latents are min-max normalised to [0, 1] per sample,
as in MuZero, so that the dynamics sees inputs of one scale however deep the unroll.

Reward and value are categorical over the integers ``-S..S`` of the transformed scale
``h(x) = sign(x)(sqrt(|x| + 1) - 1) + eps·x`` (:func:`h_transform`, inverse :func:`h_inverse`);
a scalar becomes a two-hot target (:func:`scalar_to_support`) and logits a scalar through the
expectation and ``h^-1`` (:func:`support_to_scalar`).

:meth:`MuZeroNet.root` and :meth:`MuZeroNet.recurrent` are the two functions
:mod:`recede.planners.mcts` searches with.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

__all__ = ["MuZeroNet", "MuZeroNetConfig", "h_transform", "h_inverse", "scalar_to_support", "support_to_scalar",
           "scale_gradient"]

EPS = 1e-3


def h_transform(x: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """MuZero's invertible value transform ``sign(x)(sqrt(|x| + 1) - 1) + eps·x`` (elementwise)."""
    return torch.sign(x) * (torch.sqrt(torch.abs(x) + 1.0) - 1.0) + eps * x


def h_inverse(y: torch.Tensor, eps: float = EPS) -> torch.Tensor:
    """The exact inverse of :func:`h_transform` (elementwise)."""
    a = torch.abs(y)
    return torch.sign(y) * (((torch.sqrt(1.0 + 4.0 * eps * (a + 1.0 + eps)) - 1.0) / (2.0 * eps)) ** 2 - 1.0)


def scalar_to_support(x: torch.Tensor, support_size: int) -> torch.Tensor:
    """Two-hot target ``[..., 2S+1]`` of scalars ``x [...]`` on the support ``-S..S`` of ``h(x)``.

    The transformed value is clipped to ``[-S, S]``; its probability mass is split between the two
    neighbouring integers so that the expectation is exactly ``h(x)`` (inside the support).
    """
    y = h_transform(x).clamp(-support_size, support_size)
    low = torch.floor(y)
    p_high = y - low
    idx = (low + support_size).long()
    out = torch.zeros(*x.shape, 2 * support_size + 1, dtype=x.dtype, device=x.device)
    out.scatter_(-1, idx.unsqueeze(-1), (1.0 - p_high).unsqueeze(-1))
    high_idx = (idx + 1).clamp(max=2 * support_size)
    out.scatter_add_(-1, high_idx.unsqueeze(-1), (p_high * (idx < 2 * support_size)).unsqueeze(-1))
    return out


def support_to_scalar(logits: torch.Tensor, support_size: int) -> torch.Tensor:
    """Scalars ``[...]`` from logits ``[..., 2S+1]``: ``h^-1`` of the expected support value."""
    support = torch.arange(-support_size, support_size + 1, dtype=logits.dtype, device=logits.device)
    return h_inverse((torch.softmax(logits, dim=-1) * support).sum(-1))


class _ScaleGradient(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor, scale: float) -> torch.Tensor:
        ctx.scale = scale
        return x.view_as(x)

    @staticmethod
    def backward(ctx: Any, g: torch.Tensor) -> tuple[torch.Tensor, None]:
        return g * ctx.scale, None


def scale_gradient(x: torch.Tensor, scale: float) -> torch.Tensor:
    """Identity forward; the gradient is multiplied by ``scale`` (MuZero halves it into the dynamics)."""
    return _ScaleGradient.apply(x, scale)


@dataclass(frozen=True)
class MuZeroNetConfig:
    """Sizes of the three networks.

    Attributes:
        obs_shape: one observation's shape: ``(D,)`` for MLPs, ``(C, H, W)`` for the conv net.
        num_actions: ``A``, discrete actions.
        kind: ``"mlp"`` or ``"conv"`` (``"auto"``: conv for 3-D observations).
        latent: MLP latent size ``D``, or the conv net's channels.
        hidden: MLP hidden width (and the conv heads' hidden width).
        blocks: residual blocks of the conv net per network (MLPs: hidden layers).
        support_size: ``S``: reward and value logits cover ``-S..S`` of ``h(x)``.
    """

    obs_shape: tuple[int, ...]
    num_actions: int
    kind: str = "auto"
    latent: int = 64
    hidden: int = 128
    blocks: int = 1
    support_size: int = 10

    def resolved_kind(self) -> str:
        if self.kind == "auto":
            return "conv" if len(self.obs_shape) == 3 else "mlp"
        return self.kind

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["obs_shape"] = list(self.obs_shape)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MuZeroNetConfig:
        return cls(**{**d, "obs_shape": tuple(d["obs_shape"])})


def _normalise(s: torch.Tensor) -> torch.Tensor:
    flat = s.flatten(1)
    lo, hi = flat.min(1, keepdim=True).values, flat.max(1, keepdim=True).values
    return ((flat - lo) / (hi - lo).clamp_min(1e-5)).view_as(s)


def _mlp(sizes: list[int], out_act: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2 or out_act:
            layers += [nn.LayerNorm(sizes[i + 1]), nn.ELU()]
    return nn.Sequential(*layers)


class _Res(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        # no batch norm: the same network runs on single roots in the search and on batches in training
        self.c1 = nn.Conv2d(c, c, 3, padding=1)
        self.c2 = nn.Conv2d(c, c, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.relu(x + self.c2(F.relu(self.c1(x))))


class _ConvTrunk(nn.Module):
    def __init__(self, cin: int, c: int, blocks: int) -> None:
        super().__init__()
        self.stem = nn.Sequential(nn.Conv2d(cin, c, 3, padding=1), nn.ReLU())
        self.blocks = nn.Sequential(*[_Res(c) for _ in range(blocks)])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(self.stem(x))


class MuZeroNet(nn.Module):
    """Representation, dynamics and prediction networks with categorical reward and value.

    Args:
        config: a :class:`MuZeroNetConfig`.
        discount: the discount the search's ``recurrent`` reports on every edge (a learned model
            does not predict termination; absorbing states learn value and reward 0).
    """

    def __init__(self, config: MuZeroNetConfig, *, discount: float = 0.997) -> None:
        super().__init__()
        self.config = config
        self.discount = float(discount)
        A, S = config.num_actions, config.support_size
        self.num_actions, self.support_size = A, S
        n_sup = 2 * S + 1
        self.kind = config.resolved_kind()
        if self.kind == "mlp":
            if len(config.obs_shape) != 1:
                raise ValueError(f"kind 'mlp' needs vector observations (D,), got obs_shape {config.obs_shape}")
            D, Hd, L = config.latent, config.hidden, max(config.blocks, 1)
            self.repr_net = _mlp([config.obs_shape[0]] + [Hd] * L + [D])
            self.dyn_net = _mlp([D + A] + [Hd] * L + [D])
            self.reward_net = _mlp([D, Hd, n_sup])
            self.policy_net = _mlp([D] + [Hd] * L + [A])
            self.value_net = _mlp([D] + [Hd] * L + [n_sup])
        elif self.kind == "conv":
            if len(config.obs_shape) != 3:
                raise ValueError(f"kind 'conv' needs board observations (C, H, W), got obs_shape {config.obs_shape}")
            cin, H, W = config.obs_shape
            c = config.latent
            self._hw = (H, W)
            self._action_planes = 1 if A == H * W else A
            self.repr_net = _ConvTrunk(cin, c, config.blocks)
            self.dyn_net = _ConvTrunk(c + self._action_planes, c, config.blocks)
            flat = c * H * W
            self.reward_net = nn.Sequential(nn.Flatten(), _mlp([flat, config.hidden, n_sup]))
            self.policy_net = nn.Sequential(nn.Flatten(), _mlp([flat, config.hidden, A]))
            self.value_net = nn.Sequential(nn.Flatten(), _mlp([flat, config.hidden, n_sup]))
        else:
            raise ValueError(f"kind must be 'auto', 'mlp' or 'conv', got {config.kind!r}")
        # start from zero reward/value and a uniform policy: the first searches are unbiased
        for head in (self.reward_net, self.policy_net, self.value_net):
            last = [m for m in head.modules() if isinstance(m, nn.Linear)][-1]
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)

    # --------------------------------------------------------------------------------- networks
    def represent(self, obs: torch.Tensor) -> torch.Tensor:
        """``obs [B, *obs_shape]`` -> latent ``[B, *latent_shape]`` (normalised to [0, 1])."""
        if tuple(obs.shape[1:]) != tuple(self.config.obs_shape):
            raise ValueError(f"obs must have shape [B, {', '.join(map(str, self.config.obs_shape))}], "
                             f"got {tuple(obs.shape)}")
        return _normalise(self.repr_net(obs.float()))

    def dynamics(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(state [B, ...], action [B] int)`` -> ``(next state [B, ...], reward logits [B, 2S+1])``."""
        A = self.num_actions
        onehot = F.one_hot(action.long(), A).to(state.dtype)
        if self.kind == "mlp":
            x = torch.cat([state, onehot], dim=-1)
        else:
            B = state.shape[0]
            H, W = self._hw
            if self._action_planes == 1:
                plane = onehot.view(B, 1, H, W)
            else:
                plane = onehot.view(B, A, 1, 1).expand(B, A, H, W)
            x = torch.cat([state, plane], dim=1)
        nxt = _normalise(self.dyn_net(x))
        return nxt, self.reward_net(nxt)

    def predict(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """latent ``[B, ...]`` -> ``(policy logits [B, A], value logits [B, 2S+1])``."""
        return self.policy_net(state), self.value_net(state)

    # --------------------------------------------------------------------------------- search
    @torch.no_grad()
    def root(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The search's root: ``obs [B, ...]`` -> ``(prior_logits [B, A], value [B], state)``."""
        s = self.represent(obs)
        logits, v = self.predict(s)
        return logits, support_to_scalar(v, self.support_size), s

    @torch.no_grad()
    def recurrent(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The search's ``recurrent``: ``(reward [B], discount [B], prior_logits [B, A], value [B], next)``."""
        nxt, r = self.dynamics(state, action)
        logits, v = self.predict(nxt)
        B = state.shape[0]
        disc = torch.full((B,), self.discount, dtype=torch.float32)
        return (support_to_scalar(r, self.support_size), disc, logits,
                support_to_scalar(v, self.support_size), nxt)
