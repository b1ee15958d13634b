"""Offscreen rendering that keeps one OpenGL context per thread across worlds.

`mujoco.Renderer` opens a fresh GL context for each model; with Mesa the first MuJoCo render context in
a new GL context costs about a second (shader compilation), which made world assembly the largest
per-episode cost outside the episode loop. This renderer draws what `mujoco.Renderer` draws (the same
scene, option and camera calls, offscreen buffer, vertical flip) into a GL context created once per
thread, so a world costs only its own render context (milliseconds).
"""

from __future__ import annotations

import threading

import mujoco
import numpy as np

#: as mujoco.Renderer: geoms one scene can hold
MAX_GEOM = 10000
_local = threading.local()


def _gl_context() -> mujoco.GLContext:
    """This thread's GL context (a context is current in one thread only), made current."""
    context = getattr(_local, "context", None)
    if context is None:
        context = _local.context = mujoco.GLContext(64, 64)  # frames go to MuJoCo's offscreen buffer
    context.make_current()
    return context


class CameraRenderer:
    """RGB frames of a fixed camera of one model, as uint8 H x W x 3."""

    def __init__(self, model: mujoco.MjModel, height_px: int, width_px: int):
        if width_px > model.vis.global_.offwidth or height_px > model.vis.global_.offheight:
            raise ValueError(
                f"{width_px} x {height_px} px exceeds the model's offscreen buffer "
                f"({model.vis.global_.offwidth} x {model.vis.global_.offheight})"
            )
        self.model = model
        self._scene = mujoco.MjvScene(model=model, maxgeom=MAX_GEOM)
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width_px, height_px)
        self._shape = (height_px, width_px, 3)
        _gl_context()
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        camera_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA.value, camera)
        if camera_id == -1:
            raise ValueError(f"the model has no camera {camera!r}")
        view = mujoco.MjvCamera()
        view.type = mujoco.mjtCamera.mjCAMERA_FIXED
        view.fixedcamid = camera_id
        mujoco.mjv_updateScene(
            self.model, data, self._option, None, view, mujoco.mjtCatBit.mjCAT_ALL.value, self._scene
        )
        _gl_context()
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        mujoco.mjr_render(self._rect, self._scene, self._context)
        frame = np.empty(self._shape, dtype=np.uint8)
        mujoco.mjr_readPixels(frame, None, self._rect, self._context)
        return np.flipud(frame).copy()

    def close(self) -> None:
        if self._context is not None:
            _gl_context()
            self._context.free()
            self._context = None
