"""Headless OpenGL for MuJoCo's renderer (the head camera, scene views): chosen once, before `mujoco` is
imported anywhere in the process; used by every entry point that renders."""

from __future__ import annotations

import ctypes.util
import os


def configure_gl() -> str:
    """Use the user's MUJOCO_GL if set, else EGL when libEGL is present, else OSMesa; returns the choice."""
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"
    if os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return os.environ["MUJOCO_GL"]
