"""The receding-horizon loop: belief updates with the right action and observation, shapes, resets."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import make_planner

from recede import CEM, MPC, FunctionModel, GradientPlanner, MPCResult, PlanResult
from recede.models.oracles import PendulumModel


class Filter:
    """A small recurrent (filtering) model that records every ``encode`` and ``observe`` call.

    State ``[..., 2] = (estimate, steps since encode)``; the posterior averages the prediction
    ``estimate + action`` with the new observation.
    """

    def __init__(self) -> None:
        self.encoded: list[torch.Tensor] = []
        self.observed: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self.model = FunctionModel(
            step=lambda s, a: torch.stack([s[..., 0] + a[..., 0], s[..., 1] + 1], -1),
            reward=lambda s, a, s2: -(s2[..., 0] ** 2),
            encode=self.encode,
            observe=self.observe,
        )

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        self.encoded.append(obs.clone())
        return torch.stack([obs[..., 0], torch.zeros_like(obs[..., 0])], -1)

    def observe(self, state: torch.Tensor, action: torch.Tensor, obs: torch.Tensor) -> torch.Tensor:
        self.observed.append((state.clone(), action.clone(), obs.clone()))
        estimate = 0.5 * (state[..., 0] + action[..., 0]) + 0.5 * obs[..., 0]
        return torch.stack([estimate, state[..., 1] + 1], -1)


class RecordingPlanner(CEM):
    """CEM that records the warm start it is handed."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.warm: list = []

    def plan(self, objective, state) -> PlanResult:
        self.warm.append(state)
        return super().plan(objective, state)


def planner(**kw) -> RecordingPlanner:
    return RecordingPlanner(horizon=3, samples=16, iterations=2, elites=4, action_low=-1.0, action_high=1.0, **kw)


def obs_seq(b: int, steps: int, seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(b, 1, generator=g) for _ in range(steps)]


def test_posterior_update_gets_previous_action_and_new_observation() -> None:
    f = Filter()
    mpc = MPC(f.model, planner(), discount=1.0)
    obs = obs_seq(2, 4)
    r0 = mpc.plan(obs[0])
    assert isinstance(r0, MPCResult)
    assert len(f.encoded) == 1 and torch.equal(f.encoded[0], obs[0]) and f.observed == []
    torch.testing.assert_close(r0.state, torch.stack([obs[0][:, 0], torch.zeros(2)], -1))
    prev = r0
    for t in (1, 2, 3):
        r = mpc.plan(obs[t])
        assert len(f.encoded) == 1, "encode only on the first observation"
        state, action, o = f.observed[-1]
        assert len(f.observed) == t
        torch.testing.assert_close(state, prev.state)  # the previous posterior
        torch.testing.assert_close(action, prev.action)  # the action that was executed
        torch.testing.assert_close(o, obs[t])  # the new observation
        want = 0.5 * (prev.state[:, 0] + prev.action[:, 0]) + 0.5 * obs[t][:, 0]
        torch.testing.assert_close(r.state[:, 0], want)
        torch.testing.assert_close(r.state[:, 1], torch.full((2,), float(t)))
        prev = r
    # a full reset: the next observation is encoded again, nothing observed
    mpc.reset()
    n_obs = len(f.observed)
    mpc.plan(obs[0])
    assert len(f.encoded) == 2 and len(f.observed) == n_obs


def test_reset_rows_encodes_those_rows_and_restarts_their_warm_start() -> None:
    f = Filter()
    p = planner()
    mpc = MPC(f.model, p, discount=1.0)
    obs = obs_seq(3, 3, seed=1)
    mpc.plan(obs[0])
    r1 = mpc.plan(obs[1])
    mpc.reset(rows=[1])
    n_enc = len(f.encoded)
    r2 = mpc.plan(obs[2])
    assert len(f.encoded) == n_enc + 1
    # row 1 starts afresh from encode(obs); rows 0 and 2 keep filtering
    torch.testing.assert_close(r2.state[1], torch.stack([obs[2][1, 0], torch.tensor(0.0)]))
    torch.testing.assert_close(r2.state[[0, 2], 1], torch.full((2,), 2.0))
    want = 0.5 * (r1.state[[0, 2], 0] + r1.action[[0, 2], 0]) + 0.5 * obs[2][[0, 2], 0]
    torch.testing.assert_close(r2.state[[0, 2], 0], want)
    # the warm start of row 1 is fresh; the others are the shift of the last plan
    warm = p.warm[-1]
    fresh = p.init(3)
    shifted = p.shift(r1.plan.state)
    torch.testing.assert_close(warm.mean[1], fresh.mean[1])
    torch.testing.assert_close(warm.std[1], fresh.std[1])
    torch.testing.assert_close(warm.mean[[0, 2]], shifted.mean[[0, 2]])
    # a bool mask works as well
    mpc.reset(rows=torch.tensor([True, False, False]))
    r3 = mpc.plan(obs[0])
    assert r3.state[0, 1] == 0.0 and r3.state[1, 1] == 1.0


def test_warm_start_shifts_between_steps() -> None:
    f = Filter()
    p = planner()
    mpc = MPC(f.model, p)
    obs = obs_seq(2, 3)
    r0 = mpc.plan(obs[0])
    torch.testing.assert_close(p.warm[0].mean, p.init(2).mean)
    mpc.plan(obs[1])
    torch.testing.assert_close(p.warm[1].mean, p.shift(r0.plan.state).mean)
    torch.testing.assert_close(p.warm[1].mean[:, :-1], r0.plan.state.mean[:, 1:])


def test_rows_reset_independently() -> None:
    """Resetting row 1 leaves row 0's plans exactly as they would have been."""
    obs = obs_seq(2, 5, seed=3)
    runs = []
    for reset_at in (None, 2):
        f = Filter()
        mpc = MPC(f.model, planner(seed=5))
        acts = []
        for t, o in enumerate(obs):
            if t == reset_at:
                mpc.reset(rows=[1])
            acts.append(mpc.plan(o).action)
        runs.append(torch.stack(acts))
    assert torch.equal(runs[0][:, 0], runs[1][:, 0])
    assert torch.equal(runs[0][:2, 1], runs[1][:2, 1])
    assert not torch.equal(runs[0][2:, 1], runs[1][2:, 1])


def test_single_and_batched_observations_torch_and_numpy() -> None:
    model = PendulumModel()
    p = make_planner("cem", horizon=4, action_low=-2.0, action_high=2.0, samples=16, iterations=1)
    mpc = MPC(model, p)
    one = mpc.act(torch.tensor([1.0, 0.0, 0.0]))
    assert isinstance(one, torch.Tensor) and one.shape == (1,)
    mpc.reset()
    a = mpc.act(np.array([1.0, 0.0, 0.0], dtype=np.float64))
    assert isinstance(a, np.ndarray) and a.shape == (1,) and a.dtype == np.float32
    mpc.reset()
    batch = mpc.act(np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.5]], dtype=np.float32))
    assert isinstance(batch, np.ndarray) and batch.shape == (2, 1)
    assert (np.abs(batch) <= 2.0).all()
    mpc.reset()
    res = mpc.plan(torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.5], [0.0, 1.0, -1.0]]))
    assert res.action.shape == (3, 1) and res.actions.shape == (3, 4, 1)
    assert res.predicted_return.shape == (3,) and res.nonfinite.shape == (3,)
    torch.testing.assert_close(res.action, res.actions[:, 0])


def test_gymnasium_vector_env_batch() -> None:
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("Pendulum-v1") for _ in range(2)])
    mpc = MPC(PendulumModel(), make_planner("mppi", horizon=5, action_low=-2.0, action_high=2.0, samples=32,
                                            iterations=1))
    obs, _ = envs.reset(seed=0)
    for _ in range(3):
        action = mpc.act(obs)
        assert action.shape == (2, 1) and envs.action_space.contains(action)
        obs, *_ = envs.step(action)
    envs.close()


def test_mpc_first_action_is_riccati_optimal(lq, lq_starts) -> None:
    """The loop passes its discount and terminal value through: on the LQ system the first planned
    action is the finite-horizon optimum's."""
    h = 8
    p = GradientPlanner(horizon=h, samples=1, iterations=100, lr=0.3, action_low=-10.0, action_high=10.0)
    mpc = MPC(lq, p, discount=1.0, terminal_value=True)
    res = mpc.plan(lq_starts)
    torch.testing.assert_close(res.action, lq.optimal_actions(lq_starts, h)[:, 0], atol=0.02, rtol=0)
    torch.testing.assert_close(res.predicted_return, lq.optimal_return(lq_starts, h), rtol=1e-3, atol=0)


def test_errors() -> None:
    f = Filter()
    mpc = MPC(f.model, planner())
    with pytest.raises(ValueError, match="obs must have 1 dims"):
        mpc.plan(torch.zeros(2, 3, 1))
    mpc.plan(torch.zeros(2, 1))
    with pytest.raises(ValueError, match="reset"):
        mpc.plan(torch.zeros(3, 1))
    with pytest.raises(TypeError, match="planner must have"):
        MPC(f.model, object())
    with pytest.raises(ValueError, match="discount"):
        MPC(f.model, planner(), discount=2.0)


def test_without_warm_start_every_step_starts_afresh() -> None:
    model = FunctionModel(step=lambda s, a: s + a, reward=lambda s, a, s2: -(s2**2).sum(-1))
    planner = CEM(horizon=4, samples=16, iterations=2, elites=4, action_low=-1.0, action_high=1.0, seed=0)
    cold = MPC(model, planner, discount=1.0, warm_start=False)
    cold.act(torch.ones(2, 1))
    fresh = planner.init(2)
    torch.testing.assert_close(cold._warm.mean, fresh.mean)
    warm = MPC(model, planner, discount=1.0)
    warm.act(torch.ones(2, 1))
    assert not torch.equal(warm._warm.mean, fresh.mean)


def test_replan_every_k_executes_the_plan_and_keeps_filtering() -> None:
    """``replan_every=k``: one search per ``k`` steps; in between the plan's next actions are executed, the
    belief is updated with each of them, and the warm start of the next search is the plan shifted ``k`` steps."""
    f = Filter()
    p = planner(seed=2)  # horizon 3
    mpc = MPC(f.model, p, discount=1.0, replan_every=3)
    obs = obs_seq(2, 7, seed=4)
    results = [mpc.plan(o) for o in obs]
    assert len(p.warm) == 3  # steps 0, 3 and 6 planned
    assert [r.age for r in results] == [0, 1, 2, 0, 1, 2, 0]
    first = results[0]
    for j in (1, 2):
        torch.testing.assert_close(results[j].action, first.actions[:, j])
        torch.testing.assert_close(results[j].actions, first.actions[:, j:])
        assert results[j].plan is first.plan and not results[j].nonfinite.any()
    assert len(f.observed) == 6  # the belief followed every executed action
    torch.testing.assert_close(f.observed[1][1], first.actions[:, 1])
    shifted = p.shift(p.shift(p.shift(first.plan.state)))
    torch.testing.assert_close(p.warm[1].mean, shifted.mean)
    # a reset plans at once, whatever the age of the plan
    mpc.reset(rows=[0])
    assert mpc.plan(obs[0]).age == 0 and len(p.warm) == 4


def test_replan_every_one_is_the_default_loop_and_bad_values_are_refused() -> None:
    obs = obs_seq(2, 4, seed=6)
    m1, m2 = MPC(Filter().model, planner(seed=1)), MPC(Filter().model, planner(seed=1), replan_every=1)
    for o in obs:
        torch.testing.assert_close(m1.plan(o).action, m2.plan(o).action)
    for bad in (0, 4, 1.5, True):
        with pytest.raises(ValueError, match=r"replan_every must be an int in \[1, horizon=3\]"):
            MPC(Filter().model, planner(), replan_every=bad)
