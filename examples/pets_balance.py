"""PETS from scratch on continuous CartPole balance: a probabilistic ensemble, particles, iCEM.

    python examples/pets_balance.py        # under a minute on 2 cores; here: 28, 129, 200, 200, 200, 200
"""

from recede import PETS, pets_preset

config = pets_preset("cartpole-balance")  # 5 members, TS-inf, 5 particles, iCEM, known reward
agent = PETS("cartpole-balance", config=config, run_dir="runs/example-pets-balance")
history = agent.learn(episodes=6)  # one random seed episode, then fit -> plan -> act, per episode
print("returns:", [round(h["ret"], 1) for h in history])
agent.save("runs/example-pets-balance/agent")
