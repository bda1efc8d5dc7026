"""Pixel observations: recede's pendulum drawn at 32 x 32, dm_control from pixels, and frames in the replay.

The dm_control tests skip where dm_control or an OpenGL backend (EGL/OSMesa) is missing.
"""

from __future__ import annotations

import ctypes.util
import sys
import types
import warnings
import zipfile

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import recede.envs as envs
from recede.data import ReplayBuffer
from recede.envs import _pixels
from recede.envs._pendulum_pixels import PendulumPixelsEnv, draw_pendulum


# ---------------------------------------------------------------------------------------- pendulum-pixels
def _angle_from_frame(frame: np.ndarray) -> float:
    """Read theta (0 up, counter-clockwise +) off a frame: the direction of the ink's centroid from the centre."""
    ink = 255.0 - frame[1].astype(np.float64)  # the rod and axle are dark in the green channel
    c = (frame.shape[-1] - 1) / 2
    rows, cols = np.mgrid[0:frame.shape[1], 0:frame.shape[2]]
    x, y = ((cols - c) * ink).sum() / ink.sum(), ((c - rows) * ink).sum() / ink.sum()
    return float(np.arctan2(-x, y))


def test_pendulum_pixels_spaces_and_time_limit():
    env = envs.make("pendulum-pixels")
    assert "pendulum-pixels" in envs.names()
    obs, info = env.reset(seed=0)
    assert obs.shape == (3, 32, 32) and obs.dtype == np.uint8 and env.observation_space.contains(obs)
    assert env.observation_space.dtype == np.uint8 and env.action_repeat == 2
    assert info["state"].shape == (2,)
    steps, done = 0, False
    while not done:
        obs, r, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        steps, done = steps + 1, terminated or truncated
    assert steps == env.max_episode_steps == 100 and truncated and not terminated  # Gymnasium's 200 steps / 2
    assert envs.make("pendulum-pixels", pixels=16).reset(seed=0)[0].shape == (3, 16, 16)


def test_pendulum_pixels_is_deterministic():
    rng = np.random.default_rng(1)
    actions = rng.uniform(-2, 2, size=(30, 1)).astype(np.float32)
    runs = []
    for _ in range(2):
        env = PendulumPixelsEnv()
        frames = [env.reset(seed=7)[0]] + [env.step(a)[0] for a in actions]
        runs.append(np.stack(frames))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = PendulumPixelsEnv().reset(seed=8)[0]
    assert not np.array_equal(other, runs[0][0])


@pytest.mark.parametrize("repeat", [1, 2, 3])
def test_pendulum_pixels_reward_and_state_are_gymnasiums(repeat):
    rng = np.random.default_rng(repeat)
    actions = rng.uniform(-2.5, 2.5, size=(40, 1)).astype(np.float32)  # beyond the bounds too: clipped alike
    ours, ref = PendulumPixelsEnv(action_repeat=repeat), gym.make("Pendulum-v1")
    ours.reset(seed=3)
    ref.reset(seed=3)
    for a in actions:
        _, r, *_, info = ours.step(a)
        expected = sum(float(ref.step(a)[1]) for _ in range(repeat))
        assert r == pytest.approx(expected, rel=1e-12, abs=1e-12)
        np.testing.assert_array_equal(info["state"], np.asarray(ref.unwrapped.state, np.float64))


def test_pendulum_frames_encode_the_angle():
    thetas = np.linspace(-np.pi, np.pi, 72, endpoint=False)
    frames = np.stack([draw_pendulum(t) for t in thetas])
    assert frames.dtype == np.uint8 and frames.shape == (72, 3, 32, 32)
    flat = frames.reshape(72, -1).astype(np.int64)
    distances = np.abs(flat[:, None] - flat[None]).sum(-1)
    assert (distances[~np.eye(72, dtype=bool)] > 0).all()  # every 5 degrees a different frame
    for t, f in zip(thetas, frames, strict=True):
        err = np.angle(np.exp(1j * (_angle_from_frame(f) - t)))
        assert abs(err) < 0.05, (t, err)
    # unwrapped angles draw as their wrapped selves (Gymnasium's theta winds freely)
    np.testing.assert_array_equal(draw_pendulum(0.5), draw_pendulum(0.5 + 4 * np.pi))


def test_pendulum_pixels_passes_gymnasiums_checker_and_renders_videos():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*symmetric and normalized space.*")  # Pendulum's own [-2, 2]
        check_env(gym.make(envs.PENDULUM_PIXELS_ID, render_mode="rgb_array").unwrapped)
    env = envs.make("pendulum-pixels", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
    assert PendulumPixelsEnv().render() is None
    with pytest.raises(ValueError, match="pixels"):
        PendulumPixelsEnv(pixels=2)


# ---------------------------------------------------------------------------------------- GL backend, no dm_control
def test_backend_selection_without_egl_or_osmesa(monkeypatch):
    environ: dict[str, str] = {}  # no MUJOCO_GL, no DISPLAY; the process's own environment is untouched
    monkeypatch.setattr(_pixels.os, "environ", environ)
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: None)
    with pytest.raises(envs.RenderBackendError, match="MUJOCO_GL") as e:
        _pixels.select_gl_backend(need_render=True)
    assert "libegl1" in str(e.value) and "libosmesa6" in str(e.value) and "MUJOCO_GL=egl" in str(e.value)
    assert _pixels.select_gl_backend(need_render=False) == "disable"  # state-only tasks never render
    environ.clear()
    monkeypatch.setattr(ctypes.util, "find_library", lambda name: "libOSMesa.so" if name == "OSMesa" else None)
    assert _pixels.select_gl_backend(need_render=True) == "osmesa"
    environ["MUJOCO_GL"] = "egl"  # an explicit choice is left alone
    assert _pixels.select_gl_backend(need_render=True) == "egl"
    # dm_control imported before MUJOCO_GL was set (it reads it once): the error says which backend it chose
    monkeypatch.setitem(sys.modules, "dm_control._render", types.SimpleNamespace(BACKEND="glfw"))
    msg = str(_pixels.render_backend_error(RuntimeError("no context")))
    assert "MUJOCO_GL='egl'" in msg and "chose 'glfw'" in msg and "no context" in msg


def test_pixel_action_repeat_table_is_planets():
    assert _pixels.PIXEL_ACTION_REPEAT == {"cartpole": 8, "reacher": 4, "cheetah": 4, "finger": 2,
                                           "ball_in_cup": 4, "walker": 2}
    assert "pixels=S" in envs._registry._entry("dmc:cartpole-swingup").description


# ---------------------------------------------------------------------------------------- replay of frames
def _frame_episode(buf: ReplayBuffer, index: int, steps: int):
    """Frames ``[3, 8, 8]`` whose pixel (0, 0, 0) is the episode index and (0, 0, 1) the step."""
    def frame(t):
        f = np.zeros((3, 8, 8), np.uint8)
        f[0, 0, 0], f[0, 0, 1], f[1:] = index, t, (7 * index + t) % 256
        return f

    w = buf.start_episode(frame(0), info={"episode": index})
    for t in range(steps):
        w.add([index, t], 1000.0 * index + t, frame(t + 1), False, t == steps - 1)
    return w


def test_replay_round_trips_uint8_frames_compressed(tmp_path):
    buf = ReplayBuffer(tmp_path, obs_dtype=np.uint8)
    assert buf.compress
    for i, n in enumerate([5, 9, 3]):
        _frame_episode(buf, i, n).finish()
    again = ReplayBuffer(tmp_path, obs_dtype=np.uint8)
    assert len(again) == 3 and again.num_transitions == 17
    for a, b in zip(buf, again, strict=True):
        assert b.obs.dtype == np.uint8 and b.obs.shape == a.obs.shape
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.action, b.action)
    with zipfile.ZipFile(tmp_path / "episode_000001.npz") as z:
        assert z.getinfo("obs.npy").compress_type == zipfile.ZIP_DEFLATED
    assert not ReplayBuffer(obs_dtype=np.float32).compress


def test_frame_episode_cut_off_resumes_from_its_last_flush(tmp_path):
    buf = ReplayBuffer(tmp_path, obs_dtype=np.uint8, flush_every=3)
    _frame_episode(buf, 0, 4).finish()
    w = _frame_episode(buf, 1, 7)  # flushed after steps 3 and 6; the process "dies" before finish()
    del w, buf
    again = ReplayBuffer(tmp_path, obs_dtype=np.uint8)
    assert len(again) == 2 and len(again.episodes[1]) == 6 and again.episodes[1].info["interrupted"] == 1
    np.testing.assert_array_equal(again.episodes[1].obs[:, 0, 0, 1], np.arange(7))
    with pytest.raises(ValueError, match="flush_every"):
        ReplayBuffer(flush_every=0)


def test_chunks_never_cross_an_episodes_end_and_are_aligned(tmp_path):
    buf = ReplayBuffer(tmp_path, obs_dtype=np.uint8)
    lengths = [3, 12, 8, 20, 7]
    for i, n in enumerate(lengths):
        _frame_episode(buf, i, n).finish()
    buf = ReplayBuffer(tmp_path, obs_dtype=np.uint8)  # sampled after reopening
    b, length = 400, 8
    seq = buf.sample_sequences(b, length, rng=np.random.default_rng(0))
    assert seq.obs.shape == (b, length + 1, 3, 8, 8) and seq.obs.dtype == np.uint8
    assert seq.action.shape == (b, length, 2) and seq.reward.shape == (b, length) == seq.terminated.shape
    episode, step = seq.obs[:, :, 0, 0, 0].astype(int), seq.obs[:, :, 0, 0, 1].astype(int)
    assert (episode == episode[:, :1]).all()  # one episode per chunk
    np.testing.assert_array_equal(np.diff(step, axis=1), 1)  # contiguous
    ends = np.array(lengths)[episode[:, 0]]
    assert (step[:, -1] <= ends).all()  # the last frame is at most the episode's final one
    assert set(episode[:, 0]) == {1, 2, 3}  # the 3- and 7-step episodes hold no 8-step window
    # action[:, t] was taken in obs[:, t]; reward[:, t] came with the step to obs[:, t + 1]
    np.testing.assert_array_equal(seq.action[..., 0], episode[:, :-1])
    np.testing.assert_array_equal(seq.action[..., 1], step[:, :-1])
    np.testing.assert_array_equal(seq.reward, 1000.0 * episode[:, :-1] + step[:, :-1])
    # every window is reachable, including the one ending at an episode's last frame
    assert {(1, 0), (1, 4), (3, 12)} <= set(zip(episode[:, 0], step[:, 0], strict=True))


# ---------------------------------------------------------------------------------------- dm_control, pixels
dm_control = pytest.importorskip("dm_control")


@pytest.fixture(scope="module")
def cartpole():
    try:
        env = envs.make("dmc:cartpole-swingup", pixels=64, render_mode="rgb_array")
    except envs.RenderBackendError as e:
        pytest.skip(f"no OpenGL backend for MuJoCo here: {e}")
    return env


def test_dmc_pixel_observations(cartpole):
    obs, _ = cartpole.reset(seed=0)
    assert obs.shape == (3, 64, 64) and obs.dtype == np.uint8 and obs.flags.c_contiguous
    assert cartpole.observation_space.shape == (3, 64, 64) and cartpole.observation_space.dtype == np.uint8
    assert cartpole.observation_space.contains(obs) and obs.std() > 0
    nxt, r, terminated, truncated, _ = cartpole.step(np.ones(1, np.float32))
    assert cartpole.observation_space.contains(nxt) and not np.array_equal(nxt, obs)
    frame = cartpole.render()  # videos: larger channels-last frames, as from state
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    again = envs.make("dmc:cartpole-swingup", pixels=64).reset(seed=0)[0]
    np.testing.assert_array_equal(again, obs)


def test_dmc_pixel_action_repeat_defaults_and_override(cartpole):
    assert cartpole.action_repeat == 8 and cartpole.max_episode_steps == 125
    reacher = envs.make("dmc:reacher-easy", pixels=32)
    assert reacher.action_repeat == 4 and reacher.observation_space.shape == (3, 32, 32)
    two = envs.make("dmc:cartpole-swingup", pixels=32, action_repeat=2)
    assert two.action_repeat == 2 and two.max_episode_steps == 500
    state = envs.make("dmc:cartpole-swingup")  # the state-based default is unchanged (TD-MPC2 relies on it)
    assert state.action_repeat == 2 and state.observation_space.dtype == np.float32
    assert state.observation_space.shape == (5,)
    # frames change what is observed, not the task: rewards match the state env at the same repeat
    state8 = envs.make("dmc:cartpole-swingup", action_repeat=8)
    cartpole.reset(seed=4)
    state8.reset(seed=4)
    for u in np.linspace(-1, 1, 6, dtype=np.float32):
        assert cartpole.step([u])[1] == pytest.approx(state8.step([u])[1], rel=1e-12)


def test_dmc_pixels_render_without_shadows_or_multisampling(cartpole):
    from dm_control import suite

    cartpole.reset(seed=0)  # a reseed reloads the physics: the settings must follow
    quality = cartpole._env.physics.model.vis.quality
    assert quality.shadowsize == 0 and quality.offsamples == 0
    fast = cartpole.reset(seed=0)[0]
    default_env = suite.load("cartpole", "swingup", task_kwargs={"random": 0})
    default_env.reset()
    default = default_env.physics.render(64, 64, camera_id=0)
    # Measured on Mesa llvmpipe EGL: mean pixel 78.07 with the model's defaults, 77.66 without shadows and
    # multisampling -- the same picture to the eye, at ~320 against ~40 frames/s.
    assert float(default.mean()) == pytest.approx(78.07, abs=2.0)
    assert float(fast.mean()) == pytest.approx(77.66, abs=2.0)
    assert abs(float(default.mean()) - float(fast.mean())) < 1.0
    assert np.abs(default.transpose(2, 0, 1).astype(int) - fast).mean() < 5.0


def test_missing_backend_is_one_clear_error(monkeypatch):
    from dm_control.mujoco import Physics

    def no_backend(self, *args, **kwargs):
        raise RuntimeError("No OpenGL rendering backend is available.")  # what dm_control raises

    monkeypatch.setattr(Physics, "render", no_backend)
    with pytest.raises(envs.RenderBackendError, match="MUJOCO_GL") as e:
        envs.make("dmc:cartpole-swingup", pixels=64)
    msg = str(e.value)
    assert "libegl1" in msg and "libosmesa6" in msg and "No OpenGL rendering backend" in msg
    envs.make("dmc:cartpole-swingup").reset(seed=0)  # state observations never render
