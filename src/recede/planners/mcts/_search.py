"""Batched MuZero MCTS and Gumbel MuZero over a recurrent (learned or exact) model.

A search sees only a recurrent function in MuZero's sense and the root's model output::

    recurrent(state, action [B]) -> (reward [B], discount [B], prior_logits [B, A], value [B], next_state)

``state`` is a tensor or a structure of tensors with the batch ``B`` leading. ``discount`` is the
model's discount on the edge (0 after a terminal state). In a two-player zero-sum game every value is
from the point of view of the player to move at that state; say so either by returning
``discount = -gamma`` (as mctx) or with ``zero_sum=True``, which negates the discount the model gives.

The search loops over simulations only; each simulation is one batched call of ``recurrent`` and one
call of a compiled (numba) walk over all ``B`` trees (``_kernels.step_*``), which reads the model's
answers in place in torch's memory (:class:`_Answers`). The root's preparation and the final choice are
one compiled call each (``_roots``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils import _pytree as pytree

from recede.planners.mcts import _kernels, _roots
from recede.planners.mcts._kernels import (
    ANS_DISCOUNT,
    ANS_DISCOUNT_STRIDE,
    ANS_LOGITS,
    ANS_LOGITS_STRIDE0,
    ANS_LOGITS_STRIDE1,
    ANS_NEXT_STATE,
    ANS_REWARD,
    ANS_REWARD_STRIDE,
    ANS_SLOTS,
    ANS_VALUE,
    ANS_VALUE_STRIDE,
    CFG_C1,
    CFG_C2,
    CFG_DISCOUNT_SIGN,
    CFG_MAX_DEPTH,
    CFG_MAXVISIT_INIT,
    CFG_MIXED,
    CFG_RESCALE,
    CFG_SLOTS,
    CFG_VALUE_SCALE,
    LEAF_NODE_FLAT,
    LEAF_PARENT_FLAT,
    LEAF_SLOTS,
    MINMAX_HIGH,
    MINMAX_LOW,
    ROOT_SLOTS,
)
from recede.planners.mcts._tree import _EDGE_FIELDS, _NODE_FIELDS, Tree, empty_arrays

__all__ = ["SearchResult", "MuZeroSearch", "GumbelMuZeroSearch", "Recurrent"]

Recurrent = Callable[[Any, torch.Tensor], tuple]

# placeholders for the compiled root kernels' unused inputs
_NO_F64 = np.zeros((1, 1), dtype=np.float64)
_NO_F32 = np.zeros((1, 1), dtype=np.float32)
_NO_BOOL = np.zeros(1, dtype=np.bool_)


@dataclass(frozen=True)
class SearchResult:
    """The outcome of one search over ``B`` roots.

    Attributes:
        action: ``[B]`` int64, the action to execute.
        action_weights: ``[B, A]`` the policy target: visit frequencies (MuZero) or the improved
            policy ``softmax(logits + completed Q)`` (Gumbel MuZero). Zero on invalid actions.
        root_value: ``[B]`` the root's value after the search (the mean of everything backed up).
        qvalues: ``[B, A]`` the root's Q-values ``r + d * V(child)``; 0 where a child was not visited.
        visit_counts: ``[B, A]`` int64, the root's visit counts (those of a reused subtree included).
        tree: the whole search tree; ``tree.subtree(action)`` warm-starts the next step.
        simulations: simulations run in this search.
        nonfinite: ``[B]`` int64, the model answers of this search with a NaN or infinite reward,
            discount or value, or NaN/``+inf`` logits; such values are backed up as 0 (logits: as
            the largest finite one), so the action and the policy target stay finite.
    """

    action: torch.Tensor
    action_weights: torch.Tensor
    root_value: torch.Tensor
    qvalues: torch.Tensor
    visit_counts: torch.Tensor
    tree: Tree
    simulations: int
    nonfinite: torch.Tensor


def _check_int(name: str, value: Any, low: int) -> int:
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    return int(value)


def _check_float(name: str, value: Any, *, low: float | None = None, high: float | None = None,
                 low_open: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low is not None and (v < low or (low_open and v == low)):
        raise ValueError(f"{name} must be {'>' if low_open else '>='} {low}, got {value!r}")
    if high is not None and v > high:
        raise ValueError(f"{name} must be <= {high}, got {value!r}")
    return v


def _root_shape(prior_logits: Any, value: Any, state: Any, tree: Any) -> tuple[bool, int, int, torch.device]:
    """Check a search's roots; returns ``(given, B, A, device)``: whether the model's root output
    (``prior_logits [B, A]``, ``value [B]``, ``state`` with leaves ``[B, ...]``) is given, else the tree's."""
    given = [x is not None for x in (prior_logits, value, state)]
    if any(given) and not all(given):
        raise ValueError("prior_logits, value and state must be given together (or all left out with tree)")
    if not any(given) and tree is None:
        raise ValueError("search needs the root's prior_logits, value and state (or a tree to continue)")
    if tree is not None and not isinstance(tree, Tree):
        raise TypeError(f"tree must be a recede Tree (result.tree.subtree(action)), got {type(tree).__name__}")
    if all(given):
        if not isinstance(prior_logits, torch.Tensor) or prior_logits.dim() != 2:
            raise ValueError(f"prior_logits must be a tensor of shape [B, A], got "
                             f"{getattr(prior_logits, 'shape', type(prior_logits).__name__)}")
        B, A = int(prior_logits.shape[0]), int(prior_logits.shape[1])
        if not isinstance(value, torch.Tensor) or tuple(value.shape) != (B,):
            raise ValueError(f"value must be a tensor of shape [B] = [{B}], got "
                             f"{getattr(value, 'shape', type(value).__name__)}")
        leaves = pytree.tree_leaves(state)
        if not leaves or not all(isinstance(x, torch.Tensor) for x in leaves):
            raise TypeError("state must be a tensor or a structure of tensors")
        for x in leaves:
            if x.dim() < 1 or x.shape[0] != B:
                raise ValueError(f"every leaf of state must have the batch B = {B} leading, got {tuple(x.shape)}")
        device = leaves[0].device
    else:
        B, A = tree.batch_size, tree.num_actions
        device = pytree.tree_leaves(tree.embeddings)[0].device
    if tree is not None and (tree.batch_size != B or tree.num_actions != A):
        raise ValueError(f"tree has B = {tree.batch_size}, A = {tree.num_actions}, but the root has "
                         f"B = {B}, A = {A}")
    if A < 1:
        raise ValueError("prior_logits must have at least one action (A >= 1)")
    return all(given), B, A, device


def _invalid_mask(invalid_actions: Any, B: int, A: int) -> np.ndarray:
    """``invalid_actions [B, A]`` (or None: all valid) as a bool array; every row needs a valid action."""
    if invalid_actions is None:
        return np.zeros((B, A), dtype=np.bool_)
    if not isinstance(invalid_actions, torch.Tensor) or tuple(invalid_actions.shape) != (B, A):
        raise ValueError(f"invalid_actions must be a bool tensor of shape [B, A] = [{B}, {A}], got "
                         f"{getattr(invalid_actions, 'shape', type(invalid_actions).__name__)}")
    invalid = invalid_actions.detach().cpu().to(torch.bool).numpy()
    if invalid.all(axis=1).any():
        rows = np.nonzero(invalid.all(axis=1))[0].tolist()
        raise ValueError(f"invalid_actions marks every action invalid in rows {rows}")
    return invalid


def _start_arrays(tree: Tree | None, B: int, M: int, A: int, given: bool) -> tuple[dict, np.ndarray, np.ndarray]:
    """The statistics of ``B`` rows of ``M`` node slots (see ``empty_arrays``), ``tree``'s copied in; returns
    them, ``node_count [B]`` and ``minmax [B, 2]`` (``+inf, -inf``: no Q seen)."""
    arrays = empty_arrays(B, M, A)
    node_count = np.ones(B, dtype=np.int32)
    minmax = np.empty((B, 2), dtype=np.float64)
    minmax[:, MINMAX_LOW], minmax[:, MINMAX_HIGH] = np.inf, -np.inf
    if tree is None:
        return arrays, node_count, minmax
    m_old = tree.num_nodes
    for f in _NODE_FIELDS + _EDGE_FIELDS:
        arrays[f][:, :m_old] = getattr(tree, f).numpy()
    node_count[:] = tree.node_count.numpy()
    empty_rows = node_count == 0
    if empty_rows.any() and not given:
        raise ValueError(f"tree rows {np.nonzero(empty_rows)[0].tolist()} have no subtree (their child "
                         "was never expanded): pass prior_logits, value and state for a fresh root")
    node_count[empty_rows] = 1
    if empty_rows.any():  # clear what an empty row may hold
        fresh = empty_arrays(1, M, A)
        for f in _NODE_FIELDS + _EDGE_FIELDS:
            arrays[f][empty_rows] = fresh[f][0]
    return arrays, node_count, minmax


class _Embeddings:
    """How latent states travel between the tree's store (``buffers``, leaves ``[B * M, ...]``) and the model.

    ``fast``: one float32 CPU tensor per node, moved by the compiled walk itself (``store``, gathered into
    fresh ``inputs`` rows); otherwise the driver moves them with ``index_select`` / ``index_copy_``.
    """

    def __init__(self, buffers: list[torch.Tensor], spec: Any, single: bool, fast: bool, device: torch.device,
                 tail: tuple[int, ...]) -> None:
        self.buffers, self.spec, self.single, self.fast, self.device = buffers, spec, single, fast, device
        self.on_cpu = device.type == "cpu"
        self.tail = tail
        if fast:
            self.store = buffers[0].view(buffers[0].shape[0], -1).numpy()
        else:
            self.store = np.zeros((1, 1), dtype=np.float32)

    @classmethod
    def build(cls, state: Any, tree: Tree | None, B: int, M: int, S: int, device: torch.device) -> _Embeddings:
        """The store of ``B * M`` node states for ``S`` simulations: ``tree``'s kept embeddings at their
        nodes and the roots' ``state`` (None: the tree's own roots) at node 0 of every row."""
        given = state is not None
        if given:
            root_leaves, spec = pytree.tree_flatten(state)
            tails = [tuple(x.shape[1:]) for x in root_leaves]
        else:
            root_leaves, spec = pytree.tree_flatten(tree.embeddings)
            tails = [tuple(x.shape[2:]) for x in root_leaves]
        old_leaves = pytree.tree_leaves(tree.embeddings) if tree is not None else None
        buffers = []
        for i, (leaf, tail) in enumerate(zip(root_leaves, tails, strict=True)):
            buf = torch.zeros((B * M,) + tail, dtype=leaf.dtype, device=device)
            if old_leaves is not None:
                old = old_leaves[i]
                if tuple(old.shape[2:]) != tail:
                    raise ValueError(f"tree embeddings have shape {tuple(old.shape[2:])} per node, but state "
                                     f"has {tail}")
                buf.view((B, M) + tail)[:, : old.shape[1]] = old.to(device)
            if given:
                buf.view((B, M) + tail)[:, 0] = leaf.detach().to(device)
            buffers.append(buf)
        single = isinstance(state if given else tree.embeddings, torch.Tensor)
        # a plain CPU float tensor per node: the compiled walk moves the embeddings itself
        fast = (single and device.type == "cpu" and buffers[0].dtype == torch.float32
                and len(tails[0]) >= 1 and S * B * int(np.prod(tails[0])) * buffers[0].element_size() <= 2**26)
        return cls(buffers, spec, single, fast, device, tails[0] if fast else ())

    def nodes(self, B: int, M: int) -> Any:
        """The node states as the root state's structure, leaves ``[B, M, ...]``."""
        return pytree.tree_unflatten([b.view((B, M) + tuple(b.shape[1:])) for b in self.buffers], self.spec)

    def fresh_inputs(self, n: int) -> tuple[torch.Tensor | None, np.ndarray]:
        """``n`` rows the walk fills with parents' states (``[n, *tail]`` and its ``[n, D]`` numpy view):
        fresh each search, so a ``recurrent`` that keeps its input keeps what it saw."""
        if not self.fast:
            return None, np.zeros((max(n, 1), 1), dtype=np.float32)
        t = torch.empty((n,) + self.tail, dtype=self.buffers[0].dtype)
        return t, t.view(n, -1).numpy()

    def gather(self, parent_flat: torch.Tensor) -> Any:
        idx = parent_flat if self.on_cpu else parent_flat.to(self.device)
        if self.single:
            return self.buffers[0].index_select(0, idx)
        return pytree.tree_unflatten([b.index_select(0, idx) for b in self.buffers], self.spec)

    def scatter(self, leaf_flat: torch.Tensor, nxt: Any) -> None:
        idx = leaf_flat if self.on_cpu else leaf_flat.to(self.device)
        if self.single:
            self.buffers[0].index_copy_(0, idx, nxt)
        else:
            for b, x in zip(self.buffers, pytree.tree_leaves(nxt), strict=True):
                b.index_copy_(0, idx, x)


class _Answers:
    """Hands ``recurrent``'s answers to the compiled walk without copies: the addresses and strides of
    float32 CPU tensors (``_kernels._answer_views`` reads them in place). Other dtypes or devices are
    converted first; the tensors are kept alive here until the next answer replaces them.
    """

    def __init__(self, A: int, spec: Any, buffers: list[torch.Tensor], fast: bool) -> None:
        self.A, self.spec, self.buffers, self.fast = A, spec, buffers, fast
        self.tail = tuple(buffers[0].shape[1:]) if fast else ()
        self.buf = np.zeros(ANS_SLOTS, dtype=np.int64)
        self.keep: tuple = ()

    def load(self, out: Any, n: int) -> np.ndarray:
        """Check ``out`` for ``n`` roots and return the ``answers`` array of the walk."""
        f32 = torch.float32
        try:
            r, d, lg, v, ns = out
            ok = (r.shape == (n,) and d.shape == (n,) and v.shape == (n,) and lg.shape == (n, self.A)
                  and r.dtype == f32 and d.dtype == f32 and lg.dtype == f32 and v.dtype == f32
                  and r.is_cpu and d.is_cpu and lg.is_cpu and v.is_cpu
                  and (not self.fast or (ns.shape[0] == n and ns.shape[1:] == self.tail and ns.dtype == f32
                                         and ns.is_cpu and ns.is_contiguous())))
        except (TypeError, ValueError, AttributeError):
            ok = False
        if not ok:  # the slow path: raise on a wrong structure, shape or type, else convert
            _Search._check_output(out, n, self.A, self.spec, self.buffers)
            r, d, lg, v, ns = out
            r, d, lg, v = (x.detach().to("cpu", f32) for x in (r, d, lg, v))
            if self.fast:
                ns = ns.detach().to("cpu", f32).contiguous()
        b = self.buf
        b[ANS_REWARD], b[ANS_REWARD_STRIDE] = r.data_ptr(), r.stride(0)
        b[ANS_DISCOUNT], b[ANS_DISCOUNT_STRIDE] = d.data_ptr(), d.stride(0)
        b[ANS_LOGITS], b[ANS_LOGITS_STRIDE0], b[ANS_LOGITS_STRIDE1] = lg.data_ptr(), lg.stride(0), lg.stride(1)
        b[ANS_VALUE], b[ANS_VALUE_STRIDE] = v.data_ptr(), v.stride(0)
        if self.fast:
            b[ANS_NEXT_STATE] = ns.data_ptr()
        self.keep = (r, d, lg, v, ns)
        return b


class _Search:
    """What both searches share: settings, seeding, root preparation and the simulation loop."""

    _mode: int

    def __init__(self, *, num_simulations: int, max_depth: int | None, zero_sum: bool,
                 seed: int | None) -> None:
        self.num_simulations = _check_int("num_simulations", num_simulations, 1)
        self.max_depth = None if max_depth is None else _check_int("max_depth", max_depth, 1)
        if not isinstance(zero_sum, bool):
            raise ValueError(f"zero_sum must be a bool, got {zero_sum!r}")
        self.zero_sum = zero_sum
        if seed is not None and not isinstance(seed, (int, np.integer)):
            raise ValueError(f"seed must be an int or None, got {seed!r}")
        self.seed = seed
        self._generator: torch.Generator | None = None
        # resolved once: the hot loop reads these
        self._qnorm = _kernels.QNORM_TREE
        self._c1 = self._c2 = 1.0
        self._value_scale, self._maxvisit_init, self._rescale, self._mixed = 0.1, 50.0, True, True
        self._rounds = False  # Gumbel: one model call per sequential-halving round

    # ------------------------------------------------------------------ randomness
    @property
    def generator(self) -> torch.Generator:
        """The search's CPU generator (seeded from ``seed`` on first use): same seed, same searches."""
        if self._generator is None:
            g = torch.Generator()
            if self.seed is None:
                g.seed()
            else:
                g.manual_seed(int(self.seed))
            self._generator = g
        return self._generator

    def shift(self, result: SearchResult, action: torch.Tensor | None = None) -> Tree:
        """The warm start of the next step: the subtree under ``action`` (default: ``result.action``)."""
        return result.tree.subtree(result.action if action is None else action)

    # ------------------------------------------------------------------ hooks
    def _root_draws(self, B: int, A: int) -> tuple[np.ndarray, np.ndarray]:
        """The root's random draws ``(gamma, exp_draws)`` (see ``_roots``), ``[B, A]`` float64 or placeholders."""
        raise NotImplementedError

    def _finish(self, arrays: dict, root: np.ndarray, completed: np.ndarray, new_visits: np.ndarray,
                invalid: np.ndarray, action: np.ndarray, weights: np.ndarray) -> None:
        """Fill ``action [B]`` and the policy target ``weights [B, A]`` after the simulations."""
        raise NotImplementedError

    # ------------------------------------------------------------------ the search
    def search(
        self,
        recurrent: Recurrent,
        prior_logits: torch.Tensor | None = None,
        value: torch.Tensor | None = None,
        state: Any = None,
        *,
        invalid_actions: torch.Tensor | None = None,
        tree: Tree | None = None,
    ) -> SearchResult:
        """Run ``S = num_simulations`` simulations from ``B`` roots and choose an action for each.

        Args:
            recurrent: ``recurrent(state, action [B]) -> (reward [B], discount [B], prior_logits [B, A],
                value [B], next_state)``, called once per simulation for all ``B`` roots.
            prior_logits: ``[B, A]`` the model's policy logits at the roots.
            value: ``[B]`` the model's value of the roots.
            state: the roots' latent states (a tensor or structure of tensors, leaves ``[B, ...]``).
            invalid_actions: ``[B, A]`` bool, True where an action is illegal at the root (per row).
            tree: a warm start, ``previous_result.tree.subtree(action)``. Its statistics are kept. If
                ``prior_logits``, ``value`` and ``state`` are given too, they replace the subtree
                root's model output (e.g. the encoding of the real observation); if they are left
                out, the subtree's own (imagined) root is searched, and every row needs one.

        Returns:
            A :class:`SearchResult`.
        """
        given, B, A, device = _root_shape(prior_logits, value, state, tree)
        invalid = _invalid_mask(invalid_actions, B, A)
        S = self.num_simulations
        M = max(0 if tree is None else int(tree.node_count.max()), 1) + S  # the kept nodes, one per simulation
        arrays, node_count, minmax = _start_arrays(tree, B, M, A, given)
        with torch.no_grad():
            root, considered = self._prepare_root(arrays, prior_logits, value, tree, invalid, given)
            table = self._table()
            new_visits = np.zeros((B, A), dtype=np.int32)
            if self._qnorm == _kernels.QNORM_TREE and tree is not None:
                _kernels.recompute_minmax(node_count, arrays["iedge"], arrays["fedge"], minmax)
            move = _Embeddings.build(state if given else None, tree, B, M, S, device)
            cfg = self._config(M)
            packs = (arrays["inode"], arrays["fnode"], arrays["iedge"], arrays["fedge"], node_count, minmax, root,
                     new_visits, considered, table)
            nonfinite = self._run(recurrent, packs, move, B, A, S, cfg)
            return self._result(arrays, node_count, root, new_visits, invalid, cfg, move, S, nonfinite)

    __call__ = search

    # ------------------------------------------------------------------ the steps of a search
    def _prepare_root(self, arrays: dict, prior_logits: torch.Tensor | None, value: torch.Tensor | None,
                      tree: Tree | None, invalid: np.ndarray, given: bool) -> tuple[np.ndarray, np.ndarray]:
        """Write the roots into ``arrays`` (the model's ``prior_logits [B, A]``, ``value [B]`` if ``given``)
        and draw their noise; returns the search-time prior ``root [ROOT_SLOTS, B, A]`` and ``considered [B]``,
        Gumbel's candidates per row."""
        B, A = invalid.shape
        if given:
            logits_np = prior_logits.detach().to("cpu", torch.float32).numpy()
            value_np = value.detach().to("cpu", torch.float32).numpy()
            fresh_rows = np.ones(B, dtype=np.bool_) if tree is None else (tree.node_count.numpy() == 0)
        else:
            logits_np, value_np, fresh_rows = _NO_F32, _NO_F32[0], _NO_BOOL
        gamma, exp_draws = self._root_draws(B, A)
        root = np.empty((ROOT_SLOTS, B, A), dtype=np.float32)
        considered = np.empty(B, dtype=np.int64)
        bad = _roots.prepare_root(given, logits_np, value_np, fresh_rows, invalid, self._mode == _kernels.MODE_PUCT,
                                  getattr(self, "dirichlet_fraction", 0.0), gamma, getattr(self, "gumbel_scale", 0.0),
                                  exp_draws, self._max_considered(), arrays["inode"], arrays["fnode"],
                                  arrays["iedge"], arrays["fedge"], root, considered)
        if bad:
            raise ValueError("value must be finite at every root")
        return root, considered

    def _config(self, M: int) -> np.ndarray:
        """The settings the compiled walk reads, ``cfg [CFG_SLOTS]`` float64, for ``M`` node slots per row."""
        cfg = np.empty(CFG_SLOTS, dtype=np.float64)
        cfg[CFG_C1], cfg[CFG_C2] = self._c1, self._c2
        cfg[CFG_VALUE_SCALE], cfg[CFG_MAXVISIT_INIT] = self._value_scale, self._maxvisit_init
        cfg[CFG_RESCALE], cfg[CFG_MIXED] = float(self._rescale), float(self._mixed)
        cfg[CFG_DISCOUNT_SIGN] = -1.0 if self.zero_sum else 1.0
        cfg[CFG_MAX_DEPTH] = float(M + 1 if self.max_depth is None else self.max_depth)
        return cfg

    def _run(self, recurrent: Recurrent, packs: tuple, move: _Embeddings, B: int, A: int, S: int,
             cfg: np.ndarray) -> np.ndarray:
        """The ``S`` simulations of ``B`` roots; returns ``nonfinite [B]``, the non-finite answers per row."""
        tmp = np.zeros(A, dtype=np.float64)
        nonfinite = np.zeros(B, dtype=np.int64)
        simulate = self._simulate_rounds if self._rounds else self._simulate
        simulate(recurrent, packs, move, B, A, S, cfg, tmp, nonfinite)
        return nonfinite

    def _result(self, arrays: dict, node_count: np.ndarray, root: np.ndarray, new_visits: np.ndarray,
                invalid: np.ndarray, cfg: np.ndarray, move: _Embeddings, S: int,
                nonfinite: np.ndarray) -> SearchResult:
        """The chosen ``action [B]``, the policy target ``[B, A]`` and the root's summary, with the tree."""
        B, A = invalid.shape
        M = arrays["parents"].shape[1]
        qvalues = np.empty((B, A), dtype=np.float32)
        completed = np.empty((B, A), dtype=np.float32)
        _kernels.root_summary(arrays["fnode"], arrays["iedge"], arrays["fedge"], root, cfg, qvalues, completed)
        action = np.empty(B, dtype=np.int64)
        weights = np.empty((B, A), dtype=np.float32)
        self._finish(arrays, root, completed, new_visits, invalid, action, weights)
        result_tree = Tree(node_count=torch.from_numpy(node_count), embeddings=move.nodes(B, M),
                           **{f: torch.from_numpy(arrays[f]) for f in _NODE_FIELDS + _EDGE_FIELDS})
        return SearchResult(
            action=torch.from_numpy(action),
            action_weights=torch.from_numpy(weights),
            root_value=torch.from_numpy(arrays["node_values"][:, 0].copy()),
            qvalues=torch.from_numpy(qvalues),
            visit_counts=torch.from_numpy(arrays["children_visits"][:, 0].astype(np.int64)),
            tree=result_tree,
            simulations=S,
            nonfinite=torch.from_numpy(nonfinite),
        )

    # ------------------------------------------------------------------ the simulation loops
    def _simulate(self, recurrent: Recurrent, packs: tuple, move: _Embeddings, B: int, A: int, S: int,
                  cfg: np.ndarray, tmp: np.ndarray, nonfinite: np.ndarray) -> None:
        """One simulation per model call, each for all ``B`` roots."""
        leaf = np.zeros((LEAF_SLOTS, B), dtype=np.int64)
        actions = np.zeros((S, B), dtype=np.int64)  # one row per simulation: what recurrent saw stays
        action_rows = torch.from_numpy(actions).unbind(0)
        parent_flat_t = torch.from_numpy(leaf[LEAF_PARENT_FLAT])
        leaf_flat_t = torch.from_numpy(leaf[LEAF_NODE_FLAT])
        inputs_t, flat_inputs = move.fresh_inputs(S * B)
        fast, store, on_cpu, device = move.fast, move.store, move.on_cpu, move.device
        if fast:
            inputs = flat_inputs.reshape(S, B, -1)
            input_rows = inputs_t.view((S, B) + move.tail).unbind(0)
        else:
            inputs = flat_inputs.reshape(1, 1, -1).repeat(S, axis=0)
        answers = _Answers(A, move.spec, move.buffers, fast)
        step = _kernels.step_for(self._mode, self._qnorm)
        step(*packs, False, answers.buf, leaf, actions[0], fast, store, inputs[0], True, 0, cfg, tmp, nonfinite)
        for k in range(S):
            act = action_rows[k] if on_cpu else action_rows[k].to(device)
            st = input_rows[k] if fast else move.gather(parent_flat_t)
            out = recurrent(st, act)
            if k == 0:
                self._check_output(out, B, A, move.spec, move.buffers)
            if not fast:
                move.scatter(leaf_flat_t, out[4])
            k1 = k + 1 if k + 1 < S else k
            step(*packs, True, answers.load(out, B), leaf, actions[k1], fast, store, inputs[k1], k + 1 < S, k + 1,
                 cfg, tmp, nonfinite)

    def _simulate_rounds(self, recurrent: Recurrent, packs: tuple, move: _Embeddings, B: int, A: int, S: int,
                         cfg: np.ndarray, tmp: np.ndarray, nonfinite: np.ndarray) -> None:
        """One sequential-halving round per model call (Gumbel): up to ``considered`` leaves per root."""
        W = max(1, min(A, self._max_considered()))
        leaf = np.zeros((LEAF_SLOTS, B * W), dtype=np.int64)
        slot_row = np.zeros(B * W, dtype=np.int64)
        actions = np.zeros(B * S, dtype=np.int64)  # consecutive slices per call: what recurrent saw stays
        actions_t = torch.from_numpy(actions)
        order = np.zeros(A, dtype=np.int64)
        scores = np.zeros(A, dtype=np.float64)
        sims_done = np.zeros(B, dtype=np.int64)
        inputs_t, inputs = move.fresh_inputs(B * S)
        fast, store, on_cpu, device = move.fast, move.store, move.on_cpu, move.device
        answers = _Answers(A, move.spec, move.buffers, fast)
        step = _kernels.step_gumbel_rounds
        off = 0
        n = step(*packs, sims_done, 0, answers.buf, leaf, slot_row, actions, fast, store, inputs, True, cfg, tmp,
                 order, scores, nonfinite)
        first = True
        while n > 0:
            act = actions_t[off:off + n]
            act = act if on_cpu else act.to(device)
            st = inputs_t[off:off + n] if fast else move.gather(torch.from_numpy(leaf[LEAF_PARENT_FLAT, :n]))
            out = recurrent(st, act)
            if first:
                self._check_output(out, n, A, move.spec, move.buffers)
                first = False
            if not fast:
                move.scatter(torch.from_numpy(leaf[LEAF_NODE_FLAT, :n]), out[4])
            ans = answers.load(out, n)
            off += n
            n = step(*packs, sims_done, n, ans, leaf, slot_row, actions[off:], fast, store,
                     inputs[off:] if fast else inputs, True, cfg, tmp, order, scores, nonfinite)

    # ------------------------------------------------------------------ helpers
    def _max_considered(self) -> int:
        return 1

    def _table(self) -> np.ndarray:
        return np.zeros((2, 1), dtype=np.int32)

    @staticmethod
    def _check_output(out: Any, B: int, A: int, spec: Any, buffers: list[torch.Tensor]) -> None:
        if not isinstance(out, (tuple, list)) or len(out) != 5:
            raise ValueError("recurrent must return (reward [B], discount [B], prior_logits [B, A], value [B], "
                             f"next_state), got {type(out).__name__}"
                             + (f" of length {len(out)}" if isinstance(out, (tuple, list)) else ""))
        reward, discount, logits, val, nxt = out
        for name, x, shape in (("reward", reward, (B,)), ("discount", discount, (B,)),
                               ("prior_logits", logits, (B, A)), ("value", val, (B,))):
            if not isinstance(x, torch.Tensor) or tuple(x.shape) != shape:
                raise ValueError(f"recurrent's {name} must be a tensor of shape {list(shape)}, got "
                                 f"{getattr(x, 'shape', type(x).__name__)}")
            if not x.dtype.is_floating_point:
                raise ValueError(f"recurrent's {name} must be a floating-point tensor, got {x.dtype}")
        leaves, nspec = pytree.tree_flatten(nxt)
        if nspec != spec or len(leaves) != len(buffers):
            raise ValueError("recurrent's next_state must have the structure of the root state")
        for x, b in zip(leaves, buffers, strict=True):
            if tuple(x.shape) != (B,) + tuple(b.shape[1:]):
                raise ValueError(f"recurrent's next_state leaf must have shape {[B] + list(b.shape[1:])}, "
                                 f"got {tuple(x.shape)}")


class MuZeroSearch(_Search):
    """MuZero's MCTS (Schrittwieser et al. 2020), batched over ``B`` roots.

    Selection maximises pUCT::

        Q̄(s, a) + P(s, a) · sqrt(N(s)) / (1 + N(s, a)) · (c1 + log((N(s) + c2 + 1) / c2))

    where ``N(s)`` counts the node's expansion and every simulation through it (as mctx), and ``Q̄``
    is the Q-value normalised to [0, 1] by the lowest and highest Q seen in the whole tree (MuZero's
    min-max statistics, ``q_normalization="tree"``) or by the node's value and its children's Q
    (mctx's default, ``"siblings"``); an unvisited child scores ``Q̄ = 0``. Dirichlet noise is mixed
    into the root's prior over its valid actions. Ties go to the lower action index.

    Args:
        num_simulations: simulations per search (model calls, each for all ``B`` roots).
        pb_c_init: ``c1``.
        pb_c_base: ``c2``.
        dirichlet_alpha: concentration of the root noise.
        dirichlet_fraction: weight of the noise in the root prior (0: none, for evaluation).
        temperature: the action is sampled ∝ ``visits^(1 / temperature)``; 0 takes the most visited
            (ties to the lower index).
        q_normalization: ``"tree"`` (MuZero) or ``"siblings"`` (mctx).
        zero_sum: two players alternate; negate the model's discount so that values flip sign per ply.
        max_depth: the deepest a simulation walks (None: no limit beyond the tree).
        seed: seeds the search's ``torch.Generator`` (noise and sampling): same seed, same searches.
    """

    _mode = _kernels.MODE_PUCT

    def __init__(
        self,
        *,
        num_simulations: int,
        pb_c_init: float = 1.25,
        pb_c_base: float = 19652.0,
        dirichlet_alpha: float = 0.3,
        dirichlet_fraction: float = 0.25,
        temperature: float = 1.0,
        q_normalization: str = "tree",
        zero_sum: bool = False,
        max_depth: int | None = None,
        seed: int | None = 0,
    ) -> None:
        super().__init__(num_simulations=num_simulations, max_depth=max_depth, zero_sum=zero_sum, seed=seed)
        self.pb_c_init = _check_float("pb_c_init", pb_c_init, low=0.0)
        self.pb_c_base = _check_float("pb_c_base", pb_c_base, low=0.0, low_open=True)
        self.dirichlet_alpha = _check_float("dirichlet_alpha", dirichlet_alpha, low=0.0, low_open=True)
        self.dirichlet_fraction = _check_float("dirichlet_fraction", dirichlet_fraction, low=0.0, high=1.0)
        self.temperature = _check_float("temperature", temperature, low=0.0)
        choices = {"tree": _kernels.QNORM_TREE, "siblings": _kernels.QNORM_SIBLINGS}
        if q_normalization not in choices:
            raise ValueError(f"q_normalization must be one of {sorted(choices)}, got {q_normalization!r}")
        self.q_normalization = q_normalization
        self._qnorm = choices[q_normalization]
        self._c1, self._c2 = self.pb_c_init, self.pb_c_base

    def _root_draws(self, B: int, A: int) -> tuple[np.ndarray, np.ndarray]:
        if self.dirichlet_fraction == 0:
            return _NO_F64, _NO_F64
        alpha = torch.full((B, A), self.dirichlet_alpha, dtype=torch.float64)
        return torch._standard_gamma(alpha, generator=self.generator).numpy(), _NO_F64

    def _finish(self, arrays, root, completed, new_visits, invalid, action, weights):
        B, A = invalid.shape
        draws = _NO_F64
        if self.temperature != 0:  # torch.multinomial's own draws for one sample: argmax(p / Exp(1))
            draws = torch.empty(B, A, dtype=torch.float64).exponential_(generator=self.generator).numpy()
        _roots.finish_puct(arrays["iedge"], invalid, self.temperature, draws, weights, action)


class GumbelMuZeroSearch(_Search):
    """Gumbel MuZero (Danihelka et al. 2022, "Policy improvement by planning with Gumbel"), batched.

    At the root, Gumbel-top-k picks ``min(max_considered_actions, valid actions)`` candidates and
    sequential halving spreads the simulations over them, keeping the half with the highest
    ``g + logits + σ(q̂)`` after each phase; below the root, the deterministic selection
    ``argmax(π'(a) - N(s, a) / (1 + N(s)))`` with ``π' = softmax(logits + σ(q̂))``. ``q̂`` is the
    completed Q (unvisited actions take the mixed value estimate) and ``σ(q̂) = (maxvisit_init +
    max_b N(s, b)) · value_scale · q̂`` after rescaling ``q̂`` to [0, 1] among the node's actions.
    The action is the best of the most-visited candidates; the training target is the improved policy
    ``softmax(logits + σ(q̂))`` at the root. It works from 2 simulations on.

    With a warm start (``tree=``), sequential halving counts only this search's visits; the Q-values
    use everything the subtree holds.

    A round of sequential halving visits each surviving root action once, down disjoint subtrees, so
    with ``batched_rounds`` (the default) the whole round is one call of ``recurrent`` with up to
    ``B * max_considered_actions`` rows: 50 simulations over 9 candidates take 19 model calls, not 50.
    The tree is the one simulations taken one at a time build, but for one detail: a round's actions
    are ranked by their scores at the round's start (the paper's halving), where mctx re-ranks after
    each simulation (``batched_rounds=False`` reproduces mctx's visit counts exactly).

    Args:
        num_simulations: simulations per search.
        max_considered_actions: ``k`` of Gumbel-top-k.
        gumbel_scale: scale of the root's Gumbel noise (0: deterministic, e.g. for evaluation).
        value_scale: a constant of the σ transform.
        maxvisit_init: a constant of the σ transform.
        rescale_values: rescale the completed Q to [0, 1] among a node's actions before σ.
        use_mixed_value: complete unvisited Q with the mixed value (else with the node's value).
        batched_rounds: evaluate each sequential-halving round in one model call (see above).
        zero_sum: two players alternate; negate the model's discount so that values flip sign per ply.
        max_depth: the deepest a simulation walks (None: no limit beyond the tree).
        seed: seeds the search's ``torch.Generator``: same seed, same searches.
    """

    _mode = _kernels.MODE_GUMBEL

    def __init__(
        self,
        *,
        num_simulations: int,
        max_considered_actions: int = 16,
        gumbel_scale: float = 1.0,
        value_scale: float = 0.1,
        maxvisit_init: float = 50.0,
        rescale_values: bool = True,
        use_mixed_value: bool = True,
        batched_rounds: bool = True,
        zero_sum: bool = False,
        max_depth: int | None = None,
        seed: int | None = 0,
    ) -> None:
        super().__init__(num_simulations=num_simulations, max_depth=max_depth, zero_sum=zero_sum, seed=seed)
        if not isinstance(batched_rounds, bool):
            raise ValueError(f"batched_rounds must be a bool, got {batched_rounds!r}")
        self.batched_rounds = self._rounds = batched_rounds
        self.max_considered_actions = _check_int("max_considered_actions", max_considered_actions, 1)
        self.gumbel_scale = _check_float("gumbel_scale", gumbel_scale, low=0.0)
        self.value_scale = _check_float("value_scale", value_scale, low=0.0)
        self.maxvisit_init = _check_float("maxvisit_init", maxvisit_init, low=0.0)
        for name, v in (("rescale_values", rescale_values), ("use_mixed_value", use_mixed_value)):
            if not isinstance(v, bool):
                raise ValueError(f"{name} must be a bool, got {v!r}")
        self.rescale_values, self.use_mixed_value = rescale_values, use_mixed_value
        self._value_scale, self._maxvisit_init = self.value_scale, self.maxvisit_init
        self._rescale, self._mixed = rescale_values, use_mixed_value
        self._qnorm = _kernels.QNORM_SIBLINGS  # no tree-wide statistics to keep
        self._table_cache = _kernels.considered_visits_table(self.max_considered_actions, self.num_simulations)

    def _root_draws(self, B: int, A: int) -> tuple[np.ndarray, np.ndarray]:
        if self.gumbel_scale == 0:
            return _NO_F64, _NO_F64
        return _NO_F64, torch.empty(B, A, dtype=torch.float64).exponential_(generator=self.generator).numpy()

    def _max_considered(self) -> int:
        return self.max_considered_actions

    def _table(self) -> np.ndarray:
        return self._table_cache

    def _finish(self, arrays, root, completed, new_visits, invalid, action, weights):
        _roots.finish_gumbel(root, completed, new_visits, invalid, weights, action)
