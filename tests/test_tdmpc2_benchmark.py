"""benchmarks/tdmpc2.py: its seeds train through ``recede sweep`` into the result files they always had (the same
returns and env steps as the script's earlier in-process loop), and ``--rescore`` adds evaluation episodes to one."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

pytest.importorskip("dm_control")
pytestmark = pytest.mark.usefixtures("one_torch_thread")

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "tdmpc2.py"
# the keys of a seed's result file as the script wrote them before its seeds ran through a sweep
KEYS = {"task", "env", "seed", "preset", "execute", "steps_target", "tau", "action_repeat", "seed_steps_setting",
        "seed_steps", "settings", "config", "env_steps", "agent_steps", "updates", "stopped_early", "final_return",
        "final_eval_returns", "final_return_source", "wall_s", "env_steps_per_s", "planned_agent_steps_per_s",
        "plan_ms", "update_ms", "params", "target", "rows", "machine", "provenance"}
TIMINGS = ("plan_ms", "update_ms", "agent_steps_per_s", "episode_s")


@pytest.fixture
def bench(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("tdmpc2_benchmark", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    monkeypatch.setattr(mod, "RESULTS", tmp_path / "results")
    return mod


def _old_loop(bench, task: str, seed: int, steps: int, eval_every: int, final_eval: int
              ) -> tuple[list[dict], list[float], object]:
    """The script's in-process loop before its seeds ran through a sweep (debug preset, the task's env, action repeat
    and settings): the agent in memory, ``learn`` one episode at a time (the wall-clock stop's granularity), then
    ``final_eval`` episodes from seed 1 000 000."""
    from recede.algos import TDMPC2, tdmpc2_preset

    spec = bench.TASKS[task]
    config = tdmpc2_preset(spec["env"], "debug", seed=seed, steps=steps, eval_every=eval_every, execute="mean",
                           action_repeat=spec["action_repeat"], **spec["settings"])
    agent = TDMPC2(spec["env"], config=config)
    while agent.env_steps < steps:
        agent.learn(min(steps, agent.env_steps + agent.episode_limit * agent.action_repeat))
    return agent.metrics, agent.evaluate_returns(final_eval, seed=1_000_000), agent


def test_a_seed_through_the_sweep_equals_the_old_in_process_loop(bench, tmp_path):
    # debug preset on dm_control cartpole: 100 env steps an episode (50 agent steps x 2), 60 seed steps; periodic
    # evaluations every 200 env steps, then the final evaluation of 2 episodes at 400
    (returned,) = bench.train_seeds("balance", [0], 400, 1, None, None, 200, "debug", "cpu", final_eval=2,
                                    out=tmp_path / "sweep")
    path = bench.result_file(returned)
    assert path == bench.RESULTS / "tdmpc2_balance_mean_tau0.01_seed60_s0.json"
    res = json.loads(path.read_text())
    assert KEYS <= set(res) and set(res) - KEYS == {"run_dir", "train_command"}
    assert Path(res["run_dir"]) == tmp_path / "sweep" / "dmc_cartpole-balance" / "default" / "seed-0"
    assert res["train_command"].startswith("recede train tdmpc2 --env dmc:cartpole-balance --seed 0 ")
    assert "--eval-every 200 --execute mean --action-repeat 2 --device cpu --set final_eval_episodes=2" in \
        res["train_command"]
    old_rows, old_finals, agent = _old_loop(bench, "balance", 0, 400, 200, 2)
    # the same numbers: every training episode and periodic evaluation, and the final evaluation's episodes (the
    # old loop's agent also ran its preset's 1-episode final evaluation before the script's own: left out)
    strip = [{k: v for k, v in r.items() if k not in TIMINGS} for r in old_rows if not r.get("final")]
    assert [{k: v for k, v in r.items() if k not in TIMINGS} for r in res["rows"] if not r.get("final")] == strip
    assert [r["kind"] for r in res["rows"]].count("eval") == 3 and res["rows"][-1]["eval_episodes"] == 2
    assert res["final_eval_returns"] == old_finals and len(old_finals) == 2
    assert res["final_return"] == pytest.approx(sum(old_finals) / 2) and res["final_return_source"] == "eval"
    assert (res["env_steps"], res["agent_steps"], res["updates"]) == (agent.env_steps, agent.agent_steps,
                                                                       agent.updates) == (400, 200, 200)
    assert res["params"] == agent.model.num_parameters() and res["stopped_early"] is False and res["wall_s"] > 0


def _debug_run(bench, tmp_path, final_eval: int, action_repeat: int | None = None,
               settings: dict | None = None) -> tuple[dict, Path, Path]:
    agent_dir = tmp_path / f"agent{action_repeat}"
    (res,) = bench.train_seeds("reacher", [3], 240, 1, 1000.0, None, 0, "debug", "cpu", final_eval=final_eval,
                               save=str(agent_dir), action_repeat=action_repeat, settings=settings,
                               out=tmp_path / f"sweep{action_repeat}")
    return res, bench.result_file(res), agent_dir


def test_rescore_continues_the_runs_evaluation_seeds_of_its_final_agent_only(bench, tmp_path):
    res, path, agent_dir = _debug_run(bench, tmp_path, final_eval=1)
    # the task's settings: TD-MPC's action repeat, learning rate and std-floor schedule
    assert res["action_repeat"] == 4 and res["settings"] == {"lr": 1e-3, "std_min_start": 0.5}
    assert (res["config"]["lr"], res["config"]["std_min_start"]) == (1e-3, 0.5)
    assert path.name == "tdmpc2_reacher_mean_tau0.01_ar4_seed60_lr0.001_std_min_start0.5_s3.json"
    # --time-limit is the run's wall-clock stop (recede train tdmpc2 --minutes), not reached here
    assert "--minutes 1000.0" in res["train_command"] and res["config"]["max_minutes"] == 1000.0
    assert not res["stopped_early"] and res["env_steps"] == 240
    assert len(res["final_eval_returns"]) == 1
    # the run's directory holds its final agent; --save's copy is the same agent
    two = bench.rescore(res["run_dir"], 2, 1)
    assert two["final_eval_returns"][0] == res["final_eval_returns"][0] and two["rescored"]["episodes_before"] == 1
    out = bench.rescore(str(agent_dir), 3, 1)
    assert out["final_eval_returns"][:2] == two["final_eval_returns"]
    assert len(out["final_eval_returns"]) == 3 and out["rescored"]["episodes_before"] == 2
    stored = json.loads(path.read_text())
    assert stored["final_return"] == pytest.approx(sum(out["final_eval_returns"]) / 3)
    assert stored["rows"][-1]["kind"] == "eval" and stored["rows"][-1]["ret"] == stored["final_return"]
    # the same as evaluating the run's three episodes at its end
    from recede.algos import TDMPC2

    assert TDMPC2.load(agent_dir).evaluate_returns(3, seed=bench.EVAL_SEED) == out["final_eval_returns"]
    with pytest.raises(SystemExit, match="must exceed the 3 episodes"):
        bench.rescore(str(agent_dir), 3, 1)
    # an agent that is not the run's final one, and one without a result file, are refused
    bench.atomic_write_json(path, {**stored, "updates": stored["updates"] + 1})
    with pytest.raises(SystemExit, match="not the run's final agent"):
        bench.rescore(str(agent_dir), 4, 1)
    path.unlink()
    with pytest.raises(SystemExit, match="no result file"):
        bench.rescore(res["run_dir"], 4, 1)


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
    # a setting the script has a flag of its own for: refused before any run starts
    with pytest.raises(SystemExit, match="use --tau"):
        bench.train_seeds("balance", [0], 400, 1, None, None, 0, "debug", "cpu", settings={"tau": 0.1})
    with pytest.raises(SystemExit, match="unknown TD-MPC2 settings"):
        bench.train_seeds("balance", [0], 400, 1, None, None, 0, "debug", "cpu", settings={"taux": 0.1})
