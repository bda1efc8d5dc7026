"""The tree walk, compiled with numba: selection, expansion and backup for ``B`` roots per call.

The Python driver (``_search.py``) calls :func:`step` once per simulation. One call backs up the
leaves the model has just evaluated (if any) and then walks every root down to its next leaf, so the
interpreter crosses into compiled code once per simulation however large ``B`` is. Inside, the loop
over roots is compiled; the only Python-level loop of a search is the one over simulations.

Layout (one row per root ``b``, ``M`` node slots, ``A`` actions; node 0 is the root)::

    parents, action_from_parent, node_visits        int32   [B, M]
    node_values, raw_values                         float32 [B, M]
    children_index, children_visits                 int32   [B, M, A]   (-1: edge not expanded)
    children_rewards, children_discounts,
    children_values, prior_logits, prior            float32 [B, M, A]
    node_count                                      int32   [B]
    minmax                                          float64 [B, 2]      (lowest, highest Q seen)

``prior_logits`` are normalised log-probabilities (``-inf``: the action is never selected).
The root's search-time prior (masked, with Dirichlet noise) lives apart in ``root_logits`` /
``root_prior [B, A]`` so that the stored tree only ever holds what the model said.

``children_discounts`` already carry the sign of a two-player game (``-gamma``): every Q in the
tree, ``r + d * V(child)``, is from the point of view of the player who moves at the parent.
"""

from __future__ import annotations

import math

import numpy as np
from numba import carray, njit, types
from numba.extending import intrinsic

__all__ = ["step_for", "step_gumbel_rounds", "extract_subtree", "sequence_of_considered_visits",
           "considered_visits_table", "recompute_minmax", "root_summary", "MODE_PUCT", "MODE_GUMBEL", "QNORM_TREE",
           "QNORM_SIBLINGS"]

MODE_PUCT = 0
MODE_GUMBEL = 1
QNORM_TREE = 0  # MuZero: min-max of Q over the whole tree
QNORM_SIBLINGS = 1  # mctx's default: min-max over the parent's value and its children's Q

_EPS = 1e-8
_LOW_LOGIT = -1e9
_TINY = 1.1754944e-38  # float32 tiny, as mctx's mixed value


# --------------------------------------------------------------------------------------- Gumbel helpers
def sequence_of_considered_visits(max_considered: int, num_simulations: int) -> list[int]:
    """Sequential halving's visit schedule at the root (Danihelka et al. 2022, as in mctx).

    Entry ``k`` is the visit count an action must have to be chosen at simulation ``k``: each
    phase gives every surviving action the same number of visits, then halves the survivors.
    """
    if max_considered <= 1:
        return list(range(num_simulations))
    log2max = int(math.ceil(math.log2(max_considered)))
    sequence: list[int] = []
    visits = [0] * max_considered
    considered = max_considered
    while len(sequence) < num_simulations:
        extra = max(1, int(num_simulations / (log2max * considered)))
        for _ in range(extra):
            sequence.extend(visits[:considered])
            for i in range(considered):
                visits[i] += 1
        considered = max(2, considered // 2)
    return sequence[:num_simulations]


def considered_visits_table(max_considered: int, num_simulations: int) -> np.ndarray:
    """``table[m, k]``: the schedule for ``m`` considered actions, ``int32 [max_considered + 1, S]``."""
    rows = [sequence_of_considered_visits(m, num_simulations) for m in range(max_considered + 1)]
    return np.asarray(rows, dtype=np.int32).reshape(max_considered + 1, num_simulations)


# --------------------------------------------------------------------------------------- node helpers
@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _unpack(inode, fnode, iedge, fedge):
    """The packed statistics by name: ``parents, action_from_parent, node_visits, node_values, raw_values,
    children_index, children_visits, children_rewards, children_discounts, children_values, prior_logits,
    prior``."""
    return (inode[0], inode[1], inode[2], fnode[0], fnode[1], iedge[0], iedge[1], fedge[0], fedge[1], fedge[2],
            fedge[3], fedge[4])


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _completed_raw(b, n, is_root, children_visits, children_rewards, children_discounts, children_values,
                   prior, root_prior, raw_values, node_values, value_scale, maxvisit_init, mixed, out):
    """Node ``n``'s completed Q before the σ transform into ``out [A]`` (visited: ``r + d·V``; unvisited:
    the mixed value); returns ``(lowest, max(highest - lowest, eps), σ's scale, visits)``."""
    A = out.shape[0]
    sum_visits = 0
    max_visit = 0
    sum_probs = 0.0
    weighted = 0.0
    for a in range(A):
        nv = children_visits[b, n, a]
        sum_visits += nv
        if nv > max_visit:
            max_visit = nv
        if nv > 0:
            q = children_rewards[b, n, a] + children_discounts[b, n, a] * children_values[b, n, a]
            out[a] = q
            pr = max(_TINY, np.float64(root_prior[b, a] if is_root else prior[b, n, a]))
            sum_probs += pr
            weighted += pr * q
    if mixed:
        if sum_visits > 0:
            weighted /= sum_probs
        value = (raw_values[b, n] + sum_visits * weighted) / (sum_visits + 1)
    else:
        value = node_values[b, n]
    lo = np.inf
    hi = -np.inf
    for a in range(A):
        if children_visits[b, n, a] <= 0:
            out[a] = value
        q = out[a]
        if q < lo:
            lo = q
        if q > hi:
            hi = q
    return lo, max(hi - lo, _EPS), (maxvisit_init + max_visit) * value_scale, sum_visits


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _completed_q(b, n, is_root, children_visits, children_rewards, children_discounts, children_values,
                 prior, root_prior, raw_values, node_values, value_scale, maxvisit_init,
                 rescale, mixed, out):
    """Gumbel MuZero's completed Q of node ``n`` after σ (mctx's ``qtransform_completed_by_mix_value``)."""
    lo, den, scale, _ = _completed_raw(b, n, is_root, children_visits, children_rewards, children_discounts,
                                       children_values, prior, root_prior, raw_values, node_values, value_scale,
                                       maxvisit_init, mixed, out)
    for a in range(out.shape[0]):
        out[a] = scale * (out[a] - lo) / den if rescale else scale * out[a]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _select_puct(b, n, is_root, node_visits, node_values, children_visits, children_rewards,
                 children_discounts, children_values, prior_logits, prior, root_logits, root_prior,
                 minmax, qnorm, c1, c2):
    A = children_visits.shape[2]
    nvis = node_visits[b, n]
    pb_c = (c1 + math.log((nvis + c2 + 1.0) / c2)) * math.sqrt(nvis)
    if qnorm == QNORM_TREE:
        lo = minmax[b, 0]
        hi = minmax[b, 1]
    else:
        lo = node_values[b, n]
        hi = lo
        for a in range(A):
            if children_visits[b, n, a] > 0:
                q = children_rewards[b, n, a] + children_discounts[b, n, a] * children_values[b, n, a]
                if q < lo:
                    lo = q
                if q > hi:
                    hi = q
    inv_den = 1.0 / max(hi - lo, _EPS)
    best = -np.inf
    best_a = -1
    first_valid = -1
    for a in range(A):
        if is_root:
            lg = root_logits[b, a]
            p = root_prior[b, a]
        else:
            lg = prior_logits[b, n, a]
            p = prior[b, n, a]
        if lg == -np.inf:
            continue
        if first_valid < 0:
            first_valid = a
        nv = children_visits[b, n, a]
        score = p * pb_c / (1.0 + nv)
        if nv > 0:
            q = children_rewards[b, n, a] + children_discounts[b, n, a] * children_values[b, n, a]
            qs = (q - lo) * inv_den
            if qs < 0.0:
                qs = 0.0
            elif qs > 1.0:
                qs = 1.0
            score += qs
        if score > best:
            best = score
            best_a = a
    if best_a < 0:  # every action masked (or NaN scores): keep walking on a valid action, else 0
        best_a = first_valid if first_valid >= 0 else 0
    return best_a


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _select_gumbel_interior(b, n, children_visits, children_rewards, children_discounts, children_values,
                            prior_logits, prior, raw_values, node_values, value_scale, maxvisit_init, rescale, mixed,
                            tmp):
    """``argmax(π'(a) - N(n, a) / (1 + N(n)))``, ``π' = softmax(logits + σ(q̂))``: :func:`_completed_q`'s
    arithmetic, fused into fewer passes over the actions (this runs at every level of every walk)."""
    A = children_visits.shape[2]
    lo, den, scale, sum_visits = _completed_raw(b, n, False, children_visits, children_rewards, children_discounts,
                                                children_values, prior, prior[:, 0], raw_values, node_values,
                                                value_scale, maxvisit_init, mixed, tmp)
    m = -np.inf
    for a in range(A):
        lg = prior_logits[b, n, a]
        if lg != -np.inf:
            z = lg + (scale * (tmp[a] - lo) / den if rescale else scale * tmp[a])
            tmp[a] = z
            if z > m:
                m = z
    tot = 0.0
    for a in range(A):
        if prior_logits[b, n, a] != -np.inf:
            e = math.exp(tmp[a] - m)
            tmp[a] = e
            tot += e
    best = -np.inf
    best_a = -1
    for a in range(A):
        if prior_logits[b, n, a] == -np.inf:
            continue
        score = tmp[a] / tot - children_visits[b, n, a] / (1.0 + sum_visits)
        if score > best:
            best = score
            best_a = a
    if best_a < 0:
        best_a = 0
    return best_a


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _select_gumbel_root(b, sim, children_visits, children_rewards, children_discounts, children_values,
                        prior, root_prior, root_logits, raw_values, node_values, value_scale, maxvisit_init,
                        rescale, mixed, gumbel, root_new_visits, considered, table, tmp):
    A = children_visits.shape[2]
    _completed_q(b, 0, True, children_visits, children_rewards, children_discounts, children_values,
                 prior, root_prior, raw_values, node_values, value_scale, maxvisit_init,
                 rescale, mixed, tmp)
    cv = table[considered[b], min(sim, table.shape[1] - 1)]
    best = -np.inf
    best_a = -1
    fallback = -np.inf
    fallback_a = -1
    for a in range(A):
        lg = root_logits[b, a]
        if lg == -np.inf:
            continue
        s = max(_LOW_LOGIT, gumbel[b, a] + lg + tmp[a])
        if s > fallback:
            fallback = s
            fallback_a = a
        if root_new_visits[b, a] == cv and s > best:
            best = s
            best_a = a
    if best_a < 0:
        best_a = fallback_a if fallback_a >= 0 else 0
    return best_a


# --------------------------------------------------------------------------------------- model answers
@intrinsic
def _f32_at(typingctx, address):
    """The int64 ``address`` as a float32 pointer (for viewing a CPU tensor's memory)."""
    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

    return types.CPointer(types.float32)(types.int64), codegen


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _view(address, n, m, s0, s1):
    """``[n, m]`` float32 view of memory at ``address`` with element strides ``(s0, s1)``."""
    span = 0 if n == 0 or m == 0 else 1 + (n - 1) * s0 + (m - 1) * s1
    base = carray(_f32_at(address), (span,))
    return np.lib.stride_tricks.as_strided(base, shape=(n, m), strides=(s0 * 4, s1 * 4))


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _answer_views(answers, n, A, D):
    """The model's ``n`` answers, read in place from torch's float32 CPU memory.

    ``answers`` int64: addresses and element strides ``(reward, stride, discount, stride, logits,
    stride0, stride1, value, stride, next_state)``; ``next_state`` is ``[n, D]`` C-contiguous (``D = 0``:
    not read). Returns ``reward, discount [n, 1], logits [n, A], value [n, 1], next_state [n, D]``.
    """
    r = _view(answers[0], n, 1, answers[1], 1)
    d = _view(answers[2], n, 1, answers[3], 1)
    lg = _view(answers[4], n, A, answers[5], answers[6])
    v = _view(answers[7], n, 1, answers[8], 1)
    ns = _view(answers[9], n, D, D, 1)
    return r, d, lg, v, ns


# --------------------------------------------------------------------------------------- one simulation
@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _backup_slot(b, s, inode, fnode, iedge, fedge, minmax, root_new_visits, in_reward, in_discount, in_logits,
                 in_value, leaf, fast_emb, store, next_state, discount_sign, tmp, nonfinite, qnorm):
    """Back up model answer ``s`` of row ``b``: expand (or revisit) leaf ``leaf[2, s]``, then its path."""
    (parents, action_from_parent, node_visits, node_values, raw_values, children_index, children_visits,
     children_rewards, children_discounts, children_values, prior_logits, prior) = _unpack(inode, fnode, iedge, fedge)
    A = children_index.shape[2]
    p = leaf[0, s]
    a = leaf[1, s]
    c = leaf[2, s]
    if fast_emb:
        dst = leaf[4, s]
        for j in range(store.shape[1]):
            store[dst, j] = next_state[s, j]
    r = np.float64(in_reward[s, 0])
    d = np.float64(in_discount[s, 0]) * discount_sign
    v = np.float64(in_value[s, 0])
    bad = not (math.isfinite(r) and math.isfinite(d) and math.isfinite(v))
    if bad:
        r = 0.0 if not math.isfinite(r) else r
        d = 0.0 if not math.isfinite(d) else d
        v = 0.0 if not math.isfinite(v) else v
    if children_index[b, p, a] < 0:
        # first expansion of this edge: a new node
        children_index[b, p, a] = c
        parents[b, c] = p
        action_from_parent[b, c] = a
        m = -np.inf
        for j in range(A):
            x = np.float64(in_logits[s, j])
            if math.isnan(x) or x == np.inf:
                bad = True
            elif x > m:
                m = x
        if m == -np.inf:  # the model masked every action: treat them as equal
            for j in range(A):
                prior_logits[b, c, j] = -math.log(A)
                prior[b, c, j] = 1.0 / A
        else:
            tot = 0.0
            for j in range(A):
                x = np.float64(in_logits[s, j])
                if math.isnan(x) or x == np.inf:
                    x = m
                e = math.exp(x - m)
                tmp[j] = e
                tot += e
            lt = math.log(tot)
            inv = 1.0 / tot
            for j in range(A):
                x = np.float64(in_logits[s, j])
                if math.isnan(x) or x == np.inf:
                    x = m
                prior_logits[b, c, j] = x - m - lt
                prior[b, c, j] = tmp[j] * inv
        node_values[b, c] = v
        node_visits[b, c] = 1
    else:
        # max_depth re-evaluation of an existing leaf: one more visit of it
        cnt = node_visits[b, c]
        node_values[b, c] = (node_values[b, c] * cnt + v) / (cnt + 1)
        node_visits[b, c] = cnt + 1
    if bad:
        nonfinite[0] += 1
    children_rewards[b, p, a] = r
    children_discounts[b, p, a] = d
    raw_values[b, c] = v
    g = v
    n = c
    while n != 0:
        par = parents[b, n]
        act = action_from_parent[b, n]
        rr = np.float64(children_rewards[b, par, act])
        dd = np.float64(children_discounts[b, par, act])
        g = rr + dd * g
        cnt = node_visits[b, par]
        node_values[b, par] = (node_values[b, par] * cnt + g) / (cnt + 1)
        node_visits[b, par] = cnt + 1
        children_visits[b, par, act] += 1
        children_values[b, par, act] = node_values[b, n]
        if qnorm == QNORM_TREE:
            q = rr + dd * np.float64(node_values[b, n])
            if q < minmax[b, 0]:
                minmax[b, 0] = q
            if q > minmax[b, 1]:
                minmax[b, 1] = q
        if par == 0:
            root_new_visits[b, act] += 1
        n = par


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _walk_slot(b, s, a, inode, fnode, iedge, fedge, node_count, minmax, root, leaf, out_action, fast_emb, store,
               state_in, cfg, tmp, mode, qnorm):
    """Row ``b`` took root action ``a``: walk below it to the next leaf and fill slot ``s``."""
    (_, _, node_visits, node_values, raw_values, children_index, children_visits, children_rewards,
     children_discounts, children_values, prior_logits, prior) = _unpack(inode, fnode, iedge, fedge)
    root_logits = root[0]
    root_prior = root[1]
    max_depth = int(cfg[9])
    M = inode.shape[2]
    n = 0
    depth = 0
    while True:
        c = children_index[b, n, a]
        depth += 1
        if c < 0 or depth >= max_depth:
            break
        n = c
        if mode == MODE_PUCT:
            a = _select_puct(b, n, False, node_visits, node_values, children_visits, children_rewards,
                             children_discounts, children_values, prior_logits, prior, root_logits,
                             root_prior, minmax, qnorm, cfg[2], cfg[3])
        else:
            a = _select_gumbel_interior(b, n, children_visits, children_rewards, children_discounts,
                                        children_values, prior_logits, prior, raw_values, node_values, cfg[4],
                                        cfg[5], cfg[6] != 0.0, cfg[7] != 0.0, tmp)
    if c < 0:
        c = node_count[b]
        node_count[b] = c + 1
    leaf[0, s] = n
    leaf[1, s] = a
    leaf[2, s] = c
    leaf[3, s] = b * M + n
    leaf[4, s] = b * M + c
    out_action[s] = a
    if fast_emb:
        src = b * M + n
        for j in range(store.shape[1]):
            state_in[s, j] = store[src, j]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _step(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
          pending, in_reward, in_discount, in_logits, in_value, leaf, out_action,
          fast_emb, store, state_in, next_state, select, sim, cfg, tmp, nonfinite, mode, qnorm):
    """Back up the pending leaves (if ``pending``), then pick the next leaf of every root (if ``select``).

    Packed arguments (so that one call from Python unboxes few arrays):

    * ``inode [3, B, M]`` int32: parents, action_from_parent, node_visits;
      ``fnode [2, B, M]`` float32: node_values, raw_values;
      ``iedge [2, B, M, A]`` int32: children_index, children_visits;
      ``fedge [5, B, M, A]`` float32: children rewards, discounts, values, prior_logits, prior;
    * ``root [3, B, A]`` float32: the search-time root log-prior, prior and Gumbel noise;
    * ``leaf [5, B]`` int64: parent, action, leaf node, and the flat embedding indices
      ``b * M + parent`` and ``b * M + leaf``; ``out_action [B]`` receives the actions to evaluate;
    * ``cfg`` float64: (unused), (unused), c1, c2, value_scale, maxvisit_init, rescale, mixed,
      discount_sign, max_depth;
    * the model's answers ``in_reward, in_discount [B, 1]``, ``in_logits [B, A]``, ``in_value [B, 1]``
      (the entry points view them in torch's memory, see :func:`_answer_views`).

    With ``fast_emb`` the embeddings are one float32 tensor: ``next_state [B, D]`` (the model's answer)
    is written into ``store [B * M, D]`` at the leaves, and the next parents' rows are gathered into
    ``state_in [B, D]``; otherwise the driver moves embeddings with torch.
    ``sim`` is the index, within this search, of the simulation about to be selected.
    ``nonfinite[0]`` counts model answers with a NaN/inf reward, discount or value, or NaN logits.
    """
    B = inode.shape[1]
    if pending:
        for b in range(B):
            _backup_slot(b, b, inode, fnode, iedge, fedge, minmax, root_new_visits, in_reward, in_discount,
                         in_logits, in_value, leaf, fast_emb, store, next_state, cfg[8], tmp, nonfinite, qnorm)
    if not select:
        return
    for b in range(B):
        if mode == MODE_PUCT:
            a = _select_puct(b, 0, True, inode[2], fnode[0], iedge[1], fedge[0], fedge[1], fedge[2], fedge[3],
                             fedge[4], root[0], root[1], minmax, qnorm, cfg[2], cfg[3])
        else:
            a = _select_gumbel_root(b, sim, iedge[1], fedge[0], fedge[1], fedge[2], fedge[4], root[1], root[0],
                                    fnode[1], fnode[0], cfg[4], cfg[5], cfg[6] != 0.0, cfg[7] != 0.0, root[2],
                                    root_new_visits, considered, table, tmp)
        _walk_slot(b, b, a, inode, fnode, iedge, fedge, node_count, minmax, root, leaf, out_action, fast_emb,
                   store, state_in, cfg, tmp, mode, qnorm)


# One compiled walk per (mode, normalisation): the choice is a constant inside each, so the loop over
# roots carries no branch on it (a runtime flag here made the walk ~5x slower).
@njit(cache=True, nogil=True, error_model="numpy")
def step_puct_tree(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
                   pending, answers, leaf, out_action, fast_emb, store, state_in, select, sim, cfg, tmp, nonfinite):
    r, d, lg, v, ns = _answer_views(answers, inode.shape[1] if pending else 0, iedge.shape[3],
                                    store.shape[1] if fast_emb else 0)
    _step(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
          pending, r, d, lg, v, leaf, out_action, fast_emb, store, state_in, ns, select, sim, cfg, tmp, nonfinite,
          MODE_PUCT, QNORM_TREE)


@njit(cache=True, nogil=True, error_model="numpy")
def step_puct_siblings(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
                       pending, answers, leaf, out_action, fast_emb, store, state_in, select, sim, cfg, tmp, nonfinite):
    r, d, lg, v, ns = _answer_views(answers, inode.shape[1] if pending else 0, iedge.shape[3],
                                    store.shape[1] if fast_emb else 0)
    _step(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
          pending, r, d, lg, v, leaf, out_action, fast_emb, store, state_in, ns, select, sim, cfg, tmp, nonfinite,
          MODE_PUCT, QNORM_SIBLINGS)


@njit(cache=True, nogil=True, error_model="numpy")
def step_gumbel(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
                pending, answers, leaf, out_action, fast_emb, store, state_in, select, sim, cfg, tmp, nonfinite):
    r, d, lg, v, ns = _answer_views(answers, inode.shape[1] if pending else 0, iedge.shape[3],
                                    store.shape[1] if fast_emb else 0)
    _step(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
          pending, r, d, lg, v, leaf, out_action, fast_emb, store, state_in, ns, select, sim, cfg, tmp, nonfinite,
          MODE_GUMBEL, QNORM_SIBLINGS)


@njit(cache=True, nogil=True, error_model="numpy")
def step_gumbel_rounds(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
                       sims_done, n_pending, answers, leaf, slot_row, out_action, fast_emb, store, state_in, select,
                       cfg, tmp, order, scores, nonfinite):
    """Gumbel MuZero one sequential-halving round at a time: returns how many leaves it selected.

    A round visits each surviving root action once; those visits go down disjoint subtrees, so they
    are independent and one model call evaluates them all. Slots ``s < n_pending`` of
    ``leaf [5, B * W]`` / ``slot_row [B * W]`` are backed up first (the model's answers, read through
    ``answers`` as in :func:`_answer_views`); then every row with simulations left (``sims_done [B]`` of ``table``'s
    ``S``) takes its next round: the ``w`` best valid actions by ``g + logits + σ(q̂)`` among those
    with the round's visit count (ties to the lower index), each walked to a leaf in slots
    ``0, 1, ...``. ``order``/``scores [A]`` are scratch. Other arguments as :func:`_step`'s.
    """
    B = inode.shape[1]
    A = iedge.shape[3]
    S = table.shape[1]
    in_reward, in_discount, in_logits, in_value, next_state = _answer_views(answers, n_pending, A,
                                                                            store.shape[1] if fast_emb else 0)
    for s in range(n_pending):
        _backup_slot(slot_row[s], s, inode, fnode, iedge, fedge, minmax, root_new_visits, in_reward, in_discount,
                     in_logits, in_value, leaf, fast_emb, store, next_state, cfg[8], tmp, nonfinite, QNORM_SIBLINGS)
    if not select:
        return 0
    root_logits = root[0]
    gumbel = root[2]
    n = 0
    for b in range(B):
        k = sims_done[b]
        if k >= S:
            continue
        m = considered[b]
        cv = table[m, k]
        width = 1
        while k + width < S and table[m, k + width] == cv:
            width += 1
        _completed_q(b, 0, True, iedge[1], fedge[0], fedge[1], fedge[2], fedge[4], root[1], fnode[1], fnode[0],
                     cfg[4], cfg[5], cfg[6] != 0.0, cfg[7] != 0.0, tmp)
        count = 0
        fallback = -np.inf
        fallback_a = 0
        for a in range(A):
            lg = root_logits[b, a]
            if lg == -np.inf:
                continue
            sc = max(_LOW_LOGIT, gumbel[b, a] + lg + tmp[a])
            if sc > fallback:
                fallback = sc
                fallback_a = a
            if root_new_visits[b, a] == cv:
                order[count] = a
                scores[count] = sc
                count += 1
        if count == 0:  # nothing has the scheduled count (cannot happen in a fresh search): the best action
            order[0] = fallback_a
            count = 1
        w = min(width, count)
        for i in range(w):
            best = i
            for j in range(i + 1, count):
                if scores[j] > scores[best] or (scores[j] == scores[best] and order[j] < order[best]):
                    best = j
            a_best = order[best]
            order[best] = order[i]
            scores[best] = scores[i]
            order[i] = a_best
            slot_row[n] = b
            _walk_slot(b, n, a_best, inode, fnode, iedge, fedge, node_count, minmax, root, leaf, out_action,
                       fast_emb, store, state_in, cfg, tmp, MODE_GUMBEL, QNORM_SIBLINGS)
            n += 1
        sims_done[b] = k + w
    return n


def step_for(mode: int, qnorm: int):
    """The compiled walk for a search mode and Q normalisation."""
    if mode == MODE_GUMBEL:
        return step_gumbel
    return step_puct_tree if qnorm == QNORM_TREE else step_puct_siblings


# --------------------------------------------------------------------------------------- after a search
@njit(cache=True, nogil=True, error_model="numpy")
def root_summary(children_visits, children_rewards, children_discounts, children_values, prior,
                 root_prior, raw_values, node_values, value_scale, maxvisit_init, rescale, mixed,
                 qvalues, completed):
    """Root Q-values ``[B, A]`` (0 where unvisited) and Gumbel's completed Q ``[B, A]``."""
    B = children_visits.shape[0]
    A = children_visits.shape[2]
    tmp = np.empty(A, dtype=np.float64)
    for b in range(B):
        for a in range(A):
            if children_visits[b, 0, a] > 0:
                qvalues[b, a] = children_rewards[b, 0, a] + children_discounts[b, 0, a] * children_values[b, 0, a]
            else:
                qvalues[b, a] = 0.0
        _completed_q(b, 0, True, children_visits, children_rewards, children_discounts, children_values,
                     prior, root_prior, raw_values, node_values, value_scale, maxvisit_init,
                     rescale, mixed, tmp)
        for a in range(A):
            completed[b, a] = tmp[a]


@njit(cache=True, nogil=True, error_model="numpy")
def recompute_minmax(node_count, children_visits, children_rewards, children_discounts, children_values,
                     minmax):
    """Lowest and highest Q over every visited edge of each row (for a reused subtree)."""
    B = children_visits.shape[0]
    A = children_visits.shape[2]
    for b in range(B):
        lo = np.inf
        hi = -np.inf
        for n in range(node_count[b]):
            for a in range(A):
                if children_visits[b, n, a] > 0:
                    q = children_rewards[b, n, a] + children_discounts[b, n, a] * np.float64(children_values[b, n, a])
                    if q < lo:
                        lo = q
                    if q > hi:
                        hi = q
        minmax[b, 0] = lo
        minmax[b, 1] = hi


@njit(cache=True, nogil=True, error_model="numpy")
def extract_subtree(action, node_count, parents, action_from_parent, node_visits, node_values, raw_values,
                    children_index, children_visits, children_rewards, children_discounts, children_values,
                    prior_logits, prior,
                    o_count, o_parents, o_action_from_parent, o_node_visits, o_node_values, o_raw_values,
                    o_children_index, o_children_visits, o_children_rewards, o_children_discounts,
                    o_children_values, o_prior_logits, o_prior, o_source_flat):
    """Copy, per row, the subtree under the root's child ``action[b]`` into the ``o_*`` arrays.

    Nodes are renumbered breadth-first (the new root is node 0). ``o_source_flat[b, j]`` is the flat
    embedding index ``b * M_old + old`` of new node ``j`` (for gathering the embeddings), -1 past the
    end. A row whose child was never expanded gets ``o_count[b] = 0`` (no subtree).
    """
    B = parents.shape[0]
    M = parents.shape[1]
    A = children_index.shape[2]
    remap = np.empty(M, dtype=np.int32)
    queue = np.empty(M, dtype=np.int32)
    for b in range(B):
        start = children_index[b, 0, action[b]]
        if start < 0:
            o_count[b] = 0
            continue
        for i in range(M):
            remap[i] = -1
        head = 0
        tail = 0
        queue[tail] = start
        tail += 1
        remap[start] = 0
        while head < tail:
            old = queue[head]
            head += 1
            for a in range(A):
                ch = children_index[b, old, a]
                if ch >= 0:
                    remap[ch] = tail
                    queue[tail] = ch
                    tail += 1
        o_count[b] = tail
        for j in range(tail):
            old = queue[j]
            o_source_flat[b, j] = b * M + old
            o_parents[b, j] = remap[parents[b, old]] if j > 0 else -1
            o_action_from_parent[b, j] = action_from_parent[b, old] if j > 0 else -1
            o_node_visits[b, j] = node_visits[b, old]
            o_node_values[b, j] = node_values[b, old]
            o_raw_values[b, j] = raw_values[b, old]
            for a in range(A):
                ch = children_index[b, old, a]
                o_children_index[b, j, a] = remap[ch] if ch >= 0 else -1
                o_children_visits[b, j, a] = children_visits[b, old, a]
                o_children_rewards[b, j, a] = children_rewards[b, old, a]
                o_children_discounts[b, j, a] = children_discounts[b, old, a]
                o_children_values[b, j, a] = children_values[b, old, a]
                o_prior_logits[b, j, a] = prior_logits[b, old, a]
                o_prior[b, j, a] = prior[b, old, a]
