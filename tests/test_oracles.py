"""Oracle models are exact twins of their Gymnasium envs, batched, differentiable; LQ matches Riccati."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import recede.envs
from recede.models import WorldModel
from recede.models.oracles import (
    CartPoleModel,
    LinearQuadratic,
    MountainCarContinuousModel,
    PendulumModel,
    oracle_for,
    oracle_names,
)

ENV_NAMES = ["Pendulum-v1", "MountainCarContinuous-v0", "cartpole-balance", "cartpole-swingup"]


# -- random states that reach every branch of the dynamics (clips, walls, goals, terminations) ---------
def _random_state(name: str, rng: np.random.Generator) -> np.ndarray:
    if name == "Pendulum-v1":
        return np.array([rng.uniform(-12, 12), rng.uniform(-9, 9)])
    if name == "MountainCarContinuous-v0":
        kind = rng.integers(3)
        if kind == 0:  # by the left wall, moving into it
            return np.array([rng.uniform(-1.2, -1.15), rng.uniform(-0.07, 0.0)])
        if kind == 1:  # by the goal
            return np.array([rng.uniform(0.4, 0.6), rng.uniform(-0.02, 0.07)])
        return np.array([rng.uniform(-1.2, 0.6), rng.uniform(-0.07, 0.07)])
    if name == "cartpole-balance":  # around the termination thresholds
        return np.array([rng.uniform(-2.5, 2.5),
                         rng.uniform(-3, 3), rng.uniform(-0.25, 0.25), rng.uniform(-3, 3)])
    return np.array([rng.uniform(-2.6, 2.6), rng.uniform(-5, 5), rng.uniform(-8, 8), rng.uniform(-10, 10)])


def _random_action(env, rng: np.random.Generator) -> np.ndarray:
    high = env.action_space.high
    return rng.uniform(-1.5 * high, 1.5 * high).astype(np.float32)  # beyond the bounds: exercises the clip


@pytest.mark.parametrize("name", ENV_NAMES)
def test_parity_with_gymnasium(name: str) -> None:
    """Same state and action: the oracle's next state, observation, reward and termination equal the env's."""
    env = recede.envs.make(name)
    oracle = oracle_for(name)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    n_terminated = 0
    for _ in range(400):
        if rng.random() < 0.3:
            oracle.set_env_state(env, torch.as_tensor(_random_state(name, rng)))
        a = _random_action(env, rng)
        s64 = oracle.state_from_env(env, dtype=torch.float64)
        obs, reward, terminated, truncated, _ = env.step(a)
        env_next = oracle.state_from_env(env, dtype=torch.float64)
        act = torch.as_tensor(a)
        for dtype, tol in ((torch.float32, 1e-5), (torch.float64, 1e-6)):
            s = s64.to(dtype)
            nxt = oracle.step(s, act.to(dtype))
            r = oracle.reward(s, act.to(dtype), nxt)
            assert nxt.dtype == dtype and r.dtype == dtype and r.shape == ()
            torch.testing.assert_close(nxt.double(), env_next, atol=tol, rtol=tol)
            torch.testing.assert_close(oracle.observation(nxt).double(), torch.as_tensor(obs).double(),
                                       atol=tol, rtol=tol)
            assert abs(r.item() - float(reward)) <= tol * max(1.0, abs(float(reward)))
            if oracle.terminated is not None:
                assert bool(oracle.terminated(nxt)) == terminated
        n_terminated += terminated
        if terminated or truncated:
            env.reset()
    if oracle.terminated is not None:
        assert n_terminated >= 10, "the parity run should reach the termination region"
    env.close()


def test_mountain_car_hits_wall_and_goal() -> None:
    """The left-wall velocity reset and the +100 goal reward both happen, as in Gymnasium."""
    m = MountainCarContinuousModel()
    s = torch.tensor([[-1.19, -0.05], [0.44, 0.05]])
    nxt = m.step(s, torch.zeros(2, 1))
    assert nxt[0, 0].item() == pytest.approx(-1.2) and nxt[0, 1].item() == 0.0
    assert m.terminated(nxt).tolist() == [False, True]
    r = m.reward(s, torch.full((2, 1), 2.0), nxt)
    assert r.tolist() == pytest.approx([-0.4, 99.6])  # the unclipped action is charged, as in Gymnasium


def test_pendulum_hanging_down_start() -> None:
    env = recede.envs.make("Pendulum-v1")
    env.reset(seed=1)
    m = PendulumModel()
    s = PendulumModel.make_state(math.pi, 0.0)
    assert s.shape == (2,) and s.dtype == torch.float32
    obs = m.set_env_state(env, s)
    np.testing.assert_allclose(obs, [-1.0, 0.0, 0.0], atol=1e-6)
    torch.testing.assert_close(m.state_from_env(env), s)
    # encode wraps theta to (-pi, pi]: compare through the observation
    back = m.observation(m.encode(torch.as_tensor(obs)))
    torch.testing.assert_close(back, m.observation(s), atol=1e-6, rtol=0)
    assert PendulumModel.make_state(torch.zeros(3, 4), 1.0).shape == (3, 4, 2)


def _models() -> list[WorldModel]:
    return [oracle_for(n) for n in ENV_NAMES] + [LinearQuadratic.double_integrator(qf=2.0)]


def _sample(model: WorldModel, shape: tuple[int, ...], gen: torch.Generator) -> tuple[torch.Tensor, ...]:
    s = torch.randn(*shape, model.state_dim, generator=gen)
    a = 3 * torch.rand(*shape, model.action_dim, generator=gen) - 1.5
    return s, a


@pytest.mark.parametrize("model", _models(), ids=lambda m: type(m).__name__ + getattr(m, "task", ""))
def test_batched_equals_per_row(model: WorldModel) -> None:
    gen = torch.Generator().manual_seed(0)
    s, a = _sample(model, (4, 3), gen)
    nxt, r = model.step(s, a), model.reward(s, a, model.step(s, a))
    assert nxt.shape == (4, 3, model.state_dim) and r.shape == (4, 3)
    term = model.terminated(nxt) if model.terminated is not None else None
    for i in range(4):
        for j in range(3):
            n1 = model.step(s[i, j], a[i, j])
            torch.testing.assert_close(n1, nxt[i, j])
            torch.testing.assert_close(model.reward(s[i, j], a[i, j], n1), r[i, j])
            if term is not None:
                assert bool(model.terminated(n1)) == bool(term[i, j])
    # leading dims broadcast: states [3, S] against actions [4, 3, A]
    torch.testing.assert_close(model.step(s[0], a)[0], nxt[0])


@pytest.mark.parametrize("model", _models(), ids=lambda m: type(m).__name__ + getattr(m, "task", ""))
def test_gradients_flow(model: WorldModel) -> None:
    gen = torch.Generator().manual_seed(1)
    s, a = _sample(model, (5,), gen)
    a = (0.5 * a).clamp(-0.9, 0.9).requires_grad_(True)  # inside the bounds, where the clip passes gradients
    s = s.requires_grad_(True)
    x, total = s, torch.zeros(())
    for _ in range(8):
        nxt = model.step(x, a)
        total = total + model.reward(x, a, nxt).sum()
        x = nxt
    total = total + (x**2).sum()  # the final state, so that every model's state enters the graph
    total.backward()
    assert torch.isfinite(a.grad).all() and torch.isfinite(s.grad).all()
    assert a.grad.abs().sum() > 0


@pytest.mark.parametrize("name", ENV_NAMES)
def test_encode_observation_round_trip(name: str) -> None:
    env = recede.envs.make(name)
    oracle = oracle_for(name)
    obs, _ = env.reset(seed=3)
    for _ in range(20):
        obs_t = torch.as_tensor(obs)
        torch.testing.assert_close(oracle.observation(oracle.encode(obs_t)), obs_t, atol=1e-6, rtol=1e-6)
        assert oracle.encode(obs_t).shape == (oracle.state_dim,)
        obs, *_ = env.step(env.action_space.sample())
    assert oracle.action_low.shape == (1,) and torch.all(oracle.action_low < oracle.action_high)


def test_shape_errors_are_clear() -> None:
    m = PendulumModel()
    with pytest.raises(ValueError, match=r"state must have shape \[\.\.\., 2\]"):
        m.step(torch.zeros(4, 3), torch.zeros(4, 1))
    with pytest.raises(ValueError, match=r"action must have shape \[\.\.\., 1\]"):
        m.step(torch.zeros(4, 2), torch.zeros(4, 2))
    with pytest.raises(ValueError, match="task"):
        CartPoleModel(task="juggle")
    with pytest.raises(ValueError, match="state must have shape"):
        LinearQuadratic.double_integrator().step(torch.zeros(3), torch.zeros(1))


def test_oracle_registry() -> None:
    assert set(ENV_NAMES) <= set(oracle_names())
    assert set(oracle_names()) <= set(recede.envs.names())
    assert oracle_for("cartpole-swingup").task == "swingup"
    assert oracle_for("Pendulum-v1", g=9.81).g == 9.81
    with pytest.raises(ValueError, match="Pendulum-v1") as e:
        oracle_for("Nope-v0")
    assert "cartpole-balance" in str(e.value)


def test_terminated_capability() -> None:
    assert PendulumModel().terminated is None
    assert CartPoleModel("balance").terminated(torch.tensor([0.0, 0.0, 0.3, 0.0])).item()
    assert not CartPoleModel("swingup").terminated(torch.tensor([0.0, 0.0, 0.3, 0.0])).item()
    assert CartPoleModel("swingup").terminated(torch.tensor([2.5, 0.0, 0.0, 0.0])).item()
    upright = CartPoleModel("swingup").reward(torch.zeros(4), torch.zeros(1), torch.zeros(4))
    assert upright.item() == pytest.approx(1.0)


# -- linear-quadratic ------------------------------------------------------------------------------------
def _rollout_return(model: LinearQuadratic, x0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Return ``[...]`` of ``actions [..., H, A]`` from ``x0 [..., S]``, plus the terminal value."""
    x, total = x0, torch.zeros(x0.shape[:-1], dtype=x0.dtype)
    for t in range(actions.shape[-2]):
        nxt = model.step(x, actions[..., t, :])
        total = total + model.reward(x, actions[..., t, :], nxt)
        x = nxt
    return total + (model.value(x) if model.value is not None else 0.0)


@pytest.mark.parametrize("qf", [None, 5.0])
def test_lq_riccati_optimum(qf: float | None) -> None:
    model = LinearQuadratic.double_integrator(qf=qf)
    assert (model.value is None) == (qf is None)
    H = 12
    sol = model.riccati(H)
    assert sol.gains.shape == (H, 1, 2) and sol.cost_to_go.shape == (H + 1, 2, 2)
    x0 = torch.tensor([[1.0, -0.5], [-2.0, 0.3], [0.0, 1.0]], dtype=torch.float64)
    best = model.optimal_return(x0, H)
    acts = model.optimal_actions(x0, H)
    assert best.shape == (3,) and acts.shape == (3, H, 1)
    # the Riccati gains rolled out through step/reward/value give exactly the optimal return
    torch.testing.assert_close(_rollout_return(model, x0, acts), best, atol=1e-9, rtol=1e-9)
    # the return is a concave quadratic in the actions; its stationary point is the optimum
    for i in range(3):
        def ret(u: torch.Tensor, i: int = i) -> torch.Tensor:
            return _rollout_return(model, x0[i], u.reshape(H, 1))

        zero = torch.zeros(H, dtype=torch.float64)
        hess = torch.autograd.functional.hessian(ret, zero)
        grad = torch.autograd.functional.jacobian(ret, zero)
        u_star = torch.linalg.solve(hess, -grad)
        torch.testing.assert_close(u_star.reshape(H, 1), acts[i], atol=1e-8, rtol=1e-8)
        torch.testing.assert_close(ret(u_star), best[i], atol=1e-9, rtol=1e-9)
    # ... and beats random sequences and perturbations of itself
    gen = torch.Generator().manual_seed(0)
    rand = torch.randn(200, 3, H, 1, generator=gen, dtype=torch.float64)
    assert (_rollout_return(model, x0, rand) < best).all()
    assert (_rollout_return(model, x0, acts + 0.05 * rand) < best).all()
    # float32 model path agrees with the float64 answer
    torch.testing.assert_close(model.optimal_return(x0.float(), H), best.float(), rtol=1e-5, atol=1e-5)


def test_lq_validation_and_general_system() -> None:
    with pytest.raises(ValueError, match="R must be positive definite"):
        LinearQuadratic(torch.eye(2), torch.ones(2, 1), torch.eye(2), [[0.0]])
    with pytest.raises(ValueError, match="B must have shape"):
        LinearQuadratic(torch.eye(2), torch.ones(3, 1), torch.eye(2), [[1.0]])
    gen = torch.Generator().manual_seed(2)
    A = torch.eye(3) + 0.1 * torch.randn(3, 3, generator=gen)
    B = torch.randn(3, 2, generator=gen)
    model = LinearQuadratic(A, B, torch.eye(3), 0.5 * torch.eye(2), torch.eye(3))
    x0 = torch.randn(4, 3, generator=gen, dtype=torch.float64)
    acts = model.optimal_actions(x0, 6)
    best = model.optimal_return(x0, 6)
    torch.testing.assert_close(_rollout_return(model, x0, acts), best, atol=1e-9, rtol=1e-9)
