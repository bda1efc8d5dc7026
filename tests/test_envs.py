"""recede.envs: the registry, recede's Gymnasium ids and the continuous CartPole envs."""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import recede.envs
from recede.envs import _registry

EXPECTED = {"Pendulum-v1", "MountainCarContinuous-v0", "cartpole-balance", "cartpole-swingup"}


def test_names_include_the_classic_tasks() -> None:
    assert EXPECTED <= set(recede.envs.names())
    assert {recede.envs.CARTPOLE_BALANCE_ID, recede.envs.CARTPOLE_SWINGUP_ID} <= set(recede.envs.names())


@pytest.mark.parametrize("name", sorted(EXPECTED) + [recede.envs.CARTPOLE_SWINGUP_ID])
def test_make_every_name(name: str) -> None:
    env = recede.envs.make(name)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert isinstance(float(reward), float) and isinstance(terminated, bool)
    env.close()


def test_unknown_name_lists_valid_names() -> None:
    with pytest.raises(ValueError, match="unknown environment 'Nope-v0'") as e:
        recede.envs.make("Nope-v0")
    for name in EXPECTED:
        assert name in str(e.value)


def test_gym_ids_registered_with_time_limits() -> None:
    balance = gym.make(recede.envs.CARTPOLE_BALANCE_ID)
    swingup = gym.make(recede.envs.CARTPOLE_SWINGUP_ID)
    assert balance.spec.max_episode_steps == 200
    assert swingup.spec.max_episode_steps == 500
    assert isinstance(balance.unwrapped, recede.envs.CartPoleBalanceEnv)
    assert isinstance(swingup.unwrapped, recede.envs.CartPoleSwingUpEnv)


@pytest.mark.parametrize("env_id", [recede.envs.CARTPOLE_BALANCE_ID, recede.envs.CARTPOLE_SWINGUP_ID])
def test_env_checker_passes(env_id: str) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(gym.make(env_id, render_mode="rgb_array").unwrapped)
        check_env(gym.make(env_id).unwrapped, skip_render_check=True)


def test_envs_imports_no_higher_layer() -> None:
    """envs is the lowest layer: its modules import nothing of recede outside recede.envs (and _shapes)."""
    root = Path(recede.envs.__file__).parent
    files = sorted(root.rglob("*.py"))
    assert files
    for path in files:
        for node in ast.walk(ast.parse(path.read_text())):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                mods = [node.module]
            for mod in mods:
                if mod == "recede" or mod.startswith("recede."):
                    assert mod.startswith(("recede.envs", "recede._shapes")), f"{path.name} imports {mod}"


def test_optional_dependency_error_is_raised_only_on_use(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_registry, "_REGISTRY", dict(_registry._REGISTRY))
    recede.envs.register("needs-missing", "Pendulum-v1", requires=("recede_no_such_module",),
                         install="pip install recede[fake]")
    assert "needs-missing" in recede.envs.names()
    with pytest.raises(ModuleNotFoundError, match=r"recede_no_such_module.*pip install recede\[fake\]"):
        recede.envs.make("needs-missing")
    with pytest.raises(ValueError, match="already registered"):
        recede.envs.register("needs-missing", "Pendulum-v1")


def test_balance_terminates_and_pays_one() -> None:
    env = recede.envs.make("cartpole-balance")
    env.reset(seed=0)
    total, steps = 0.0, 0
    while True:
        _, r, terminated, truncated, _ = env.step(np.array([1.0], dtype=np.float32))
        total, steps = total + r, steps + 1
        if terminated or truncated:
            break
    assert terminated and not truncated and total == steps < 200


def test_swingup_starts_down_and_rewards_in_unit_interval() -> None:
    env = recede.envs.make("cartpole-swingup")
    obs, _ = env.reset(seed=0)
    assert obs[2] < -0.99  # cos theta: hanging down
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs, r, terminated, truncated, _ = env.step(rng.uniform(-1, 1, size=1).astype(np.float32))
        assert 0.0 <= r <= 1.0
        if terminated or truncated:
            env.reset()
    obs, _ = env.reset(options={"state": [0.0, 0.0, 0.0, 0.0]})
    np.testing.assert_allclose(obs, [0, 0, 1, 0, 0])
    _, r, *_ = env.step(np.zeros(1, dtype=np.float32))
    assert r == pytest.approx(1.0)


def test_render_rgb_array() -> None:
    env = recede.envs.CartPoleSwingUpEnv(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (400, 600, 3) and frame.dtype == np.uint8 and (frame != 255).any()
    with pytest.raises(ValueError, match="render_mode"):
        recede.envs.CartPoleBalanceEnv(render_mode="human")
