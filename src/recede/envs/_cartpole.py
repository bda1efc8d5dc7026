"""Continuous-action CartPole: a balance task (as mbrl-lib's ``cartpole_continuous``) and a swing-up task.

Both use Gymnasium's CartPole physics unchanged (explicit Euler, gravity 9.8, cart mass 1, pole mass 0.1,
half-length 0.5, tau 0.02) with a continuous action ``a in [-1, 1]`` (clipped) scaled to the force
``force_mag * a`` (force_mag 10). The exact batched-torch twin of both is
``recede.models.oracles.CartPoleModel``; the constants and the swing-up reward below are shared with it.

**Balance** (``recede/CartPoleBalance-v0``, alias ``cartpole-balance``): mbrl-lib's task. Starts with every
state component uniform in ``[-0.05, 0.05]``; reward 1 per step (including the step that terminates);
terminates when ``|x| > 2.4`` or ``|theta| > 12 deg``; 200 steps at most (Gymnasium ``TimeLimit``).
Observation ``[x, x_dot, theta, theta_dot]`` (float32).

**Swing-up** (``recede/CartPoleSwingUp-v0``, alias ``cartpole-swingup``): starts hanging down,
``[x, x_dot, theta, theta_dot] = [0, 0, pi, 0]`` plus uniform noise in ``[-0.05, 0.05]`` on each
component; never terminates on the angle, only when the cart leaves the track (``|x| > 2.4``); 500 steps
at most (10 s, as dm_control's swing-up). The reward, in ``[0, 1]``, is dm_control's smooth
``cartpole.swingup`` reward computed on the state *after* the step and the clipped action::

    upright  = (1 + cos theta) / 2
    centered = (1 + 0.1 ** ((x / 2) ** 2)) / 2          # gaussian tolerance, 0.1 at |x| = 2
    control  = (4 + (1 - a ** 2)) / 5                    # quadratic tolerance, margin 1
    slow     = (1 + 0.1 ** ((theta_dot / 5) ** 2)) / 2   # gaussian tolerance, 0.1 at 5 rad/s
    reward   = upright * centered * control * slow

Observation ``[x, x_dot, cos theta, sin theta, theta_dot]`` (float32), so that it is bounded and smooth
for a learned model although ``theta`` winds freely; the internal state keeps the unwrapped ``theta``.

Both accept ``reset(options={"state": [x, x_dot, theta, theta_dot]})`` to start from a given state.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "CartPoleBalanceEnv",
    "CartPoleSwingUpEnv",
    "CARTPOLE_BALANCE_ID",
    "CARTPOLE_SWINGUP_ID",
    "CARTPOLE_BALANCE_MAX_STEPS",
    "CARTPOLE_SWINGUP_MAX_STEPS",
]

CARTPOLE_BALANCE_ID = "recede/CartPoleBalance-v0"
CARTPOLE_SWINGUP_ID = "recede/CartPoleSwingUp-v0"
CARTPOLE_BALANCE_MAX_STEPS = 200
CARTPOLE_SWINGUP_MAX_STEPS = 500

# Gymnasium CartPole physics.
GRAVITY = 9.8
MASSCART = 1.0
MASSPOLE = 0.1
TOTAL_MASS = MASSPOLE + MASSCART
LENGTH = 0.5  # half the pole's length
POLEMASS_LENGTH = MASSPOLE * LENGTH
FORCE_MAG = 10.0
TAU = 0.02
X_THRESHOLD = 2.4
THETA_THRESHOLD_RADIANS = 12 * 2 * math.pi / 360
INIT_NOISE = 0.05
_BIG = np.finfo(np.float32).max  # unbounded velocities, as mbrl-lib writes them (not inf: the checker warns)

# Swing-up reward (dm_control cartpole.swingup's smooth reward).
SWINGUP_X_MARGIN = 2.0
SWINGUP_THETADOT_MARGIN = 5.0
SWINGUP_VALUE_AT_MARGIN = 0.1


def swingup_reward_np(x: float, theta: float, theta_dot: float, a: float) -> float:
    """The swing-up reward of the state after a step and the clipped action (scalar numpy twin)."""
    upright = (1.0 + math.cos(theta)) / 2.0
    centered = (1.0 + SWINGUP_VALUE_AT_MARGIN ** ((x / SWINGUP_X_MARGIN) ** 2)) / 2.0
    control = (4.0 + (1.0 - a * a)) / 5.0
    slow = (1.0 + SWINGUP_VALUE_AT_MARGIN ** ((theta_dot / SWINGUP_THETADOT_MARGIN) ** 2)) / 2.0
    return upright * centered * control * slow


class _ContinuousCartPoleEnv(gym.Env):
    """Shared physics, action handling, reset and rendering of the two continuous CartPole tasks."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    _center = np.zeros(4)

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            modes = self.metadata["render_modes"]
            raise ValueError(f"render_mode must be one of {modes} or None, got {render_mode!r}")
        self.render_mode = render_mode
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.state: np.ndarray | None = None
        self._last_action = 0.0

    # The physical state [x, x_dot, theta, theta_dot] is float64, as in Gymnasium's CartPole.
    def _integrate(self, a: float) -> np.ndarray:
        assert self.state is not None, "Call reset before using step."
        x, x_dot, theta, theta_dot = self.state
        force = FORCE_MAG * a
        costheta = math.cos(theta)
        sintheta = math.sin(theta)
        temp = (force + POLEMASS_LENGTH * theta_dot**2 * sintheta) / TOTAL_MASS
        thetaacc = (GRAVITY * sintheta - costheta * temp) / (
            LENGTH * (4.0 / 3.0 - MASSPOLE * costheta**2 / TOTAL_MASS)
        )
        xacc = temp - POLEMASS_LENGTH * thetaacc * costheta / TOTAL_MASS
        return np.array(
            (x + TAU * x_dot, x_dot + TAU * xacc, theta + TAU * theta_dot, theta_dot + TAU * thetaacc),
            dtype=np.float64,
        )

    def _clip_action(self, action: Any) -> float:
        a = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        return min(max(a, -1.0), 1.0)

    def _obs(self) -> np.ndarray:
        raise NotImplementedError

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options is not None and "state" in options:
            state = np.asarray(options["state"], dtype=np.float64).reshape(-1)
            if state.shape != (4,):
                raise ValueError(
                    f"options['state'] must be [x, x_dot, theta, theta_dot], got shape {state.shape}"
                )
            self.state = state.copy()
        else:
            self.state = self._center + self.np_random.uniform(-INIT_NOISE, INIT_NOISE, size=(4,))
        self._after_reset()
        self._last_action = 0.0
        return self._obs(), {}

    def _after_reset(self) -> None:
        pass

    def render(self) -> np.ndarray | None:
        """An ``rgb_array`` frame ``[400, 600, 3]`` uint8: track, cart and pole (pure numpy, no pygame)."""
        if self.render_mode is None or self.state is None:
            return None
        h, w = 400, 600
        img = np.full((h, w, 3), 255, dtype=np.uint8)
        scale = w / (2 * X_THRESHOLD)
        track_y = 300
        img[track_y : track_y + 2, :] = 0
        x, _, theta, _ = self.state
        cx = int(round(x * scale + w / 2))
        cart_w, cart_h = 50, 30
        x0, x1 = max(cx - cart_w // 2, 0), min(cx + cart_w // 2, w)
        if x0 < x1:
            img[track_y - cart_h // 2 : track_y + cart_h // 2, x0:x1] = (0, 0, 0)
        pole_len = scale * 2 * LENGTH
        t = np.linspace(0.0, 1.0, 200)
        px = (cx + t * pole_len * math.sin(theta)).round().astype(int)
        py = (track_y - cart_h // 4 - t * pole_len * math.cos(theta)).round().astype(int)
        for d in range(-4, 5):
            ok = (px + d >= 0) & (px + d < w) & (py >= 0) & (py < h)
            img[py[ok], px[ok] + d] = (204, 153, 102)
        return img


class CartPoleBalanceEnv(_ContinuousCartPoleEnv):
    """Continuous CartPole balance, as mbrl-lib's ``cartpole_continuous`` (see the module docstring).

    Observation ``[x, x_dot, theta, theta_dot]`` (float32), action ``[a]`` in ``[-1, 1]``.
    """

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode)
        high = np.array(
            [X_THRESHOLD * 2, _BIG, THETA_THRESHOLD_RADIANS * 2, _BIG], dtype=np.float32
        )
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.steps_beyond_terminated: int | None = None

    def _after_reset(self) -> None:
        self.steps_beyond_terminated = None

    def _obs(self) -> np.ndarray:
        assert self.state is not None
        return np.array(self.state, dtype=np.float32)

    def step(self, action: Any):
        a = self._clip_action(action)
        self._last_action = a
        self.state = self._integrate(a)
        x, _, theta, _ = self.state
        terminated = bool(
            x < -X_THRESHOLD
            or x > X_THRESHOLD
            or theta < -THETA_THRESHOLD_RADIANS
            or theta > THETA_THRESHOLD_RADIANS
        )
        if not terminated:
            reward = 1.0
        elif self.steps_beyond_terminated is None:
            self.steps_beyond_terminated = 0
            reward = 1.0
        else:
            # Stepping past a termination is undefined behaviour in Gymnasium; mbrl-lib pays 0.
            self.steps_beyond_terminated += 1
            reward = 0.0
        return self._obs(), reward, terminated, False, {}


class CartPoleSwingUpEnv(_ContinuousCartPoleEnv):
    """Continuous CartPole swing-up from hanging down, with dm_control's smooth reward (module docstring).

    Observation ``[x, x_dot, cos theta, sin theta, theta_dot]`` (float32), action ``[a]`` in ``[-1, 1]``.
    """

    _center = np.array([0.0, 0.0, math.pi, 0.0])

    def __init__(self, render_mode: str | None = None) -> None:
        super().__init__(render_mode)
        high = np.array([X_THRESHOLD * 2, _BIG, 1.0, 1.0, _BIG], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)

    def _obs(self) -> np.ndarray:
        assert self.state is not None
        x, x_dot, theta, theta_dot = self.state
        return np.array([x, x_dot, math.cos(theta), math.sin(theta), theta_dot], dtype=np.float32)

    def step(self, action: Any):
        a = self._clip_action(action)
        self._last_action = a
        self.state = self._integrate(a)
        x, _, theta, theta_dot = self.state
        terminated = bool(x < -X_THRESHOLD or x > X_THRESHOLD)
        reward = swingup_reward_np(x, theta, theta_dot, a)
        return self._obs(), reward, terminated, False, {}
