"""MPC on Gymnasium's Pendulum-v1 with its exact model: the receding-horizon loop in one screen.

    python examples/pendulum_mpc.py
"""

import gymnasium as gym

from recede import CEM, MPC
from recede.models.oracles import PendulumModel

env = gym.make("Pendulum-v1")
planner = CEM(horizon=20, samples=1000, iterations=5, elites=100, action_low=-2.0, action_high=2.0, seed=0)
mpc = MPC(PendulumModel(), planner, discount=1.0, compile=True)  # compile: ~10 s once, then ~3 ms a step

for episode in range(3):
    obs, _ = env.reset(seed=episode)
    mpc.reset()
    total, done = 0.0, False
    while not done:
        action = mpc.act(obs)  # encode/observe -> plan -> first action -> shift the warm start
        obs, reward, terminated, truncated, _ = env.step(action)
        total, done = total + reward, terminated or truncated
    print(f"episode {episode}: return {total:.1f}")
