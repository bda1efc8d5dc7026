"""dm_control suite tasks behind the Gymnasium API (skipped where dm_control is not installed)."""

from __future__ import annotations

import numpy as np
import pytest

import recede.envs as envs
from recede.envs._dmc import DMC_TASKS, flatten_observation


def test_dmc_names_are_registered_lazily_with_an_install_hint():
    names = envs.names()
    for task in ("cartpole-balance", "reacher-easy", "walker-walk"):
        assert f"dmc:{task}" in names
    entry = envs._registry._entry("dmc:reacher-easy")
    assert entry.requires == ("dm_control",) and "pip install dm_control" in entry.install


def test_missing_dm_control_names_itself(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "dm_control", None)  # makes `import dm_control` raise ImportError
    with pytest.raises(ImportError, match="pip install dm_control"):
        envs.make("dmc:cartpole-balance")


def test_flatten_observation_keeps_order():
    obs = {"position": np.array([1.0, 2.0]), "velocity": np.array([[3.0]]), "x": np.float64(4.0)}
    out = flatten_observation(obs)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [1, 2, 3, 4])


dm_control = pytest.importorskip("dm_control")


@pytest.mark.parametrize("name,obs_dim,act_dim", [("cartpole-balance", 5, 1), ("reacher-easy", 6, 2)])
def test_dmc_env_spaces_and_seeding(name, obs_dim, act_dim):
    env = envs.make(f"dmc:{name}")
    assert env.observation_space.shape == (obs_dim,) and env.action_space.shape == (act_dim,)
    assert env.action_space.low.min() == -1 and env.action_space.high.max() == 1
    o1, _ = env.reset(seed=3)
    o2, _ = envs.make(f"dmc:{name}").reset(seed=3)
    np.testing.assert_array_equal(o1, o2)
    assert o1.dtype == np.float32 and env.observation_space.contains(o1)


def test_action_repeat_sums_rewards_over_control_steps():
    a1 = envs.make("dmc:cartpole-balance", action_repeat=1)
    a2 = envs.make("dmc:cartpole-balance", action_repeat=2)
    a1.reset(seed=0)
    a2.reset(seed=0)
    u = np.array([0.3], np.float32)
    r = 0.0
    for _ in range(2):
        o1, ri, *_ = a1.step(u)
        r += ri
    o2, r2, *_ = a2.step(u)
    np.testing.assert_allclose(o1, o2)
    assert r2 == pytest.approx(r)


def test_time_limit_is_a_truncation_not_a_termination():
    env = envs.make("dmc:cartpole-balance")
    assert env.max_episode_steps == 500
    env.reset(seed=0)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        _, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        steps += 1
    assert steps == 500 and truncated and not terminated


def test_every_listed_task_loads():
    for name in ("cup-catch", "finger-spin", "pendulum-swingup"):
        assert name in DMC_TASKS
        env = envs.make(f"dmc:{name}")
        obs, _ = env.reset(seed=0)
        assert obs.shape == env.observation_space.shape


def test_bounded_angles_observe_reachers_shoulder_as_cos_sin():
    raw, bounded = envs.make("dmc:reacher-easy"), envs.make("dmc:reacher-easy", bounded_angles=True)
    assert bounded.observation_space.shape == (7,) and raw.observation_space.shape == (6,)
    o_raw, _ = raw.reset(seed=4)
    o_b, _ = bounded.reset(seed=4)
    spin = np.array([1.0, 0.0], np.float32)  # full shoulder torque: the arm turns over and over
    for _ in range(150):
        o_raw, *_ = raw.step(spin)
        o_b, *_ = bounded.step(spin)
    assert abs(o_raw[0]) > 2 * np.pi  # the raw shoulder angle has left [-pi, pi]
    np.testing.assert_allclose(o_b[:2], [np.cos(o_raw[0]), np.sin(o_raw[0])], atol=1e-5)
    np.testing.assert_array_equal(o_b[2:], o_raw[1:])  # the wrist (limited), to_target and velocities unchanged
    assert bounded.observation_space.contains(o_b)


def test_bounded_angles_leave_tasks_without_raw_unlimited_hinges_alone():
    # cartpole's pole and pendulum's hinge are unlimited but the suite already observes them as cos/sin
    for name in ("cartpole-balance", "pendulum-swingup", "cup-catch"):
        o1, _ = envs.make(f"dmc:{name}").reset(seed=0)
        o2, _ = envs.make(f"dmc:{name}", bounded_angles=True).reset(seed=0)
        np.testing.assert_array_equal(o1, o2)


@pytest.mark.parametrize("kwargs,match", [(dict(bounded_angles=1), "bounded_angles must be True or False"),
                                          (dict(bounded_angles=True, pixels=32), "bounded_angles is a setting of "
                                                                                  "state observations")])
def test_bounded_angles_bad_input_names_the_argument(kwargs, match):
    with pytest.raises(ValueError, match=match):
        envs.make("dmc:reacher-easy", **kwargs)
