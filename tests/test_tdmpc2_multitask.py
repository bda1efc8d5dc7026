"""Multi-task TD-MPC2 (issue 18): padding wrappers, the task embedding and action masks of the model, masks kept by
MPPI in every sample, a task's plans independent of the other tasks' embeddings, the round-robin training loop,
persistence, and the CLI (train / eval --task / resume) on two tasks of different embodiments.

The one-task model's behaviour is pinned by ``tests/test_tdmpc2_golden.py``.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from recede import CEM, MPC, MPPI, TDMPC2, TDMPC2Model, TDMPC2ModelConfig, WorldModel, tdmpc2_preset
from recede.algos import TDMPC2Config, heuristic_discount, tdmpc2_planner
from recede.cli import cli
from recede.envs import PadAction, ZeroPadObservation, make, pad_env
from recede.models import TDMPC2_SIZES

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# two embodiments without dm_control: the same action size (no mask), different observation sizes (4 and 2)
CLASSIC = "cartpole-balance,MountainCarContinuous-v0"
# two embodiments of different observation (4, 6) and action (1, 2) sizes
MIXED = "cartpole-balance,dmc:reacher-easy"


def mt_model(action_dims=(1, 3), *, tasks=("a", "b"), obs_dim=5, action_dim=3, **kw) -> TDMPC2Model:
    cfg = TDMPC2ModelConfig(obs_dim=obs_dim, action_dim=action_dim, tasks=tasks, action_dims=action_dims,
                            **{**TDMPC2_SIZES["debug"], **kw})
    return TDMPC2Model(cfg).eval()


def mt_agent(env: str = MIXED, **kw) -> TDMPC2:
    if "dmc:" in env:
        pytest.importorskip("dm_control")
    torch.manual_seed(0)
    cfg = tdmpc2_preset(env, "debug", **{"steps": 120, "seed_steps": 40, "max_episode_steps": 20, **kw})
    return TDMPC2(config=cfg)


# ---------------------------------------------------------------------------------------------- env padding
def test_padding_wrappers_zero_pad_observations_and_pass_the_first_action_dims():
    env = pad_env(make("cartpole-balance"), obs_dim=7, action_dim=3)
    assert env.observation_space.shape == (7,) and env.action_space.shape == (3,)
    obs, _ = env.reset(seed=0)
    raw, _ = make("cartpole-balance").reset(seed=0)
    np.testing.assert_array_equal(obs[:4], raw)
    assert (obs[4:] == 0).all()
    seen = []
    inner = env.env.env if isinstance(env, PadAction) else None
    assert isinstance(env, PadAction) and isinstance(env.env, ZeroPadObservation) and inner is not None
    orig = inner.step
    inner.step = lambda a: (seen.append(np.asarray(a)), orig(a))[1]
    obs2, *_ = env.step(np.array([0.5, 0.9, -0.9], np.float32))
    assert seen[0].shape == (1,) and seen[0][0] == np.float32(0.5) and obs2.shape == (7,) and (obs2[4:] == 0).all()
    np.testing.assert_array_equal(env.action_mask, [True, False, False])
    assert pad_env(make("cartpole-balance"), obs_dim=4, action_dim=1).__class__.__name__ != "PadAction"
    with pytest.raises(ValueError, match="size must be an int >= the observation size 4"):
        ZeroPadObservation(make("cartpole-balance"), 3)
    with pytest.raises(ValueError, match="actions must have shape"):
        env.step(np.zeros(2, np.float32))


# ---------------------------------------------------------------------------------------------- the model
def test_one_task_model_is_the_old_model_and_its_own_tasks_model():
    one = TDMPC2Model(TDMPC2ModelConfig(obs_dim=5, action_dim=3, **TDMPC2_SIZES["debug"]))
    named = TDMPC2Model(TDMPC2ModelConfig(obs_dim=5, action_dim=3, tasks=("a",), **TDMPC2_SIZES["debug"]))
    shapes = {k: v.shape for k, v in one.state_dict().items()}
    assert shapes == {k: v.shape for k, v in named.state_dict().items()}
    assert "_task_emb.weight" not in shapes and one.for_task(0) is one and named.for_task("a") is named
    for a, b in zip(one.parameters(), named.parameters(), strict=True):
        assert torch.equal(a, b)
    multi = mt_model(obs_dim=5)
    mshapes = {k: v.shape for k, v in multi.state_dict().items()}
    assert set(mshapes) == set(shapes) | {"_task_emb.weight"}  # the mask is derived from the config, not saved
    d = TDMPC2_SIZES["debug"]["task_dim"]
    assert mshapes["_task_emb.weight"] == (2, d)
    assert mshapes["_encoder.0.weight"][1] == shapes["_encoder.0.weight"][1] + d
    assert mshapes["_dynamics.0.weight"][1] == shapes["_dynamics.0.weight"][1] + d
    assert mshapes["_pi.0.weight"][1] == shapes["_pi.0.weight"][1] + d
    assert multi._task_emb.max_norm == 1
    assert torch.equal(multi._action_masks, torch.tensor([[1.0, 0, 0], [1, 1, 1]]))


def test_model_config_and_task_errors_name_the_setting():
    with pytest.raises(ValueError, match="action_dims must have one entry per task"):
        TDMPC2ModelConfig(obs_dim=3, action_dim=2, tasks=("a", "b"), action_dims=(1,))
    with pytest.raises(ValueError, match=r"action_dims must be ints in \[1, action_dim=2\]"):
        TDMPC2ModelConfig(obs_dim=3, action_dim=2, tasks=("a", "b"), action_dims=(1, 3))
    with pytest.raises(ValueError, match="distinct non-empty names"):
        TDMPC2ModelConfig(obs_dim=3, action_dim=2, tasks=("a", "a"))
    m = mt_model()
    with pytest.raises(ValueError, match=r"this model has 2 tasks \(a, b\): pass task="):
        m.encode(torch.zeros(2, 5))
    with pytest.raises(ValueError, match="unknown task 'c'; valid: a, b"):
        m.for_task("c")
    assert m.for_task("b").task == 1 and m.for_task(0).name == "a"


def test_masked_action_dims_are_exactly_zero_in_every_policy_sample():
    m = mt_model(action_dims=(1, 2))
    g = torch.Generator().manual_seed(0)
    z = m.encode(torch.randn(64, 5, generator=g), 0)
    task = torch.tensor([0, 1] * 32)
    for t in (0, "a", task):
        mu, sample, log_prob = m.pi(z, torch.Generator().manual_seed(1), t)
        rows0 = slice(None) if not isinstance(t, torch.Tensor) else task == 0
        assert torch.equal(mu[rows0][:, 1:], torch.zeros_like(mu[rows0][:, 1:]))
        assert torch.equal(sample[rows0][:, 1:], torch.zeros_like(sample[rows0][:, 1:]))
        assert (sample[rows0][:, 0] != 0).all()
    rows1 = task == 1
    assert torch.equal(sample[rows1][:, 2], torch.zeros(32)) and (sample[rows1][:, 1] != 0).all()
    # the log-probability covers the task's own dims only: task 0's is that of its first dim's tanh-Gaussian
    c = m.config
    raw_mu, raw_log_std = m._pi(m._cat(z, 0)).chunk(2, -1)
    log_std = c.log_std_min + 0.5 * (c.log_std_max - c.log_std_min) * (torch.tanh(raw_log_std[:, 0]) + 1)
    eps = torch.randn(z.shape[0], 3, generator=torch.Generator().manual_seed(1))[:, 0]
    a0 = torch.tanh(raw_mu[:, 0] + eps * log_std.exp())
    want = -0.5 * eps ** 2 - log_std - 0.9189385175704956 - torch.log(torch.relu(1 - a0 ** 2) + 1e-6)
    _, s0, lp0 = m.pi(z, torch.Generator().manual_seed(1), 0)
    torch.testing.assert_close(s0[:, 0], a0)
    torch.testing.assert_close(lp0, want)
    torch.testing.assert_close(m.task_action_share(task)[:2], torch.tensor([1 / 3, 2 / 3]))  # A_task / A


class _Recorder:
    """Every action a model view is asked to imagine (step and reward), to check the masked dims of each."""

    def __init__(self, view: WorldModel) -> None:
        self.seen: list[torch.Tensor] = []
        for name in ("step", "reward"):
            orig = getattr(view, name)

            def spy(*args, _orig=orig):
                self.seen.append(args[1].detach().clone())
                return _orig(*args)

            object.__setattr__(view, name, spy)


@pytest.mark.parametrize("execute", ["mean", "sample"])
def test_masked_action_dims_are_exactly_zero_in_every_plan_sample(execute):
    m = mt_model(action_dims=(1, 3))
    view = m.for_task("a")
    rec = _Recorder(view)
    stats = []
    planner = MPPI(horizon=3, samples=32, iterations=3, elites=8, temperature=2.0, noise_std=2.0, action_low=-1.0,
                   action_high=1.0, action_dim=3, update_std=True, policy_samples=6, execute=execute,
                   callback=lambda i, info: stats.append((info["mean"].clone(), info["std"].clone())))
    mpc = MPC(view, planner, discount=0.95)
    obs = torch.randn(4, 5, generator=torch.Generator().manual_seed(0))
    for _ in range(3):  # three control steps: fresh and shifted warm starts
        r = mpc.plan(obs)
        for x in (r.action, r.actions, r.plan.state.mean, r.plan.state.std):
            assert torch.equal(x[..., 1:], torch.zeros_like(x[..., 1:]))
        assert (r.plan.state.std[..., 0] > 0).all()
        obs = obs + 0.1
    assert len(rec.seen) > 3 * 3 * 3 * 2  # candidates of every iteration, policy proposals included
    for a in rec.seen:
        assert a.shape[-1] == 3 and torch.equal(a[..., 1:], torch.zeros_like(a[..., 1:]))
        assert (a[..., 0] != 0).any()
    for mean, std in stats:
        assert torch.equal(mean[..., 1:], torch.zeros_like(mean[..., 1:]))
        assert torch.equal(std[..., 1:], torch.zeros_like(std[..., 1:]))


def test_a_tasks_plan_does_not_change_when_another_tasks_embedding_row_is_perturbed():
    m = mt_model(action_dims=(1, 2, 3), tasks=("a", "b", "c"))
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():  # a model whose rewards and values are not yet all 0 (its zero-initialised heads)
        for p in m.parameters():
            p.copy_(0.3 * torch.randn(p.shape, generator=g))

    def plan(task: str):
        planner = tdmpc2_planner(TDMPC2Config(env="x", samples=32, policy_samples=4, elites=8, iterations=2), 3)
        r = MPC(m.for_task(task), planner, discount=0.95).plan(torch.linspace(-1, 1, 10).reshape(2, 5))
        return r.actions, r.predicted_return

    before = plan("a")
    with torch.no_grad():
        m._task_emb.weight[1] += 0.5 * torch.randn(m.config.task_dim, generator=torch.Generator().manual_seed(3))
        m._task_emb.weight[2] *= -1
    after = plan("a")
    assert torch.equal(before[0], after[0]) and torch.equal(before[1], after[1])
    with torch.no_grad():  # and the test can fail: perturbing the task's own row changes its plan
        m._task_emb.weight[0] += 0.5
    assert not torch.equal(plan("a")[0], before[0])


# ---------------------------------------------------------------------------------------------- planners
class _MaskedBandit(WorldModel):
    """A generic model with the ``action_mask`` capability: row ``b`` may act through its first ``b + 1`` dims."""

    def step(self, state, action):
        return state

    def reward(self, state, action, next_state):
        return -((action - 0.5) ** 2).sum(-1)

    def action_mask(self, state):
        a = torch.arange(3, device=state.device)
        return (a[None, :] <= state[..., 0].long()[..., None]).float()


def test_mppi_keeps_a_generic_per_row_action_mask_and_other_planners_refuse_one():
    states = torch.tensor([[0.0], [1.0], [2.0]])
    planner = MPPI(horizon=2, samples=64, iterations=3, action_low=-1.0, action_high=1.0, action_dim=3, seed=0)
    r = MPC(_MaskedBandit(), planner, discount=1.0, terminal_value=False).plan(states)
    mask = torch.tensor([[1.0, 0, 0], [1, 1, 0], [1, 1, 1]])
    assert torch.equal(r.actions * (1 - mask[:, None]), torch.zeros_like(r.actions))
    assert (r.actions[mask[:, None].expand_as(r.actions) > 0] > 0).all()  # the used dims go towards 0.5
    with pytest.raises(ValueError, match="CEM does not keep an action mask"):
        MPC(_MaskedBandit(), CEM(horizon=2, samples=16, elites=4, action_low=-1.0, action_high=1.0, action_dim=3),
            terminal_value=False).plan(states)
    with pytest.raises(ValueError, match="action_mask holds action dims at 0, outside the bounds"):
        MPC(_MaskedBandit(), MPPI(horizon=2, samples=8, action_low=0.2, action_high=1.0, action_dim=3),
            terminal_value=False).plan(states)


# ---------------------------------------------------------------------------------------------- the agent
def test_multitask_agent_builds_one_model_with_per_task_discounts_and_sizes():
    agent = mt_agent(CLASSIC, max_episode_steps=None)
    assert agent.tasks == ("cartpole-balance", "MountainCarContinuous-v0")
    assert (agent.obs_dims, agent.action_dims, agent.obs_dim, agent.action_dim) == ((4, 2), (1, 1), 4, 1)
    assert agent.episode_limits == (200, 999)
    assert agent.discounts == (heuristic_discount(200), heuristic_discount(999)) and agent.discounts[0] < 0.99
    for mpc, d in zip(agent.mpcs, agent.discounts, strict=True):
        assert mpc.objective.discount == d
    assert agent.model_config.tasks == agent.tasks and agent.model_config.action_dims == (1, 1)
    assert agent.seed_steps == 40  # the debug preset's; by default sum(max(1000, 5 episodes)) over the tasks
    unlimited = tdmpc2_preset(CLASSIC, "debug", seed_steps=None, max_episode_steps=None)
    assert TDMPC2(config=unlimited).seed_steps == max(1000, 5 * 200) + max(1000, 5 * 999)
    assert tdmpc2_preset(CLASSIC, "small").steps == 2 * tdmpc2_preset("cartpole-balance", "small").steps
    for bad, match in [("cartpole-balance,cartpole-balance", "more than once"), ("cartpole-balance,", "blanks")]:
        with pytest.raises(ValueError, match=match):
            TDMPC2Config(env=bad)
    with pytest.raises(ValueError, match="one entry per task"):
        TDMPC2Config(env=CLASSIC, action_repeat=[2])
    with pytest.raises(ValueError, match="unknown environment 'nope'"):
        TDMPC2(config=tdmpc2_preset("cartpole-balance,nope", "debug"))
    with pytest.raises(ValueError, match="pass task= one of cartpole-balance, MountainCarContinuous-v0"):
        agent.evaluate(1)
    with pytest.raises(ValueError, match="unknown task 'x'"):
        agent.for_task("x")


def test_multitask_training_round_robin_tagged_replay_masked_actions_and_batches_across_tasks(monkeypatch):
    agent = mt_agent(MIXED)
    seen = {}
    real = agent._losses

    def spy(*args, **kwargs):
        seen.setdefault("task", []).append(kwargs["task"].clone())
        seen.setdefault("discount", []).append(kwargs["discount"].clone())
        return real(*args, **kwargs)

    agent._losses = spy
    rows = agent.learn()
    tasks = [e.info["task"] for e in agent.buffer]
    assert tasks == [i % 2 for i in range(len(tasks))] and len(tasks) >= 3  # round-robin from task 0
    for e in agent.buffer:
        assert e.obs.shape[1] == 6 and e.action.shape[1] == 2
        if e.info["task"] == 0:  # cartpole: padded observation and action dims are exactly zero, seed or planned
            assert (e.obs[:, 4:] == 0).all() and (e.action[:, 1:] == 0).all()
    assert {e.info["kind"] for e in agent.buffer if e.info["task"] == 0} == {"seed", "mpc"}
    train = [r for r in rows if r["kind"] != "eval"]
    assert [r["task"] for r in train] == [agent.tasks[t] for t in tasks]
    final = [r for r in rows if r.get("final")]
    assert [r["task"] for r in final] == list(agent.tasks)
    # env steps count each task's action repeat (cartpole 1, dmc 2)
    assert agent.env_steps == sum(len(e) * (1 if e.info["task"] == 0 else 2) for e in agent.buffer) >= 120
    batch_tasks = torch.cat(seen["task"])
    assert set(batch_tasks.tolist()) == {0, 1}  # batches are drawn across the tasks
    d = torch.tensor(agent.discounts)
    for t, disc in zip(seen["task"], seen["discount"], strict=True):
        assert torch.equal(disc, d[t])


def test_multitask_save_load_plans_the_same_and_a_task_agent_acts_in_its_own_sizes(tmp_path):
    agent = mt_agent(MIXED)
    agent.learn()
    agent.save(tmp_path / "agent")
    twin = TDMPC2.load(tmp_path / "agent")
    assert twin.tasks == agent.tasks
    for name, a_dim, o_dim in (("cartpole-balance", 1, 4), ("dmc:reacher-easy", 2, 6)):
        mine, theirs = agent.for_task(name), twin.for_task(name)
        env = mine.make_env()
        assert env.observation_space.shape == (o_dim,) and env.action_space.shape == (a_dim,)
        obs, _ = env.reset(seed=1)
        mine.reset(0)
        theirs.reset(0)
        for _ in range(2):
            a1, a2 = mine.act(obs, explore=True), theirs.act(obs, explore=True)
            assert a1.shape == (a_dim,)
            np.testing.assert_array_equal(a1, a2)
            obs, *_ = env.step(a1)
        assert mine.evaluate(1, seed=3) == agent.evaluate(1, seed=3, task=name)


def test_each_tasks_std_floor_falls_with_its_own_env_steps_and_a_loaded_agent_continues_it(tmp_path):
    agent = mt_agent(MIXED, std_min_start=0.5, std_min=0.1, std_min_decay_steps=400)
    agent.learn()
    steps = agent.task_env_steps()
    assert sum(steps) == agent.env_steps and steps[0] != steps[1]  # cartpole's repeat 1, reacher's 2
    for i, name in enumerate(agent.tasks):
        assert agent.std_floor(name) == pytest.approx(0.5 - 0.4 * steps[i] / 400)
        agent.act(agent.make_env(task=i).reset(seed=0)[0], task=i)
        assert agent.planners[i].std_min == agent.std_floor(i)  # the task's planning uses its own floor
    with pytest.raises(ValueError, match="pass task="):
        agent.std_floor()
    agent.save(tmp_path / "agent")
    twin = TDMPC2.load(tmp_path / "agent")  # no replay data: each task's floor continues from its own count
    assert [twin.std_floor(i) for i in range(2)] == [agent.std_floor(i) for i in range(2)]


def test_the_policy_prior_of_a_task_acts_in_its_own_dims_with_its_mask_and_embedding():
    agent = mt_agent(MIXED)
    agent.learn()
    obs = np.linspace(-1, 1, 6, dtype=np.float32)  # a reacher-sized observation; cartpole's is its first 4
    for name, o_dim, a_dim in (("cartpole-balance", 4, 1), ("dmc:reacher-easy", 6, 2)):
        padded = agent.act(obs[:o_dim], plan=False, task=name)
        assert padded.shape == (2,) and np.all(padded[a_dim:] == 0)  # the mask: padded dims exactly 0
        i = agent.tasks.index(name)
        z = agent.model.encode(torch.as_tensor(np.pad(obs[:o_dim], (0, 6 - o_dim))), i)
        torch.testing.assert_close(torch.as_tensor(padded), agent.model.pi(z, None, i)[0])
        own = agent.for_task(name).act(obs[:o_dim], plan=False)
        assert own.shape == (a_dim,)
        np.testing.assert_array_equal(own, padded[:a_dim])
        sampled = agent.act(obs[:o_dim], plan=False, explore=True, task=name)
        assert np.all(sampled[a_dim:] == 0) and not np.array_equal(sampled, padded)
    # the two tasks' priors differ on the same (padded) observation: each sees its own embedding
    a, b = (agent.act(obs[:4], plan=False, task=t)[:1] for t in ("cartpole-balance", "dmc:reacher-easy"))
    assert not np.array_equal(a, b)
    assert agent.for_task("cartpole-balance").evaluate(1, seed=2, plan=False) == \
        agent.evaluate(1, seed=2, task="cartpole-balance", plan=False)


@pytest.mark.parametrize("ablation", [dict(action_mask=False), dict(action_mask="policy"), dict(task_dim=0)])
def test_ablations_train(ablation):
    agent = mt_agent(MIXED, steps=80, **ablation)
    mask = ablation.get("action_mask", True)
    assert (agent.model._task_emb is None) == ("task_dim" in ablation)
    assert (agent.model._action_masks is None) == (mask is False)  # "policy": the model's policy is masked
    # the planners see a mask only with the whole mask; "policy" leaves MPPI's samples free
    assert all((mpc.model.action_mask is None) == (mask is not True) for mpc in agent.mpcs)
    rows = agent.learn()
    assert agent.updates > 0 and all(np.isfinite(r["ret"]) for r in rows)
    padded = [e.action[:, 1:] for e in agent.buffer if e.info["task"] == 0]  # cartpole's padded action dim
    assert all((a == 0).all() for a in padded) == (mask is True)  # free in the replay (seed and planned) otherwise
    obs = np.zeros(4, np.float32)
    sampled = agent.act(obs, plan=False, explore=True, task=0)
    assert (sampled[1:] == 0).all() == (mask is not False)  # the policy's own mask
    assert (agent.act(obs, explore=True, task=0)[1:] == 0).all() == (mask is True)


def test_a_bad_action_mask_setting_is_refused_by_name():
    for bad in ("plan", 1, None):
        with pytest.raises(ValueError, match="action_mask"):
            tdmpc2_preset(MIXED, "debug", action_mask=bad)


def test_a_per_task_q_scale_tracks_each_tasks_range_and_divides_each_sample_by_its_own():
    from recede.algos.tdmpc2 import RunningScale

    shared, per_task = RunningScale(1.0), RunningScale(1.0, tasks=3)
    task = torch.tensor([0, 0, 0, 1, 1, 1] * 10)
    q = torch.where(task == 0, torch.linspace(0, 100, 60), torch.linspace(0, 1, 60))
    shared.update(q)
    per_task.update(q, task)
    assert shared.value.shape == () and per_task.value.shape == (3,)
    assert per_task.value[0] > 50 * per_task.value[1] > 0 and per_task.value[2] == 1  # task 2 absent: unmoved
    torch.testing.assert_close(per_task(q, task), q / per_task.value[task])
    torch.testing.assert_close(shared(q), q / shared.value)
    with pytest.raises(ValueError, match="needs each sample's task"):
        per_task.update(q)


def test_a_per_task_q_scale_trains_saves_and_resumes_and_a_bad_one_is_named(tmp_path):
    agent = mt_agent(MIXED, steps=80, q_scale="task")
    agent.learn()
    assert agent.scale.value.shape == (2,) and not torch.equal(agent.scale.value, torch.ones(2))
    agent.save(tmp_path / "agent")
    torch.testing.assert_close(TDMPC2.load(tmp_path / "agent").scale.value, agent.scale.value)
    assert mt_agent(MIXED, steps=80).scale.value.shape == ()  # TD-MPC2's shared scale is the default
    with pytest.raises(ValueError, match="q_scale must be 'shared' or 'task'"):
        mt_agent(MIXED, q_scale="tasks")


# ---------------------------------------------------------------------------------------------- the CLI
def test_task_sampling_gives_each_task_an_equal_share_of_the_batch_and_a_bad_one_is_named():
    agent = mt_agent(MIXED, steps=80, task_sampling="tasks")
    agent.learn()
    lengths = {0: 0, 1: 0}
    for e in agent.buffer:  # the tasks' episodes differ in length (cartpole 20 agent steps, reacher 10)
        lengths[e.info["task"]] += len(e) - agent.config.horizon + 1
    assert lengths[0] != lengths[1]
    w = agent._task_weights()
    share = [sum(w[i] * (len(e) - agent.config.horizon + 1) for i, e in enumerate(agent.buffer)
                 if e.info["task"] == t) for t in (0, 1)]
    np.testing.assert_allclose(share, [1.0, 1.0])
    agent.config = dataclasses.replace(agent.config, batch_size=4000)
    *_, task = agent._batch()
    assert abs(float(task.float().mean()) - 0.5) < 0.03  # half the batch from each task
    assert mt_agent(MIXED)._task_weights() is None  # the default draws every stored window alike
    with pytest.raises(ValueError, match="task_sampling must be 'transitions' or 'tasks'"):
        mt_agent(MIXED, task_sampling="task")


def _cli(*args: str):
    return CliRunner().invoke(cli, list(args))


def test_cli_train_eval_resume_a_two_task_run(tmp_path):
    pytest.importorskip("dm_control")
    run = tmp_path / "run"
    base = ["train", "tdmpc2", "--env", MIXED, "--preset", "debug", "--seed-steps", "40", "--set",
            "max_episode_steps=20", "--no-tensorboard"]
    res = _cli(*base, "--steps", "100", "--out", str(run))
    assert res.exit_code == 0, res.output
    record = json.loads(res.stdout.strip().splitlines()[-1])
    assert record["tasks"] == ["cartpole-balance", "dmc:reacher-easy"] and record["action_repeats"] == [1, 2]
    assert set(record["eval_returns"]) == set(record["tasks"]) == set(record["final_eval_returns"])
    config = json.loads((run / "config.json").read_text())
    assert config["config"]["env"] == MIXED and config["tasks"] == record["tasks"]
    rows = (run / "metrics.csv").read_text().splitlines()
    assert rows[0].split(",").count("task") == 1 and sum(",True" in r for r in rows) == 2  # final row per task
    # eval: one task at a time, named
    ev = _cli("eval", str(run), "--episodes", "1", "--task", "dmc:reacher-easy")
    assert ev.exit_code == 0, ev.output
    out = json.loads(ev.stdout.strip().splitlines()[-1])
    assert (out["env"], out["task"], out["action_repeat"]) == ("dmc:reacher-easy", "dmc:reacher-easy", 2)
    missing = _cli("eval", str(run), "--episodes", "1")
    assert missing.exit_code == 2 and "evaluate one with --task NAME" in missing.output
    assert "cartpole-balance, dmc:reacher-easy" in missing.output
    bad = _cli("eval", str(run), "--episodes", "1", "--task", "dmc:walker-walk")
    assert bad.exit_code == 2 and "unknown task 'dmc:walker-walk'" in bad.output
    # resume: continues from the stored episodes, round-robin going on
    again = _cli("train", "tdmpc2", "--out", str(run), "--resume", "--steps", "160", "--no-tensorboard")
    assert again.exit_code == 0, again.output
    agent = TDMPC2.load(run)
    resumed = json.loads(again.stdout.strip().splitlines()[-1])
    assert resumed["resumed"] and resumed["env_steps"] >= 160 and resumed["updates"] > record["updates"]
    from recede.data import ReplayBuffer

    tasks = [e.info["task"] for e in ReplayBuffer(run / "replay")]
    assert tasks == [i % 2 for i in range(len(tasks))]
    assert agent.tasks == tuple(record["tasks"])


def test_cli_names_a_bad_task_list(tmp_path):
    res = _cli("train", "tdmpc2", "--env", "cartpole-balance,nope", "--preset", "debug", "--no-tensorboard")
    assert res.exit_code == 2 and "unknown environment 'nope' in --env 'cartpole-balance,nope'" in res.output
    res = _cli("train", "tdmpc2", "--env", "cartpole-balance,cartpole-balance", "--preset", "debug",
               "--no-tensorboard", "--out", str(tmp_path / "run"))
    assert res.exit_code == 2 and "more than once" in res.output
    res = _cli("train", "tdmpc2", "--env", CLASSIC, "--preset", "debug", "--action-repeat", "2,x")
    assert res.exit_code == 2 and "comma-separated ints" in res.output


def test_the_multitask_example_runs(tmp_path, monkeypatch, capsys):
    pytest.importorskip("dm_control")
    import runpy
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / "tdmpc2_multitask.py"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(script)])
    runpy.run_path(str(script), run_name="__main__")
    assert "dmc:reacher-easy: return" in capsys.readouterr().out
    monkeypatch.setattr(sys, "argv", [str(script), "runs/example-tdmpc2-multitask", "dmc:cartpole-balance"])
    runpy.run_path(str(script), run_name="__main__")
    assert "dmc:cartpole-balance: return" in capsys.readouterr().out


def test_the_multitask_benchmark_runs_ablates_and_reports_at_debug_size(tmp_path, monkeypatch):
    pytest.importorskip("dm_control")
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "tdmpc2_multitask.py"
    spec = importlib.util.spec_from_file_location("tdmpc2_multitask_benchmark", script)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    # the one-task figures the report sets beside (benchmarks/results/tdmpc2.json's groups)
    (tmp_path / "tdmpc2.json").write_text(json.dumps({"settings": [
        dict(task="balance", action_repeat=2, seed_steps=None, tau=0.05, execute="mean", other="–", seeds=[0, 1, 2],
             mean_return=950.4),
        dict(task="reacher", action_repeat=4, seed_steps=None, tau=0.05, execute="mean",
             other="lr=0.001, std_min_start=0.5", seeds=[0, 1, 2, 3, 4], mean_return=596.7)]}))
    results = {}
    # the full model (a per-task first encoder layer, the default), an ablation of it, and TD-MPC2's shared layer
    for ablation, first in (("none", "per task"), ("no-mask", "per task"), ("none", "shared")):
        settings = {"seed_steps": 30, "max_episode_steps": 20, **({"per_task_input": False} if first == "shared"
                                                                   else {})}
        res = bench.run(("balance", "reacher"), 0, 160, ablation=ablation, preset="debug", final_eval=1,
                        settings=settings)
        assert res["config"]["action_repeat"] == [2, 4] and res["config"]["lr"] == 1e-3
        assert res["config"]["action_mask"] == (ablation == "none")
        assert bench.per_task_input(res) == (first == "per task")
        assert set(res["per_task"]) == {"balance", "reacher"} and res["updates"] > 0
        for key, repeat in (("balance", 2), ("reacher", 4)):
            mine = res["per_task"][key]
            assert mine["action_repeat"] == repeat and len(mine["final_eval_returns"]) == 1
            assert res["per_task"][key]["env_steps"] >= 80
        path = bench.result_file(res)
        # a per-task first layer is in the name, the default or given; the shared layer's results keep their names
        marker = "_per_task_inputTrue" if first == "per task" else ""
        name = f"tdmpc2_multitask_balance+reacher_{ablation}_max_episode_steps20{marker}_seed_steps30_debug_s0.json"
        assert path.name == name
        bench.atomic_write_json(path, res)
        if ablation == "none" and first == "per task":  # a result of the floor before b4e0545: a row of its own
            bench.atomic_write_json(path.with_name(path.name.replace("_s0", "_floorall_s0")),
                                    {**res, "std_floor_clock": "all tasks"})
        results[ablation, first] = res
    # a result made before the option existed (none in its config) had the shared layer
    legacy = json.loads(json.dumps(results["none", "shared"]))
    del legacy["config"]["per_task_input"]
    assert not bench.per_task_input(legacy)
    assert bench.result_file(legacy) == bench.result_file(results["none", "shared"])
    # an ablation seed the full model lacks counts in the ablation's mean but not in its paired cost
    lone = json.loads(json.dumps(results["no-mask", "per task"]))
    lone["seed"] = 1
    for key in lone["per_task"]:
        lone["per_task"][key]["final_return"] = 12345.0
    bench.atomic_write_json(bench.result_file(lone), lone)
    bench.report()
    md = (tmp_path / "tdmpc2_multitask.md").read_text()
    table = json.loads((tmp_path / "tdmpc2_multitask.json").read_text())["runs"]
    old = [t for t in table if bench.OLD_FLOOR in t["other"]]
    assert len(old) == 2 and all(t["ablation"] == "none" for t in old) and bench.OLD_FLOOR in md
    table = [t for t in table if t not in old]
    assert {(t["ablation"], t["first_layer"], t["task"]) for t in table} == {
        (a, f, k) for a, f in results for k in ("balance", "reacher")}
    # per_task_input is the first-layer column, not another setting
    assert {t["other"] for t in table} == {"max_episode_steps=20, seed_steps=30"}
    assert all(t["single_task"] in (950.4, 596.7) for t in table)
    for t in table:
        if t["ablation"] == "no-mask":  # against the full model of its first layer
            full, ablated = (results[a, "per task"]["per_task"][t["task"]]["final_return"] for a in ("none", "no-mask"))
            assert t["seeds"] == [0, 1] and t["mean_return"] == pytest.approx((ablated + 12345.0) / 2)
            assert t["cost_seeds"] == [0] and t["cost"] == pytest.approx(full - ablated)
        elif t["first_layer"] == "shared":  # the shared layer's cost: the per-task layer's return minus its own
            full, shared = (results["none", f]["per_task"][t["task"]]["final_return"] for f in ("per task", "shared"))
            assert t["cost_seeds"] == [0] and t["cost"] == pytest.approx(full - shared)
        else:
            assert t["cost"] is None
    assert "| no-mask |" in md and "(seeds 0)" in md and (tmp_path / "tdmpc2_multitask.png").is_file()


def test_the_multitask_benchmark_run_is_durable_and_resumes_where_it_stopped(tmp_path):
    pytest.importorskip("dm_control")
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "tdmpc2_multitask.py"
    spec = importlib.util.spec_from_file_location("tdmpc2_multitask_benchmark", script)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    kw = dict(preset="debug", settings={"seed_steps": 30, "max_episode_steps": 20}, run_dir=tmp_path / "run")
    first = bench.run(("balance", "reacher"), 0, 120, time_limit_min=1e-9, final_eval=0, **kw)  # stops after 1 ep
    assert first["stopped_early"] and 0 < first["env_steps"] < 240 and first["resumed_at_env_steps"] == 0
    # a kill in reacher's first episode: its 3 steps so far stay in the replay, marked interrupted, without a row
    from recede.data import ReplayBuffer

    writer = ReplayBuffer(tmp_path / "run" / "replay").start_episode(
        np.zeros(6, np.float32), info={"kind": "seed", "episode": 1, "task": 1})
    for _ in range(3):
        writer.add(np.zeros(2, np.float32), 0.0, np.zeros(6, np.float32), False, False)
    del writer
    done = bench.run(("balance", "reacher"), 0, 120, final_eval=1, **kw)
    assert done["resumed_at_env_steps"] == first["env_steps"] + 3 * 4 and done["env_steps"] >= 240
    # each task's steps come from the replay, the interrupted episode's included: they add up to the run's
    assert sum(t["agent_steps"] for t in done["per_task"].values()) == done["agent_steps"]
    assert sum(t["env_steps"] for t in done["per_task"].values()) == done["env_steps"]
    assert not done["stopped_early"] and [r["episode"] for r in done["rows"]] == list(range(len(done["rows"])))
    # the report's wall time of a resumed run counts both calls' episodes, not only the last call's
    episodes_s = sum(r["episode_s"] for r in done["rows"] if r["kind"] != "eval")
    assert bench._train_s(done) == pytest.approx(episodes_s) and episodes_s > sum(
        r["episode_s"] for r in done["rows"][len(first["rows"]):] if r["kind"] != "eval")
    with pytest.raises(SystemExit, match="--run-dir .* other settings .*lr"):
        bench.run(("balance", "reacher"), 0, 120, final_eval=0, **{**kw, "settings": {**kw["settings"], "lr": 3e-4}})


def test_bounded_angles_reach_every_dmc_task_env_and_survive_save_and_load(tmp_path):
    agent = mt_agent(MIXED, bounded_angles=True)
    assert agent.obs_dims == (4, 7) and agent.obs_dim == 7  # reacher's shoulder as (cos, sin)
    agent.learn()
    agent.save(tmp_path / "agent")
    twin = TDMPC2.load(tmp_path / "agent")
    env = twin.for_task("dmc:reacher-easy").make_env()
    assert env.observation_space.shape == (7,)
    obs, _ = env.reset(seed=0)
    assert np.hypot(obs[0], obs[1]) == pytest.approx(1.0, abs=1e-5)
    assert twin.make_env(task="dmc:reacher-easy").observation_space.shape == (7,)
    with pytest.raises(ValueError, match="bounded_angles is a setting of the dmc:\\* tasks"):
        TDMPC2Config(env=CLASSIC, bounded_angles=True)
    with pytest.raises(ValueError, match="bounded_angles must be a bool"):
        TDMPC2Config(env=MIXED, bounded_angles="yes")


def test_per_task_input_gives_each_task_its_own_first_encoder_layer_and_rows_their_own_tasks():
    m = mt_model(per_task_input=True)
    shared = mt_model()
    first = m._encoder[0]
    assert tuple(first.weight.shape) == (2, shared._encoder[0].out_features, shared._encoder[0].in_features)
    # the other parameters are drawn as without the option (the per-task layer is made last)
    assert torch.equal(m._encoder[1].weight, shared._encoder[1].weight)
    assert torch.equal(m._dynamics[0].weight, shared._dynamics[0].weight)
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        first.weight.copy_(0.3 * torch.randn(first.weight.shape, generator=g))
    obs = torch.randn(3, 4, 5, generator=g)
    task = torch.tensor([0, 1, 1, 0])
    z = m.encode(obs, task)  # [3, 4, L]: a batch of rows of mixed tasks, as a training batch
    assert z.shape == (3, 4, m.config.latent_dim)
    for t in (0, 1):  # each row is its own task's encoding, as with an int task
        rows = task == t
        torch.testing.assert_close(z[:, rows], m.encode(obs[:, rows], t))
    # and the test can fail: task 1's layer changes task 1's rows only
    with torch.no_grad():
        first.weight[1] += torch.randn(first.weight[1].shape, generator=g)  # (a constant shift: LayerNorm's)
    z2 = m.encode(obs, task)
    assert torch.equal(z2[:, task == 0], z[:, task == 0]) and not torch.allclose(z2[:, task == 1], z[:, task == 1])
    # the encoder's parameters (the encoder's own learning rate) hold it
    assert any(p is first.weight for p in m.encoder_parameters())
    with pytest.raises(ValueError, match="per_task_input must be a bool"):
        mt_model(per_task_input=1)
    one = TDMPC2Model(TDMPC2ModelConfig(obs_dim=5, action_dim=3, per_task_input=True, **TDMPC2_SIZES["debug"]))
    assert isinstance(one._encoder[0], torch.nn.Linear)  # a one-task model: the same either way


def test_per_task_input_is_a_multi_task_runs_default_trains_saves_and_loads_and_a_one_task_run_refuses_it(tmp_path):
    agent = mt_agent(MIXED)  # the default (None): on in a multi-task run
    assert agent.config.per_task_input is None and agent.model.config.per_task_input
    assert mt_agent(MIXED, per_task_input=True).model.config.per_task_input
    before = agent.model._encoder[0].weight.detach().clone()
    agent.learn()
    assert not torch.equal(agent.model._encoder[0].weight, before)
    agent.save(tmp_path / "agent")
    twin = TDMPC2.load(tmp_path / "agent")
    assert twin.model.config.per_task_input
    torch.testing.assert_close(twin.model._encoder[0].weight, agent.model._encoder[0].weight)
    assert twin.evaluate(1, seed=3, task="dmc:reacher-easy") == agent.evaluate(1, seed=3, task="dmc:reacher-easy")
    # False: TD-MPC2's one shared first layer (the ablation); a one-task run has none either way
    shared = mt_agent(MIXED, per_task_input=False)
    assert not shared.model.config.per_task_input and isinstance(shared.model._encoder[0], torch.nn.Linear)
    assert not TDMPC2(config=tdmpc2_preset("cartpole-balance", "debug")).model.config.per_task_input
    # a run saved before the option existed (no per_task_input in its settings) had the shared layer: it loads so
    shared.save(tmp_path / "old")
    state = json.loads((tmp_path / "old" / "state.json").read_text())
    del state["config"]["per_task_input"]
    (tmp_path / "old" / "state.json").write_text(json.dumps(state))
    old = TDMPC2.load(tmp_path / "old")
    assert old.config.per_task_input is False and isinstance(old.model._encoder[0], torch.nn.Linear)
    torch.testing.assert_close(old.model._encoder[0].weight, shared.model._encoder[0].weight)
    with pytest.raises(ValueError, match="per_task_input is a setting of multi-task runs"):
        TDMPC2Config(env="cartpole-balance", per_task_input=True)
    with pytest.raises(ValueError, match="per_task_input must be None or a bool"):
        TDMPC2Config(env=MIXED, per_task_input="yes")


def test_three_tasks_of_three_embodiments_train_round_robin_in_their_own_sizes_and_reload(tmp_path):
    # cartpole (obs 4, act 1), cup-catch (8, 2) and the mountain car (2, 1): the largest task is not the first
    agent = mt_agent("cartpole-balance,dmc:cup-catch,MountainCarContinuous-v0", steps=150)
    assert (agent.obs_dims, agent.action_dims, agent.obs_dim, agent.action_dim) == ((4, 8, 2), (1, 2, 1), 8, 2)
    assert tuple(agent.model._encoder[0].weight.shape[:1]) == (3,)  # one first encoder layer per task
    agent.learn()
    tasks = [e.info["task"] for e in agent.buffer]
    assert tasks == [i % 3 for i in range(len(tasks))] and len(tasks) >= 4
    for e in agent.buffer:  # each task's padded dims are exactly zero in the replay, seed or planned
        o, a = agent.obs_dims[e.info["task"]], agent.action_dims[e.info["task"]]
        assert e.obs.shape[1] == 8 and (e.obs[:, o:] == 0).all() and (e.action[:, a:] == 0).all()
    agent.save(tmp_path / "agent")
    twin = TDMPC2.load(tmp_path / "agent")
    for name, o_dim, a_dim in (("cartpole-balance", 4, 1), ("dmc:cup-catch", 8, 2), ("MountainCarContinuous-v0", 2, 1)):
        env = twin.for_task(name).make_env()  # the task's own sizes; the agent's env is the padded one
        assert env.observation_space.shape == (o_dim,) and env.action_space.shape == (a_dim,)
        assert twin.make_env(task=name).observation_space.shape == (8,)
        assert twin.evaluate(1, seed=3, task=name) == agent.evaluate(1, seed=3, task=name)
