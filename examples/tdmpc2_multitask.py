"""One TD-MPC2 model for two embodiments (cartpole: 1 action, reacher: 2), and planning for one of its tasks with
the library's own MPC and MPPI: the task is chosen by binding it into the model.

    recede train tdmpc2 --env dmc:cartpole-balance,dmc:reacher-easy --out runs/mt   # the real run (hours on a CPU)
    python examples/tdmpc2_multitask.py runs/mt dmc:reacher-easy                     # plan for one of its tasks
    python examples/tdmpc2_multitask.py          # no run given: trains a tiny debug run first (well under a minute)

Needs dm_control (pip install -e ".[dmc]").
"""

import sys

import torch

from recede import MPC, MPPI, TDMPC2, tdmpc2_preset
from recede.envs import make, pad_env

torch.set_num_threads(1)  # as recede's CLI does by default: a second thread stalls whenever the other core is busy

if len(sys.argv) > 1:
    run = sys.argv[1]
else:  # a debug-sized run, only so that the rest has a model to load
    run = "runs/example-tdmpc2-multitask"
    config = tdmpc2_preset("dmc:cartpole-balance,dmc:reacher-easy", "debug", steps=240, seed_steps=60,
                           max_episode_steps=40)
    TDMPC2(config=config, run_dir=run, tensorboard=False).learn()

agent = TDMPC2.load(run)  # the run's latest checkpoint: one model, all its tasks
task = sys.argv[2] if len(sys.argv) > 2 else agent.tasks[-1]

# The task-bound view of the model: every head sees the task's embedding, and its action mask (the padded action
# dims of a smaller embodiment) is what MPPI keeps at zero in every sample. The planner knows nothing of tasks.
model = agent.model.for_task(task)
planner = MPPI(horizon=3, samples=256, iterations=6, elites=32, temperature=2.0, noise_std=2.0, action_low=-1.0,
               action_high=1.0, action_dim=agent.action_dim, update_std=True, policy_samples=16, seed=0)
mpc = MPC(model, planner, discount=agent.for_task(task).discount)

# the task's env seen through the model's sizes: observations zero-padded, actions of the largest embodiment
env = pad_env(make(task), obs_dim=agent.obs_dim, action_dim=agent.action_dim)
obs, _ = env.reset(seed=0)
total, steps, done = 0.0, 0, False
while not done and steps < agent.for_task(task).episode_limit:
    action = mpc.act(obs)  # [A]: the padded dims are exactly 0
    obs, reward, terminated, truncated, _ = env.step(action)
    total, steps, done = total + reward, steps + 1, terminated or truncated
print(f"{task}: return {total:.1f} over {steps} steps, planned with the multi-task model of {', '.join(agent.tasks)}")
