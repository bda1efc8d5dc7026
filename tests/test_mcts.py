"""MuZero MCTS and Gumbel MuZero: exact values on known models, masks, batch independence, reuse, goldens."""

from __future__ import annotations

import itertools
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from recede.planners.mcts import (
    GumbelMuZeroSearch,
    MuZeroSearch,
    SearchResult,
    Tree,
    sequence_of_considered_visits,
)

GOLDEN = Path(__file__).parent / "golden" / "mcts_visits.json"


# ----------------------------------------------------------------------------------------- known models
class TableModel:
    """A deterministic MDP given by tables, one per batch row; the state is ``[B, 1]`` (its table index).

    Layers ``0..H``: a state of layer ``t`` moves to a state of layer ``t + 1`` (layer ``H`` is absorbing)
    and the edges out of layer ``H - 1`` have discount 0, so the return of a root is a finite sum that
    ``exact_q`` computes by backward induction (a max for one player, a negamax for two).
    """

    def __init__(self, batch: int, *, n: int = 4, actions: int = 3, horizon: int = 3, seed: int = 0,
                 gamma: float = 0.9, zero_sum: bool = False, value_noise: float = 0.0,
                 exact_values: bool = False):
        rng = np.random.default_rng(seed)
        self.B, self.n, self.A, self.H, self.gamma, self.zero_sum = batch, n, actions, horizon, gamma, zero_sum
        layers = horizon + 1
        self.size = batch * layers * n
        nxt = np.zeros((self.size, actions), dtype=np.int64)
        reward = rng.uniform(-1, 1, size=(self.size, actions)).astype(np.float32)
        disc = np.full((self.size, actions), gamma, dtype=np.float32)
        for b in range(batch):
            for t in range(layers):
                for s in range(n):
                    i = self.index(b, t, s)
                    t2 = min(t + 1, horizon)
                    nxt[i] = [self.index(b, t2, int(rng.integers(n))) for _ in range(actions)]
                    if t >= horizon - 1:
                        disc[i] = 0.0
                    if t == horizon:
                        reward[i] = 0.0
        self.next, self.reward, self.discount = nxt, reward, disc
        self.logits = rng.normal(size=(self.size, actions)).astype(np.float32)
        self.value = (value_noise * rng.normal(size=self.size)).astype(np.float32)
        if exact_values:  # a value function that is right up to the noise
            self.value += np.array([self.exact_q(i).max() for i in range(self.size)], dtype=np.float32)
        self._t = {k: torch.from_numpy(getattr(self, k)) for k in ("next", "reward", "discount", "logits", "value")}

    def index(self, b: int, t: int, s: int) -> int:
        return (b * (self.H + 1) + t) * self.n + s

    def root(self, s: int = 0):
        idx = torch.tensor([self.index(b, 0, s) for b in range(self.B)])
        return self._t["logits"][idx], self._t["value"][idx], idx.float().unsqueeze(1)

    def __call__(self, state, action):
        i = state[:, 0].long()
        j = self._t["next"][i, action]
        d = self._t["discount"][i, action]
        return (self._t["reward"][i, action], -d if self.zero_sum else d, self._t["logits"][j],
                self._t["value"][j], j.float().unsqueeze(1))

    def exact_q(self, i: int) -> np.ndarray:
        """``Q*(s_i, ·)`` from the point of view of the player moving at ``s_i``."""
        q = np.zeros(self.A)
        for a in range(self.A):
            d = float(self.discount[i, a])
            v = 0.0 if d == 0 else float(self.exact_q(int(self.next[i, a])).max())
            q[a] = self.reward[i, a] + (-d if self.zero_sum else d) * v
        return q


class TicTacToe:
    """The exact tic-tac-toe model: a state ``[B, 9]`` holds +1 for the mover's stones, -1 for the opponent's.

    An illegal move loses (reward -1, terminal); a winning move gets +1; a full board draws. The
    discount is +1 between plies (use ``zero_sum=True``) or -1 with ``negate=True`` (mctx's convention).
    """

    LINES = torch.tensor([[0, 1, 2], [3, 4, 5], [6, 7, 8], [0, 3, 6], [1, 4, 7], [2, 5, 8], [0, 4, 8], [2, 4, 6]])

    def __init__(self, negate: bool = False):
        self.negate = negate

    @staticmethod
    def logits(board: torch.Tensor) -> torch.Tensor:
        return torch.zeros_like(board).masked_fill(board != 0, -math.inf)

    def __call__(self, board: torch.Tensor, action: torch.Tensor):
        rows = torch.arange(board.shape[0])
        legal = board[rows, action] == 0
        new = board.clone()
        new[rows, action] = 1.0
        win = (new[:, self.LINES] == 1).all(dim=2).any(dim=1)
        full = (new != 0).all(dim=1)
        reward = torch.where(~legal, -1.0, torch.where(win, 1.0, 0.0))
        terminal = ~legal | win | full
        discount = torch.where(terminal, 0.0, -1.0 if self.negate else 1.0)
        nxt = -new
        return reward, discount, self.logits(nxt), torch.zeros(board.shape[0]), nxt

    @staticmethod
    def board(mover: list[int], opponent: list[int]) -> torch.Tensor:
        b = torch.zeros(9)
        b[mover] = 1.0
        b[opponent] = -1.0
        return b


def _deterministic_muzero(sims: int, **kw) -> MuZeroSearch:
    return MuZeroSearch(num_simulations=sims, dirichlet_fraction=0.0, temperature=0.0, **kw)


def _deterministic_gumbel(sims: int, **kw) -> GumbelMuZeroSearch:
    return GumbelMuZeroSearch(num_simulations=sims, gumbel_scale=0.0, **kw)


SEARCHES = {
    "muzero": _deterministic_muzero,
    "muzero-siblings": lambda s, **kw: _deterministic_muzero(s, q_normalization="siblings", **kw),
    "gumbel": _deterministic_gumbel,
    "gumbel-sequential": lambda s, **kw: _deterministic_gumbel(s, batched_rounds=False, **kw),
}


# ----------------------------------------------------------------------------------------- the basics
@pytest.mark.parametrize("name", list(SEARCHES))
def test_result_shapes_and_invariants(name):
    model = TableModel(3, seed=1)
    r = SEARCHES[name](20)(model, *model.root())
    assert isinstance(r, SearchResult) and isinstance(r.tree, Tree)
    assert r.action.shape == (3,) and r.action.dtype == torch.int64
    assert r.action_weights.shape == r.qvalues.shape == r.visit_counts.shape == (3, 3)
    assert r.root_value.shape == (3,)
    assert (r.visit_counts.sum(1) == 20).all()
    assert torch.allclose(r.action_weights.sum(1), torch.ones(3), atol=1e-5)
    assert (r.tree.node_count == 21).all()
    assert (r.tree.node_visits[:, 0] == 21).all()
    with pytest.raises(dataclasses_frozen_error()):
        r.action = None  # type: ignore[misc]


def dataclasses_frozen_error():
    import dataclasses

    return dataclasses.FrozenInstanceError


@pytest.mark.parametrize("name", list(SEARCHES))
def test_root_value_is_mean_of_backups(name):
    """V(root) = (raw value + sum_a N(a) Q(a)) / (1 + sum_a N(a)), the running mean every backup keeps."""
    model = TableModel(2, seed=3, value_noise=0.5)
    lg, v, s = model.root()
    r = SEARCHES[name](30)(model, lg, v, s)
    n = r.visit_counts.double()
    expected = (v.double() + (n * r.qvalues.double()).sum(1)) / (1 + n.sum(1))
    assert torch.allclose(r.root_value.double(), expected, atol=1e-5)


# ----------------------------------------------------------------------------------------- exact values
@pytest.mark.parametrize("zero_sum", [False, True])
@pytest.mark.parametrize("name", ["muzero", "muzero-siblings"])
def test_root_values_converge_to_exact_values(name, zero_sum):
    """On random finite-horizon MDPs (and zero-sum games) with an uninformative value (0) and a random
    prior, the root's Q of the best action and the root value approach the exact max (negamax) values
    as simulations grow, and the chosen action becomes the optimal one."""
    model = TableModel(6, seed=7, n=3, actions=3, horizon=3, zero_sum=zero_sum)
    lg, v, s = model.root()
    exact = [model.exact_q(model.index(b, 0, 0)) for b in range(model.B)]
    q_err, v_err = [], []
    for sims in (30, 300, 3000):
        r = SEARCHES[name](sims)(model, lg, v, s)
        best = [int(np.argmax(e)) for e in exact]
        q_err.append(max(abs(float(r.qvalues[b, best[b]]) - exact[b].max()) for b in range(model.B)))
        v_err.append(max(abs(float(r.root_value[b]) - exact[b].max()) for b in range(model.B)))
    assert r.action.tolist() == best
    assert q_err[0] > q_err[1] > q_err[2] and v_err[0] > v_err[1] > v_err[2], (q_err, v_err)
    assert q_err[2] < 0.15 and v_err[2] < 0.25, (q_err, v_err)


def test_gumbel_improves_on_the_prior_and_is_exact_one_ply_deep():
    """Gumbel MuZero does not converge to the max (its deterministic selection trusts the value), but
    its improved policy is better than the prior under the completed Q, and one ply deep, where every
    visited Q is exact, its action is optimal."""
    model = TableModel(6, seed=7, n=3, actions=3, horizon=3)
    lg, v, s = model.root()
    r = _deterministic_gumbel(40)(model, lg, v, s)
    prior = torch.softmax(lg, 1)
    q = r.qvalues.where(r.visit_counts > 0, r.qvalues.new_zeros(()))
    visited = r.visit_counts > 0
    assert visited.all()  # 3 actions, 40 simulations: every action is considered
    assert ((r.action_weights * q).sum(1) >= (prior * q).sum(1) - 1e-6).all()
    one = TableModel(6, seed=13, actions=4, horizon=1)
    lg1, v1, s1 = one.root()
    r1 = _deterministic_gumbel(16)(one, lg1, v1, s1)
    for b in range(6):
        exact = one.exact_q(one.index(b, 0, 0))
        assert np.allclose(r1.qvalues[b].numpy(), exact, atol=1e-6)
        assert int(r1.action[b]) == int(np.argmax(exact))
        assert int(r1.action_weights[b].argmax()) == int(np.argmax(exact))


# ----------------------------------------------------------------------------------------- tic-tac-toe
@pytest.mark.parametrize("negate", [False, True])
@pytest.mark.parametrize("name,sims", [("muzero", 300), ("gumbel", 100)])
def test_tictactoe_finds_the_win_and_the_block(name, sims, negate):
    game = TicTacToe(negate=negate)
    # row 0: the mover (stones 0, 1) wins at 2 though the opponent threatens 5;
    # row 1: the opponent threatens 2 (stones 0, 1): the mover must block there.
    boards = torch.stack([TicTacToe.board([0, 1], [3, 4]), TicTacToe.board([4], [0, 1])])
    search = SEARCHES[name](sims, zero_sum=not negate)
    r = search(game, game.logits(boards), torch.zeros(2), boards, invalid_actions=boards != 0)
    assert r.action.tolist() == [2, 2], (r.visit_counts, r.qvalues)
    assert float(r.qvalues[0, 2]) == pytest.approx(1.0)
    # every other move of row 1 loses at once to the opponent's reply (Q -> -1 once explored)
    others = [a for a in range(9) if boards[1, a] == 0 and a != 2 and r.visit_counts[1, a] > 2]
    assert others and all(float(r.qvalues[1, a]) < -0.3 for a in others)


def test_zero_sum_flag_equals_negative_discount():
    boards = torch.stack([TicTacToe.board([4], [0]), TicTacToe.board([], [])])
    kw = dict(invalid_actions=boards != 0)
    for make in (SEARCHES["muzero"], SEARCHES["gumbel"]):
        a = make(40, zero_sum=True)(TicTacToe(negate=False), TicTacToe.logits(boards), torch.zeros(2), boards, **kw)
        b = make(40)(TicTacToe(negate=True), TicTacToe.logits(boards), torch.zeros(2), boards, **kw)
        assert torch.equal(a.visit_counts, b.visit_counts)
        assert torch.allclose(a.qvalues, b.qvalues)


# ----------------------------------------------------------------------------------------- masks, batch
@pytest.mark.parametrize("name", list(SEARCHES) + ["muzero-noisy", "gumbel-noisy"])
def test_invalid_actions_are_never_visited_or_chosen(name):
    model = TableModel(4, seed=5, actions=5)
    lg, v, s = model.root()
    lg = lg.clone()
    invalid = torch.zeros(4, 5, dtype=torch.bool)
    invalid[0, [0, 1]] = True
    invalid[1, [2, 3, 4]] = True
    invalid[2, 4] = True
    lg[invalid] = 10.0  # the prior loves exactly the illegal actions
    if name == "muzero-noisy":
        search = MuZeroSearch(num_simulations=40, seed=3)
    elif name == "gumbel-noisy":
        search = GumbelMuZeroSearch(num_simulations=40, seed=3)
    else:
        search = SEARCHES[name](40)
    r = search(model, lg, v, s, invalid_actions=invalid)
    assert (r.visit_counts[invalid] == 0).all()
    assert (r.action_weights[invalid] == 0).all()
    assert not invalid[torch.arange(4), r.action].any()
    assert torch.allclose(r.action_weights.sum(1), torch.ones(4), atol=1e-5)


@pytest.mark.parametrize("name", list(SEARCHES))
def test_batch_rows_are_independent(name):
    """Each row searched alone gives the same tree as in the batch (different masks per row)."""
    model = TableModel(3, seed=9, actions=4)
    lg, v, s = model.root()
    invalid = torch.tensor([[False, True, False, False], [False, False, False, False], [True, True, False, True]])
    together = SEARCHES[name](25)(model, lg, v, s, invalid_actions=invalid)
    for b in range(3):
        alone = SEARCHES[name](25)(model, lg[b:b + 1], v[b:b + 1], s[b:b + 1], invalid_actions=invalid[b:b + 1])
        assert torch.equal(alone.visit_counts[0], together.visit_counts[b])
        assert torch.equal(alone.action[0], together.action[b])
        assert torch.allclose(alone.qvalues[0], together.qvalues[b])
        assert torch.equal(alone.tree.node_visits[0], together.tree.node_visits[b])
    # changing row 1's problem leaves rows 0 and 2 alone
    lg2 = lg.clone()
    lg2[1] = torch.tensor([5.0, -5.0, 0.0, 1.0])
    changed = SEARCHES[name](25)(model, lg2, v, s, invalid_actions=invalid)
    assert torch.equal(changed.visit_counts[[0, 2]], together.visit_counts[[0, 2]])


def test_all_invalid_row_is_an_error():
    model = TableModel(2)
    invalid = torch.zeros(2, 3, dtype=torch.bool)
    invalid[1] = True
    with pytest.raises(ValueError, match="invalid_actions"):
        MuZeroSearch(num_simulations=4)(model, *model.root(), invalid_actions=invalid)


# ----------------------------------------------------------------------------------------- Gumbel
def test_gumbel_with_two_simulations():
    model = TableModel(5, seed=2, actions=6)
    lg, v, s = model.root()
    invalid = torch.zeros(5, 6, dtype=torch.bool)
    invalid[3, 1:] = True  # a single legal action
    r = GumbelMuZeroSearch(num_simulations=2, seed=1)(model, lg, v, s, invalid_actions=invalid)
    assert (r.visit_counts.sum(1) == 2).all()
    for b in range(5):
        visited = torch.nonzero(r.visit_counts[b]).flatten().tolist()
        assert len(visited) == (1 if b == 3 else 2)
        assert int(r.action[b]) in visited
    assert r.action[3] == 0
    assert torch.allclose(r.action_weights.sum(1), torch.ones(5), atol=1e-5)
    assert (r.action_weights[invalid] == 0).all()
    # with one simulation the improved policy still is a distribution and the action is the visited one
    r1 = GumbelMuZeroSearch(num_simulations=1, seed=1)(model, lg, v, s)
    assert (r1.visit_counts[torch.arange(5), r1.action] == 1).all()


def test_gumbel_top_k_takes_the_best_perturbed_logits():
    """With 1 simulation per considered action, the first k simulations visit the top-k of g + logits."""
    model = TableModel(1, seed=4, actions=8)
    lg, v, s = model.root()
    search = GumbelMuZeroSearch(num_simulations=4, max_considered_actions=4, seed=0)
    r = search(model, lg, v, s)
    g = torch.Generator().manual_seed(0)
    gumbel = -torch.log(torch.empty(1, 8, dtype=torch.float64).exponential_(generator=g)).float()
    top = set(torch.topk(gumbel[0] + torch.log_softmax(lg[0], 0), 4).indices.tolist())
    assert set(torch.nonzero(r.visit_counts[0]).flatten().tolist()) == top


class _CountingModel:
    """Wraps a recurrent and records the batch size of every call."""

    def __init__(self, model):
        self.model, self.calls = model, []

    def __call__(self, state, action):
        self.calls.append(int(action.shape[0]))
        return self.model(state, action)


@pytest.mark.parametrize("gumbel_scale", [0.0, 1.0])
def test_batched_rounds_call_the_model_once_per_round_and_build_the_same_tree(gumbel_scale):
    model = TableModel(6, seed=8, actions=9, horizon=6, n=8, value_noise=0.3)
    lg, v, s = model.root()
    invalid = torch.zeros(6, 9, dtype=torch.bool)
    invalid[2, 3:] = True  # 3 legal actions
    invalid[4, 1:] = True  # 1 legal action: every round is one simulation
    batched, single = _CountingModel(model), _CountingModel(model)
    kw = dict(num_simulations=50, max_considered_actions=9, gumbel_scale=gumbel_scale, seed=3)
    r = GumbelMuZeroSearch(**kw)(batched, lg, v, s, invalid_actions=invalid)
    q = GumbelMuZeroSearch(batched_rounds=False, **kw)(single, lg, v, s, invalid_actions=invalid)
    assert single.calls == [6] * 50
    # each row's rounds are the runs of equal counts in its schedule: with 9 candidates 1 round of 9, 3 of 4,
    # then 15 of 2 (19 rounds); with 3 candidates 21 rounds; with a single legal action 50 rounds of 1
    widths = {}
    for m in (9, 3, 1):
        seq = sequence_of_considered_visits(m, 50)
        widths[m] = [len(list(g)) for _, g in itertools.groupby(seq)]
    assert len(widths[9]) == 19 and widths[9][:4] == [9, 4, 4, 4] and len(widths[1]) == 50
    per_row = [widths[9], widths[9], widths[3], widths[9], widths[1], widths[9]]
    expected = [sum(w[k] for w in per_row if k < len(w)) for k in range(50)]
    assert batched.calls == expected
    assert (r.visit_counts.sum(1) == 50).all() and (r.visit_counts[invalid] == 0).all()
    torch.testing.assert_close(r.visit_counts, q.visit_counts)
    torch.testing.assert_close(r.action, q.action)
    torch.testing.assert_close(r.action_weights, q.action_weights)
    torch.testing.assert_close(r.root_value, q.root_value, rtol=0, atol=1e-5)


def test_sequential_halving_schedule_matches_the_paper():
    # 16 considered actions, 32 simulations: 16 actions once, the best 8 once more, the best 4 twice more
    seq = sequence_of_considered_visits(16, 32)
    assert seq == [0] * 16 + [1] * 8 + [2] * 4 + [3] * 4
    assert sequence_of_considered_visits(1, 3) == [0, 1, 2]
    assert sequence_of_considered_visits(4, 2) == [0, 0]


# ----------------------------------------------------------------------------------------- reuse
def test_subtree_reuse_equals_a_fresh_search_from_the_child():
    """With node-local Q normalisation, the subtree of child a (n_a visits) continued by k simulations is
    exactly a fresh search from that child with n_a - 1 + k simulations."""
    model = TableModel(3, seed=21, actions=3, horizon=6, n=5, value_noise=0.3)
    lg, v, s = model.root()
    first = SEARCHES["muzero-siblings"](40)(model, lg, v, s)
    action = first.action
    sub = first.tree.subtree(action)
    n_a = first.visit_counts[torch.arange(3), action]
    assert torch.equal(sub.node_count, n_a.to(torch.int32))
    assert torch.equal(sub.node_visits[:, 0], n_a.to(torch.int32))
    k = 15
    continued = SEARCHES["muzero-siblings"](k)(model, tree=sub)
    for b in range(3):
        c = int(first.tree.children_index[b, 0, action[b]])
        fresh = SEARCHES["muzero-siblings"](int(n_a[b]) - 1 + k)(
            model, first.tree.prior_logits[b:b + 1, c], first.tree.raw_values[b:b + 1, c],
            first.tree.embeddings[b:b + 1, c])
        assert torch.equal(continued.visit_counts[b], fresh.visit_counts[0])
        assert torch.allclose(continued.qvalues[b], fresh.qvalues[0], atol=1e-6)
        assert continued.root_value[b] == pytest.approx(float(fresh.root_value[0]), abs=1e-6)


@pytest.mark.parametrize("name", list(SEARCHES))
def test_shift_keeps_the_statistics_and_accepts_a_new_root(name):
    model = TableModel(2, seed=22, actions=3, horizon=5, n=4)
    lg, v, s = model.root()
    search = SEARCHES[name](30)
    first = search(model, lg, v, s)
    warm = search.shift(first)
    kept = first.visit_counts[torch.arange(2), first.action]
    assert torch.equal(warm.node_visits[:, 0], kept.to(torch.int32))
    # the real next observation's encoding replaces the imagined root: the child's own model output
    c = first.tree.children_index[torch.arange(2), 0, first.action].long()
    rows = torch.arange(2)
    nxt = (first.tree.prior_logits[rows, c], first.tree.raw_values[rows, c], first.tree.embeddings[rows, c])
    second = search(model, *nxt, tree=warm)
    assert torch.equal(second.visit_counts.sum(1), (kept - 1) + 30)
    assert second.tree.node_count.tolist() == (warm.node_count + 30).tolist()


def test_subtree_of_an_unexpanded_child_needs_a_fresh_root():
    model = TableModel(2, seed=23, actions=4)
    lg, v, s = model.root()
    first = SEARCHES["muzero"](2)(model, lg, v, s)
    unvisited = (first.visit_counts == 0).float().argmax(1)
    sub = first.tree.subtree(unvisited)
    assert (sub.node_count == 0).all()
    with pytest.raises(ValueError, match="no subtree"):
        SEARCHES["muzero"](3)(model, tree=sub)
    r = SEARCHES["muzero"](3)(model, lg, v, s, tree=sub)
    fresh = SEARCHES["muzero"](3)(model, lg, v, s)
    assert torch.equal(r.visit_counts, fresh.visit_counts)


# ----------------------------------------------------------------------------------------- seeding, states
def test_same_seed_same_search_different_seed_different_noise():
    model = TableModel(4, seed=6, actions=5)
    lg, v, s = model.root()
    for cls in (MuZeroSearch, GumbelMuZeroSearch):
        a = cls(num_simulations=16, seed=5)(model, lg, v, s)
        b = cls(num_simulations=16, seed=5)(model, lg, v, s)
        c = cls(num_simulations=16, seed=6)(model, lg, v, s)
        assert torch.equal(a.visit_counts, b.visit_counts) and torch.equal(a.action, b.action)
        assert not torch.equal(a.visit_counts, c.visit_counts) or not torch.equal(a.action, c.action)


def test_temperature_zero_takes_the_most_visited():
    model = TableModel(4, seed=8, actions=4)
    r = MuZeroSearch(num_simulations=30, temperature=0.0, seed=1)(model, *model.root())
    assert torch.equal(r.action, r.visit_counts.argmax(1))


@pytest.mark.parametrize("name", list(SEARCHES))
def test_structured_state_and_float64_model_match_the_tensor_path(name):
    """A dict state (moved with torch ops) gives the tree that a plain tensor state (compiled path) gives."""
    model = TableModel(3, seed=10, actions=3)
    lg, v, s = model.root()

    def dict_model(state, action):
        r, d, lgs, val, nxt = model(state["x"], action)
        return r.double(), d.double(), lgs.double(), val.double(), {"x": nxt, "aux": nxt * 2}

    plain = SEARCHES[name](20)(model, lg, v, s)
    structured = SEARCHES[name](20)(dict_model, lg, v, {"x": s, "aux": s * 2})
    assert torch.equal(plain.visit_counts, structured.visit_counts)
    assert torch.allclose(plain.qvalues, structured.qvalues)
    assert torch.equal(structured.tree.embeddings["aux"], 2 * structured.tree.embeddings["x"])


@pytest.mark.parametrize("name", list(SEARCHES))
def test_one_leaf_dict_state_reaches_the_model_as_a_dict(name):
    model = TableModel(3, seed=10, actions=3)
    lg, v, s = model.root()

    def dict_model(state, action):
        assert isinstance(state, dict)
        r, d, lgs, val, nxt = model(state["x"], action)
        return r, d, lgs, val, {"x": nxt}

    plain = SEARCHES[name](20)(model, lg, v, s)
    structured = SEARCHES[name](20)(dict_model, lg, v, {"x": s})
    assert torch.equal(plain.visit_counts, structured.visit_counts)
    assert torch.equal(structured.tree.embeddings["x"], plain.tree.embeddings)


@pytest.mark.parametrize("name", list(SEARCHES))
def test_strided_expanded_and_noncontiguous_answers_read_as_their_values(name):
    """The walk reads the model's answers in place (addresses and strides): a broadcast reward, logits and
    value sliced out of one output, a non-contiguous next state and a float64 reward all give the tree
    that contiguous float32 answers give."""
    model = TableModel(3, seed=12, actions=4, horizon=4)
    lg, v, s = model.root()

    def strided(state, action):
        r, d, lgs, val, nxt = model(state, action)
        n = r.shape[0]
        packed = torch.cat([lgs, val[:, None]], dim=1)  # one [n, A + 1] output: both views are strided
        wide = torch.cat([nxt, nxt], dim=1)[:, ::2]  # [n, 1] with stride 2
        reward = r.double() if n % 2 else r
        disc = d[:1].expand(n) if bool((d == d[0]).all()) else d  # stride 0 where it is constant
        return reward, disc, packed[:, :4], packed[:, 4], wide

    plain = SEARCHES[name](30)(model, lg, v, s)
    other = SEARCHES[name](30)(strided, lg, v, s)
    assert torch.equal(plain.visit_counts, other.visit_counts)
    assert torch.equal(plain.tree.node_visits, other.tree.node_visits)
    torch.testing.assert_close(plain.qvalues, other.qvalues)
    torch.testing.assert_close(plain.tree.embeddings, other.tree.embeddings)


def test_max_depth_limits_the_walk():
    model = TableModel(2, seed=12, actions=2, horizon=6)
    r = MuZeroSearch(num_simulations=20, max_depth=2, dirichlet_fraction=0.0)(model, *model.root())
    par = r.tree.parents
    depth = torch.zeros_like(par)
    for j in range(1, par.shape[1]):
        p = par[:, j].clamp_min(0).long()
        depth[:, j] = torch.where(par[:, j] >= 0, depth.gather(1, p.unsqueeze(1)).squeeze(1) + 1, 0)
    assert depth.max() <= 2
    assert (r.visit_counts.sum(1) == 20).all()


# ----------------------------------------------------------------------------------------- errors
def test_bad_settings_name_the_argument():
    for kw, word in (({"num_simulations": 0}, "num_simulations"), ({"num_simulations": 2, "q_normalization": "x"},
                     "q_normalization"), ({"num_simulations": 2, "dirichlet_fraction": 2.0}, "dirichlet_fraction"),
                     ({"num_simulations": 2, "temperature": -1.0}, "temperature")):
        with pytest.raises(ValueError, match=word):
            MuZeroSearch(**kw)
    with pytest.raises(ValueError, match="max_considered_actions"):
        GumbelMuZeroSearch(num_simulations=2, max_considered_actions=0)


def test_bad_inputs_name_the_argument():
    model = TableModel(2)
    lg, v, s = model.root()
    search = MuZeroSearch(num_simulations=3)
    with pytest.raises(ValueError, match="prior_logits"):
        search(model, lg[0], v, s)
    with pytest.raises(ValueError, match="value"):
        search(model, lg, v[:1], s)
    with pytest.raises(ValueError, match="invalid_actions"):
        search(model, lg, v, s, invalid_actions=torch.zeros(2, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="state"):
        search(model, lg, v, s[:1])

    def wrong(state, action):
        r, d, lgs, val, nxt = model(state, action)
        return r, d, lgs[:, :2], val, nxt

    with pytest.raises(ValueError, match="prior_logits"):
        search(wrong, lg, v, s)


# ----------------------------------------------------------------------------------------- non-finite answers
@pytest.mark.parametrize("name", list(SEARCHES))
def test_nan_for_one_action_is_counted_and_never_reaches_the_policy(name):
    """NaN reward, value and logits after action 1: each such answer is counted in its row, and the
    action, policy target, root value and tree stay finite."""
    model = TableModel(3, seed=4, actions=3, horizon=4)
    per_row = model.size // model.B
    expected = torch.zeros(3, dtype=torch.int64)

    def poisoned(state, action):
        r, d, lgs, val, nxt = model(state, action)
        bad = action == 1
        expected.index_add_(0, state[bad, 0].long() // per_row, torch.ones(int(bad.sum()), dtype=torch.int64))
        nan = torch.tensor(float("nan"))
        return (torch.where(bad, nan, r), d, torch.where(bad[:, None], nan, lgs), torch.where(bad, nan, val), nxt)

    r = SEARCHES[name](30)(poisoned, *model.root())
    assert r.nonfinite.shape == (3,) and r.nonfinite.dtype == torch.int64
    assert torch.equal(r.nonfinite, expected) and (r.nonfinite > 0).all()
    assert torch.isfinite(r.action_weights).all() and torch.allclose(r.action_weights.sum(1), torch.ones(3))
    assert torch.isfinite(r.root_value).all() and torch.isfinite(r.qvalues).all()
    assert ((r.action >= 0) & (r.action < 3)).all()
    for f in ("node_values", "raw_values", "children_rewards", "children_values", "prior"):
        assert torch.isfinite(getattr(r.tree, f)).all(), f
    clean = SEARCHES[name](30)(model, *model.root())
    assert (clean.nonfinite == 0).all()


def test_every_answer_nonfinite_is_counted_not_raised():
    model = TableModel(2)
    lg, v, s = model.root()

    def nan(state, action):
        r, d, lgs, val, nxt = model(state, action)
        return r, d * float("inf"), lgs, val * float("nan"), nxt

    r = MuZeroSearch(num_simulations=3)(nan, lg, v, s)
    assert r.nonfinite.tolist() == [3, 3]
    assert torch.isfinite(r.action_weights).all() and torch.isfinite(r.root_value).all()


# ----------------------------------------------------------------------------------------- goldens
def _golden_cases() -> dict:
    model = TableModel(3, seed=31, actions=4, horizon=5, n=6, value_noise=0.4)
    lg, v, s = model.root()
    invalid = torch.tensor([[False, False, False, False], [True, False, False, False], [False, True, True, False]])
    game = TicTacToe()
    boards = torch.stack([TicTacToe.board([], []), TicTacToe.board([4], [0]), TicTacToe.board([0, 8], [4, 2])])
    out = {}
    for name in SEARCHES:
        r = SEARCHES[name](24)(model, lg, v, s, invalid_actions=invalid)
        t = SEARCHES[name](48, zero_sum=True)(game, game.logits(boards), torch.zeros(3), boards,
                                               invalid_actions=boards != 0)
        for label, res in (("mdp", r), ("tictactoe", t)):
            out[f"{name}/{label}"] = {
                "action": res.action.tolist(),
                "visit_counts": res.visit_counts.tolist(),
                "node_visits": res.tree.node_visits[:, :12].tolist(),
                "root_value": [round(float(x), 4) for x in res.root_value],
            }
    return out


def test_golden_visit_counts():
    """Visit counts on fixed models; regenerate with RECEDE_UPDATE_GOLDEN=1 after an intended change."""
    cases = _golden_cases()
    if os.environ.get("RECEDE_UPDATE_GOLDEN") == "1" or not GOLDEN.exists():
        GOLDEN.parent.mkdir(parents=True, exist_ok=True)
        lines = [f"  {json.dumps(k)}: {json.dumps(cases[k], sort_keys=True)}" for k in sorted(cases)]
        GOLDEN.write_text("{\n" + ",\n".join(lines) + "\n}\n")
        if os.environ.get("RECEDE_UPDATE_GOLDEN") != "1":
            pytest.skip("golden file written; rerun to compare")
    stored = json.loads(GOLDEN.read_text())
    assert sorted(stored) == sorted(cases)
    for key, want in stored.items():
        got = cases[key]
        for field in ("action", "visit_counts", "node_visits"):
            assert got[field] == want[field], (key, field)
        assert np.allclose(got["root_value"], want["root_value"], atol=2e-4), key
