"""Replay a trained agent on its task: episode returns and, optionally, an animated GIF."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from recede._io import atomic_write_bytes

__all__ = ["evaluate", "save_gif"]


def save_gif(path: str | os.PathLike, frames: list[np.ndarray], *, fps: int = 25, stride: int = 1) -> Path:
    """Write ``frames`` (``[H, W, 3]`` uint8 each) as an animated GIF atomically (PIL)."""
    from PIL import Image

    if not frames:
        raise ValueError("save_gif: no frames to write (does the environment render rgb_array frames?)")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames[::stride]]
    buf = io.BytesIO()
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:],
                   duration=max(int(1000 * stride / fps), 20), loop=0)
    return atomic_write_bytes(path, buf.getvalue())


def evaluate(agent: Any, *, episodes: int = 5, seed: int = 12_345, video: str | os.PathLike | None = None,
             max_steps: int | None = None, callback: Any = None) -> dict[str, Any]:
    """Run ``episodes`` episodes of ``agent.act`` on a fresh env of its task (``agent.config.env``).

    With ``video``, the first episode's ``rgb_array`` frames are written there as a GIF.
    Returns ``{"returns": [...], "lengths": [...], "video": path | None}``.
    """
    from recede.envs import make

    env = make(agent.config.env, **({"render_mode": "rgb_array"} if video else {}))
    returns, lengths, frames = [], [], []
    limit = max_steps or getattr(env.spec, "max_episode_steps", None) or 1000
    for ep in range(episodes):
        obs, _ = env.reset(seed=seed + ep)
        agent.reset(seed + ep)
        total, t, done = 0.0, 0, False
        if video and ep == 0:
            frames.append(env.render())
        while not done and t < limit:
            obs, r, term, trunc, _ = env.step(agent.act(obs))
            total, t, done = total + float(r), t + 1, bool(term or trunc)
            if video and ep == 0:
                frames.append(env.render())
            if callback is not None:
                callback(ep, t, total)
        returns.append(total)
        lengths.append(t)
    out = None
    if video:
        stride = 2 if len(frames) > 300 else 1
        out = str(save_gif(video, [f for f in frames if f is not None], fps=env.metadata.get("render_fps", 30),
                           stride=stride))
    env.close()
    return {"returns": returns, "lengths": lengths, "video": out}
