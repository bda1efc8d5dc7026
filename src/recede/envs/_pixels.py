"""dm_control from pixels: PlaNet's per-task settings, fast offscreen rendering, and the GL backend.

Settings (used by :class:`recede.envs._dmc.DMCEnv` when ``pixels`` is given):

- :data:`PIXEL_ACTION_REPEAT`: PlaNet's action repeat per domain (Hafner et al. 2019, table 1;
  DreamerV3 and DrQ use the same); any other domain gets :data:`DEFAULT_ACTION_REPEAT`.
- :data:`PIXEL_CAMERA`: the camera frames are rendered from (0 everywhere but quadruped, as DreamerV3).
- :func:`fast_visuals`: shadows and multisampling off, set before the first render (MuJoCo builds the
  offscreen buffer, multisampled or not, when the first rendering context is made). Measured on this
  machine's Mesa llvmpipe EGL, cartpole-swingup at 64 x 64: ~40 step+frame/s with the model's defaults,
  ~320 with these, and a first frame whose mean pixel value is 78.07 with the defaults and 77.66 without
  shadows/multisampling (``tests/test_pixels.py`` holds them within 1.0 of each other).

Headless: :func:`select_gl_backend` picks ``MUJOCO_GL`` (EGL, else OSMesa) before dm_control is imported
where it is unset and there is no display; a missing backend raises one :class:`RenderBackendError`
that names ``MUJOCO_GL`` and the packages to install instead of a traceback from inside PyOpenGL.
"""

from __future__ import annotations

import ctypes.util
import os
import sys
from typing import Any

import numpy as np

__all__ = [
    "PIXEL_ACTION_REPEAT",
    "PIXEL_CAMERA",
    "DEFAULT_ACTION_REPEAT",
    "RenderBackendError",
    "render_backend_error",
    "select_gl_backend",
    "fast_visuals",
    "render_chw",
]

DEFAULT_ACTION_REPEAT = 2
# dm_control domain -> PlaNet's action repeat from pixels
PIXEL_ACTION_REPEAT: dict[str, int] = {
    "cartpole": 8,
    "reacher": 4,
    "cheetah": 4,
    "finger": 2,
    "ball_in_cup": 4,
    "walker": 2,
}
# dm_control domain -> camera id of pixel observations (0 where absent)
PIXEL_CAMERA: dict[str, int] = {"quadruped": 2}

_INSTALL_HINT = (
    "Headless rendering needs EGL or OSMesa: on Debian/Ubuntu `apt-get install libegl1` and run with "
    "MUJOCO_GL=egl, or `apt-get install libosmesa6` and run with MUJOCO_GL=osmesa (both with PyOpenGL, "
    "which dm_control installs); with a display, MUJOCO_GL=glfw."
)


class RenderBackendError(RuntimeError):
    """MuJoCo cannot render here: no usable OpenGL backend (``MUJOCO_GL``)."""


def render_backend_error(cause: BaseException | None = None) -> RenderBackendError:
    """The one error a pixel env raises when it cannot render (``cause`` is kept in the message)."""
    gl = os.environ.get("MUJOCO_GL")
    where = f"MUJOCO_GL={gl!r}" if gl is not None else "MUJOCO_GL is unset"
    render = sys.modules.get("dm_control._render")
    chosen = getattr(render, "BACKEND", None) if render is not None else None
    if render is not None and chosen != gl:  # dm_control reads MUJOCO_GL once, when it is first imported
        where += f", but dm_control, imported earlier, chose {chosen!r} (set MUJOCO_GL before importing it)"
    why = f" ({type(cause).__name__}: {cause})" if cause is not None else ""
    return RenderBackendError(f"dm_control cannot render pixel observations: {where}{why}. {_INSTALL_HINT}")


def select_gl_backend(*, need_render: bool) -> str | None:
    """Set ``MUJOCO_GL`` where it is unset and there is no display; returns the value in force.

    EGL is preferred, then OSMesa, found by their shared libraries. With neither, a state-only env gets
    ``"disable"`` (it never renders), and a pixel env (``need_render``) raises :class:`RenderBackendError`.
    Only effective before dm_control is first imported, which reads the variable once.
    """
    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY"):
        if ctypes.util.find_library("EGL"):
            os.environ["MUJOCO_GL"] = "egl"
        elif ctypes.util.find_library("OSMesa"):
            os.environ["MUJOCO_GL"] = "osmesa"
        elif need_render:
            raise render_backend_error()
        else:
            os.environ["MUJOCO_GL"] = "disable"
    return os.environ.get("MUJOCO_GL")


def fast_visuals(physics: Any) -> None:
    """Shadows and multisampling off (call before the physics' first render; frames look the same)."""
    physics.model.vis.quality.shadowsize = 0
    physics.model.vis.quality.offsamples = 0


def render_chw(physics: Any, size: int, camera_id: int) -> np.ndarray:
    """One ``[3, size, size]`` uint8 frame (channels first), backend failures as :class:`RenderBackendError`."""
    from mujoco import FatalError  # dm_control's dependency

    try:
        frame = physics.render(height=size, width=size, camera_id=camera_id)
    except (RuntimeError, ImportError, OSError, AttributeError, FatalError) as e:
        # dm_control raises RuntimeError without a backend, PyOpenGL ImportError/OSError/AttributeError
        # when a library is missing or broken, MuJoCo FatalError when the backend made no GL context
        # (GLFW without a display); a bad camera id is a ValueError and passes through.
        raise render_backend_error(e) from e
    return np.ascontiguousarray(frame.transpose(2, 0, 1))
