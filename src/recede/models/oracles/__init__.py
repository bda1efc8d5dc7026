"""Oracle world models: the true dynamics of classic tasks in batched, differentiable torch.

Every planner can be tested on these without learning anything. Each env oracle also bridges to its
Gymnasium env: ``oracle.set_env_state(env, state)`` puts a (reset) env into a model state and
``oracle.state_from_env(env)`` reads it back, so a benchmark can start from a chosen state (e.g.
``PendulumModel.make_state(math.pi, 0.0)``, the pendulum hanging down).

- :class:`PendulumModel` — Gymnasium ``Pendulum-v1``; state ``(theta, theta_dot)``.
- :class:`MountainCarContinuousModel` — Gymnasium ``MountainCarContinuous-v0``; state ``(pos, vel)``.
- :class:`CartPoleModel` — ``cartpole-balance`` / ``-swingup``; state ``(x, x_dot, theta, theta_dot)``.
- :class:`LinearQuadratic` — a linear system with quadratic reward and its exact Riccati optimum.
- :func:`oracle_for` / :func:`oracle_names` — the oracle of a ``recede.envs`` name.
"""

from recede.models.oracles._base import OracleModel, angle_normalize
from recede.models.oracles._cartpole import CartPoleModel
from recede.models.oracles._lq import LinearQuadratic, RiccatiSolution
from recede.models.oracles._mountain_car import MountainCarContinuousModel
from recede.models.oracles._pendulum import PendulumModel
from recede.models.oracles._registry import oracle_for, oracle_names

__all__ = [
    "OracleModel",
    "PendulumModel",
    "MountainCarContinuousModel",
    "CartPoleModel",
    "LinearQuadratic",
    "RiccatiSolution",
    "oracle_for",
    "oracle_names",
    "angle_normalize",
]
