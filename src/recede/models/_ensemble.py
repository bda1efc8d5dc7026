"""A probabilistic ensemble of Gaussian MLPs (PETS, Chua et al. 2018) behind the world-model protocol.

``E`` members each predict the change of state (and, optionally, the reward) as a diagonal Gaussian.
Their parameters are stacked (``[E, in, out]`` per layer) and evaluated in one batched matmul
(``torch.bmm``) for all members at once; there is no Python loop over members anywhere.

Imagination (``step``) propagates particles through the ``K`` elite members in one of three ways,
chosen when the model is built:

- ``"ts_inf"`` (TS∞): particle ``p`` keeps member ``p % K`` for the whole rollout (the objective
  hands the model states with leading dims ``[B, N, P]``; the particle dim is the last leading dim).
- ``"ts1"`` (TS1): every row draws a fresh member at every step (a random balanced assignment).
- ``"expectation"``: the mean of the elite members' mean predictions, deterministic.

TS modes sample the member's Gaussian (aleatoric noise) with the model's ``torch.Generator``.
``uncertainty(state, action)`` is the members' disagreement: the variance across elite members of
their mean predictions, in normalised target units, averaged over target dims.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F

from recede.models._noise import SeededNoise
from recede.models._protocol import WorldModel

__all__ = ["EnsembleModel", "FitReport", "PROPAGATIONS", "known_reward", "ObservationReward"]

PROPAGATIONS = ("ts_inf", "ts1", "expectation")


@dataclass(frozen=True)
class FitReport:
    """What one call of :meth:`EnsembleModel.fit` did.

    Attributes:
        epochs: epochs run (early stopping may end before ``max_epochs``).
        steps: gradient steps taken.
        train_loss: per epoch, the mean training loss (Gaussian NLL + bound term) per member.
        holdout_mse: per epoch, the elites' mean squared error on the held-out split (normalised targets).
        holdout_mse_members: ``[E]`` the final held-out MSE of each member (the elites are the lowest).
        elites: the indices of the elite members.
        train_size, holdout_size: transitions in each split.
    """

    epochs: int
    steps: int
    train_loss: list[float]
    holdout_mse: list[float]
    holdout_mse_members: list[float]
    elites: list[int]
    train_size: int
    holdout_size: int

    @property
    def final_loss(self) -> float:
        return self.train_loss[-1] if self.train_loss else float("nan")

    @property
    def final_holdout_mse(self) -> float:
        return self.holdout_mse[-1] if self.holdout_mse else float("nan")


class _FitData(NamedTuple):
    """The normalised splits :meth:`EnsembleModel.fit` trains on: ``train_x [M_t, in]``, ``train_y [M_t, out]``
    and, repeated for each of the ``E`` members, the held-out ``hold_x [E, M_h, in]``, ``hold_y [E, M_h, out]``."""

    train_x: torch.Tensor
    train_y: torch.Tensor
    hold_x: torch.Tensor
    hold_y: torch.Tensor


def _pets_decays(n_layers: int) -> list[float]:
    # PETS' per-layer L2 (2.5e-5 on the input layer up to 1e-4 on the output layer).
    return [float(x) for x in np.linspace(2.5e-5, 1e-4, n_layers)]


def _layer_decays(weight_decay: float | Sequence[float] | None, n_lin: int) -> list[float]:
    """The L2 of each of the ``n_lin`` layers: PETS' (None), one for all (a number) or one per layer."""
    if weight_decay is None:
        return _pets_decays(n_lin)
    if isinstance(weight_decay, (int, float)):
        return [float(weight_decay)] * n_lin
    decays = [float(x) for x in weight_decay]
    if len(decays) != n_lin:
        raise ValueError(f"weight_decay needs {n_lin} values (one per layer), got {len(decays)}")
    return decays


def _check_settings(obs_dim: Any, action_dim: Any, members: Any, elites: Any, hidden: Any, layers: Any,
                    propagation: Any, reward_fn: Any, terminated_fn: Any, learned_reward: Any) -> int:
    """Raise on a bad :class:`EnsembleModel` setting; returns the number of elites (``None``: all members)."""
    for name, v in (("obs_dim", obs_dim), ("action_dim", action_dim), ("members", members),
                    ("hidden", hidden), ("layers", layers)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise ValueError(f"{name} must be an int >= 1, got {v!r}")
    elites = members if elites is None else elites
    if not isinstance(elites, int) or not 1 <= elites <= members:
        raise ValueError(f"elites must be an int in [1, members={members}], got {elites!r}")
    if propagation not in PROPAGATIONS:
        raise ValueError(f"propagation must be one of {PROPAGATIONS}, got {propagation!r}")
    if reward_fn is None and not learned_reward:
        raise ValueError("EnsembleModel needs a known reward_fn or learned_reward=True")
    if reward_fn is not None and learned_reward:
        raise ValueError("pass either reward_fn or learned_reward=True, not both")
    if reward_fn is not None and not callable(reward_fn):
        raise TypeError(f"reward_fn must be callable, got {type(reward_fn).__name__}")
    if terminated_fn is not None and not callable(terminated_fn):
        raise TypeError(f"terminated_fn must be callable, got {type(terminated_fn).__name__}")
    return elites


class EnsembleModel(SeededNoise, WorldModel):
    """A PETS probabilistic ensemble over vector observations (the state is the observation).

    Shapes: ``state [..., S]``, ``action [..., A]`` (leading dims broadcast); during imagination the
    leading dims are ``[B, N, P]``.

    Args:
        obs_dim: ``S``.
        action_dim: ``A``.
        members: ``E``, trained members.
        elites: ``K <= E``, members used for imagination, chosen on held-out error (default ``E``).
        hidden: width of each hidden layer.
        layers: number of hidden layers.
        propagation: ``"ts_inf"``, ``"ts1"`` or ``"expectation"`` (see the module docstring).
        reward_fn: known reward ``(state, action, next_state) -> [...]``; or ``None`` with
            ``learned_reward=True``.
        terminated_fn: known termination ``state -> [...]`` (bool or probability), or ``None``.
        learned_reward: learn the reward as an extra Gaussian output of every member.
        weight_decay: L2 per layer (a scalar or one value per layer, input to output; default PETS').
        max_logvar: initial value of the learned soft upper bound on the log-variance.
        min_logvar: initial value of the learned soft lower bound on the log-variance.
        bound_coef: weight of ``sum(max_logvar) - sum(min_logvar)`` in the loss.
        seed: seeds initialisation and the generator of imagination noise.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        *,
        members: int = 7,
        elites: int | None = 5,
        hidden: int = 200,
        layers: int = 4,
        propagation: str = "ts_inf",
        reward_fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
        terminated_fn: Callable[[torch.Tensor], torch.Tensor] | None = None,
        learned_reward: bool = False,
        weight_decay: float | Sequence[float] | None = None,
        max_logvar: float = 0.5,
        min_logvar: float = -10.0,
        bound_coef: float = 0.01,
        seed: int = 0,
    ) -> None:
        super().__init__()
        elites = _check_settings(obs_dim, action_dim, members, elites, hidden, layers, propagation, reward_fn,
                                 terminated_fn, learned_reward)
        self.obs_dim, self.action_dim = obs_dim, action_dim
        self.members, self.num_elites = members, elites
        self.hidden, self.layers = hidden, layers
        self.propagation = propagation
        self.learned_reward = bool(learned_reward)
        self.bound_coef = float(bound_coef)
        self.seed = int(seed)
        self.in_dim = obs_dim + action_dim
        self.out_dim = obs_dim + (1 if learned_reward else 0)
        self.weight_decays = _layer_decays(weight_decay, layers + 1)
        self._build_parameters(max_logvar, min_logvar)

        self._reward_fn = reward_fn
        if terminated_fn is not None:
            object.__setattr__(self, "terminated", terminated_fn)
        object.__setattr__(self, "uncertainty", self._disagreement)
        self._propagate = {"ts_inf": self._ts_inf, "ts1": self._ts1, "expectation": self._expectation}[propagation]
        self._init_noise()
        self._cache: tuple[Any, Any, torch.Tensor] | None = None

    def _build_parameters(self, max_logvar: float, min_logvar: float) -> None:
        """The members' stacked layers (PETS' truncated-normal init from ``seed``), the log-variance bounds
        and the normalisation and elite buffers."""
        init_gen = torch.Generator().manual_seed(self.seed)
        sizes = [self.in_dim] + [self.hidden] * self.layers + [2 * self.out_dim]
        self.weights = torch.nn.ParameterList()
        self.biases = torch.nn.ParameterList()
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:], strict=True):
            w = torch.empty(self.members, fan_in, fan_out)
            std = 1.0 / (2.0 * math.sqrt(fan_in))  # PETS' truncated-normal initialisation
            with torch.no_grad():
                w.normal_(0.0, std, generator=init_gen).clamp_(-2 * std, 2 * std)
            self.weights.append(torch.nn.Parameter(w))
            self.biases.append(torch.nn.Parameter(torch.zeros(self.members, 1, fan_out)))
        self.max_logvar = torch.nn.Parameter(torch.full((1, 1, self.out_dim), float(max_logvar)))
        self.min_logvar = torch.nn.Parameter(torch.full((1, 1, self.out_dim), float(min_logvar)))
        self.register_buffer("in_mean", torch.zeros(self.in_dim))
        self.register_buffer("in_std", torch.ones(self.in_dim))
        self.register_buffer("out_mean", torch.zeros(self.out_dim))
        self.register_buffer("out_std", torch.ones(self.out_dim))
        self.register_buffer("elite_idx", torch.arange(self.num_elites, dtype=torch.long))

    # ------------------------------------------------------------------------------------ settings
    def config(self) -> dict[str, Any]:
        """The constructor settings that rebuild this network (JSON-serialisable; callables excluded)."""
        return dict(obs_dim=self.obs_dim, action_dim=self.action_dim, members=self.members,
                    elites=self.num_elites, hidden=self.hidden, layers=self.layers, propagation=self.propagation,
                    learned_reward=self.learned_reward, weight_decay=self.weight_decays,
                    bound_coef=self.bound_coef, seed=self.seed)

    def extra_repr(self) -> str:
        return (f"members={self.members}, elites={self.num_elites}, hidden={self.hidden}, layers={self.layers}, "
                f"propagation={self.propagation!r}, learned_reward={self.learned_reward}")

    # ------------------------------------------------------------------------------------ network
    def _bound(self, logvar: torch.Tensor) -> torch.Tensor:
        logvar = self.max_logvar - F.softplus(self.max_logvar - logvar)
        return self.min_logvar + F.softplus(logvar - self.min_logvar)

    def _net(self, x: torch.Tensor, members: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised inputs ``x [E', M, in]`` through members ``members [E']`` (None: all ``E``)
        -> normalised ``mean, logvar [E', M, out]``."""
        h = x
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if members is not None:
                w, b = w[members], b[members]
            h = torch.bmm(h, w).add_(b)  # faster than baddbmm on CPU, backward included
            if i < last:
                h = F.silu(h)
        mean, logvar = h.split(self.out_dim, dim=-1)
        return mean, self._bound(logvar)

    def _elites(self) -> torch.Tensor | None:
        return None if self.num_elites == self.members else self.elite_idx

    def _inputs(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if not isinstance(state, torch.Tensor) or state.dim() < 1 or state.shape[-1] != self.obs_dim:
            got = tuple(state.shape) if isinstance(state, torch.Tensor) else type(state).__name__
            raise ValueError(f"EnsembleModel: state must have shape [..., {self.obs_dim}], got {got}")
        if not isinstance(action, torch.Tensor) or action.dim() < 1 or action.shape[-1] != self.action_dim:
            got = tuple(action.shape) if isinstance(action, torch.Tensor) else type(action).__name__
            raise ValueError(f"EnsembleModel: action must have shape [..., {self.action_dim}], got {got}")
        lead = torch.broadcast_shapes(state.shape[:-1], action.shape[:-1])
        x = torch.cat([state.expand(*lead, self.obs_dim), action.to(state.dtype).expand(*lead, self.action_dim)], -1)
        return (x - self.in_mean) / self.in_std

    def _sample(self, mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
        eps = torch.randn(mean.shape, generator=self.generator(mean.device), device=mean.device, dtype=mean.dtype)
        if self.learned_reward:  # the reward is read off the member's mean, without aleatoric noise
            eps[..., -1] = 0.0
        return mean + torch.exp(0.5 * logvar) * eps

    # ------------------------------------------------------------------------------------ propagation
    def _ts_inf(self, x: torch.Tensor) -> torch.Tensor:
        lead, k = x.shape[:-1], self.num_elites
        p = lead[-1] if len(lead) else 1
        rows = x.reshape(-1, p, self.in_dim)
        r = rows.shape[0]
        pad = (-p) % k  # pad the particle dim to a multiple of K; the padding is dropped afterwards
        if pad:
            rows = torch.cat([rows, rows.new_zeros(r, pad, self.in_dim)], dim=1)
        g = (p + pad) // k
        # particle j * K + m -> member m: group rows by member, [K, R * G, in]
        grouped = rows.reshape(r, g, k, self.in_dim).permute(2, 0, 1, 3).reshape(k, r * g, self.in_dim)
        mean, logvar = self._net(grouped, self._elites())
        out = self._sample(mean, logvar)
        out = out.reshape(k, r, g, self.out_dim).permute(1, 2, 0, 3).reshape(r, g * k, self.out_dim)
        return out[:, :p].reshape(*lead, self.out_dim)

    def _ts1(self, x: torch.Tensor) -> torch.Tensor:
        lead, k = x.shape[:-1], self.num_elites
        flat = x.reshape(-1, self.in_dim)
        m = flat.shape[0]
        pad = (-m) % k
        if pad:
            flat = torch.cat([flat, flat.new_zeros(pad, self.in_dim)], dim=0)
        perm = torch.randperm(m + pad, generator=self.generator(x.device), device=x.device)
        mean, logvar = self._net(flat[perm].reshape(k, (m + pad) // k, self.in_dim), self._elites())
        out = self._sample(mean, logvar).reshape(m + pad, self.out_dim)
        result = torch.empty_like(out)
        result[perm] = out
        return result[:m].reshape(*lead, self.out_dim)

    def _expectation(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        flat = x.reshape(1, -1, self.in_dim).expand(self.num_elites, -1, -1)
        mean, _ = self._net(flat, self._elites())
        return mean.mean(dim=0).reshape(*lead, self.out_dim)

    # ------------------------------------------------------------------------------------ protocol
    def step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``state [..., S]``, ``action [..., A]`` -> sampled (or expected) next state ``[..., S]``."""
        out = self._propagate(self._inputs(state, action)) * self.out_std + self.out_mean
        nxt = state + out[..., : self.obs_dim]
        if self.learned_reward:
            self._cache = (state, action, out[..., -1])
        return nxt

    def reward(self, state: torch.Tensor, action: torch.Tensor, next_state: torch.Tensor) -> torch.Tensor:
        """Known reward, or the learned reward head's prediction for the step ``step`` just imagined."""
        if self._reward_fn is not None:
            return self._reward_fn(state, action, next_state)
        cache = self._cache
        if cache is not None and cache[0] is state and cache[1] is action:
            return cache[2]
        x = self._inputs(state, action)
        return (self._expectation(x) * self.out_std + self.out_mean)[..., -1]

    def _disagreement(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``[...]``: variance across elite members of their mean predictions (normalised units)."""
        x = self._inputs(state, action)
        lead = x.shape[:-1]
        flat = x.reshape(1, -1, self.in_dim).expand(self.num_elites, -1, -1)
        mean, _ = self._net(flat, self._elites())
        return mean.var(dim=0, unbiased=False).mean(dim=-1).reshape(lead)

    @torch.no_grad()
    def predict(self, state: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The elites' mixture: next-state mean ``[..., S]`` and total (aleatoric + epistemic) variance."""
        x = self._inputs(state, action)
        lead = x.shape[:-1]
        flat = x.reshape(1, -1, self.in_dim).expand(self.num_elites, -1, -1)
        mean, logvar = self._net(flat, self._elites())
        mu = mean.mean(0)
        var = (logvar.exp() + mean**2).mean(0) - mu**2
        mu = mu * self.out_std + self.out_mean
        var = var * self.out_std**2
        s = self.obs_dim
        return (state.expand(*lead, s) + mu[..., :s]).reshape(*lead, s), var[..., :s].reshape(*lead, s)

    # ------------------------------------------------------------------------------------ training
    def _loss(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Per-member Gaussian NLL of normalised targets ``y [E, M, out]`` (+ the log-variance bound term)."""
        mean, logvar = self._net(x, None)
        nll = (((mean - y) ** 2) * torch.exp(-logvar) + logvar).mean(dim=(1, 2))
        return nll.sum() + self.bound_coef * (self.max_logvar.sum() - self.min_logvar.sum())

    def fit(
        self,
        obs: Any,
        action: Any,
        next_obs: Any,
        reward: Any = None,
        *,
        max_epochs: int = 100,
        max_steps: int | None = None,
        min_steps: int = 0,
        batch_size: int = 256,
        lr: float = 1e-3,
        holdout: float = 0.2,
        max_holdout: int = 5000,
        patience: int = 5,
        bootstrap: bool = True,
        seed: int = 0,
        callback: Callable[[int, dict[str, float]], None] | None = None,
    ) -> FitReport:
        """Fit every member on transitions ``obs [M, S]``, ``action [M, A]``, ``next_obs [M, S]``
        (and ``reward [M]`` when the reward is learned).

        A random ``holdout`` fraction (at most ``max_holdout``) is held out; normalisers are fitted on the
        rest; each member trains on its own bootstrap resample; after every epoch each member's
        held-out MSE is measured and its best weights kept; training stops once no member has improved
        by 1 % for ``patience`` epochs, but not before ``min_steps`` gradient steps (small data sets make
        short epochs), or at ``max_epochs`` / ``max_steps``. The ``K`` members with the
        lowest held-out MSE become the elites. Warm-starts from the current weights.
        """
        x, y = self._fit_pairs(obs, action, next_obs, reward)
        gen = torch.Generator(device=x.device).manual_seed(int(seed))
        data = self._split(x, y, holdout=holdout, max_holdout=max_holdout, gen=gen)
        mt, e, n_hold = data.train_x.shape[0], self.members, data.hold_x.shape[1]
        if bootstrap:
            sample = torch.randint(0, mt, (e, mt), generator=gen, device=x.device)
        else:
            sample = torch.arange(mt, device=x.device).expand(e, mt)
        opt = self._optimizer(lr)
        params = [*self.weights, *self.biases]
        best = [p.detach().clone() for p in params]
        best_score = self._holdout_mse(data) if n_hold > 0 else torch.full((e,), float("inf"), device=x.device)
        losses, hold_curve = [], []
        stale, steps, epoch = 0, 0, 0
        done = False
        while (epoch < max_epochs or steps < min_steps) and not done:
            loss, taken = self._train_epoch(opt, data, sample, batch_size=min(batch_size, mt), gen=gen,
                                            max_steps=None if max_steps is None else max_steps - steps)
            steps += taken
            done = max_steps is not None and steps >= max_steps
            epoch += 1
            losses.append(loss)
            if n_hold > 0:
                best_score, improved = self._keep_best(params, best, best_score, self._holdout_mse(data))
                stale = 0 if improved else stale + 1
                hold_curve.append(float(best_score.sort().values[: self.num_elites].mean()))
            if callback is not None:
                callback(epoch, {"loss": losses[-1], "holdout_mse": hold_curve[-1] if hold_curve else float("nan")})
            if n_hold > 0 and stale >= patience and steps >= min_steps:
                break
        final = self._restore_best(params, best, data)
        return FitReport(epochs=epoch, steps=steps, train_loss=losses, holdout_mse=hold_curve,
                         holdout_mse_members=[float(v) for v in final], elites=self.elite_idx.tolist(),
                         train_size=mt, holdout_size=n_hold)

    def _fit_pairs(self, obs: Any, action: Any, next_obs: Any, reward: Any) -> tuple[torch.Tensor, torch.Tensor]:
        """Checked training pairs from ``obs [M, S]``, ``action [M, A]``, ``next_obs [M, S]``, ``reward [M]``:
        inputs ``x [M, S + A]`` and targets ``y [M, out]`` (the change of state, then the reward if learned)."""
        dev = self.in_mean.device
        as_t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32, device=dev)  # noqa: E731
        o, a, o2 = as_t(obs), as_t(action), as_t(next_obs)
        if o.dim() != 2 or o.shape[1] != self.obs_dim or o2.shape != o.shape:
            raise ValueError(f"fit: obs and next_obs must have shape [M, {self.obs_dim}], got {tuple(o.shape)}, "
                             f"{tuple(o2.shape)}")
        if a.shape != (o.shape[0], self.action_dim):
            raise ValueError(f"fit: action must have shape [M, {self.action_dim}] = "
                             f"[{o.shape[0]}, {self.action_dim}], got {tuple(a.shape)}")
        x = torch.cat([o, a], dim=1)
        y = o2 - o
        if self.learned_reward:
            if reward is None:
                raise ValueError("fit: this model learns the reward, so reward [M] is required")
            r = as_t(reward).reshape(-1, 1)
            if r.shape[0] != o.shape[0]:
                raise ValueError(f"fit: reward must have shape [M] = [{o.shape[0]}], got {tuple(r.shape)}")
            y = torch.cat([y, r], dim=1)
        if x.shape[0] < 2:
            raise ValueError(f"fit needs at least 2 transitions, got {x.shape[0]}")
        return x, y

    def _split(self, x: torch.Tensor, y: torch.Tensor, *, holdout: float, max_holdout: int,
               gen: torch.Generator) -> _FitData:
        """Hold out a random part of ``x [M, in]``, ``y [M, out]``, fit the normalisers on the rest and
        normalise both parts (see :class:`_FitData` for the shapes)."""
        m = x.shape[0]
        perm = torch.randperm(m, generator=gen, device=x.device)
        n_hold = min(int(holdout * m), max_holdout, m - 1) if holdout > 0 else 0
        hold, train = perm[:n_hold], perm[n_hold:]
        xt, yt, xh, yh = x[train], y[train], x[hold], y[hold]
        with torch.no_grad():
            self.in_mean.copy_(xt.mean(0))
            self.in_std.copy_(_safe_std(xt))
            self.out_mean.copy_(yt.mean(0))
            self.out_std.copy_(_safe_std(yt))
        return _FitData(
            train_x=(xt - self.in_mean) / self.in_std,
            train_y=(yt - self.out_mean) / self.out_std,
            hold_x=((xh - self.in_mean) / self.in_std).expand(self.members, -1, -1),
            hold_y=((yh - self.out_mean) / self.out_std).expand(self.members, -1, -1),
        )

    def _optimizer(self, lr: float) -> torch.optim.Adam:
        """Adam with each layer's L2 (``weight_decays``, input to output) and none on the log-variance bounds."""
        groups = [{"params": [w, b], "weight_decay": d}
                  for w, b, d in zip(self.weights, self.biases, self.weight_decays, strict=True)]
        groups.append({"params": [self.max_logvar, self.min_logvar], "weight_decay": 0.0})
        return torch.optim.Adam(groups, lr=lr)

    @torch.no_grad()
    def _holdout_mse(self, data: _FitData) -> torch.Tensor:
        """``[E]``: each member's mean squared error on the held-out split (normalised; NaN if it is empty)."""
        if data.hold_x.shape[1] == 0:
            return torch.full((self.members,), float("nan"), device=data.hold_x.device)
        mean, _ = self._net(data.hold_x, None)
        return ((mean - data.hold_y) ** 2).mean(dim=(1, 2))

    def _train_epoch(self, opt: torch.optim.Optimizer, data: _FitData, sample: torch.Tensor, *, batch_size: int,
                     gen: torch.Generator, max_steps: int | None) -> tuple[float, int]:
        """One pass over every member's resample ``sample [E, M_t]`` (rows of the training split) in shuffled
        mini-batches ``[E, batch_size]``, ending early after ``max_steps`` gradient steps (None: no limit).

        Returns the mean per-member loss over the steps and the number of steps taken.
        """
        e, mt = sample.shape
        order = torch.argsort(torch.rand(e, mt, generator=gen, device=sample.device), dim=1)
        idx_all = torch.gather(sample, 1, order)
        total, count = 0.0, 0
        for start in range(0, mt, batch_size):
            idx = idx_all[:, start:start + batch_size]
            if idx.shape[1] < max(2, batch_size // 4) and count > 0:
                break  # a ragged last batch adds noise but little information
            loss = self._loss(data.train_x[idx], data.train_y[idx])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach()) / e
            count += 1
            if max_steps is not None and count >= max_steps:
                break
        return total / max(count, 1), count

    @torch.no_grad()
    def _keep_best(self, params: list[torch.Tensor], best: list[torch.Tensor], best_score: torch.Tensor,
                   score: torch.Tensor) -> tuple[torch.Tensor, bool]:
        """Copy into ``best`` (stacked ``[E, ...]`` like ``params``) the weights of each member whose held-out
        MSE ``score [E]`` beats its ``best_score [E]`` by 1 %; returns the new best scores ``[E]`` and whether
        any member improved."""
        improved = (best_score - score) / best_score.abs().clamp_min(1e-12) > 0.01
        for p, bp in zip(params, best, strict=True):
            bp[improved] = p.detach()[improved]
        return torch.where(improved, score, best_score), bool(improved.any())

    @torch.no_grad()
    def _restore_best(self, params: list[torch.Tensor], best: list[torch.Tensor], data: _FitData) -> torch.Tensor:
        """Load each member's best weights and make the ``K`` lowest held-out MSEs the elites (the first ``K``
        members without a held-out split); returns the final held-out MSE ``[E]`` (NaN without a split)."""
        if data.hold_x.shape[1] == 0:
            self.elite_idx.copy_(torch.arange(self.num_elites))
            return torch.full((self.members,), float("nan"))
        for p, bp in zip(params, best, strict=True):
            p.copy_(bp)
        final = self._holdout_mse(data)
        self.elite_idx.copy_(torch.argsort(final)[: self.num_elites])
        return final

def _safe_std(x: torch.Tensor) -> torch.Tensor:
    std = x.std(0, unbiased=False) if x.shape[0] > 1 else torch.ones_like(x[0])
    return torch.where(std < 1e-6, torch.ones_like(std), std)


# ------------------------------------------------------------------------------------------ known rewards
class ObservationReward:
    """A task's exact reward and termination read off *observations* (for a model whose state is the obs).

    Wraps an oracle model (``recede.models.oracles``): ``reward(obs, action, next_obs) =
    oracle.reward(oracle.encode(obs), action, oracle.encode(next_obs))`` and ``terminated(obs) =
    oracle.terminated(oracle.encode(obs))`` (``None`` when the task never terminates).
    """

    def __init__(self, oracle: Any) -> None:
        self.oracle = oracle
        self.terminated = self._terminated if getattr(oracle, "terminated", None) is not None else None

    def __call__(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        enc = self.oracle.encode
        return self.oracle.reward(enc(obs), action, enc(next_obs))

    def _terminated(self, obs: torch.Tensor) -> torch.Tensor:
        return self.oracle.terminated(self.oracle.encode(obs))


def known_reward(env_name: str) -> ObservationReward:
    """The exact reward/termination of environment ``env_name`` on observations (PETS' known-reward setting).

    Raises:
        ValueError: ``env_name`` has no oracle (then learn the reward: ``learned_reward=True``).
    """
    from recede.models.oracles import oracle_for

    return ObservationReward(oracle_for(env_name))
