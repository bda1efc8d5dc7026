"""PlaNet's RSSM: shapes, the KL and free nats, gradients through the prior, row independence, determinism,
learning on a synthetic pixel task, and planning through it with MPC + CEM."""

from __future__ import annotations

import pytest
import torch

import recede
from recede._tree import tree_map
from recede.models import (
    RSSM,
    RSSM_SIZES,
    RSSMConfig,
    RSSMState,
    gaussian_kl,
    postprocess,
    preprocess,
    rssm_optimizer,
)
from recede.models._conv import ConvDecoder, ConvEncoder

pytestmark = pytest.mark.usefixtures("one_torch_thread")

A = 2


def debug_model(**kw) -> RSSM:
    return RSSM(RSSMConfig(action_dim=A, **RSSM_SIZES["debug"]), **kw)


def frames(*lead: int, size: int = 16, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (*lead, 3, size, size), generator=g, dtype=torch.uint8)


def mean_of(state: RSSMState) -> RSSMState:
    """The state with ``z`` replaced by its distribution's mean."""
    return state._replace(z=state.mean)


# ---------------------------------------------------------------------------------------- config and pixels
def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="action_dim"):
        RSSMConfig(action_dim=0)
    with pytest.raises(ValueError, match="image_size"):
        RSSMConfig(action_dim=1, image_size=48)
    with pytest.raises(ValueError, match="min_std"):
        RSSMConfig(action_dim=1, min_std=0.0)
    with pytest.raises(ValueError, match="bits"):
        RSSMConfig(action_dim=1, bits=9)
    c = RSSMConfig(action_dim=3)
    assert (c.deter_dim, c.stoch_dim, c.hidden_dim, c.min_std, c.image_size, c.depth) == (200, 30, 200, 0.1, 64, 32)
    assert c.replace(stoch_dim=4).stoch_dim == 4 and c.to_dict()["action_dim"] == 3


@pytest.mark.parametrize("size, depth, embed", [(64, 32, 1024), (32, 16, 256), (16, 8, 64)])
def test_conv_pairs(size, depth, embed):
    enc, dec = ConvEncoder(size, depth), ConvDecoder(7, size, depth)
    assert enc.out_dim == embed
    assert enc(torch.zeros(2, 3, size, size)).shape == (2, embed)
    assert dec(torch.zeros(2, 7)).shape == (2, 3, size, size)


def test_preprocess_quantises_and_centres():
    x = torch.arange(256, dtype=torch.uint8)
    y = preprocess(x, 5)
    assert y.dtype == torch.float32 and y.min() > -0.5 and y.max() < 0.5
    assert torch.unique(y).numel() == 32  # 5 bits
    noisy = preprocess(x, 5, noise=True, generator=torch.Generator().manual_seed(0))
    level = torch.div(x, 8, rounding_mode="floor").float()
    assert ((noisy + 0.5) * 32 >= level).all() and ((noisy + 0.5) * 32 < level + 1).all()  # within its level
    assert torch.equal(postprocess(y, 5) // 8, x // 8)  # round trip keeps the 5 bits
    with pytest.raises(TypeError, match="uint8"):
        preprocess(x.float())


# ---------------------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("lead", [(3,), (2, 4, 3)])
def test_shapes_of_every_output(lead):
    m = debug_model()
    c = m.config
    s = m.encode(frames(*lead))
    assert isinstance(s, RSSMState)
    assert [tuple(x.shape) for x in s] == [(*lead, c.deter_dim)] + [(*lead, c.stoch_dim)] * 3
    a = torch.zeros(*lead, A)
    s2 = m.observe(s, a, frames(*lead, seed=1))
    assert [x.shape for x in s2] == [x.shape for x in s]
    nxt = m.step(s2, a)
    assert [x.shape for x in nxt] == [x.shape for x in s]
    assert m.reward(s2, a, nxt).shape == lead
    assert m.decode(nxt).shape == (*lead, 3, 16, 16)
    assert (s.std >= c.min_std).all() and (nxt.std >= c.min_std).all()


def test_planner_leading_dims_from_expanded_state():
    """The objective expands a ``[B]`` state to ``[B, N, P]`` views; step and reward take them as they are."""
    m = debug_model()
    s = m.encode(frames(2))
    big = tree_map(lambda x: x[:, None, None].expand(2, 5, 3, x.shape[-1]), s)
    a = torch.rand(2, 5, 3, A) * 2 - 1
    nxt = m.step(big, a)
    assert nxt.h.shape == (2, 5, 3, m.config.deter_dim) and m.reward(big, a, nxt).shape == (2, 5, 3)


def test_sequence_and_loss_shapes():
    m = debug_model()
    b, t = 2, 5
    post, prior = m.observe_sequence(frames(b, t), torch.zeros(b, t, A))
    for st in (post, prior):
        assert st.h.shape == (b, t, m.config.deter_dim) and st.z.shape == (b, t, m.config.stoch_dim)
    assert torch.equal(post.h, prior.h)  # both read the same deterministic state
    loss = m.loss(frames(b, t + 1), torch.zeros(b, t, A), torch.zeros(b, t))
    for term in (loss.total, loss.image, loss.reward, loss.kl, loss.kl_raw):
        assert term.shape == () and torch.isfinite(term)
    assert loss.kl >= 3.0 and loss.posterior.h.shape == (b, t + 1, m.config.deter_dim)
    over = m.loss(frames(b, t + 1), torch.zeros(b, t, A), torch.zeros(b, t), overshooting=3)
    assert torch.isfinite(over.total) and over.kl >= 3.0


def test_encode_and_observe_match_observe_sequence():
    """encode is the first filter step from the initial state with a zero action; observe the next one."""
    m = debug_model(sample_posterior=False)
    o, a = frames(2, 2), torch.rand(2, 2, A)
    a[:, 0] = 0
    post, _ = m.observe_sequence(o, a)
    torch.testing.assert_close(m.encode(o[:, 0]).mean, post.mean[:, 0])
    s1 = m.observe(tree_map(lambda x: x[:, 0], post), a[:, 1], o[:, 1])  # from the sequence's sampled z
    torch.testing.assert_close(s1.h, post.h[:, 1])
    torch.testing.assert_close(s1.mean, post.mean[:, 1])


def test_errors_name_the_argument():
    m = debug_model()
    with pytest.raises(ValueError, match="obs"):
        m.encode(frames(2, size=32))
    s = m.encode(frames(2))
    with pytest.raises(ValueError, match="action"):
        m.step(s, torch.zeros(2, A + 1))
    with pytest.raises(ValueError, match="action"):
        m.observe(s, torch.zeros(3, A), frames(2))
    with pytest.raises(ValueError, match="actions"):
        m.observe_sequence(frames(2, 3), torch.zeros(2, 3))
    with pytest.raises(ValueError, match="rewards"):
        m.loss(frames(2, 4), torch.zeros(2, 3, A), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="free_nats"):
        m.loss(frames(2, 4), torch.zeros(2, 3, A), torch.zeros(2, 3), free_nats=-1.0)


# ---------------------------------------------------------------------------------------- the KL
def test_kl_of_identical_distributions_is_zero_and_free_nats_clamp_it():
    g = torch.Generator().manual_seed(0)
    mean, std = torch.randn(4, 6, generator=g), torch.rand(4, 6, generator=g) + 0.1
    assert torch.allclose(gaussian_kl(mean, std, mean, std), torch.zeros(4), atol=1e-6)
    mean_p, std_p = torch.randn(4, 6, generator=g), torch.rand(4, 6, generator=g) + 0.1
    ref = torch.distributions.kl_divergence(torch.distributions.Normal(mean, std),
                                            torch.distributions.Normal(mean_p, std_p)).sum(-1)
    torch.testing.assert_close(gaussian_kl(mean, std, mean_p, std_p), ref)


def test_free_nats_clamp_the_model_kl_and_stop_its_gradient():
    m = debug_model()
    o, a, r = frames(2, 4), torch.zeros(2, 3, A), torch.zeros(2, 3)
    loss = m.loss(o, a, r, free_nats=1e4)
    assert loss.kl.item() == pytest.approx(1e4) and loss.kl_raw < 1e4
    m.zero_grad()
    loss.kl.backward()
    assert all(p.grad is None or not p.grad.any() for p in m.parameters())
    unclamped = m.loss(o, a, r, free_nats=0.0)
    assert unclamped.kl.item() == pytest.approx(unclamped.kl_raw.item(), rel=1e-5)


def test_overshooting_averages_the_multi_step_kls():
    """With the noise switched off, overshooting to D = 2 is the mean of the one-step KL and the KL of the
    posterior at t + 2 against the two-step prior from the posterior at t (computed here with ``step``)."""
    m = debug_model(sample_prior=False)
    m._draw = lambda mean, std, sample, generator: mean  # every draw takes the mean
    b, t = 2, 4
    obs, a, r = frames(b, t + 1), torch.rand(b, t, A) * 2 - 1, torch.zeros(b, t)
    one = m.loss(obs, a, r, free_nats=0.0, noise=False)
    two = m.loss(obs, a, r, free_nats=0.0, noise=False, overshooting=2)
    post = one.posterior
    padded = torch.cat([torch.zeros(b, 1, A), a], dim=1)
    start = tree_map(lambda x: x[:, :-2], post)
    pred = m.step(m.step(start, padded[:, 1:-1]), padded[:, 2:])
    kl2 = gaussian_kl(post.mean[:, 2:], post.std[:, 2:], pred.mean, pred.std).mean()
    torch.testing.assert_close(two.kl, 0.5 * (one.kl + kl2))
    torch.testing.assert_close(two.image, one.image)


# ---------------------------------------------------------------------------------------- the prior
@pytest.mark.parametrize("sample_prior", [True, False])
def test_gradients_flow_from_reward_through_step_to_the_action(sample_prior):
    m = debug_model(sample_prior=sample_prior)
    s = m.encode(frames(3))
    actions = torch.zeros(3, 4, A, requires_grad=True)
    total = 0.0
    for t in range(4):
        nxt = m.step(s, actions[:, t])
        total = total + m.reward(s, actions[:, t], nxt).sum()
        s = nxt
    total.backward()
    assert torch.isfinite(actions.grad).all() and (actions.grad[:, 0].abs() > 0).all()


def test_mean_prior_is_deterministic_and_sampled_prior_follows_the_seed():
    m = debug_model(sample_prior=False)
    s, a = m.encode(frames(3)), torch.rand(3, A)
    one, two = m.step(s, a), m.step(s, a)
    assert all(torch.equal(x, y) for x, y in zip(one, two, strict=True))
    assert torch.equal(one.z, one.mean)
    m.sample_prior = True
    m.reseed(7)
    first = m.step(s, a).z
    second = m.step(s, a).z
    m.reseed(7)
    assert torch.equal(m.step(s, a).z, first) and not torch.equal(first, second)
    g = torch.Generator().manual_seed(3)
    assert torch.equal(m.step(s, a, generator=g).z, m.step(s, a, generator=torch.Generator().manual_seed(3)).z)


def test_batch_rows_are_independent():
    m = debug_model(sample_prior=False, sample_posterior=False)
    o0, o1 = frames(2, seed=0), frames(2, seed=0)
    o1[1] = frames(1, seed=5)[0]
    a0 = torch.rand(2, A)
    a1 = a0.clone()
    a1[1] = -a0[1]
    outs = []
    for o, a in ((o0, a0), (o1, a1)):
        s = m.observe(m.encode(o), a, o)
        nxt = m.step(s, a)
        outs.append((s.mean, nxt.h, nxt.mean, m.reward(s, a, nxt), m.decode(nxt)))
    for x, y in zip(*outs, strict=True):
        torch.testing.assert_close(x[0], y[0], rtol=0, atol=1e-6)
        assert not torch.allclose(x[1], y[1])


def test_bfloat16_autocast_rollout_is_finite():
    m = debug_model()
    objective = recede.Objective(m, horizon=3, precision="bfloat16")
    with torch.no_grad():
        returns = objective.bind(m.encode(frames(2)))(torch.rand(2, 6, 3, A) * 2 - 1)
    assert returns.shape == (2, 6) and returns.dtype == torch.float32 and torch.isfinite(returns).all()


# ---------------------------------------------------------------------------------------- learning
def square_task(g: torch.Generator, b: int, t: int, size: int = 16, side: int = 6):
    """A white square on black that moves by ``2·action`` pixels per step (clipped to the frame).

    Returns the replay layout: frames ``uint8 [b, t+1, 3, size, size]``, actions ``[b, t, 2]`` in [-1, 1] and
    rewards ``[b, t]`` (the square's horizontal position after the action, scaled to [-1, 1]).
    """
    lim = size - side
    p = torch.rand(b, 2, generator=g) * lim
    actions = torch.rand(b, t, 2, generator=g) * 2 - 1
    ps = [p]
    for i in range(t):
        p = (p + 2 * actions[:, i]).clamp(0, lim)
        ps.append(p)
    pos = torch.stack(ps, 1).round().long()  # [b, t+1, (x, y)]
    grid = torch.arange(size)
    in_x = (grid >= pos[..., :1]) & (grid < pos[..., :1] + side)
    in_y = (grid >= pos[..., 1:]) & (grid < pos[..., 1:] + side)
    mask = (in_y[..., :, None] & in_x[..., None, :])[:, :, None].expand(b, t + 1, 3, size, size)
    obs = torch.zeros(b, t + 1, 3, size, size, dtype=torch.uint8).masked_fill(mask, 255)
    return obs, actions, (pos[:, 1:, 0].float() - lim / 2) / (lim / 2)


@pytest.fixture(scope="module")
def trained(one_torch_thread):
    """A debug-sized RSSM after 300 updates on the moving square (about 12 s on one core)."""
    m = debug_model(seed=0)
    opt = rssm_optimizer(m, lr=3e-3)
    g = torch.Generator().manual_seed(0)
    losses = []
    for _ in range(300):
        obs, actions, rewards = square_task(g, 16, 6)
        loss = m.loss(obs, actions, rewards, generator=g)
        opt.zero_grad()
        loss.total.backward()
        torch.nn.utils.clip_grad_norm_(m.parameters(), 1000.0)
        opt.step()
        losses.append(loss.total.item())
    return m, losses


def test_trained_loss_fell(trained):
    _, losses = trained
    first, last = sum(losses[:20]) / 20, sum(losses[-20:]) / 20
    assert last < first - 30, (first, last)


def test_trained_posterior_predicts_the_frame_better_than_the_prior(trained):
    """The posterior that has seen frame t reconstructs it better than the prior predicted it from t − 1,
    and both beat the frames' mean (the model learnt the square, not only the background)."""
    m, _ = trained
    obs, actions, _ = square_task(torch.Generator().manual_seed(123), 32, 6)
    x = preprocess(obs, 5)
    padded = torch.cat([torch.zeros(32, 1, A), actions], dim=1)
    with torch.no_grad():
        post, prior = m.observe_sequence(x, padded)
        err_post = (m.decode(mean_of(post)) - x)[:, 1:].pow(2).mean()
        err_prior = (m.decode(mean_of(prior)) - x)[:, 1:].pow(2).mean()
    err_mean = (x - x.mean()).pow(2).mean()
    assert err_post < 0.9 * err_prior, (err_post, err_prior)
    assert err_prior < 0.5 * err_mean, (err_prior, err_mean)


# ---------------------------------------------------------------------------------------- planning through it
def test_mpc_cem_plans_through_an_untrained_rssm():
    m = debug_model()
    planner = recede.CEM(horizon=5, samples=50, iterations=2, action_low=-1, action_high=1, action_dim=A)
    mpc = recede.MPC(m, planner, obs_ndim=3)
    for seed in range(2):  # the second call takes the posterior update (observe)
        action = mpc.act(frames(seed=seed))
        assert action.shape == (A,) and torch.isfinite(action).all() and action.abs().max() <= 1


def test_gradient_planner_plans_through_the_rssm():
    m = debug_model()
    planner = recede.GradientPlanner(horizon=3, samples=2, iterations=3, action_low=-1, action_high=1,
                                     action_dim=A)
    result = recede.MPC(m, planner, obs_ndim=3).plan(frames(2))
    assert result.action.shape == (2, A) and torch.isfinite(result.predicted_return).all()
