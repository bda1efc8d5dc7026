"""Animated GIFs of episodes (the frames of :meth:`recede.algos.Agent.evaluate`)."""

from __future__ import annotations

import io
import os
from pathlib import Path

import numpy as np

from recede._io import atomic_write_bytes

__all__ = ["save_gif"]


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
