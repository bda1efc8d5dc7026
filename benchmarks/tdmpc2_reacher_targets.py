"""Where a TD-MPC2 model of reacher-easy fails (issue 18): does it park the finger where a *training* episode's
target was instead of at the episode's own?

    python benchmarks/tdmpc2_reacher_targets.py RUN_DIR [RUN_DIR ...] [--episodes 10]
        # -> results/tdmpc2_reacher_targets_<run>.json, one per run (one-task or multi-task runs alike)
    python benchmarks/tdmpc2_reacher_targets.py --turns RUN_DIR [RUN_DIR ...]
        # -> results/tdmpc2_reacher_turns.json: the replay's shoulder turns alone (no evaluation; seconds a run);
        #    the given runs' rows replace theirs there, the other runs' rows are kept (run dirs need not outlive them)

For a finished run (its replay and latest checkpoint) it reports:

- the training targets: every reacher episode of the replay has one target, at the finger's position (the
  forward kinematics of the observed joint angles, by MuJoCo) plus the observed ``to_target`` vector;
- the reward head on the replay's own transitions, by the finger's distance to the target after the step (how
  sharp the model's reward edge is where it was trained);
- noise-free evaluation episodes on the final evaluation's resets (seeds 1 000 000 + i, as ``TDMPC2.evaluate``):
  the return, where the finger rests (its mean position over the last ``--rest`` agent steps), how far that is
  from the episode's target and from the nearest training target, and the model's predicted reward there
  beside the real one;
- chance: how far the nearest training target is from a point drawn as reacher draws its targets (angle
  uniform, radius uniform in [0.05, 0.20]), the distance a resting place would have if it ignored the training
  targets.

It also counts the training episodes whose shoulder swept more than one full turn (the arm spun round): with the
suite's raw shoulder angle such an episode shows the encoder angles no other episode had.

A model that reads ``to_target`` rests at the episode's target; one that has learnt the training targets'
positions rests near one of those, with its reward head predicting the full reward where the real one is 0.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import provenance  # noqa: E402

from recede._io import atomic_write_json

RESULTS = Path(__file__).resolve().parent / "results"
TASK = "dmc:reacher-easy"
EVAL_SEED = 1_000_000  # TDMPC2.evaluate's default: episode i starts from seed EVAL_SEED + i
BINS = (0.0, 0.05, 0.06, 0.07, 0.08, 0.10, 0.12, 0.20, 1.0)  # finger-to-target distance after the step


def finger_xy(physics, qpos: np.ndarray) -> np.ndarray:
    """``qpos [N, 2]`` (the observed joint angles) -> the finger's ``[N, 2]`` position, by MuJoCo's kinematics."""
    out = np.empty((len(qpos), 2))
    for i, q in enumerate(qpos):
        with physics.reset_context():
            physics.data.qpos[:] = q
        out[i] = physics.named.data.geom_xpos["finger", :2]
    return out


def split_observation(obs: np.ndarray, bounded: bool) -> tuple[np.ndarray, np.ndarray]:
    """Reacher's ``obs [T, 6]`` (or ``[T, 7]`` with ``bounded_angles``: the shoulder as cos, sin) -> the joint
    angles ``[T, 2]`` (the shoulder unwrapped along the episode, so it counts whole turns) and ``to_target [T, 2]``."""
    if not bounded:
        q = obs[:, :2].astype(np.float64)
        q[:, 0] = np.unwrap(q[:, 0])
        return q, obs[:, 2:4]
    shoulder = np.unwrap(np.arctan2(obs[:, 1], obs[:, 0]))
    return np.stack([shoulder, obs[:, 2]], 1), obs[:, 3:5]


def replay_episodes(run_dir: Path, task_index: int, multitask: bool) -> list:
    """The run's stored reacher episodes (``recede.data.Episode``: ``obs [T+1, 6]``, ``action [T, A]``,
    ``reward [T]``), read by the run's own replay buffer."""
    from recede.data import ReplayBuffer

    replay = run_dir / "replay"
    if not replay.is_dir():
        raise ValueError(f"{run_dir}: no replay/ folder (a finished run directory was expected)")
    eps = [e for e in ReplayBuffer(replay) if not multitask or int(e.info["task"]) == task_index]
    if not eps:
        raise ValueError(f"{run_dir}: no {TASK} episodes in its replay")
    return eps


def chance_distance(targets: np.ndarray, n: int = 20_000, seed: int = 0) -> float:
    """Mean distance from a point drawn as reacher draws targets to the nearest of ``targets [K, 2]``."""
    rng = np.random.default_rng(seed)
    angle, radius = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.05, 0.20, n)
    pts = np.stack([radius * np.sin(angle), radius * np.cos(angle)], 1)
    return float(np.linalg.norm(pts[:, None] - targets[None], axis=2).min(1).mean())


def seed_episodes(run_dir: Path, task_index: int, tasks: int) -> int:
    """How many of task ``task_index``'s episodes were random seed episodes (the run's metrics, round-robin)."""
    import csv

    with open(run_dir / "metrics.csv", newline="") as f:
        return sum(1 for row in csv.DictReader(f)
                   if row["kind"] == "seed" and int(row["episode"]) % tasks == task_index)


def shoulder_turns(run_dir: Path) -> dict:
    """The replay's reacher episodes: how far the shoulder swept in each (in turns) against its return, for the
    episodes collected by the planner (after the random seed episodes)."""
    from recede import TDMPC2

    agent = TDMPC2.load(run_dir)
    n, ti = len(agent.tasks), agent.tasks.index(TASK)
    bounded = bool(getattr(agent.config, "bounded_angles", False))
    eps = replay_episodes(run_dir, ti, n > 1)[seed_episodes(run_dir, ti, n):]
    turns = [float(np.ptp(split_observation(e.obs, bounded)[0][:, 0]) / (2 * np.pi)) for e in eps]
    rets = [float(e.reward.sum()) for e in eps]
    over = [r for r, t in zip(rets, turns, strict=True) if t > 1]
    within = [r for r, t in zip(rets, turns, strict=True) if t <= 1]
    probe = moved_target_probe(agent, replay_episodes(run_dir, ti, n > 1), bounded)
    return dict(run=run_dir.name, bounded_angles=bounded, moved_target_probe=probe,
                planned_episodes=len(eps), over_one_turn=len(over),
                return_over_one_turn=float(np.mean(over)) if over else None,
                return_within_one_turn=float(np.mean(within)) if within else None,
                max_turns=max(turns) if turns else None, turns=turns, returns=rets)


def predicted_reward(model, obs: np.ndarray, action: np.ndarray, obs_dim: int, action_dim: int) -> np.ndarray:
    """The model's reward for ``obs [N, O_task]`` and ``action [N, A_task]``, both zero-padded to the model's
    sizes (as a multi-task model sees a task): ``[N]``."""
    x = np.zeros((len(obs), obs_dim), np.float32)
    x[:, : obs.shape[1]] = obs
    a = np.zeros((len(action), action_dim), np.float32)
    a[:, : action.shape[1]] = action
    with torch.no_grad():
        z, at = model.encode(torch.as_tensor(x)), torch.as_tensor(a)
        return model.reward(z, at, model.step(z, at)).numpy().reshape(-1)


def moved_target_probe(agent, eps: list, bounded: bool, n: int = 6000, seed: int = 0) -> dict:
    """Does the reward head read ``to_target``? Replay states with the target moved: ``n`` states drawn from the
    replay; half get a target on the finger (within ~0.012), half one drawn as reacher draws them; the predicted
    reward (of 4) on those whose own target was far (> 0.1) and the new one near (< 0.03), and the reverse. A head
    that reads ``to_target`` predicts near 4 on the first and 0 on the second; one that has learnt where the
    rewarding joint angles were predicts little on the first."""
    ti = agent.tasks.index(TASK)
    model = agent.mpcs[ti].model
    physics = agent.for_task(TASK).make_env().unwrapped._env.physics
    obs = np.concatenate([e.obs for e in eps])
    rng = np.random.default_rng(seed)
    o = obs[rng.integers(0, len(obs), n)].astype(np.float32)
    q, to_target = split_observation(o, bounded)
    to_target = to_target.copy()  # a view of ``o``, which is rewritten below
    finger = finger_xy(physics, q)
    angle, radius = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.05, 0.20, n)
    target = np.stack([radius * np.sin(angle), radius * np.cos(angle)], 1)
    target[: n // 2] = finger[: n // 2] + rng.normal(0, 0.012, (n // 2, 2))
    new = target - finger
    o[:, slice(3, 5) if bounded else slice(2, 4)] = new
    pred = predicted_reward(model, o, np.zeros((n, 1), np.float32), agent.obs_dim, agent.action_dim)
    was, now = np.linalg.norm(to_target, axis=1), np.linalg.norm(new, axis=1)
    moved_on, moved_off = (was > 0.1) & (now < 0.03), (was < 0.03) & (now > 0.1)
    return dict(states=n, moved_onto_finger=int(moved_on.sum()),
                predicted_moved_onto_finger=float(pred[moved_on].mean()) if moved_on.any() else None,
                moved_away=int(moved_off.sum()),
                predicted_moved_away=float(pred[moved_off].mean()) if moved_off.any() else None)


def diagnose(run_dir: Path, episodes: int, rest: int) -> dict:
    from recede import TDMPC2

    agent = TDMPC2.load(run_dir)
    multitask = len(agent.tasks) > 1
    ti = agent.tasks.index(TASK)
    task = agent.for_task(TASK)
    model = agent.mpcs[ti].model  # the task-bound model (one task: the model itself)
    O, A = agent.obs_dim, agent.action_dim
    probe = task.make_env()
    physics = probe.unwrapped._env.physics

    # the training targets, and the reward head on the replay's own transitions
    bounded = bool(getattr(agent.config, "bounded_angles", False))
    eps = replay_episodes(run_dir, ti, multitask)
    targets, dist, real, pred, turns = [], [], [], [], []
    for e in eps:
        obs = e.obs
        q, to_target = split_observation(obs, bounded)
        tg = finger_xy(physics, q[:1]) + to_target[:1]
        targets.append(tg[0])
        turns.append(float(np.ptp(q[:, 0]) / (2 * np.pi)))
        pred.append(predicted_reward(model, obs[:-1], e.action, O, A))
        dist.append(np.linalg.norm(to_target[1:], axis=1))
        real.append(e.reward)
    targets = np.array(targets)
    dist, real, pred = (np.concatenate(v) for v in (dist, real, pred))
    fit = []
    for lo, hi in zip(BINS[:-1], BINS[1:], strict=True):
        k = (dist >= lo) & (dist < hi)
        if k.any():
            fit.append(dict(dist=[lo, hi], n=int(k.sum()), reward=float(real[k].mean()),
                            predicted=float(pred[k].mean())))

    # noise-free evaluation episodes on the final evaluation's resets
    rows = []
    for i in range(episodes):
        env = task.make_env()
        obs, _ = env.reset(seed=EVAL_SEED + i)
        task.reset(EVAL_SEED + i)
        ph = env.unwrapped._env.physics
        target = ph.named.data.geom_xpos["target", :2].copy()
        total, fingers, r_real, r_pred = 0.0, [], [], []
        for _ in range(task.episode_limit):
            action = task.act(obs)
            r_pred.append(float(predicted_reward(model, np.asarray(obs)[None], np.asarray(action)[None], O, A)[0]))
            obs, r, term, trunc, _ = env.step(action)
            total += float(r)
            r_real.append(float(r))
            fingers.append(ph.named.data.geom_xpos["finger", :2].copy())
            if term or trunc:
                break
        env.close()
        at_rest = np.mean(fingers[-rest:], 0)
        rows.append(dict(episode=i, ret=total, target=target.tolist(), rest=at_rest.tolist(),
                         rest_to_target=float(np.linalg.norm(at_rest - target)),
                         rest_to_nearest_training_target=float(np.linalg.norm(targets - at_rest, axis=1).min()),
                         target_to_nearest_training_target=float(np.linalg.norm(targets - target, axis=1).min()),
                         reward_at_rest=float(np.mean(r_real[-rest:])),
                         predicted_reward_at_rest=float(np.mean(r_pred[-rest:]))))
        print(f"{run_dir.name} episode {i}: return {total:6.1f}, rests {rows[-1]['rest_to_target']:.3f} from its "
              f"target and {rows[-1]['rest_to_nearest_training_target']:.3f} from a training target; reward there "
              f"{rows[-1]['reward_at_rest']:.2f}, predicted {rows[-1]['predicted_reward_at_rest']:.2f}", flush=True)
    probe.close()
    failed = [r for r in rows if r["reward_at_rest"] < 0.5]  # the last ``rest`` steps outside the target
    summary = dict(
        mean_return=float(np.mean([r["ret"] for r in rows])),
        failed=len(failed),
        failed_rest_to_nearest_training_target=float(np.mean([r["rest_to_nearest_training_target"]
                                                              for r in failed])) if failed else None,
        failed_predicted_reward_at_rest=float(np.mean([r["predicted_reward_at_rest"] for r in failed]))
        if failed else None,
        chance_distance_to_nearest_training_target=chance_distance(targets),
        # the shoulder's sweep over a training episode, in turns: a policy that spins the arm round and round
        # feeds the encoder shoulder angles (raw, unbounded) that no other episode had
        training_episodes_over_one_turn=int(sum(t > 1 for t in turns)),
        training_return_over_one_turn=float(np.mean([e.reward.sum() for e, t in zip(eps, turns, strict=True)
                                                     if t > 1])) if any(t > 1 for t in turns) else None,
        training_return_within_one_turn=float(np.mean([e.reward.sum() for e, t in zip(eps, turns, strict=True)
                                                       if t <= 1])) if any(t <= 1 for t in turns) else None,
    )
    return dict(run=str(run_dir), tasks=list(agent.tasks), bounded_angles=bounded, training_episodes=len(eps),
                training_targets=targets.tolist(), training_shoulder_turns=turns,
                reward_fit=fit, episodes=rows, rest_steps=rest, summary=summary,
                provenance=provenance())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="run directories (finished: replay and checkpoint)")
    p.add_argument("--episodes", type=int, default=10, help="evaluation episodes (the final evaluation's 10)")
    p.add_argument("--rest", type=int, default=50, help="the last agent steps of an episode that say where it rests")
    p.add_argument("--turns", action="store_true",
                   help="only the replay's shoulder turns per planned episode -> results/tdmpc2_reacher_turns.json "
                        "(replacing the given runs' rows, keeping the others)")
    a = p.parse_args()
    torch.set_num_threads(1)
    if a.turns:
        rows = [shoulder_turns(run) for run in a.runs]
        for r in rows:
            def fmt(v):
                return "-" if v is None else f"{v:.1f}"
            print(f"{r['run']}: {r['over_one_turn']} of {r['planned_episodes']} planned episodes swept over one turn "
                  f"(mean return {fmt(r['return_over_one_turn'])}; the rest {fmt(r['return_within_one_turn'])}), "
                  f"at most {fmt(r['max_turns'])} turns; target moved onto the finger: predicted "
                  f"{fmt(r['moved_target_probe']['predicted_moved_onto_finger'])}, away: "
                  f"{fmt(r['moved_target_probe']['predicted_moved_away'])}")
        out = RESULTS / "tdmpc2_reacher_turns.json"
        prov = provenance()
        for r in rows:
            r["provenance"] = prov
        given = {r["run"] for r in rows}
        kept = [r for r in json.loads(out.read_text())["runs"] if r["run"] not in given] if out.exists() else []
        atomic_write_json(out, dict(runs=kept + rows, provenance=prov))
        print(f"-> {out}")
        return
    for run in a.runs:
        res = diagnose(run, a.episodes, a.rest)
        out = RESULTS / f"tdmpc2_reacher_targets_{run.name}.json"
        atomic_write_json(out, res)
        s = res["summary"]
        chance = s["chance_distance_to_nearest_training_target"]
        print(f"{run.name}: mean return {s['mean_return']:.1f}; {s['failed']} of {a.episodes} episodes end outside "
              f"the target, resting {s['failed_rest_to_nearest_training_target']} from the nearest of "
              f"{res['training_episodes']} training targets (chance {chance:.3f}), "
              f"predicted reward there {s['failed_predicted_reward_at_rest']} -> {out}")


if __name__ == "__main__":
    main()
