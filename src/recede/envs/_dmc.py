"""dm_control suite tasks (state observations) behind the Gymnasium API, with action repeat.

``recede.envs.make("dmc:cartpole-balance")`` builds :class:`DMCEnv`: the task's observation dict is
flattened into one float32 vector (in the suite's key order), actions are in ``[-1, 1]^A`` and rescaled
to the task's bounds, and each action is repeated ``action_repeat`` times (default 2, as TD-MPC/TD-MPC2
and DreamerV3 use) with the rewards summed. dm_env's episode end maps to Gymnasium's flags as dm_env
defines it: a last step with discount 0 is ``terminated``, one with discount > 0 (the suite's time
limit) is ``truncated``. The suite tasks run 1000 control steps, so 500 steps at action repeat 2.

Headless: state-based tasks never render; where ``MUJOCO_GL`` is unset and there is no display, EGL is
selected when its library exists (else rendering is disabled), before dm_control is imported.
"""

from __future__ import annotations

import ctypes.util
import os
from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["DMCEnv", "DMC_TASKS", "make_dmc"]

# recede name (after "dmc:") -> (domain, task) of dm_control.suite
DMC_TASKS: dict[str, tuple[str, str]] = {
    "acrobot-swingup": ("acrobot", "swingup"),
    "cartpole-balance": ("cartpole", "balance"),
    "cartpole-balance-sparse": ("cartpole", "balance_sparse"),
    "cartpole-swingup": ("cartpole", "swingup"),
    "cartpole-swingup-sparse": ("cartpole", "swingup_sparse"),
    "cheetah-run": ("cheetah", "run"),
    "cup-catch": ("ball_in_cup", "catch"),
    "finger-spin": ("finger", "spin"),
    "finger-turn-easy": ("finger", "turn_easy"),
    "finger-turn-hard": ("finger", "turn_hard"),
    "hopper-hop": ("hopper", "hop"),
    "hopper-stand": ("hopper", "stand"),
    "pendulum-swingup": ("pendulum", "swingup"),
    "reacher-easy": ("reacher", "easy"),
    "reacher-hard": ("reacher", "hard"),
    "walker-stand": ("walker", "stand"),
    "walker-walk": ("walker", "walk"),
    "walker-run": ("walker", "run"),
    "quadruped-walk": ("quadruped", "walk"),
    "quadruped-run": ("quadruped", "run"),
    "humanoid-walk": ("humanoid", "walk"),
}


def _headless_default() -> None:
    if "MUJOCO_GL" in os.environ or os.environ.get("DISPLAY"):
        return
    os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "disable"


def flatten_observation(obs: dict[str, Any]) -> np.ndarray:
    """A dm_control observation dict -> one float32 vector (values flattened, in the dict's order)."""
    return np.concatenate([np.asarray(v, dtype=np.float32).reshape(-1) for v in obs.values()])


class DMCEnv(gym.Env):
    """A dm_control suite task as a Gymnasium env.

    Args:
        domain, task: the suite's names (``"cartpole"``, ``"balance"``).
        action_repeat: physics-control steps per agent step (rewards summed).
        seed: the task's initial random state (``reset(seed=...)`` reseeds it).
        render_size: ``(height, width)`` of :meth:`render` frames (``render_mode="rgb_array"``).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, domain: str, task: str, *, action_repeat: int = 2, seed: int | None = None,
                 render_size: tuple[int, int] = (240, 320), render_mode: str | None = None) -> None:
        if not isinstance(action_repeat, int) or action_repeat < 1:
            raise ValueError(f"action_repeat must be an int >= 1, got {action_repeat!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        _headless_default()
        from dm_control import suite

        self._suite = suite
        self.domain, self.task, self.action_repeat = domain, task, action_repeat
        self.render_size, self.render_mode = tuple(render_size), render_mode
        self._env = suite.load(domain, task, task_kwargs={"random": seed})
        spec = self._env.action_spec()
        self._low = np.asarray(spec.minimum, dtype=np.float32)
        self._high = np.asarray(spec.maximum, dtype=np.float32)
        obs_dim = sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values())
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=spec.shape, dtype=np.float32)
        # the suite's own time limit, in agent steps
        self.max_episode_steps = int(np.ceil(self._env._step_limit / action_repeat)) \
            if np.isfinite(getattr(self._env, "_step_limit", np.inf)) else None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._env = self._suite.load(self.domain, self.task, task_kwargs={"random": int(seed)})
        ts = self._env.reset()
        return flatten_observation(ts.observation), {}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"DMCEnv.step: action has non-finite values: {a}")
        a = np.clip(a, -1.0, 1.0)
        a = self._low + (a + 1.0) * 0.5 * (self._high - self._low)
        reward, terminated, truncated = 0.0, False, False
        ts = None
        for _ in range(self.action_repeat):
            ts = self._env.step(a)
            reward += float(ts.reward or 0.0)
            if ts.last():
                terminated = float(ts.discount) == 0.0
                truncated = not terminated
                break
        assert ts is not None
        return flatten_observation(ts.observation), reward, terminated, truncated, {}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        h, w = self.render_size
        return self._env.physics.render(height=h, width=w, camera_id=0)

    def close(self) -> None:
        self._env = None  # type: ignore[assignment]


def make_dmc(name: str, **kwargs: Any) -> DMCEnv:
    """Build ``dmc:NAME`` (``name`` without the prefix, e.g. ``"reacher-easy"``)."""
    name = name.removeprefix("dmc:")
    if name not in DMC_TASKS:
        raise ValueError(f"unknown dm_control task {name!r}; valid: {', '.join(sorted(DMC_TASKS))}")
    domain, task = DMC_TASKS[name]
    return DMCEnv(domain, task, **kwargs)


def __getattr__(attr: str) -> Any:
    # entry points "recede.envs._dmc:cartpole_balance" etc. resolve here, one factory per task
    name = attr.replace("_", "-")
    if name in DMC_TASKS:
        def factory(**kwargs: Any) -> DMCEnv:
            return make_dmc(name, **kwargs)

        factory.__name__ = attr
        return factory
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")
