"""Connect Four (6 rows x 7 columns) as a two-player Gymnasium environment, and an alpha-beta player.

The board is 42 cells, index ``7 * row + col`` with row 0 at the top; a move names a column (0-6) and
the stone drops to the lowest empty cell. Four in a row (horizontal, vertical or diagonal) wins. The
observation, reward and info follow :mod:`recede.envs._boardgame` (the mover's point of view).

:func:`connect4_move_values` scores every move by a depth-limited negamax search with alpha-beta pruning
(exact wins and losses within the depth, a window-count heuristic at its leaves), compiled with numba;
:func:`negamax_move` plays one of the best moves at random: the evaluation opponent of the MuZero recipe.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from recede.envs._boardgame import BoardGameEnv

__all__ = ["ConnectFourEnv", "connect4_winner", "connect4_move_values", "negamax_move", "connect4_render"]

ROWS, COLS = 6, 7
_WIN = 1_000_000.0
_ORDER = np.array([3, 2, 4, 1, 5, 0, 6], dtype=np.int64)  # centre first: better pruning


def _windows() -> np.ndarray:
    """The 69 lines of four cells, ``int64 [69, 4]``."""
    out = []
    for r in range(ROWS):
        for c in range(COLS):
            for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
                cells = [(r + k * dr, c + k * dc) for k in range(4)]
                if all(0 <= rr < ROWS and 0 <= cc < COLS for rr, cc in cells):
                    out.append([rr * COLS + cc for rr, cc in cells])
    return np.array(out, dtype=np.int64)


_WINDOWS = _windows()


@njit(cache=True, nogil=True)
def _wins_at(board, cell, player):
    """Whether ``player``'s stone on ``cell`` completes four in a row."""
    r0 = cell // COLS
    c0 = cell % COLS
    for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
        n = 1
        for sign in (1, -1):
            r = r0 + sign * dr
            c = c0 + sign * dc
            while 0 <= r < ROWS and 0 <= c < COLS and board[r * COLS + c] == player:
                n += 1
                r += sign * dr
                c += sign * dc
        if n >= 4:
            return True
    return False


@njit(cache=True, nogil=True)
def _heuristic(board, player, windows):
    """Position score for ``player``: open windows with 2 or 3 own stones, minus the opponent's, plus centre."""
    score = 0.0
    for w in range(windows.shape[0]):
        mine = 0
        theirs = 0
        for k in range(4):
            v = board[windows[w, k]]
            if v == player:
                mine += 1
            elif v == -player:
                theirs += 1
        if theirs == 0:
            score += 10.0 if mine == 3 else (3.0 if mine == 2 else 0.0)
        elif mine == 0:
            score -= 12.0 if theirs == 3 else (3.0 if theirs == 2 else 0.0)
    for r in range(ROWS):
        v = board[r * COLS + COLS // 2]
        score += 2.0 * v * player
    return score


@njit(cache=True, nogil=True)
def _negamax(board, heights, player, depth, alpha, beta, windows, order):
    """Score of the position for ``player`` (to move), searched ``depth`` plies deep."""
    best = -math.inf
    moved = False
    for i in range(COLS):
        c = order[i]
        if heights[c] == ROWS:
            continue
        moved = True
        cell = (ROWS - 1 - heights[c]) * COLS + c
        board[cell] = player
        heights[c] += 1
        if _wins_at(board, cell, player):
            score = _WIN + depth  # a sooner win scores higher
        elif depth <= 1:
            score = _heuristic(board, player, windows)
        else:
            score = -_negamax(board, heights, -player, depth - 1, -beta, -alpha, windows, order)
        board[cell] = 0
        heights[c] -= 1
        if score > best:
            best = score
        if best > alpha:
            alpha = best
        if alpha >= beta:
            break
    if not moved:
        return 0.0  # a full board: draw
    return best


def _check_board(board: Any) -> np.ndarray:
    b = np.asarray(board).reshape(-1)
    if b.shape != (ROWS * COLS,):
        raise ValueError(f"board must have 42 cells (shape [42] or [6, 7]), got shape {np.shape(board)}")
    if not np.isin(b, (-1, 0, 1)).all():
        raise ValueError("board cells must be -1, 0 or +1")
    nx, no = int((b == 1).sum()), int((b == -1).sum())
    if nx - no not in (0, 1):
        raise ValueError(f"board is not reachable: {nx} and {no} stones (the first player, +1, moves first)")
    grid = b.reshape(ROWS, COLS)
    for c in range(COLS):
        col = grid[:, c]
        filled = np.flatnonzero(col != 0)
        if filled.size and (col[filled[0]:] == 0).any():
            raise ValueError(f"column {c} has a floating stone (stones drop to the lowest empty cell)")
    return b.astype(np.int8)


def connect4_winner(board: Any) -> int:
    """``+1`` if the first player has four in a row, ``-1`` if the second has, 0 otherwise."""
    b = np.asarray(board).reshape(-1)
    for w in _WINDOWS:
        s = int(b[w].sum())
        if s == 4:
            return 1
        if s == -4:
            return -1
    return 0


def connect4_move_values(board: Any, depth: int = 4) -> np.ndarray:
    """Negamax value of every column for the player to move, ``float64 [7]`` (NaN on full columns).

    ``+1e6 + d`` means a forced win (sooner: larger ``d``), ``-1e6 - d`` a forced loss, within ``depth``
    plies; other values are the heuristic at the search's leaves. A finished game raises ValueError.
    """
    if not isinstance(depth, int) or depth < 1:
        raise ValueError(f"depth must be an int >= 1, got {depth!r}")
    b = _check_board(board)
    if connect4_winner(b) != 0 or not (b[:COLS] == 0).any():
        raise ValueError("the game on this board is over; there is no move to value")
    player = 1 if int((b == 1).sum()) == int((b == -1).sum()) else -1
    heights = (b.reshape(ROWS, COLS) != 0).sum(axis=0).astype(np.int64)
    out = np.full(COLS, np.nan)
    work = b.copy()
    for c in range(COLS):
        if heights[c] == ROWS:
            continue
        cell = (ROWS - 1 - heights[c]) * COLS + c
        work[cell] = player
        heights[c] += 1
        if _wins_at(work, cell, player):
            out[c] = _WIN + depth
        elif not (heights < ROWS).any():
            out[c] = 0.0
        elif depth == 1:
            out[c] = _heuristic(work, player, _WINDOWS)
        else:
            out[c] = -_negamax(work, heights, -player, depth - 1, -math.inf, math.inf, _WINDOWS, _ORDER)
        work[cell] = 0
        heights[c] -= 1
    return out


def negamax_move(board: Any, rng: np.random.Generator | None = None, *, depth: int = 4) -> int:
    """One of the best columns by :func:`connect4_move_values` (uniformly among ties with ``rng``)."""
    q = connect4_move_values(board, depth)
    best = np.flatnonzero(q == np.nanmax(q))
    return int(best[0] if rng is None else rng.choice(best))


def connect4_render(board: Any) -> str:
    """The board as text, top row first (``X`` moves first, ``O`` second), with the column numbers 1-7."""
    b = np.asarray(board).reshape(ROWS, COLS)
    sym = {1: "X", -1: "O", 0: "."}
    rows = [" ".join(sym[int(v)] for v in row) for row in b]
    return "\n".join(rows + [" ".join(str(c + 1) for c in range(COLS))])


class ConnectFourEnv(BoardGameEnv):
    """Two-player Connect Four; observations and rewards are from the mover's point of view (see module).

    Args:
        opponent_depth: the plies :meth:`expert_move` searches (the recipe's evaluation opponent).
    """

    rows, cols, num_actions = ROWS, COLS, COLS

    def __init__(self, render_mode: str | None = None, opponent_depth: int = 4) -> None:
        super().__init__(render_mode)
        if not isinstance(opponent_depth, int) or opponent_depth < 1:
            raise ValueError(f"opponent_depth must be an int >= 1, got {opponent_depth!r}")
        self.opponent_depth = opponent_depth
        # the game is invariant under the left-right mirror: (cell permutations [2, 42], move permutations [2, 7])
        cells = np.arange(ROWS * COLS).reshape(ROWS, COLS)
        self.symmetries = (np.stack([cells.reshape(-1), cells[:, ::-1].reshape(-1)]),
                           np.stack([np.arange(COLS), np.arange(COLS)[::-1]]))

    def legal_moves(self) -> np.ndarray:
        return self.board[:COLS] == 0

    def _cell(self, action: int) -> int:
        column = self.board[action::COLS]
        return int(np.flatnonzero(column == 0)[-1]) * COLS + action

    def _wins(self, cell: int) -> bool:
        return bool(_wins_at(self.board, cell, int(self.board[cell])))

    def _check_start(self, board: np.ndarray) -> None:
        b = _check_board(board)
        if connect4_winner(b) != 0 or not (b[:COLS] == 0).any():
            raise ValueError("options['board'] must be a position where the game is not over")

    def render_board(self) -> str:
        return connect4_render(self.board)

    def expert_move(self, rng: np.random.Generator | None = None) -> int:
        """The alpha-beta player's move in the current position (:func:`negamax_move`)."""
        return negamax_move(self.board, rng, depth=self.opponent_depth)
