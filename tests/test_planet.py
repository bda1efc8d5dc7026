"""PlaNet: settings, the data loop, persistence, acting without decoding, the picture, the CLI and learning."""

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from recede.algos import NonFiniteLossError, PlaNet, load_agent, planet_preset
from recede.algos.planet import trust_horizon
from recede.cli import cli

ENV = "pendulum-pixels"
torch.set_num_threads(1)  # small models: a second thread only stalls on a busy machine


def _debug(**kw):
    return planet_preset(ENV, "debug", **kw)


@pytest.fixture(scope="module")
def trained():
    """A short debug run in memory: 2 seed episodes and 4 exploring MPC episodes (5 updates before each)."""
    agent = PlaNet(config=_debug(steps=600, final_eval_episodes=0))
    rows = agent.learn()
    return agent, rows


@pytest.mark.parametrize("change, name", [
    (dict(batch_size=0), "batch_size"), (dict(precision="float16"), "precision"), (dict(size="huge"), "size"),
    (dict(elites=64, samples=32), "elites"), (dict(explore_std=-0.1), "explore_std"),
    (dict(horizon=2.5), "horizon"), (dict(warm_start="yes"), "warm_start"), (dict(max_episode_steps=0),
                                                                               "max_episode_steps"),
    (dict(eval_every=-1), "eval_every"), (dict(eval_episodes=0), "eval_episodes"), (dict(keep_every=-1), "keep_every"),
])
def test_config_errors_name_the_setting(change, name):
    with pytest.raises(ValueError, match=name):
        _debug(**change)


def test_presets_are_the_papers_and_the_cpus():
    paper = planet_preset("dmc:cartpole-swingup", "paper")
    assert (paper.image_size, paper.batch_size, paper.chunk_length, paper.samples, paper.horizon, paper.iterations,
            paper.elites, paper.updates_per_episode, paper.precision) == (64, 50, 50, 1000, 12, 10, 100, 100,
                                                                          "float32")
    assert paper.reward_scale == 10.0 and paper.free_nats == 3.0  # PlaNet's code (scripts/configs.py)
    assert paper.return_best is False  # PlaNet executes the first action of CEM's final mean
    small = planet_preset("dmc:cartpole-swingup", "small")
    assert small.reward_scale == 10.0 and small.return_best is True  # what its recorded figures planned with
    saved = {k: v for k, v in paper.to_dict().items() if k != "return_best"}  # a run saved before the setting
    assert type(paper).from_dict(saved).return_best is True
    assert small.image_size == 32 and small.steps == 50_000 and small.final_eval_episodes == 10
    with pytest.raises(ValueError, match="preset"):
        planet_preset(ENV, "huge")


def test_debug_training_runs_its_loop_and_the_loss_falls(trained):
    agent, rows = trained
    kinds = [r["kind"] for r in rows]
    assert kinds == ["seed", "seed", "mpc", "mpc", "mpc", "mpc"]
    assert agent.env_steps == 600 and agent.updates == 20
    mpc = [r for r in rows if r["kind"] == "mpc"]
    assert mpc[-1]["loss"] < mpc[0]["loss"]
    assert all(np.isfinite(r["plan_ms"]) and r["nonfinite"] == 0 for r in mpc)
    assert {"image_loss", "reward_loss", "kl", "update_ms"} <= set(mpc[0])


def test_act_decodes_no_frame_and_stays_in_bounds(trained, monkeypatch):
    agent, _ = trained

    def boom(*args, **kwargs):
        raise AssertionError("a frame was decoded during act")

    monkeypatch.setattr(type(agent.model), "decode", boom)
    monkeypatch.setattr(agent.model.decoder, "forward", boom)
    env = agent.make_env()
    obs, _ = env.reset(seed=3)
    agent.reset(3)
    for _ in range(4):
        for explore in (False, True):
            a = agent.act(obs, explore=explore)
            assert a.shape == (1,) and -2 <= a[0] <= 2
        obs, *_ = env.step(a)


def test_batch_act_gives_one_action_per_frame_and_rows_are_independent(trained):
    agent, _ = trained
    env = agent.make_env()
    frames = np.stack([env.reset(seed=s)[0] for s in range(3)])
    agent.reset(0)
    out = agent.act(frames)
    assert out.shape == (3, 1) and out.dtype == np.float32
    other = frames.copy()
    other[1] = env.reset(seed=99)[0]
    agent.reset(0)
    assert np.allclose(agent.act(other)[[0, 2]], out[[0, 2]], atol=1e-6)


def test_save_load_acts_identically(trained, tmp_path):
    agent, _ = trained
    agent.save(tmp_path / "a")
    again = PlaNet.load(tmp_path / "a")
    env = agent.make_env()
    obs, _ = env.reset(seed=5)
    agent.reset(7)
    again.reset(7)
    for _ in range(3):
        a, b = agent.act(obs), again.act(obs)
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(a)


def test_return_best_chooses_what_is_executed_and_a_loaded_agent_can_switch_it(trained, tmp_path):
    agent, _ = trained
    assert agent.planner.return_best and agent.config.return_best  # the recorded runs' choice
    agent.save(tmp_path / "a")
    mean = PlaNet.load(tmp_path / "a", planning={"return_best": False})
    assert mean.config.return_best is False and mean.planner.return_best is False
    obs, _ = agent.make_env().reset(seed=5)
    mean.reset(7)
    a = mean.act(obs)
    plan = mean.mpc._held  # the search just made: PlaNet executes the first action of its final mean
    np.testing.assert_allclose(a, plan.state.mean[0, 0].clamp(-2, 2).numpy(), atol=1e-6)
    agent.reset(7)
    assert not np.array_equal(agent.act(obs), a)  # the best sample is not the mean


def test_a_run_resumes_with_its_env_steps_and_rows(tmp_path):
    run = tmp_path / "run"
    first = PlaNet(config=_debug(steps=300, final_eval_episodes=0), run_dir=run, tensorboard=False)
    first.learn()
    first.close()
    again = PlaNet(ENV, run_dir=run, resume=True, steps=500, tensorboard=False)
    assert again.env_steps == 300 and again.updates == first.updates
    rows = again.learn()
    assert again.env_steps == 500 and [r["env_steps"] for r in rows] == [100, 200, 300, 400, 500]
    assert json.loads((run / "config.json").read_text())["config"]["steps"] == 500
    assert type(load_agent(run)) is PlaNet


# pendulum-pixels debug: 100 env steps an episode (50 agent steps, action repeat 2), 2 seed episodes; evaluations
# every 200 env steps fall on episode ends (the first before any update), the last one where training ends
PERIODIC = dict(steps=600, eval_every=200, eval_episodes=2, final_eval_episodes=1)


@pytest.fixture(scope="module")
def periodic():
    """The same run twice in memory: ``benchmarks/planet.py``'s hand loop before it ran through a sweep
    (``learn(target)`` then ``evaluate(eval_episodes, seed=2_000_000)`` at every multiple of ``eval_every`` short of
    ``steps``, the final evaluation's row last), and ``learn()`` with ``eval_every``."""
    hand = PlaNet(config=_debug(**{**PERIODIC, "eval_every": 0}))
    c = hand.config
    curve = []
    for target in [*range(PERIODIC["eval_every"], c.steps, PERIODIC["eval_every"]), c.steps]:
        hand.learn(target)
        if target < c.steps:
            curve.append((hand.env_steps, hand.evaluate(PERIODIC["eval_episodes"], seed=2_000_000).mean_return))
    final = [r for r in hand.metrics if r["kind"] == "eval"][-1]
    curve.append((final["env_steps"], final["ret"]))
    agent = PlaNet(config=_debug(**PERIODIC))
    return hand, curve, agent, agent.learn()


def test_periodic_evaluations_are_eval_rows_equal_to_the_old_hand_loop(periodic):
    hand, curve, agent, rows = periodic
    assert [(r["kind"], r["env_steps"], r.get("final")) for r in rows] == [
        ("seed", 100, None), ("seed", 200, None), ("eval", 200, None), ("mpc", 300, None), ("mpc", 400, None),
        ("eval", 400, None), ("mpc", 500, None), ("mpc", 600, None), ("eval", 600, True)]
    assert [(r["env_steps"], r["ret"]) for r in rows if r["kind"] == "eval"] == curve  # the same numbers, exactly
    assert [r["ret"] for r in rows if r["kind"] != "eval"] == [r["ret"] for r in hand.metrics if r["kind"] != "eval"]
    for a, b in zip(agent.model.state_dict().values(), hand.model.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert len({r["ret"] for r in rows if r["kind"] == "eval"}) == 3  # the numbers are not all one value


def test_a_resumed_run_repeats_no_evaluation_and_keeps_its_checkpoint_history(periodic, tmp_path):
    _, _, _, rows = periodic
    run = tmp_path / "run"
    first = PlaNet(config=_debug(**PERIODIC, keep_every=200), run_dir=run, tensorboard=False)
    first.learn(200)  # stopped right after the evaluation at 200 env steps (a resume that forgot it would repeat
    # it at 300)
    first.close()
    assert [r["env_steps"] for r in first.metrics if r["kind"] == "eval"] == [200]
    again = PlaNet(ENV, run_dir=run, resume=True, tensorboard=False)
    got = again.learn()
    again.close()
    assert [(r["kind"], r["env_steps"]) for r in got] == [(r["kind"], r["env_steps"]) for r in rows]
    assert [r["ret"] for r in got] == [r["ret"] for r in rows]  # resumed: the numbers of the uninterrupted run
    assert run.joinpath("metrics.csv").read_text().count(",eval,") == 3
    # the history: the checkpoint at the end of the episodes that reached 200, 400 and 600 env steps
    from recede.algos._run import checkpoint_names

    assert checkpoint_names(run) == ["latest", "at200", "at400", "at600"]
    state = json.loads((run / "checkpoints" / "at400" / "state.json").read_text())
    assert state["env_steps"] == 400 and state["metrics_rows"][-1]["kind"] == "eval"
    early, late = load_agent(run, checkpoint="at200"), load_agent(run)
    assert type(early) is PlaNet and early.updates == 0 and late.updates == again.updates
    assert (early.env_steps, late.env_steps) == (200, again.env_steps)  # counted without the replay
    for a, b in zip(load_agent(run, checkpoint="at600").model.state_dict().values(),
                    late.model.state_dict().values(), strict=True):
        assert torch.equal(a, b)  # the final evaluation trains nothing
    with pytest.raises(FileNotFoundError, match="no checkpoint 'at300'.*latest, at200, at400, at600"):
        load_agent(run, checkpoint="at300")
    with pytest.raises(ValueError, match="checkpoint must be the name"):
        load_agent(run, checkpoint="../run")
    res = CliRunner().invoke(cli, ["eval", str(run), "--checkpoint", "at400", "--episodes", "1", "--max-steps", "3"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output.strip().splitlines()[-1])["checkpoint"] == "at400"
    res = CliRunner().invoke(cli, ["eval", str(run), "--checkpoint", "at300"])
    assert res.exit_code == 2 and "--checkpoint" in res.output and "at200, at400" in res.output


def test_a_nan_loss_stops_the_run_naming_the_loss_and_the_update(trained):
    agent, _ = trained
    copy = PlaNet(config=agent.config)  # the fixture's agent stays untouched
    copy.buffer = agent.buffer
    with torch.no_grad():
        copy.model._reward[-1].bias.fill_(float("nan"))
    with pytest.raises(NonFiniteLossError, match=r"PlaNet: the (loss|reward_loss) is nan at update 0"):
        copy.update()


def test_the_video_is_real_reconstructed_and_predicted_side_by_side(trained, tmp_path):
    from PIL import Image

    agent, _ = trained
    res = agent.evaluate(1, video=tmp_path / "v.gif", max_steps=12)
    im = Image.open(res.video)
    s = im.size[1]
    assert im.size[0] == 3 * s + 2 * (s // agent.config.image_size) and im.n_frames == 13


def test_cli_train_eval_video_resume_and_refusal(tmp_path):
    from PIL import Image

    run, gif = tmp_path / "D", tmp_path / "D" / "v.gif"
    train = ["train", "planet", "--preset", "debug", "--env", ENV, "--no-tensorboard", "--out", str(run)]
    res = CliRunner().invoke(cli, [*train, "--steps", "300"])
    assert res.exit_code == 0, res.output
    record = json.loads(res.output.strip().splitlines()[-1])
    assert record["env_steps"] == 300 and np.isfinite(record["eval_return"]) and record["algo"] == "planet"
    res = CliRunner().invoke(cli, ["eval", str(run), "--episodes", "1", "--video", str(gif)])
    assert res.exit_code == 0, res.output
    im = Image.open(gif)
    assert im.size[0] > 3 * im.size[1]  # three panels wide
    res = CliRunner().invoke(cli, [*train, "--resume", "--steps", "400"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output.strip().splitlines()[-1])["env_steps"] == 400
    res = CliRunner().invoke(cli, [*train, "--resume", "--samples", "64"])
    assert res.exit_code == 2 and "--samples" in res.output and "saved" in res.output
    res = CliRunner().invoke(cli, ["play", str(run)])
    assert res.exit_code == 2 and "board game" in res.output


def _random_episodes(env, n, seed):
    rng = np.random.default_rng(seed)
    obs, act, rew = [], [], []
    for i in range(n):
        o, _ = env.reset(seed=10_000 + seed + i)
        os_, as_, rs, done = [o], [], [], False
        while not done:
            u = rng.uniform(env.action_space.low, env.action_space.high).astype(np.float32)
            o, r, term, trunc, _ = env.step(u)
            os_.append(o), as_.append(u), rs.append(r)
            done = term or trunc
        obs.append(np.stack(os_)), act.append(np.stack(as_)), rew.append(np.array(rs))
    return np.stack(obs), np.stack(act), np.stack(rew)


def _learning_ratios(seed):
    """(untrained, trained) ratio of the MSE of the 1-3 step open-loop reward prediction to the constant guess's."""
    agent = PlaNet(config=_debug(seed=seed, seed_episodes=8, steps=800, batch_size=16, chunk_length=16,
                                 max_episode_steps=None, final_eval_episodes=0))
    agent.learn()
    obs, act, rew = _random_episodes(agent.make_env(), 4, seed=seed)
    constant = float(np.mean([e.reward.mean() for e in agent.buffer]))

    def ratio():
        tr = trust_horizon(agent.model, obs, act, rew, horizon=3, stride=5, constant=constant)
        return float(np.mean(np.array(tr["mse"]) / np.array(tr["mse_constant"])))

    before = ratio()
    for _ in range(500):
        agent.update()
    return before, ratio()


def test_planet_learns_the_pixel_pendulum_end_to_end():
    """From 8 random episodes of 16 x 16 frames and 500 updates: on 4 held-out random episodes, the reward the
    prior predicts 1-3 steps open-loop from a 5-frame posterior beats the best constant guess (the training
    mean) by far. Ratios of mean squared errors measured with this protocol (seed: untrained -> trained):
    0: 2.95 -> 0.30, 1: 2.72 -> 0.40, 2: 4.22 -> 0.33 (held-out episodes drawn with the seed)."""
    before, after = _learning_ratios(0)
    assert before > 1.5  # an untrained model does not meet the criterion
    assert after < 0.6
