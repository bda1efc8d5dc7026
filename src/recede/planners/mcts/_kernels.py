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

The fields travel packed by type and rank (``inode``, ``fnode``, ``iedge``, ``fedge``, see
:func:`_unpack`), so that one call from Python unboxes few arrays; the constants under "packed layout"
(``INODE_VISITS``, ``FEDGE_PRIOR``, ``CFG_C1``, ...) name every slot of every packed array.

``prior_logits`` are normalised log-probabilities (``-inf``: the action is never selected).
The root's search-time prior (masked, with Dirichlet noise) lives apart in ``root [ROOT_SLOTS, B, A]``
so that the stored tree only ever holds what the model said.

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

# --------------------------------------------------------------------------------------- packed layout
# numba freezes module-level ints into the compiled code, so a named slot costs nothing over a number.
# Node statistics: inode [INODE_SLOTS, B, M] int32, fnode [FNODE_SLOTS, B, M] float32.
INODE_PARENTS, INODE_ACTION_FROM_PARENT, INODE_VISITS, INODE_SLOTS = 0, 1, 2, 3
FNODE_VALUES, FNODE_RAW_VALUES, FNODE_SLOTS = 0, 1, 2
# Edge statistics: iedge [IEDGE_SLOTS, B, M, A] int32, fedge [FEDGE_SLOTS, B, M, A] float32.
IEDGE_CHILDREN, IEDGE_VISITS, IEDGE_SLOTS = 0, 1, 2
FEDGE_REWARDS, FEDGE_DISCOUNTS, FEDGE_VALUES, FEDGE_PRIOR_LOGITS, FEDGE_PRIOR, FEDGE_SLOTS = 0, 1, 2, 3, 4, 5
# The root's search-time prior: root [ROOT_SLOTS, B, A] float32 (log-prior, prior, Gumbel noise g).
ROOT_LOGITS, ROOT_PRIOR, ROOT_GUMBEL, ROOT_SLOTS = 0, 1, 2, 3
# One walk's leaf per slot: leaf [LEAF_SLOTS, B] int64 (parent node, action, leaf node, and the flat
# embedding indices b * M + parent, b * M + leaf).
LEAF_PARENT, LEAF_ACTION, LEAF_NODE, LEAF_PARENT_FLAT, LEAF_NODE_FLAT, LEAF_SLOTS = 0, 1, 2, 3, 4, 5
# The settings the walk reads: cfg [CFG_SLOTS] float64 (flags as 0.0 / 1.0).
CFG_C1, CFG_C2, CFG_VALUE_SCALE, CFG_MAXVISIT_INIT, CFG_RESCALE, CFG_MIXED = 0, 1, 2, 3, 4, 5
CFG_DISCOUNT_SIGN, CFG_MAX_DEPTH, CFG_SLOTS = 6, 7, 8
# The model's answers in torch's memory: answers [ANS_SLOTS] int64, addresses and element strides.
ANS_REWARD, ANS_REWARD_STRIDE, ANS_DISCOUNT, ANS_DISCOUNT_STRIDE = 0, 1, 2, 3
ANS_LOGITS, ANS_LOGITS_STRIDE0, ANS_LOGITS_STRIDE1, ANS_VALUE, ANS_VALUE_STRIDE = 4, 5, 6, 7, 8
ANS_NEXT_STATE, ANS_SLOTS = 9, 10
# minmax [B, 2] float64: the lowest and highest Q seen in a row's tree.
MINMAX_LOW, MINMAX_HIGH = 0, 1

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
    return (inode[INODE_PARENTS], inode[INODE_ACTION_FROM_PARENT], inode[INODE_VISITS], fnode[FNODE_VALUES],
            fnode[FNODE_RAW_VALUES], iedge[IEDGE_CHILDREN], iedge[IEDGE_VISITS], fedge[FEDGE_REWARDS],
            fedge[FEDGE_DISCOUNTS], fedge[FEDGE_VALUES], fedge[FEDGE_PRIOR_LOGITS], fedge[FEDGE_PRIOR])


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
def _root_completed_q(b, fnode, iedge, fedge, root, cfg, out):
    """:func:`_completed_q` of row ``b``'s root into ``out [A]``, with the root's search-time prior."""
    _completed_q(b, 0, True, iedge[IEDGE_VISITS], fedge[FEDGE_REWARDS], fedge[FEDGE_DISCOUNTS], fedge[FEDGE_VALUES],
                 fedge[FEDGE_PRIOR], root[ROOT_PRIOR], fnode[FNODE_RAW_VALUES], fnode[FNODE_VALUES],
                 cfg[CFG_VALUE_SCALE], cfg[CFG_MAXVISIT_INIT], cfg[CFG_RESCALE] != 0.0, cfg[CFG_MIXED] != 0.0, out)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _select_puct(b, n, is_root, node_visits, node_values, children_visits, children_rewards,
                 children_discounts, children_values, prior_logits, prior, root_logits, root_prior,
                 minmax, qnorm, c1, c2):
    A = children_visits.shape[2]
    nvis = node_visits[b, n]
    pb_c = (c1 + math.log((nvis + c2 + 1.0) / c2)) * math.sqrt(nvis)
    if qnorm == QNORM_TREE:
        lo = minmax[b, MINMAX_LOW]
        hi = minmax[b, MINMAX_HIGH]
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
    """Sequential halving at simulation ``sim``: the best ``g + logits + σ(q̂)`` among the valid actions with
    the schedule's visit count (``table [max_considered + 1, S]``), else the best valid action."""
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

    ``answers [ANS_SLOTS]`` int64: the addresses and element strides of the reward, discount, logits and
    value, and the address of ``next_state``, ``[n, D]`` C-contiguous (``D = 0``: not read). Returns
    ``reward, discount [n, 1], logits [n, A], value [n, 1], next_state [n, D]``.
    """
    r = _view(answers[ANS_REWARD], n, 1, answers[ANS_REWARD_STRIDE], 1)
    d = _view(answers[ANS_DISCOUNT], n, 1, answers[ANS_DISCOUNT_STRIDE], 1)
    lg = _view(answers[ANS_LOGITS], n, A, answers[ANS_LOGITS_STRIDE0], answers[ANS_LOGITS_STRIDE1])
    v = _view(answers[ANS_VALUE], n, 1, answers[ANS_VALUE_STRIDE], 1)
    ns = _view(answers[ANS_NEXT_STATE], n, D, D, 1)
    return r, d, lg, v, ns


# --------------------------------------------------------------------------------------- one simulation
@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _expand_prior(b, c, s, in_logits, prior_logits, prior, tmp):
    """Store answer ``s``'s logits ``in_logits [n, A]`` as new node ``c``'s normalised prior; returns whether
    any was NaN or ``+inf`` (those read as the largest other logit; all ``-inf``: the actions are equal)."""
    A = prior_logits.shape[2]
    bad = False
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
    return bad


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _backup_slot(b, s, inode, fnode, iedge, fedge, minmax, root_new_visits, in_reward, in_discount, in_logits,
                 in_value, leaf, fast_emb, store, next_state, discount_sign, tmp, nonfinite, qnorm):
    """Back up model answer ``s`` of row ``b``: expand (or revisit) leaf ``leaf[LEAF_NODE, s]``, then its path.

    A non-finite reward, discount or value reads as 0 (and NaN/``+inf`` logits as in :func:`_expand_prior`);
    such an answer counts once in ``nonfinite[b]``.
    """
    (parents, action_from_parent, node_visits, node_values, raw_values, children_index, children_visits,
     children_rewards, children_discounts, children_values, prior_logits, prior) = _unpack(inode, fnode, iedge, fedge)
    p = leaf[LEAF_PARENT, s]
    a = leaf[LEAF_ACTION, s]
    c = leaf[LEAF_NODE, s]
    if fast_emb:
        dst = leaf[LEAF_NODE_FLAT, s]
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
        if _expand_prior(b, c, s, in_logits, prior_logits, prior, tmp):
            bad = True
        node_values[b, c] = v
        node_visits[b, c] = 1
    else:
        # max_depth re-evaluation of an existing leaf: one more visit of it
        cnt = node_visits[b, c]
        node_values[b, c] = (node_values[b, c] * cnt + v) / (cnt + 1)
        node_visits[b, c] = cnt + 1
    if bad:
        nonfinite[b] += 1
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
            if q < minmax[b, MINMAX_LOW]:
                minmax[b, MINMAX_LOW] = q
            if q > minmax[b, MINMAX_HIGH]:
                minmax[b, MINMAX_HIGH] = q
        if par == 0:
            root_new_visits[b, act] += 1
        n = par


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _walk_slot(b, s, a, inode, fnode, iedge, fedge, node_count, minmax, root, leaf, out_action, fast_emb, store,
               state_in, cfg, tmp, mode, qnorm):
    """Row ``b`` took root action ``a``: walk below it to the next leaf and fill slot ``s``."""
    (_, _, node_visits, node_values, raw_values, children_index, children_visits, children_rewards,
     children_discounts, children_values, prior_logits, prior) = _unpack(inode, fnode, iedge, fedge)
    root_logits = root[ROOT_LOGITS]
    root_prior = root[ROOT_PRIOR]
    max_depth = int(cfg[CFG_MAX_DEPTH])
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
                             root_prior, minmax, qnorm, cfg[CFG_C1], cfg[CFG_C2])
        else:
            a = _select_gumbel_interior(b, n, children_visits, children_rewards, children_discounts,
                                        children_values, prior_logits, prior, raw_values, node_values,
                                        cfg[CFG_VALUE_SCALE], cfg[CFG_MAXVISIT_INIT], cfg[CFG_RESCALE] != 0.0,
                                        cfg[CFG_MIXED] != 0.0, tmp)
    if c < 0:
        c = node_count[b]
        node_count[b] = c + 1
    leaf[LEAF_PARENT, s] = n
    leaf[LEAF_ACTION, s] = a
    leaf[LEAF_NODE, s] = c
    leaf[LEAF_PARENT_FLAT, s] = b * M + n
    leaf[LEAF_NODE_FLAT, s] = b * M + c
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

    Arguments, their slots named by the layout constants above:

    * the packed statistics ``inode [INODE_SLOTS, B, M]``, ``fnode [FNODE_SLOTS, B, M]``,
      ``iedge [IEDGE_SLOTS, B, M, A]``, ``fedge [FEDGE_SLOTS, B, M, A]``, and ``node_count [B]``,
      ``minmax [B, 2]``;
    * ``root [ROOT_SLOTS, B, A]`` float32: the search-time root log-prior, prior and Gumbel noise;
      ``root_new_visits [B, A]`` this search's root visits; Gumbel's ``considered [B]`` and schedule
      ``table [max_considered + 1, S]``;
    * ``leaf [LEAF_SLOTS, B]`` int64: parent, action, leaf node, and the flat embedding indices
      ``b * M + parent`` and ``b * M + leaf``; ``out_action [B]`` receives the actions to evaluate;
    * ``cfg [CFG_SLOTS]`` float64: c1, c2, value_scale, maxvisit_init, rescale, mixed, discount_sign,
      max_depth;
    * the model's answers ``in_reward, in_discount [B, 1]``, ``in_logits [B, A]``, ``in_value [B, 1]``
      (the entry points view them in torch's memory, see :func:`_answer_views`).

    With ``fast_emb`` the embeddings are one float32 tensor: ``next_state [B, D]`` (the model's answer)
    is written into ``store [B * M, D]`` at the leaves, and the next parents' rows are gathered into
    ``state_in [B, D]``; otherwise the driver moves embeddings with torch.
    ``sim`` is the index, within this search, of the simulation about to be selected.
    ``nonfinite [B]`` counts, per row, the model answers with a NaN/inf reward, discount or value, or
    NaN/``+inf`` logits; :func:`_backup_slot` backs them up as 0 (logits: as the largest other one).
    """
    B = inode.shape[1]
    if pending:
        for b in range(B):
            _backup_slot(b, b, inode, fnode, iedge, fedge, minmax, root_new_visits, in_reward, in_discount,
                         in_logits, in_value, leaf, fast_emb, store, next_state, cfg[CFG_DISCOUNT_SIGN], tmp,
                         nonfinite, qnorm)
    if not select:
        return
    for b in range(B):
        if mode == MODE_PUCT:
            a = _select_puct(b, 0, True, inode[INODE_VISITS], fnode[FNODE_VALUES], iedge[IEDGE_VISITS],
                             fedge[FEDGE_REWARDS], fedge[FEDGE_DISCOUNTS], fedge[FEDGE_VALUES],
                             fedge[FEDGE_PRIOR_LOGITS], fedge[FEDGE_PRIOR], root[ROOT_LOGITS], root[ROOT_PRIOR],
                             minmax, qnorm, cfg[CFG_C1], cfg[CFG_C2])
        else:
            a = _select_gumbel_root(b, sim, iedge[IEDGE_VISITS], fedge[FEDGE_REWARDS], fedge[FEDGE_DISCOUNTS],
                                    fedge[FEDGE_VALUES], fedge[FEDGE_PRIOR], root[ROOT_PRIOR], root[ROOT_LOGITS],
                                    fnode[FNODE_RAW_VALUES], fnode[FNODE_VALUES], cfg[CFG_VALUE_SCALE],
                                    cfg[CFG_MAXVISIT_INIT], cfg[CFG_RESCALE] != 0.0, cfg[CFG_MIXED] != 0.0,
                                    root[ROOT_GUMBEL], root_new_visits, considered, table, tmp)
        _walk_slot(b, b, a, inode, fnode, iedge, fedge, node_count, minmax, root, leaf, out_action, fast_emb,
                   store, state_in, cfg, tmp, mode, qnorm)


def _compiled_step(name: str, mode: int, qnorm: int):
    """The compiled walk ``name``: :func:`_step` with the model's answers read through ``answers``
    (see :func:`_answer_views`), and ``mode`` and ``qnorm`` frozen in.

    numba freezes a closure's ints as it freezes globals, so the loop over roots carries no branch on
    the mode or the normalisation (a runtime flag there made the walk ~5x slower).
    """
    def step(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
             pending, answers, leaf, out_action, fast_emb, store, state_in, select, sim, cfg, tmp, nonfinite):
        r, d, lg, v, ns = _answer_views(answers, inode.shape[1] if pending else 0, iedge.shape[3],
                                        store.shape[1] if fast_emb else 0)
        _step(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
              pending, r, d, lg, v, leaf, out_action, fast_emb, store, state_in, ns, select, sim, cfg, tmp,
              nonfinite, mode, qnorm)

    step.__name__ = step.__qualname__ = name  # numba names its cache files by the qualname: one per walk
    return njit(cache=True, nogil=True, error_model="numpy")(step)


step_puct_tree = _compiled_step("step_puct_tree", MODE_PUCT, QNORM_TREE)
step_puct_siblings = _compiled_step("step_puct_siblings", MODE_PUCT, QNORM_SIBLINGS)
step_gumbel = _compiled_step("step_gumbel", MODE_GUMBEL, QNORM_SIBLINGS)


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _round_candidates(b, cv, root, root_new_visits, tmp, order, scores):
    """Row ``b``'s valid root actions with ``cv`` visits in this search into ``order [A]``, their scores
    ``g + logits + σ(q̂)`` (``tmp [A]``: σ(q̂)) into ``scores [A]``; returns how many (if none has the
    count, which cannot happen in a fresh search, the best valid action alone)."""
    root_logits = root[ROOT_LOGITS]
    gumbel = root[ROOT_GUMBEL]
    count = 0
    fallback = -np.inf
    fallback_a = 0
    for a in range(root_logits.shape[1]):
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
    if count == 0:
        order[0] = fallback_a
        count = 1
    return count


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _take_best(i, count, order, scores):
    """Move the best of ``order[i:count]`` (highest score, ties to the lower action) to place ``i`` and
    return it (a step of selection sort; ``scores[i]`` is left stale, it is not read again)."""
    best = i
    for j in range(i + 1, count):
        if scores[j] > scores[best] or (scores[j] == scores[best] and order[j] < order[best]):
            best = j
    a_best = order[best]
    order[best] = order[i]
    scores[best] = scores[i]
    order[i] = a_best
    return a_best


@njit(cache=True, nogil=True, error_model="numpy")
def step_gumbel_rounds(inode, fnode, iedge, fedge, node_count, minmax, root, root_new_visits, considered, table,
                       sims_done, n_pending, answers, leaf, slot_row, out_action, fast_emb, store, state_in, select,
                       cfg, tmp, order, scores, nonfinite):
    """Gumbel MuZero one sequential-halving round at a time: returns how many leaves it selected.

    A round visits each surviving root action once; those visits go down disjoint subtrees, so they
    are independent and one model call evaluates them all. Slots ``s < n_pending`` of
    ``leaf [LEAF_SLOTS, B * W]`` / ``slot_row [B * W]`` are backed up first (the model's answers, read
    through ``answers`` as in :func:`_answer_views`); then every row with simulations left
    (``sims_done [B]`` of ``table``'s ``S``) takes its next round: the ``w`` best valid actions by
    ``g + logits + σ(q̂)`` among those with the round's visit count (ties to the lower index), each
    walked to a leaf in slots ``0, 1, ...``. ``order``/``scores [A]`` are scratch. Other arguments as
    :func:`_step`'s.
    """
    B = inode.shape[1]
    A = iedge.shape[3]
    S = table.shape[1]
    in_reward, in_discount, in_logits, in_value, next_state = _answer_views(answers, n_pending, A,
                                                                            store.shape[1] if fast_emb else 0)
    for s in range(n_pending):
        _backup_slot(slot_row[s], s, inode, fnode, iedge, fedge, minmax, root_new_visits, in_reward, in_discount,
                     in_logits, in_value, leaf, fast_emb, store, next_state, cfg[CFG_DISCOUNT_SIGN], tmp, nonfinite,
                     QNORM_SIBLINGS)
    if not select:
        return 0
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
        _root_completed_q(b, fnode, iedge, fedge, root, cfg, tmp)
        count = _round_candidates(b, cv, root, root_new_visits, tmp, order, scores)
        w = min(width, count)
        for i in range(w):
            a_best = _take_best(i, count, order, scores)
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
def root_summary(fnode, iedge, fedge, root, cfg, qvalues, completed):
    """Root Q-values ``qvalues [B, A]`` (0 where unvisited) and Gumbel's completed Q ``completed [B, A]``."""
    B = iedge.shape[1]
    A = iedge.shape[3]
    children_visits = iedge[IEDGE_VISITS]
    children_rewards = fedge[FEDGE_REWARDS]
    children_discounts = fedge[FEDGE_DISCOUNTS]
    children_values = fedge[FEDGE_VALUES]
    tmp = np.empty(A, dtype=np.float64)
    for b in range(B):
        for a in range(A):
            if children_visits[b, 0, a] > 0:
                qvalues[b, a] = children_rewards[b, 0, a] + children_discounts[b, 0, a] * children_values[b, 0, a]
            else:
                qvalues[b, a] = 0.0
        _root_completed_q(b, fnode, iedge, fedge, root, cfg, tmp)
        for a in range(A):
            completed[b, a] = tmp[a]


@njit(cache=True, nogil=True, error_model="numpy")
def recompute_minmax(node_count, iedge, fedge, minmax):
    """Lowest and highest Q over every visited edge of each row into ``minmax [B, 2]`` (for a reused subtree)."""
    B = iedge.shape[1]
    A = iedge.shape[3]
    children_visits = iedge[IEDGE_VISITS]
    children_rewards = fedge[FEDGE_REWARDS]
    children_discounts = fedge[FEDGE_DISCOUNTS]
    children_values = fedge[FEDGE_VALUES]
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
        minmax[b, MINMAX_LOW] = lo
        minmax[b, MINMAX_HIGH] = hi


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
