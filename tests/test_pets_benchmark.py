"""benchmarks/pets.py: its seeds train through ``recede sweep`` into the result files they always had, with the same
returns and env steps as the script's earlier in-process loop, and ``--report`` reads them as before."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.usefixtures("one_torch_thread")

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "pets.py"
# the keys of a seed's result file as the script wrote them before its seeds ran through a sweep
KEYS = {"task", "env", "seed", "episodes", "env_steps", "wall_s", "returns", "plan_ms", "fit_s", "config",
        "torch_threads", "episode5_return", "pass", "oracle_return", "oracle_wall_s", "provenance"}
# one setting that is an option of recede train pets (--horizon), one on/off option, one that only --set reaches
SETTINGS = {"horizon": 4, "learned_reward": True, "lr": 2e-3}


def test_seeds_through_the_sweep_equal_the_old_in_process_loop(tmp_path, monkeypatch, capsys):
    from recede.algos import PETS, pets_preset

    env = dict(os.environ, OMP_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])]))
    sets = [f"{k}={json.dumps(v)}" for k, v in SETTINGS.items()]
    proc = subprocess.run([sys.executable, str(SCRIPT), "--task", "balance", "--seeds", "0", "1", "--episodes", "5",
                           "--preset", "debug", "--oracle", "--set", *sets, "--results", str(tmp_path)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    sweep = tmp_path / "runs" / "custom_pets_balance_sweep_s0-1" / "cartpole-balance"
    for seed in (0, 1):
        res = json.loads((tmp_path / f"custom_pets_balance_s{seed}.json").read_text())  # custom: --set, --episodes
        assert KEYS <= set(res) and set(res) - KEYS == {"run_dir"}
        assert Path(res["run_dir"]) == sweep / "horizon=4,learned_reward=true,lr=0.002" / f"seed-{seed}"
        command = json.loads((Path(res["run_dir"]) / "sweep_result.json").read_text())["command"]
        assert command[:6] == ["recede", "train", "pets", "--env", "cartpole-balance", "--seed"]
        assert "--horizon" in command and "--learned-reward" in command and "lr=0.002" in command
        # the old loop: the agent of pets_preset(env, preset, seed=N, **settings) learning E episodes in one call
        config = pets_preset("cartpole-balance", "debug", seed=seed, **SETTINGS)
        agent = PETS("cartpole-balance", config=config, run_dir=tmp_path / f"old{seed}", tensorboard=False)
        rows = agent.learn(5)
        agent.close()
        assert res["returns"] == [round(float(r["ret"]), 2) for r in rows]
        assert res["env_steps"] == int(rows[-1]["env_steps"]) and res["episodes"] == 5
        assert res["config"] == {**config.to_dict(), "episodes": 5}  # the run's config says its episodes too
        assert res["plan_ms"][0] is None and all(m > 0 for m in res["plan_ms"][1:]) and res["wall_s"] > 0
        assert res["episode5_return"] == res["returns"][4] and res["pass"] is False and res["oracle_return"] > 0
    # --report reads the result files (a custom run is left out until it is named as the benchmark's)
    bench = importlib.util.spec_from_file_location("pets_benchmark", SCRIPT)
    mod = importlib.util.module_from_spec(bench)
    bench.loader.exec_module(mod)
    monkeypatch.setattr(mod, "RESULTS", tmp_path)
    (tmp_path / "custom_pets_balance_s0.json").rename(tmp_path / "pets_balance_s0.json")
    mod.report()
    assert "| balance | episode-5 return >= 190 | 0 | 5 |" in capsys.readouterr().out
    assert [r["seed"] for r in json.loads((tmp_path / "pets.json").read_text())["runs"]] == [0]
    with pytest.raises(SystemExit, match="use --episodes"):
        mod.train_seeds("balance", [0], 3, False, {"episodes": 4}, preset="debug", out=tmp_path / "bad")
    with pytest.raises(SystemExit, match="unknown PETS settings"):
        mod.train_seeds("balance", [0], 3, False, {"horizonn": 4}, preset="debug", out=tmp_path / "bad")
