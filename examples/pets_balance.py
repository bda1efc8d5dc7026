"""PETS from scratch on continuous CartPole balance: a probabilistic ensemble, particles, iCEM.

    python examples/pets_balance.py        # prints returns: [28.0, 129.0, 189.0, 200.0, 200.0, 196.0] (a few minutes)
"""

import torch

from recede import PETS, pets_preset

torch.set_num_threads(1)  # as recede's CLI does by default: a second thread stalls whenever the other core is busy

config = pets_preset("cartpole-balance")  # 5 members, TS-inf, 5 particles, iCEM, known reward
agent = PETS("cartpole-balance", config=config, run_dir="runs/example-pets-balance")
history = agent.learn(episodes=6)  # one random seed episode, then fit -> plan -> act, per episode
print("returns:", [round(h["ret"], 1) for h in history])
agent.save("runs/example-pets-balance/agent")
