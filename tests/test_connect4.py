"""Connect Four: the rules, the mover's point of view, the alpha-beta player, symmetries, MuZero on it."""

from __future__ import annotations

import numpy as np
import pytest

from recede.envs import ConnectFourEnv, connect4_move_values, connect4_winner, make, negamax_move

# a full board without four in a row (rows top to bottom)
DRAWN = ["XXOOXXO", "OOXXOOX", "XXOOXXO", "OOXXOOX", "XXOOXXO", "OOXXOOX"]


def board(rows: list[str]) -> np.ndarray:
    """A board from 6 strings, top row first: X (+1), O (-1), . (empty)."""
    return np.array([{"X": 1, "O": -1, ".": 0}[ch] for row in rows for ch in row], dtype=np.int8)


def play(env: ConnectFourEnv, columns: list[int]) -> tuple:
    out = None
    for c in columns:
        out = env.step(c)
    return out


def test_stones_drop_and_alternate():
    env = make("connect4")
    obs, info = env.reset()
    assert obs.shape == (3, 6, 7) and info["action_mask"].all() and info["to_play"] == 0
    obs, r, term, trunc, info = play(env, [3, 3, 4])
    assert (r, term, trunc) == (0.0, False, False)
    grid = env.board.reshape(6, 7)
    assert grid[5, 3] == 1 and grid[4, 3] == -1 and grid[5, 4] == 1 and (grid != 0).sum() == 3
    # O to move: plane 0 holds O's stones, plane 1 X's, plane 2 is zero
    assert info["to_play"] == 1 and obs[0].sum() == 1 and obs[1].sum() == 2 and obs[2].sum() == 0


@pytest.mark.parametrize(("moves", "name"), [
    ([0, 1, 0, 1, 0, 1, 0], "vertical"),
    ([0, 0, 1, 1, 2, 2, 3], "horizontal"),
    ([0, 1, 1, 2, 2, 3, 2, 3, 3, 6, 3], "diagonal up"),
    ([6, 5, 5, 4, 4, 3, 4, 3, 3, 0, 3], "diagonal down"),
])
def test_four_in_a_row_wins_for_the_mover(moves, name):
    env = make("connect4")
    env.reset()
    *_, info = play(env, moves[:-1])
    assert not env.done, name
    _, r, term, _, info = env.step(moves[-1])
    assert r == 1.0 and term and info["winner"] == 0 and connect4_winner(env.board) == 1, name


def test_full_column_is_illegal_and_loses():
    env = make("connect4")
    env.reset()
    *_, info = play(env, [2, 2, 2, 2, 2, 2])
    assert not info["action_mask"][2] and info["action_mask"].sum() == 6
    _, r, term, _, info = env.step(2)
    assert r == -1.0 and term and info["illegal"] and info["winner"] == 1
    with pytest.raises(RuntimeError, match="reset"):
        env.step(0)
    fresh = make("connect4")
    fresh.reset()
    with pytest.raises(ValueError, match="action"):
        fresh.step(7)


def test_a_full_board_without_a_line_is_a_draw():
    full = board(DRAWN)
    assert connect4_winner(full) == 0 and (full == 1).sum() == 21
    start = full.copy()
    start[2] = 0  # the top O of column 2: O to move, and its move fills the board
    env = make("connect4")
    env.reset(options={"board": start})
    assert env.to_play == 1 and env.legal_moves().sum() == 1
    _, r, term, _, info = env.step(2)
    assert r == 0.0 and term and info["winner"] == -1


def test_bad_start_positions_are_errors():
    env = make("connect4")
    floating = np.zeros(42, np.int8)
    floating[0] = 1
    with pytest.raises(ValueError, match="floating"):
        env.reset(options={"board": floating})
    too_many = np.zeros(42, np.int8)
    too_many[[41, 40]] = 1
    with pytest.raises(ValueError, match="reachable"):
        env.reset(options={"board": too_many})
    with pytest.raises(ValueError, match="42 cells"):
        env.reset(options={"board": np.zeros(9)})
    with pytest.raises(ValueError, match="opponent_depth"):
        ConnectFourEnv(opponent_depth=0)


def test_negamax_takes_the_win_and_blocks_the_loss():
    # X to move with three in the bottom row: column 3 wins at once
    win = board([".......", ".......", ".......", ".......", "OOO....", "XXX...."])
    q = connect4_move_values(win, 4)
    assert np.nanargmax(q) == 3 and q[3] > 1e6
    # O to move against X's three: only column 3 avoids losing
    block = board([".......", ".......", ".......", ".......", ".......", "XXX.OO."])
    q = connect4_move_values(block, 4)
    assert negamax_move(block) == 3
    assert (np.delete(q, 3) < -1e6).all()  # every other move loses at once


def test_move_values_mirror_with_the_board():
    rng = np.random.default_rng(0)
    env = make("connect4")
    cells, moves = env.symmetries
    assert cells.shape == (2, 42) and moves.shape == (2, 7) and (moves[1] == np.arange(7)[::-1]).all()
    for _ in range(5):
        env.reset()
        for _ in range(rng.integers(2, 10)):
            legal = np.flatnonzero(env.legal_moves())
            _, _, term, _, _ = env.step(int(rng.choice(legal)))
            if term:
                break
        if env.done:
            continue
        q = connect4_move_values(env.board, 3)
        qm = connect4_move_values(env.board[cells[1]], 3)
        np.testing.assert_allclose(np.nan_to_num(qm, nan=9), np.nan_to_num(q[moves[1]], nan=9))


def test_the_expert_beats_a_random_player():
    rng = np.random.default_rng(3)
    wins = 0
    for g in range(10):
        env = make("connect4")
        env.reset()
        expert = g % 2
        while True:
            a = env.expert_move(rng) if env.to_play == expert else int(rng.choice(np.flatnonzero(env.legal_moves())))
            _, _, term, _, info = env.step(a)
            if term:
                wins += info["winner"] == expert
                break
    assert wins >= 9


def test_muzero_debug_trains_and_plays_the_expert():
    from recede.algos import MuZero, muzero_preset, play_vs_expert

    agent = MuZero(config=muzero_preset("connect4", "debug"))
    row = agent.train()
    assert row["env_steps"] >= 80 and agent.updates > 0
    assert row["first_wins"] + row["first_draws"] + row["first_losses"] == 2
    res = play_vs_expert(agent, 3, agent_first=False, simulations=4, seed=1)
    assert sum(res.values()) == 3


def test_cli_train_and_play_connect4(tmp_path):
    import json

    from click.testing import CliRunner

    from recede.cli import cli

    run = tmp_path / "c4"
    runner = CliRunner()
    res = runner.invoke(cli, ["train", "muzero", "--env", "connect4", "--preset", "debug", "--out", str(run),
                              "--no-tensorboard"])
    assert res.exit_code == 0, res.output
    # the human always names column 4 (then 1..7 once it is full: a full column is refused, the next line read)
    moves = "\n".join(["4"] * 6 + [str(c) for c in range(1, 8)] * 6) + "\n"
    res = runner.invoke(cli, ["play", str(run), "--simulations", "4"], input=moves)
    assert res.exit_code == 0, res.output
    out = json.loads([ln for ln in res.output.splitlines() if ln.startswith("{")][-1])
    assert out["result"] in ("you win", "agent wins", "draw") and out["moves"][0] == 4
    assert "1 2 3 4 5 6 7" in res.output  # the board was drawn with its column numbers
