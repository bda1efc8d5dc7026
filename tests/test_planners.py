"""Shooting planners: known optima, monotone budgets, MPPI weights, iCEM's parts, seeds, rows, errors."""

from __future__ import annotations

import dataclasses
import math

import pytest
import torch
from conftest import PLANNERS, SAMPLERS, make_planner, pendulum_starts, plan_once

import recede
from recede import (
    CEM,
    ICEM,
    MPPI,
    GaussianState,
    GradientPlanner,
    GradientRefined,
    ICEMState,
    Objective,
    PlanResult,
    RandomShooting,
    colored_noise,
    mppi_weights,
)


class Spy:
    """Wraps an objective and records every batch of candidates it evaluates."""

    def __init__(self, f):
        self.f, self.horizon, self.calls = f, f.horizon, []

    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        r = self.f(actions)
        self.calls.append((actions.detach().clone(), r.detach().clone()))
        return r


def quadratic(target: torch.Tensor):
    """``f(actions) = -|actions - target|^2`` for ``target [B, H, A]``: its optimum is the target."""

    def f(actions: torch.Tensor) -> torch.Tensor:
        return -((actions - target[:, None]) ** 2).sum((-1, -2))

    f.horizon = target.shape[1]  # type: ignore[attr-defined]
    return f


# ------------------------------------------------------------------------ the linear-quadratic optimum
H_LQ = 10
LQ_PLANNERS = {
    "cem": lambda: CEM(horizon=H_LQ, samples=200, iterations=10, elites=20, action_low=-10.0, action_high=10.0),
    "mppi": lambda: MPPI(horizon=H_LQ, samples=200, iterations=20, temperature=0.1, noise_std=0.5,
                         action_low=-10.0, action_high=10.0),
    "grad": lambda: GradientPlanner(horizon=H_LQ, samples=1, iterations=40, lr=0.5, action_low=-10.0, action_high=10.0),
}


@pytest.mark.parametrize("name", sorted(LQ_PLANNERS))
@pytest.mark.parametrize("seed", [0, 1])
def test_lq_reaches_riccati_optimum(name: str, seed: int, lq, lq_starts) -> None:
    optimum = lq.optimal_return(lq_starts, H_LQ)
    assert lq.optimal_actions(lq_starts, H_LQ).abs().max() < 5.0  # the unconstrained optimum is inside the bounds
    f = Objective(lq, horizon=H_LQ, discount=1.0).bind(lq_starts)
    planner = LQ_PLANNERS[name]()
    planner.reseed(seed)
    result = plan_once(planner, f, 3)
    achieved = f(result.actions[:, None])[:, 0]
    assert (achieved <= optimum + 1e-4).all(), "nothing beats the Riccati optimum"
    gap = (optimum - achieved) / optimum.abs()
    assert (gap < 0.02).all(), f"{name}: relative gap to the optimum {gap.tolist()}"
    if name != "mppi":  # MPPI's predicted return is a weighted estimate; the others report the exact one
        torch.testing.assert_close(result.predicted_return, achieved)


# ------------------------------------------------------------------------ more samples never hurt
@pytest.mark.parametrize("name", SAMPLERS)
def test_more_samples_never_worse_on_average(name: str, pendulum) -> None:
    h = 10
    starts = pendulum_starts(6, seed=1)
    f = Objective(pendulum, horizon=h, discount=1.0).bind(starts)
    means = []
    for n in (8, 32, 128):
        total = 0.0
        for seed in range(4):
            p = make_planner(name, horizon=h, action_low=-2.0, action_high=2.0, samples=n, iterations=2, seed=seed)
            total += f(plan_once(p, f, 6).actions[:, None]).mean().item()
        means.append(total / 4)
    assert means[1] >= means[0] and means[2] >= means[1], f"{name}: mean return by budget {means}"


# ------------------------------------------------------------------------ MPPI weights
def test_mppi_weights_sum_to_one_and_order() -> None:
    r = torch.randn(4, 50, generator=torch.Generator().manual_seed(0)) * 10
    for t in (0.01, 1.0, 100.0):
        w = mppi_weights(r, t)
        torch.testing.assert_close(w.sum(1), torch.ones(4))
        assert (w >= 0).all()
        # a higher return never gets a smaller weight
        order = r.argsort(dim=1)
        assert (w.gather(1, order).diff(dim=1) >= -1e-7).all()
    torch.testing.assert_close(mppi_weights(r, 1.0), torch.softmax(r, dim=1))


def test_mppi_weights_stable_for_very_negative_returns() -> None:
    """torchrl 0.15's MPPI turns into NaN once returns are below about -100; ours must not."""
    r = torch.tensor([[-1e4, -1e4 - 1.0, -1e4 - 2.0], [-5e6, -5e6, -5e6 - 1e3]])
    w = mppi_weights(r, 1.0)
    assert torch.isfinite(w).all()
    torch.testing.assert_close(w.sum(1), torch.ones(2))
    torch.testing.assert_close(w[0], torch.softmax(torch.tensor([0.0, -1.0, -2.0]), 0))
    torch.testing.assert_close(w[1], torch.tensor([0.5, 0.5, 0.0]))


def test_mppi_weights_nonfinite_entries() -> None:
    inf, nan = float("inf"), float("nan")
    r = torch.tensor([[-inf, -inf, -inf], [0.0, -inf, nan], [1.0, 2.0, -inf]])
    w = mppi_weights(r, 0.5)
    assert torch.isfinite(w).all()
    torch.testing.assert_close(w[0], torch.full((3,), 1 / 3))  # all -inf: uniform
    torch.testing.assert_close(w[1], torch.tensor([1.0, 0.0, 0.0]))
    assert w[2, 2] == 0.0
    torch.testing.assert_close(w.sum(1), torch.ones(3))


def test_mppi_plans_finite_actions_when_all_returns_are_very_negative() -> None:
    target = torch.full((2, 4, 1), 0.3)
    base = quadratic(target)

    def f(actions):
        return base(actions) - 1e4

    f.horizon = 4  # type: ignore[attr-defined]
    p = MPPI(horizon=4, samples=256, iterations=5, temperature=0.05, noise_std=0.3, action_low=-1.0, action_high=1.0)
    res = plan_once(p, f, 2)
    assert torch.isfinite(res.actions).all()
    assert (res.actions - 0.3).abs().max() < 0.1
    assert torch.isfinite(res.predicted_return).all() and (res.predicted_return < -1e4).all()


def test_mppi_uses_its_noise_std() -> None:
    """mbrl-lib's MPPI ignores its sigma: here the spread of the samples is ``noise_std`` per dimension."""
    spy = Spy(quadratic(torch.zeros(1, 5, 2)))
    p = MPPI(horizon=5, samples=4000, noise_std=[0.1, 0.4], action_low=-10.0, action_high=10.0, action_dim=2)
    plan_once(p, spy, 1)
    acts = spy.calls[0][0]
    torch.testing.assert_close(acts.std(dim=(0, 1, 2)), torch.tensor([0.1, 0.4]), rtol=0.05, atol=0.0)


def test_mppi_elites_and_update_std() -> None:
    target = torch.tensor([0.5, -0.2]).expand(2, 6, 2).clone()
    p = MPPI(horizon=6, samples=128, iterations=8, temperature=0.5, elites=16, update_std=True,
             std_min=0.01, action_low=-1.0, action_high=1.0, action_dim=2)
    res = plan_once(p, quadratic(target), 2)
    assert (res.actions - target).abs().max() < 0.1
    assert (res.state.std <= 0.5).all() and (res.state.std >= 0.01).all()
    # the next warm start's std returns to noise_std (a quarter of the range by default)
    torch.testing.assert_close(p.shift(res.state).std, torch.full((2, 6, 2), 0.5))


def test_mppi_execute_sample_draws_a_candidate_by_its_weight() -> None:
    """TD-MPC2 acts with one elite drawn by weight: the executed sequence is a candidate of the last
    iteration, chosen as often as its weight says; the warm start stays the weighted mean."""
    seen: list[torch.Tensor] = []

    def objective(actions: torch.Tensor) -> torch.Tensor:  # the 3 policy candidates score 0, ln 2, ln 5
        seen.append(actions)
        return torch.log(torch.tensor([[1.0, 2.0, 5.0, 0.0]]))  # the Gaussian sample: -inf, never an elite

    fixed = torch.tensor([-0.5, 0.1, 0.7])[None, :, None, None].expand(1, 3, 2, 1)
    p = MPPI(horizon=2, samples=4, policy_samples=3, elites=3, temperature=1.0, execute="sample",
             action_low=-1.0, action_high=1.0, action_dim=1, seed=3)

    class WithPolicy:
        has_policy = True

        def propose(self, n, generator):
            return fixed.clone()

        def __call__(self, actions):
            return objective(actions)

    counts = torch.zeros(3)
    for _ in range(800):
        res = p.plan(WithPolicy(), p.init(1))
        i = (fixed[0, :, 0, 0] - res.action[0, 0]).abs().argmin()
        torch.testing.assert_close(res.actions[0], fixed[0, i])
        counts[i] += 1
        torch.testing.assert_close(res.state.mean[0, :, 0], torch.full((2,), (-0.5 + 0.2 + 3.5) / 8))
    torch.testing.assert_close(counts / counts.sum(), torch.tensor([1.0, 2.0, 5.0]) / 8, atol=0.04, rtol=0)
    assert len(seen) == 800


# ------------------------------------------------------------------------ iCEM
@pytest.mark.parametrize("h", [8, 15, 30])
@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0, 3.0])
def test_colored_noise_has_unit_variance(h: int, beta: float) -> None:
    x = colored_noise((20000, h), beta, generator=torch.Generator().manual_seed(0))
    assert x.shape == (20000, h) and x.dtype == torch.float32
    var = x.var(dim=0)  # over draws, at each time step
    assert (var - 1).abs().max() < 0.06, var
    assert x.mean().abs() < 0.05


def test_colored_noise_is_smoother_for_larger_beta() -> None:
    def lag1(x: torch.Tensor) -> float:
        x = x - x.mean(-1, keepdim=True)
        return ((x[..., 1:] * x[..., :-1]).sum(-1) / (x**2).sum(-1)).mean().item()

    rho = [lag1(colored_noise((4000, 30), b, generator=torch.Generator().manual_seed(1))) for b in (0.0, 1.0, 2.0, 3.0)]
    assert abs(rho[0]) < 0.05  # white
    assert all(b > a + 0.05 for a, b in zip(rho, rho[1:], strict=False)), rho


def test_colored_noise_seeded_and_shaped() -> None:
    a = colored_noise((2, 3, 7), 2.0, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    b = colored_noise((2, 3, 7), 2.0, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    assert a.shape == (2, 3, 7) and a.dtype == torch.float64
    torch.testing.assert_close(a, b)


def test_icem_population_decay_sizes() -> None:
    p = ICEM(horizon=4, samples=100, iterations=5, elites=10, population_decay=1.5, keep_elites=0.3,
             action_low=-1.0, action_high=1.0)
    assert p.populations == [100, 66, 44, 29, 20]  # max(samples·γ^-i, 2K)
    spy = Spy(quadratic(torch.zeros(2, 4, 1)))
    res = plan_once(p, spy, 2)
    sizes = [c[0].shape[1] for c in spy.calls]
    # iteration 0 of a fresh start carries nothing; later ones carry 3 elites; the last adds the mean
    assert sizes == [100, 66 + 3, 44 + 3, 29 + 3, 20 + 3 + 1]
    assert res.evaluations == sum(sizes)
    assert res.state.elites.shape == (2, 3, 4, 1)


def test_icem_evaluates_the_mean_in_the_last_iteration() -> None:
    means = []
    p = ICEM(horizon=3, samples=20, iterations=2, elites=4, action_low=-1.0, action_high=1.0,
             callback=lambda i, info: means.append(info["mean"].clone()))
    spy = Spy(quadratic(torch.full((1, 3, 1), 2.0)))
    plan_once(p, spy, 1)
    assert [c[0].shape[1] for c in spy.calls] == [20, 16 + 1 + 1]  # decayed population, 1 kept elite, the mean
    # the last candidate is the (clipped) mean that the last iteration sampled around
    torch.testing.assert_close(spy.calls[-1][0][:, -1], p.clip(means[0]))


def test_icem_kept_elites_carried_through_shift() -> None:
    h = 5
    p = ICEM(horizon=h, samples=40, iterations=3, elites=8, keep_elites=0.5, action_low=-1.0, action_high=1.0)
    target = torch.linspace(-0.8, 0.8, h).reshape(1, h, 1).expand(2, h, 1).clone()
    res = plan_once(p, quadratic(target), 2)
    kept = res.state.elites
    assert kept.shape == (2, 4, h, 1)
    # the kept elites are the best candidates of the last iteration, best first
    scores = quadratic(target)(kept)
    assert (scores.diff(dim=1) <= 0).all()
    shifted = p.shift(res.state)
    assert isinstance(shifted, ICEMState)
    torch.testing.assert_close(shifted.elites[:, :, :-1], kept[:, :, 1:])
    torch.testing.assert_close(shifted.elites[:, :, -1], kept[:, :, -1])  # the last action is repeated
    torch.testing.assert_close(shifted.mean[:, :-1], res.state.mean[:, 1:])
    torch.testing.assert_close(shifted.std, p.init(2).std)
    # next step: the first iteration evaluates the shifted elites among its candidates
    spy = Spy(quadratic(target))
    p.plan(spy, shifted)
    first = spy.calls[0][0]
    assert first.shape[1] == 40 + 4
    torch.testing.assert_close(first[:, -4:], shifted.elites)


def test_icem_reset_rows() -> None:
    p = ICEM(horizon=3, samples=20, iterations=2, elites=4, keep_elites=0.5, action_low=0.0, action_high=2.0)
    res = plan_once(p, quadratic(torch.full((2, 3, 1), 1.7)), 2)
    state = p.reset_rows(p.shift(res.state), torch.tensor([False, True]))
    fresh = p.init(2)
    torch.testing.assert_close(state.mean[1], fresh.mean[1])
    torch.testing.assert_close(state.std[1], fresh.std[1])
    assert (state.elites[1] == 1.0).all()
    torch.testing.assert_close(state.mean[0], p.shift(res.state).mean[0])
    torch.testing.assert_close(state.elites[0], p.shift(res.state).elites[0])


def test_icem_with_white_noise_first_iteration_equals_cem() -> None:
    """With β = 0 the first iteration samples exactly as CEM does (same seed, same stream)."""
    kw = dict(horizon=4, samples=30, iterations=1, elites=5, action_low=-1.0, action_high=1.0, seed=3)
    spy_c, spy_i = Spy(quadratic(torch.zeros(2, 4, 1))), Spy(quadratic(torch.zeros(2, 4, 1)))
    plan_once(CEM(**kw), spy_c, 2)
    plan_once(ICEM(noise_beta=0.0, momentum=0.0, **kw), spy_i, 2)
    # (CEM's candidate 0 is the warm-start mean itself)
    torch.testing.assert_close(spy_i.calls[0][0][:, 1:30], spy_c.calls[0][0][:, 1:])


# ------------------------------------------------------------------------ CEM, RS, gradient specifics
def test_cem_converges_to_interior_target_and_respects_min_std() -> None:
    target = torch.tensor([[0.3], [-0.6], [0.9], [0.0]]).reshape(1, 4, 1).expand(3, 4, 1).clone()
    p = CEM(horizon=4, samples=100, iterations=8, elites=10, min_std=0.05, action_low=-1.0, action_high=1.0)
    res = plan_once(p, quadratic(target), 3)
    assert (res.actions - target).abs().max() < 0.05
    assert (res.state.std >= 0.05 - 1e-7).all()


def test_cem_return_best_false_returns_the_mean() -> None:
    p = CEM(horizon=3, samples=50, iterations=3, elites=5, return_best=False, action_low=-1.0, action_high=1.0)
    res = plan_once(p, quadratic(torch.full((2, 3, 1), 0.4)), 2)
    torch.testing.assert_close(res.actions, p.clip(res.state.mean))


def test_cem_samples_at_the_bound_keep_their_spread() -> None:
    """A clipped normal (not one narrowed near the bounds, mbrl-lib's fault that fails swing-ups):
    from a mean at the high bound half the samples sit on it and the rest keep the full spread."""
    spy = Spy(quadratic(torch.zeros(1, 4, 1)))
    p = CEM(horizon=4, samples=20000, iterations=1, elites=10, action_low=-2.0, action_high=1.0)
    p.plan(spy, GaussianState(mean=torch.ones(1, 4, 1), std=torch.full((1, 4, 1), 0.5)))
    acts = spy.calls[0][0]
    at_bound = (acts == 1.0).float().mean()
    assert abs(at_bound - 0.5) < 0.02
    below = 1.0 - acts[acts < 1.0]
    assert abs(below.mean() - 0.5 * math.sqrt(2 / math.pi)) < 0.02  # a half-normal with σ = 0.5


def test_cem_moves_towards_an_optimum_beyond_the_bound() -> None:
    target = torch.full((2, 5, 1), 3.0)
    p = CEM(horizon=5, samples=64, iterations=10, elites=8, action_low=-1.0, action_high=1.0)
    res = plan_once(p, quadratic(target), 2)
    assert (res.actions > 0.85).all() and (res.actions <= 1.0).all()


def test_random_shooting_keeps_the_warm_start_candidate() -> None:
    target = torch.tensor([0.7, -0.7, 0.1]).reshape(1, 3, 1).expand(2, 3, 1).clone()
    p = RandomShooting(horizon=3, samples=8, action_low=-1.0, action_high=1.0)
    state = GaussianState(mean=target.clone(), std=p.init(2).std)
    res = p.plan(quadratic(target), state)
    torch.testing.assert_close(res.actions, target)
    torch.testing.assert_close(res.predicted_return, torch.zeros(2))


def test_random_shooting_samples_uniformly_in_bounds() -> None:
    spy = Spy(quadratic(torch.zeros(1, 4, 2)))
    p = RandomShooting(horizon=4, samples=5000, action_low=[-1.0, 2.0], action_high=[0.0, 6.0])
    plan_once(p, spy, 1)
    acts = spy.calls[0][0][0, 1:]
    torch.testing.assert_close(acts.mean(dim=(0, 1)), torch.tensor([-0.5, 4.0]), atol=0.03, rtol=0)
    torch.testing.assert_close(acts.var(dim=(0, 1)), torch.tensor([1 / 12, 16 / 12]), rtol=0.05, atol=0)


def test_gradient_planner_respects_bounds_at_active_constraints() -> None:
    target = torch.tensor([2.0, -0.3, -5.0]).reshape(1, 3, 1).expand(2, 3, 1).clone()
    p = GradientPlanner(horizon=3, samples=2, iterations=60, lr=0.1, action_low=-1.0, action_high=1.0)
    res = plan_once(p, quadratic(target), 2)
    torch.testing.assert_close(res.actions, target.clamp(-1, 1), atol=0.02, rtol=0)
    assert res.evaluations == 2 * 61


def test_gradient_refined_never_worse_than_its_planner(pendulum) -> None:
    h = 8
    f = Objective(pendulum, horizon=h, discount=1.0).bind(pendulum_starts(4))
    inner = CEM(horizon=h, samples=16, iterations=1, elites=4, action_low=-2.0, action_high=2.0)
    base = plan_once(inner, f, 4)
    inner.reseed(0)
    refined = plan_once(GradientRefined(inner, steps=10, lr=0.1), f, 4)
    assert (refined.predicted_return >= base.predicted_return).all()
    assert (refined.predicted_return > base.predicted_return + 1e-3).any()
    torch.testing.assert_close(f(refined.actions[:, None])[:, 0], refined.predicted_return)
    torch.testing.assert_close(refined.state.mean, refined.actions)  # the refined plan warm-starts the next step


# ------------------------------------------------------------------------ every planner
def _pend_objective(pendulum, b: int = 3, h: int = 6, seed: int = 0):
    return Objective(pendulum, horizon=h, discount=0.99).bind(pendulum_starts(b, seed))


@pytest.mark.parametrize("name", PLANNERS)
def test_result_fields_and_shapes(name: str, pendulum) -> None:
    f = _pend_objective(pendulum)
    p = make_planner(name, horizon=6, action_low=-2.0, action_high=2.0)
    res = plan_once(p, f, 3)
    assert isinstance(res, PlanResult)
    assert res.action.shape == (3, 1) and res.actions.shape == (3, 6, 1)
    assert res.predicted_return.shape == (3,) and res.nonfinite.shape == (3,)
    torch.testing.assert_close(res.action, res.actions[:, 0])
    assert res.evaluations > 0 and (res.nonfinite == 0).all()
    assert torch.isfinite(res.predicted_return).all()
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.action = res.action  # type: ignore[misc]
    nxt = p.shift(res.state)
    assert nxt.mean.shape == (3, 6, 1)
    torch.testing.assert_close(nxt.mean[:, :-1], res.state.mean[:, 1:])
    torch.testing.assert_close(nxt.mean[:, -1], res.state.mean[:, -1])  # the last action is repeated


@pytest.mark.parametrize("name", PLANNERS)
def test_batch_rows_are_independent(name: str, pendulum) -> None:
    s = pendulum_starts(3)
    s_changed = s.clone()
    s_changed[1] = torch.tensor([0.3, -4.0])
    s_changed[2] = torch.tensor([-2.9, 6.0])
    obj = Objective(pendulum, horizon=6, discount=0.99)
    a = plan_once(make_planner(name, horizon=6, action_low=-2.0, action_high=2.0), obj.bind(s), 3)
    b = plan_once(make_planner(name, horizon=6, action_low=-2.0, action_high=2.0), obj.bind(s_changed), 3)
    torch.testing.assert_close(a.actions[0], b.actions[0], rtol=0, atol=1e-6)
    torch.testing.assert_close(a.predicted_return[0], b.predicted_return[0], rtol=0, atol=1e-5)
    assert not torch.allclose(a.actions[1:], b.actions[1:])


@pytest.mark.parametrize("name", PLANNERS)
def test_same_seed_same_actions_different_seed_differs(name: str, pendulum) -> None:
    f = _pend_objective(pendulum, seed=4)
    kw = dict(horizon=6, action_low=-2.0, action_high=2.0, iterations=2)
    a = plan_once(make_planner(name, seed=7, **kw), f, 3)
    b = plan_once(make_planner(name, seed=7, **kw), f, 3)
    c = plan_once(make_planner(name, seed=8, **kw), f, 3)
    assert torch.equal(a.actions, b.actions) and torch.equal(a.predicted_return, b.predicted_return)
    assert not torch.equal(a.actions, c.actions)
    # reseed restarts the stream: the same planner replays its first plan
    p = make_planner(name, seed=7, **kw)
    first = plan_once(p, f, 3)
    plan_once(p, f, 3)
    p.reseed(7)
    assert torch.equal(plan_once(p, f, 3).actions, first.actions)


@pytest.mark.parametrize("name", PLANNERS)
def test_callback_sees_each_iteration(name: str, pendulum) -> None:
    seen = []
    p = make_planner(name, horizon=6, action_low=-2.0, action_high=2.0, iterations=3)
    target = p.planner if isinstance(p, GradientRefined) else p
    target.callback = lambda i, info: seen.append((i, set(info)))
    plan_once(p, _pend_objective(pendulum), 3)
    assert seen and all("best_return" in keys or "weights" in keys for _, keys in seen)
    if name != "grad":
        assert [i for i, _ in seen] == [0, 1, 2]


@pytest.mark.parametrize("name", ["rs", "cem", "mppi", "grad"])
def test_reset_rows_restarts_only_those_rows(name: str) -> None:
    p = make_planner(name, horizon=3, action_low=0.0, action_high=2.0)
    res = plan_once(p, quadratic(torch.full((2, 3, 1), 1.9)), 2)
    state = p.reset_rows(res.state, torch.tensor([True, False]))
    fresh = p.init(2)
    torch.testing.assert_close(state.mean[0], fresh.mean[0])
    torch.testing.assert_close(state.std[0], fresh.std[0])
    torch.testing.assert_close(state.mean[1], res.state.mean[1])


def test_init_warm_start_and_dtype() -> None:
    p = CEM(horizon=4, samples=10, elites=2, action_low=[-1.0, 0.0], action_high=[3.0, 8.0])
    s = p.init(2, dtype=torch.float64)
    assert s.mean.dtype == torch.float64 and s.mean.shape == (2, 4, 2)
    torch.testing.assert_close(s.mean[0, 0], torch.tensor([1.0, 4.0], dtype=torch.float64))
    torch.testing.assert_close(s.std[0, 0], torch.tensor([1.0, 2.0], dtype=torch.float64))
    res = p.plan(quadratic(torch.zeros(2, 4, 2, dtype=torch.float64)), s)
    assert res.actions.dtype == torch.float64


# ------------------------------------------------------------------------ errors name the argument
@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: CEM(horizon=3, samples=10, elites=11, action_low=-1, action_high=1), "elites"),
        (lambda: CEM(horizon=3, samples=10, elites=0, action_low=-1, action_high=1), "elites"),
        (lambda: ICEM(horizon=3, samples=10, elites=20, action_low=-1, action_high=1), "elites"),
        (lambda: MPPI(horizon=3, samples=10, elites=11, action_low=-1, action_high=1), "elites"),
        (lambda: MPPI(horizon=3, temperature=-1.0, action_low=-1, action_high=1), "temperature"),
        (lambda: MPPI(horizon=3, temperature=0.0, action_low=-1, action_high=1), "temperature"),
        (lambda: MPPI(horizon=3, noise_std=-0.1, action_low=-1, action_high=1), "noise_std"),
        (lambda: MPPI(horizon=3, noise_std=[0.1, 0.2, 0.3], action_low=[-1, 0], action_high=1), "noise_std"),
        (lambda: MPPI(horizon=3, samples=10, policy_samples=10, action_low=-1, action_high=1), "policy_samples"),
        (lambda: MPPI(horizon=3, execute="best", action_low=-1, action_high=1), "execute"),
        (lambda: CEM(horizon=3, action_low=1.0, action_high=1.0), "action_low"),
        (lambda: CEM(horizon=3, action_low=[0.0, 2.0], action_high=[1.0, 1.0]), "action_low"),
        (lambda: CEM(horizon=3, action_low=[0.0, 0.0], action_high=[1.0, 1.0, 1.0]), "action_low"),
        (lambda: CEM(horizon=3, action_low=-float("inf"), action_high=1.0), "action_low"),
        (lambda: CEM(horizon=0, action_low=-1, action_high=1), "horizon"),
        (lambda: RandomShooting(horizon=2.0, action_low=-1, action_high=1), "horizon"),
        (lambda: RandomShooting(horizon=3, samples=0, action_low=-1, action_high=1), "samples"),
        (lambda: CEM(horizon=3, iterations=0, action_low=-1, action_high=1), "iterations"),
        (lambda: CEM(horizon=3, momentum=1.0, action_low=-1, action_high=1), "momentum"),
        (lambda: CEM(horizon=3, init_std=0.0, action_low=-1, action_high=1), "init_std"),
        (lambda: ICEM(horizon=3, population_decay=0.5, action_low=-1, action_high=1), "population_decay"),
        (lambda: ICEM(horizon=3, keep_elites=1.5, action_low=-1, action_high=1), "keep_elites"),
        (lambda: ICEM(horizon=3, noise_beta=-1.0, action_low=-1, action_high=1), "noise_beta"),
        (lambda: GradientPlanner(horizon=3, lr=0.0, action_low=-1, action_high=1), "lr"),
        (lambda: GradientRefined(CEM(horizon=3, action_low=-1, action_high=1), steps=0), "steps"),
    ],
)
def test_bad_settings_raise_value_error_naming_the_argument(build, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        build()


@pytest.mark.parametrize("name", PLANNERS)
def test_wrong_horizon_and_warm_start_shape(name: str, pendulum) -> None:
    p = make_planner(name, horizon=5, action_low=-2.0, action_high=2.0)
    with pytest.raises(ValueError, match="horizon"):
        p.plan(_pend_objective(pendulum, h=6), p.init(3))
    other = make_planner(name, horizon=6, action_low=-2.0, action_high=2.0)
    with pytest.raises(ValueError, match="warm-start mean"):
        p.plan(quadratic(torch.zeros(3, 5, 1)), other.init(3))


def test_objective_returning_wrong_shape_is_an_error() -> None:
    def f(actions):
        return actions.sum((-1, -2)).reshape(-1)

    f.horizon = 2  # type: ignore[attr-defined]
    p = CEM(horizon=2, samples=10, elites=2, action_low=-1, action_high=1)
    with pytest.raises(ValueError, match=r"objective must return \[B, N\]"):
        plan_once(p, f, 2)


def test_non_planner_in_gradient_refined_and_batch_size() -> None:
    with pytest.raises(TypeError, match="ShootingPlanner"):
        GradientRefined(object())  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="batch_size"):
        CEM(horizon=2, action_low=-1, action_high=1).init(0)


def test_public_names() -> None:
    for name in ("RandomShooting", "CEM", "ICEM", "MPPI", "GradientPlanner", "GradientRefined", "mppi_weights"):
        assert name in recede.__all__
    assert math.isclose(CEM(horizon=2, action_low=-2, action_high=2).init_std.item(), 1.0)


def test_gradient_refined_compares_exact_returns_not_mppi_estimates() -> None:
    """MPPI's predicted return is an estimate that can exceed the true return of its mean: a refinement
    that improves the true return must still be kept (and its predicted return is then exact)."""

    def f(actions):  # convex: the best sequences sit at the bounds, the mean of the samples near 0
        return (actions**2).sum((-1, -2))

    f.horizon = 3  # type: ignore[attr-defined]
    inner = MPPI(horizon=3, samples=64, temperature=1.0, noise_std=1.0, action_low=-2.0, action_high=2.0)
    base = plan_once(inner, f, 2)
    assert (base.predicted_return > f(base.actions[:, None])[:, 0] + 1).all()  # the estimate is optimistic
    inner.reseed(0)
    refined = plan_once(GradientRefined(inner, steps=5, lr=0.1), f, 2)
    true_refined = f(refined.actions[:, None])[:, 0]
    assert (true_refined > f(base.actions[:, None])[:, 0] + 0.5).all()
    torch.testing.assert_close(refined.predicted_return, true_refined)


def test_mppi_policy_samples_come_from_the_model_prior() -> None:
    calls = []

    def policy(state, generator):
        calls.append(state.shape)
        return torch.full((*state.shape[:-1], 1), 5.0)  # beyond the bounds: must be clipped

    model = recede.FunctionModel(step=lambda s, a: s + a, reward=lambda s, a, s2: -((s2 - 1.0) ** 2).sum(-1),
                                 policy=policy)
    spy = Spy(Objective(model, horizon=4, discount=1.0).bind(torch.zeros(2, 1)))
    spy.propose, spy.has_policy = spy.f.propose, spy.f.has_policy
    p = MPPI(horizon=4, samples=16, iterations=2, policy_samples=3, action_low=-1.0, action_high=1.0)
    res = plan_once(p, spy, 2)
    assert len(calls) == 4 and calls[0] == (2, 3, 1, 1)  # one rollout of the prior, [B, count, 1, S]
    for actions, _ in spy.calls:  # re-evaluated every iteration, clipped into the bounds
        assert actions.shape == (2, 16, 4, 1)
        assert (actions[:, :3] == 1.0).all()
    assert torch.isfinite(res.actions).all()
    with pytest.raises(ValueError, match="policy"):
        plan_once(p, quadratic(torch.zeros(2, 4, 1)), 2)
