"""Gymnasium-API environments and a lazy registry (the lowest layer: imports nothing else of recede).

``recede.envs.make(name, **kwargs)`` builds an environment by name and ``recede.envs.names()`` lists
the names. Importing this package registers recede's own Gymnasium ids
(``recede/CartPoleBalance-v0``, ``recede/CartPoleSwingUp-v0``, ``recede/PendulumPixels-v0``), so
``gymnasium.make`` finds them too.

Registered names:

- ``Pendulum-v1``, ``MountainCarContinuous-v0``: Gymnasium's classic-control tasks.
- ``cartpole-balance`` (= ``recede/CartPoleBalance-v0``): continuous CartPole balance, mbrl-lib's task.
- ``cartpole-swingup`` (= ``recede/CartPoleSwingUp-v0``): continuous CartPole swing-up from hanging down.
- ``dmc:DOMAIN-TASK`` (``dmc:cartpole-swingup``, ``dmc:walker-walk``, ...): dm_control suite tasks
  (needs ``dm_control``), state vectors ``[D]`` float32 at action repeat 2 by default;
  ``bounded_angles=True`` observes the unlimited hinge angles the suite reports raw (reacher's shoulder,
  cheetah's ``rooty``) as (cos, sin) pairs, so a joint that has turned many times looks as one that has not.
- ``pendulum-pixels`` (= ``recede/PendulumPixels-v0``): Gymnasium's Pendulum-v1 (its dynamics and
  reward) observed as ``[3, 32, 32]`` uint8 frames drawn by NumPy from its exact state, action repeat 2
  (100 steps): the pixel task cheap enough for CI.
- ``tictactoe``, ``connect4``: two-player board games (self-play); ``Hopper-v5``, ``HalfCheetah-v5``,
  ``Walker2d-v5``, ``Ant-v5``: Gymnasium's MuJoCo tasks.

Padding (tasks of different embodiments in one model): :class:`ZeroPadObservation` zero-pads vector observations,
:class:`PadAction` takes larger actions and passes the env its own first dims; ``pad_env(env, obs_dim=, action_dim=)``.

Pixels: ``make("dmc:cartpole-swingup", pixels=64)`` observes the task as ``[3, 64, 64]`` uint8 frames
(channels first) with PlaNet's action repeat for the domain (cartpole 8, reacher 4, cheetah 4, finger 2,
cup 4, walker 2, others 2); ``action_repeat=`` overrides it, ``render_mode="rgb_array"`` still gives
larger ``[H, W, 3]`` frames for videos. ``make("pendulum-pixels", pixels=S)`` draws at ``S x S``. Headless
rendering of dm_control needs ``MUJOCO_GL=egl`` (Debian ``libegl1``) or ``osmesa`` (``libosmesa6``); it
is chosen automatically where unset, and a missing backend raises :class:`RenderBackendError`.
"""

from __future__ import annotations

import gymnasium as gym

from recede.envs._cartpole import (
    CARTPOLE_BALANCE_ID,
    CARTPOLE_BALANCE_MAX_STEPS,
    CARTPOLE_SWINGUP_ID,
    CARTPOLE_SWINGUP_MAX_STEPS,
    CartPoleBalanceEnv,
    CartPoleSwingUpEnv,
)
from recede.envs._padding import PadAction, ZeroPadObservation, pad_env
from recede.envs._pendulum_pixels import PENDULUM_PIXELS_ID, PendulumPixelsEnv
from recede.envs._pixels import RenderBackendError
from recede.envs._registry import EnvEntry, make, names, register

__all__ = [
    "make",
    "names",
    "register",
    "EnvEntry",
    "CartPoleBalanceEnv",
    "CartPoleSwingUpEnv",
    "CARTPOLE_BALANCE_ID",
    "CARTPOLE_SWINGUP_ID",
    "PendulumPixelsEnv",
    "PENDULUM_PIXELS_ID",
    "RenderBackendError",
    "ZeroPadObservation",
    "PadAction",
    "pad_env",
]


def _register_gym_ids() -> None:
    # Idempotent: a re-import (or importlib.reload) must not re-register with Gymnasium.
    for env_id, entry_point, steps in (
        (CARTPOLE_BALANCE_ID, "recede.envs._cartpole:CartPoleBalanceEnv", CARTPOLE_BALANCE_MAX_STEPS),
        (CARTPOLE_SWINGUP_ID, "recede.envs._cartpole:CartPoleSwingUpEnv", CARTPOLE_SWINGUP_MAX_STEPS),
    ):
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=steps)
    if PENDULUM_PIXELS_ID not in gym.registry:  # its time limit is the wrapped Pendulum-v1's own
        gym.register(id=PENDULUM_PIXELS_ID, entry_point="recede.envs._pendulum_pixels:PendulumPixelsEnv")


def _register_builtin() -> None:
    for name, entry_point, description in (
        ("Pendulum-v1", "Pendulum-v1", "Gymnasium Pendulum-v1 (swing up and hold a torque-limited pendulum)"),
        ("MountainCarContinuous-v0", "MountainCarContinuous-v0", "Gymnasium MountainCarContinuous-v0"),
        ("cartpole-balance", CARTPOLE_BALANCE_ID, "continuous CartPole balance (mbrl-lib), 200 steps"),
        (CARTPOLE_BALANCE_ID, CARTPOLE_BALANCE_ID, "alias of cartpole-balance"),
        ("cartpole-swingup", CARTPOLE_SWINGUP_ID, "continuous CartPole swing-up, 500 steps"),
        (CARTPOLE_SWINGUP_ID, CARTPOLE_SWINGUP_ID, "alias of cartpole-swingup"),
        ("pendulum-pixels", "recede.envs._pendulum_pixels:PendulumPixelsEnv",
         "Pendulum-v1 from [3, 32, 32] uint8 frames (pixels=S), action repeat 2, 100 steps"),
        (PENDULUM_PIXELS_ID, "recede.envs._pendulum_pixels:PendulumPixelsEnv", "alias of pendulum-pixels"),
    ):
        register(name, entry_point, description=description, overwrite=True)


_register_gym_ids()
_register_builtin()


# dm_control suite tasks: "dmc:cartpole-balance", "dmc:reacher-easy", ... (state, or pixels=S)
def _register_dmc() -> None:
    from recede.envs._dmc import DMC_TASKS
    from recede.envs._pixels import DEFAULT_ACTION_REPEAT, PIXEL_ACTION_REPEAT

    for _name, (_domain, _task) in DMC_TASKS.items():
        _repeat = PIXEL_ACTION_REPEAT.get(_domain, DEFAULT_ACTION_REPEAT)
        register(f"dmc:{_name}", f"recede.envs._dmc:{_name.replace('-', '_')}", requires=("dm_control",),
                 install="pip install dm_control",
                 description=f"dm_control {_domain}-{_task}: state, action repeat {DEFAULT_ACTION_REPEAT}; "
                             f"pixels=S: [3, S, S] uint8, action repeat {_repeat}",
                 overwrite=True)


_register_dmc()

# Two-player tic-tac-toe (self-play, mover's point of view) and its perfect minimax player.
from recede.envs._tictactoe import TicTacToeEnv, minimax_move, tictactoe_minimax, tictactoe_winner  # noqa: E402

__all__ += ["TicTacToeEnv", "tictactoe_minimax", "minimax_move", "tictactoe_winner"]
register("tictactoe", "recede.envs._tictactoe:TicTacToeEnv", description="two-player tic-tac-toe (self-play)",
         overwrite=True)
from recede.envs._connect4 import ConnectFourEnv, connect4_move_values, connect4_winner, negamax_move  # noqa: E402

__all__ += ["ConnectFourEnv", "connect4_move_values", "connect4_winner", "negamax_move"]
register("connect4", "recede.envs._connect4:ConnectFourEnv",
         description="two-player Connect Four (self-play), with an alpha-beta opponent", overwrite=True)

# Gymnasium's MuJoCo locomotion tasks (actions in [-1, 1]; they terminate when the robot falls), for TD-MPC2.
for _name in ("Hopper-v5", "HalfCheetah-v5", "Walker2d-v5", "Ant-v5"):
    register(_name, _name, requires=("mujoco", "imageio"), install="pip install 'gymnasium[mujoco]'",
             description=f"Gymnasium MuJoCo {_name}", overwrite=True)
