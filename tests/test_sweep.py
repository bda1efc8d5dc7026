"""``recede sweep``: a grid of ``recede train`` runs on Ray or a local pool (issue 17 §1, §4).

Every run here is PETS's debug preset on ``cartpole-balance`` (a few seconds as its own process). What is shown:
the grid and its names; a bad sweep fails before any run starts with one error naming the key; the local pool
(the fallback without Ray) with a run that fails recorded while the others finish; Ray started by the sweep on 2
workers and shut down after; a run inside a sweep equals the same ``recede train`` on its own, bit for bit; a
sweep killed mid-way and resumed finishes every run exactly once, with the results of an uninterrupted sweep.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from recede.cli import cli
from recede.sweep import Sweep, SweepSpec, spec_from_mapping, split_values
from recede.sweep._run import HEADER, RECORD, launches

FLAGS = ["--preset", "debug", "--episodes", "2", "--no-tensorboard"]
SRC = str(Path(__file__).resolve().parents[1] / "src")


def _invoke(args: list[str]) -> tuple[int, str, dict | None]:
    res = CliRunner().invoke(cli, args)
    try:
        record = json.loads(res.stdout.strip().splitlines()[-1])
    except (json.JSONDecodeError, IndexError):
        record = None
    return res.exit_code, res.output, record


def _env() -> dict[str, str]:
    env = dict(os.environ, OMP_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([SRC, *[p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p]])
    return env


def _returns(run: Path) -> list[str]:
    import csv

    return [r["ret"] for r in csv.DictReader((run / "metrics.csv").open())]


def _weights(run: Path) -> bytes:
    return (run / "checkpoints" / "latest" / "weights.safetensors").read_bytes()


# ------------------------------------------------------------------------------------------------ the grid
def test_the_grid_is_envs_x_settings_x_seeds_each_a_recede_train_command():
    spec = SweepSpec("pets", ["cartpole-balance", "Pendulum-v1"], [0, 1],
                     {"lr": ["1e-3", "3e-4"], "horizon": 7, "learned_reward": [True, False]}, ["--preset", "debug"],
                     options=[("horizon", "--horizon"), ("learned_reward", "--learned-reward")],
                     switches=["learned_reward"])
    runs = spec.runs()
    assert len(runs) == 2 * 2 * 2 * 2
    first = runs[0]
    assert first.name == "cartpole-balance/lr=1e-3,horizon=7,learned_reward=true/seed-0"
    assert first.args == ("train", "pets", "--env", "cartpole-balance", "--seed", "0", "--set", "lr=1e-3",
                          "--horizon", "7", "--learned-reward", "--threads", "1", "--preset", "debug")
    assert "--learned-reward" not in runs[2].args and runs[2].name.endswith("learned_reward=false/seed-0")
    assert [r.seed for r in runs[:2]] == [0, 1] and runs[-1].env == "Pendulum-v1"
    assert SweepSpec("pets", "x", 3).runs()[0].name == "x/default/seed-3"
    assert SweepSpec("tdmpc2", "dmc:cartpole-swingup", [0]).runs()[0].name == "dmc_cartpole-swingup/default/seed-0"
    multi = SweepSpec("tdmpc2", ["dmc:cartpole-balance+dmc:reacher-easy", "dmc:cartpole-balance"], [0]).runs()
    assert multi[0].args[:4] == ("train", "tdmpc2", "--env", "dmc:cartpole-balance,dmc:reacher-easy")
    assert "+" in multi[0].name and multi[1].args[3] == "dmc:cartpole-balance"
    assert split_values("[64,64],[128,128]") == ["[64,64]", "[128,128]"] and split_values("1e-3,3e-4") == ["1e-3",
                                                                                                        "3e-4"]
    with pytest.raises(ValueError, match="same run directory"):
        SweepSpec("pets", ["a"], [0], {"tag": ["a/b", "a:b"]})
    with pytest.raises(ValueError, match="--seed is set by the sweep"):
        SweepSpec("pets", ["a"], [0], flags=["--seed", "3"])
    with pytest.raises(ValueError, match="true or false"):
        SweepSpec("pets", ["a"], [0], {"learned_reward": ["yes"]}, options=[("learned_reward", "--learned-reward")],
                  switches=["learned_reward"])


def test_a_bad_sweep_file_gets_one_error_naming_the_key(tmp_path):
    with pytest.raises(ValueError, match=r"unknown key 'seed'; valid keys: recipe, env, seeds"):
        spec_from_mapping({"recipe": "pets", "env": "cartpole-balance", "seed": [0]})
    with pytest.raises(ValueError, match="seeds must be a list of ints"):
        spec_from_mapping({"recipe": "pets", "env": "cartpole-balance", "seeds": "0,1"})
    with pytest.raises(ValueError, match="settings.lr"):
        spec_from_mapping({"recipe": "pets", "env": "e", "seeds": [0], "settings": {"lr": {"a": 1}}})
    spec, how = spec_from_mapping({"recipe": "pets", "env": ["a", "b"], "seeds": [0, 1], "workers": 2,
                                   "settings": {"lr": [0.001, 0.0003], "particles": 3}, "flags": ["--preset", "debug"]})
    assert len(spec.runs()) == 8 and how == {"workers": 2}
    assert spec.runs()[0].name == "a/lr=0.001,particles=3/seed-0"

    out = tmp_path / "sweep"
    bad = tmp_path / "bad.toml"
    bad.write_text('recipe = "pets"\nenv = "cartpole-balance"\nseeds = [0, 1]\nworkres = 2\n')
    code, text, _ = _invoke(["sweep", "--file", str(bad), "--out", str(out)])
    assert code == 2 and "'workres'" in text and "valid keys" in text and "workers" in text
    assert not out.exists()  # nothing started
    # a flag recede train does not know fails before any run starts, with the recipe's own error
    code, text, _ = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0", "--episods", "2",
                             "--out", str(out)])
    assert code == 2 and "No such option" in text and "--episods" in text and not out.exists()
    code, text, _ = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0", "--planner", "nope",
                             "--out", str(out)])
    assert code == 2 and "'nope' is not one of 'cem', 'icem'" in text and not out.exists()
    code, text, _ = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0", "--set", "lrr=1,2",
                             "--out", str(out)])
    assert code == 2 and "no setting 'lrr'" in text and "valid:" in text and not out.exists()
    code, text, _ = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0", "--seed", "1",
                             "--out", str(out)])
    assert code == 2 and "--seed is set by the sweep" in text


# ------------------------------------------------------------------------------------------------ local pool
@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """A sweep of 4 debug runs on the local pool (the executor when Ray is missing): lr 1e-3 and -1 (which PETS
    refuses) x seeds 0, 1, with Ray made unimportable so that ``auto`` falls back to the pool."""
    out = tmp_path_factory.mktemp("sweeps") / "local"
    blocked = sys.modules.get("ray", "absent")
    sys.modules["ray"] = None  # import ray -> ImportError
    try:
        code, text, record = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0,1",
                                      "--set", "lr=1e-3,-1", *FLAGS, "--workers", "2", "--out", str(out)])
    finally:
        if blocked == "absent":
            del sys.modules["ray"]
        else:
            sys.modules["ray"] = blocked
    return out, code, text, record


def test_local_pool_records_a_failing_run_and_the_others_finish(local_sweep):
    out, code, text, record = local_sweep
    assert code == 1, text  # a run failed: the sweep says so in its exit code
    assert record["executor"] == "local" and record["done"] == 2 and record["failed"] == 2
    runs = {r["run"]: r for r in record["runs"]}
    for seed in (0, 1):
        ok, bad = runs[f"cartpole-balance/lr=1e-3/seed-{seed}"], runs[f"cartpole-balance/lr=-1/seed-{seed}"]
        assert ok["state"] == "done" and ok["env_steps"] > 0 and ok["eval_return"] is not None
        assert (Path(ok["run_dir"]) / "config.json").is_file() and ok["attempts"] == 1
        assert bad["state"] == "failed" and "lr > 0" in bad["error"] and bad["attempts"] == 2  # one retry
        rec = json.loads((Path(bad["run_dir"]) / RECORD).read_text())
        assert rec["exit_code"] == 2 and any("lr > 0" in line for line in rec["log_tail"])
        assert launches(out / f"cartpole-balance/lr=-1/seed-{seed}.log") == 2
        done = json.loads((Path(ok["run_dir"]) / RECORD).read_text())
        assert done["state"] == "done" and done["result"]["command"] == "train pets"
        assert done["result"]["returns"] == [float(x) for x in _returns(Path(ok["run_dir"]))]
    manifest = json.loads((out / "sweep.json").read_text())
    assert [r["name"] for r in manifest["runs"]] == list(runs)
    # recede eval reads a sweep's run directory as any other
    code, text, ev = _invoke(["eval", runs["cartpole-balance/lr=1e-3/seed-0"]["run_dir"], "--episodes", "1",
                              "--max-steps", "3"])
    assert code == 0 and ev["lengths"] == [3], text


def test_a_sweep_run_equals_the_same_run_on_its_own_bit_for_bit(local_sweep, tmp_path):
    out, *_ = local_sweep
    mine = out / "cartpole-balance/lr=1e-3/seed-1"
    alone = tmp_path / "alone"
    proc = subprocess.run([sys.executable, "-m", "recede", "train", "pets", "--env", "cartpole-balance", "--seed",
                           "1", "--set", "lr=1e-3", *FLAGS, "--out", str(alone)], env=_env(), capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert _weights(mine) == _weights(alone)
    assert _returns(mine) == _returns(alone)
    result = json.loads((mine / RECORD).read_text())["result"]
    assert result["returns"] == json.loads(proc.stdout.strip().splitlines()[-1])["returns"]


def test_resume_keeps_the_sweep_it_continues(local_sweep, tmp_path):
    out, *_ = local_sweep
    code, text, _ = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0,1,2", "--set",
                             "lr=1e-3,-1", *FLAGS, "--out", str(out), "--resume"])
    assert code == 2 and "seeds" in text and "differs from the sweep's saved seeds" in text
    code, text, _ = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0,1", "--set",
                             "lr=1e-3,-1", *FLAGS, "--out", str(out)])
    assert code == 2 and "already exists" in text and "--resume" in text
    code, text, _ = _invoke(["sweep", "--resume", "--out", str(tmp_path / "none")])
    assert code == 2 and "not a sweep directory" in text


# ------------------------------------------------------------------------------------------------ Ray
def test_ray_sweep_of_4_debug_runs_on_2_workers(tmp_path):
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()
    out = tmp_path / "ray"
    code, text, record = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0-3", *FLAGS,
                                  "--executor", "ray", "--workers", "2", "--out", str(out)])
    assert code == 0, text
    assert not ray.is_initialized()  # the sweep started Ray and shut it down
    assert record["executor"] == "ray" and record["done"] == 4 and record["failed"] == 0
    records = [json.loads((Path(r["run_dir"]) / RECORD).read_text()) for r in record["runs"]]
    assert all(r["state"] == "done" and r["attempt"] == 1 for r in records)
    # never more than 2 at once: at each start, count the runs under way
    spans = [(r["started"], r["finished"]) for r in records]
    assert max(sum(s <= t < f for s, f in spans) for t, _ in spans) <= 2
    assert [r["result"]["seed"] for r in records] == [0, 1, 2, 3]


# ------------------------------------------------------------------------------------------------ kill + resume
KILL_FLAGS = ["--preset", "debug", "--episodes", "2", "--no-tensorboard"]  # a checkpoint after each


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweeps") / "whole"
    code, text, record = _invoke(["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0-2", *KILL_FLAGS,
                                  "--executor", "local", "--workers", "2", "--out", str(out)])
    assert code == 0, text
    return out


def _children_of(path: Path) -> list[int]:
    """Processes whose command line names ``path`` (a sweep's runs), from /proc."""
    pids = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if str(path).encode() in (p / "cmdline").read_bytes():
                    pids.append(int(p.name))
            except OSError:
                continue
    return pids


def _ray_or_skip() -> str:
    pytest.importorskip("ray")
    return "ray"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; the children die with the sweep")
@pytest.mark.parametrize("executor, sig", [("local", signal.SIGTERM), ("local", signal.SIGKILL),
                                           ("ray", signal.SIGTERM)],
                         ids=["local-SIGTERM", "local-SIGKILL", "ray-SIGTERM"])
def test_kill_a_sweep_mid_way_and_resume_every_run_finishes_once(uninterrupted, tmp_path, executor, sig):
    """Killed right after the second run's first checkpoint (run 1 finished, run 2 half-way, run 3 not started),
    then resumed (on the local pool: the executors are interchangeable)."""
    if executor == "ray":
        _ray_or_skip()
    out = tmp_path / "killed"
    args = ["sweep", "pets", "--env", "cartpole-balance", "--seeds", "0-2", *KILL_FLAGS, "--executor", executor,
            "--workers", "1", "--out", str(out)]
    sweep = subprocess.Popen([sys.executable, "-m", "recede", *args], env=_env(), stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE)
    first, second = out / "cartpole-balance/default/seed-0", out / "cartpole-balance/default/seed-1"
    deadline = time.monotonic() + 240
    try:
        while not ((first / RECORD).is_file() and (second / "checkpoints/latest/state.json").is_file()):
            assert sweep.poll() is None, sweep.stderr.read().decode()[-3000:]
            assert time.monotonic() < deadline, "the sweep did not get half-way in time"
            time.sleep(0.02)
        os.kill(sweep.pid, sig)
        sweep.wait(timeout=60)
    finally:
        if sweep.poll() is None:
            sweep.kill()
    assert sweep.returncode == (128 + sig if sig == signal.SIGTERM else -sig)
    for _ in range(100):  # its children go with it (SIGTERM: the sweep stops them; SIGKILL: they die with it)
        if not _children_of(out):
            break
        time.sleep(0.1)
    assert not _children_of(out)
    finished = (first / RECORD).read_bytes()
    assert not (second / RECORD).exists() and not (out / "cartpole-balance/default/seed-2").exists()

    code, text, record = _invoke(["sweep", "--resume", "--out", str(out), "--executor", "local", "--workers", "2"])
    assert code == 0, text
    assert record["skipped"] == 1 and record["done"] == 3
    assert (first / RECORD).read_bytes() == finished  # a finished run is not run again
    logs = {s: (out / f"cartpole-balance/default/seed-{s}.log").read_text() for s in range(3)}
    assert [launches(out / f"cartpole-balance/default/seed-{s}.log") for s in range(3)] == [1, 2, 1]
    assert "resumed from its checkpoint" in logs[1].split(HEADER)[-1]
    for s in range(3):  # the results of a sweep that was never interrupted
        run, ref = out / f"cartpole-balance/default/seed-{s}", uninterrupted / f"cartpole-balance/default/seed-{s}"
        assert _returns(run) == _returns(ref), s
        assert _weights(run) == _weights(ref), s
        assert json.loads((run / RECORD).read_text())["result"]["returns"] == \
            json.loads((ref / RECORD).read_text())["result"]["returns"]


def test_sweep_library_api_runs_and_reports_status(tmp_path):
    """The same sweep from Python: ``Sweep(spec, out).run()`` with a progress callback."""
    spec = SweepSpec("pets", ["cartpole-balance"], [0], flags=FLAGS)
    seen = []
    result = Sweep(spec, tmp_path / "api", executor="local", workers=1, retries=0).run(on_update=seen.append)
    assert result.failed == 0 and [r.state for r in result.runs] == ["done"]
    assert seen[-1][0].state == "done" and seen[-1][0].env_steps == result.runs[0].env_steps
    assert result.to_dict()["runs"][0]["run_dir"] == str(tmp_path / "api" / "cartpole-balance/default/seed-0")
    again = Sweep(spec, tmp_path / "api", executor="local").run(resume=True)
    assert again.executor is None and again.runs[0].attempts == 0  # nothing to run


def test_sweep_overhead_benchmark_runs_in_its_quick_mode(tmp_path):
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "sweep_overhead.py"
    proc = subprocess.run([sys.executable, str(script), "--quick", "--executors", "local", "--results", str(tmp_path)],
                          env=_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((tmp_path / "sweep_overhead_quick.json").read_text())
    local = data["executors"]["local"]
    assert data["quick"] and data["runs"] == 2 and len(local["child_walls_s"]) == 2
    assert local["wall_s"] > 0 and local["ratio"] == pytest.approx(local["wall_s"] / data["alone"]["wall_s"], rel=1e-2)
    assert data["provenance"]["versions"]["torch"]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
def test_sweep_overhead_benchmark_accounts_for_rays_processes(tmp_path):
    pytest.importorskip("ray")
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "sweep_overhead.py"
    proc = subprocess.run([sys.executable, str(script), "--ray-processes", "1", "--results", str(tmp_path)],
                          env=_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((tmp_path / "sweep_overhead_ray_processes.json").read_text())
    names = [r["name"] for r in data["processes"]]
    assert "raylet" in names and sum(n.startswith("ray::") for n in names) >= 2  # the node and its workers
    assert data["startup_cpu_s"] == pytest.approx(sum(r["startup_cpu_s"] for r in data["processes"]), abs=0.05)
    assert data["startup_cpu_s"] > 0 and data["idle_cpu_s"] >= 0 and data["init_s"] > 0 and data["close_s"] > 0


def test_the_documented_sweep_file_is_a_valid_sweep():
    import re

    from recede.cli._sweep import recipe_options

    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

    page = (Path(__file__).resolve().parents[1] / "docs" / "sweeps.md").read_text()
    (block,) = re.findall(r"^```toml\n(.*?)^```", page, re.MULTILINE | re.DOTALL)
    options, switches, _ = recipe_options("pets")
    spec, how = spec_from_mapping(tomllib.loads(block), options=options, switches=sorted(switches))
    assert len(spec.runs()) == 6 and how == {"out": "sweeps/pets-lr", "workers": 2}
    assert spec.runs()[0].args[:8] == ("train", "pets", "--env", "cartpole-balance", "--seed", "0", "--set",
                                       "lr=0.001")
    assert "--particles" in spec.runs()[0].args  # an option of recede train pets is passed as that option


def test_muzero_benchmark_trains_its_seeds_as_a_sweep(tmp_path):
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "muzero.py"
    proc = subprocess.run([sys.executable, str(script), "--env", "CartPole-v1", "--seeds", "0", "--env-steps", "40",
                           "--preset", "debug", "--results", str(tmp_path), "--out", str(tmp_path / "sweep")],
                          env=_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    (run,) = json.loads((tmp_path / "muzero.json").read_text())["runs"]
    assert run["env_steps"] == 40 and len(run["eval_returns"]) == 10 and run["provenance"]["commit"]
    assert run["run_dir"] == str(tmp_path / "sweep" / "CartPole-v1/default/seed-0")
    assert json.loads((Path(run["run_dir"]) / RECORD).read_text())["state"] == "done"


def test_the_live_view_shows_every_run_on_a_terminal():
    from rich.console import Console

    from recede.cli._sweep import _View
    from recede.sweep import RunStatus

    statuses = [RunStatus("e/default/seed-0", "done", 1, 18.0, 52, 3.1),
                RunStatus("e/default/seed-1", "running", 2, 14.0, 34, 1.0),
                RunStatus("e/default/seed-2", "failed", 2, None, None, 0.5, "Error: boom"),
                RunStatus("e/default/seed-3", "pending", 0, None, None, None)]
    console = Console(record=True, width=120)
    console.print(_View(["x"])._table(statuses))
    text = console.export_text()
    assert "1 done, 1 running, 1 failed, 1 pending" in text
    for s in statuses:
        assert s.name in text and s.state in text
    assert "18.0" in text and "52" in text and "Error: boom" in text
