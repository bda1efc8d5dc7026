"""Every command works on a run of every recipe, through the CLI: train -> eval -> (play) -> resume, and the
rules a resumed run obeys (budgets applied, any other change refused with one message)."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from recede.cli import cli

dm_control = pytest.importorskip("dm_control")


def _last_json(output: str) -> dict:
    return json.loads(output.strip().splitlines()[-1])


def _invoke(args: list[str], input: str | None = None) -> tuple[int, str, dict | None]:
    res = CliRunner().invoke(cli, args, input=input)
    out = res.output
    try:
        record = _last_json(out)
    except (json.JSONDecodeError, IndexError):
        record = None
    return res.exit_code, out, record


TRAIN = {
    "pets": ["train", "pets", "--env", "cartpole-balance", "--preset", "debug", "--episodes", "2", "--no-tensorboard"],
    "tdmpc2": ["train", "tdmpc2", "--env", "cartpole-balance", "--preset", "debug", "--steps", "60",
               "--seed-steps", "20", "--no-tensorboard"],
    "muzero-ttt": ["train", "muzero", "--env", "tictactoe", "--preset", "debug", "--env-steps", "40",
                   "--no-tensorboard"],
    "muzero-cartpole": ["train", "muzero", "--env", "CartPole-v1", "--preset", "debug", "--env-steps", "30",
                        "--no-tensorboard"],
    "planet": ["train", "planet", "--env", "pendulum-pixels", "--preset", "debug", "--steps", "300",
               "--no-tensorboard"],
}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One debug run of every recipe, trained through the CLI: ``{name: (run dir, JSON record, output)}``."""
    root = tmp_path_factory.mktemp("runs")
    out = {}
    for name, args in TRAIN.items():
        code, text, record = _invoke([*args, "--out", str(root / name)])
        assert code == 0, text
        out[name] = (root / name, record, text)
    return out


@pytest.mark.parametrize("name", list(TRAIN))
def test_train_ends_with_its_evaluation_in_the_json_line_and_config(runs, name):
    run, record, _ = runs[name]
    assert record["command"].startswith("train") and record["run_dir"] == str(run)
    if name == "muzero-ttt":
        assert record["first_wins"] + record["first_draws"] + record["first_losses"] == record["eval_games"]
    else:
        assert record["eval_return"] is not None and np.isfinite(record["eval_return"])
    config = json.loads((run / "config.json").read_text())
    assert config["algo"] in name and config["preset"] == "debug" and "config" in config
    for part in ("metrics.csv", "plots/learning_curve.png", "checkpoints/latest/weights.safetensors"):
        assert (run / part).stat().st_size > 100, part


@pytest.mark.parametrize("name", ["tdmpc2", "planet"])
def test_train_prints_its_final_evaluation_line(runs, name):
    _, record, text = runs[name]
    episodes = json.loads((runs[name][0] / "config.json").read_text())["config"]["final_eval_episodes"]
    assert f"final evaluation ({episodes} episodes) at {record['env_steps']} env steps: return " in text, text[-2000:]


@pytest.mark.parametrize("name", list(TRAIN))
def test_eval_works_on_every_recipe(runs, name, tmp_path):
    run, _, _ = runs[name]
    gif = tmp_path / "episode.gif"
    code, text, record = _invoke(["eval", str(run), "--episodes", "2", "--max-steps", "5", "--video", str(gif)])
    assert code == 0, text
    assert record["command"] == "eval" and record["run_dir"] == str(run)
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
    if name == "muzero-ttt":
        for side in ("first", "second"):
            assert sum(record["games"][side].values()) == 2
    else:
        assert len(record["returns"]) == 2 and all(0 < n <= 5 for n in record["lengths"])


# a planning setting of each recipe, a value other than its debug preset's, and where the agent plans with it
PLANNING = {
    "pets": ("horizon", 3, lambda a: a.planner.horizon),
    "tdmpc2": ("samples", 24, lambda a: a.planners[0].samples),
    "muzero-cartpole": ("eval_simulations", 7, lambda a: a.config.eval_simulations),
    "planet": ("horizon", 2, lambda a: a.planner.horizon),
}


@pytest.mark.parametrize("name", list(PLANNING))
def test_eval_plans_with_another_search_setting_and_refuses_a_model_one(runs, name):
    from recede.algos import PlanningError, load_agent

    run, _, _ = runs[name]
    setting, value, planned = PLANNING[name]
    saved = load_agent(run)
    assert planned(saved) != value
    assert planned(load_agent(run, planning={setting: value})) == value
    code, text, record = _invoke(["eval", str(run), "--episodes", "1", "--max-steps", "3",
                                  "--set", f"{setting}={value}"])
    assert code == 0, text
    assert record["planning"] == {setting: value} and len(record["returns"]) == 1
    # a setting the weights were trained with, an unknown one and a bad value: one usage error naming --set
    for pair, words in (("lr=0.5", ("'lr'", "cannot change", setting)), ("no_such=1", ("'no_such'", "no setting")),
                        (f"{setting}=0", (setting, ">= 1"))):
        code, text, _ = _invoke(["eval", str(run), "--episodes", "1", "--set", pair])
        assert code == 2 and "--set" in text and all(w in text for w in words), (pair, text)
    with pytest.raises(PlanningError, match="lr"):
        load_agent(run, planning={"lr": 0.5})


def test_play_a_board_game_run_and_bad_input_says_what_to_type(runs):
    run, _, _ = runs["muzero-ttt"]
    code, text, record = _invoke(["play", str(run)], input="abc\n12\n" + "\n".join(str(i) for i in range(1, 10)))
    assert code == 0, text
    assert "type a cell number from 1 to 9" in text and "not 'abc'" in text
    assert record["command"] == "play" and record["result"] in ("draw", "you win", "agent wins")
    code, text, _ = _invoke(["play", str(runs["muzero-cartpole"][0])])
    assert code == 2 and "board game" in text


@pytest.mark.parametrize("name, budget, value, key", [
    ("pets", "--episodes", "3", "episodes"),
    ("tdmpc2", "--steps", "80", "env_steps"),
    ("muzero-cartpole", "--env-steps", "40", "env_steps"),
    ("planet", "--steps", "400", "env_steps"),
])
def test_resume_applies_a_budget_and_refuses_other_changes(runs, tmp_path, name, budget, value, key):
    import shutil

    run = tmp_path / "run"
    shutil.copytree(runs[name][0], run)
    code, text, record = _invoke([*TRAIN[name][:2], "--out", str(run), "--resume", budget, value, "--no-tensorboard"])
    assert code == 0, text
    assert record["resumed"] is True
    if key == "episodes":
        assert record["episodes"] == int(value)
    else:
        assert record[key] >= int(value)
    saved = json.loads((run / "config.json").read_text())["config"]
    assert saved[{"--episodes": "episodes", "--steps": "steps", "--env-steps": "env_steps"}[budget]] == int(value)
    # a setting that is not a budget is refused, naming the option, the saved value and the given one
    bad = {"pets": ["--horizon", "7"], "tdmpc2": ["--horizon", "7"], "muzero-cartpole": ["--simulations", "7"],
           "planet": ["--horizon", "7"]}[name]
    code, text, _ = _invoke([*TRAIN[name][:2], "--out", str(run), "--resume", *bad, "--no-tensorboard"])
    assert code == 2 and bad[0] in text and "7" in text and "saved" in text
    code, text, _ = _invoke([*TRAIN[name][:2], "--out", str(run), "--resume", "--seed", "3", "--no-tensorboard"])
    assert code == 2 and "--seed" in text
    code, text, _ = _invoke([*TRAIN[name][:2], "--out", str(run), "--resume", "--set", "lr=0.5", "--no-tensorboard"])
    assert code == 2 and "lr" in text and "saved" in text
    # the same value as the saved one is no change
    code, text, _ = _invoke([*TRAIN[name][:2], "--out", str(run), "--resume", "--preset", "debug", "--no-tensorboard"])
    assert code == 0, text


def test_every_recipe_takes_set_and_names_an_unknown_setting(tmp_path):
    for name in ("pets", "muzero-cartpole"):
        code, text, _ = _invoke([*TRAIN[name], "--out", str(tmp_path / name), "--set", "no_such=1"])
        assert code == 2 and "no_such" in text
    code, text, _ = _invoke([*TRAIN["pets"], "--out", str(tmp_path / "p2"), "--set", "horizon=4"])
    assert code == 2 and "--horizon" in text
    code, text, record = _invoke([*TRAIN["pets"], "--out", str(tmp_path / "p3"), "--set", "lr=0.002",
                                  "--episodes", "1"])
    assert code == 0, text
    assert json.loads((tmp_path / "p3" / "config.json").read_text())["config"]["lr"] == 0.002


def test_dmc_run_is_evaluated_with_its_own_action_repeat(tmp_path):
    run = tmp_path / "reacher"
    code, text, _ = _invoke(["train", "tdmpc2", "--env", "dmc:cartpole-balance", "--preset", "debug",
                             "--action-repeat", "4", "--steps", "80", "--seed-steps", "10",
                             "--set", "max_episode_steps=null", "--samples", "8", "--set", "policy_samples=2",
                             "--set", "elites=2", "--set", "iterations=1", "--no-tensorboard", "--out", str(run)])
    assert code == 0, text
    code, text, record = _invoke(["eval", str(run), "--episodes", "1"])
    assert code == 0, text
    # dm_control's cartpole runs 1000 physics steps: 250 agent steps at repeat 4 (500 at the default 2)
    assert record["action_repeat"] == 4 and record["lengths"] == [250] and record["env_steps"] == 1000


def test_a_diverging_run_stops_with_one_message_and_its_checkpoint_stays_loadable(tmp_path, monkeypatch):
    from recede.algos import TDMPC2
    from recede.algos.tdmpc2 import _agent

    run = tmp_path / "run"
    args = [*TRAIN["tdmpc2"], "--out", str(run)]
    code, text, _ = _invoke(args)
    assert code == 0, text
    real = _agent.TDMPC2._batch

    def poisoned(self):  # the model is made to diverge: its reward targets become NaN
        obs, action, reward, terminated = real(self)
        return obs, action, reward * float("nan"), terminated

    monkeypatch.setattr(_agent.TDMPC2, "_batch", poisoned)
    code, text, _ = _invoke([*TRAIN["tdmpc2"][:2], "--out", str(run), "--resume", "--steps", "120",
                             "--no-tensorboard"])
    assert code == 1 and "reward_loss is nan" in text and "update" in text and "checkpoints/latest" in text
    monkeypatch.setattr(_agent.TDMPC2, "_batch", real)
    agent = TDMPC2.load(run)
    assert agent.evaluate(1, max_steps=3).lengths == (3,)


def test_nonfinite_rollouts_reach_the_metrics_and_plan(runs):
    import csv

    for name in ("pets", "tdmpc2", "muzero-ttt", "muzero-cartpole"):
        rows = list(csv.DictReader((runs[name][0] / "metrics.csv").open()))
        assert "nonfinite" in rows[-1] and any(r["nonfinite"] == "0" for r in rows), name
    code, text, record = _invoke(["plan", "--env", "Pendulum-v1", "--planner", "cem", "--episodes", "1",
                                  "--max-steps", "3", "--samples", "16", "--horizon", "4", "--no-compile"])
    assert code == 0, text
    assert record["nonfinite"] == 0


@pytest.mark.parametrize("name", list(TRAIN))
def test_the_agent_protocol_acts_on_one_observation_and_on_a_batch(runs, name):
    from recede.algos import Agent, load_agent

    agent = load_agent(runs[name][0])
    assert isinstance(agent, Agent) and agent.env_name in TRAIN[name]
    env = agent.make_env()
    obs, info = env.reset(seed=0)
    mask = info.get("action_mask")
    one = agent.act(obs, action_mask=mask)
    agent.reset(0)
    batch = agent.act(np.stack([obs] * 3), action_mask=None if mask is None else np.stack([mask] * 3))
    assert batch.shape[0] == 3 and batch.shape[1:] == np.shape(one)
    assert env.action_space.contains(one.astype(env.action_space.dtype) if hasattr(one, "astype") else one)
    env.close()
