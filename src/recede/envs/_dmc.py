"""dm_control suite tasks behind the Gymnasium API, from state or from pixels, with action repeat.

``recede.envs.make("dmc:cartpole-balance")`` builds :class:`DMCEnv`: the task's observation dict is
flattened into one float32 vector (in the suite's key order), actions are in ``[-1, 1]^A`` and rescaled
to the task's bounds, and each action is repeated ``action_repeat`` times (default 2, as TD-MPC/TD-MPC2
and DreamerV3 use) with the rewards summed. dm_env's episode end maps to Gymnasium's flags as dm_env
defines it: a last step with discount 0 is ``terminated``, one with discount > 0 (the suite's time
limit) is ``truncated``. The suite tasks run 1000 control steps, so 500 steps at action repeat 2.

``bounded_angles=True`` observes every unlimited hinge angle that the task reports raw (reacher's shoulder,
cheetah's ``rooty``) as its (cos, sin) pair in place, so a joint that has turned many times observes the same
as one that has not (reacher's observation becomes 7 numbers instead of 6); angles the suite already bounds
(cartpole's, pendulum's, walker's orientations) and the limited joints are left alone.

From pixels, ``make("dmc:cartpole-swingup", pixels=64)``: observations are ``[3, 64, 64]`` uint8 frames
(channels first) rendered after the last repeated step from the task's camera (:data:`PIXEL_CAMERA`),
shadows and multisampling off; the default action repeat becomes PlaNet's for the domain
(:data:`PIXEL_ACTION_REPEAT`: cartpole 8, reacher 4, cheetah 4, finger 2, cup 4, walker 2, else 2), so
cartpole-swingup runs 125 steps. ``action_repeat=`` overrides it in both modes.

Headless: where ``MUJOCO_GL`` is unset and there is no display, EGL (else OSMesa) is selected before
dm_control is imported; state-based tasks never render and get ``"disable"`` when neither exists, pixel
tasks raise :class:`RenderBackendError` naming ``MUJOCO_GL`` and what to install.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from recede.envs._pixels import (
    DEFAULT_ACTION_REPEAT,
    PIXEL_ACTION_REPEAT,
    PIXEL_CAMERA,
    RenderBackendError,
    fast_visuals,
    render_backend_error,
    render_chw,
    select_gl_backend,
)

__all__ = ["DMCEnv", "DMC_TASKS", "make_dmc", "RenderBackendError"]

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


def flatten_observation(obs: dict[str, Any]) -> np.ndarray:
    """A dm_control observation dict -> one float32 vector (values flattened, in the dict's order)."""
    return np.concatenate([np.asarray(v, dtype=np.float32).reshape(-1) for v in obs.values()])


def raw_angle_slots(env: Any) -> tuple[int, ...]:
    """Where a loaded suite task's flattened state observation holds an unlimited hinge's raw angle: the slots.

    Found by setting every joint position to a distinct value and looking for the hinges' values in the task's
    observation, so it holds for any task without a per-domain table. The physics is left dirty: call it
    before ``reset``.
    """
    import mujoco

    physics = env.physics
    model = physics.model
    hinge = mujoco.mjtJoint.mjJNT_HINGE
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] == hinge and not model.jnt_limited[j]]
    if not hinges:
        return ()
    values = np.linspace(-2.9, 2.9, model.nq) + 0.0123  # distinct, and not values a derived observation takes
    with physics.reset_context():
        physics.data.qpos[:] = values
    flat = flatten_observation(env.task.get_observation(physics))
    slots = []
    for j in hinges:
        hit = np.flatnonzero(flat == np.float32(values[model.jnt_qposadr[j]]))
        if len(hit) == 1:
            slots.append(int(hit[0]))
    return tuple(sorted(slots))


def bound_angles(flat: np.ndarray, slots: tuple[int, ...]) -> np.ndarray:
    """``flat [D]`` -> ``[D + len(slots)]``: each slot's angle replaced in place by its cos and sin."""
    if not slots:
        return flat
    parts, start = [], 0
    for i in slots:
        parts += [flat[start:i], np.array([np.cos(flat[i]), np.sin(flat[i])], dtype=np.float32)]
        start = i + 1
    parts.append(flat[start:])
    return np.concatenate(parts)


class DMCEnv(gym.Env):
    """A dm_control suite task as a Gymnasium env, observed as a state vector or as frames.

    Args:
        domain, task: the suite's names (``"cartpole"``, ``"balance"``).
        pixels: ``None`` for state observations ``[D]`` float32; an int ``S`` for frames ``[3, S, S]``
            uint8 (channels first) from camera ``camera_id``.
        action_repeat: physics-control steps per agent step (rewards summed); ``None``: 2 from state,
            PlaNet's per-domain value from pixels (:data:`PIXEL_ACTION_REPEAT`).
        camera_id: the camera of pixel observations and of :meth:`render`; ``None``: :data:`PIXEL_CAMERA`
            (0, but 2 for quadruped).
        seed: the task's initial random state (``reset(seed=...)`` reseeds it).
        bounded_angles: observe unlimited hinge angles reported raw as (cos, sin) pairs (state observations
            only; see the module's docstring).
        render_size: ``(height, width)`` of :meth:`render` frames (``render_mode="rgb_array"``), HWC uint8.
        render_mode: ``None`` or ``"rgb_array"``.

    Raises:
        RenderBackendError: ``pixels`` is set and MuJoCo has no OpenGL backend here.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, domain: str, task: str, *, pixels: int | None = None, action_repeat: int | None = None,
                 camera_id: int | None = None, seed: int | None = None, bounded_angles: bool = False,
                 render_size: tuple[int, int] = (240, 320), render_mode: str | None = None) -> None:
        if pixels is not None and (not isinstance(pixels, int) or isinstance(pixels, bool) or pixels < 1):
            raise ValueError(f"pixels must be None or an int >= 1 (the frame size), got {pixels!r}")
        if action_repeat is None:
            action_repeat = DEFAULT_ACTION_REPEAT if pixels is None else \
                PIXEL_ACTION_REPEAT.get(domain, DEFAULT_ACTION_REPEAT)
        if not isinstance(action_repeat, int) or action_repeat < 1:
            raise ValueError(f"action_repeat must be an int >= 1, got {action_repeat!r}")
        if not isinstance(bounded_angles, bool):
            raise ValueError(f"bounded_angles must be True or False, got {bounded_angles!r}")
        if bounded_angles and pixels is not None:
            raise ValueError("bounded_angles is a setting of state observations; pixels is set, so leave it False")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        select_gl_backend(need_render=pixels is not None)
        try:
            from dm_control import suite
        except (ImportError, RuntimeError, OSError, AttributeError) as e:
            if pixels is None:
                raise
            raise render_backend_error(e) from e  # dm_control imports the GL backend MUJOCO_GL names

        self._suite = suite
        self.domain, self.task, self.action_repeat = domain, task, action_repeat
        self.pixels = pixels
        self.camera_id = PIXEL_CAMERA.get(domain, 0) if camera_id is None else int(camera_id)
        self.render_size, self.render_mode = tuple(render_size), render_mode
        self._load(seed)
        self._angle_slots = raw_angle_slots(self._env) if bounded_angles else ()
        if pixels is not None:
            render_chw(self._env.physics, pixels, self.camera_id)  # fail here, at construction, not mid-run
        spec = self._env.action_spec()
        self._low = np.asarray(spec.minimum, dtype=np.float32)
        self._high = np.asarray(spec.maximum, dtype=np.float32)
        if pixels is None:
            obs_dim = sum(int(np.prod(s.shape)) for s in self._env.observation_spec().values()) + len(self._angle_slots)
            self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float32)
        else:
            self.observation_space = gym.spaces.Box(0, 255, shape=(3, pixels, pixels), dtype=np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=spec.shape, dtype=np.float32)
        # the suite's own time limit, in agent steps
        self.max_episode_steps = int(np.ceil(self._env._step_limit / action_repeat)) \
            if np.isfinite(getattr(self._env, "_step_limit", np.inf)) else None

    def _load(self, seed: int | None) -> None:
        self._env = self._suite.load(self.domain, self.task, task_kwargs={"random": seed})
        if self.pixels is not None:
            fast_visuals(self._env.physics)  # a new physics: before its first render

    def _observe(self, ts: Any) -> np.ndarray:
        if self.pixels is None:
            return bound_angles(flatten_observation(ts.observation), self._angle_slots)
        return render_chw(self._env.physics, self.pixels, self.camera_id)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if seed is not None:
            self._load(int(seed))
        ts = self._env.reset()
        return self._observe(ts), {}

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
        return self._observe(ts), reward, terminated, truncated, {}

    def render(self) -> np.ndarray | None:
        """A ``[H, W, 3]`` uint8 frame of ``render_size`` (for videos), or ``None`` without ``render_mode``."""
        if self.render_mode != "rgb_array":
            return None
        h, w = self.render_size
        return self._env.physics.render(height=h, width=w, camera_id=self.camera_id)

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
