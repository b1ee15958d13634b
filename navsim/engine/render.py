"""Offscreen rendering that keeps one OpenGL context per thread across worlds, and one drawing (render
context and scene of geoms) per scene across the worlds built from it.

`mujoco.Renderer` opens a fresh GL context for each model; with Mesa the first MuJoCo render context in
a new GL context costs about a second (shader compilation), which made world assembly the largest
per-episode cost outside the episode loop. This renderer draws what `mujoco.Renderer` draws (the same
scene, option and camera calls, offscreen buffer, vertical flip) into a GL context created once per
thread. Neither a render context (`mujoco.MjrContext`: the model's meshes, textures and offscreen
buffers uploaded to GL) nor a scene of geoms (`mujoco.MjvScene`, refilled at every frame) holds anything
of the robot's pose, so the worlds of one scene's episodes, the same robot attached at another start,
draw with one of each: a worker's next episode in the scene makes neither (together about 70 ms a world
with Mesa). A drawing is shared only where the caller names what the models were built from
(`shared_by`) and the model settings it was made from (`_context_settings`) are the same."""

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
    """What mjr_makeContext reads from a model besides its assets (the offscreen buffer, the shadow and
    fog settings scaled by the model's extent, the tessellation of the built-in shapes), and the sizes
    mjv_makeScene allocates its buffers for."""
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
        model.ngeom,
        model.nskin,
        model.nskinvert,
        model.nflex,
        model.nflexvert,
    )


@dataclass
class _Drawing:
    """What a model is drawn with: its render context and the scene of geoms each frame refills (making
    either takes tens of milliseconds with Mesa)."""

    context: mujoco.MjrContext
    scene: mujoco.MjvScene

    @classmethod
    def make(cls, model: mujoco.MjModel) -> _Drawing:
        return cls(mujoco.MjrContext(model, _FONT_SCALE), mujoco.MjvScene(model=model, maxgeom=MAX_GEOM))

    def free(self) -> None:
        _gl_context()
        self.context.free()


@dataclass
class _SharedDrawing:
    """This thread's drawing kept for the next world of the same scene; `users`: live renderers."""

    owner: object
    settings: tuple
    drawing: _Drawing
    users: int = 0


def _acquire_drawing(model: mujoco.MjModel, shared_by: object | None) -> tuple[_Drawing, bool]:
    """A drawing for `model` (this thread's GL context current); True when it is the shared one. The kept
    drawing of another scene is freed once no renderer uses it; while one does, a world of a third scene
    gets a drawing of its own."""
    _gl_context()
    kept: _SharedDrawing | None = getattr(_local, "shared", None)
    settings = _context_settings(model)
    if shared_by is not None and kept is not None and kept.owner is shared_by and kept.settings == settings:
        kept.users += 1
        return kept.drawing, True
    drawing = _Drawing.make(model)
    if shared_by is None or (kept is not None and kept.users > 0):
        return drawing, False
    if kept is not None:
        kept.drawing.free()
    _local.shared = _SharedDrawing(shared_by, settings, drawing, users=1)
    return drawing, True


def _release_drawing(drawing: _Drawing, shared: bool) -> None:
    if shared:
        _local.shared.users -= 1  # kept for the next world of its scene
    else:
        drawing.free()


class CameraRenderer:
    """RGB frames of a fixed camera of one model, as uint8 H x W x 3. Renderers given the same
    `shared_by` (the scene the models were built from, the same robot attached) share a render context
    and a scene of geoms."""

    def __init__(self, model: mujoco.MjModel, height_px: int, width_px: int, shared_by: object | None = None):
        if width_px > model.vis.global_.offwidth or height_px > model.vis.global_.offheight:
            raise ValueError(
                f"{width_px} x {height_px} px exceeds the model's offscreen buffer "
                f"({model.vis.global_.offwidth} x {model.vis.global_.offheight})"
            )
        self.model = model
        self._option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width_px, height_px)
        self._shape = (height_px, width_px, 3)
        drawing, self._shared = _acquire_drawing(model, shared_by)
        self._drawing: _Drawing | None = drawing
        self._context, self._scene = drawing.context, drawing.scene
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
        if self._drawing is not None:
            _release_drawing(self._drawing, self._shared)
            self._drawing = None
