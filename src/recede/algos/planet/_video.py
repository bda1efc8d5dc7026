"""PlaNet's signature picture: real frames | posterior reconstructions | open-loop predictions of the prior.

:func:`open_loop` filters a recorded episode with the posterior for ``context`` frames and then imagines the
rest with the prior and the recorded actions alone; :func:`triptych_frames` lays the three side by side per
time step (the GIF of ``recede eval RUN --video``), :func:`triptych_strip` as one image of a few time
steps (TensorBoard's image summaries). The same rollout gives the trust horizon (``benchmarks/planet.py``).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from recede.models._conv import postprocess
from recede.models._rssm import RSSM, RSSMState

__all__ = ["open_loop", "triptych_frames", "triptych_strip", "CONTEXT"]

CONTEXT = 5  # frames of posterior context before the prior predicts alone (PlaNet's pictures)


@torch.no_grad()
def open_loop(model: RSSM, obs: Any, actions: Any, context: int = CONTEXT, *,
              generator: torch.Generator | None = None) -> tuple[RSSMState, RSSMState]:
    """Filter, then imagine: ``obs [B, T+1, 3, S, S]`` uint8, ``actions [B, T, A]`` (``actions[:, t]`` taken in
    ``obs[:, t]``) -> ``(posterior [B, T+1], prior [B, T+1-context])``.

    ``posterior[:, t]`` has seen frames ``0..t``; ``prior[:, j]`` is the state of frame ``context + j`` imagined
    from the posterior of frame ``context - 1`` with the recorded actions and no frame after it, so the reward
    it predicts, ``model.reward(_, _, prior[:, j])``, is that of ``actions[:, context - 1 + j]``.
    """
    obs, actions = torch.as_tensor(np.asarray(obs)), torch.as_tensor(np.asarray(actions), dtype=torch.float32)
    b, t1 = obs.shape[:2]
    if not 1 <= context <= t1:
        raise ValueError(f"context must be in [1, T+1={t1}], got {context}")
    actions = actions.to(model.device)
    padded = torch.cat([actions.new_zeros(b, 1, actions.shape[-1]), actions], dim=1)
    post, _ = model.observe_sequence(obs.to(model.device), padded, generator=generator)
    state = RSSMState(*(x[:, context - 1] for x in post))
    imagined = []
    for j in range(context - 1, t1 - 1):
        state = model.step(state, actions[:, j], generator=generator)
        imagined.append(state)
    if not imagined:
        empty = RSSMState(*(x[:, :0] for x in post))
        return post, empty
    return post, RSSMState(*(torch.stack(x, dim=1) for x in zip(*imagined, strict=True)))


def _frames(model: RSSM, state: RSSMState) -> np.ndarray:
    """Decoded states ``[..., D+Z]`` -> uint8 frames ``[..., S, S, 3]``."""
    if state.h.shape[-2] == 0:
        s = model.config.image_size
        return np.zeros((*state.h.shape[:-1], s, s, 3), np.uint8)
    pix = postprocess(model.decode(state), model.config.bits)
    return pix.movedim(-3, -1).cpu().numpy()


@torch.no_grad()
def _panels(model: RSSM, obs: Any, actions: Any, context: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One episode ``obs [T+1, 3, S, S]``, ``actions [T, A]`` -> real, reconstructed, predicted ``[T+1, S, S, 3]``
    (the prediction panel shows the reconstruction during the context)."""
    obs = np.asarray(obs)
    context = min(context, len(obs))
    post, prior = open_loop(model, obs[None], np.asarray(actions, np.float32)[None], context,
                            generator=torch.Generator(device=model.device).manual_seed(0))
    real = obs.transpose(0, 2, 3, 1)
    recon = _frames(model, RSSMState(*(x[0] for x in post)))
    pred = np.concatenate([recon[:context], _frames(model, RSSMState(*(x[0] for x in prior)))], axis=0)
    return real, recon, pred


def _upscale(image: np.ndarray, factor: int) -> np.ndarray:
    return image.repeat(factor, axis=-3).repeat(factor, axis=-2) if factor > 1 else image


def triptych_frames(model: RSSM, obs: Any, actions: Any, context: int = CONTEXT, *,
                    display: int = 96) -> list[np.ndarray]:
    """Per time step, ``real | reconstruction | open-loop prediction`` as one ``[H, 3H, 3]`` uint8 frame
    (frames ``[S, S]`` enlarged to about ``display`` pixels), for ``obs [T+1, 3, S, S]``, ``actions [T, A]``."""
    real, recon, pred = _panels(model, obs, actions, context)
    gap = np.full((*real.shape[:2], 1, 3), 255, np.uint8)
    rows = np.concatenate([real, gap, recon, gap, pred], axis=2)
    rows = _upscale(rows, max(1, display // real.shape[1]))
    return list(rows)


def triptych_strip(model: RSSM, obs: Any, actions: Any, context: int = CONTEXT, *,
                   columns: int = 10) -> np.ndarray:
    """One image ``[3S, columns·S, 3]`` uint8: rows real / reconstruction / prediction, columns evenly spaced
    time steps of ``obs [T+1, 3, S, S]`` (TensorBoard's image summary)."""
    real, recon, pred = _panels(model, obs, actions, context)
    idx = np.unique(np.linspace(0, len(real) - 1, min(columns, len(real))).round().astype(int))
    rows = [np.concatenate(list(panel[idx]), axis=1) for panel in (real, recon, pred)]
    return np.concatenate(rows, axis=0)
