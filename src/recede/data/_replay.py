"""A replay buffer of whole episodes, kept as NumPy arrays and persisted one file per episode.

An episode of ``T`` steps holds ``obs [T + 1, *obs_shape]`` (the first observation and each one after
a step), ``action [T, A]``, ``reward [T]``, ``terminated [T]`` and ``truncated [T]`` (bool). Flat
transitions (``obs, action, next_obs, reward, terminated``) and fixed-length sequences are read off
the episodes.

Persistence (``ReplayBuffer(directory=...)``): the episode being collected is rewritten as
``pending.npz`` after every step (:meth:`EpisodeWriter.flush`, each write a temporary file renamed over
the old one), and that file carries the number ``N`` the episode will be stored as. Storing a finished
episode (:meth:`ReplayBuffer.add`, which :meth:`EpisodeWriter.finish` calls) is two steps:

1. the finished episode is written to ``pending.npz``, marked complete (atomically, as above);
2. the commit: ``os.replace("pending.npz", "episode_N.npz")`` (``N`` in six digits), one atomic rename.

Until the rename the episode exists only as ``pending.npz``, after it only as ``episode_N.npz``:
there is no moment at which both hold it, so a process killed at any moment leaves every episode
stored exactly once and loses no stored transition. On reopening, a leftover ``pending.npz`` is

- complete (killed between steps 1 and 2): renamed into place unchanged;
- incomplete (killed mid-episode): stored as a finished episode marked ``interrupted`` (its last step
  ``truncated``), committed the same way, so its transitions still train models;
- numbered ``N`` while ``episode_N.npz`` already exists (only a copy made outside this class can
  do that), or, without a number (written before numbers were), identical in observations, actions,
  rewards and terminations to the last stored episode (the older remove-after-write commit killed
  half-way): a duplicate, deleted.

Frames: ``ReplayBuffer(directory, obs_dtype=np.uint8)`` keeps pixel observations ``[T + 1, 3, S, S]`` as
uint8 in memory and on disk (1 000 episodes x 500 frames x 64 x 64 x 3 is 6 GB; nothing here converts
them to float), and stores finished episodes deflated (``compress``, on by default for integer
observations): a 500-step 64 x 64 cartpole-swingup episode is 6.2 MB raw and 0.15 MB deflated;
``np.savez`` takes ~3 ms and ``np.savez_compressed`` ~30 ms, the whole ``finish()`` 50-70 ms against
90-120 ms (measured on a loaded core). ``pending.npz`` stays raw, since it is rewritten as the episode
grows: rewriting a frame episode after every step costs O(T) per step (that episode: ~10 s of flushes),
so frame buffers should set ``flush_every`` (50: ~0.2 s), and a kill then loses at most the last
``flush_every - 1`` steps of the episode being collected.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from recede._io import atomic_save_npz, load_npz

__all__ = ["Episode", "ReplayBuffer", "EpisodeWriter", "Transitions", "Sequences"]

_KEYS = ("obs", "action", "reward", "terminated", "truncated")
_EPISODE_RE = re.compile(r"^episode_(\d{6,})\.npz$")
PENDING = "pending.npz"
_NUMBER = "replay.number"  # in pending.npz (and so in the episode file it becomes): the N of episode_N.npz
_COMPLETE = "replay.complete"  # in pending.npz once it holds the finished episode, ready to be renamed


@dataclass(frozen=True)
class Episode:
    """One episode: ``obs [T+1, ...]``, ``action [T, A]``, ``reward [T]``, ``terminated``/``truncated [T]``.

    ``info`` is a small dict of numbers/strings kept beside the arrays (e.g. ``{"kind": "seed"}``).
    """

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = self.action.shape[0]
        if self.obs.shape[0] != t + 1:
            raise ValueError(f"Episode: obs must have T + 1 = {t + 1} rows for T = {t} actions, "
                             f"got {self.obs.shape[0]}")
        for name in ("reward", "terminated", "truncated"):
            if getattr(self, name).shape != (t,):
                raise ValueError(f"Episode: {name} must have shape [T] = ({t},), got {getattr(self, name).shape}")

    def __len__(self) -> int:
        return int(self.action.shape[0])

    @property
    def total_reward(self) -> float:
        return float(self.reward.sum())

    def arrays(self) -> dict[str, np.ndarray]:
        out = {k: getattr(self, k) for k in _KEYS}
        for k, v in self.info.items():
            out[f"info.{k}"] = np.asarray(v)
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Episode:
        missing = [k for k in _KEYS if k not in arrays]
        if missing:
            raise ValueError(f"episode file lacks arrays {missing}")
        info = {}
        for k, v in arrays.items():
            if k.startswith("info."):
                v = np.asarray(v)
                info[k[5:]] = v.item() if v.ndim == 0 else v.tolist()
        return cls(*(np.asarray(arrays[k]) for k in _KEYS), info=info)


@dataclass(frozen=True)
class Transitions:
    """Flat transitions: ``obs [M, ...]``, ``action [M, A]``, ``next_obs [M, ...]``, ``reward [M]``,
    ``terminated [M]``."""

    obs: np.ndarray
    action: np.ndarray
    next_obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray

    def __len__(self) -> int:
        return int(self.action.shape[0])


@dataclass(frozen=True)
class Sequences:
    """A batch of sequences of length ``T``: ``obs [B, T+1, ...]``, ``action [B, T, A]``, ``reward [B, T]``,
    ``terminated [B, T]``; ``episode [B]``: the index (in the buffer's ``episodes``) of the episode each chunk
    comes from (``None`` where the sequences were made elsewhere), so that a chunk's episode ``info`` (e.g. its
    task) can be looked up.

    Alignment (the episode's own): ``action[:, t]`` was taken in ``obs[:, t]``; ``reward[:, t]`` and
    ``terminated[:, t]`` came with the step it caused, whose observation is ``obs[:, t + 1]``. A model
    that wants the action that led *into* each frame pairs ``obs[:, 1:]`` with ``action``."""

    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    episode: np.ndarray | None = None


class EpisodeWriter:
    """Collects one episode step by step; :meth:`flush` writes what it holds to ``pending.npz``."""

    def __init__(self, buffer: ReplayBuffer, obs: np.ndarray, info: dict[str, Any] | None = None) -> None:
        self.buffer = buffer
        self.obs = [np.asarray(obs, dtype=buffer.obs_dtype)]
        self.action: list[np.ndarray] = []
        self.reward: list[float] = []
        self.terminated: list[bool] = []
        self.truncated: list[bool] = []
        self.info = dict(info or {})

    def __len__(self) -> int:
        return len(self.action)

    def add(self, action: Any, reward: float, next_obs: Any, terminated: bool, truncated: bool, *,
            flush: bool = True) -> None:
        """Record one step; with ``flush``, make the episode so far durable before returning (on every
        ``buffer.flush_every``-th step)."""
        self.action.append(np.asarray(action, dtype=np.float32).reshape(-1))
        self.reward.append(float(reward))
        self.obs.append(np.asarray(next_obs, dtype=self.buffer.obs_dtype))
        self.terminated.append(bool(terminated))
        self.truncated.append(bool(truncated))
        if flush and len(self.action) % self.buffer.flush_every == 0:
            self.flush()

    def episode(self, *, interrupted: bool = False) -> Episode:
        trunc = np.asarray(self.truncated, dtype=bool)
        if interrupted and len(trunc):
            trunc = trunc.copy()
            trunc[-1] = True
        a_dim = self.buffer.action_dim
        action = np.stack(self.action) if self.action else np.zeros((0, a_dim or 0), np.float32)
        info = dict(self.info)
        if interrupted:
            info["interrupted"] = 1
        return Episode(np.stack(self.obs), action, np.asarray(self.reward, dtype=np.float32),
                       np.asarray(self.terminated, dtype=bool), trunc, info)

    def flush(self) -> None:
        """Write the steps so far to the buffer's ``pending.npz`` (no-op for an in-memory buffer)."""
        if self.buffer.directory is not None:
            atomic_save_npz(self.buffer.directory / PENDING, {**self.episode().arrays(), _NUMBER: len(self.buffer)})

    def finish(self) -> Episode:
        """Store the episode in the buffer (durably: ``pending.npz`` is renamed to its episode file)."""
        return self.buffer.add(self.episode())


def _commit(pending: Path, episode_file: Path) -> None:
    """Store an episode: the one atomic step, renaming the finished ``pending.npz`` to its episode file."""
    os.replace(pending, episode_file)


def _same_steps(a: Episode, b: Episode) -> bool:
    """Whether two episodes hold the same observations, actions, rewards and terminations."""
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("obs", "action", "reward", "terminated"))


class ReplayBuffer:
    """Whole episodes, in memory and (with ``directory``) on disk.

    Args:
        directory: where episodes are persisted; existing episodes there are loaded, and a leftover
            ``pending.npz`` (a run killed mid-episode or mid-commit) is stored, once (see the module docstring).
        obs_dtype: dtype observations are stored in (``np.uint8`` for frames).
        compress: store finished episode files deflated; ``None``: when ``obs_dtype`` is an integer type.
        flush_every: an :class:`EpisodeWriter` rewrites ``pending.npz`` every this many steps (1: each step).
    """

    def __init__(self, directory: str | os.PathLike | None = None, *, obs_dtype: Any = np.float32,
                 compress: bool | None = None, flush_every: int = 1) -> None:
        if not isinstance(flush_every, int) or flush_every < 1:
            raise ValueError(f"flush_every must be an int >= 1, got {flush_every!r}")
        self.directory = None if directory is None else Path(directory)
        self.obs_dtype = np.dtype(obs_dtype)
        self.compress = np.issubdtype(self.obs_dtype, np.integer) if compress is None else bool(compress)
        self.flush_every = flush_every
        self.episodes: list[Episode] = []
        self.action_dim: int | None = None
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
            self._load()

    # -------------------------------------------------------------------------------- persistence
    def _episode_files(self) -> list[Path]:
        assert self.directory is not None
        files = [p for p in self.directory.iterdir() if _EPISODE_RE.match(p.name)]
        return sorted(files, key=lambda p: int(_EPISODE_RE.match(p.name).group(1)))

    def _load(self) -> None:
        for i, p in enumerate(self._episode_files()):
            n = int(_EPISODE_RE.match(p.name).group(1))
            if n != i:
                raise ValueError(f"replay directory {self.directory} is missing episode {i} (found {p.name})")
            self._append(Episode.from_arrays(load_npz(p)))
        pending = self.directory / PENDING
        if pending.exists():
            self._recover(pending)

    def _recover(self, pending: Path) -> None:
        """Finish what a killed process left in ``pending.npz`` (see the module docstring)."""
        arrays = load_npz(pending)
        ep = Episode.from_arrays(arrays)
        stored = len(self.episodes)
        number = int(arrays[_NUMBER]) if _NUMBER in arrays else None
        if number is None:
            duplicate = stored > 0 and _same_steps(ep, self.episodes[-1])
        elif number > stored:
            raise ValueError(f"replay directory {self.directory}: {PENDING} is episode {number}, but only "
                             f"{stored} episodes are stored (episode files are missing)")
        else:
            duplicate = number < stored
        if duplicate:
            pending.unlink()
        elif _COMPLETE in arrays:
            _commit(pending, self._episode_path(stored))
            self._append(ep)
        elif len(ep) > 0:
            trunc = ep.truncated.copy()
            trunc[-1] = True
            self.add(Episode(ep.obs, ep.action, ep.reward, ep.terminated, trunc, {**ep.info, "interrupted": 1}))
        else:
            pending.unlink()

    def _episode_path(self, number: int) -> Path:
        assert self.directory is not None
        return self.directory / f"episode_{number:06d}.npz"

    def _append(self, ep: Episode) -> None:
        if len(ep) and self.action_dim is None:
            self.action_dim = int(ep.action.shape[1])
        self.episodes.append(ep)

    def add(self, episode: Episode) -> Episode:
        """Store a finished episode (on disk first, committed by one atomic rename, then in memory); returns it.

        One episode is collected at a time: ``pending.npz`` (an episode being collected) becomes this one.
        """
        if not isinstance(episode, Episode):
            raise TypeError(f"add expects an Episode, got {type(episode).__name__}")
        if self.directory is not None:
            number = len(self.episodes)
            pending = self.directory / PENDING
            atomic_save_npz(pending, {**episode.arrays(), _NUMBER: number, _COMPLETE: True}, compress=self.compress)
            _commit(pending, self._episode_path(number))
        self._append(episode)
        return episode

    def start_episode(self, obs: Any, info: dict[str, Any] | None = None) -> EpisodeWriter:
        """Begin collecting an episode from its first observation."""
        return EpisodeWriter(self, obs, info)

    # -------------------------------------------------------------------------------- reading
    def __len__(self) -> int:
        """The number of stored episodes."""
        return len(self.episodes)

    def __iter__(self) -> Iterator[Episode]:
        return iter(self.episodes)

    @property
    def num_transitions(self) -> int:
        return sum(len(e) for e in self.episodes)

    def transitions(self) -> Transitions:
        """Every stored step as flat arrays (the episode boundary is respected: no cross-episode pairs)."""
        eps = [e for e in self.episodes if len(e)]
        if not eps:
            raise ValueError("the replay buffer holds no transitions yet")
        return Transitions(
            obs=np.concatenate([e.obs[:-1] for e in eps]),
            action=np.concatenate([e.action for e in eps]),
            next_obs=np.concatenate([e.obs[1:] for e in eps]),
            reward=np.concatenate([e.reward for e in eps]),
            terminated=np.concatenate([e.terminated for e in eps]),
        )

    def sample_sequences(self, batch_size: int, length: int, *, rng: np.random.Generator,
                         weights: np.ndarray | None = None) -> Sequences:
        """``batch_size`` chunks of ``length`` steps (``T = length``, aligned as :class:`Sequences` says).

        A chunk lies inside one episode (it never crosses an episode's end): only episodes with at least
        ``length`` steps are used, and starts are weighted so that every valid window is equally likely, or,
        with ``weights [N]`` (one per stored episode, >= 0), each of an episode's windows weighs its entry.
        Only the chunks are gathered (copied), in the stored dtype: frames stay uint8.
        """
        if length < 1 or batch_size < 1:
            raise ValueError(f"batch_size and length must be >= 1, got {batch_size}, {length}")
        index = [i for i, e in enumerate(self.episodes) if len(e) >= length]
        eps = [self.episodes[i] for i in index]
        if not eps:
            raise ValueError(f"no stored episode has {length} steps")
        windows = np.array([len(e) - length + 1 for e in eps], dtype=np.float64)
        p = windows
        if weights is not None:
            w = np.asarray(weights, dtype=np.float64)
            if w.shape != (len(self.episodes),) or not np.all(np.isfinite(w)) or np.any(w < 0):
                raise ValueError(f"weights must be {len(self.episodes)} finite numbers >= 0 (one per stored "
                                 f"episode), got shape {w.shape}")
            p = windows * w[index]
            if not p.sum() > 0:
                raise ValueError(f"weights give no weight to any episode with {length} steps")
        which = rng.choice(len(eps), size=batch_size, p=p / p.sum())
        starts = rng.integers(0, windows[which].astype(np.int64))
        obs, act, rew, term = [], [], [], []
        for i, s in zip(which, starts, strict=True):
            e = eps[i]
            obs.append(e.obs[s : s + length + 1])
            act.append(e.action[s : s + length])
            rew.append(e.reward[s : s + length])
            term.append(e.terminated[s : s + length])
        return Sequences(np.stack(obs), np.stack(act), np.stack(rew), np.stack(term),
                         np.asarray(index, dtype=np.int64)[which])
