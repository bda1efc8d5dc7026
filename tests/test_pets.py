"""The PETS recipe end to end: learning loop, run directory, save/load, SIGKILL resume, CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from recede._io import load_npz
from recede.algos import PETS, load_agent, pets_preset
from recede.cli import cli
from recede.envs import make

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_learn_in_memory_collects_seed_then_mpc_episodes():
    agent = PETS("Pendulum-v1", config=pets_preset("Pendulum-v1", "debug"))
    rows = agent.learn(3)
    assert [r["kind"] for r in rows] == ["seed", "mpc", "mpc"]
    assert agent.env_steps == 60 == agent.buffer.num_transitions
    assert np.isfinite(rows[1]["model_loss"]) and rows[1]["fit_epochs"] >= 1
    a = agent.act(np.zeros(3, np.float32))
    assert a.shape == (1,) and -2.0 <= a[0] <= 2.0


def test_run_directory_layout_and_save_load_gives_identical_actions(tmp_path):
    run = tmp_path / "run"
    agent = PETS("cartpole-balance", config=pets_preset("cartpole-balance", "debug", propagation="ts1"),
                 run_dir=run, tensorboard=True)
    agent.learn(2)
    agent.close()
    for rel in ("config.json", "metrics.csv", "checkpoints/latest/weights.safetensors",
                "checkpoints/latest/state.json", "replay/episode_000001.npz", "plots/learning_curve.png"):
        assert (run / rel).is_file(), rel
    assert list((run / "tb").iterdir())
    assert json.loads((run / "config.json").read_text())["algo"] == "pets"
    assert len((run / "metrics.csv").read_text().strip().splitlines()) == 3  # header + 2 episodes
    assert not list(run.rglob("*.tmp")) and not list(run.rglob("*.pkl")) and not list(run.rglob("*.pt"))

    agent.save(tmp_path / "agent")
    env = make("cartpole-balance")
    obs, _ = env.reset(seed=3)
    observations = [obs + 0.01 * i for i in range(5)]
    agent.reset(seed=11)
    before = [agent.act(o) for o in observations]
    for loaded in (PETS.load(tmp_path / "agent"), load_agent(run)):
        loaded.reset(seed=11)
        after = [loaded.act(o) for o in observations]
        np.testing.assert_array_equal(np.stack(before), np.stack(after))


def test_pickled_checkpoint_is_refused(tmp_path):
    run = tmp_path / "run"
    PETS("Pendulum-v1", config=pets_preset("Pendulum-v1", "debug"), run_dir=run, tensorboard=False).learn(1)
    torch.save({"weights": torch.zeros(3)}, run / "checkpoints" / "latest" / "weights.safetensors")
    with pytest.raises(ValueError, match="pickle"):
        PETS.load(run)
    result = CliRunner().invoke(cli, ["eval", str(run), "--episodes", "1"])
    assert result.exit_code == 2 and "pickle" in result.output


_CHILD = textwrap.dedent("""
    import sys, torch
    torch.set_num_threads(1)
    from recede.algos import PETS, pets_preset
    config = pets_preset("cartpole-swingup", "debug", max_episode_steps=100_000, seed_episodes=1)
    PETS("cartpole-swingup", config=config, run_dir=sys.argv[1], tensorboard=False).learn(50)
""")


def test_sigkill_mid_episode_then_resume_keeps_every_stored_transition(tmp_path):
    run = tmp_path / "run"
    script = tmp_path / "child.py"
    script.write_text(_CHILD)
    child = subprocess.Popen([sys.executable, str(script), str(run)], stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE)
    pending = run / "replay" / "pending.npz"
    deadline = time.monotonic() + 90
    try:
        while time.monotonic() < deadline:
            # wait until at least one episode is stored and the next (an MPC episode) is well under way
            if (run / "replay" / "episode_000001.npz").exists() and pending.exists():
                try:
                    if load_npz(pending)["action"].shape[0] >= 15:
                        break
                except (OSError, ValueError):
                    pass
            if child.poll() is not None:
                pytest.fail(f"the child run ended early: {child.stderr.read().decode()[-2000:]}")
            time.sleep(0.05)
        else:
            pytest.fail("the child run did not reach its third episode in time")
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait(timeout=30)
    assert child.returncode == -signal.SIGKILL

    files = sorted((run / "replay").glob("episode_*.npz"))
    stored = [load_npz(p) for p in files] + [load_npz(pending)]  # what was on disk at the kill
    n_stored = sum(s["action"].shape[0] for s in stored)
    assert n_stored > 0

    agent = PETS("cartpole-swingup", run_dir=run, resume=True, tensorboard=False)
    assert agent.config.max_episode_steps == 100_000  # the run's own config.json wins
    assert len(agent.buffer) == len(stored) and agent.buffer.num_transitions == n_stored
    for ep, arrays in zip(agent.buffer, stored, strict=True):
        for key in ("obs", "action", "reward", "terminated"):
            np.testing.assert_array_equal(getattr(ep, key), arrays[key])
    assert agent.buffer.episodes[-1].info.get("interrupted") == 1
    assert len(agent.metrics) == agent.episodes_done == len(files)

    agent.config = agent.config.replace(max_episode_steps=30)  # finish quickly
    rows = agent.learn(agent.episodes_done + 1)
    assert len(rows) == len(files) + 1 and agent.buffer.num_transitions == n_stored + 30
    again = PETS("cartpole-swingup", run_dir=run, resume=True, tensorboard=False)
    assert again.buffer.num_transitions == n_stored + 30 and len(again.metrics) == len(rows)


def test_resume_rebuilds_metrics_if_killed_between_data_and_checkpoint(tmp_path):
    run = tmp_path / "run"
    PETS("Pendulum-v1", config=pets_preset("Pendulum-v1", "debug"), run_dir=run, tensorboard=False).learn(2)
    import shutil

    shutil.rmtree(run / "checkpoints" / "latest")
    agent = PETS("Pendulum-v1", run_dir=run, resume=True, tensorboard=False)
    assert [r["episode"] for r in agent.metrics] == [0, 1] and agent.env_steps == 40
    with pytest.raises(FileExistsError, match="resume"):
        PETS("Pendulum-v1", config=pets_preset("Pendulum-v1", "debug"), run_dir=run)


def test_cli_train_pets_then_eval_with_video(tmp_path):
    out = tmp_path / "x"
    runner = CliRunner()
    result = runner.invoke(cli, ["train", "pets", "--env", "cartpole-swingup", "--episodes", "2", "--preset", "debug",
                                 "--out", str(out), "--no-tensorboard"])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout.strip().splitlines()[-1])
    assert record["episodes"] == 2 and record["run_dir"] == str(out) and len(record["returns"]) == 2
    result = runner.invoke(cli, ["train", "pets", "--env", "cartpole-swingup", "--episodes", "3", "--preset", "debug",
                                 "--out", str(out), "--resume", "--no-tensorboard"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout.strip().splitlines()[-1])["episodes"] == 3
    gif = tmp_path / "e.gif"
    result = runner.invoke(cli, ["eval", str(out), "--episodes", "2", "--max-steps", "6", "--video", str(gif)])
    assert result.exit_code == 0, result.output
    record = json.loads(result.stdout.strip().splitlines()[-1])
    assert len(record["returns"]) == 2 and record["lengths"] == [6, 6]
    from PIL import Image

    with Image.open(gif) as im:
        assert im.n_frames == 7 and im.size == (600, 400)
    result = runner.invoke(cli, ["train", "pets", "--episodes", "2", "--preset", "debug", "--out", str(out)])
    assert result.exit_code == 2 and "--resume" in result.output


def test_cli_train_alone_runs_the_embedded_default(monkeypatch):
    import recede.cli._train as train_mod

    calls = []
    monkeypatch.setattr(train_mod, "run_pets", lambda **kw: calls.append(kw))
    result = CliRunner().invoke(cli, ["train"])
    assert result.exit_code == 0, result.output
    assert calls and calls[0]["env"] == "cartpole-swingup" and calls[0]["preset"] == "default"


@pytest.mark.slow
def test_pets_balances_the_continuous_cartpole_within_five_episodes():
    agent = PETS("cartpole-balance", config=pets_preset("cartpole-balance", seed=0))
    rows = agent.learn(5)
    assert max(r["ret"] for r in rows) >= 190
