"""The objective: the one place the return of an imagined action sequence is defined."""

from __future__ import annotations

import pytest
import torch

from recede import BoundObjective, FunctionModel, Objective, Trajectory

# A 1-D "integrator" world: s' = s + a, reward r(s, a, s') = a_0 (so the return is a weighted action sum).


def integrator(**extra) -> FunctionModel:
    return FunctionModel(step=lambda s, a: s + a, reward=lambda s, a, s2: a[..., 0], **extra)


def manual_return(actions: torch.Tensor, gamma: float) -> torch.Tensor:
    """``sum_t γ^t a_t`` for ``actions [B, N, H, 1]``."""
    h = actions.shape[2]
    w = gamma ** torch.arange(h, dtype=actions.dtype)
    return (actions[..., 0] * w).sum(-1)


def rand_actions(b: int, n: int, h: int, a: int = 1, seed: int = 0, dtype=torch.float32) -> torch.Tensor:
    return torch.randn(b, n, h, a, generator=torch.Generator().manual_seed(seed), dtype=dtype)


# ---------------------------------------------------------------------------------------- discounting
@pytest.mark.parametrize("gamma", [1.0, 0.9, 0.5, 0.0])
def test_discounted_sum(gamma: float) -> None:
    obj = Objective(integrator(), horizon=5, discount=gamma)
    acts = rand_actions(2, 4, 5)
    got = obj.bind(torch.zeros(2, 1))(acts)
    assert got.shape == (2, 4)
    torch.testing.assert_close(got, manual_return(acts, gamma))


def test_reward_sees_state_action_and_next_state() -> None:
    seen = []

    def reward(s, a, s2):
        seen.append((s.clone(), a.clone(), s2.clone()))
        return s2[..., 0]

    obj = Objective(FunctionModel(step=lambda s, a: 2 * s + a, reward=reward), horizon=3, discount=1.0)
    acts = torch.tensor([1.0, 2.0, 3.0]).reshape(1, 1, 3, 1)
    ret = obj.bind(torch.tensor([[1.0]]))(acts)
    # s: 1 -> 3 -> 8 -> 19; reward = next state
    torch.testing.assert_close(ret, torch.tensor([[3.0 + 8.0 + 19.0]]))
    assert [x[0].item() for x in seen] == [1.0, 3.0, 8.0]
    assert [x[1].item() for x in seen] == [1.0, 2.0, 3.0]
    assert seen[0][0].shape == (1, 1, 1, 1)  # leading dims [B, N, P] during imagination


# ---------------------------------------------------------------------------------------- terminal value
def test_terminal_value_from_model() -> None:
    gamma, h = 0.9, 4
    model = integrator(value=lambda s: 3.0 * s[..., 0])
    acts = rand_actions(2, 3, h)
    s0 = torch.tensor([[0.5], [-1.0]])
    s_h = s0[:, None, :] + acts.sum(2)  # [B, N, 1]
    want = manual_return(acts, gamma) + gamma**h * 3.0 * s_h[..., 0]
    torch.testing.assert_close(Objective(model, horizon=h, discount=gamma).bind(s0)(acts), want)
    # terminal_value=False never bootstraps
    no_v = Objective(model, horizon=h, discount=gamma, terminal_value=False).bind(s0)(acts)
    torch.testing.assert_close(no_v, manual_return(acts, gamma))


def test_terminal_value_callable_overrides_model_value() -> None:
    gamma, h = 0.8, 3
    model = integrator(value=lambda s: 1000.0 * s[..., 0])
    acts = rand_actions(1, 5, h)
    s0 = torch.zeros(1, 1)
    got = Objective(model, horizon=h, discount=gamma, terminal_value=lambda s: -(s[..., 0] ** 2)).bind(s0)(acts)
    want = manual_return(acts, gamma) - gamma**h * acts.sum(2)[..., 0] ** 2
    torch.testing.assert_close(got, want)
    # a callable works on a model that has no value at all
    got2 = Objective(integrator(), horizon=h, discount=gamma, terminal_value=lambda s: -(s[..., 0] ** 2)).bind(s0)(acts)
    torch.testing.assert_close(got2, want)


def test_model_without_value_and_terminal_value_true() -> None:
    acts = rand_actions(1, 2, 3)
    got = Objective(integrator(), horizon=3, discount=0.7).bind(torch.zeros(1, 1))(acts)
    torch.testing.assert_close(got, manual_return(acts, 0.7))


# ---------------------------------------------------------------------------------------- termination
def counter(done_at: float, **extra) -> FunctionModel:
    """s counts steps (s' = s + 1); reward of step t is 10^t, read from the state before; done when s' >= done_at."""
    return FunctionModel(
        step=lambda s, a: s + 1.0 + 0.0 * a,
        reward=lambda s, a, s2: 10.0 ** s[..., 0],
        terminated=lambda s: s[..., 0] >= done_at,
        **extra,
    )


def test_termination_counts_the_terminal_transition_and_nothing_after() -> None:
    model = counter(3.0, value=lambda s: torch.full_like(s[..., 0], 1e6))
    acts = torch.zeros(1, 1, 6, 1, dtype=torch.float64)
    ret = Objective(model, horizon=6, discount=1.0).bind(torch.zeros(1, 1, dtype=torch.float64))(acts)
    # transitions 0->1, 1->2, 2->3 (terminal) count: 1 + 10 + 100; steps after it and the bootstrap do not
    torch.testing.assert_close(ret, torch.tensor([[111.0]], dtype=torch.float64))


def test_termination_per_candidate() -> None:
    # start states differ per problem: problem 1 starts at 2, terminates after one step
    model = counter(3.0)
    acts = torch.zeros(2, 1, 4, 1, dtype=torch.float64)
    s0 = torch.tensor([[0.0], [2.0]], dtype=torch.float64)
    ret = Objective(model, horizon=4, discount=1.0).bind(s0)(acts)
    torch.testing.assert_close(ret, torch.tensor([[111.0], [100.0]], dtype=torch.float64))


def test_no_termination_keeps_the_bootstrap() -> None:
    model = counter(100.0, value=lambda s: torch.full_like(s[..., 0], 5.0))
    acts = torch.zeros(1, 1, 2, 1, dtype=torch.float64)
    ret = Objective(model, horizon=2, discount=0.5).bind(torch.zeros(1, 1, dtype=torch.float64))(acts)
    torch.testing.assert_close(ret, torch.tensor([[1.0 + 0.5 * 10.0 + 0.25 * 5.0]], dtype=torch.float64))


def test_nonfinite_prediction_after_termination_is_masked() -> None:
    """What a model imagines after a termination cannot reach the return (not even as NaN)."""
    model = FunctionModel(
        step=lambda s, a: s + 1.0 + 0.0 * a,
        reward=lambda s, a, s2: torch.where(s[..., 0] >= 1.0, torch.full_like(s[..., 0], float("nan")),
                                            1.0 + a[..., 0]),
        terminated=lambda s: s[..., 0] >= 1.0,
        value=lambda s: torch.full_like(s[..., 0], float("inf")),
    )
    acts = torch.zeros(1, 1, 4, 1, requires_grad=True)
    ret = Objective(model, horizon=4, discount=1.0).bind(torch.zeros(1, 1))(acts)
    torch.testing.assert_close(ret, torch.tensor([[1.0]]))
    ret.sum().backward()
    torch.testing.assert_close(acts.grad, torch.tensor([1.0, 0.0, 0.0, 0.0]).reshape(1, 1, 4, 1))


def test_probabilistic_termination() -> None:
    p_done, gamma, h = 0.3, 0.9, 5
    model = FunctionModel(
        step=lambda s, a: s + a,
        reward=lambda s, a, s2: torch.ones_like(s[..., 0]),
        terminated=lambda s: torch.full_like(s[..., 0], p_done),
        value=lambda s: torch.full_like(s[..., 0], 7.0),
    )
    acts = torch.zeros(1, 2, h, 1, dtype=torch.float64)
    ret = Objective(model, horizon=h, discount=gamma).bind(torch.zeros(1, 1, dtype=torch.float64))(acts)
    alive = (1 - p_done) ** torch.arange(h + 1, dtype=torch.float64)
    want = (gamma ** torch.arange(h, dtype=torch.float64) * alive[:h]).sum() + gamma**h * alive[h] * 7.0
    torch.testing.assert_close(ret, want.expand(1, 2))


# ---------------------------------------------------------------------------------------- uncertainty
def test_uncertainty_penalty() -> None:
    lam, gamma, h = 0.5, 0.9, 4
    model = integrator(uncertainty=lambda s, a: a[..., 0].abs())
    acts = rand_actions(2, 3, h)
    got = Objective(model, horizon=h, discount=gamma, uncertainty_penalty=lam).bind(torch.zeros(2, 1))(acts)
    w = gamma ** torch.arange(h, dtype=torch.float32)
    want = ((acts[..., 0] - lam * acts[..., 0].abs()) * w).sum(-1)
    torch.testing.assert_close(got, want)


def test_uncertainty_not_called_without_penalty() -> None:
    def boom(s, a):
        raise AssertionError("uncertainty must not be evaluated when the penalty is 0")

    acts = rand_actions(1, 2, 3)
    got = Objective(integrator(uncertainty=boom), horizon=3, discount=1.0).bind(torch.zeros(1, 1))(acts)
    torch.testing.assert_close(got, manual_return(acts, 1.0))


def test_uncertainty_penalty_on_model_without_uncertainty_is_ignored() -> None:
    acts = rand_actions(1, 2, 3)
    got = Objective(integrator(), horizon=3, discount=1.0, uncertainty_penalty=2.0).bind(torch.zeros(1, 1))(acts)
    torch.testing.assert_close(got, manual_return(acts, 1.0))


# ---------------------------------------------------------------------------------------- particles
def test_particles_are_averaged() -> None:
    """Particle k adds k to the state each step: the return is the mean over particles."""
    p, h = 4, 3

    def step(s, a):
        assert s.shape[2] == p  # [B, N, P, S]
        k = torch.arange(p, dtype=s.dtype).reshape(1, 1, p, 1)
        return s + a + k

    model = FunctionModel(step=step, reward=lambda s, a, s2: s2[..., 0])
    acts = rand_actions(2, 3, h)
    obj = Objective(model, horizon=h, discount=1.0, particles=p)
    got = obj.bind(torch.zeros(2, 1))(acts)
    cum = acts[..., 0].cumsum(-1)  # deterministic part of s_{t+1}
    mean_k = (p - 1) / 2
    want = (cum + mean_k * torch.arange(1, h + 1, dtype=torch.float32)).sum(-1)
    torch.testing.assert_close(got, want)
    traj = obj.bind(torch.zeros(2, 1)).rollout(acts)
    assert traj.rewards.shape == (2, 3, p, h)
    assert not torch.allclose(traj.rewards[:, :, 0], traj.rewards[:, :, 1])


# ---------------------------------------------------------------------------------------- non-finite
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_nonfinite_return_becomes_minus_inf(bad: float) -> None:
    def reward(s, a, s2):
        return torch.where(a[..., 0] > 0.5, torch.full_like(a[..., 0], bad), a[..., 0])

    model = FunctionModel(step=lambda s, a: s + a, reward=reward)
    acts = torch.tensor([0.1, 0.9, -0.3, 0.2]).reshape(1, 4, 1, 1)
    got = Objective(model, horizon=1, discount=1.0).bind(torch.zeros(1, 1))(acts)
    assert got[0, 1] == float("-inf")
    torch.testing.assert_close(got[0, [0, 2, 3]], torch.tensor([0.1, -0.3, 0.2]))


def test_nonfinite_value_becomes_minus_inf() -> None:
    model = integrator(value=lambda s: torch.where(s[..., 0] > 0, torch.full_like(s[..., 0], float("nan")), s[..., 0]))
    acts = torch.tensor([1.0, -1.0]).reshape(1, 2, 1, 1)
    got = Objective(model, horizon=1, discount=1.0).bind(torch.zeros(1, 1))(acts)
    assert got[0, 0] == float("-inf") and got[0, 1] == -2.0


# ---------------------------------------------------------------------------------------- gradients
def smooth_model() -> FunctionModel:
    """Nonlinear, with a value, probabilistic termination and uncertainty: every term is differentiable."""
    def step(s, a):
        x, v = s[..., 0], s[..., 1]
        return torch.stack([x + 0.1 * v, v + 0.1 * torch.sin(x) + 0.1 * a[..., 0]], -1)

    return FunctionModel(
        step=step,
        reward=lambda s, a, s2: -(s2[..., 0] ** 2) - 0.1 * a[..., 0] ** 2 + 0.05 * a[..., 1],
        value=lambda s: -torch.cos(s[..., 0]) * s[..., 1],
        terminated=lambda s: torch.sigmoid(s[..., 0] - 2.0),
        uncertainty=lambda s, a: (a**2).sum(-1),
    )


def test_gradients_match_finite_differences() -> None:
    obj = Objective(smooth_model(), horizon=3, discount=0.9, uncertainty_penalty=0.2)
    s0 = torch.tensor([[0.3, -0.2], [1.0, 0.5]], dtype=torch.float64)
    f = obj.bind(s0)
    acts = rand_actions(2, 2, 3, 2, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(f, (acts,), eps=1e-6, atol=1e-6)


def test_gradient_of_lq_return_is_zero_at_riccati_optimum(lq, lq_starts) -> None:
    h = 6
    x0 = lq_starts.double()
    acts = lq.optimal_actions(x0, h)[:, None].clone().requires_grad_(True)
    ret = Objective(lq, horizon=h, discount=1.0).bind(x0)(acts)
    torch.testing.assert_close(ret[:, 0], lq.optimal_return(x0, h))
    ret.sum().backward()
    assert acts.grad.abs().max() < 1e-9


# ---------------------------------------------------------------------------------------- rollout
def test_rollout_trajectory_shapes_and_consistency() -> None:
    b, n, p, h = 2, 3, 2, 4
    lam, gamma = 0.2, 0.9
    obj = Objective(smooth_model(), horizon=h, discount=gamma, uncertainty_penalty=lam, particles=p)
    f = obj.bind(torch.tensor([[0.3, -0.2], [1.0, 0.5]]))
    acts = rand_actions(b, n, h, 2)
    traj = f.rollout(acts)
    assert isinstance(traj, Trajectory)
    assert len(traj.states) == h + 1 and all(s.shape == (b, n, p, 2) for s in traj.states)
    assert traj.rewards.shape == (b, n, p, h)
    assert traj.alive.shape == (b, n, p, h + 1)
    assert traj.uncertainty.shape == (b, n, p, h)
    assert traj.terminal_value.shape == (b, n, p)
    assert traj.returns.shape == (b, n)
    torch.testing.assert_close(traj.returns, f(acts))
    torch.testing.assert_close(traj.alive[..., 0], torch.ones(b, n, p))
    # the documented formula, from the trajectory's own fields
    w = gamma ** torch.arange(h, dtype=torch.float32)
    recomputed = (w * traj.alive[..., :h] * (traj.rewards - lam * traj.uncertainty)).sum(-1)
    recomputed = (recomputed + gamma**h * traj.alive[..., h] * traj.terminal_value).mean(-1)
    torch.testing.assert_close(recomputed, traj.returns)
    # states chain through the model
    model = obj.model
    torch.testing.assert_close(traj.states[1], model.step(traj.states[0], acts[:, :, None, 0].expand(b, n, p, 2)))
    torch.testing.assert_close(traj.uncertainty, (acts**2).sum(-1)[:, :, None].expand(b, n, p, h))


def test_rollout_without_optional_parts_is_zero_filled() -> None:
    traj = Objective(integrator(), horizon=3, discount=1.0).bind(torch.zeros(1, 1)).rollout(rand_actions(1, 2, 3))
    assert (traj.uncertainty == 0).all() and (traj.terminal_value == 0).all() and (traj.alive == 1).all()


def test_pytree_state() -> None:
    """A state may be a structure of tensors (an RSSM's deterministic and stochastic parts)."""
    model = FunctionModel(
        step=lambda s, a: {"h": s["h"] + a, "z": s["z"] * 0.5},
        reward=lambda s, a, s2: s2["h"][..., 0] + s2["z"].sum(-1),
        value=lambda s: s["z"][..., 0],
    )
    s0 = {"h": torch.zeros(2, 1), "z": torch.ones(2, 3)}
    f = Objective(model, horizon=2, discount=1.0).bind(s0)
    assert f.batch_size == 2 and f.horizon == 2
    acts = torch.ones(2, 4, 2, 1)
    torch.testing.assert_close(f(acts), torch.full((2, 4), 1 + 1.5 + 2 + 0.75 + 0.25))
    traj = f.rollout(acts)
    assert traj.states[2]["z"].shape == (2, 4, 1, 3)


# ---------------------------------------------------------------------------------------- errors
def test_shape_errors_are_clear() -> None:
    f = Objective(integrator(), horizon=3).bind(torch.zeros(2, 1))
    assert isinstance(f, BoundObjective)
    with pytest.raises(ValueError, match=r"actions must have shape \[B, N, H, A\]"):
        f(torch.zeros(2, 3, 1))
    with pytest.raises(ValueError, match="horizon H=3"):
        f(torch.zeros(2, 4, 5, 1))
    with pytest.raises(ValueError, match="B=1 rows but the start state has 2"):
        f(torch.zeros(1, 4, 3, 1))
    with pytest.raises(TypeError, match="torch.Tensor"):
        f([[[[0.0]]]])
    with pytest.raises(ValueError, match="shape"):
        f.rollout(torch.zeros(2, 3, 1))


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(horizon=0), "horizon"),
        (dict(horizon=2.5), "horizon"),
        (dict(horizon=3, discount=1.5), "discount"),
        (dict(horizon=3, discount=-0.1), "discount"),
        (dict(horizon=3, particles=0), "particles"),
        (dict(horizon=3, uncertainty_penalty=-1.0), "uncertainty_penalty"),
    ],
)
def test_bad_settings_name_the_argument(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        Objective(integrator(), **kwargs)


def test_bad_terminal_value_and_model() -> None:
    with pytest.raises(TypeError, match="terminal_value"):
        Objective(integrator(), horizon=2, terminal_value="yes")
    with pytest.raises(TypeError, match="model"):
        Objective(object(), horizon=2)


# ---------------------------------------------------------------------------------------- compile
def test_compiled_objective_equals_eager(pendulum) -> None:
    s0 = torch.tensor([[3.0, 0.5], [-1.0, 2.0]])
    acts = rand_actions(2, 8, 5, 1) * 2
    value = lambda s: -(s[..., 1] ** 2)  # noqa: E731
    eager = Objective(pendulum, horizon=5, discount=0.95, terminal_value=value).bind(s0)(acts)
    compiled_obj = Objective(pendulum, horizon=5, discount=0.95, terminal_value=value, compile=True)
    assert compiled_obj.compiled
    torch.testing.assert_close(compiled_obj.bind(s0)(acts), eager, rtol=1e-5, atol=1e-5)


def _mlp_model() -> FunctionModel:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(6, 64), torch.nn.SiLU(), torch.nn.Linear(64, 4))

    def step(s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return s + 0.1 * torch.tanh(net(torch.cat([s, a], -1)))

    def reward(s: torch.Tensor, a: torch.Tensor, s2: torch.Tensor) -> torch.Tensor:
        return -(s2 ** 2).sum(-1) - 0.1 * (a ** 2).sum(-1)

    return FunctionModel(step=step, reward=reward)


def test_bfloat16_precision_gives_float32_returns_close_to_float32() -> None:
    model = _mlp_model()
    state = torch.randn(3, 4, generator=torch.Generator().manual_seed(1))
    actions = torch.rand(3, 50, 10, 2, generator=torch.Generator().manual_seed(2)) * 2 - 1
    exact = Objective(model, horizon=10, discount=0.99).bind(state)(actions)
    low = Objective(model, horizon=10, discount=0.99, precision="bfloat16").bind(state)(actions)
    assert low.dtype == torch.float32 and low.shape == (3, 50)
    assert not torch.equal(low, exact)  # the products really ran in bfloat16
    assert torch.allclose(low, exact, rtol=0.02, atol=0.05)
    # the planner's choice barely moves: the best candidate under bfloat16 is near-best in float32
    assert exact.gather(1, low.argmax(1, keepdim=True)).squeeze(1).ge(exact.max(1).values - 0.05).all()


def test_precision_is_checked() -> None:
    with pytest.raises(ValueError, match="precision"):
        Objective(_mlp_model(), horizon=3, precision="float16")
