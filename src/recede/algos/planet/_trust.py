"""How far the RSSM's imagination may be trusted: predicted against real reward along open-loop rollouts.

From the posterior of a frame, the prior imagines ``k = 1 .. horizon`` steps ahead with the recorded actions and
no further frame; :func:`trust_horizon` compares the reward it predicts ``k`` steps ahead with the reward that
really came, on held-out episodes, beside the best constant guess (the mean reward). Planning with horizon
``H`` reads rewards up to ``k = H``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from recede.algos.planet._video import open_loop
from recede.models._rssm import RSSM

__all__ = ["trust_horizon"]


@torch.no_grad()
def trust_horizon(model: RSSM, obs: Any, actions: Any, rewards: Any, *, context: int = 5, horizon: int = 50,
                  stride: int = 10, constant: float | None = None, seed: int = 0) -> dict[str, list[float]]:
    """Open-loop reward error by steps ahead, over every window of held-out episodes.

    ``obs [B, T+1, 3, S, S]`` uint8, ``actions [B, T, A]``, ``rewards [B, T]`` (the replay's layout). Windows
    start every ``stride`` steps; each filters ``context`` frames, then imagines ``horizon`` steps (``horizon``
    is cut to what the episodes hold). ``constant``: the baseline guess (``None``: the mean of ``rewards``).

    Returns ``{"k": [1..K], "mse": [K], "mse_constant": [K], "corr": [K], "real_std": [K]}`` (``corr``: the
    Pearson correlation of predicted and real reward at ``k``).
    """
    obs, actions, rewards = np.asarray(obs), np.asarray(actions, np.float32), np.asarray(rewards, np.float64)
    t = actions.shape[1]
    horizon = min(horizon, t - context + 1)
    if horizon < 1:
        raise ValueError(f"episodes of {t} steps are too short for a context of {context} frames")
    base = float(rewards.mean()) if constant is None else float(constant)
    gen = torch.Generator(device=model.device).manual_seed(seed)
    preds, reals = [], []
    for s in range(context - 1, t - horizon + 1, stride):
        lo = s - context + 1
        _, prior = open_loop(model, obs[:, lo: s + horizon + 1], actions[:, lo: s + horizon], context,
                             generator=gen)
        r = model.reward(None, None, prior).cpu().double().numpy()  # [B, horizon]
        preds.append(r)
        reals.append(rewards[:, s: s + horizon])
    pred, real = np.concatenate(preds), np.concatenate(reals)  # [W·B, K]
    corr = [float(np.corrcoef(pred[:, k], real[:, k])[0, 1]) if real[:, k].std() > 0 and pred[:, k].std() > 0
            else float("nan") for k in range(horizon)]
    return {"k": list(range(1, horizon + 1)), "mse": ((pred - real) ** 2).mean(0).tolist(),
            "mse_constant": ((base - real) ** 2).mean(0).tolist(), "corr": corr, "real_std": real.std(0).tolist()}
