"""benchmarks/tdmpc2_reacher_targets.py: where a reacher model rests against the training episodes' targets."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest


def _bench():
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "tdmpc2_reacher_targets.py"
    spec = importlib.util.spec_from_file_location("tdmpc2_reacher_targets", script)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_the_finger_kinematics_plus_to_target_is_the_target():
    pytest.importorskip("dm_control")
    from recede.envs import make

    bench = _bench()
    env = make("dmc:reacher-easy")
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        physics = env.unwrapped._env.physics  # a reset with a seed builds a new one
        target = physics.named.data.geom_xpos["target", :2].copy()
        found = bench.finger_xy(physics, obs[None, :2]) + obs[None, 2:4]
        np.testing.assert_allclose(found[0], target, atol=1e-6)
    env.close()


def test_chance_distance_shrinks_with_more_targets_and_is_zero_on_a_dense_grid():
    bench = _bench()
    rng = np.random.default_rng(0)
    few, many = (np.stack([np.sin(a := rng.uniform(0, 2 * np.pi, n)), np.cos(a)], 1) * rng.uniform(.05, .2, (n, 1))
                 for n in (5, 200))
    assert bench.chance_distance(many) < bench.chance_distance(few)
    g = np.linspace(-0.2, 0.2, 201)
    grid = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    assert bench.chance_distance(grid, n=2000) < 0.002


def test_bounded_and_raw_observations_give_the_same_angles_turns_and_target():
    pytest.importorskip("dm_control")
    from recede.envs import make

    bench = _bench()
    raw, bounded = make("dmc:reacher-easy"), make("dmc:reacher-easy", bounded_angles=True)
    obs = [np.stack([raw.reset(seed=2)[0]]), np.stack([bounded.reset(seed=2)[0]])]
    for _ in range(120):  # full shoulder torque: the arm turns over and over
        obs = [np.concatenate([o, e.step(np.array([1.0, 0.3], np.float32))[0][None]])
               for o, e in zip(obs, (raw, bounded), strict=True)]
    (q_raw, t_raw), (q_b, t_b) = bench.split_observation(obs[0], False), bench.split_observation(obs[1], True)
    np.testing.assert_allclose(q_b, q_raw, atol=1e-4)
    np.testing.assert_array_equal(t_b, t_raw)
    assert np.ptp(q_raw[:, 0]) > 2 * np.pi  # the unwrapped shoulder counts its turns


@pytest.mark.parametrize("bounded", [False, True])
def test_it_diagnoses_a_multitask_run_and_writes_its_result(tmp_path, monkeypatch, bounded):
    pytest.importorskip("dm_control")
    from recede import TDMPC2, tdmpc2_preset

    bench = _bench()
    monkeypatch.setattr(bench, "RESULTS", tmp_path)
    run = tmp_path / "mt"
    config = tdmpc2_preset("dmc:cartpole-balance,dmc:reacher-easy", "debug", steps=240, seed_steps=60,
                           max_episode_steps=20, bounded_angles=bounded)
    TDMPC2(config=config, run_dir=run, tensorboard=False).learn()
    res = bench.diagnose(run, episodes=2, rest=5)
    reacher_episodes = sum(int(np.load(f)["info.task"]) == 1 for f in (run / "replay").glob("episode_*.npz"))
    assert res["training_episodes"] == reacher_episodes == len(res["training_targets"]) > 0
    assert all(0.05 - 1e-6 <= np.hypot(*t) <= 0.20 + 1e-6 for t in res["training_targets"])
    assert len(res["episodes"]) == 2 and sum(b["n"] for b in res["reward_fit"]) > 0
    for e in res["episodes"]:
        assert np.isfinite(e["predicted_reward_at_rest"]) and e["rest_to_nearest_training_target"] >= 0
    assert res["summary"]["chance_distance_to_nearest_training_target"] > 0
    assert res["bounded_angles"] is bounded and len(res["training_shoulder_turns"]) == reacher_episodes
    assert res["summary"]["training_episodes_over_one_turn"] <= reacher_episodes
    turns = bench.shoulder_turns(run)
    seeds = bench.seed_episodes(run, 1, 2)
    assert 0 < seeds < reacher_episodes and turns["planned_episodes"] == reacher_episodes - seeds
    assert len(turns["turns"]) == len(turns["returns"]) == turns["planned_episodes"] >= turns["over_one_turn"]
    probe = turns["moved_target_probe"]
    assert probe["moved_onto_finger"] > 0 and np.isfinite(probe["predicted_moved_onto_finger"])
    monkeypatch.setattr("sys.argv", ["x", str(run), "--episodes", "1", "--rest", "5"])
    bench.main()
    assert json.loads((tmp_path / "tdmpc2_reacher_targets_mt.json").read_text())["tasks"][1] == "dmc:reacher-easy"
    # a run's rows replace its own and keep the other runs' (whose run dirs may be gone)
    (tmp_path / "tdmpc2_reacher_turns.json").write_text(json.dumps({"runs": [{"run": "gone"}, {"run": "mt"}]}))
    monkeypatch.setattr("sys.argv", ["x", "--turns", str(run)])
    bench.main()
    rows = json.loads((tmp_path / "tdmpc2_reacher_turns.json").read_text())["runs"]
    assert [r["run"] for r in rows] == ["gone", "mt"] and rows[1]["planned_episodes"] == turns["planned_episodes"]
    assert "provenance" in rows[1]
