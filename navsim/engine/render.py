"""Offscreen rendering that keeps one OpenGL context per thread across worlds, and one render context
per scene across the worlds built from it.

`mujoco.Renderer` opens a fresh GL context for each model; with Mesa the first MuJoCo render context in
a new GL context costs about a second (shader compilation), which made world assembly the largest
per-episode cost outside the episode loop. This renderer draws what `mujoco.Renderer` draws (the same
scene, option and camera calls, offscreen buffer, vertical flip) into a GL context created once per
thread. A render context (`mujoco.MjrContext`: the model's meshes, textures and offscreen buffers
uploaded to GL) holds nothing of the robot's pose, so the worlds of one scene's episodes, the same robot
attached at another start, draw with one: a worker's next episode in the scene uploads nothing (tens of
milliseconds a world with Mesa). A context is shared only where the caller names what the models were
built from (`shared_by`) and the model settings the context reads (`_context_settings`) are the same.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import mujoco
import numpy as np

#: as mujoco.Renderer: geoms one scene can hold
MAX_GEOM = 10000
_FONT_SCALE = mujoco.mjtFontScale.mjFONTSCALE_150.value
_local = threading.local()


def _gl_context() -> mujoco.GLContext:
    """This thread's GL context (a context is current in one thread only), made current."""
    context = getattr(_local, "context", None)
    if context is None:
        context = _local.context = mujoco.GLContext(64, 64)  # frames go to MuJoCo's offscreen buffer
    context.make_current()
    return context


def _context_settings(model: mujoco.MjModel) -> tuple:
    """What mjr_makeContext reads from a model besides its assets: the offscreen buffer, the shadow and
    fog settings (scaled by the model's extent) and the tessellation of the built-in shapes."""
    vis = model.vis
    return (
        vis.global_.offwidth,
        vis.global_.offheight,
        vis.global_.linewidth,
        vis.quality.offsamples,
        vis.quality.shadowsize,
        vis.quality.numslices,
        vis.quality.numstacks,
        vis.quality.numquads,
        vis.map.shadowclip,
        vis.map.shadowscale,
        vis.map.fogstart,
        vis.map.fogend,
        tuple(vis.rgba.fog),
        float(model.stat.extent),
    )


@dataclass
class _SharedContext:
    """This thread's render context kept for the next world of the same scene; `users`: live renderers."""

    owner: object
    settings: tuple
    context: mujoco.MjrContext
    users: int = 0


def _free(context: mujoco.MjrContext) -> None:
    _gl_context()
    context.free()


def _acquire_context(model: mujoco.MjModel, shared_by: object | None) -> tuple[mujoco.MjrContext, bool]:
    """A render context for `model` (this thread's GL context current); True when it is the shared one.
    The kept context of another scene is freed once no renderer uses it; while one does, a world of a
    third scene gets a context of its own."""
    _gl_context()
    kept: _SharedContext | None = getattr(_local, "shared", None)
    settings = _context_settings(model)
    if shared_by is not None and kept is not None and kept.owner is shared_by and kept.settings == settings:
        kept.users += 1
        return kept.context, True
    context = mujoco.MjrContext(model, _FONT_SCALE)
    if shared_by is None or (kept is not None and kept.users > 0):
        return context, False
    if kept is not None:
        _free(kept.context)
    _local.shared = _SharedContext(shared_by, settings, context, users=1)
    return context, True


def _release_context(context: mujoco.MjrContext, shared: bool) -> None:
    if shared:
        _local.shared.users -= 1  # kept for the next world of its scene
    else:
        _free(context)


class CameraRenderer:
    """RGB frames of a fixed camera of one model, as uint8 H x W x 3. Renderers given the same
    `shared_by` (the scene the models were built from, the same robot attached) share a render context."""

    def __init__(self, model: mujoco.MjModel, height_px: int, width_px: int, shared_by: object | None = None):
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
        self._context, self._shared = _acquire_context(model, shared_by)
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
            _release_context(self._context, self._shared)
            self._context = None
