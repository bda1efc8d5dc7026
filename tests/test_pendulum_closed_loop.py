"""Closed loop on the real Gymnasium Pendulum-v1 with the exact model: every planner swings up and holds.

3 seeded episodes of 200 steps each; the bar is an average return of at least -250 (a good controller
scores about -150 from random starts; a planner that never swings up scores below -1000).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from recede import CEM, ICEM, MPC, MPPI, GradientRefined
from recede.models.oracles import PendulumModel

H, N, ITERS = 15, 50, 2
BOUNDS = dict(action_low=-2.0, action_high=2.0)
PLANNERS = {
    "cem": lambda: CEM(horizon=H, samples=N, iterations=ITERS, elites=5, **BOUNDS),
    "icem": lambda: ICEM(horizon=H, samples=N, iterations=ITERS, elites=5, **BOUNDS),
    "mppi": lambda: MPPI(horizon=H, samples=N, iterations=ITERS, temperature=1.0, **BOUNDS),
    "gradient_refined_cem": lambda: GradientRefined(CEM(horizon=H, samples=N, iterations=ITERS, elites=5, **BOUNDS),
                                                    steps=2, lr=0.1),
}


@pytest.fixture(autouse=True)
def one_thread():
    """Planning steps here are small ops; on a shared 2-core machine a second intra-op thread only waits
    (iCEM's FFT stalled for milliseconds per call with two threads)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def run_episodes(planner, seeds=(0, 1, 2), steps: int = 200) -> list[float]:
    env = gym.make("Pendulum-v1")
    mpc = MPC(PendulumModel(), planner, discount=1.0)
    returns = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        mpc.reset()
        total = 0.0
        for _ in range(steps):
            action = mpc.act(obs)
            assert action.shape == (1,) and np.isfinite(action).all() and abs(action[0]) <= 2.0
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            assert not terminated
        assert truncated  # TimeLimit ended the episode at 200 steps
        returns.append(total)
    env.close()
    return returns


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_pendulum_closed_loop(name: str) -> None:
    returns = run_episodes(PLANNERS[name]())
    assert np.mean(returns) >= -250, f"{name}: returns {returns}"
