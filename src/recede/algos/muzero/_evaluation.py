"""MuZero's evaluation: games against a board game's expert, or returns of noise-free episodes."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from recede.algos.muzero._envs import legal_mask, make_discrete_env

if TYPE_CHECKING:
    from recede.algos.muzero._agent import MuZero

__all__ = ["play_vs_expert", "play_vs_minimax", "evaluate_returns"]


def play_vs_expert(agent: MuZero, games: int, *, agent_first: bool, simulations: int | None = None,
                   seed: int = 0, record: list[tuple[float, int]] | None = None) -> dict[str, int]:
    """``games`` games of ``agent`` against its board game's expert player (``env.expert_move``: the perfect
    minimax player of tic-tac-toe, the alpha-beta player of Connect Four; seeded random among its best
    moves), played side by side with one batched search per agent move.

    Returns ``{"wins", "draws", "losses"}`` from the agent's side. ``record``: a list that receives one
    ``(score, agent moves)`` pair per game in game order (score +1 a win, 0 a draw, -1 a loss).
    """
    rng = np.random.default_rng(seed)
    envs = [make_discrete_env(agent.config.env).unwrapped for _ in range(games)]
    if not hasattr(envs[0], "expert_move"):
        raise ValueError(f"{agent.config.env!r} has no expert player to play against (a board game's expert_move)")
    obs = np.zeros((games, *agent.obs_shape), np.float32)
    legal = np.ones((games, agent.num_actions), bool)
    for i, e in enumerate(envs):
        obs[i], info = e.reset()
        legal[i] = info["action_mask"]
    agent_player = 0 if agent_first else 1
    result = {"wins": 0, "draws": 0, "losses": 0}
    live = list(range(games))
    moved, scores = [0] * games, [0.0] * games
    while live:
        to_agent = [i for i in live if envs[i].to_play == agent_player]
        if to_agent:
            acts = agent.search(obs[to_agent], legal[to_agent], simulations=simulations).action.numpy()
            moves = dict(zip(to_agent, acts.tolist(), strict=True))
        else:
            moves = {}
        still = []
        for i in live:
            e = envs[i]
            a = moves[i] if i in moves else e.expert_move(rng)
            moved[i] += i in moves
            o, _, term, _, info = e.step(a)
            if term:
                w = info["winner"]
                result["draws" if w == -1 else ("wins" if w == agent_player else "losses")] += 1
                scores[i] = 0.0 if w == -1 else (1.0 if w == agent_player else -1.0)
            else:
                obs[i], legal[i] = o, info["action_mask"]
                still.append(i)
        live = still
    if record is not None:
        record.extend(zip(scores, moved, strict=True))
    return result


play_vs_minimax = play_vs_expert  # tic-tac-toe's expert is the perfect minimax player


def evaluate_returns(agent: MuZero, episodes: int, *, simulations: int | None = None, seed: int = 0) -> list[float]:
    """Undiscounted returns of ``episodes`` evaluation episodes (played side by side, no search noise)."""
    c = agent.config
    envs = [make_discrete_env(c.env, c.max_episode_steps) for _ in range(episodes)]
    A = agent.num_actions
    obs = np.zeros((episodes, *agent.obs_shape), np.float32)
    legal = np.ones((episodes, A), bool)
    for i, e in enumerate(envs):
        o, info = e.reset(seed=seed + i)
        obs[i], legal[i] = o, legal_mask(info, A)
    rets = [0.0] * episodes
    live = list(range(episodes))
    while live:
        acts = agent.search(obs[live], legal[live], simulations=simulations).action.numpy()
        still = []
        for i, a in zip(live, acts.tolist(), strict=True):
            o, r, term, trunc, info = envs[i].step(a)
            rets[i] += float(r)
            if not (term or trunc):
                obs[i], legal[i] = o, legal_mask(info, A)
                still.append(i)
        live = still
    for e in envs:
        e.close()
    return rets

