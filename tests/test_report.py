"""``recede report``: per task and setting, the mean final return over seeds with its 95 % bootstrap interval and the
IQM (rliable), learning curves beside the published ones, Markdown a README can include (issue 17 §2)."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from recede.cli import cli

pytest.importorskip("rliable")

from recede.sweep import collect_runs, markdown_table, reference_curves, summarize, unfinished_runs  # noqa: E402


def _run(root: Path, name: str, *, algo: str, env: str, seed: int, final: float, record: str | None = "done",
         preset: str = "debug") -> None:
    """A run directory as a recipe writes it (config.json, metrics.csv) and, in a sweep, its record."""
    run = root / name
    run.mkdir(parents=True)
    (run / "config.json").write_text(json.dumps({"algo": algo, "preset": preset,
                                                 "config": {"env": env, "seed": seed}}))
    rows = [dict(episode=i, kind="seed" if i == 0 else "mpc", ret=final * (i + 1) / 4, env_steps=100 * (i + 1) + seed,
                 episode_s=0.5) for i in range(4)]
    with (run / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    if record == "done":
        result = {"command": f"train {algo}", "eval_return": final, "env_steps": 400 + seed, "wall_s": 10.0 + seed}
        (run / "sweep_result.json").write_text(json.dumps({"state": "done", "result": result}))
    elif record == "failed":
        (run / "sweep_result.json").write_text(json.dumps({"state": "failed", "error": "Error: boom"}))


FINALS = {"lr=0.001": [10.0, 20.0, 30.0, 100.0], "lr=0.0003": [5.0, 5.0, 6.0]}


@pytest.fixture
def sweep_dir(tmp_path) -> Path:
    root = tmp_path / "sweep"
    names = []
    for setting, finals in FINALS.items():
        for seed, final in enumerate(finals):
            name = f"dmc_cartpole-swingup/{setting}/seed-{seed}"
            _run(root, name, algo="tdmpc2", env="dmc:cartpole-swingup", seed=seed, final=final)
            names.append(name)
    _run(root, "dmc_cartpole-swingup/lr=0.0003/seed-3", algo="tdmpc2", env="dmc:cartpole-swingup", seed=3,
         final=999.0, record="failed")
    names.append("dmc_cartpole-swingup/lr=0.0003/seed-3")
    (root / "sweep.json").write_text(json.dumps({"recede_sweep": 1, "runs": [{"name": n} for n in names]}))
    return root


@pytest.fixture
def reference(tmp_path) -> Path:
    ref = tmp_path / "reference"
    (ref / "tdmpc2").mkdir(parents=True)
    (ref / "dmc_vision").mkdir()
    (ref / "tdmpc2" / "tdmpc2__cartpole-swingup.csv").write_text("step,reward,seed\n0,1,1\n0,3,2\n200,50,1\n200,70,2\n")
    (ref / "tdmpc2" / "tdmpc1_cartpole-swingup.csv").write_text("seed,step,return\n1,0,4\n1,300,80\n")
    (ref / "dmc_vision" / "dreamerv3_cartpole_swingup.csv").write_text("step,reward,seed\n100,7,0\n200,9,0\n")
    return ref


def test_table_numbers_are_the_mean_ci_and_iqm_over_seeds(sweep_dir):
    from scipy.stats import trim_mean

    runs = collect_runs(sweep_dir)
    assert len(runs) == 7  # the failed run is left out
    assert unfinished_runs(sweep_dir) == ["dmc_cartpole-swingup/lr=0.0003/seed-3"]
    groups = summarize(runs, reps=2000, seed=0)
    assert [(g.task, g.setting) for g in groups] == [("dmc:cartpole-swingup", s) for s in FINALS]
    for g in groups:
        finals = np.array(FINALS[g.setting])
        assert g.seeds == tuple(range(len(finals))) and g.returns == tuple(finals)
        assert g.mean == pytest.approx(finals.mean())
        assert g.iqm == pytest.approx(trim_mean(finals, 0.25))
        assert finals.min() <= g.ci_low <= g.mean <= g.ci_high <= finals.max()
        assert g.ci_low < g.ci_high
        assert g.env_steps == pytest.approx(np.mean([400 + s for s in g.seeds]))
        assert g.wall_s == pytest.approx(np.mean([10.0 + s for s in g.seeds]))
    assert groups[0].iqm == pytest.approx(25.0)  # mean of the middle two of 10, 20, 30, 100
    np.random.rand(17)  # whatever numpy's global generator did before, the same seed gives the same table
    assert summarize(runs, reps=2000, seed=0) == groups  # a fixed bootstrap seed: the same table every time
    state = np.random.get_state()
    summarize(runs, reps=200, seed=3)
    assert np.random.get_state()[1].tolist() == state[1].tolist()  # the global generator is given back
    table = markdown_table(groups)
    assert "| dmc:cartpole-swingup | lr=0.001 | 0, 1, 2, 3 | **40.0** |" in table
    assert f"{groups[0].ci_low:.1f} – {groups[0].ci_high:.1f} | 25.0 | 402 | 11.5 |" in table


def test_reference_curves_follow_the_recipe_kind(reference):
    state = reference_curves(reference, "dmc:cartpole-swingup", "tdmpc2")
    assert sorted(state) == ["tdmpc1", "tdmpc2"]
    x, mean, _ = state["tdmpc2"]
    assert list(x) == [0.0, 200.0] and list(mean) == [2.0, 60.0]
    assert list(reference_curves(reference, "dmc:cartpole-swingup", "planet")) == ["dreamerv3 (pixels)"]
    assert reference_curves(reference, "cartpole-swingup", "pets") == {}  # not a dm_control task
    assert reference_curves(reference / "missing", "dmc:cartpole-swingup", "tdmpc2") == {}


def test_cli_report_writes_markdown_json_and_a_png_per_task(sweep_dir, reference, tmp_path):
    out = tmp_path / "report"
    res = CliRunner().invoke(cli, ["report", str(sweep_dir), "--out", str(out), "--reference", str(reference)])
    assert res.exit_code == 0, res.output
    record = json.loads(res.stdout.strip().splitlines()[-1])
    assert record["command"] == "report" and record["runs"] == 7 and len(record["groups"]) == 2
    assert record["unfinished"] == ["dmc_cartpole-swingup/lr=0.0003/seed-3"]
    png = out / "curves_dmc_cartpole-swingup.png"
    assert record["plots"] == [str(png)] and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "report.md").read_text().startswith("| task | setting | seeds |")
    assert json.loads((out / "report.json").read_text())["groups"] == record["groups"]
    md = CliRunner().invoke(cli, ["report", str(sweep_dir), "--out", str(out), "--md", "--no-plots"])
    assert md.exit_code == 0 and md.stdout.startswith("| task | setting |") and "**5.3**" in md.stdout


def test_report_on_plain_run_directories_and_without_rliable(tmp_path, monkeypatch):
    for seed, final in enumerate([1.0, 3.0]):
        _run(tmp_path / "runs", f"pets-{seed}", algo="pets", env="cartpole-balance", seed=seed, final=final,
             record=None)
    res = CliRunner().invoke(cli, ["report", str(tmp_path / "runs"), "--no-plots"])
    assert res.exit_code == 0, res.output
    (g,) = json.loads(res.stdout.strip().splitlines()[-1])["groups"]
    # no sweep record: the final return is the last episode's in metrics.csv, the wall time their sum
    assert g["setting"] == "pets, preset debug" and g["returns"] == [1.0, 3.0] and g["wall_s"] == 2.0
    res = CliRunner().invoke(cli, ["report", str(tmp_path / "runs" / "pets-1"), "--no-plots"])
    assert res.exit_code == 0 and json.loads(res.stdout.strip().splitlines()[-1])["groups"][0]["returns"] == [3.0]
    monkeypatch.setitem(sys.modules, "rliable", None)
    res = CliRunner().invoke(cli, ["report", str(tmp_path / "runs"), "--no-plots"])
    assert res.exit_code == 1 and 'pip install "recede[report]"' in res.output
