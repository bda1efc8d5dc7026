"""The episode replay buffer: transitions, sequences, persistence, and surviving a mid-episode kill."""

from __future__ import annotations

import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from recede._io import atomic_save_npz, load_npz
from recede.data import Episode, ReplayBuffer


def _fill(buf: ReplayBuffer, lengths, *, obs_dim=3, offset=0.0):
    for i, n in enumerate(lengths):
        w = buf.start_episode(np.full(obs_dim, offset + 100 * i, np.float32), info={"kind": "test"})
        for t in range(n):
            w.add([t / 10], float(t), np.full(obs_dim, offset + 100 * i + t + 1, np.float32), t == n - 1, False)
        w.finish()


def test_transitions_never_cross_episodes():
    buf = ReplayBuffer()
    _fill(buf, [3, 5])
    tr = buf.transitions()
    assert len(buf) == 2 and buf.num_transitions == 8 == len(tr)
    assert tr.obs.shape == (8, 3) and tr.action.shape == (8, 1) and tr.next_obs.shape == (8, 3)
    np.testing.assert_array_equal(tr.next_obs[:, 0] - tr.obs[:, 0], np.ones(8))  # consecutive, same episode
    assert tr.terminated.sum() == 2


def test_sequences_come_from_one_episode():
    buf = ReplayBuffer()
    _fill(buf, [2, 10, 6])
    seq = buf.sample_sequences(64, 4, rng=np.random.default_rng(0))
    assert seq.obs.shape == (64, 5, 3) and seq.action.shape == (64, 4, 1) and seq.reward.shape == (64, 4)
    np.testing.assert_array_equal(np.diff(seq.obs[:, :, 0], axis=1), np.ones((64, 4)))
    with pytest.raises(ValueError, match="11 steps"):
        buf.sample_sequences(1, 11, rng=np.random.default_rng(0))


def test_sequence_weights_choose_episodes_and_are_checked():
    buf = ReplayBuffer()
    _fill(buf, [2, 10, 6])
    seq = buf.sample_sequences(200, 4, rng=np.random.default_rng(0), weights=np.array([1.0, 0.0, 1.0]))
    assert set(seq.episode.tolist()) == {2}  # episode 0 is too short, episode 1 weighs nothing
    # equal weights per window are the unweighted draw, the same chunks from the same generator
    a = buf.sample_sequences(32, 4, rng=np.random.default_rng(1))
    b = buf.sample_sequences(32, 4, rng=np.random.default_rng(1), weights=np.full(3, 0.5))
    np.testing.assert_array_equal(a.obs, b.obs)
    for bad in (np.ones(2), np.array([1.0, -1.0, 1.0]), np.array([1.0, np.nan, 1.0])):
        with pytest.raises(ValueError, match="weights must be 3 finite numbers"):
            buf.sample_sequences(1, 4, rng=np.random.default_rng(0), weights=bad)
    with pytest.raises(ValueError, match="no weight"):
        buf.sample_sequences(1, 4, rng=np.random.default_rng(0), weights=np.array([1.0, 0.0, 0.0]))


def test_persisted_buffer_reloads_identically(tmp_path):
    buf = ReplayBuffer(tmp_path)
    _fill(buf, [3, 4])
    again = ReplayBuffer(tmp_path)
    assert len(again) == 2
    for a, b in zip(buf, again, strict=True):
        np.testing.assert_array_equal(a.obs, b.obs)
        np.testing.assert_array_equal(a.action, b.action)
        assert b.info == {"kind": "test"}
    assert not list(tmp_path.glob("*.tmp"))


def test_pending_episode_survives_as_interrupted(tmp_path):
    buf = ReplayBuffer(tmp_path)
    _fill(buf, [2])
    w = buf.start_episode(np.zeros(3, np.float32))
    for t in range(5):
        w.add([0.0], 1.0, np.full(3, t + 1, np.float32), False, False)  # each step is flushed to pending.npz
    del w, buf  # the process "dies" here: no finish()
    again = ReplayBuffer(tmp_path)
    assert len(again) == 2 and again.num_transitions == 7
    last = again.episodes[-1]
    assert last.info.get("interrupted") == 1 and last.truncated[-1] and not last.terminated.any()
    np.testing.assert_array_equal(last.obs[:, 0], np.arange(6))
    assert not (tmp_path / "pending.npz").exists() and (tmp_path / "episode_000001.npz").exists()


# A process that stores episodes of the given lengths and dies (os._exit: no cleanup, no finally block, as
# SIGKILL) at its commit number KILL_AT, just before or just after the rename that stores the episode.
_KILL_AT_COMMIT = textwrap.dedent("""
    import os, sys
    import numpy as np
    from recede.data import _replay

    directory, when, kill_at, lengths = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    real_commit, commits = _replay._commit, []

    def commit_or_die(pending, episode_file):
        if len(commits) == kill_at:
            if when == "after":
                real_commit(pending, episode_file)
            os._exit(9)
        commits.append(episode_file)
        real_commit(pending, episode_file)

    _replay._commit = commit_or_die
    buf = _replay.ReplayBuffer(directory)  # stores a leftover pending.npz
    for n in [int(n) for n in lengths.split(",") if n]:
        w = buf.start_episode(np.full(3, 100 * len(buf), np.float32))
        for t in range(n):
            w.add([t / 10], float(t), np.full(3, 100 * len(buf) + t + 1, np.float32), t == n - 1, False)
        w.finish()
""")


@pytest.mark.parametrize("when", ["before", "after"])
@pytest.mark.parametrize("during", ["finish", "reopening"])
def test_a_kill_at_the_commit_stores_every_episode_exactly_once(tmp_path, during, when):
    if during == "finish":  # the third episode's finish() dies at its commit
        kill_at, lengths = "2", "3,4,5"
    else:  # a run cut off mid-episode; the process reopening the buffer dies while it stores that episode
        buf = ReplayBuffer(tmp_path)
        _fill(buf, [3, 4])
        w = buf.start_episode(np.full(3, 200, np.float32))
        for t in range(5):
            w.add([t / 10], float(t), np.full(3, 200 + t + 1, np.float32), False, False)
        del w, buf
        kill_at, lengths = "0", ""
    child = subprocess.run([sys.executable, "-c", _KILL_AT_COMMIT, str(tmp_path), when, kill_at, lengths],
                           capture_output=True, text=True, timeout=120)
    assert child.returncode == 9, child.stderr[-2000:]  # it did die at the commit
    on_disk = sorted(p.name for p in tmp_path.iterdir())
    stored = [f"episode_{i:06d}.npz" for i in range(3)]
    assert on_disk == (stored[:2] + ["pending.npz"] if when == "before" else stored)

    again = ReplayBuffer(tmp_path)
    assert [len(e) for e in again] == [3, 4, 5]
    for i, ep in enumerate(again):
        np.testing.assert_array_equal(ep.obs[:, 0], 100 * i + np.arange(len(ep) + 1))
    interrupted = during == "reopening"  # only the episode cut off mid-way is marked, whichever kill came after
    assert [e.info.get("interrupted") for e in again] == [None, None, 1 if interrupted else None]
    last = again.episodes[-1]
    assert bool(last.truncated[-1]) == interrupted and bool(last.terminated[-1]) != interrupted
    assert sorted(p.name for p in tmp_path.iterdir()) == stored
    _fill(again, [2])
    assert [len(e) for e in ReplayBuffer(tmp_path)] == [3, 4, 5, 2]


def test_a_pending_file_duplicating_a_stored_episode_is_dropped(tmp_path):
    buf = ReplayBuffer(tmp_path)
    _fill(buf, [3, 4, 5])
    pending = tmp_path / "pending.npz"
    shutil.copy(tmp_path / "episode_000002.npz", pending)  # numbered 2, and episode 2 is stored
    again = ReplayBuffer(tmp_path)
    assert [len(e) for e in again] == [3, 4, 5] and "interrupted" not in again.episodes[-1].info
    assert not pending.exists()

    # without a number, as the older layout wrote it (episode file written, pending.npz not yet removed)
    older = {k: v for k, v in load_npz(tmp_path / "episode_000002.npz").items()
             if k in ("obs", "action", "reward", "terminated", "truncated") or k.startswith("info.")}
    atomic_save_npz(pending, older)
    assert [len(e) for e in ReplayBuffer(tmp_path)] == [3, 4, 5] and not pending.exists()
    atomic_save_npz(pending, {**older, "reward": older["reward"] + 1})  # a different episode: kept
    again = ReplayBuffer(tmp_path)
    assert [len(e) for e in again] == [3, 4, 5, 5] and again.episodes[-1].info["interrupted"] == 1


def test_a_pending_file_numbered_past_the_stored_episodes_is_refused(tmp_path):
    buf = ReplayBuffer(tmp_path)
    _fill(buf, [3, 4, 5])
    shutil.copy(tmp_path / "episode_000002.npz", tmp_path / "pending.npz")
    (tmp_path / "episode_000001.npz").unlink()
    (tmp_path / "episode_000002.npz").unlink()
    with pytest.raises(ValueError, match="pending.npz is episode 2, but only 1 episodes are stored"):
        ReplayBuffer(tmp_path)


def test_episode_checks_shapes():
    with pytest.raises(ValueError, match="T \\+ 1"):
        Episode(np.zeros((3, 2)), np.zeros((3, 1)), np.zeros(3), np.zeros(3, bool), np.zeros(3, bool))
