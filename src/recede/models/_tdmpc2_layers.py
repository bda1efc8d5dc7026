"""The building blocks of TD-MPC2 (Hansen et al. 2024): SimNorm, NormedLinear MLPs, a vmapped Q ensemble,
and discrete regression (two-hot over symlog-spaced bins).

Shapes use arbitrary leading dims ``[...]``; an ensemble adds a leading ``E``.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn
from torch.func import functional_call, stack_module_state

__all__ = [
    "SimNorm",
    "Mish",
    "NormedLinear",
    "mlp",
    "QEnsemble",
    "symlog",
    "symexp",
    "TwoHot",
]


# ------------------------------------------------------------------------------------------- layers
class SimNorm(nn.Module):
    """Simplicial normalisation: split the last dim into groups of ``dim`` and softmax each group.

    ``x [..., L]`` -> ``[..., L]`` where every consecutive block of ``dim`` entries is non-negative and
    sums to 1 (a point on a simplex). ``L`` must be a multiple of ``dim``.
    """

    def __init__(self, dim: int = 8) -> None:
        super().__init__()
        if not isinstance(dim, int) or dim < 2:
            raise ValueError(f"SimNorm: dim must be an int >= 2, got {dim!r}")
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] % self.dim:
            raise ValueError(f"SimNorm: last dim {x.shape[-1]} is not a multiple of the group size {self.dim}")
        shape = x.shape
        # softmax over a short last dim is ~8x slower on CPU (forward) and ~15x (with backward) than the
        # same softmax taken over a strided middle dim, so the groups are put on dim -2
        groups = x.reshape(*shape[:-1], -1, self.dim).transpose(-1, -2)
        return F.softmax(groups, dim=-2).transpose(-1, -2).reshape(shape)

    def extra_repr(self) -> str:
        return f"dim={self.dim}"


_MISH_EXP_MAX = 20.0  # above it mish(x) = x to float32 precision; clamping keeps e^2x finite


class _MishFunction(torch.autograd.Function):
    """``mish`` from one ``exp``: with ``e = exp(x)`` and ``n = e (e + 2)``, ``tanh(softplus(x)) = n / (n + 2)``;
    the derivative ``tanh(sp) + x·sech²(sp)·σ(x)`` is ``n / d + 4 x e (e + 1) / d²`` with ``d = n + 2``
    (recomputed from ``x`` in backward, so only ``x`` is kept)."""

    generate_vmap_rule = True  # QEnsemble calls its members under torch.vmap

    @staticmethod
    def forward(x: torch.Tensor) -> torch.Tensor:
        e = torch.exp(x.clamp(max=_MISH_EXP_MAX))
        n = (e + 2).mul_(e)
        return n.div_(n + 2).mul_(x)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:  # noqa: ANN001
        ctx.save_for_backward(inputs[0])

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:  # noqa: ANN001
        x, = ctx.saved_tensors
        e = torch.exp(x.clamp(max=_MISH_EXP_MAX))
        d = (e + 2).mul_(e).add_(2)
        t = (d - 2).div_(d)  # tanh(softplus(x))
        slope = (e + 1).mul_(e).mul_(x).mul_(4).div_(d).div_(d)  # x·sech²(softplus x)·σ(x)
        return grad * t.add_(slope)


class Mish(nn.Module):
    """``x·tanh(softplus(x))`` (Misra 2019), TD-MPC2's activation, computed from a single ``exp``.

    On an AVX2 CPU (torch 2.13, one thread) ``tanh`` and ``softplus`` each take 0.47 ms on ``[512, 256]`` where
    ``exp`` takes 0.15 ms, so the three-op form (0.99 ms; the fused ``F.mish``: 1.10 ms) cost MPPI's rollouts as
    much time as their matmuls. This form takes 0.35 ms forward and agrees with ``F.mish`` to float rounding; with
    its backward it is level with the three-op form (~1.5 ms), so the gain is in planning, not in the update.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _MishFunction.apply(x)


class NormedLinear(nn.Linear):
    """Linear -> (dropout) -> LayerNorm -> activation (Mish unless given), TD-MPC2's hidden layer."""

    def __init__(self, in_features: int, out_features: int, *, dropout: float = 0.0,
                 act: nn.Module | None = None) -> None:
        super().__init__(in_features, out_features)
        self.ln = nn.LayerNorm(out_features)
        self.act = Mish() if act is None else act
        self.dropout = nn.Dropout(dropout) if dropout > 0 else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = super().forward(x)
        if self.dropout is not None:
            x = self.dropout(x)
        return self.act(self.ln(x))


class TaskNormedLinear(nn.Module):
    """One :class:`NormedLinear`'s linear map per task, the LayerNorm and activation shared.

    ``forward(x [..., in], task)``: ``task`` an int (every row that task's weights) or a LongTensor
    broadcastable to ``x``'s leading dims (each row its own task's) -> ``[..., out]``. Parameters ``weight
    [T, out, in]`` and ``bias [T, out]``, initialised as :func:`init_weights` does a linear layer.
    """

    def __init__(self, tasks: int, in_features: int, out_features: int, *, act: nn.Module | None = None) -> None:
        super().__init__()
        if tasks < 1:
            raise ValueError(f"TaskNormedLinear needs at least one task, got {tasks}")
        self.weight = nn.Parameter(torch.empty(tasks, out_features, in_features))
        self.bias = nn.Parameter(torch.zeros(tasks, out_features))
        nn.init.trunc_normal_(self.weight, std=0.02)
        self.ln = nn.LayerNorm(out_features)
        self.act = Mish() if act is None else act

    def forward(self, x: torch.Tensor, task: int | torch.Tensor) -> torch.Tensor:
        if isinstance(task, int):
            y = F.linear(x, self.weight[task], self.bias[task])
        else:  # every task's map (T is small), then each row's own
            T, out, _ = self.weight.shape
            every = (x @ self.weight.reshape(T * out, -1).T + self.bias.reshape(-1)).unflatten(-1, (T, out))
            idx = task.expand(x.shape[:-1])[..., None, None].expand(*x.shape[:-1], 1, out)
            y = torch.take_along_dim(every, idx, dim=-2).squeeze(-2)
        return self.act(self.ln(y))

    def extra_repr(self) -> str:
        T, out, inp = self.weight.shape
        return f"tasks={T}, in_features={inp}, out_features={out}"


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, *, act: nn.Module | None = None,
        dropout: float = 0.0) -> nn.Sequential:
    """``in_dim -> hidden... -> out_dim``: NormedLinear hidden layers (dropout on the first only); the last
    layer is NormedLinear with ``act`` when given (e.g. SimNorm), else a plain Linear."""
    dims = [in_dim, *hidden]
    layers: list[nn.Module] = [NormedLinear(dims[i], dims[i + 1], dropout=dropout if i == 0 else 0.0)
                               for i in range(len(dims) - 1)]
    layers.append(NormedLinear(dims[-1], out_dim, act=act) if act is not None else nn.Linear(dims[-1], out_dim))
    return nn.Sequential(*layers)


def init_weights(m: nn.Module) -> None:
    """TD-MPC2's initialisation: truncated-normal(0.02) weights and zero biases for linear layers."""
    if isinstance(m, nn.Linear):
        nn.init.trunc_normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)


class QEnsemble(nn.Module):
    """``E`` identically shaped MLPs with stacked parameters, evaluated in one ``torch.vmap`` call.

    ``forward(x [..., D]) -> [E, ..., out]``. Parameters are stored as ``[E, ...]`` tensors (one
    ``nn.Parameter`` per layer tensor), so one optimizer step and one EMA ``lerp`` cover all members,
    and ``torch.compile`` sees a single batched graph.
    """

    def __init__(self, members: Sequence[nn.Module]) -> None:
        super().__init__()
        if len(members) < 1:
            raise ValueError("QEnsemble needs at least one member")
        params, buffers = stack_module_state(list(members))
        if buffers:
            raise ValueError("QEnsemble members must have no buffers")
        self._names = list(params)
        self.params = nn.ParameterList([nn.Parameter(params[k].detach().clone()) for k in self._names])
        # a parameter-free skeleton of one member, called functionally with each member's slice
        base = copy.deepcopy(members[0]).to("meta")
        object.__setattr__(self, "_base", base)  # not a submodule: it owns no parameters of ours
        self.size = len(members)

    def _call_one(self, params: tuple[torch.Tensor, ...], x: torch.Tensor) -> torch.Tensor:
        return functional_call(self._base, dict(zip(self._names, params, strict=True)), (x,))

    def forward(self, x: torch.Tensor, members: int | torch.Tensor | None = None) -> torch.Tensor:
        """``x [..., D]`` -> ``[E, ..., out]``; ``members=k``: only the first ``k`` members ``[k, ..., out]``;
        ``members=idx`` (a LongTensor ``[k]``): those members, in that order (gradients reach only them)."""
        self._base.train(self.training)
        if members is None:
            params = tuple(self.params)
        elif isinstance(members, torch.Tensor):
            params = tuple(p.index_select(0, members.to(p.device)) for p in self.params)
        else:
            params = tuple(p[:members] for p in self.params)
        return torch.vmap(self._call_one, in_dims=(0, None), randomness="different")(params, x)


# ------------------------------------------------------------------------------------------- regression
def symlog(x: torch.Tensor) -> torch.Tensor:
    """``sign(x)·log(1 + |x|)``: compresses large magnitudes, identity-like near zero."""
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`symlog`: ``sign(x)·(exp|x| − 1)``."""
    return torch.sign(x) * torch.expm1(x.abs())


class TwoHot:
    """Discrete regression over ``bins`` evenly spaced points in symlog space ``[vmin, vmax]``.

    A scalar ``y`` is encoded as the two-hot distribution over the two bins bracketing ``symlog(y)``
    (weights by linear interpolation), so ``decode(encode(y)) == y`` for ``symlog(y)`` in range. A
    network predicts logits ``[..., bins]``; :meth:`value` reads them off as ``symexp(E[bin])`` and
    :meth:`cross_entropy` is the loss against a scalar target.
    """

    def __init__(self, bins: int = 101, vmin: float = -10.0, vmax: float = 10.0) -> None:
        if not isinstance(bins, int) or bins < 2:
            raise ValueError(f"TwoHot: bins must be an int >= 2, got {bins!r}")
        if not vmin < vmax:
            raise ValueError(f"TwoHot: need vmin < vmax, got {vmin}, {vmax}")
        self.bins, self.vmin, self.vmax = bins, float(vmin), float(vmax)
        self.bin_size = (self.vmax - self.vmin) / (bins - 1)

    def support(self, like: torch.Tensor) -> torch.Tensor:
        """The bin centres ``[bins]`` in symlog space."""
        return torch.linspace(self.vmin, self.vmax, self.bins, device=like.device, dtype=like.dtype)

    def encode(self, y: torch.Tensor) -> torch.Tensor:
        """``y [...]`` -> two-hot probabilities ``[..., bins]`` (targets outside the range are clamped; a NaN
        target gives a NaN row, so a diverged target reaches the loss as NaN instead of an index error)."""
        x = symlog(y).clamp(self.vmin, self.vmax)
        pos = (x - self.vmin) / self.bin_size
        lo = torch.nan_to_num(pos.floor(), nan=0.0).clamp(0, self.bins - 2)
        frac = (pos - lo).unsqueeze(-1)
        lo = lo.long().unsqueeze(-1)
        out = torch.zeros(*y.shape, self.bins, device=y.device, dtype=y.dtype)
        out = out.scatter(-1, lo, 1 - frac)
        return out.scatter_add(-1, lo + 1, frac)

    def decode(self, probs: torch.Tensor) -> torch.Tensor:
        """Probabilities ``[..., bins]`` -> scalars ``[...]``: ``symexp`` of the expected bin."""
        return symexp((probs * self.support(probs)).sum(-1))

    def value(self, logits: torch.Tensor) -> torch.Tensor:
        """Logits ``[..., bins]`` -> the predicted scalar ``[...]``."""
        return self.decode(F.softmax(logits, dim=-1))

    def cross_entropy(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``logits [..., bins]``, scalar ``target [...]`` -> the soft cross-entropy ``[...]``."""
        return -(self.encode(target) * F.log_softmax(logits, dim=-1)).sum(-1)
