"""Tic-tac-toe as a two-player Gymnasium environment, and a perfect (minimax) player for evaluation.

The board is nine cells, index ``3 * row + col``, each ``+1`` (X, who moves first), ``-1`` (O) or 0.
Players alternate inside one environment (self-play): every observation and every reward is from the
point of view of the player **to move** / **who just moved**, so a learner sees one game with values
that flip sign per ply (search with ``zero_sum=True``).

- observation: ``float32 [3, 3, 3]``: plane 0 the mover's stones, plane 1 the opponent's, plane 2 all
  ones when X is to move (so the side to move is visible to a convolutional net).
- action: ``Discrete(9)``, the cell to play.
- reward: ``+1`` to the player whose move completes a line, 0 otherwise (a draw is 0). An illegal move
  ends the game with ``-1`` for the player who made it.
- info: ``action_mask`` (bool ``[9]``, True where a move is legal), ``to_play`` (0 = X, 1 = O),
  ``board`` (int8 ``[9]``), and at the end ``winner`` (0 = X, 1 = O, -1 = draw).

:func:`tictactoe_minimax` solves any position exactly (the whole game is solved once and cached), and
:func:`minimax_move` plays one of the optimal moves at random: an opponent that never loses.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np

from recede.envs._boardgame import BoardGameEnv

__all__ = ["TicTacToeEnv", "tictactoe_minimax", "minimax_move", "tictactoe_winner", "tictactoe_render",
           "TICTACTOE_LINES", "board_symmetries"]

TICTACTOE_LINES = ((0, 1, 2), (3, 4, 5), (6, 7, 8), (0, 3, 6), (1, 4, 7), (2, 5, 8), (0, 4, 8), (2, 4, 6))


def board_symmetries(n: int = 3) -> np.ndarray:
    """The 8 symmetries of an ``n x n`` board as cell permutations ``int64 [8, n*n]``.

    Row ``g`` maps a board to its image: ``image[i] = board[perm[g, i]]`` (the identity first); a move
    to cell ``a`` becomes the move to ``argsort(perm[g])[a]``.
    """
    idx = np.arange(n * n).reshape(n, n)
    out = []
    for k in range(4):
        r = np.rot90(idx, k)
        out += [r.reshape(-1), np.fliplr(r).reshape(-1)]
    return np.stack(out).astype(np.int64)


def _as_board(board: Any) -> tuple[int, ...]:
    b = np.asarray(board).reshape(-1)
    if b.shape != (9,):
        raise ValueError(f"board must have 9 cells (shape [9] or [3, 3]), got shape {np.shape(board)}")
    t = tuple(int(x) for x in b)
    if any(x not in (-1, 0, 1) for x in t):
        raise ValueError(f"board cells must be -1, 0 or +1, got {t}")
    nx, no = t.count(1), t.count(-1)
    if nx - no not in (0, 1):
        raise ValueError(f"board is not reachable: {nx} X and {no} O stones (X moves first)")
    return t


def tictactoe_winner(board: Any) -> int:
    """``+1`` if X has a line, ``-1`` if O has one, 0 otherwise (game on or drawn)."""
    b = np.asarray(board).reshape(-1)
    for i, j, k in TICTACTOE_LINES:
        s = int(b[i]) + int(b[j]) + int(b[k])
        if s == 3:
            return 1
        if s == -3:
            return -1
    return 0


def _to_move(b: tuple[int, ...]) -> int:
    return 1 if b.count(1) == b.count(-1) else -1


@cache
def _solve(b: tuple[int, ...]) -> int:
    """The value of ``b`` for the player to move: +1 win, 0 draw, -1 loss (``b`` not yet decided)."""
    p = _to_move(b)
    best = -2
    for a in range(9):
        if b[a] == 0:
            nb = b[:a] + (p,) + b[a + 1:]
            if tictactoe_winner(nb) == p:
                return 1
            v = 0 if 0 not in nb else -_solve(nb)
            if v > best:
                best = v
                if best == 1:
                    return 1
    return best


@cache
def _action_values(b: tuple[int, ...]) -> tuple[float, ...]:
    p = _to_move(b)
    out = []
    for a in range(9):
        if b[a] != 0:
            out.append(float("nan"))
            continue
        nb = b[:a] + (p,) + b[a + 1:]
        if tictactoe_winner(nb) == p:
            out.append(1.0)
        elif 0 not in nb:
            out.append(0.0)
        else:
            out.append(float(-_solve(nb)))
    return tuple(out)


def tictactoe_minimax(board: Any) -> np.ndarray:
    """Exact value of every move in ``board`` for the player to move.

    Args:
        board: ``[9]`` or ``[3, 3]`` cells in {-1, 0, +1} (X = +1 moves first).

    Returns:
        ``float64 [9]``: +1 (the move wins with best play), 0 (draw), -1 (loses); NaN on occupied cells.
        A finished board (a line or no empty cell) raises ValueError.
    """
    b = _as_board(board)
    if tictactoe_winner(b) != 0 or 0 not in b:
        raise ValueError("the game on this board is over; there is no move to value")
    return np.array(_action_values(b), dtype=np.float64)


def minimax_move(board: Any, rng: np.random.Generator | None = None) -> int:
    """One of the optimal moves of ``board`` (uniformly among them with ``rng``, else the first)."""
    q = tictactoe_minimax(board)
    best = np.flatnonzero(q == np.nanmax(q))
    return int(best[0] if rng is None else rng.choice(best))


def tictactoe_render(board: Any) -> str:
    """The board as three text lines; empty cells show their move number 1-9."""
    b = np.asarray(board).reshape(-1)
    sym = {1: "X", -1: "O"}
    rows = [" | ".join(sym.get(int(b[3 * r + c]), str(3 * r + c + 1)) for c in range(3)) for r in range(3)]
    return "\n---------\n".join(rows)


class TicTacToeEnv(BoardGameEnv):
    """Two-player tic-tac-toe; observations and rewards are from the mover's point of view (see module)."""

    rows = cols = 3
    num_actions = 9

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode)
        self.symmetries = board_symmetries(3)  # the game is invariant under them (see board_symmetries)

    def legal_moves(self) -> np.ndarray:
        return self.board == 0

    def _cell(self, action: int) -> int:
        return action

    def _wins(self, cell: int) -> bool:
        return tictactoe_winner(self.board) != 0

    def _check_start(self, board: np.ndarray) -> None:
        b = _as_board(board)
        if tictactoe_winner(b) != 0 or 0 not in b:
            raise ValueError("options['board'] must be a position where the game is not over")

    def render_board(self) -> str:
        return tictactoe_render(self.board)

    def expert_move(self, rng: np.random.Generator | None = None) -> int:
        """The perfect player's move in the current position (:func:`minimax_move`)."""
        return minimax_move(self.board, rng)
