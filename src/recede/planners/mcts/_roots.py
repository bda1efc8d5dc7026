"""The root's side of a search, compiled with numba: its statistics and search-time prior before the
simulations, the chosen action and the policy target after them.

A search of ``B`` small roots would otherwise spend more time in two dozen tiny tensor operations than in
the tree walk; here each side is one compiled call. Random draws stay with the search's
``torch.Generator`` (made in the driver, in the order the search has always drawn them) so that a seed
gives the same searches as before: ``gamma [B, A]`` standard-gamma draws for Dirichlet noise,
``exp_draws [B, A]`` Exp(1) draws for the Gumbel noise (``g = -scale * log(e)``) or for sampling the
action (``argmax(p / e)``, which is how ``torch.multinomial`` draws one sample).

Array layout as in ``_kernels`` (whose constants name the slots): the packed statistics ``inode``,
``fnode``, ``iedge``, ``fedge``; ``root [ROOT_SLOTS, B, A]`` float32 holds the search-time root log-prior,
prior and Gumbel noise.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from recede.planners.mcts._kernels import IEDGE_VISITS, ROOT_GUMBEL, ROOT_LOGITS, ROOT_PRIOR, _unpack

__all__ = ["prepare_root", "finish_puct", "finish_gumbel"]

_F32_LOWEST = -3.4028234663852886e38  # what nan_to_num makes of -inf in float32
_LOW_LOGIT = -1e9


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _log_softmax(x, out):
    """``out = log_softmax(x)`` over one row (float64 work, ``-inf`` entries stay ``-inf``)."""
    A = x.shape[0]
    m = -np.inf
    for a in range(A):
        if x[a] > m:
            m = x[a]
    tot = 0.0
    for a in range(A):
        tot += math.exp(x[a] - m)
    lse = m + math.log(tot)
    for a in range(A):
        out[a] = x[a] - lse


@njit(cache=True, nogil=True, error_model="numpy")
def prepare_root(given, logits, value, fresh, invalid, puct, fraction, gamma, gumbel_scale, exp_draws,
                 max_considered, inode, fnode, iedge, fedge, root, considered):
    """Write the roots' statistics and search-time prior; returns how many root values are non-finite.

    ``given``: the model's ``logits [B, A]`` / ``value [B]`` are the roots' (a fresh root, or the real
    observation's encoding over a kept subtree; ``fresh [B]`` marks rows without a kept subtree); else the
    kept roots' stored prior is searched. The clean prior (``NaN``/``+inf`` logits read as 0) is stored in
    the tree; the search-time prior masks ``invalid [B, A]`` and, for pUCT with ``fraction > 0``, mixes in
    Dirichlet noise from ``gamma``; Gumbel's noise is ``-gumbel_scale * log(exp_draws)``.
    ``considered [B]`` receives ``min(valid actions, max_considered)``.
    """
    B = invalid.shape[0]
    A = invalid.shape[1]
    x = np.empty(A, dtype=np.float64)
    y = np.empty(A, dtype=np.float64)
    bad = 0
    (_, _, node_visits, node_values, raw_values, _, children_visits, children_rewards, children_discounts,
     children_values, prior_logits, prior) = _unpack(inode, fnode, iedge, fedge)
    for b in range(B):
        if given:
            for a in range(A):
                v = np.float64(logits[b, a])
                if math.isnan(v) or v == np.inf:
                    v = 0.0
                elif v == -np.inf:
                    v = _F32_LOWEST
                x[a] = v
            _log_softmax(x, y)
            for a in range(A):
                lg = np.float32(y[a])
                prior_logits[b, 0, a] = lg
                prior[b, 0, a] = np.float32(math.exp(np.float64(lg)))
            v0 = value[b]
            if not math.isfinite(v0):
                bad += 1
            raw_values[b, 0] = v0
            if fresh[b]:
                node_visits[b, 0] = 1
            # a kept root's value: the mean of its new raw value and every return backed up into it
            n_children = 0.0
            backed = 0.0
            for a in range(A):
                cv = np.float64(children_visits[b, 0, a])
                q = children_rewards[b, 0, a] + children_discounts[b, 0, a] * children_values[b, 0, a]
                n_children += cv
                backed += cv * np.float64(q)
            node_values[b, 0] = (np.float64(v0) + backed) / (1.0 + n_children)
            node_visits[b, 0] = max(node_visits[b, 0], 1 + int(n_children))
        valid = 0
        for a in range(A):
            if invalid[b, a]:
                x[a] = -np.inf
            else:
                x[a] = np.float64(prior_logits[b, 0, a])
                valid += 1
        considered[b] = min(valid, max_considered)
        _log_softmax(x, y)
        if puct and fraction > 0.0:
            g_sum = 0.0
            for a in range(A):
                if not invalid[b, a]:
                    g_sum += gamma[b, a]
            for a in range(A):
                if invalid[b, a]:
                    root[ROOT_LOGITS, b, a] = -np.inf
                    root[ROOT_PRIOR, b, a] = 0.0
                    continue
                noise = gamma[b, a] / max(g_sum, 1e-300) if g_sum > 0.0 else 1.0 / valid
                p = np.float32((1.0 - fraction) * np.float64(np.float32(math.exp(y[a]))) + fraction * noise)
                root[ROOT_LOGITS, b, a] = np.float32(math.log(p)) if p > 0.0 else -np.inf
                root[ROOT_PRIOR, b, a] = p
        else:
            for a in range(A):
                lg = np.float32(y[a])
                root[ROOT_LOGITS, b, a] = lg
                root[ROOT_PRIOR, b, a] = np.float32(math.exp(np.float64(lg)))
        for a in range(A):
            root[ROOT_GUMBEL, b, a] = (np.float32(-gumbel_scale * math.log(exp_draws[b, a])) if gumbel_scale > 0.0
                                       else 0.0)
    return bad


@njit(cache=True, nogil=True, error_model="numpy")
def finish_puct(iedge, invalid, temperature, exp_draws, weights, action):
    """MuZero's choice: ``weights [B, A]`` the root's visit frequencies; ``action [B]`` the most visited
    (``temperature == 0``, ties to the lower index) or sampled ``∝ visits^(1/temperature)`` with ``exp_draws``."""
    B = invalid.shape[0]
    A = invalid.shape[1]
    visits = iedge[IEDGE_VISITS]
    for b in range(B):
        tot = 0.0
        for a in range(A):
            tot += visits[b, 0, a]
        best = -np.inf
        best_a = 0
        if temperature == 0.0:
            for a in range(A):
                weights[b, a] = np.float32(visits[b, 0, a] / tot)
                s = -1.0 if invalid[b, a] else np.float64(visits[b, 0, a])
                if s > best:
                    best = s
                    best_a = a
        else:
            m = -np.inf
            for a in range(A):
                w = visits[b, 0, a] / tot
                weights[b, a] = np.float32(w)
                if w > 0.0:
                    m = max(m, math.log(w) / temperature)
            for a in range(A):
                w = visits[b, 0, a] / tot
                s = math.exp(math.log(w) / temperature - m) / exp_draws[b, a] if w > 0.0 else 0.0
                if s > best:
                    best = s
                    best_a = a
        action[b] = best_a


@njit(cache=True, nogil=True, error_model="numpy")
def finish_gumbel(root, completed, new_visits, invalid, weights, action):
    """Gumbel MuZero's choice: ``action [B]`` the best ``g + logits + σ(q̂)`` among the most-visited valid
    actions (ties to the lower index); ``weights [B, A]`` the improved policy ``softmax(logits + σ(q̂))``."""
    B = invalid.shape[0]
    A = invalid.shape[1]
    x = np.empty(A, dtype=np.float64)
    y = np.empty(A, dtype=np.float64)
    for b in range(B):
        most = -1
        for a in range(A):
            if not invalid[b, a] and new_visits[b, a] > most:
                most = new_visits[b, a]
        best = -np.inf
        best_a = 0
        for a in range(A):
            lg = np.float64(root[ROOT_LOGITS, b, a])
            cq = np.float64(completed[b, a])
            if invalid[b, a]:
                x[a] = -np.inf
                continue
            x[a] = lg + cq
            if new_visits[b, a] == most:
                s = max(np.float64(root[ROOT_GUMBEL, b, a]) + lg + cq, _LOW_LOGIT)
                if s > best:
                    best = s
                    best_a = a
        _log_softmax(x, y)
        for a in range(A):
            weights[b, a] = np.float32(math.exp(y[a]))
        action[b] = best_a
