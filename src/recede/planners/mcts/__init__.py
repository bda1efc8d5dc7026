"""Tree search over a recurrent model: batched MuZero MCTS and Gumbel MuZero.

A search sees only ``recurrent(state, action [B]) -> (reward [B], discount [B], prior_logits [B, A],
value [B], next_state)`` and the roots' ``(prior_logits [B, A], value [B], state)``; it never imports
a model. The trees of all ``B`` roots live in preallocated ``[B, M, ...]`` arrays, walked by compiled
(numba) code once per simulation::

    search = MuZeroSearch(num_simulations=50, seed=0)
    result = search(recurrent, prior_logits, value, state, invalid_actions=mask)   # SearchResult
    warm = search.shift(result)            # the chosen child's subtree, for the next step
    result = search(recurrent, prior_logits, value, state, tree=warm)
"""

from recede.planners.mcts._kernels import considered_visits_table, sequence_of_considered_visits
from recede.planners.mcts._search import GumbelMuZeroSearch, MuZeroSearch, Recurrent, SearchResult
from recede.planners.mcts._tree import Tree

__all__ = [
    "MuZeroSearch", "GumbelMuZeroSearch", "SearchResult", "Tree", "Recurrent",
    "sequence_of_considered_visits", "considered_visits_table",
]
