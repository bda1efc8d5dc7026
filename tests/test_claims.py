"""The claims scripts of benchmarks/claims/ run end to end in their --quick mode (issue 16).

Each script is run as a user would (a subprocess, one seed, one torch thread) with its results redirected to a
temporary folder; the test checks that it wrote a JSON with provenance and the command, finite returns, and a PNG.
A script with an exact and a PETS part runs them one after the other (``--parts exact``, then ``--parts pets``): the
second run must keep the first one's results in the JSON and add its own.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = {"claim2": "claim2_horizon_value.py", "claim3": "claim3_gradient_vs_sampling.py",
           "claim5": "claim5_sample_efficiency.py", "claim6": "claim6_planning_vs_policy.py",
           "claim7": "claim7_smoothness.py"}
# claim 2's quick mode took 19 s on the loaded 2-core machine, the others 28-33 s each (about 6 s of CPU each):
# together past the 60 s a default run may spend, so those run with -m slow. The PETS parts of claims 3, 5, 7 (a
# quick ensemble trained for 2 episodes) add about 10 s of CPU each.
SLOW = {"claim3", "claim5", "claim6", "claim7"}
EXACT_KEYS = {"claim5": ("tasks",),
              "claim7": ("steps", "budget", "planners", "mppi_variants", "traces_first_seed")}  # scripts with parts
# their TD-MPC2 part trains on dm_control reacher-easy
DMC = {"claim2", "claim3", "claim6"}


def _numbers(x):
    if isinstance(x, dict):
        for v in x.values():
            yield from _numbers(v)
    elif isinstance(x, list):
        for v in x:
            yield from _numbers(v)
    elif isinstance(x, float):
        yield x


def _run(claim: str, tmp_path: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, RECEDE_CLAIMS_RESULTS=str(tmp_path), PYTHONPATH=str(ROOT / "src"), MPLBACKEND="Agg")
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "claims" / SCRIPTS[claim]), "--quick",
                           "--seeds", "0", *extra], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.mark.parametrize("claim", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW else c
                                   for c in sorted(SCRIPTS)])
def test_quick_mode_writes_results(claim, tmp_path):
    if claim in DMC:
        pytest.importorskip("dm_control")
    if claim in EXACT_KEYS:
        _run(claim, tmp_path, "--parts", "exact")
        exact = json.loads((tmp_path / f"{claim}_quick.json").read_text())
        assert "pets" not in exact
        proc = _run(claim, tmp_path, "--parts", "pets")
    elif claim == "claim3":  # four parts, three runs: each later run keeps the earlier parts (layout parts.<name>)
        _run(claim, tmp_path, "--parts", "exact", "cartpole")
        exact = json.loads((tmp_path / f"{claim}_quick.json").read_text())["parts"]["exact"]
        _run(claim, tmp_path, "--parts", "pets")
        proc = _run(claim, tmp_path, "--parts", "tdmpc2")
        parts = json.loads((tmp_path / f"{claim}_quick.json").read_text())["parts"]
        assert list(parts) == ["exact", "cartpole", "pets", "tdmpc2"] and parts["exact"] == exact
        swingup = parts["cartpole"]["many_starts"]
        assert set(swingup) == {"GradientPlanner", "CEM", "MPPI", "GradientRefined(CEM)"}
        for runs in swingup.values():  # 16 starts, 3 steps of a reward in [0, 1]
            assert len(runs[0]["returns"]) == 16 and all(0.0 <= r <= 3.0 for r in runs[0]["returns"])
        assert parts["pets"]["command"].endswith("--parts pets") and parts["pets"]["models"][0]["episodes"] == 2
        seed0 = parts["tdmpc2"]["by_seed"]["0"]
        assert set(seed0["returns"]) == {"GradientPlanner", "CEM", "MPPI", "GradientRefined(CEM)",
                                         "TD-MPC2's own MPPI"}
        assert all(len(r) == 2 for r in seed0["returns"].values()), "2 episodes per planner in quick mode"
    else:
        proc = _run(claim, tmp_path)
    data = json.loads((tmp_path / f"{claim}_quick.json").read_text())
    assert data["quick"] is True and data["seeds"] == [0]
    assert data["command"].startswith(f"python benchmarks/claims/{SCRIPTS[claim]}")
    assert data["provenance"]["versions"]["torch"]
    assert isinstance(data["todo"], list), "what is left to build is listed (the learned-model parts)"
    if claim in EXACT_KEYS:
        assert all(data[k] == exact[k] for k in EXACT_KEYS[claim]), "the PETS run kept the exact part's results"
        pets = data["pets"]
        assert pets["run"]["command"].endswith("--parts pets") and pets["run"]["seeds"] == [0]
        assert pets["models"][0]["episodes"] == 2 and len(pets["models"][0]["training_returns"]) == 2
        assert not any("PETS" in t and "--parts pets" in t for t in data["todo"])
    values = list(_numbers({k: v for k, v in data.items() if k != "provenance"}))
    assert values and all(math.isfinite(v) for v in values if not math.isnan(v))
    assert (tmp_path / f"{claim}_quick.png").stat().st_size > 10_000
    assert "regenerate with" in proc.stdout


# ---------------------------------------------------------------------------------------------- the TD-MPC2 parts
@pytest.fixture
def claims(monkeypatch, tmp_path):
    """benchmarks/claims/ importable, its results in ``tmp_path``."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks" / "claims"))
    monkeypatch.setenv("RECEDE_CLAIMS_RESULTS", str(tmp_path))
    import _run

    monkeypatch.setattr(_run, "RESULTS", tmp_path)
    return tmp_path


def _recording(act, into: list):
    def recorded(obs, **kwargs):
        action = act(obs, **kwargs)
        into.append(np.array(action))
        return action

    return recorded


@pytest.mark.usefixtures("one_torch_thread")
def test_tdmpc2_parts_evaluate_the_agent_as_it_acts(claims, monkeypatch):
    """Claim 2's MPC at the agent's own horizon with the Q bootstrap, and claim 6's prior alone, play the episodes
    that ``agent.evaluate`` plays (same starts, same actions); without the bootstrap the actions differ."""
    import _tdmpc2
    from _tdmpc2 import tdmpc2_mpc

    from recede.algos import TDMPC2, tdmpc2_preset

    env = "MountainCarContinuous-v0"  # actions in [-1, 1], a reward that depends on them, no dm_control
    agent = TDMPC2(env, config=tdmpc2_preset(env, "debug", steps=90, seed_steps=40, max_episode_steps=30))
    agent.learn()
    seed, kw = _tdmpc2.EVAL_SEED, dict(count=2, max_steps=15)
    for plan in (True, False):
        ours, theirs = [], []
        if plan:
            mpc, reset = tdmpc2_mpc(agent, agent.config.horizon, True)
            got = _tdmpc2.evaluate_episodes(agent, _recording(mpc.act, ours), reset, **kw)
        else:
            got = _tdmpc2.evaluate_episodes(agent, _recording(lambda o: agent.act(o, plan=False), ours), agent.reset,
                                            **kw)
        with monkeypatch.context() as m:
            m.setattr(agent, "act", _recording(agent.act, theirs))
            want = agent.evaluate(2, seed=seed, max_steps=15, plan=plan)
        assert got["returns"] == list(want.returns) and got["ms_per_action"] > 0
        assert len(ours) == len(theirs) == 30
        np.testing.assert_array_equal(np.stack(ours), np.stack(theirs))
        if plan:
            planned = ours
        else:
            assert not np.array_equal(np.stack(ours), np.stack(planned))
    no_value = []
    mpc, reset = tdmpc2_mpc(agent, agent.config.horizon, False)
    _tdmpc2.evaluate_episodes(agent, _recording(mpc.act, no_value), reset, **kw)
    assert not np.array_equal(np.stack(no_value), np.stack(planned))
    assert tdmpc2_mpc(agent, 7, True)[0].planner.horizon == 7


def test_a_run_of_some_parts_keeps_the_others_and_seeds_of_the_same_settings_add_up(claims):
    import argparse
    import json

    from _tdmpc2 import merged_parts

    def seed(tag: str) -> dict:
        return {"tag": tag, "config": dict(env="dmc:reacher-easy", size="small", steps=20_000, action_repeat=4,
                                           samples=512, iterations=6)}

    args = argparse.Namespace(quick=True)
    settings = {"task": "reacher", "episodes": 2}
    old = {"parts": {"exact": {"runs": "kept"},
                     "tdmpc2": {"settings": settings, "by_seed": {"0": seed("s0"), "2": seed("old")}}}}
    (claims / "claim2_quick.json").write_text(json.dumps(old))
    new = {"tdmpc2": {"settings": settings, "by_seed": {"2": seed("new"), "1": seed("s1")}}}
    parts = merged_parts("claim2", args, new)
    assert parts["exact"] == {"runs": "kept"}
    tdmpc2 = parts["tdmpc2"]
    assert {k: v["tag"] for k, v in tdmpc2["by_seed"].items()} == {"0": "s0", "1": "s1", "2": "new"}
    assert list(tdmpc2["by_seed"]) == ["0", "1", "2"] and tdmpc2["seeds"] == [0, 1, 2]
    assert "seeds 0, 1, 2), 2 noise-free episodes per point" in tdmpc2["budget"]
    other = {"tdmpc2": {"settings": {**settings, "episodes": 5}, "by_seed": {"1": seed("s1")}}}
    assert list(merged_parts("claim2", args, other)["tdmpc2"]["by_seed"]) == ["1"]  # other settings: not mixed
    assert list(merged_parts("claim6", args, new)["tdmpc2"]["by_seed"]) == ["1", "2"]  # no earlier file


def test_claim6_finds_finished_planet_runs_and_adds_their_seeds_up(claims, tmp_path):
    """Claim 6's PlaNet part takes the finished runs of benchmarks/planet.py's sweeps (the preset's or a
    variant's, kept apart) and keeps the tasks and seeds of earlier runs measured alike."""
    from claim6_planning_vs_policy import merge_tasks, planet_run, task_key

    runs = tmp_path / "runs"

    def run(path: str, final_eval_at: int | None) -> Path:
        d = runs / path
        (d / "checkpoints" / "latest").mkdir(parents=True)
        (d / "checkpoints" / "latest" / "state.json").write_text(json.dumps({"final_eval_at": final_eval_at}))
        return d

    preset = run("planet_balance_sweep_s0/dmc_cartpole-balance/default/seed-0", 50_000)
    medium = run("planet_balance_medium_sweep_s1/dmc_cartpole-balance/default/seed-1", 50_000)
    run("planet_balance_medium_sweep_s2/dmc_cartpole-balance/default/seed-2", None)  # still training
    single = run("planet_swingup_s0", 50_000)
    assert planet_run(runs, "balance", 0) == preset and planet_run(runs, "balance", 1) is None
    assert planet_run(runs, "balance", 1, "medium") == medium and planet_run(runs, "balance", 0, "medium") is None
    assert planet_run(runs, "balance", 2, "medium") is None and planet_run(runs, "swingup", 0) == single
    assert task_key("balance", None) == "cartpole-balance"
    assert task_key("balance", "medium") == "cartpole-balance [medium]"

    old = {"updates": 3000, "episodes": 3, "tasks": {"cartpole-swingup": {"0": "s0"}, "cartpole-balance": {"0": "b0"}}}
    new = {"updates": 3000, "episodes": 3, "tasks": {"cartpole-balance [medium]": {"2": "m2", "1": "m1"},
                                                     "cartpole-balance": {"0": "b0 again"}}}
    merged = merge_tasks(old, new)
    assert merged["tasks"] == {"cartpole-swingup": {"0": "s0"}, "cartpole-balance": {"0": "b0 again"},
                               "cartpole-balance [medium]": {"1": "m1", "2": "m2"}}
    assert list(merged["tasks"]["cartpole-balance [medium]"]) == ["1", "2"]
    assert "3000 updates" in merged["budget"] and "cartpole-balance [medium] seeds 1, 2" in merged["budget"]
    assert merge_tasks({**old, "updates": 500}, new)["tasks"] == new["tasks"]  # trained otherwise: not mixed
