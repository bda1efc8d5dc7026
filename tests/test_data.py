"""The episode replay buffer: transitions, sequences, persistence, and surviving a mid-episode kill."""

from __future__ import annotations

import numpy as np
import pytest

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


def test_episode_checks_shapes():
    with pytest.raises(ValueError, match="T \\+ 1"):
        Episode(np.zeros((3, 2)), np.zeros((3, 1)), np.zeros(3), np.zeros(3, bool), np.zeros(3, bool))
