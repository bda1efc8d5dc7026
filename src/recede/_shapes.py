"""Shape and argument checks shared by every layer: one clear error at a public entry point."""

from __future__ import annotations

from collections.abc import Sequence

import torch

__all__ = ["check_rank", "check_positive", "check_range", "as_bounds"]


def check_rank(name: str, x: torch.Tensor, rank: int, letters: str) -> None:
    """Raise a ValueError naming ``name`` unless ``x`` is a tensor of rank ``rank`` (shape ``letters``)."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a torch.Tensor of shape [{letters}], got {type(x).__name__}")
    if x.dim() != rank:
        raise ValueError(f"{name} must have shape [{letters}] ({rank} dims), got {tuple(x.shape)}")


def check_positive(name: str, value: float, *, allow_zero: bool = False) -> None:
    """Raise a ValueError naming ``name`` unless ``value`` is > 0 (or >= 0 with ``allow_zero``)."""
    ok = value >= 0 if allow_zero else value > 0
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {bound}, got {value!r}")


def check_range(name: str, value: float, low: float, high: float) -> None:
    """Raise a ValueError naming ``name`` unless ``low <= value <= high``."""
    if not (low <= value <= high):
        raise ValueError(f"{name} must lie in [{low}, {high}], got {value!r}")


def as_bounds(
    action_low: float | Sequence[float] | torch.Tensor,
    action_high: float | Sequence[float] | torch.Tensor,
    action_dim: int | None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Turn scalar or per-dimension bounds into two float32 tensors of shape ``[A]``.

    Scalar bounds need ``action_dim``; per-dimension bounds fix ``A`` themselves.
    """
    low = torch.as_tensor(action_low, dtype=torch.float32).reshape(-1)
    high = torch.as_tensor(action_high, dtype=torch.float32).reshape(-1)
    dims = {n for n in (low.numel(), high.numel()) if n != 1}
    if action_dim is not None:
        dims.add(int(action_dim))
    if len(dims) > 1:
        raise ValueError(
            f"action_low ({low.numel()} values), action_high ({high.numel()} values) and action_dim "
            f"({action_dim}) disagree on the action dimension"
        )
    if not dims:
        if action_dim is None and low.numel() == 1 and high.numel() == 1:
            dims = {1}
    a = dims.pop()
    low, high = low.expand(a).clone(), high.expand(a).clone()
    if not (torch.isfinite(low).all() and torch.isfinite(high).all()):
        raise ValueError("action_low and action_high must be finite")
    if (low >= high).any():
        raise ValueError(f"action_low must be < action_high in every dimension, got {low.tolist()} and {high.tolist()}")
    return low, high
