"""An amortised policy on a trained RSSM, Dreamer's way (Hafner et al. 2020): the answer to planning at every step.

:class:`LatentActorCritic` learns an actor ``π(a | s)`` and a value ``V(s)`` on the RSSM's latent features
``[h, z]`` purely in imagination: from posterior states of replayed sequences it rolls the RSSM's prior forward
``horizon`` steps with the actor's (reparameterised) actions, computes λ-returns from the predicted rewards
and the value, and

- moves the actor to maximise the λ-returns by backpropagating them through the frozen model (dynamics and
  reward head are differentiable, the prior's samples reparameterised);
- regresses the value on the λ-returns (stop-gradient targets).

The model is not changed. Acting is one forward pass of the actor on the filtered posterior, with no search.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from recede._tree import tree_map
from recede.models._rssm import RSSM, RSSMState

__all__ = ["LatentActorCritic", "lambda_returns", "posterior_starts"]


@torch.no_grad()
def posterior_starts(model: RSSM, obs: Any, actions: Any) -> RSSMState:
    """Every posterior state of replayed chunks, flattened to leading ``[M = B (T + 1)]``: the start states of
    imagination. ``obs [B, T+1, 3, S, S]`` uint8, ``actions [B, T, A]`` as ``ReplayBuffer.sample_sequences``
    lays them out (``actions[:, t]`` follows ``obs[:, t]``)."""
    obs, actions = torch.as_tensor(obs), torch.as_tensor(actions, dtype=torch.float32)
    padded = torch.cat([actions.new_zeros(actions.shape[0], 1, actions.shape[-1]), actions], dim=1)
    post, _ = model.observe_sequence(obs, padded)
    return RSSMState(*(x.reshape(-1, x.shape[-1]) for x in post))


def lambda_returns(rewards: torch.Tensor, values: torch.Tensor, *, discount: float, lam: float) -> torch.Tensor:
    """TD(λ) returns ``[H, M]`` of imagined ``rewards [H, M]`` (``rewards[t]`` arrives with state ``t + 1``) and
    ``values [H + 1, M]`` of states ``0..H``: ``G_t = r_t + γ((1 − λ) V_{t+1} + λ G_{t+1})``, ``G_H = V_H``."""
    if values.shape[0] != rewards.shape[0] + 1:
        raise ValueError(f"values must have H+1 = {rewards.shape[0] + 1} rows, got {values.shape[0]}")
    out, nxt = [], values[-1]
    for t in reversed(range(rewards.shape[0])):
        nxt = rewards[t] + discount * ((1 - lam) * values[t + 1] + lam * nxt)
        out.append(nxt)
    return torch.stack(out[::-1])


def _mlp(inp: int, hidden: int, layers: int, out: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    for _ in range(layers):
        mods += [nn.Linear(inp, hidden), nn.ELU()]
        inp = hidden
    return nn.Sequential(*mods, nn.Linear(inp, out))


class LatentActorCritic(nn.Module):
    """Dreamer's actor and value on a trained :class:`~recede.models.RSSM`, learned in imagination.

    The actor is a tanh-squashed Gaussian over ``[-1, 1]^A`` mapped onto the action bounds (mean
    ``5 tanh(μ / 5)``, std ``softplus(σ + softplus⁻¹(init_std)) + min_std``, as Dreamer); acting takes its mode
    ``tanh(mean)``.

    Args:
        model: the trained RSSM (kept frozen: only the actor and value are trained).
        action_low, action_high: the action bounds, ``[A]`` each.
        hidden, layers: width and depth of both networks (Dreamer: 400 x 3; the RSSM's 200 x 2 by default).
        horizon: imagined steps per update (Dreamer: 15).
        discount, lam: ``γ`` and ``λ`` of the λ-returns (Dreamer: 0.99, 0.95).
        actor_lr, value_lr: Adam's learning rates (Dreamer: 8e-5 each).
        grad_clip_norm: both networks' gradient norms are clipped to this (Dreamer: 100).
        seed: seeds the initialisation and the imagination noise.
    """

    def __init__(self, model: RSSM, action_low: Any, action_high: Any, *, hidden: int = 200, layers: int = 2,
                 horizon: int = 15, discount: float = 0.99, lam: float = 0.95, actor_lr: float = 8e-5,
                 value_lr: float = 8e-5, grad_clip_norm: float = 100.0, init_std: float = 5.0, min_std: float = 1e-4,
                 seed: int = 0) -> None:
        super().__init__()
        if not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        for name, v in (("discount", discount), ("lam", lam)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v!r}")
        self.model = model
        c = model.config
        low = torch.as_tensor(np.asarray(action_low, np.float32).reshape(-1))
        high = torch.as_tensor(np.asarray(action_high, np.float32).reshape(-1))
        if low.numel() != c.action_dim or high.numel() != c.action_dim or not bool((high > low).all()):
            raise ValueError(f"action_low/action_high must be [A={c.action_dim}] with high > low, got "
                             f"{low.tolist()}, {high.tolist()}")
        self.register_buffer("_centre", (high + low) / 2)
        self.register_buffer("_half", (high - low) / 2)
        self.horizon, self.discount, self.lam = horizon, float(discount), float(lam)
        self.grad_clip_norm, self.min_std = float(grad_clip_norm), float(min_std)
        self._raw_init_std = float(np.log(np.expm1(init_std)))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            feat = c.deter_dim + c.stoch_dim
            self.actor = _mlp(feat, hidden, layers, 2 * c.action_dim)
            self.value = _mlp(feat, hidden, layers, 1)
        self.to(model.device)
        self.actor_optim = torch.optim.Adam(self.actor.parameters(), lr=actor_lr)
        self.value_optim = torch.optim.Adam(self.value.parameters(), lr=value_lr)
        self._gen = torch.Generator(device=model.device).manual_seed(seed + 1)
        self.updates = 0

    def _dist(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = self.actor(features).chunk(2, dim=-1)
        return 5.0 * torch.tanh(mean / 5.0), F.softplus(raw + self._raw_init_std) + self.min_std

    def _scale(self, unit: torch.Tensor) -> torch.Tensor:
        return self._centre + self._half * unit

    def act(self, state: RSSMState) -> torch.Tensor:
        """The mode of the policy ``[..., A]`` (inside the bounds) at ``state`` (leading ``[...]``)."""
        with torch.no_grad():
            return self._scale(torch.tanh(self._dist(state.features)[0]))

    def sample(self, state: RSSMState) -> torch.Tensor:
        """A reparameterised sample ``[..., A]`` of the policy at ``state`` (gradients reach the actor)."""
        mean, std = self._dist(state.features)
        eps = torch.randn(mean.shape, generator=self._gen, device=mean.device)
        return self._scale(torch.tanh(mean + std * eps))

    def imagine(self, start: RSSMState) -> tuple[list[RSSMState], torch.Tensor]:
        """``horizon`` prior steps from ``start`` (leading ``[M]``) under sampled actions: the states ``0..H``
        and the rewards ``[H, M]`` (``rewards[t]`` with state ``t + 1``)."""
        states, rewards, s = [start], [], start
        for _ in range(self.horizon):
            a = self.sample(s)
            nxt = self.model.step(s, a, generator=self._gen)
            rewards.append(self.model.reward(s, a, nxt))
            states.append(nxt)
            s = nxt
        return states, torch.stack(rewards)

    def update(self, start: RSSMState) -> dict[str, float]:
        """One actor and one value step from the start states ``start`` (leading ``[M]``, detached)."""
        start = tree_map(lambda t: t.detach(), start)
        frozen = [p for p in self.model.parameters() if p.requires_grad]
        for p in frozen:
            p.requires_grad_(False)
        try:
            states, rewards = self.imagine(start)
        finally:
            for p in frozen:
                p.requires_grad_(True)
        features = torch.stack([s.features for s in states])  # [H+1, M, F]
        values = self.value(features).squeeze(-1)
        returns = lambda_returns(rewards, values, discount=self.discount, lam=self.lam)  # [H, M]
        weights = self.discount ** torch.arange(self.horizon, device=returns.device, dtype=returns.dtype)
        actor_loss = -(weights[:, None] * returns).mean()
        self.actor_optim.zero_grad(set_to_none=True)
        actor_loss.backward(inputs=list(self.actor.parameters()))
        actor_norm = nn.utils.clip_grad_norm_(self.actor.parameters(), self.grad_clip_norm)
        self.actor_optim.step()
        target = returns.detach()
        value_loss = 0.5 * (self.value(features[:-1].detach()).squeeze(-1) - target).pow(2).mul(weights[:, None]).mean()
        self.value_optim.zero_grad(set_to_none=True)
        value_loss.backward()
        nn.utils.clip_grad_norm_(self.value.parameters(), self.grad_clip_norm)
        self.value_optim.step()
        self.updates += 1
        out = {"actor_loss": float(actor_loss.detach()), "value_loss": float(value_loss.detach()),
               "imagined_return": float(returns[0].mean().detach()), "actor_grad_norm": float(actor_norm)}
        if not all(np.isfinite(v) for v in out.values()):
            raise FloatingPointError(f"LatentActorCritic update {self.updates}: non-finite {out}")
        return out
