"""benchmarks/planet.py: its seeds train through ``recede sweep`` and give the result files ``--report`` reads, with
the models kept along the way that claims/claim1_replanning.py compares."""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("dm_control")
pytestmark = pytest.mark.usefixtures("one_torch_thread")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "planet.py"
# the keys of a seed's result file as the script wrote them before its seeds ran through a sweep
KEYS = {"task", "seed", "steps", "preset", "config", "curve", "final_eval_return", "final_eval_episodes", "wall_s",
        "plan_ms", "update_ms", "run_dir", "command", "provenance"}


def _module(name: str, path: Path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_seeds_train_as_a_sweep_into_the_same_result_files(tmp_path, monkeypatch, capsys):
    from recede.algos import load_agent
    from recede.sweep._run import RECORD

    env = dict(os.environ, OMP_NUM_THREADS="1", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"),
               PYTHONPATH=os.pathsep.join([str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])]))
    # debug preset on dm_control cartpole: 400 env steps an episode (50 agent steps x 8), 2 seed episodes, then one
    # with 5 updates; an evaluation (and a kept checkpoint) every 400 env steps, the final evaluation at 1200
    proc = subprocess.run([sys.executable, str(SCRIPT), "--task", "swingup", "--seeds", "0", "--preset", "debug",
                           "--steps", "1200", "--eval-every", "400", "--eval-episodes", "1", "--results",
                           str(tmp_path)], env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    res = json.loads((tmp_path / "planet_swingup_s0.json").read_text())
    assert KEYS <= set(res) and set(res) - KEYS == {"train_command", "variant", "size", "finished"}
    assert res["variant"] is None and res["size"] == "debug"
    run = Path(res["run_dir"])
    assert run == tmp_path / "runs" / "planet_swingup_sweep_s0" / "dmc_cartpole-swingup" / "default" / "seed-0"
    assert json.loads((run / RECORD).read_text())["state"] == "done"
    assert res["train_command"].startswith("recede train planet --env dmc:cartpole-swingup --seed 0 ")
    assert "--eval-every 400 --eval-episodes 1 --set keep_every=400" in res["train_command"]
    assert [c["env_steps"] for c in res["curve"]] == [400, 800, 1200]
    assert res["curve"][-1]["eval_return"] == res["final_eval_return"] and res["final_eval_episodes"] == 1
    assert res["finished"] is True
    assert res["config"]["eval_every"] == 400 and res["steps"] == 1200 and res["plan_ms"] > 0 and res["wall_s"] > 0
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["at1200", "at400", "at800", "latest"]

    # claim 1 finds the early and the late model of the run, and the copies the script made before
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks" / "claims"))
    claim1 = _module("claim1_replanning", ROOT / "benchmarks" / "claims" / "claim1_replanning.py")
    runs = tmp_path / "runs"
    assert claim1.planet_models(runs, 0, early_steps=400) == ((run, "at400"), (run, None))
    # late: the checkpoint kept at late_steps where the run went past it (a resumed run), else its latest
    assert claim1.planet_models(runs, 0, early_steps=400, late_steps=800) == ((run, "at400"), (run, "at800"))
    assert load_agent(run, checkpoint="at400").updates == 0 and load_agent(run).updates == 5
    assert claim1.planet_models(runs, 1, early_steps=400) is None
    for name in ("planet_swingup_s1", "planet_swingup_s1_at400"):
        shutil.copytree(run, runs / name)
    assert claim1.planet_models(runs, 1, early_steps=400) == ((runs / "planet_swingup_s1_at400", None),
                                                             (runs / "planet_swingup_s1", None))

    # a run trained by hand, written as a variant's result file: --report shows it beside the preset's row
    proc = subprocess.run([sys.executable, str(SCRIPT), "--from-run", str(run), "--task", "swingup", "--seeds", "0",
                           "--variant", "byhand", "--results", str(tmp_path)], env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    hand = json.loads((tmp_path / "planet_swingup_byhand_s0.json").read_text())
    assert hand["variant"] == "byhand" and hand["curve"] == res["curve"] and hand["wall_s"] is None

    # a run stopped before its end (no final evaluation): its last periodic one, and it says so
    cut = tmp_path / "cut"
    shutil.copytree(run, cut)
    lines = (cut / "metrics.csv").read_text().splitlines(keepends=True)
    (cut / "metrics.csv").write_text("".join(lines[:-1]))  # the final evaluation's row is the last
    proc = subprocess.run([sys.executable, str(SCRIPT), "--from-run", str(cut), "--task", "swingup", "--seeds", "0",
                           "--variant", "cut", "--results", str(tmp_path)], env=env, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    partial = json.loads((tmp_path / "planet_swingup_cut_s0.json").read_text())
    assert partial["finished"] is False and partial["curve"] == res["curve"][:-1]

    # --report reads the result files as it read the old ones, the preset's row first
    bench = _module("planet_benchmark", SCRIPT)
    label = bench.run_label(run)  # the result files' name of a sweep's seed: its sweep and seed
    assert label == "planet_swingup_sweep_s0_s0" and bench.run_label(tmp_path / "my_run") == "my_run"
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    bench.report()
    table = capsys.readouterr().out
    row = f"| swingup | debug | 1 | 1200 | {res['final_eval_return']:.0f} ± 0 |"
    assert row in table and table.index(row) < table.index("| swingup | byhand | 1 | 1200 |")
    assert "| swingup | cut (unfinished: its last periodic evaluation) | 1 | 800 |" in table
    assert (tmp_path / "planet_curves.png").stat().st_size > 10_000

    # --horizons: the same weights planned H steps ahead, each checkpoint on the same fresh resets; the trained
    # horizon gives exactly what the agent as saved gives on those resets
    proc = subprocess.run([sys.executable, str(SCRIPT), "--horizons", str(run), "--checkpoints", "at400,latest",
                           "--plan-horizons", "3,6", "--horizon-episodes", "1", "--results", str(tmp_path)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    hz = json.loads((tmp_path / f"planet_horizons_{label}.json").read_text())
    trained = res["config"]["horizon"]
    assert trained == 6 and hz["trained_horizon"] == 6 and hz["plan_horizons"] == [3, 6]
    assert list(hz["checkpoints"]) == ["at400", "latest"]
    for rows in hz["checkpoints"].values():
        assert list(rows) == ["3", "6"]
        assert all(len(r["returns"]) == 1 and r["ms_per_action"] > 0 for r in rows.values())
    as_saved = load_agent(run).evaluate(1, seed=bench.HORIZONS_SEED).returns[0]
    assert hz["checkpoints"]["latest"]["6"]["returns"][0] == pytest.approx(as_saved, abs=0.01)
    assert (tmp_path / f"planet_horizons_{label}.png").stat().st_size > 5_000
    proc = subprocess.run([sys.executable, str(SCRIPT), "--horizons", str(run), "--plan-horizons", "0,x"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--plan-horizons" in proc.stderr

    # --budgets: the same weights with a larger CEM search; the trained budget gives what the saved agent gives
    proc = subprocess.run([sys.executable, str(SCRIPT), "--budgets", str(run), "--plan-budgets", "32x2x4,64x3x8",
                           "--horizon-episodes", "1", "--results", str(tmp_path)], env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    bu = json.loads((tmp_path / f"planet_budgets_{label}.json").read_text())
    assert bu["trained_budget"] == [32, 2, 4] and bu["plan_budgets"] == [[32, 2, 4], [64, 3, 8]]
    assert list(bu["checkpoints"]["latest"]) == ["32x2x4", "64x3x8"]
    assert bu["checkpoints"]["latest"]["32x2x4"]["returns"][0] == pytest.approx(as_saved, abs=0.01)
    proc = subprocess.run([sys.executable, str(SCRIPT), "--budgets", str(run), "--plan-budgets", "8x2x9"], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--plan-budgets" in proc.stderr and "elites <= samples" in proc.stderr


def test_a_setting_other_than_the_presets_needs_a_variant_name(tmp_path):
    """``--action-repeat`` / ``--size`` / ``--set`` change the run, so their results must not replace the preset's
    files: without ``--variant`` the script refuses before training anything."""
    for flags in (["--action-repeat", "4"], ["--set", "reward_scale=1"]):
        proc = subprocess.run([sys.executable, str(SCRIPT), "--task", "balance", "--seeds", "0", *flags,
                               "--results", str(tmp_path)], capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2 and "--variant" in proc.stderr and "--action-repeat" in proc.stderr
        assert not any(tmp_path.iterdir())
    proc = subprocess.run([sys.executable, str(SCRIPT), "--task", "balance", "--seeds", "0", "--variant", "ar0",
                           "--action-repeat", "0", "--results", str(tmp_path)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 2 and "--action-repeat" in proc.stderr and ">= 1" in proc.stderr
    assert not any(tmp_path.iterdir())


def test_speed_measures_the_preset_or_another_rssm_size(tmp_path, monkeypatch):
    """``--speed``: planning, update and the rollout step against plain torch, at the preset's RSSM or at
    ``--size`` (a result file of its own, the size said in it)."""
    bench = _module("planet_benchmark", SCRIPT)
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    monkeypatch.setattr(sys, "argv", ["benchmarks/planet.py", "--speed"])
    out = bench.speed("debug", "pendulum-pixels", repeats=2, size="debug")
    assert out["size"] == "debug" and out["rollout_batch"] == 1000
    for key in ("plan_ms_float32", "plan_ms_bfloat16", "update_ms", "rssm_step_ms_float32",
                "plain_torch_step_ms_float32"):
        assert out[key] > 0, key
    assert json.loads((tmp_path / "planet_speed_debug_debug.json").read_text())["size"] == "debug"
    assert bench.speed("debug", "pendulum-pixels", repeats=2)["size"] == "debug"  # the preset's own
    assert (tmp_path / "planet_speed_debug.json").is_file()
