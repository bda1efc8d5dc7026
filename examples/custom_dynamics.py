"""Plug your own batched dynamics into recede (as with pytorch_mppi) and plan 64 problems at once.

    python examples/custom_dynamics.py
"""

import torch

from recede import MPPI, FunctionModel, Objective


def step(state, action):  # state [..., 2] (position, velocity), action [..., 1]
    pos, vel = state.unbind(-1)
    vel = vel + 0.1 * action[..., 0]
    return torch.stack([pos + 0.1 * vel, vel], dim=-1)


def reward(state, action, next_state):  # [...]: reach position 1 and stop there
    return -((next_state[..., 0] - 1.0) ** 2) - 0.1 * next_state[..., 1] ** 2 - 0.01 * action[..., 0] ** 2


model = FunctionModel(step=step, reward=reward)
objective = Objective(model, horizon=30, discount=1.0)
planner = MPPI(horizon=30, samples=256, iterations=4, temperature=0.5, noise_std=0.5,
               action_low=-1.0, action_high=1.0, seed=0)

start = torch.zeros(64, 2)  # B = 64 independent problems
start[:, 0] = torch.linspace(-1, 1, 64)
state = planner.init(batch_size=64)
for _ in range(3):  # a few replans from the same start, warm-started
    result = planner.plan(objective.bind(start), state)
    state = result.state
print("first actions of rows 0, 32, 63:", result.action[[0, 32, 63], 0].tolist())
print("predicted returns:", result.predicted_return[[0, 32, 63]].tolist())
