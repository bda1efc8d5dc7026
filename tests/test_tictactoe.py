"""Tic-tac-toe: rules, terminal states, winner, legal-move mask, and the perfect minimax player."""

from __future__ import annotations

import numpy as np
import pytest

import recede.envs as envs
from recede.envs import TicTacToeEnv, minimax_move, tictactoe_minimax, tictactoe_winner


def test_registered_and_spaces():
    assert "tictactoe" in envs.names()
    env = envs.make("tictactoe")
    obs, info = env.reset()
    assert obs.shape == (3, 3, 3) and obs.dtype == np.float32
    assert info["action_mask"].all() and info["to_play"] == 0
    assert env.action_space.n == 9


def test_mover_point_of_view_and_mask():
    env = TicTacToeEnv()
    obs, _ = env.reset()
    assert obs[2].all()  # X to move
    obs, r, term, trunc, info = env.step(4)
    assert (r, term, trunc) == (0.0, False, False)
    assert info["to_play"] == 1 and not info["action_mask"][4] and info["action_mask"].sum() == 8
    # O to move: the X stone is the opponent's (plane 1), and plane 2 says O is to move
    assert obs[1, 1, 1] == 1 and obs[0].sum() == 0 and not obs[2].any()


def test_win_draw_illegal():
    env = TicTacToeEnv()
    env.reset()
    for a in (0, 3, 1, 4):
        env.step(a)
    _, r, term, _, info = env.step(2)  # X completes the top row
    assert r == 1.0 and term and info["winner"] == 0
    with pytest.raises(RuntimeError):
        env.step(5)
    env.reset()
    for a in (0, 1, 2, 4, 3, 5, 7, 6):
        _, r, term, _, _ = env.step(a)
        assert not term
    _, r, term, _, info = env.step(8)
    assert r == 0.0 and term and info["winner"] == -1
    env.reset()
    env.step(0)
    _, r, term, _, info = env.step(0)
    assert r == -1.0 and term and info["illegal"] and info["winner"] == 0


def test_winner_function():
    assert tictactoe_winner([1, 1, 1, -1, -1, 0, 0, 0, 0]) == 1
    assert tictactoe_winner([-1, 1, 1, 1, -1, 0, 1, 0, -1]) == -1
    assert tictactoe_winner(np.zeros(9)) == 0


def test_minimax_values():
    assert np.all(tictactoe_minimax(np.zeros(9)) == 0)  # the empty board is a draw whatever X plays
    # X to move can win at once on cell 2
    b = np.array([1, 1, 0, -1, -1, 0, 0, 0, 0])
    q = tictactoe_minimax(b)
    assert q[2] == 1 and np.isnan(q[0])
    assert minimax_move(b) == 2
    # O to move must block cell 2 (everything else loses)
    b = np.array([1, 1, 0, 0, -1, 0, 0, 0, 0])
    q = tictactoe_minimax(b)
    assert q[2] == 0 and np.nanmax(np.delete(q, 2)) == -1
    # a fork: X plays corner 8 and wins by force (two threats)
    b = np.array([1, 0, 0, 0, -1, 0, 0, 0, 1])  # X to move? no: counts X=2, O=1 -> O to move
    assert np.nanmax(tictactoe_minimax(b)) == 0
    b = np.array([1, -1, 0, 0, 0, 0, 0, 0, 0])  # X to move: corner/centre play forces a win
    q = tictactoe_minimax(b)
    assert np.nanmax(q) == 1 and q[4] == 1
    with pytest.raises(ValueError):
        tictactoe_minimax([1, 1, 1, -1, -1, 0, 0, 0, 0])


@pytest.mark.parametrize("minimax_first", [True, False])
def test_minimax_never_loses_to_random(minimax_first):
    rng = np.random.default_rng(0)
    env = TicTacToeEnv()
    wins = 0
    for _ in range(150):
        _, info = env.reset()
        mm = 0 if minimax_first else 1
        while True:
            if env.to_play == mm:
                a = minimax_move(env.board, rng)
            else:
                a = int(rng.choice(np.flatnonzero(info["action_mask"])))
            _, _, term, _, info = env.step(a)
            if term:
                assert info["winner"] in (mm, -1)
                wins += info["winner"] == mm
                break
    assert wins > 100  # a perfect player beats a random one most of the time


def test_minimax_vs_minimax_draws():
    rng = np.random.default_rng(1)
    env = TicTacToeEnv()
    for _ in range(20):
        env.reset()
        while True:
            _, _, term, _, info = env.step(minimax_move(env.board, rng))
            if term:
                assert info["winner"] == -1
                break
