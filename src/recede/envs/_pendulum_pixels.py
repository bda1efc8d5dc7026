"""Gymnasium's Pendulum-v1 seen as 32 x 32 frames drawn by NumPy: a pixel task cheap enough for CI.

``recede.envs.make("pendulum-pixels")`` builds :class:`PendulumPixelsEnv`. The dynamics, reward, action
space (a torque in ``[-2, 2]``), reset distribution and 200-step time limit are Gymnasium's own: the env
steps a wrapped ``gymnasium.make("Pendulum-v1")`` and only replaces its observation by a frame of its
exact state. No physics is written here.

The frame ``[3, S, S]`` uint8 (``S = pixels``, default 32) is a red rod from the centre (the axle) to
the bob at the pendulum's angle (up is ``theta = 0``, counter-clockwise positive, as Gymnasium draws
it) on a white background, anti-aliased, so the angle is recoverable from one frame and the angular
velocity from two. Each action is held for ``action_repeat`` physics steps (default 2; rewards summed),
so an episode is 100 agent steps. Deterministic: the same seed gives the same frames.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

__all__ = ["PendulumPixelsEnv", "PENDULUM_PIXELS_ID", "draw_pendulum"]

PENDULUM_PIXELS_ID = "recede/PendulumPixels-v0"  # its Gymnasium id

_BACKGROUND = np.array([255.0, 255.0, 255.0], np.float32)
_ROD = np.array([204.0, 77.0, 77.0], np.float32)  # Gymnasium's pendulum red
_AXLE = np.array([0.0, 0.0, 0.0], np.float32)
_ROD_LENGTH = 0.42  # of the frame's side
_ROD_HALF_WIDTH = 0.065
_AXLE_RADIUS = 0.06
_GRIDS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _grid(size: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel centres ``(x right, y up)`` ``[S, S]`` each, relative to the frame's centre, in pixels."""
    if size not in _GRIDS:
        c = (size - 1) / 2.0
        rows, cols = np.mgrid[0:size, 0:size].astype(np.float32)
        _GRIDS[size] = (cols - c, c - rows)
    return _GRIDS[size]


def draw_pendulum(theta: float, size: int = 32) -> np.ndarray:
    """The frame ``[3, size, size]`` uint8 of a pendulum at angle ``theta`` (0 up, counter-clockwise +)."""
    x, y = _grid(size)
    length = _ROD_LENGTH * size
    dx, dy = -np.sin(theta), np.cos(theta)  # unit vector axle -> bob
    along = np.clip(x * dx + y * dy, 0.0, length)
    dist = np.hypot(x - along * dx, y - along * dy)  # to the segment axle -> bob
    rod = np.clip(_ROD_HALF_WIDTH * size + 0.5 - dist, 0.0, 1.0)  # one-pixel linear edge: anti-aliased
    axle = np.clip(_AXLE_RADIUS * size + 0.5 - np.hypot(x, y), 0.0, 1.0)
    frame = _BACKGROUND[:, None, None] + rod * (_ROD - _BACKGROUND)[:, None, None]
    frame += axle * (_AXLE[:, None, None] - frame)
    return (frame + 0.5).astype(np.uint8)


class PendulumPixelsEnv(gym.Env):
    """Gymnasium's ``Pendulum-v1`` observed as frames ``[3, pixels, pixels]`` uint8.

    Args:
        pixels: the frame's side ``S``.
        action_repeat: Pendulum steps per agent step (the action held, rewards summed).
        render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` gives ``[render_size, render_size, 3]``).
        render_size: the side of :meth:`render` frames.
        **pendulum_kwargs: passed to ``gymnasium.make("Pendulum-v1", ...)`` (e.g. ``g=9.81``).

    ``info["state"]`` is Gymnasium's exact state ``[theta, theta_dot]`` after the step (theta unwrapped).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, *, pixels: int = 32, action_repeat: int = 2, render_mode: str | None = None,
                 render_size: int = 256, **pendulum_kwargs: Any) -> None:
        if not isinstance(pixels, int) or isinstance(pixels, bool) or pixels < 8:
            raise ValueError(f"pixels must be an int >= 8 (the frame size), got {pixels!r}")
        if not isinstance(action_repeat, int) or action_repeat < 1:
            raise ValueError(f"action_repeat must be an int >= 1, got {action_repeat!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.pixels, self.action_repeat = pixels, action_repeat
        self.render_mode, self.render_size = render_mode, int(render_size)
        self._env = gym.make("Pendulum-v1", **pendulum_kwargs)
        self.action_space = self._env.action_space
        self.observation_space = gym.spaces.Box(0, 255, shape=(3, pixels, pixels), dtype=np.uint8)
        limit = self._env.spec.max_episode_steps if self._env.spec is not None else None
        self.max_episode_steps = None if limit is None else int(np.ceil(limit / action_repeat))

    @property
    def state(self) -> np.ndarray:
        """Gymnasium's state ``[2] = (theta, theta_dot)``, float64."""
        return np.array(self._env.unwrapped.state, dtype=np.float64)

    def _frame(self) -> np.ndarray:
        return draw_pendulum(float(self._env.unwrapped.state[0]), self.pixels)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._env.reset(seed=seed, options=options)
        return self._frame(), {"state": self.state}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        a = np.asarray(action, dtype=np.float32).reshape(self.action_space.shape)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"PendulumPixelsEnv.step: action has non-finite values: {a}")
        reward, terminated, truncated = 0.0, False, False
        for _ in range(self.action_repeat):
            _, r, terminated, truncated, _ = self._env.step(a)
            reward += float(r)
            if terminated or truncated:
                break
        return self._frame(), reward, bool(terminated), bool(truncated), {"state": self.state}

    def render(self) -> np.ndarray | None:
        """A ``[render_size, render_size, 3]`` uint8 frame (for videos), or ``None`` without ``render_mode``."""
        if self.render_mode != "rgb_array":
            return None
        return draw_pendulum(float(self._env.unwrapped.state[0]), self.render_size).transpose(1, 2, 0).copy()

    def close(self) -> None:
        self._env.close()
