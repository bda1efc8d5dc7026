"""TD-MPC2: its layers, its losses' Gymnasium semantics, planning with the policy prior, persistence, learning."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from recede.algos import TDMPC2, TDMPC2Config, td_targets, tdmpc2_losses, tdmpc2_planner, tdmpc2_preset
from recede.control import MPC
from recede.data import Episode, ReplayBuffer
from recede.models import TDMPC2_SIZES, QEnsemble, SimNorm, TDMPC2Model, TDMPC2ModelConfig, TwoHot, WorldModel
from recede.models._tdmpc2_layers import mlp

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def debug_model(obs_dim: int = 5, action_dim: int = 2, **kw) -> TDMPC2Model:
    return TDMPC2Model(TDMPC2ModelConfig(obs_dim=obs_dim, action_dim=action_dim, **{**TDMPC2_SIZES["debug"], **kw}))


# ---------------------------------------------------------------------------------------------- layers
def test_simnorm_output_lies_on_simplices():
    x = torch.randn(4, 3, 32) * 10
    y = SimNorm(8)(x)
    groups = y.reshape(4, 3, 4, 8)
    assert (groups >= 0).all()
    torch.testing.assert_close(groups.sum(-1), torch.ones(4, 3, 4))


def test_model_latents_lie_on_simplices():
    m = debug_model()
    z = m.encode(torch.randn(7, 5))
    z2 = m.step(z, torch.rand(7, 2) * 2 - 1)
    for latent in (z, z2):
        g = latent.reshape(7, -1, m.config.simnorm_dim)
        assert (g >= 0).all()
        torch.testing.assert_close(g.sum(-1), torch.ones(g.shape[:2]))


def test_simnorm_rejects_bad_width():
    with pytest.raises(ValueError, match="multiple"):
        SimNorm(8)(torch.randn(3, 12))


@pytest.mark.parametrize("bins,vmin,vmax", [(101, -10.0, 10.0), (21, -3.0, 5.0)])
def test_two_hot_round_trips(bins, vmin, vmax):
    th = TwoHot(bins, vmin, vmax)
    lo, hi = -np.expm1(-vmin), np.expm1(vmax)  # the range of symexp over the bins
    y = torch.cat([torch.linspace(float(lo), float(hi), 301, dtype=torch.float64),
                   torch.tensor([0.0, 1e-4, -2.5, 37.0], dtype=torch.float64).clamp(float(lo), float(hi))])
    p = th.encode(y.reshape(-1, 5))
    assert p.shape == (len(y) // 5, 5, bins)
    torch.testing.assert_close(p.sum(-1), torch.ones(p.shape[:-1], dtype=torch.float64))
    assert ((p > 0).sum(-1) <= 2).all()  # two-hot
    torch.testing.assert_close(th.decode(p).reshape(-1), y, rtol=1e-9, atol=1e-9)
    # logits whose softmax is the two-hot distribution decode to the same value
    torch.testing.assert_close(th.value(torch.log(p + 1e-30)).reshape(-1), y, rtol=1e-6, atol=1e-6)


def test_two_hot_clamps_out_of_range_targets():
    th = TwoHot(11, -1.0, 1.0)
    p = th.encode(torch.tensor([1e6, -1e6]))
    assert p[0, -1] == 1 and p[1, 0] == 1


def test_q_ensemble_vmap_matches_each_member():
    torch.manual_seed(0)
    members = [mlp(6, [16, 16], 4) for _ in range(3)]
    ens = QEnsemble(members).eval()
    x = torch.randn(2, 5, 6)
    out = ens(x)
    assert out.shape == (3, 2, 5, 4)
    for i, m in enumerate(members):
        torch.testing.assert_close(out[i], m.eval()(x))
    torch.testing.assert_close(ens(x, 2), out[:2])
    idx = torch.tensor([2, 0])
    torch.testing.assert_close(ens(x, idx), out[idx])
    # gradients of a selection reach only the selected members
    ens.train()
    ens(x, torch.tensor([1])).sum().backward()
    grads = ens.params[0].grad
    assert grads[1].abs().sum() > 0 and grads[0].abs().sum() == 0 and grads[2].abs().sum() == 0


def test_mish_and_simnorm_match_their_reference_forms_with_gradients():
    from recede.models._tdmpc2_layers import Mish
    x = (torch.randn(64, 32, dtype=torch.float64) * 6).requires_grad_()
    for ours, ref in ((Mish(), torch.nn.functional.mish),
                      (SimNorm(8), lambda v: torch.softmax(v.reshape(64, 4, 8), -1).reshape(64, 32))):
        w = torch.randn(64, 32, dtype=torch.float64)
        g_ours, = torch.autograd.grad((ours(x) * w).sum(), x)
        g_ref, = torch.autograd.grad((ref(x) * w).sum(), x)
        torch.testing.assert_close(ours(x), ref(x))
        torch.testing.assert_close(g_ours, g_ref)


def test_mish_is_finite_and_exact_at_extreme_inputs_in_float32_and_under_vmap():
    from recede.models._tdmpc2_layers import Mish
    x = torch.tensor([-1e4, -100.0, -20.0, -1.0, 0.0, 1e-3, 1.0, 19.9, 20.0, 21.0, 100.0, 1e4]).requires_grad_()
    y = Mish()(x)
    g, = torch.autograd.grad(y.sum(), x)
    x64 = x.detach().double().requires_grad_()
    y64 = torch.nn.functional.mish(x64)
    g64, = torch.autograd.grad(y64.sum(), x64)
    assert torch.isfinite(y).all() and torch.isfinite(g).all()
    torch.testing.assert_close(y.double(), y64.detach(), atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(g.double(), g64, atol=1e-5, rtol=1e-5)
    batched = torch.vmap(Mish())(x.detach().reshape(3, 4))  # as QEnsemble calls it
    torch.testing.assert_close(batched.reshape(-1), y.detach())


def test_model_protocol_shapes_and_value():
    m = debug_model().eval()
    assert isinstance(m, WorldModel) and m.terminated is None
    z = m.encode(torch.randn(3, 4, 1, 5))
    a = torch.rand(3, 4, 1, 2) * 2 - 1
    assert m.step(z, a).shape == z.shape
    assert m.reward(z, a, None).shape == (3, 4, 1)
    assert m.value(z).shape == (3, 4, 1)
    g = torch.Generator().manual_seed(0)
    pa = m.policy(z, g)
    assert pa.shape == (3, 4, 1, 2) and pa.abs().max() <= 1
    assert debug_model(episodic=True).terminated is not None


# ---------------------------------------------------------------------------------------------- targets
def test_td_targets_terminated_drops_bootstrap_truncated_keeps_it():
    r = torch.tensor([1.0, 1.0])
    v = torch.tensor([10.0, 10.0])
    terminated = torch.tensor([True, False])  # row 1: a truncated (time-limit) step, not terminated
    torch.testing.assert_close(td_targets(r, terminated, v, 0.9), torch.tensor([1.0, 10.0]))


def test_replay_keeps_truncated_apart_from_terminated():
    buf = ReplayBuffer()
    o = np.zeros((4, 5), np.float32)
    buf.add(Episode(o, np.zeros((3, 2), np.float32), np.ones(3, np.float32), np.array([0, 0, 0], bool),
                    np.array([0, 0, 1], bool)))
    seq = buf.sample_sequences(4, 3, rng=np.random.default_rng(0))
    assert not seq.terminated.any()  # a truncated end is not a termination: the bootstrap stays


def test_losses_bootstrap_from_targets_only_where_not_terminated(monkeypatch):
    m = debug_model()
    T, B = 3, 4
    obs = torch.randn(T + 1, B, 5)
    action = torch.rand(T, B, 2) * 2 - 1
    reward = torch.rand(T, B)
    terminated = torch.zeros(T, B, dtype=torch.bool)
    terminated[-1, :2] = True  # rows 0, 1 end in a termination; rows 2, 3 are truncated there
    real = m.q_values

    def fake_q(z, a, *, target=False, heads=None, task=None):
        out = real(z, a, target=target, heads=heads, task=task)
        return torch.full_like(out, 5.0) if target else out

    monkeypatch.setattr(m, "q_values", fake_q)
    _, zs, info = tdmpc2_losses(m, obs, action, reward, terminated, discount=0.9, rho=0.5, consistency_coef=20,
                                reward_coef=0.1, value_coef=0.1, termination_coef=1.0)
    want = reward + 0.9 * 5.0 * (~terminated).float()
    torch.testing.assert_close(info["td_targets"], want)
    assert zs.shape == (T + 1, B, m.config.latent_dim)


# ---------------------------------------------------------------------------------------------- planning
class _PriorTask(WorldModel):
    """A one-step bandit in latent form: reward ``-|a - a*|²`` with ``a*`` near a corner of ``[-1, 1]^6``.

    Its policy prior is already good (``a*`` plus small noise); random Gaussian samples rarely get close.
    """

    target = torch.tensor([0.5, -0.4, 0.3, -0.6, 0.45, -0.35])

    def step(self, state, action):
        return state

    def reward(self, state, action, next_state):
        return -((action - self.target) ** 2).sum(-1)

    def policy(self, state, generator=None):
        noise = torch.randn(*state.shape[:-1], 6, generator=generator)
        return (self.target + 0.05 * noise).clamp(-1, 1)

    def value(self, state):
        return state.new_zeros(state.shape[:-1])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_policy_samples_beat_planning_without_them(seed):
    model = _PriorTask()
    base = TDMPC2Config(env="x", samples=64, elites=8, iterations=2, horizon=1, seed=seed)
    states = torch.zeros(8, 1)

    def achieved(config):
        mpc = MPC(model, tdmpc2_planner(config, 6), discount=0.99)
        a = mpc.plan(states).action
        return model.reward(states, a, states).mean()

    with_prior = achieved(base.replace(policy_samples=8))
    without = achieved(base.replace(policy_samples=0))
    assert with_prior > without + 0.05
    assert with_prior > -0.01  # near the optimum 0


def test_planner_is_tdmpc2s_mppi():
    p = tdmpc2_planner(TDMPC2Config(env="x"), 3)
    assert (p.samples, p.policy_samples, p.elites, p.iterations, p.horizon) == (512, 24, 64, 6, 3)
    assert p.update_std and (p.std_min, p.std_max) == (0.05, 2.0)
    assert p.temperature == 2.0  # TD-MPC2's 0.5 multiplies returns; ours divides
    assert p.execute == "mean"  # TD-MPC2 acts with an elite drawn by its weight: execute="sample" (not the default)
    assert tdmpc2_planner(TDMPC2Config(env="x", execute="sample"), 3).execute == "sample"
    torch.testing.assert_close(p.init_std, torch.full((3,), 2.0))


# ---------------------------------------------------------------------------------------------- recipe
def _debug_agent(**kw) -> TDMPC2:
    torch.manual_seed(0)
    cfg = tdmpc2_preset("cartpole-balance", "debug", **{"steps": 90, "seed_steps": 40, "max_episode_steps": 30, **kw})
    return TDMPC2("cartpole-balance", config=cfg)


def test_save_load_identical_actions(tmp_path):
    agent = _debug_agent()
    agent.learn()
    assert agent.updates > 0
    agent.save(tmp_path / "ckpt")
    assert (tmp_path / "ckpt" / "weights.safetensors").is_file()
    twin = TDMPC2.load(tmp_path / "ckpt")
    obs, _ = agent.env.reset(seed=3)
    agent.reset()
    twin.reset()
    for _ in range(3):
        a1, a2 = agent.act(obs, explore=True), twin.act(obs, explore=True)
        np.testing.assert_array_equal(a1, a2)
        obs, *_ = agent.env.step(a1)


def test_evaluate_is_reproducible_and_explore_adds_the_training_noise():
    agent = _debug_agent()
    agent.learn()
    quiet = agent.evaluate(2)
    assert agent.evaluate(2) == quiet  # seeded episodes, seeded planning
    noisy = agent.evaluate(2, explore=True)
    assert agent.evaluate(2, explore=True) == noisy
    assert noisy != quiet


def test_acting_with_the_policy_prior_alone_is_its_noise_free_mean_and_leaves_planning_as_it_was():
    agent = _debug_agent()
    agent.learn()
    m = agent.model
    obs, _ = agent.make_env().reset(seed=4)
    z = m.encode(torch.as_tensor(obs, dtype=torch.float32))
    rng = torch.random.get_rng_state()
    prior = agent.act(obs, plan=False)
    assert torch.equal(torch.random.get_rng_state(), rng)  # the mean draws no noise from any generator
    torch.testing.assert_close(torch.as_tensor(prior), m.pi(z, torch.Generator().manual_seed(0))[0])
    np.testing.assert_array_equal(prior, agent.act(obs, plan=False))  # no state: the same action again
    batch = np.stack([obs, obs + 0.1])
    both = agent.act(batch, plan=False)
    assert both.shape == (2, 1) and both.dtype == np.float32 and np.abs(both).max() <= 1
    np.testing.assert_allclose(both[0], prior, rtol=1e-6)
    # the prior does not touch the search: planning after it gives the plan made without it
    agent.reset(7)
    planned = agent.act(obs)
    agent.reset(7)
    agent.act(obs, plan=False)
    np.testing.assert_array_equal(agent.act(obs), planned)
    assert not np.array_equal(planned, prior)
    # explore: a sample of the prior (its own std), reproducible from reset's seed
    agent.reset(3)
    sampled = agent.act(obs, plan=False, explore=True)
    agent.reset(3)
    np.testing.assert_array_equal(agent.act(obs, plan=False, explore=True), sampled)
    assert not np.array_equal(sampled, prior)
    # evaluate passes it on: noise-free episodes of the prior, reproducible, not those of the planner
    alone = agent.evaluate(2, plan=False)
    assert agent.evaluate(2, plan=False) == alone and alone != agent.evaluate(2)


def test_same_seed_same_training():
    a, b = _debug_agent(steps=50), _debug_agent(steps=50)
    ra, rb = a.learn(), b.learn()
    assert [r["ret"] for r in ra] == [r["ret"] for r in rb]
    for pa, pb in zip(a.model.parameters(), b.model.parameters(), strict=True):
        torch.testing.assert_close(pa, pb)


def test_learning_smoke_reward_and_value_losses_fall():
    agent = _debug_agent(steps=60, seed_steps=60)
    agent.learn()  # random data only, then the pre-training updates
    first = [agent.update() for _ in range(5)]
    for _ in range(60):
        agent.update()
    last = [agent.update() for _ in range(5)]
    for key in ("reward_loss", "value_loss", "consistency_loss"):
        assert np.mean([x[key] for x in last]) < np.mean([x[key] for x in first]), key
    assert all(np.isfinite(v) for x in last for v in x.values())
    # the target heads track the online heads (EMA), but are not them
    online, target = agent.model._Qs.params[0], agent.model._target_Qs.params[0]
    assert not torch.equal(online, target) and not target.requires_grad


def test_run_dir_resume_continues(tmp_path):
    agent = TDMPC2("cartpole-balance", config=tdmpc2_preset("cartpole-balance", "debug", steps=70, seed_steps=40,
                                                            max_episode_steps=30), run_dir=tmp_path / "run",
                   tensorboard=False)
    agent.learn()
    updates, steps = agent.updates, agent.env_steps
    agent.close()
    again = TDMPC2("cartpole-balance", run_dir=tmp_path / "run", resume=True, tensorboard=False)
    assert again.updates == updates and again.env_steps == steps
    assert len(again.metrics) == len(agent.metrics)
    again.learn(100)
    assert again.env_steps >= 100 and again.updates > updates
    again.close()


def test_periodic_evaluations_wait_for_updates_and_a_resume_repeats_none(tmp_path):
    """TD-MPC2's periodic evaluations (StepBudgetAgent's, with this recipe's rules): none before the updates begin
    (the ones due by then run once, at the end of the first episode with updates), one beside the final evaluation
    at the end; a run stopped right after one and resumed repeats none and gives the uninterrupted run's rows."""
    rows = _debug_agent(eval_every=20, eval_episodes=1).learn()
    evals = [(r["env_steps"], r.get("final")) for r in rows if r["kind"] == "eval"]
    first_mpc = next(r for r in rows if r["kind"] == "mpc")
    assert evals[0][0] > 40 and evals[0][0] < first_mpc["env_steps"]  # seed_steps=40: the pre-training's episode
    assert evals[-2:] == [(90, None), (90, True)]
    torch.manual_seed(0)
    cfg = tdmpc2_preset("cartpole-balance", "debug", steps=90, seed_steps=40, max_episode_steps=30, eval_every=20,
                        eval_episodes=1, keep_every=40)
    agent = TDMPC2("cartpole-balance", config=cfg, run_dir=tmp_path / "run", tensorboard=False)
    agent.learn(evals[0][0])
    agent.close()
    again = TDMPC2("cartpole-balance", run_dir=tmp_path / "run", resume=True, tensorboard=False)
    got = again.learn()
    again.close()
    strip = ("plan_ms", "update_ms", "agent_steps_per_s", "episode_s")
    assert [{k: v for k, v in r.items() if k not in strip} for r in got] == \
        [{k: v for k, v in r.items() if k not in strip} for r in rows]
    assert (tmp_path / "run" / "checkpoints" / f"at{evals[0][0]}" / "state.json").is_file()


def test_config_errors_name_the_setting():
    with pytest.raises(ValueError, match="size"):
        TDMPC2Config(env="x", size="huge")
    with pytest.raises(ValueError, match="unknown TD-MPC2 settings"):
        tdmpc2_preset("x", "debug", horizonn=3)
    with pytest.raises(ValueError, match="preset"):
        tdmpc2_preset("x", "giant")
    with pytest.raises(ValueError, match="execute"):
        TDMPC2Config(env="x", execute="best")
    with pytest.raises(ValueError, match="tau"):
        TDMPC2Config(env="x", tau=0.0)
    for name in ("eval_every", "keep_every"):
        with pytest.raises(ValueError, match=f"{name} must be an int >= 0"):
            TDMPC2Config(env="x", **{name: -1})


def test_cli_train_tdmpc2_passes_its_settings(tmp_path):
    import json

    from click.testing import CliRunner

    from recede.cli import cli

    run = tmp_path / "run"
    res = CliRunner().invoke(cli, ["train", "tdmpc2", "--env", "cartpole-balance", "--preset", "debug", "--steps", "40",
                                   "--seed-steps", "20", "--execute", "mean", "--tau", "0.02", "--out", str(run),
                                   "--no-tensorboard"])
    assert res.exit_code == 0, res.output
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] == "tdmpc2" and config["config"]["execute"] == "mean"
    assert config["config"]["tau"] == 0.02
    assert config["config"]["steps"] == 40 and config["config"]["seed_steps"] == 20


def test_action_repeat_builds_the_dmc_env_and_counts_its_steps(tmp_path):
    pytest.importorskip("dm_control")
    cfg = tdmpc2_preset("dmc:reacher-easy", "debug", action_repeat=4, steps=40, seed_steps=5, max_episode_steps=5)
    agent = TDMPC2("dmc:reacher-easy", config=cfg)
    assert agent.env.unwrapped.action_repeat == agent.action_repeat == 4
    assert TDMPC2("dmc:reacher-easy", config=cfg.replace(max_episode_steps=None)).episode_limit == 250  # 1000 / 4
    agent.learn()
    assert agent.env_steps == 4 * agent.agent_steps >= 40
    agent.save(tmp_path / "agent")
    twin = TDMPC2.load(tmp_path / "agent")
    assert twin.config.action_repeat == 4 and twin.env.unwrapped.action_repeat == 4
    assert twin.evaluate(1) == agent.evaluate(1)


def test_action_repeat_errors_name_the_setting():
    with pytest.raises(ValueError, match="action_repeat"):
        TDMPC2Config(env="x", action_repeat=0)
    with pytest.raises(ValueError, match="action_repeat is a setting of the dmc"):
        TDMPC2("cartpole-balance", config=tdmpc2_preset("cartpole-balance", "debug", action_repeat=2))
    pytest.importorskip("dm_control")
    from recede.envs import make

    with pytest.raises(ValueError, match="action_repeat=4 in the config, but the env given repeats 2"):
        TDMPC2(make("dmc:reacher-easy"), config=tdmpc2_preset("dmc:reacher-easy", "debug", action_repeat=4))


def test_cli_train_tdmpc2_action_repeat(tmp_path):
    pytest.importorskip("dm_control")
    import json

    from click.testing import CliRunner

    from recede.cli import cli

    run = tmp_path / "run"
    res = CliRunner().invoke(cli, ["train", "tdmpc2", "--env", "dmc:reacher-easy", "--preset", "debug", "--steps", "40",
                                   "--seed-steps", "5", "--action-repeat", "4", "--out", str(run), "--no-tensorboard"])
    assert res.exit_code == 0, res.output
    assert json.loads((run / "config.json").read_text())["config"]["action_repeat"] == 4
    bad = CliRunner().invoke(cli, ["train", "tdmpc2", "--env", "cartpole-balance", "--preset", "debug", "--steps", "40",
                                   "--action-repeat", "4", "--out", str(tmp_path / "bad"), "--no-tensorboard"])
    assert bad.exit_code == 2 and "action_repeat is a setting of the dmc" in bad.output


def test_std_floor_falls_linearly_and_a_loaded_agent_continues_it(tmp_path):
    agent = _debug_agent(std_min_start=0.5, std_min=0.1, std_min_decay_steps=80)
    assert agent.std_floor() == 0.5
    agent.learn(40)
    assert agent.std_floor() == pytest.approx(0.5 - 0.4 * agent.env_steps / 80)
    obs, _ = agent.env.reset(seed=0)
    agent.act(obs)
    assert agent.planner.std_min == agent.std_floor()  # planning (and so the exploration noise) uses the floor
    agent.save(tmp_path / "agent")
    assert TDMPC2.load(tmp_path / "agent").std_floor() == agent.std_floor()  # no replay data, same progress
    agent.learn(100)
    assert agent.std_floor() == 0.1  # past the decay: std_min
    assert _debug_agent().std_floor() == 0.05  # no schedule: TD-MPC2's constant floor


def test_std_floor_shapes_the_refit_std_of_a_plan():
    agent = _debug_agent(std_min_start=0.9, std_min_decay_steps=10_000)
    agent.learn(60)
    obs, _ = agent.env.reset(seed=0)
    agent.mpc.plan(np.asarray(obs, dtype=np.float32))
    agent.act(obs)
    assert float(agent.mpc.plan(np.asarray(obs, dtype=np.float32)).plan.state.std.min()) >= agent.std_floor() - 1e-6


def test_config_checks_types_and_the_std_floor():
    assert TDMPC2Config(env="x", lr=1).lr == 1.0 and isinstance(TDMPC2Config(env="x", lr=1).lr, float)
    for bad, match in [(dict(lr="fast"), "lr must be a float"), (dict(steps=1.5), "steps must be an int"),
                       (dict(explore=1), "explore must be a bool"), (dict(seed_steps=True), "seed_steps must be None"),
                       (dict(std_min_start=3.0), "std_min_start must be None or in"),
                       (dict(std_min_start=0.01), "std_min_start must be None or in"),
                       (dict(std_min=0.0), "need 0 < std_min"), (dict(std_min_decay_steps=0), "std_min_decay_steps")]:
        with pytest.raises(ValueError, match=match):
            TDMPC2Config(env="x", **bad)


def test_cli_train_tdmpc2_set_reaches_the_config_and_names_its_errors(tmp_path):
    import json

    from click.testing import CliRunner

    from recede.cli import cli

    base = ["train", "tdmpc2", "--env", "cartpole-balance", "--preset", "debug", "--steps", "40", "--seed-steps", "20",
            "--no-tensorboard"]
    run = tmp_path / "run"
    res = CliRunner().invoke(cli, [*base, "--out", str(run), "--set", "lr=1e-3", "--set", "std_min_start=0.5"])
    assert res.exit_code == 0, res.output
    config = json.loads((run / "config.json").read_text())["config"]
    assert (config["lr"], config["std_min_start"]) == (1e-3, 0.5)
    for args, message in [(["--set", "lr"], "--set expects NAME=VALUE"),
                          (["--set", "lrr=1e-3"], "unknown TD-MPC2 settings"),
                          (["--set", "lr=fast"], "lr must be a float"),
                          (["--set", "seed=3"], "use --seed"), (["--set", "action_repeat=4"], "use --action-repeat")]:
        bad = CliRunner().invoke(cli, [*base, "--out", str(tmp_path / "bad"), *args])
        assert bad.exit_code == 2 and message in bad.output, (args, bad.output)


def test_a_wall_clock_stop_ends_before_the_episode_it_predicts_too_long_then_evaluates(tmp_path):
    """``max_minutes``: training stops before an episode that would end past the limit (the last episode's length
    predicts it; the clock is the run's training time, which a resumed run continues), says so (``stopped_by``) and
    ends with the final evaluation at the env steps it reached; resumed with a larger limit it trains on to its
    budget, its training episodes those of the run without a stop."""
    import json

    from click.testing import CliRunner

    from recede.cli import cli

    base = ["train", "tdmpc2", "--env", "cartpole-balance", "--preset", "debug", "--steps", "90", "--seed-steps", "40",
            "--set", "max_episode_steps=30", "--no-tensorboard"]
    whole = TDMPC2("cartpole-balance", config=tdmpc2_preset("cartpole-balance", "debug", steps=90, seed_steps=40,
                                                            max_episode_steps=30))
    whole_rows = whole.learn()
    assert whole.stopped_by is None and whole.train_seconds > 0
    run = tmp_path / "run"
    first = TDMPC2("cartpole-balance", config=whole.config, run_dir=run, tensorboard=False)
    n1 = whole_rows[0]["env_steps"]
    first.learn(n1)  # the first episode, no limit
    first.close()
    # the clock as the checkpoint keeps it (what follows the checkpoint, its plot, is not counted on a resume)
    spent = json.loads((run / "checkpoints" / "latest" / "state.json").read_text())["train_seconds"]
    last_s = first.metrics[-1]["episode_s"]
    assert first.stopped_by is None and first.env_steps == n1 and 0 < spent <= first.train_seconds and last_s > 0
    # the limit falls within what the next episode would take: stop before it
    res = CliRunner().invoke(cli, ["train", "tdmpc2", "--out", str(run), "--resume", "--no-tensorboard",
                                   "--minutes", repr((spent + 0.5 * last_s) / 60)])
    assert res.exit_code == 0, res.output
    record = json.loads(res.output.strip().splitlines()[-1])
    assert record["stopped_by"] == "max_minutes" and record["env_steps"] == n1 and "stopped by --minutes" in res.output
    state = json.loads((run / "checkpoints" / "latest" / "state.json").read_text())
    final = state["metrics_rows"][-1]
    assert (final["kind"], final["final"], final["env_steps"], final["eval_episodes"]) == ("eval", True, n1, 1)
    assert record["final_eval_returns"] == [final["ret"]] == state["final_eval_returns"]["cartpole-balance"]
    assert record["train_s"] == pytest.approx(state["train_seconds"], abs=0.05) and state["train_seconds"] >= spent
    # a larger limit: on to the budget, the same training episodes as the run that never stopped
    again = TDMPC2("cartpole-balance", run_dir=run, resume=True, tensorboard=False, max_minutes=1e6)
    rows = again.learn()
    again.close()
    assert again.stopped_by is None and again.env_steps == 90 and again.config.max_minutes == 1e6
    assert [(r["kind"], r["env_steps"], r["ret"]) for r in rows if r["kind"] != "eval"] == \
        [(r["kind"], r["env_steps"], r["ret"]) for r in whole_rows if r["kind"] != "eval"]
    assert [(r["env_steps"], r["ret"]) for r in rows if r.get("final")][-1] == \
        [(r["env_steps"], r["ret"]) for r in whole_rows if r.get("final")][-1]
    for bad in ("0", "-1"):
        out = CliRunner().invoke(cli, [*base, "--out", str(tmp_path / "bad"), "--minutes", bad])
        assert out.exit_code == 2 and "--minutes" in out.output
    with pytest.raises(ValueError, match="max_minutes must be None or a number > 0"):
        TDMPC2Config(env="x", max_minutes=0)
