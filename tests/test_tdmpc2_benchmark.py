"""benchmarks/tdmpc2.py: a run's result file, and ``--rescore`` adding evaluation episodes to it."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("dm_control")
pytestmark = pytest.mark.usefixtures("one_torch_thread")

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "tdmpc2.py"


@pytest.fixture
def bench(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("tdmpc2_benchmark", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "RESULTS", tmp_path / "results")
    return mod


def _debug_run(bench, tmp_path, final_eval: int, action_repeat: int | None = None,
               settings: dict | None = None) -> tuple[dict, Path, Path]:
    agent_dir = tmp_path / f"agent{action_repeat}"
    res = bench.run("reacher", 3, 240, 1, None, None, 0, "debug", "cpu", final_eval=final_eval, save=str(agent_dir),
                    action_repeat=action_repeat, settings=settings)
    path = bench.result_file(res)
    bench.atomic_write_json(path, res)
    return res, path, agent_dir


def test_rescore_continues_the_runs_evaluation_seeds(bench, tmp_path):
    res, path, agent_dir = _debug_run(bench, tmp_path, final_eval=1)
    # the task's settings: TD-MPC's action repeat, learning rate and std-floor schedule
    assert res["action_repeat"] == 4 and res["settings"] == {"lr": 1e-3, "std_min_start": 0.5}
    assert (res["config"]["lr"], res["config"]["std_min_start"]) == (1e-3, 0.5)
    assert path.name == "tdmpc2_reacher_mean_tau0.01_ar4_seed60_lr0.001_std_min_start0.5_s3.json"
    assert len(res["final_eval_returns"]) == 1
    out = bench.rescore(str(agent_dir), 3, 1)
    assert out["final_eval_returns"][0] == res["final_eval_returns"][0]
    assert len(out["final_eval_returns"]) == 3 and out["rescored"]["episodes_before"] == 1
    stored = json.loads(path.read_text())
    assert stored["final_return"] == pytest.approx(sum(out["final_eval_returns"]) / 3)
    assert stored["rows"][-1]["kind"] == "eval" and stored["rows"][-1]["ret"] == stored["final_return"]
    # the same as evaluating the run's three episodes at its end
    from recede.algos import TDMPC2

    assert TDMPC2.load(agent_dir).evaluate_returns(3, seed=bench.EVAL_SEED) == out["final_eval_returns"]
    with pytest.raises(SystemExit, match="must exceed the 3 episodes"):
        bench.rescore(str(agent_dir), 3, 1)


def test_rescore_refuses_an_agent_that_is_not_the_runs_final_one(bench, tmp_path):
    res, path, agent_dir = _debug_run(bench, tmp_path, final_eval=1)
    bench.atomic_write_json(path, {**res, "updates": res["updates"] + 1})
    with pytest.raises(SystemExit, match="not the run's final agent"):
        bench.rescore(str(agent_dir), 2, 1)
    path.unlink()
    with pytest.raises(SystemExit, match="no result file"):
        bench.rescore(str(agent_dir), 2, 1)


def test_report_keeps_action_repeats_apart(bench, tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "REFERENCE", tmp_path / "no-reference")  # published curves are optional
    four, _, _ = _debug_run(bench, tmp_path, final_eval=1)
    # the balance task's way: action repeat 2 and the preset's settings, which are then no other settings
    two, path, _ = _debug_run(bench, tmp_path, final_eval=1, action_repeat=2,
                              settings={"lr": 3e-4, "std_min_start": None})
    assert two["settings"] == {} and two["config"]["lr"] == 3e-4
    assert path.name == "tdmpc2_reacher_mean_tau0.01_seed60_s3.json"
    assert bench.result_path("reacher", "mean", 0.05, 0) == bench.RESULTS / "tdmpc2_reacher_mean_tau0.05_s0.json"
    assert (four["env_steps"], four["agent_steps"]) == (240, 60)
    assert (two["env_steps"], two["agent_steps"]) == (240, 120)
    bench.report()
    settings = json.loads((bench.RESULTS / "tdmpc2.json").read_text())["settings"]
    assert [(g["task"], g["action_repeat"], g["mean_return"]) for g in settings] == [
        ("reacher", 4, four["final_return"]), ("reacher", 2, two["final_return"])]
    row = "| reacher | 4 | 60 agent steps | 0.01 | mean | lr=0.001, std_min_start=0.5 | 3 |"
    assert row in (bench.RESULTS / "tdmpc2.md").read_text()


def test_set_reads_values_as_json_and_names_a_bad_pair(bench):
    import argparse

    parser = argparse.ArgumentParser()
    assert bench._parse_settings(parser, ["lr=1e-3", "explore=false", "execute=sample"]) == {
        "lr": 1e-3, "explore": False, "execute": "sample"}
    with pytest.raises(SystemExit):
        bench._parse_settings(parser, ["lr"])
