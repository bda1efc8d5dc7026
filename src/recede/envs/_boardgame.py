"""Two-player board games as Gymnasium environments played by one agent against itself (self-play).

Every observation and every reward is from the point of view of the player **to move** / **who just
moved**, so a learner sees one game whose values flip sign per ply (search with ``zero_sum=True``):

- observation: ``float32 [3, rows, cols]``: plane 0 the mover's stones, plane 1 the opponent's, plane 2
  all ones when the first player is to move.
- reward: ``+1`` to the player whose move wins, 0 otherwise (a draw is 0). An illegal move ends the game
  with ``-1`` for the player who made it.
- info: ``action_mask`` (bool ``[A]``, True where a move is legal), ``to_play`` (0 = first player, 1 =
  second), ``board`` (int8 ``[rows * cols]``, +1 first player, -1 second, 0 empty) and at the end
  ``winner`` (0, 1, or -1 for a draw).

A game says how a move lands (:meth:`BoardGameEnv._cell`), which moves are legal and who has won.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["BoardGameEnv"]


class BoardGameEnv(gym.Env):
    """The self-play loop shared by recede's board games; subclasses set the board and the rules."""

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 2}
    rows: int
    cols: int
    num_actions: int

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode not in (None, "ansi", "rgb_array"):
            raise ValueError(f"render_mode must be None, 'ansi' or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(0.0, 1.0, (3, self.rows, self.cols), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(self.num_actions)
        self.board = np.zeros(self.rows * self.cols, dtype=np.int8)
        self.done = True

    # ------------------------------------------------------------------ the rules
    def legal_moves(self) -> np.ndarray:
        """bool ``[A]``: True where a move is legal on the current board."""
        raise NotImplementedError

    def _cell(self, action: int) -> int:
        """The cell a legal ``action`` fills."""
        raise NotImplementedError

    def _wins(self, cell: int) -> bool:
        """Whether the stone just placed on ``cell`` wins for its owner."""
        raise NotImplementedError

    def _check_start(self, board: np.ndarray) -> None:
        """Raise ValueError unless ``board`` is a position where the game is not over."""
        raise NotImplementedError

    def render_board(self) -> str:
        raise NotImplementedError

    # ------------------------------------------------------------------ the loop
    @property
    def to_play(self) -> int:
        """0 when the first player is to move, 1 when the second is."""
        return 0 if int((self.board == 1).sum()) == int((self.board == -1).sum()) else 1

    def observation(self) -> np.ndarray:
        p = 1 if self.to_play == 0 else -1
        obs = np.zeros((3, self.rows, self.cols), dtype=np.float32)
        obs[0] = (self.board == p).reshape(self.rows, self.cols)
        obs[1] = (self.board == -p).reshape(self.rows, self.cols)
        obs[2] = 1.0 if p == 1 else 0.0
        return obs

    def _info(self) -> dict[str, Any]:
        return {"action_mask": self.legal_moves(), "to_play": self.to_play, "board": self.board.copy()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """A new game, or the position ``options["board"]`` (which must not be over)."""
        super().reset(seed=seed)
        self.board = np.zeros(self.rows * self.cols, dtype=np.int8)
        if options and "board" in options:
            board = np.asarray(options["board"]).reshape(-1)
            self._check_start(board)
            self.board = board.astype(np.int8)
        self.done = False
        return self.observation(), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self.done:
            raise RuntimeError("step() called on a finished game; call reset() first")
        a = int(np.asarray(action).reshape(-1)[0])
        if not 0 <= a < self.num_actions:
            raise ValueError(f"action must be a move 0..{self.num_actions - 1}, got {a}")
        mover = self.to_play
        if not self.legal_moves()[a]:
            self.done = True
            info = self._info() | {"winner": 1 - mover, "illegal": True}
            return self.observation(), -1.0, True, False, info
        cell = self._cell(a)
        self.board[cell] = 1 if mover == 0 else -1
        info = self._info()
        if self._wins(cell):
            self.done = True
            info["winner"] = mover
            return self.observation(), 1.0, True, False, info
        if not info["action_mask"].any():
            self.done = True
            info["winner"] = -1
            return self.observation(), 0.0, True, False, info
        return self.observation(), 0.0, False, False, info

    def render(self) -> str | np.ndarray | None:
        """``"ansi"``: the board as text; ``"rgb_array"``: :meth:`board_image`."""
        if self.render_mode == "ansi":
            return self.render_board()
        if self.render_mode == "rgb_array":
            return self.board_image()
        return None

    def board_image(self, cell: int = 48) -> np.ndarray:
        """The board as ``uint8 [rows * cell, cols * cell, 3]``: a grid, the first player's stones red, the
        second's yellow (Connect Four's colours, also used for tic-tac-toe's X and O)."""
        h, w = self.rows * cell, self.cols * cell
        img = np.full((h, w, 3), (30, 70, 160), dtype=np.uint8)
        yy, xx = np.mgrid[0:cell, 0:cell]
        disc = (yy - (cell - 1) / 2) ** 2 + (xx - (cell - 1) / 2) ** 2 <= (0.4 * cell) ** 2
        colours = {0: (235, 235, 235), 1: (220, 40, 40), -1: (245, 200, 30)}
        for i, v in enumerate(self.board.tolist()):
            r, c = divmod(i, self.cols)
            block = img[r * cell:(r + 1) * cell, c * cell:(c + 1) * cell]
            block[disc] = colours[int(v)]
        img[::cell, :] = img[:, ::cell] = (10, 30, 80)
        return img
