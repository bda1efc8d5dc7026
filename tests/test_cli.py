"""The command line: its JSON contract, its errors and its plot."""

import json

from click.testing import CliRunner

from recede.cli import cli


def _last_json(output: str) -> dict:
    return json.loads(output.strip().splitlines()[-1])


def test_plan_prints_returns_and_one_json_line(tmp_path):
    plot = tmp_path / "episode.png"
    result = CliRunner().invoke(cli, ["plan", "--env", "Pendulum-v1", "--planner", "cem", "--episodes", "2",
                                      "--max-steps", "15", "--samples", "64", "--horizon", "8", "--no-compile",
                                      "--plot", str(plot)])
    assert result.exit_code == 0, result.output
    record = _last_json(result.output)
    assert record["env"] == "Pendulum-v1" and record["planner"] == "cem"
    assert len(record["returns"]) == 2 and record["steps"] == 30
    assert abs(record["mean_return"] - sum(record["returns"]) / 2) < 1e-2
    assert record["ms_per_step"] > 0 and record["samples"] == 64 and record["horizon"] == 8
    assert plot.stat().st_size > 10_000


def test_plan_budget_flags_and_hybrid():
    result = CliRunner().invoke(cli, ["plan", "--env", "cartpole-balance", "--planner", "cem+gradient",
                                      "--episodes", "1", "--max-steps", "5", "--samples", "32", "--horizon", "5",
                                      "--iterations", "2", "--no-compile"])
    assert result.exit_code == 0, result.output
    record = _last_json(result.output)
    assert record["iterations"] == 2 and record["returns"][0] == 5.0  # balance pays 1 per step alive


def test_unknown_env_and_planner_list_valid_names():
    runner = CliRunner()
    bad_env = runner.invoke(cli, ["plan", "--env", "NoSuchEnv-v0"])
    assert bad_env.exit_code == 2
    assert "--env" in bad_env.output and "Pendulum-v1" in bad_env.output and "cartpole-swingup" in bad_env.output
    bad_planner = runner.invoke(cli, ["plan", "--planner", "nope"])
    assert bad_planner.exit_code == 2
    assert "--planner" in bad_planner.output and "mppi" in bad_planner.output and "icem" in bad_planner.output
