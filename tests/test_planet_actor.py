"""Dreamer's actor on a PlaNet RSSM: λ-returns, learning in imagination with the model frozen, acting in bounds."""

import numpy as np
import pytest
import torch

from recede.algos import PlaNet, planet_preset
from recede.algos.planet import LatentActorCritic, lambda_returns, posterior_starts

torch.set_num_threads(1)


def test_lambda_returns_match_the_recursion_and_its_limits():
    g = torch.Generator().manual_seed(0)
    r, v = torch.randn(4, 3, generator=g), torch.randn(5, 3, generator=g)
    out = lambda_returns(r, v, discount=0.9, lam=0.8)
    want = v[4].clone()
    for t in (3, 2, 1, 0):
        want = r[t] + 0.9 * (0.2 * v[t + 1] + 0.8 * want)
        torch.testing.assert_close(out[t], want)
    # λ = 0: one-step TD targets; λ = 1: the discounted reward sum bootstrapped at the end
    torch.testing.assert_close(lambda_returns(r, v, discount=0.9, lam=0.0), r + 0.9 * v[1:])
    mc = sum(0.9**k * r[k] for k in range(4)) + 0.9**4 * v[4]
    torch.testing.assert_close(lambda_returns(r, v, discount=0.9, lam=1.0)[0], mc)
    with pytest.raises(ValueError, match="H\\+1"):
        lambda_returns(r, v[:4], discount=0.9, lam=0.8)


@pytest.fixture(scope="module")
def agent():
    a = PlaNet(config=planet_preset("pendulum-pixels", "debug", steps=400, final_eval_episodes=0))
    a.learn()
    return a


def test_updates_move_only_actor_and_value_and_actions_stay_in_bounds(agent):
    model = agent.model
    before = {k: v.clone() for k, v in model.state_dict().items()}
    ac = LatentActorCritic(model, agent.low.cpu().numpy(), agent.high.cpu().numpy(), hidden=32, horizon=5, seed=0)
    seq = agent.buffer.sample_sequences(4, 8, rng=np.random.default_rng(0))
    starts = posterior_starts(model, seq.obs, seq.action)
    assert starts.h.shape == (4 * 9, model.config.deter_dim)
    actor0 = [p.clone() for p in ac.actor.parameters()]
    value0 = [p.clone() for p in ac.value.parameters()]
    for _ in range(3):
        info = ac.update(starts)
    assert set(info) >= {"actor_loss", "value_loss", "imagined_return"} and info["actor_grad_norm"] > 0
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items()), "the model must stay frozen"
    assert all(p.requires_grad for p in model.parameters())
    assert any(not torch.equal(a, b) for a, b in zip(actor0, ac.actor.parameters(), strict=True))
    assert any(not torch.equal(a, b) for a, b in zip(value0, ac.value.parameters(), strict=True))
    a = ac.act(starts)
    assert a.shape == (36, model.config.action_dim)
    assert bool((a >= agent.low).all() and (a <= agent.high).all())


def test_the_actor_gradient_goes_through_the_model(agent):
    """With the reward head's gradient the only signal (value zeroed), the actor still gets a gradient: it comes
    from backpropagating imagined rewards through the RSSM's dynamics."""
    ac = LatentActorCritic(agent.model, agent.low.cpu().numpy(), agent.high.cpu().numpy(), hidden=16, horizon=3)
    for p in ac.value.parameters():
        torch.nn.init.zeros_(p)
    seq = agent.buffer.sample_sequences(2, 4, rng=np.random.default_rng(1))
    info = ac.update(posterior_starts(agent.model, seq.obs, seq.action))
    assert info["actor_grad_norm"] > 0


def test_bad_settings_name_themselves(agent):
    with pytest.raises(ValueError, match="horizon"):
        LatentActorCritic(agent.model, [-1.0], [1.0], horizon=0)
    with pytest.raises(ValueError, match="lam"):
        LatentActorCritic(agent.model, [-1.0], [1.0], lam=1.5)
    with pytest.raises(ValueError, match="action_low/action_high"):
        LatentActorCritic(agent.model, [-1.0, -1.0], [1.0, 1.0])
