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

import gymnasium as gym
import numpy as np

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


class TicTacToeEnv(gym.Env):
    """Two-player tic-tac-toe; observations and rewards are from the mover's point of view (see module)."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(0.0, 1.0, (3, 3, 3), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(9)
        self.symmetries = board_symmetries(3)  # the game is invariant under them (see board_symmetries)
        self.board = np.zeros(9, dtype=np.int8)
        self.done = True

    @property
    def to_play(self) -> int:
        """0 when X is to move, 1 when O is."""
        return 0 if int((self.board == 1).sum()) == int((self.board == -1).sum()) else 1

    def observation(self) -> np.ndarray:
        p = 1 if self.to_play == 0 else -1
        obs = np.zeros((3, 3, 3), dtype=np.float32)
        obs[0] = (self.board == p).reshape(3, 3)
        obs[1] = (self.board == -p).reshape(3, 3)
        obs[2] = 1.0 if p == 1 else 0.0
        return obs

    def _info(self) -> dict[str, Any]:
        return {"action_mask": self.board == 0, "to_play": self.to_play, "board": self.board.copy()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.board = np.zeros(9, dtype=np.int8)
        if options and "board" in options:
            b = _as_board(options["board"])
            if tictactoe_winner(b) != 0 or 0 not in b:
                raise ValueError("options['board'] must be a position where the game is not over")
            self.board = np.array(b, dtype=np.int8)
        self.done = False
        return self.observation(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.done:
            raise RuntimeError("step() called on a finished game; call reset() first")
        a = int(np.asarray(action).reshape(-1)[0])
        if not 0 <= a < 9:
            raise ValueError(f"action must be a cell 0..8, got {a}")
        mover = self.to_play
        if self.board[a] != 0:
            self.done = True
            info = self._info() | {"winner": 1 - mover, "illegal": True}
            return self.observation(), -1.0, True, False, info
        self.board[a] = 1 if mover == 0 else -1
        w = tictactoe_winner(self.board)
        info = self._info()
        if w != 0:
            self.done = True
            info["winner"] = mover
            return self.observation(), 1.0, True, False, info
        if not (self.board == 0).any():
            self.done = True
            info["winner"] = -1
            return self.observation(), 0.0, True, False, info
        return self.observation(), 0.0, False, False, info

    def render(self) -> str | None:
        if self.render_mode == "ansi":
            return tictactoe_render(self.board)
        return None
