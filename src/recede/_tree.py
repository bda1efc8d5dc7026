"""Small helpers over latent states that are tensors or pytrees of tensors."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from torch.utils import _pytree as pytree

__all__ = ["tree_map", "tree_where", "leading_shape", "tree_index"]


def tree_map(fn: Callable[[torch.Tensor], torch.Tensor], tree: Any) -> Any:
    """Apply ``fn`` to every tensor leaf of ``tree``."""
    return pytree.tree_map(fn, tree)


def leading_shape(tree: Any) -> torch.Size:
    """The shape of the first tensor leaf (its leading dims are the batch dims of the state)."""
    leaves = pytree.tree_leaves(tree)
    if not leaves or not isinstance(leaves[0], torch.Tensor):
        raise TypeError("a state must be a tensor or a structure of tensors")
    return leaves[0].shape


def tree_where(mask: torch.Tensor, a: Any, b: Any) -> Any:
    """Row-wise select: where ``mask [B]`` is true take ``a``'s row, else ``b``'s (leaves ``[B, ...]``)."""

    def pick(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        m = mask.reshape(mask.shape + (1,) * (x.dim() - mask.dim()))
        return torch.where(m, x, y)

    return pytree.tree_map(pick, a, b)


def tree_index(tree: Any, index: Any) -> Any:
    """Index every leaf with ``index`` along its leading dims."""
    return pytree.tree_map(lambda x: x[index], tree)
