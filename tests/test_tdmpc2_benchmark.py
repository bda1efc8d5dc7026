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


def _debug_run(bench, tmp_path, final_eval: int) -> tuple[dict, Path, Path]:
    agent_dir = tmp_path / "agent"
    res = bench.run("reacher", 3, 240, 1, None, None, 0, "debug", "cpu", final_eval=final_eval, save=str(agent_dir))
    path = bench.result_path("reacher", res["execute"], res["tau"], 3)
    bench.atomic_write_json(path, res)
    return res, path, agent_dir


def test_rescore_continues_the_runs_evaluation_seeds(bench, tmp_path):
    res, path, agent_dir = _debug_run(bench, tmp_path, final_eval=1)
    assert path.name == "tdmpc2_reacher_mean_tau0.01_s3.json" and len(res["final_eval_returns"]) == 1
    out = bench.rescore(str(agent_dir), 3, 1)
    assert out["final_eval_returns"][0] == res["final_eval_returns"][0]
    assert len(out["final_eval_returns"]) == 3 and out["rescored"]["episodes_before"] == 1
    stored = json.loads(path.read_text())
    assert stored["final_return"] == pytest.approx(sum(out["final_eval_returns"]) / 3)
    assert stored["rows"][-1]["kind"] == "eval" and stored["rows"][-1]["ret"] == stored["final_return"]
    # the same as evaluating the run's three episodes at its end
    from recede.algos import TDMPC2

    assert TDMPC2.load(agent_dir).evaluate(3, seed=bench.EVAL_SEED) == out["final_eval_returns"]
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
