"""PlaNet's recurrent state-space model (Hafner et al. 2019) behind the :class:`~recede.models.WorldModel` protocol.

The latent state ``s_t = (h_t, z_t)`` has a deterministic part ``h [..., D]`` (a GRU) and a stochastic
part ``z [..., Z]`` (a diagonal Gaussian, ``std = softplus(.) + min_std``)::

    transition  h_t = GRU(h_{t-1}, elu(W [z_{t-1}, a_{t-1}]))
    prior       p(z_t | h_t)          elu(dense(h_t))           -> mean, std
    posterior   q(z_t | h_t, e_t)     elu(dense([h_t, e_t]))    -> mean, std;  e_t = encoder(frame_t)
    reward      r_t ~ N(mlp([h_t, z_t]), 1)      (r_t is the reward that arrives with frame t)
    frame       o_t ~ N(decoder([h_t, z_t]), 1)  (preprocessed pixels, see :func:`~recede.models.preprocess`)

Planning uses only the prior (:meth:`RSSM.step`) and the reward head; frames are read once per control
step (:meth:`RSSM.encode` / :meth:`RSSM.observe`) and never decoded during the search.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

from recede._shapes import check_positive, check_rank
from recede.models._conv import IMAGE_SIZES, ConvDecoder, ConvEncoder, preprocess
from recede.models._noise import SeededNoise
from recede.models._protocol import WorldModel

__all__ = ["RSSM", "RSSMConfig", "RSSMState", "RSSMLoss", "RSSM_SIZES", "gaussian_kl", "rssm_optimizer"]

_LOG_2PI = math.log(2 * math.pi)


@dataclass(frozen=True)
class RSSMConfig:
    """The architecture of an :class:`RSSM` (defaults: PlaNet's).

    Attributes:
        action_dim: ``A``.
        image_size: ``S``, frames are ``[3, S, S]``: 64 (PlaNet's networks), 32 (the CPU pair) or 16 (tests);
            see :mod:`recede.models._conv` for the layers.
        depth: channel multiplier of the convolutions (PlaNet: 32, i.e. 32, 64, 128, 256 channels).
        deter_dim: ``D``, units of the GRU (the deterministic state ``h``).
        stoch_dim: ``Z``, dimensions of the stochastic state ``z``.
        hidden_dim: width of the layer before the GRU and of the prior's and posterior's hidden layers.
        reward_dim: width of the reward head's hidden layers.
        reward_layers: hidden layers of the reward head.
        min_std: lower bound added to the softplus standard deviations of prior and posterior.
        bits: bit depth frames are quantised to by :func:`~recede.models.preprocess`.
    """

    action_dim: int
    image_size: int = 64
    depth: int = 32
    deter_dim: int = 200
    stoch_dim: int = 30
    hidden_dim: int = 200
    reward_dim: int = 200
    reward_layers: int = 2
    min_std: float = 0.1
    bits: int = 5

    def __post_init__(self) -> None:
        for name in ("action_dim", "depth", "deter_dim", "stoch_dim", "hidden_dim", "reward_dim", "reward_layers"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"RSSMConfig.{name} must be an int >= 1, got {v!r}")
        if self.image_size not in IMAGE_SIZES:
            raise ValueError(f"RSSMConfig.image_size must be one of {IMAGE_SIZES}, got {self.image_size!r}")
        if not (isinstance(self.min_std, (int, float)) and self.min_std > 0):
            raise ValueError(f"RSSMConfig.min_std must be > 0, got {self.min_std!r}")
        if not isinstance(self.bits, int) or not 1 <= self.bits <= 8:
            raise ValueError(f"RSSMConfig.bits must be an int in [1, 8], got {self.bits!r}")

    def replace(self, **changes: Any) -> RSSMConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# "paper": PlaNet's networks on 64 x 64 frames; "medium": PlaNet's 64 x 64 frames through half its channels (a
# 1-pixel pole at 32 x 32 is aliased; 4x the convolution work of "small"); "small": the CPU pair on 32 x 32 with
# PlaNet's latent sizes; "debug": 16 x 16 frames and narrow layers, for tests.
RSSM_SIZES: dict[str, dict[str, Any]] = {
    "paper": dict(image_size=64, depth=32),
    "medium": dict(image_size=64, depth=16),
    "small": dict(image_size=32, depth=16),
    "debug": dict(image_size=16, depth=8, deter_dim=32, stoch_dim=8, hidden_dim=32, reward_dim=32),
}


class RSSMState(NamedTuple):
    """A latent state, every leaf with the same leading batch dims ``[...]`` (a pytree, as tuples are).

    Attributes:
        h: ``[..., D]`` the deterministic (GRU) state.
        z: ``[..., Z]`` the stochastic state (a sample of the distribution below, or its mean).
        mean: ``[..., Z]`` mean of the distribution ``z`` came from (the prior after ``step``, the posterior
            after ``encode``/``observe``).
        std: ``[..., Z]`` its standard deviation.
    """

    h: torch.Tensor
    z: torch.Tensor
    mean: torch.Tensor
    std: torch.Tensor

    @property
    def features(self) -> torch.Tensor:
        """``[..., D + Z]`` what the reward head and the decoder read."""
        return torch.cat([self.h, self.z], dim=-1)


@dataclass(frozen=True)
class RSSMLoss:
    """The terms of :meth:`RSSM.loss` (scalars; log-likelihoods are per step, higher is better).

    Attributes:
        total: ``−image − reward_scale·reward + kl_scale·kl``: what to minimise.
        image: frame log-likelihood, summed over pixels, mean over ``B`` and the ``T + 1`` frames.
        reward: reward log-likelihood, mean over ``B, T``.
        kl: the KL term of ``total`` (before ``kl_scale``): the mean over steps of ``max(KL, free_nats)``,
            averaged over the overshooting distances ``1..D`` when overshooting is on.
        kl_raw: the one-step ``KL(posterior ‖ prior)`` without free nats, mean over ``B, T + 1``.
        posterior: the posterior states ``[B, T + 1]`` (for pictures: ``model.decode(loss.posterior)``).
    """

    total: torch.Tensor
    image: torch.Tensor
    reward: torch.Tensor
    kl: torch.Tensor
    kl_raw: torch.Tensor
    posterior: RSSMState


def gaussian_kl(mean_q: torch.Tensor, std_q: torch.Tensor, mean_p: torch.Tensor, std_p: torch.Tensor) -> torch.Tensor:
    """``KL(N(mean_q, std_q²) ‖ N(mean_p, std_p²))`` of diagonal Gaussians ``[..., Z]``, summed over ``Z``."""
    var_ratio = (std_q / std_p).pow(2)
    mahalanobis = ((mean_q - mean_p) / std_p).pow(2)
    return 0.5 * (var_ratio + mahalanobis - 1.0 - var_ratio.log()).sum(-1)


def rssm_optimizer(model: nn.Module, *, lr: float = 1e-3, eps: float = 1e-4) -> torch.optim.Adam:
    """PlaNet's optimiser: Adam (``lr`` 1e-3, ``eps`` 1e-4). The recipe clips the gradient norm at 1000."""
    return torch.optim.Adam(model.parameters(), lr=lr, eps=eps)


def _flat(x: torch.Tensor) -> torch.Tensor:
    return x.reshape(-1, x.shape[-1])


def _stack(rows: list[tuple[torch.Tensor, ...]]) -> RSSMState:
    """Per-step ``(h, z, mean, std)`` rows ``[B, ...]`` -> one state ``[B, T, ...]``."""
    return RSSMState(*(torch.stack(x, dim=1) for x in zip(*rows, strict=True)))


class RSSM(SeededNoise, WorldModel):
    """PlaNet's recurrent state-space model over frames ``[..., 3, S, S]`` (uint8, or floats already preprocessed).

    Every protocol method takes arbitrary leading batch dims (``[B]`` from the controller, ``[B, N, P]`` in
    imagination) and returns an :class:`RSSMState` with the same leading dims.

    Args:
        config: an :class:`RSSMConfig`.
        sample_prior: :meth:`step` draws ``z`` from the prior (reparameterised, so gradients reach the
            actions), as PlaNet's planner does; ``False`` takes the prior's mean (deterministic imagination).
        sample_posterior: :meth:`encode` and :meth:`observe` draw ``z`` from the posterior (PlaNet); ``False``
            takes its mean. Training (:meth:`observe_sequence`, :meth:`loss`) always samples.
        seed: seeds the parameter initialisation and the generator of the model's noise.
        device: where the parameters live.
    """

    def __init__(self, config: RSSMConfig, *, sample_prior: bool = True, sample_posterior: bool = True,
                 seed: int = 0, device: torch.device | str = "cpu") -> None:
        super().__init__()
        c = self.config = config
        self.sample_prior, self.sample_posterior = bool(sample_prior), bool(sample_posterior)
        self.seed = int(seed)
        D, Z, H, A = c.deter_dim, c.stoch_dim, c.hidden_dim, c.action_dim
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.encoder = ConvEncoder(c.image_size, c.depth)
            # dense([z, a]) and dense([h, e]) are split by input so that the action's and the embedding's
            # share can be computed for a whole sequence at once
            self._in_z = nn.Linear(Z, H)
            self._in_a = nn.Linear(A, H, bias=False)
            self._gru = nn.GRUCell(H, D)
            self._prior_hidden = nn.Linear(D, H)
            self._prior_out = nn.Linear(H, 2 * Z)
            self._post_h = nn.Linear(D, H)
            self._post_e = nn.Linear(self.encoder.out_dim, H, bias=False)
            self._post_out = nn.Linear(H, 2 * Z)
            layers: list[nn.Module] = []
            width = D + Z
            for _ in range(c.reward_layers):
                layers += [nn.Linear(width, c.reward_dim), nn.ELU()]
                width = c.reward_dim
            self._reward = nn.Sequential(*layers, nn.Linear(width, 1))
            self.decoder = ConvDecoder(D + Z, c.image_size, c.depth)
        self._init_noise()
        self.to(device)

    # ------------------------------------------------------------------------------------ noise
    @property
    def device(self) -> torch.device:
        return self._in_z.weight.device

    def _draw(self, mean: torch.Tensor, std: torch.Tensor, sample: bool,
              generator: torch.Generator | None) -> torch.Tensor:
        if not sample:
            return mean
        gen = generator if generator is not None else self.generator(mean.device)
        return mean + std * torch.randn(mean.shape, generator=gen, device=mean.device, dtype=mean.dtype)

    # ------------------------------------------------------------------------------------ cells ([M, ...] rows)
    def _gaussian(self, out: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, raw = out.chunk(2, dim=-1)
        return mean, F.softplus(raw) + self.config.min_std

    def _transition(self, h: torch.Tensor, z: torch.Tensor, a_proj: torch.Tensor) -> torch.Tensor:
        """``h_{t-1}, z_{t-1}`` and ``a_proj = W_a a_{t-1}`` -> ``h_t``."""
        return self._gru(F.elu(self._in_z(z) + a_proj), h)

    def _prior(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self._gaussian(self._prior_out(F.elu(self._prior_hidden(h))))

    def _posterior(self, h: torch.Tensor, e_proj: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``h_t`` and ``e_proj = W_e e_t`` -> the posterior's mean and std."""
        return self._gaussian(self._post_out(F.elu(self._post_h(h) + e_proj)))

    def _embed(self, frames: torch.Tensor) -> torch.Tensor:
        """Frames ``[..., 3, S, S]`` -> ``W_e e`` ``[..., H]`` (uint8 frames are preprocessed without noise)."""
        s = self.config.image_size
        x = preprocess(frames, self.config.bits) if frames.dtype == torch.uint8 else frames.to(torch.float32)
        e = self.encoder(x.to(self.device).reshape(-1, 3, s, s))
        return self._post_e(e).reshape(*frames.shape[:-3], -1)

    # ------------------------------------------------------------------------------------ checks
    def _check_frames(self, name: str, frames: Any) -> torch.Size:
        s = self.config.image_size
        if not isinstance(frames, torch.Tensor):
            raise TypeError(f"{name} must be a torch.Tensor of frames [..., 3, {s}, {s}], got {type(frames).__name__}")
        if frames.dim() < 3 or tuple(frames.shape[-3:]) != (3, s, s):
            raise ValueError(f"{name} must have shape [..., 3, {s}, {s}], got {tuple(frames.shape)}")
        return frames.shape[:-3]

    def _check_action(self, name: str, action: Any, lead: torch.Size) -> None:
        a = self.config.action_dim
        if not isinstance(action, torch.Tensor) or action.shape[:-1] != lead or action.shape[-1:] != (a,):
            got = tuple(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__
            raise ValueError(f"{name} must have shape [{', '.join(map(str, lead))}{', ' if lead else ''}{a}] "
                             f"(the state's leading dims, then A), got {got}")

    # ------------------------------------------------------------------------------------ protocol
    def initial_state(self, batch_shape: tuple[int, ...] | torch.Size, *, dtype: torch.dtype = torch.float32
                      ) -> RSSMState:
        """The state before the first frame: ``h = 0``, ``z = 0`` (with the unit Gaussian as its ``mean, std``)."""
        c, dev = self.config, self.device
        zeros = torch.zeros(*batch_shape, c.stoch_dim, device=dev, dtype=dtype)
        return RSSMState(torch.zeros(*batch_shape, c.deter_dim, device=dev, dtype=dtype), zeros, zeros,
                         torch.ones_like(zeros))

    def encode(self, obs: torch.Tensor) -> RSSMState:
        """Frames ``[..., 3, S, S]`` -> the posterior from the initial state and a zero action."""
        lead = self._check_frames("obs", obs)
        zero = torch.zeros(*lead, self.config.action_dim, device=self.device)
        return self._observe(self.initial_state(lead), zero, obs)

    def observe(self, state: RSSMState, action: torch.Tensor, obs: torch.Tensor) -> RSSMState:
        """The filter update: ``state`` (leading ``[...]``), the executed ``action [..., A]`` and the frame it
        led to, ``obs [..., 3, S, S]`` -> the posterior state."""
        lead = self._check_frames("obs", obs)
        if state.h.shape[:-1] != lead:
            raise ValueError(f"observe: state has leading dims {tuple(state.h.shape[:-1])} but obs has {tuple(lead)}")
        self._check_action("action", action, lead)
        return self._observe(state, action, obs)

    def _observe(self, state: RSSMState, action: torch.Tensor, obs: torch.Tensor) -> RSSMState:
        lead = obs.shape[:-3]
        action = action.to(self.device, self._in_a.weight.dtype)
        h = self._transition(_flat(state.h), _flat(state.z), self._in_a(_flat(action)))
        mean, std = self._posterior(h, _flat(self._embed(obs)))
        z = self._draw(mean, std, self.sample_posterior, None)
        return RSSMState(*(x.reshape(*lead, x.shape[-1]) for x in (h, z, mean, std)))

    def step(self, state: RSSMState, action: torch.Tensor, *, generator: torch.Generator | None = None) -> RSSMState:
        """The prior: ``state`` (leading ``[...]``), ``action [..., A]`` -> next state (sampled or the mean,
        per ``sample_prior``; ``generator`` overrides the model's own)."""
        lead = action.shape[:-1]
        if state.h.shape[:-1] != lead or action.shape[-1] != self.config.action_dim:
            self._check_action("action", action, state.h.shape[:-1])
        h = self._transition(_flat(state.h), _flat(state.z), self._in_a(_flat(action)))
        mean, std = self._prior(h)
        z = self._draw(mean, std, self.sample_prior, generator)
        return RSSMState(h.reshape(*lead, -1), z.reshape(*lead, -1), mean.reshape(*lead, -1), std.reshape(*lead, -1))

    def reward(self, state: RSSMState, action: torch.Tensor, next_state: RSSMState) -> torch.Tensor:
        """The reward ``[...]`` that arrives with ``next_state`` (PlaNet reads ``r_t`` off ``s_t``)."""
        return self._reward(next_state.features).squeeze(-1)

    def decode(self, state: RSSMState) -> torch.Tensor:
        """The frame mean ``[..., 3, S, S]`` of ``state``, in the preprocessed scale (``postprocess`` -> uint8)."""
        lead, s = state.h.shape[:-1], self.config.image_size
        return self.decoder(_flat(state.features)).reshape(*lead, 3, s, s)

    # ------------------------------------------------------------------------------------ training
    def observe_sequence(self, obs: torch.Tensor, actions: torch.Tensor, init_state: RSSMState | None = None, *,
                         generator: torch.Generator | None = None) -> tuple[RSSMState, RSSMState]:
        """Filter a batch of sequences: ``obs [B, T, 3, S, S]``, ``actions [B, T, A]`` -> ``(posterior, prior)``,
        each an :class:`RSSMState` with leading dims ``[B, T]``.

        ``actions[:, t]`` is the action that led INTO ``obs[:, t]`` (``a_{t-1}`` in PlaNet's notation)::

            init_state --actions[:,0]--> (obs[:,0]) --actions[:,1]--> (obs[:,1]) --> ...
                                          post[:,0]                    post[:,1]

        ``prior[:, t]`` is ``p(z_t | h_t)`` before ``obs[:, t]`` is seen, ``posterior[:, t]`` is
        ``q(z_t | h_t, e_t)``; both share ``h_t``. ``init_state`` (leading ``[B]``) defaults to
        :meth:`initial_state`, so ``encode(o)`` is ``observe_sequence(o[:, None], 0)``'s posterior and
        ``observe(s, a, o)`` its one-step form. ``z`` is sampled (reparameterised) in both.
        """
        check_rank("obs", obs, 5, "B, T, 3, S, S")
        self._check_frames("obs", obs)
        check_rank("actions", actions, 3, "B, T, A")
        b, t = obs.shape[:2]
        self._check_action("actions", actions, obs.shape[:2])
        state = self.initial_state((b,)) if init_state is None else init_state
        if state.h.shape[:-1] != (b,):
            raise ValueError(f"init_state must have leading dims [B={b}], got {tuple(state.h.shape[:-1])}")
        e_proj = self._embed(obs)  # every frame in one pass of the encoder
        a_proj = self._in_a(actions.to(self.device, self._in_a.weight.dtype))
        h, z = state.h, state.z
        post: list[tuple[torch.Tensor, ...]] = []
        prior: list[tuple[torch.Tensor, ...]] = []
        for i in range(t):
            h = self._transition(h, z, a_proj[:, i])
            p_mean, p_std = self._prior(h)
            q_mean, q_std = self._posterior(h, e_proj[:, i])
            z = self._draw(q_mean, q_std, True, generator)
            post.append((h, z, q_mean, q_std))
            prior.append((h, self._draw(p_mean, p_std, True, generator), p_mean, p_std))
        return _stack(post), _stack(prior)

    def loss(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor, *, free_nats: float = 3.0,
             kl_scale: float = 1.0, reward_scale: float = 1.0, overshooting: int = 0, noise: bool = True,
             generator: torch.Generator | None = None) -> RSSMLoss:
        """PlaNet's loss on episode chunks laid out as the replay stores them (``ReplayBuffer.sample_sequences``)::

            obs [B, T+1, 3, S, S]:  o_0      o_1      ...      o_T
            actions [B, T, A]:          a_0      a_1  ...  a_{T-1}      (actions[:, t] follows obs[:, t])
            rewards [B, T]:             r_0      r_1  ...  r_{T-1}      (rewards[:, t] lands with obs[:, t+1])

        ``o_0`` is filtered from the initial state with a zero action (as :meth:`encode` does), then each
        ``a_t`` leads into ``o_{t+1}``; the reward head reads ``r_t`` off the posterior of ``o_{t+1}``.
        uint8 frames are preprocessed with dequantisation noise (``noise``, ``generator``: PlaNet); float
        frames are taken as preprocessed.

        Terms: unit-variance Gaussian log-likelihoods of frames (summed over pixels) and rewards;
        ``KL(posterior ‖ prior)`` summed over ``Z``, clamped below per step at ``free_nats``, then averaged.
        ``overshooting = D >= 2`` adds PlaNet's latent overshooting (its appendix): the priors of
        ``d = 2..D`` open-loop steps from every posterior (``D`` capped at ``T``), each KL'd against the
        posterior it should match, with the gradient stopped at that target; the KL term is then the mean
        over ``d = 1..D`` of the clamped, averaged KLs. Rewards are not overshot. ``0`` or ``1``: off (default).
        """
        check_positive("free_nats", free_nats, allow_zero=True)
        check_positive("kl_scale", kl_scale, allow_zero=True)
        check_positive("reward_scale", reward_scale, allow_zero=True)
        if not isinstance(overshooting, int) or isinstance(overshooting, bool) or overshooting < 0:
            raise ValueError(f"overshooting must be an int >= 0, got {overshooting!r}")
        check_rank("obs", obs, 5, "B, T+1, 3, S, S")
        self._check_frames("obs", obs)
        check_rank("actions", actions, 3, "B, T, A")
        check_rank("rewards", rewards, 2, "B, T")
        b, t1 = obs.shape[:2]
        if actions.shape[:2] != (b, t1 - 1) or rewards.shape != (b, t1 - 1):
            raise ValueError(f"obs [B, T+1, ...] = {tuple(obs.shape[:2])} needs actions [B, T, A] and rewards [B, T] "
                             f"with B={b}, T={t1 - 1}; got actions {tuple(actions.shape)}, "
                             f"rewards {tuple(rewards.shape)}")
        frames = obs.to(self.device)
        frames = (preprocess(frames, self.config.bits, noise=noise, generator=generator)
                  if frames.dtype == torch.uint8 else frames.to(torch.float32))
        actions = actions.to(self.device, torch.float32)
        padded = torch.cat([actions.new_zeros(b, 1, actions.shape[-1]), actions], dim=1)
        post, prior = self.observe_sequence(frames, padded, generator=generator)

        features = post.features
        image = -0.5 * (self.decode(post) - frames).pow(2).flatten(2).sum(-1) - 0.5 * frames[0, 0].numel() * _LOG_2PI
        pred_r = self._reward(features[:, 1:]).squeeze(-1)
        reward = -0.5 * (pred_r - rewards.to(pred_r)).pow(2) - 0.5 * _LOG_2PI
        kl_steps = gaussian_kl(post.mean, post.std, prior.mean, prior.std)
        kl = kl_steps.clamp(min=free_nats).mean()
        if overshooting >= 2:
            kl = self._overshoot(post, prior, padded, min(overshooting, t1 - 1), free_nats, kl, generator)
        image, reward = image.mean(), reward.mean()
        total = -image - reward_scale * reward + kl_scale * kl
        return RSSMLoss(total=total, image=image, reward=reward, kl=kl, kl_raw=kl_steps.mean(), posterior=post)

    def _overshoot(self, post: RSSMState, prior: RSSMState, actions: torch.Tensor, distance: int, free_nats: float,
                   kl_one: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
        """Mean over ``d = 1..distance`` of the clamped KLs of ``d``-step priors against stopped posteriors.

        ``actions [B, T+1, A]`` in :meth:`observe_sequence`'s layout; ``prior[:, j]`` is already the one-step
        prediction from ``post[:, j-1]``, so the rollout starts there. After ``d`` steps, entry ``j`` of
        ``h, z`` predicts frame ``j + d`` from the posterior of frame ``j``.
        """
        target_mean, target_std = post.mean.detach(), post.std.detach()
        h, z = prior.h[:, 1:], prior.z[:, 1:]
        terms = [kl_one]
        for d in range(2, distance + 1):
            b, n = h.shape[0], h.shape[1] - 1
            a_proj = self._in_a(_flat(actions[:, d:]))
            h = self._transition(_flat(h[:, :-1]), _flat(z[:, :-1]), a_proj)
            mean, std = self._prior(h)
            z = self._draw(mean, std, True, generator)
            h, z, mean, std = (x.reshape(b, n, -1) for x in (h, z, mean, std))
            kl = gaussian_kl(target_mean[:, d:], target_std[:, d:], mean, std)
            terms.append(kl.clamp(min=free_nats).mean())
        return torch.stack(terms).mean()

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def extra_repr(self) -> str:
        c = self.config
        return f"image={c.image_size}, deter={c.deter_dim}, stoch={c.stoch_dim}, params={self.num_parameters():,}"
