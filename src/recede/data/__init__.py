"""Replay buffers of whole episodes, sequence sampling, and their persistence on disk."""

from recede.data._replay import Episode, EpisodeWriter, ReplayBuffer, Sequences, Transitions

__all__ = ["Episode", "EpisodeWriter", "ReplayBuffer", "Sequences", "Transitions"]
