"""The search tree: node and edge statistics of ``B`` trees in preallocated ``[B, M, ...]`` tensors."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils import _pytree as pytree

from recede.planners.mcts import _kernels

__all__ = ["Tree"]

# pack: (dtype, per edge, {field: its slot in the pack}), the slots as the compiled walk reads them
_PACKS = {
    "inode": (np.int32, False, {"parents": _kernels.INODE_PARENTS,
                                "action_from_parent": _kernels.INODE_ACTION_FROM_PARENT,
                                "node_visits": _kernels.INODE_VISITS}),
    "fnode": (np.float32, False, {"node_values": _kernels.FNODE_VALUES, "raw_values": _kernels.FNODE_RAW_VALUES}),
    "iedge": (np.int32, True, {"children_index": _kernels.IEDGE_CHILDREN,
                               "children_visits": _kernels.IEDGE_VISITS}),
    "fedge": (np.float32, True, {"children_rewards": _kernels.FEDGE_REWARDS,
                                 "children_discounts": _kernels.FEDGE_DISCOUNTS,
                                 "children_values": _kernels.FEDGE_VALUES,
                                 "prior_logits": _kernels.FEDGE_PRIOR_LOGITS, "prior": _kernels.FEDGE_PRIOR}),
}
_NODE_FIELDS = ("parents", "action_from_parent", "node_visits", "node_values", "raw_values")
_EDGE_FIELDS = ("children_index", "children_visits", "children_rewards", "children_discounts",
                "children_values", "prior_logits", "prior")


@dataclass(frozen=True)
class Tree:
    """``B`` search trees, one per root, in flat preallocated tensors (CPU).

    Node 0 of every row is its root; ``node_count[b]`` slots of row ``b`` are in use, the rest are
    free (their statistics are zero, their ``children_index`` is -1). All Q-values are from the
    point of view of the player moving at the parent: ``Q(n, a) = r + d * V(child)``, where ``d``
    carries the sign flip of a two-player zero-sum game.

    Attributes:
        node_count: ``[B]`` int32, nodes in use per row.
        parents: ``[B, M]`` int32, the parent of each node (-1 at the root).
        action_from_parent: ``[B, M]`` int32, the action that led to each node (-1 at the root).
        node_visits: ``[B, M]`` int32, ``N(n)``: 1 for the expansion plus one per simulation through it.
        node_values: ``[B, M]`` float32, ``V(n)``: the mean of the raw value and every return backed up.
        raw_values: ``[B, M]`` float32, the model's value of each node when it was expanded.
        children_index: ``[B, M, A]`` int32, the child node of each edge (-1: not expanded).
        children_visits: ``[B, M, A]`` int32, ``N(n, a)``.
        children_rewards: ``[B, M, A]`` float32, the model's reward on each edge.
        children_discounts: ``[B, M, A]`` float32, the discount on each edge (negated in zero-sum games).
        children_values: ``[B, M, A]`` float32, ``V(child)`` of each edge.
        prior_logits: ``[B, M, A]`` float32, the model's policy as normalised log-probabilities
            (as the model gave it, without root noise or root masks; -inf: never selected).
        prior: ``[B, M, A]`` float32, ``exp(prior_logits)``.
        embeddings: the latent state of every node, the model's structure with leaves ``[B, M, ...]``.
    """

    node_count: torch.Tensor
    parents: torch.Tensor
    action_from_parent: torch.Tensor
    node_visits: torch.Tensor
    node_values: torch.Tensor
    raw_values: torch.Tensor
    children_index: torch.Tensor
    children_visits: torch.Tensor
    children_rewards: torch.Tensor
    children_discounts: torch.Tensor
    children_values: torch.Tensor
    prior_logits: torch.Tensor
    prior: torch.Tensor
    embeddings: Any = dataclasses.field(repr=False)

    # ------------------------------------------------------------------ shape
    @property
    def batch_size(self) -> int:
        return int(self.parents.shape[0])

    @property
    def num_nodes(self) -> int:
        """``M``, the node slots per row (capacity, not the count in use)."""
        return int(self.parents.shape[1])

    @property
    def num_actions(self) -> int:
        return int(self.children_index.shape[2])

    # ------------------------------------------------------------------ reading
    def qvalues(self, node: int | torch.Tensor = 0) -> torch.Tensor:
        """``[B, A]`` Q-values ``r + d * V(child)`` of ``node`` (an int or ``[B]`` indices); 0 where unvisited."""
        rows = torch.arange(self.batch_size)
        idx = torch.as_tensor(node, dtype=torch.long).expand(self.batch_size)
        q = self.children_rewards[rows, idx] + self.children_discounts[rows, idx] * self.children_values[rows, idx]
        return torch.where(self.children_visits[rows, idx] > 0, q, torch.zeros_like(q))

    @property
    def root_visits(self) -> torch.Tensor:
        """``[B, A]`` visit counts of the root's children."""
        return self.children_visits[:, 0]

    # ------------------------------------------------------------------ reuse
    def subtree(self, action: torch.Tensor) -> Tree:
        """The subtree under each root's child ``action [B]``, renumbered with that child as node 0.

        Its statistics are kept as they are, so a search continued from it
        (``search(..., tree=subtree)``) starts where this one left the child. A row whose child was
        never expanded has ``node_count == 0``: the next search needs a fresh root for it.
        """
        action = torch.as_tensor(action).reshape(-1)
        if action.numel() != self.batch_size:
            raise ValueError(f"action must have shape [B] = [{self.batch_size}], got {tuple(action.shape)}")
        if action.dtype.is_floating_point or action.dtype == torch.bool:
            raise ValueError(f"action must hold integer actions, got dtype {action.dtype}")
        a = action.to(torch.int64).cpu()
        if ((a < 0) | (a >= self.num_actions)).any():
            raise ValueError(f"action must lie in [0, {self.num_actions - 1}], got {a.tolist()}")
        B, A = self.batch_size, self.num_actions
        counts = np.zeros(B, dtype=np.int32)
        m_old = self.num_nodes
        out = empty_arrays(B, m_old, A)
        source = np.full((B, m_old), -1, dtype=np.int64)
        _kernels.extract_subtree(
            a.numpy(), self.node_count.numpy(), *(getattr(self, f).numpy() for f in _NODE_FIELDS),
            *(getattr(self, f).numpy() for f in _EDGE_FIELDS),
            counts, *(out[f] for f in _NODE_FIELDS), *(out[f] for f in _EDGE_FIELDS), source,
        )
        m_new = max(1, int(counts.max()))
        out = {f: np.ascontiguousarray(out[f][:, :m_new]) for f in _NODE_FIELDS + _EDGE_FIELDS}
        source = source[:, :m_new]
        flat_src = torch.from_numpy(np.where(source >= 0, source, 0).reshape(-1))

        def gather(leaf: torch.Tensor) -> torch.Tensor:
            flat = leaf.reshape((B * m_old,) + tuple(leaf.shape[2:]))
            picked = flat.index_select(0, flat_src.to(flat.device))
            return picked.reshape((B, m_new) + tuple(leaf.shape[2:]))

        return Tree(
            node_count=torch.from_numpy(counts),
            embeddings=pytree.tree_map(gather, self.embeddings),
            **{f: torch.from_numpy(out[f]) for f in _NODE_FIELDS + _EDGE_FIELDS},
        )


def empty_arrays(B: int, M: int, A: int) -> dict[str, np.ndarray]:
    """Fresh statistics for ``B`` rows of ``M`` node slots: zeros, with every edge unexpanded.

    The statistics are packed by type and rank (``inode [INODE_SLOTS, B, M]``, ``fnode [FNODE_SLOTS, B, M]``,
    ``iedge [IEDGE_SLOTS, B, M, A]``, ``fedge [FEDGE_SLOTS, B, M, A]``, slots named in ``_kernels``) for the
    compiled walk; the returned dict holds the packs and, under each field's name, a view of its slot.
    """
    out: dict[str, np.ndarray] = {}
    for pack, (dtype, per_edge, slots) in _PACKS.items():
        out[pack] = np.zeros((len(slots), B, M) + ((A,) if per_edge else ()), dtype=dtype)
        for f, i in slots.items():
            out[f] = out[pack][i]
    out["children_index"].fill(-1)
    out["parents"].fill(-1)
    out["action_from_parent"].fill(-1)
    return out
