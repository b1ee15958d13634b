"""Headless OpenGL for MuJoCo's renderer (the head camera, scene views): chosen once, before `mujoco` is
imported anywhere in the process, by every entry point that renders (never as a side effect of an
import). Spawned processes inherit the choice through the environment; `gl_env()` hands it to others."""

from __future__ import annotations

import ctypes.util
import os
import sys

#: the environment variables that carry the choice
GL_ENV_VARS = ("MUJOCO_GL", "PYOPENGL_PLATFORM")


def configure_gl() -> str:
    """Use the user's MUJOCO_GL if set, else EGL when libEGL is present, else OSMesa; returns the choice."""
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"
    if os.environ["MUJOCO_GL"] == "osmesa":
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    return os.environ["MUJOCO_GL"]


def gl_env() -> dict[str, str]:
    """This process's choice as environment variables, for workers that do not inherit its environment."""
    return {name: os.environ[name] for name in GL_ENV_VARS if name in os.environ}


def renders_in_process() -> bool:
    """Whether MuJoCo can render in this process: it reads MUJOCO_GL when first imported, so one imported
    before the choice was made took GLFW, which needs a display (spawned processes choose afresh)."""
    mujoco = sys.modules.get("mujoco")
    if mujoco is None or not hasattr(mujoco, "GLContext"):
        return True
    taken = mujoco.GLContext.__module__.rpartition(".")[2]
    has_display = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return taken == os.environ.get("MUJOCO_GL") or (taken == "glfw" and has_display)
