"""MuZero's n-step value targets (zero-sum games flip the sign per ply)."""


from __future__ import annotations

import numpy as np

__all__ = ["n_step_parts", "n_step_targets"]


# ------------------------------------------------------------------------------------------ targets
def n_step_parts(rewards: np.ndarray, *, terminated: bool, discount: float, td_steps: int,
                 zero_sum: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The n-step value target of one episode in parts: ``z_t = part_t + weight_t * v[index_t]``.

    ``part [T + 1]`` float64 is the discounted reward sum ``Σ_{i<n} d^i r_{t+i}`` (cut at the end), ``index
    [T + 1]`` the step whose value bootstraps (``min(t + n, T)``) and ``weight [T + 1]`` its ``d^(index - t)``
    (0 where that step is the terminal state). ``d = γ`` (``-γ`` in a zero-sum game).
    """
    r = np.asarray(rewards, dtype=np.float64)
    T = r.shape[0]
    d = -discount if zero_sum else discount
    part = np.zeros(T + 1, dtype=np.float64)
    index = np.minimum(np.arange(T + 1) + td_steps, T).astype(np.int64)
    weight = np.zeros(T + 1, dtype=np.float64)
    for t in range(T + 1):
        acc, w = 0.0, 1.0
        for i in range(t, int(index[t])):
            acc += w * r[i]
            w *= d
        part[t] = acc
        weight[t] = 0.0 if terminated and index[t] == T else w
    return part, index, weight


def n_step_targets(rewards: np.ndarray, values: np.ndarray, *, terminated: bool, discount: float, td_steps: int,
                   zero_sum: bool = False) -> np.ndarray:
    """n-step bootstrapped value targets of one episode.

    ``z_t = Σ_{i<n} d^i r_{t+i} + d^n v_{t+n}`` with ``d = γ`` (``-γ`` in a zero-sum game, where every
    value is the mover's), truncated at the episode's end: after a terminal state rewards and values are
    0; a truncated episode bootstraps from ``values[T]`` (see :func:`n_step_parts`).

    Args:
        rewards: ``[T]`` the reward of each step (the mover's, in a two-player game).
        values: ``[T + 1]`` the search's root values; ``values[T]`` is the bootstrap of the final state
            (ignored when ``terminated``).
        terminated: the episode ended in a terminal state.

    Returns:
        ``[T + 1]`` targets (``z_T`` is 0 after a terminal, ``values[T]`` after a truncation).
    """
    T = np.asarray(rewards).shape[0]
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (T + 1,):
        raise ValueError(f"values must have shape [T + 1] = ({T + 1},), got {v.shape}")
    part, index, weight = n_step_parts(rewards, terminated=terminated, discount=discount, td_steps=td_steps,
                                       zero_sum=zero_sum)
    return (part + weight * v[index]).astype(np.float32)


