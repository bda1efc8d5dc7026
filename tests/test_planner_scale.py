"""Scale-free defaults (issue 14 §5): MPPI's weights on spread-normalised returns, Adam's step in half-ranges of
the bounds, CEM/iCEM's opt-in scale mixture; explicit settings keep their old meaning."""

from __future__ import annotations

import pytest
import torch
from conftest import plan_once

import recede
from recede import CEM, ICEM, MPC, MPPI, FunctionModel, GradientPlanner, GradientRefined
from recede.models.oracles import LinearQuadratic
from recede.planners import RELATIVE_TEMPERATURE, make_planner, mppi_weights, normalized_mppi_weights
from recede.planners._gradient import RELATIVE_LR
from recede.planners._scale import mixture_scales


@pytest.fixture(autouse=True)
def one_thread():
    """The closed loops here are many small ops; on a shared 2-core machine a second intra-op thread waits."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def quadratic(target: torch.Tensor, scale: float = 1.0):
    """``f(actions) = -scale · |actions - target|^2`` for ``target [B, H, A]``."""

    def f(actions: torch.Tensor) -> torch.Tensor:
        return -scale * ((actions - target[:, None]) ** 2).sum((-1, -2))

    f.horizon = target.shape[1]  # type: ignore[attr-defined]
    return f


# ------------------------------------------------------------------------------------- MPPI's weights
def test_normalized_weights_are_unchanged_by_an_affine_change_of_the_reward() -> None:
    r = torch.randn(3, 200, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    w = normalized_mppi_weights(r, 0.1)
    torch.testing.assert_close(normalized_mppi_weights(1000.0 * r - 7.0, 0.1), w)
    torch.testing.assert_close(w.sum(dim=1), torch.ones(3, dtype=torch.float64))
    assert not torch.allclose(mppi_weights(1000.0 * r, 1.0), mppi_weights(r, 1.0))  # the raw form is not


def test_normalized_weights_edge_rows() -> None:
    r = torch.tensor([[1.0, float("-inf"), 3.0, float("nan")],  # non-finite: weight 0
                      [2.0, 2.0, 2.0, 2.0],  # all equal: uniform (0 / 0 is never formed)
                      [float("-inf")] * 4,  # none finite: uniform
                      [5.0, float("-inf"), float("-inf"), float("-inf")]])  # one finite: all its weight
    w = normalized_mppi_weights(r, RELATIVE_TEMPERATURE)
    assert torch.isfinite(w).all()
    torch.testing.assert_close(w.sum(dim=1), torch.ones(4))
    assert w[0, 1] == 0 and w[0, 3] == 0 and w[0, 2] > w[0, 0]
    torch.testing.assert_close(w[1], torch.full((4,), 0.25))
    torch.testing.assert_close(w[2], torch.full((4,), 0.25))
    torch.testing.assert_close(w[3], torch.tensor([1.0, 0.0, 0.0, 0.0]))


def test_mppi_relative_temperature_plan_is_invariant_to_the_reward_scale() -> None:
    target = torch.tensor([[[0.3], [-0.6], [0.9], [0.1]]]).expand(2, -1, -1).clone()
    target[1] *= -1
    kw = dict(horizon=4, samples=256, iterations=4, action_low=-1.0, action_high=1.0, seed=3)
    a = plan_once(MPPI(relative_temperature=RELATIVE_TEMPERATURE, **kw), quadratic(target), 2)
    b = plan_once(MPPI(relative_temperature=RELATIVE_TEMPERATURE, **kw), quadratic(target, scale=1000.0), 2)
    torch.testing.assert_close(b.actions, a.actions, rtol=0, atol=1e-4)
    raw_a = plan_once(MPPI(temperature=1.0, **kw), quadratic(target), 2)
    raw_b = plan_once(MPPI(temperature=1.0, **kw), quadratic(target, scale=1000.0), 2)
    assert (raw_b.actions - raw_a.actions).abs().max() > 1e-2  # Williams' λ is in the return's units


def test_default_and_explicit_temperature_keep_williams_weights() -> None:
    """MPPI's default (λ = 1) and ``temperature=λ`` (TD-MPC2's recipe passes 2.0) mean ``softmax(R / λ)``."""
    seen = []
    p = MPPI(horizon=3, samples=64, temperature=2.0, action_low=-1.0, action_high=1.0,
             callback=lambda i, d: seen.append(d))
    assert p.temperature == 2.0 and p.relative_temperature is None
    plan_once(p, quadratic(torch.zeros(2, 3, 1)), 2)
    torch.testing.assert_close(seen[0]["weights"], torch.softmax(seen[0]["returns"] / 2.0, dim=1))
    q = MPPI(horizon=3, action_low=-1.0, action_high=1.0)
    assert q.temperature == 1.0 and q.relative_temperature is None
    r = MPPI(horizon=3, action_low=-1.0, action_high=1.0, relative_temperature=0.2)
    assert r.temperature is None and r.relative_temperature == 0.2


# ----------------------------------------------------------------- the linear-quadratic problem
def lq_closed_loop_ratio(planner, steps: int = 60) -> float:
    """Issue 14's user model through FunctionModel: double integrator (dt 0.1), Q = diag(1, 0.1), R = 0.01,
    x0 = (1, 0); closed-loop cost ÷ the ``steps``-step LQR optimum."""
    dt = 0.1
    lq = LinearQuadratic([[1.0, dt], [0.0, 1.0]], [[0.5 * dt * dt], [dt]], [[1.0, 0.0], [0.0, 0.1]], [[0.01]])
    x0 = torch.tensor([1.0, 0.0], dtype=torch.float64)
    assert lq.optimal_actions(x0, steps).abs().max() < 8.0  # the optimum needs far less than the bounds below
    mpc = MPC(FunctionModel(step=lq.step, reward=lq.reward), planner, discount=1.0)
    x, cost = x0.float(), 0.0
    for _ in range(steps):
        u = mpc.act(x)
        assert u.abs().max() <= planner.action_high.max()
        cost -= float(lq.reward(x.double(), u.double(), None))
        x = lq.step(x, u)
    return cost / -float(lq.optimal_return(x0, steps))


def test_relative_temperature_mppi_plans_the_lq_at_bounds_20() -> None:
    """Bounds ±20, horizon 25, 1000 samples: MPPI with ``relative_temperature=0.1`` is within 2× the LQR optimum
    (1.48 on seed 0); the default (Williams' λ = 1 on returns of ~10³) chases single samples: 8.1×."""
    kw = dict(horizon=25, samples=1000, action_low=-20.0, action_high=20.0, seed=0)
    assert lq_closed_loop_ratio(MPPI(relative_temperature=RELATIVE_TEMPERATURE, **kw)) < 2.0
    assert lq_closed_loop_ratio(MPPI(**kw)) > 4.0


def test_cem_scale_mixture_refines_below_the_bounds_scale() -> None:
    """Bounds ±100 (the optimum needs ≤ 7.6): CEM's first-iteration scale mixture reaches the optimum's
    neighbourhood (1.09× on seed 0), while the default, whose search starts at a quarter of the range, stays at
    ~10×."""
    kw = dict(horizon=25, samples=1000, action_low=-100.0, action_high=100.0, seed=0)
    assert lq_closed_loop_ratio(CEM(scale_mixture=0.1, **kw)) < 1.3
    assert lq_closed_loop_ratio(CEM(**kw)) > 3.0


# ----------------------------------------------------------------------------- Adam in half-ranges
def test_gradient_default_step_scales_with_the_bounds() -> None:
    """With ``relative_lr`` (the default) the ascent on bounds ±b towards ``b · t`` is the ascent on ±1
    towards ``t``, scaled by ``b``; an absolute ``lr`` is not."""
    t = torch.tensor([[[0.8], [-0.4], [0.2]]]).expand(2, -1, -1).clone()
    plans = {}
    for b in (1.0, 50.0):
        for kind, kw in (("relative", {}), ("absolute", dict(lr=0.05))):
            p = GradientPlanner(horizon=3, samples=2, iterations=20, action_low=-b, action_high=b, seed=0, **kw)
            plans[kind, b] = plan_once(p, quadratic(b * t, scale=1.0 / b**2), 2).actions / b
    torch.testing.assert_close(plans["relative", 50.0], plans["relative", 1.0], rtol=0, atol=1e-5)
    assert (plans["absolute", 50.0] - plans["absolute", 1.0]).abs().max() > 0.1
    p = GradientPlanner(horizon=3, action_low=[-1.0, -10.0], action_high=[1.0, 30.0])
    assert p.lr is None and p.relative_lr == RELATIVE_LR
    torch.testing.assert_close(p._unit, torch.tensor([1.0, 20.0]))


def test_gradient_refined_relative_step_and_bounds() -> None:
    inner = CEM(horizon=4, samples=32, iterations=2, elites=4, action_low=-30.0, action_high=30.0)
    p = GradientRefined(inner, steps=5)
    assert p.lr is None and p.relative_lr == RELATIVE_LR
    res = plan_once(p, quadratic(torch.full((2, 4, 1), 12.0)), 2)
    assert (res.actions.abs() <= 30.0).all()
    q = make_planner("cem+gradient", horizon=4, action_low=-1.0, action_high=1.0, refine_lr=0.1)
    assert q.lr == 0.1 and q.relative_lr is None


# --------------------------------------------------------------------------- CEM / iCEM scale mixture
def test_mixture_scales() -> None:
    assert mixture_scales(100, 0.0, 64.0) is None
    f = mixture_scales(100, 0.1, 64.0)
    assert f.shape == (100,) and (f[:90] == 1).all()
    torch.testing.assert_close(f[90:], torch.logspace(0, -torch.log10(torch.tensor(64.0)).item(), 10))


def test_scale_mixture_draws_the_last_candidates_closer_to_the_mean() -> None:
    class Spy:
        def __init__(self, f):
            self.f, self.horizon, self.calls = f, f.horizon, []

        def __call__(self, actions):
            self.calls.append(actions.clone())
            return self.f(actions)

    for cls in (CEM, ICEM):
        spy = Spy(quadratic(torch.zeros(1, 6, 1)))
        p = cls(horizon=6, samples=200, iterations=2, elites=10, action_low=-100.0, action_high=100.0,
                scale_mixture=0.5, scale_range=100.0)
        res = plan_once(p, spy, 1)
        first = spy.calls[0][0, :200, :, 0]  # iCEM appends kept elites (none yet) after its population
        wide, narrow = first[1:100].abs().mean(), first[175:200].abs().mean()
        assert narrow < 0.25 * wide, (cls.__name__, float(wide), float(narrow))
        assert (res.actions.abs() <= 100.0).all()


def test_scale_mixture_off_by_default_keeps_the_search() -> None:
    """The default (no mixture) draws exactly what the planners drew before (the golden files check the
    numbers); an explicit 0 is the default."""
    f = quadratic(torch.zeros(2, 5, 1))
    for cls in (CEM, ICEM):
        kw = dict(horizon=5, samples=64, iterations=3, elites=8, action_low=-2.0, action_high=2.0, seed=4)
        a, b = plan_once(cls(**kw), f, 2), plan_once(cls(scale_mixture=0.0, **kw), f, 2)
        torch.testing.assert_close(a.actions, b.actions, rtol=0, atol=0)


# ------------------------------------------------------------------------------------------- errors
def test_scale_settings_errors() -> None:
    cases = [
        (lambda: MPPI(horizon=3, temperature=1.0, relative_temperature=0.1, action_low=-1, action_high=1), "not both"),
        (lambda: MPPI(horizon=3, relative_temperature=0.0, action_low=-1, action_high=1), "relative_temperature"),
        (lambda: GradientPlanner(horizon=3, lr=0.1, relative_lr=0.1, action_low=-1, action_high=1), "not both"),
        (lambda: GradientPlanner(horizon=3, relative_lr=-1.0, action_low=-1, action_high=1), "relative_lr"),
        (lambda: GradientRefined(CEM(horizon=3, action_low=-1, action_high=1), lr=0.0), "lr"),
        (lambda: CEM(horizon=3, scale_mixture=1.5, action_low=-1, action_high=1), "scale_mixture"),
        (lambda: ICEM(horizon=3, scale_mixture=0.2, scale_range=0.5, action_low=-1, action_high=1), "scale_range"),
    ]
    for build, match in cases:
        with pytest.raises(ValueError, match=match):
            build()
    assert "normalized_mppi_weights" in recede.planners.__all__
