"""MuZero: value transform and supports, n-step targets, replay unrolls, learning, checkpoints, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from recede.algos import MuZero, muzero_loss, muzero_preset, n_step_targets, play_vs_minimax
from recede.algos.muzero import MuZeroReplay
from recede.cli import cli
from recede.models import MuZeroNet, MuZeroNetConfig, h_inverse, h_transform, scalar_to_support, support_to_scalar

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _last_json(output: str) -> dict:
    return json.loads([ln for ln in output.strip().splitlines() if ln.startswith("{")][-1])


# ------------------------------------------------------------------------------------ transforms
def test_h_round_trip():
    x = torch.cat([torch.linspace(-1000, 1000, 2001, dtype=torch.float64), torch.tensor([0.0, 1e-4, -1e-4],
                                                                                        dtype=torch.float64)])
    assert torch.allclose(h_inverse(h_transform(x)), x, atol=1e-6, rtol=1e-9)
    y = torch.linspace(-20, 20, 401, dtype=torch.float64)
    assert torch.allclose(h_transform(h_inverse(y)), y, atol=1e-9)
    assert h_transform(torch.tensor(0.0)) == 0 and h_transform(torch.tensor(3.0)) > 0


@pytest.mark.parametrize("S", [1, 3, 10])
def test_two_hot_round_trip(S):
    x = h_inverse(torch.linspace(-S, S, 97, dtype=torch.float64))
    p = scalar_to_support(x, S)
    assert p.shape == (97, 2 * S + 1)
    assert torch.allclose(p.sum(-1), torch.ones(97, dtype=torch.float64))
    assert (p >= 0).all() and ((p > 0).sum(-1) <= 2).all()
    assert torch.allclose(support_to_scalar(torch.log(p.clamp_min(1e-30)), S), x, atol=1e-6)
    # outside the support the target clips to the edge
    edge = scalar_to_support(torch.tensor([1e9, -1e9], dtype=torch.float64), S)
    assert edge[0, -1] == 1 and edge[1, 0] == 1


# ------------------------------------------------------------------------------------ targets
def test_n_step_targets_single_player():
    r = np.array([1.0, 2.0, 3.0])
    v = np.array([10.0, 20.0, 30.0, 40.0])
    g = 0.5
    z = n_step_targets(r, v, terminated=False, discount=g, td_steps=2)
    exp = [1 + g * 2 + g * g * 30, 2 + g * 3 + g * g * 40, 3 + g * 40, 40]
    assert np.allclose(z, exp)
    zt = n_step_targets(r, v, terminated=True, discount=g, td_steps=2)
    assert np.allclose(zt, [1 + g * 2 + g * g * 30, 2 + g * 3, 3, 0])  # nothing after the terminal
    big = n_step_targets(r, v, terminated=True, discount=g, td_steps=100)
    assert np.allclose(big, [1 + g * 2 + g * g * 3, 2 + g * 3, 3, 0])


def test_n_step_targets_zero_sum():
    # X, O, X moves; X's last move wins: every value is the mover's
    r = np.array([0.0, 0.0, 1.0])
    z = n_step_targets(r, np.zeros(4), terminated=True, discount=1.0, td_steps=9, zero_sum=True)
    assert np.allclose(z, [1.0, -1.0, 1.0, 0.0])
    z2 = n_step_targets(r, np.array([0.0, 0.5, 0.0, 0.0]), terminated=True, discount=1.0, td_steps=1,
                        zero_sum=True)
    assert np.allclose(z2, [-0.5, 0.0, 1.0, 0.0])


def test_replay_unroll_masks():
    c = muzero_preset("tictactoe", "debug", unroll_steps=3)
    rep = MuZeroReplay(c, 9)
    obs = np.zeros((4, 3, 3, 3), np.float32)
    obs[:, 0, 0, 0] = np.arange(4)
    pol = np.eye(9, dtype=np.float32)[[0, 1, 2]]
    rep.add(obs, np.array([0, 1, 2]), np.array([0.0, 0.0, 1.0]), pol, np.zeros(4), terminated=True)
    b = rep.sample(64, np.random.default_rng(0))
    for n in range(64):
        t = int(b.obs[n, 0, 0, 0])
        m = 3 - t
        assert torch.all(b.actions[n, :m] == torch.arange(t, 3))
        assert b.policy_mask[n, :m].all() and not b.policy_mask[n, m:].any()
        assert b.value_mask[n].all() and b.reward_mask[n].all()  # absorbing after a terminal
        assert torch.allclose(b.values[n, : m + 1], torch.tensor([1.0, -1.0, 1.0, 0.0])[t: t + m + 1])
        assert (b.values[n, m + 1:] == 0).all() and (b.rewards[n, m:] == 0).all()


def test_symmetry_augmentation_maps_boards_moves_and_policies_together():
    from recede.envs._tictactoe import TicTacToeEnv, board_symmetries, tictactoe_minimax

    S = board_symmetries()
    assert len({tuple(p) for p in S}) == 8 and (S[0] == np.arange(9)).all()
    # a symmetry maps a position's exact move values onto the image position's
    board = np.array([1, 0, -1, 0, 1, 0, 0, 0, 0])
    for perm in S:
        img = board[perm]
        inv = np.argsort(perm)
        q, qi = tictactoe_minimax(board), tictactoe_minimax(img)
        np.testing.assert_array_equal(np.nan_to_num(qi[inv], nan=9), np.nan_to_num(q, nan=9))
    c = muzero_preset("tictactoe", "debug", unroll_steps=2, augment=True)
    rep = MuZeroReplay(c, 9, symmetries=TicTacToeEnv().symmetries)
    env = TicTacToeEnv()
    o, _ = env.reset()
    obs, moves = [o], [0, 4, 8]
    for a in moves:
        o, *_ = env.step(a)
        obs.append(o)
    pol = np.eye(9, dtype=np.float32)[moves]
    rep.add(np.stack(obs), np.array(moves), np.zeros(3), pol, np.zeros(4), terminated=False)
    b = rep.sample(256, np.random.default_rng(0))
    images = set()
    for n in range(256):
        x, a0 = b.obs[n].numpy().reshape(3, 9), int(b.actions[n, 0])
        # the sample is one stored position under one symmetry, with its move and policy mapped alike
        matches = [(t, g) for t in range(3) for g in range(8)
                   if np.array_equal(obs[t].reshape(3, 9)[:, S[g]], x)]
        assert matches, "not a symmetric image of a stored position"
        assert any(a0 == np.argsort(S[g])[moves[t]] for t, g in matches)
        assert int(b.policies[n, 0].argmax()) == a0 and x[:2, a0].sum() == 0
        images.add(x.tobytes())
    assert len(images) > 8  # several positions under several symmetries
    with pytest.raises(ValueError, match="symmetries"):
        MuZero(config=muzero_preset("CartPole-v1", "debug", augment=True))


def test_explore_moves_and_cosine_schedule():
    c = muzero_preset("tictactoe", "debug", explore_moves=2, lr_schedule="cosine", lr_final=0.1, env_steps=200)
    agent = MuZero(config=c)
    assert agent.learning_rate() == pytest.approx(c.lr)
    agent.train()
    assert agent.env_steps >= 200 and agent.learning_rate() == pytest.approx(0.1 * c.lr)
    assert agent.optim.param_groups[0]["lr"] < c.lr
    for bad in (dict(explore_moves=-1), dict(lr_schedule="step"), dict(lr_final=2.0)):
        with pytest.raises(ValueError, match=next(iter(bad))):
            muzero_preset("tictactoe", "debug", **bad)


# ------------------------------------------------------------------------------------ networks
@pytest.mark.parametrize("shape,kind", [((4,), "mlp"), ((3, 3, 3), "conv")])
def test_net_search_format_and_rows_independent(shape, kind):
    torch.manual_seed(0)
    net = MuZeroNet(MuZeroNetConfig(shape, 9 if kind == "conv" else 2, latent=8, hidden=16, support_size=3))
    for p in net.parameters():  # the heads start at zero; give them something to say
        torch.nn.init.normal_(p, std=0.3)
    obs = torch.randn(3, *shape)
    logits, v, s = net.root(obs)
    A = net.num_actions
    assert logits.shape == (3, A) and v.shape == (3,) and s.shape[0] == 3
    r, d, lg, v2, s2 = net.recurrent(s, torch.zeros(3, dtype=torch.long))
    assert r.shape == (3,) and d.shape == (3,) and lg.shape == (3, A) and v2.shape == (3,) and s2.shape == s.shape
    obs2 = obs.clone()
    obs2[1] += 5.0
    l2, vv2, _ = net.root(obs2)
    assert torch.allclose(l2[0], logits[0]) and torch.allclose(vv2[0], v[0]) and not torch.allclose(vv2[1], v[1])


# ------------------------------------------------------------------------------------ learning
def test_updates_reduce_loss():
    agent = MuZero(config=muzero_preset("tictactoe", "debug", env_steps=48, updates_per_step=0.0))
    agent.train()
    assert agent.updates == 0 and len(agent.replay) > 0
    batch = agent.replay.sample(32, np.random.default_rng(0))
    agent.net.train()
    before = float(muzero_loss(agent.net, batch)[0].detach())
    opt = torch.optim.Adam(agent.net.parameters(), lr=3e-3)
    for _ in range(30):
        loss, _ = muzero_loss(agent.net, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = float(muzero_loss(agent.net, batch)[0].detach())
    assert after < 0.7 * before


@pytest.mark.parametrize("terminated", [True, False])
def test_reanalysed_value_targets_bootstrap_from_the_current_network(terminated):
    """With ``reanalyse_value`` every sampled target is ``n_step_targets`` with the network's values of the
    game's observations in place of the stored root values (and stays 0 past a terminal state)."""
    c = muzero_preset("CartPole-v1", "debug", unroll_steps=3, td_steps=2, reanalyse_value=True)
    agent = MuZero(config=c)
    T = 6
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(T + 1, 4)).astype(np.float32)
    obs[:, 0] = np.arange(T + 1)  # the position of each sample, read back below
    rewards = rng.normal(size=T).astype(np.float32)
    agent.replay.games.clear()
    agent.replay.positions = 0
    agent.replay.add(obs, rng.integers(0, 2, T), rewards, np.full((T, 2), 0.5, np.float32), np.full(T + 1, 9.0),
                     terminated=terminated)
    batch = agent.replay.sample(64, np.random.default_rng(0))
    fresh = agent.fresh_values(batch)
    with torch.no_grad():
        _, vlog = agent.net.predict(agent.net.represent(torch.from_numpy(obs)))
        v = support_to_scalar(vlog, agent.net.support_size).numpy()
    want = n_step_targets(rewards, v, terminated=terminated, discount=c.discount, td_steps=2)
    stale = n_step_targets(rewards, np.full(T + 1, 9.0), terminated=terminated, discount=c.discount, td_steps=2)
    for n in range(64):
        t = int(batch.obs[n, 0])
        m = min(3, T - t)
        torch.testing.assert_close(fresh[n, :m + 1], torch.from_numpy(want[t:t + m + 1]), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(batch.values[n, :m + 1], torch.from_numpy(stale[t:t + m + 1]))
        if terminated:
            assert (fresh[n, m + 1:] == 0).all()
    assert agent.update()["loss"] > 0


def test_dynamics_gradient_is_halved():
    torch.manual_seed(0)
    net = MuZeroNet(MuZeroNetConfig((4,), 2, latent=8, hidden=16, support_size=3))
    for p in net.parameters():
        torch.nn.init.normal_(p, std=0.3)
    from recede.models._muzero import scale_gradient

    x = torch.ones(3, requires_grad=True)
    scale_gradient(x, 0.5).sum().backward()
    assert torch.allclose(x.grad, torch.full((3,), 0.5))


def test_cartpole_debug_trains_and_evaluates():
    agent = MuZero(config=muzero_preset("CartPole-v1", "debug"))
    row = agent.train()
    assert row["env_steps"] >= 60 and agent.updates > 0 and np.isfinite(row["eval_return"])


# ------------------------------------------------------------------------------------ checkpoints
def test_save_load_identical_search_and_resume(tmp_path):
    run = tmp_path / "run"
    agent = MuZero(config=muzero_preset("tictactoe", "debug"), run_dir=run, tensorboard=False)
    agent.train()
    loaded = MuZero.load(run)
    obs = np.stack([np.zeros((3, 3, 3), np.float32)] * 2)
    obs[:, 2] = 1.0
    obs[1, 0, 1, 1] = 1.0
    legal = np.ones((2, 9), bool)
    legal[1, 4] = False
    a = agent.search(obs, legal, simulations=8, seed=3)
    b = loaded.search(obs, legal, simulations=8, seed=3)
    assert torch.equal(a.action, b.action) and torch.equal(a.visit_counts, b.visit_counts)
    assert torch.allclose(a.action_weights, b.action_weights) and torch.allclose(a.root_value, b.root_value)
    # resume restores counters, weights and the stored games
    resumed = MuZero(run_dir=run, resume=True, tensorboard=False)
    assert (resumed.env_steps, resumed.updates, resumed.games) == (agent.env_steps, agent.updates, agent.games)
    assert len(resumed.replay) == len(agent.replay)
    for (k, v), (_, w) in zip(agent.net.state_dict().items(), resumed.net.state_dict().items(), strict=True):
        assert torch.equal(v, w), k
    with pytest.raises(FileExistsError):
        MuZero(config=muzero_preset("tictactoe", "debug"), run_dir=run)


def test_play_vs_minimax_counts():
    agent = MuZero(config=muzero_preset("tictactoe", "debug"))
    res = play_vs_minimax(agent, 6, agent_first=True, simulations=4)
    assert sum(res.values()) == 6 and res["wins"] == 0  # an untrained agent cannot beat a perfect player


def test_board_game_evaluate_reports_scores_and_moves():
    agent = MuZero(config=muzero_preset("tictactoe", "debug"))
    res = agent.evaluate(3, simulations=4)
    counts = {k: res.games["first"][k] + res.games["second"][k] for k in ("wins", "draws", "losses")}
    assert len(res.returns) == len(res.lengths) == 6
    assert [res.returns.count(v) for v in (1.0, 0.0, -1.0)] == [counts["wins"], counts["draws"], counts["losses"]]
    assert all(2 <= n <= 5 for n in res.lengths) and res.env_steps == sum(res.lengths)  # 2..5 own moves a game


# ------------------------------------------------------------------------------------ CLI
def test_cli_train_and_play(tmp_path):
    run = tmp_path / "ttt"
    runner = CliRunner()
    res = runner.invoke(cli, ["train", "muzero", "--env", "tictactoe", "--preset", "debug", "--out", str(run),
                              "--no-tensorboard"])
    assert res.exit_code == 0, res.output
    rec = _last_json(res.output)
    assert rec["env_steps"] >= 80 and rec["run_dir"] == str(run)
    assert (run / "config.json").is_file() and (run / "checkpoints" / "latest" / "weights.safetensors").is_file()
    # the human plays the lowest-numbered cells in order; taken cells are refused and the next line read
    res = runner.invoke(cli, ["play", str(run), "--simulations", "4"], input="\n".join(map(str, range(1, 10))) + "\n")
    assert res.exit_code == 0, res.output
    out = _last_json(res.output)
    assert out["result"] in ("you win", "agent wins", "draw") and out["moves"][0] == 1
    assert len(set(out["moves"])) == len(out["moves"])
    res = runner.invoke(cli, ["play", str(run), "--second", "--simulations", "4"],
                        input="\n".join(map(str, range(1, 10))) + "\n")
    assert res.exit_code == 0, res.output
    out = _last_json(res.output)
    assert len(out["moves"]) >= 5 and "agent plays" in res.output.splitlines()[1]
    res = runner.invoke(cli, ["play", str(tmp_path)])
    assert res.exit_code != 0 and "RUN_DIR" in res.output


@pytest.mark.slow
def test_tictactoe_default_preset_rarely_loses_to_random():
    from recede.envs import TicTacToeEnv

    agent = MuZero(config=muzero_preset("tictactoe", "default", env_steps=60_000, max_minutes=15.0))
    agent.train()
    rng = np.random.default_rng(0)
    losses = 0
    for g in range(50):
        env = TicTacToeEnv()
        obs, info = env.reset()
        me = g % 2
        while True:
            if env.to_play == me:
                a = int(agent.act(obs[None], info["action_mask"][None])[0])
            else:
                a = int(rng.choice(np.flatnonzero(info["action_mask"])))
            obs, _, term, _, info = env.step(a)
            if term:
                losses += info["winner"] == 1 - me
                break
    assert losses <= 5


def test_prioritized_replay():
    agent = MuZero(config=muzero_preset("tictactoe", "debug", prioritized=True, env_steps=48))
    agent.train()
    assert agent.updates > 0
    pr = np.concatenate([g["priority"] for g in agent.replay.games])
    assert (pr >= 1e-3).all() and pr.std() > 0  # priorities were set from the errors
    b = agent.replay.sample(64, np.random.default_rng(0))
    assert b.weights.max() == 1.0 and (b.weights > 0).all()
