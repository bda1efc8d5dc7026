"""The probabilistic ensemble: it learns, its members disagree off the data, propagation behaves,
and the uncertainty penalty keeps the planner where the model is good."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from recede.control import MPC
from recede.models import EnsembleModel, PendulumModel, known_reward
from recede.planners import CEM


def _pendulum_data(n: int, seed: int):
    g = torch.Generator().manual_seed(seed)
    oracle = PendulumModel()
    state = torch.stack([torch.rand(n, generator=g) * 2 * math.pi - math.pi, torch.rand(n, generator=g) * 12 - 6], -1)
    action = torch.rand(n, 1, generator=g) * 4 - 2
    return oracle.observation(state), action, oracle.observation(oracle.step(state, action))


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    """Small models train fastest, and most predictably on a shared machine, on one thread."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def pendulum_model(one_thread):
    torch.manual_seed(0)
    obs, act, nxt = _pendulum_data(1000, seed=0)
    kr = known_reward("Pendulum-v1")
    model = EnsembleModel(3, 1, members=5, elites=4, hidden=48, layers=2, reward_fn=kr, seed=0)
    report = model.fit(obs, act, nxt, max_epochs=20, batch_size=100, patience=20, seed=0)
    return model, report


def test_nll_falls_and_heldout_error_beats_a_constant_predictor(pendulum_model):
    model, report = pendulum_model
    assert report.train_loss[-1] < report.train_loss[0] - 1.0
    assert report.holdout_mse[-1] < report.holdout_mse[0]
    obs, act, nxt = _pendulum_data(500, seed=1)  # fresh held-out data from the same distribution
    mean, var = model.predict(obs, act)
    model_mse = ((mean - nxt) ** 2).mean()
    train_obs, _, train_nxt = _pendulum_data(1000, seed=0)
    constant = obs + (train_nxt - train_obs).mean(0)  # the best constant change of state
    constant_mse = ((constant - nxt) ** 2).mean()
    assert model_mse < 0.1 * constant_mse
    assert (var > 0).all() and len(report.elites) == 4 and len(set(report.elites)) == 4


def test_members_disagree_more_far_from_the_data(pendulum_model):
    model, _ = pendulum_model
    obs, act, _ = _pendulum_data(200, seed=2)
    near = model.uncertainty(obs, act)
    far_obs = obs * torch.tensor([1.0, 1.0, 0.0]) + torch.tensor([0.0, 0.0, 40.0])  # 40 rad/s: never seen
    far = model.uncertainty(far_obs, act * 5)
    assert near.shape == (200,) and (near > 0).all()
    assert far.mean() > 10 * near.mean()
    assert (far > 0).all()


def _quiet(model: EnsembleModel) -> EnsembleModel:
    """Switch the aleatoric noise off (tiny log-variance), so member identity shows in the outputs."""
    with torch.no_grad():
        model.max_logvar.fill_(-40.0)
        model.min_logvar.fill_(-41.0)
    return model


def _member_means(model: EnsembleModel, s: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """Each elite's mean next state, ``[K, ..., S]``, computed member by member (the reference)."""
    x = model._inputs(s, a)
    out = []
    for e in model.elite_idx.tolist():
        mean, _ = model._net(x.reshape(1, -1, model.in_dim), torch.tensor([e]))
        out.append(s + (mean[0] * model.out_std + model.out_mean).reshape(*x.shape[:-1], -1)[..., : model.obs_dim])
    return torch.stack(out)


@pytest.mark.parametrize("particles", [6, 7])
def test_ts_inf_keeps_member_p_mod_k(particles):
    model = _quiet(EnsembleModel(3, 1, members=5, elites=3, hidden=16, layers=2, propagation="ts_inf",
                                 reward_fn=known_reward("Pendulum-v1"), seed=1))
    model.elite_idx.copy_(torch.tensor([4, 0, 2]))
    s = torch.randn(2, 4, 1, 3).expand(2, 4, particles, 3)
    a = torch.randn(2, 4, 1, 1).expand(2, 4, particles, 1)
    out = model.step(s, a)
    assert out.shape == (2, 4, particles, 3)
    ref = _member_means(model, s, a)  # [K, 2, 4, P, 3]
    for p in range(particles):
        torch.testing.assert_close(out[:, :, p], ref[p % 3][:, :, p], atol=1e-4, rtol=1e-4)


def test_ts1_draws_a_fresh_member_per_row_and_step():
    model = _quiet(EnsembleModel(3, 1, members=4, elites=4, hidden=16, layers=2, propagation="ts1",
                                 reward_fn=known_reward("Pendulum-v1"), seed=2))
    s = torch.randn(1, 1, 1, 3).expand(1, 50, 8, 3)
    a = torch.zeros(1, 50, 8, 1)
    ref = _member_means(model, s[:, :1, :1], a[:, :1, :1])[:, 0, 0, 0]  # [K, 3]: one input, K answers
    picks = []
    for _ in range(3):
        out = model.step(s, a)
        assert out.shape == (1, 50, 8, 3)
        d = (out.reshape(-1, 1, 3) - ref[None]).abs().amax(-1)  # [rows, K]
        assert (d.min(-1).values < 1e-4).all()  # every row is exactly one member's prediction
        picks.append(d.argmin(-1))
    counts = torch.bincount(picks[0], minlength=4)
    assert (counts == 100).all()  # a balanced assignment over members
    assert (picks[0] != picks[1]).float().mean() > 0.5  # and a fresh one at the next step


def test_expectation_is_the_mean_of_member_means_and_deterministic():
    model = EnsembleModel(3, 1, members=4, elites=3, hidden=16, layers=2, propagation="expectation",
                          reward_fn=known_reward("Pendulum-v1"), seed=3)
    s, a = torch.randn(2, 5, 3, 3), torch.randn(2, 5, 3, 1)
    out = model.step(s, a)
    torch.testing.assert_close(out, _member_means(model, s, a).mean(0), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out, model.step(s, a))


def test_sampling_spread_matches_the_predicted_variance():
    model = EnsembleModel(1, 1, members=2, elites=1, hidden=8, layers=1, propagation="ts_inf",
                          reward_fn=lambda s, a, n: n[..., 0], seed=4)
    with torch.no_grad():
        model.weights[-1].zero_()
        model.biases[-1].zero_()
        model.biases[-1][:, :, 1] = math.log(0.25)  # log-variance -> std 0.5 (well inside the soft bounds)
    s = torch.zeros(20000, 1)
    with torch.no_grad():
        out = model.step(s, torch.zeros(20000, 1))
        std = torch.exp(0.5 * model._bound(torch.tensor(math.log(0.25)))).item()  # the soft bounds bend it a bit
    assert 0.4 < std < 0.5
    assert abs(out.mean().item()) < 0.02 and abs(out.std().item() - std) < 0.02
    model.reseed(9)
    first = model.step(s[:10], torch.zeros(10, 1))
    model.reseed(9)
    torch.testing.assert_close(first, model.step(s[:10], torch.zeros(10, 1)))  # same seed, same sample


def test_learned_reward_head_fits_and_is_read_after_step():
    g = torch.Generator().manual_seed(0)
    s = torch.rand(800, 2, generator=g) * 2 - 1
    a = torch.rand(800, 1, generator=g) * 2 - 1
    nxt = s + 0.1 * a
    r = -(nxt**2).sum(-1)
    model = EnsembleModel(2, 1, members=3, elites=3, hidden=32, layers=2, learned_reward=True, seed=0)
    rep = model.fit(s, a, nxt, r, max_epochs=60, batch_size=64, patience=60, lr=3e-3)
    assert rep.train_loss[-1] < rep.train_loss[0]
    with torch.no_grad():
        ns = model.step(s[:100], a[:100])
        pred = model.reward(s[:100], a[:100], ns)
    assert pred.shape == (100,)
    assert ((pred - r[:100]) ** 2).mean() < 0.1 * r.var()
    with pytest.raises(ValueError, match="reward"):
        model.fit(s, a, nxt)


def test_shape_errors_are_clear():
    model = EnsembleModel(3, 1, members=2, elites=2, hidden=8, layers=1, reward_fn=known_reward("Pendulum-v1"))
    with pytest.raises(ValueError, match=r"state must have shape \[\.\.\., 3\]"):
        model.step(torch.zeros(4, 2), torch.zeros(4, 1))
    with pytest.raises(ValueError, match="propagation"):
        EnsembleModel(3, 1, propagation="ts2", reward_fn=known_reward("Pendulum-v1"))
    with pytest.raises(ValueError, match="reward"):
        EnsembleModel(3, 1)


# ---------------------------------------------------------------------------------------------------------
# The uncertainty penalty: a learned reward that extrapolates upwards off the data (a flaw: in the real
# system, leaving |s| <= 1 is a cliff the data never showed) tempts the planner away; the penalty on member
# disagreement keeps it where the model was trained.
def _flawed_model() -> EnsembleModel:
    g = torch.Generator().manual_seed(0)
    s = torch.rand(1000, 1, generator=g) * 2 - 1
    a = torch.rand(1000, 1, generator=g) * 2 - 1
    nxt = s + 0.3 * a
    model = EnsembleModel(1, 1, members=5, elites=5, hidden=32, layers=2, learned_reward=True,
                          propagation="expectation", seed=0)
    model.fit(s, a, nxt, nxt[:, 0], max_epochs=40, batch_size=100, patience=40, seed=0)  # reward = s'
    return model


def _true_rollout(model: EnsembleModel, penalty: float, steps: int = 15) -> np.ndarray:
    planner = CEM(horizon=8, samples=200, iterations=4, elites=20, action_low=-1.0, action_high=1.0, seed=0)
    mpc = MPC(model, planner, discount=1.0, uncertainty_penalty=penalty)
    s = np.zeros(1, np.float32)
    visited = []
    for _ in range(steps):
        s = s + 0.3 * mpc.act(s)  # the true dynamics
        visited.append(float(s[0]))
    return np.asarray(visited)


def test_uncertainty_penalty_keeps_the_planner_in_well_modelled_states():
    model = _flawed_model()
    with torch.no_grad():
        far = model.reward(torch.full((1, 1), 3.0), torch.zeros(1, 1), torch.full((1, 1), 3.0))
    assert far.item() > 1.5  # the flaw: the learned reward promises more the further one goes
    greedy = _true_rollout(model, penalty=0.0)
    careful = _true_rollout(model, penalty=1000.0)  # disagreement is ~1e-4 on the data, ~5e-2 at |s| = 3
    assert np.abs(greedy).max() > 3.0  # without the penalty it leaves the data (|s| <= 1) far behind
    assert np.abs(careful).max() < 1.6  # with it, it stays by the data's edge
    assert careful[-5:].mean() > 0.5  # and still goes where the (trusted) reward is high

    def true_return(path: np.ndarray) -> float:  # the real system: reward s, but a cliff beyond |s| = 1.6
        return float(np.where(np.abs(path) <= 1.6, path, -10.0).sum())

    assert true_return(careful) > true_return(greedy) + 20


@pytest.mark.parametrize("members", [2, 7])
def test_all_members_run_in_one_batched_call_per_layer(members):
    from torch.overrides import TorchFunctionMode

    class Count(TorchFunctionMode):
        def __init__(self):
            super().__init__()
            self.matmuls = 0

        def __torch_function__(self, func, types, args=(), kwargs=None):
            if func in (torch.bmm, torch.baddbmm, torch.matmul, torch.mm, torch.addmm, torch.Tensor.__matmul__):
                self.matmuls += 1
            return func(*args, **(kwargs or {}))

    for propagation in ("ts_inf", "ts1", "expectation"):
        model = EnsembleModel(3, 1, members=members, elites=members, hidden=8, layers=3, propagation=propagation,
                              reward_fn=known_reward("Pendulum-v1"))
        with Count() as count, torch.no_grad():
            model.step(torch.zeros(2, 4, members, 3), torch.zeros(2, 4, members, 1))
        assert count.matmuls == 4  # layers + 1, whatever the number of members


@pytest.mark.parametrize("propagation", ["ts_inf", "ts1", "expectation"])
def test_batch_rows_are_independent(propagation):
    model = EnsembleModel(3, 1, members=3, elites=3, hidden=8, layers=2, propagation=propagation,
                          reward_fn=known_reward("Pendulum-v1"), seed=5)
    s, a = torch.randn(2, 4, 3, 3), torch.randn(2, 4, 3, 1)
    with torch.no_grad():
        model.reseed(1)
        first = model.step(s, a)
        s2 = s.clone()
        s2[1] += 10.0  # change only problem 1
        model.reseed(1)
        second = model.step(s2, a)
    torch.testing.assert_close(first[0], second[0])
    assert not torch.allclose(first[1], second[1])
