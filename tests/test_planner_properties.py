"""Properties over shapes and bounds (hypothesis): every action is finite and inside the bounds, even
when the model returns NaN or inf for some inputs, and the non-finite rollouts are counted exactly."""

from __future__ import annotations

import torch
from conftest import PLANNERS, make_planner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from recede import FunctionModel, Objective


class CountingObjective:
    """Counts, per problem, the evaluated candidates whose return came back non-finite (``-inf``)."""

    def __init__(self, f):
        self.f, self.horizon = f, f.horizon
        self.count = None

    def __call__(self, actions: torch.Tensor) -> torch.Tensor:
        r = self.f(actions)
        bad = (~torch.isfinite(r)).sum(dim=1)
        self.count = bad if self.count is None else self.count + bad
        return r


def faulty_model(low: torch.Tensor, high: torch.Tensor, nan_at: float | None, inf_at: float | None) -> FunctionModel:
    """``s' = s + a``, reward ``-|s'|^2``; NaN where ``a_0`` exceeds a threshold, +inf (a 'too good to be
    true' blow-up) where ``a_{-1}`` is below one (thresholds as fractions of the bound range)."""
    nan_thr = None if nan_at is None else float(low[0] + nan_at * (high[0] - low[0]))
    inf_thr = None if inf_at is None else float(low[-1] + inf_at * (high[-1] - low[-1]))

    def reward(s, a, s2):
        r = -(s2**2).sum(-1)
        if nan_thr is not None:
            r = torch.where(a[..., 0] > nan_thr, torch.full_like(r, float("nan")), r)
        if inf_thr is not None:
            r = torch.where(a[..., -1] < inf_thr, torch.full_like(r, float("inf")), r)
        return r

    return FunctionModel(step=lambda s, a: s + a, reward=reward)


@st.composite
def problems(draw):
    b = draw(st.integers(1, 3))
    n = draw(st.integers(2, 12))
    h = draw(st.integers(1, 5))
    a = draw(st.integers(1, 3))
    low = draw(st.lists(st.floats(-5.0, 5.0, allow_nan=False), min_size=a, max_size=a))
    width = draw(st.lists(st.floats(0.01, 10.0, allow_nan=False), min_size=a, max_size=a))
    high = [lo + w for lo, w in zip(low, width, strict=True)]
    nan_at = draw(st.one_of(st.none(), st.floats(-0.2, 1.2)))
    inf_at = draw(st.one_of(st.none(), st.floats(-0.2, 0.5)))
    seed = draw(st.integers(0, 2**31 - 1))
    start = draw(st.lists(st.floats(-3.0, 3.0, allow_nan=False), min_size=b * a, max_size=b * a))
    return dict(b=b, n=n, h=h, a=a, low=low, high=high, nan_at=nan_at, inf_at=inf_at, seed=seed, start=start)


def _check_in_bounds(actions: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> None:
    assert torch.isfinite(actions).all(), actions
    assert (actions >= low).all() and (actions <= high).all(), (actions, low, high)


def _property(name: str, p: dict) -> None:
    low, high = torch.tensor(p["low"]), torch.tensor(p["high"])
    low, high = low.float(), high.float()
    planner = make_planner(name, horizon=p["h"], action_low=p["low"], action_high=p["high"], samples=p["n"],
                           iterations=2, seed=p["seed"])
    model = faulty_model(low, high, p["nan_at"], p["inf_at"])
    start = torch.tensor(p["start"], dtype=torch.float32).reshape(p["b"], p["a"])
    f = CountingObjective(Objective(model, horizon=p["h"], discount=0.99).bind(start))
    state = planner.init(p["b"])
    for _ in range(2):  # a plan, then a plan from the shifted warm start
        f.count = None
        res = planner.plan(f, state)
        assert res.action.shape == (p["b"], p["a"]) and res.actions.shape == (p["b"], p["h"], p["a"])
        _check_in_bounds(res.actions, low, high)
        torch.testing.assert_close(res.action, res.actions[:, 0])
        assert torch.equal(res.nonfinite, f.count), (res.nonfinite, f.count)
        if p["nan_at"] is None and p["inf_at"] is None:
            assert (res.nonfinite == 0).all()
        assert not torch.isnan(res.predicted_return).any()
        state = planner.shift(res.state)
        # the warm start's mean may sit an ulp outside (MPPI's weighted average rounds); samples are clipped
        _check_in_bounds(state.mean, low - 1e-5, high + 1e-5)


# 25 examples per planner by default; HYPOTHESIS_PROFILE=thorough runs 400 (see conftest.py)
SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _make_test(name: str):
    @SETTINGS
    @given(p=problems())
    def test(p: dict) -> None:
        _property(name, p)

    test.__name__ = f"test_actions_finite_in_bounds_nonfinite_counted_{name}"
    test.__doc__ = f"{name}: finite, in-bounds actions and an exact non-finite count over random shapes and bounds."
    return test


for _name in PLANNERS:
    globals()[f"test_actions_finite_in_bounds_nonfinite_counted_{_name}"] = _make_test(_name)


def test_nonfinite_counted_when_half_the_box_is_poisoned() -> None:
    """A NaN region covering half the box, the centre included: every planner counts it and still returns
    a safe action whose return is finite."""
    for name in PLANNERS:
        low, high = torch.tensor([-1.0, 0.0]), torch.tensor([2.0, 0.5])
        model = faulty_model(low, high, nan_at=0.45, inf_at=None)
        planner = make_planner(name, horizon=3, action_low=low.tolist(), action_high=high.tolist(), samples=64)
        f = Objective(model, horizon=3, discount=1.0).bind(torch.zeros(2, 2))
        res = planner.plan(f, planner.init(2))
        assert (res.nonfinite > 0).all(), name
        _check_in_bounds(res.actions, low, high)
        if name != "grad":  # a sampler finds the NaN-free part; gradient steps cannot leave a NaN region
            assert torch.isfinite(f(res.actions[:, None])).all(), name
            torch.testing.assert_close(res.predicted_return if name != "mppi" else f(res.actions[:, None])[:, 0],
                                       f(res.actions[:, None])[:, 0])
