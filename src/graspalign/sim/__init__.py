"""MuJoCo simulation of the paper's evaluation (Section 4): scenes, Kinect model, gripper, physical trials.

Requires the ``[sim]`` extra (mujoco). The core package never imports this subpackage.
"""

from __future__ import annotations

import os as _os
import sys as _sys


def _default_headless_gl() -> None:
    """Pick EGL for ``mujoco.Renderer`` (RGB pictures) on a headless Linux machine that has libEGL.

    MuJoCo reads ``MUJOCO_GL`` once, when it is first imported, and its GLFW default cannot work without a
    display; this package imports mujoco in ``physics``, so the choice must be made here, before that. An
    explicit ``MUJOCO_GL`` always wins. The depth sensor (``kinect``) does not depend on this: it creates
    its own EGL/OSMesa context or ray-casts.
    """
    if "mujoco" in _sys.modules or "MUJOCO_GL" in _os.environ or not _sys.platform.startswith("linux"):
        return
    if _os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY"):
        return
    import ctypes

    try:  # only if EGL can load: forcing it without libEGL would leave mujoco.Renderer with no context at all
        ctypes.CDLL("libEGL.so.1")
    except OSError:
        return
    _os.environ["MUJOCO_GL"] = "egl"


_default_headless_gl()
