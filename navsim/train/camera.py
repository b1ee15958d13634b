"""Head-camera frames of a scene at kinematic poses, with the augmentation a real camera needs:
lighting, colour jitter and small camera-pose noise (drawn once per episode, as a robot's mounting and a
room's light are fixed for its duration, plus a little per-frame pose jitter for the gait's bobbing)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from PIL import Image

from locomotion.config import set_near_plane, vertical_fov_deg
from locomotion.robot import HEAD_CAM_POS_M, standing_height_m
from navsim.train.kinematic import Pose2D
from vla_bridge.reference import TRAINING_FRAME_SIZE_PX

RIG_BODY = "reference_camera_rig"
RIG_CAMERA = "reference_head_cam"
#: what the engine renders; frames are then resized as the processor resizes them
RENDER_SIZE_PX = TRAINING_FRAME_SIZE_PX


@dataclass(frozen=True)
class CameraMount:
    """Where the Go2's head camera sits relative to the base's floor point (locomotion's MJCF, standing)."""

    forward_m: float = HEAD_CAM_POS_M[0]
    height_m: float = standing_height_m() + HEAD_CAM_POS_M[2]
    pitch_rad: float = 0.0  # positive looks down


@dataclass(frozen=True)
class Augmentation:
    """Per-episode draws; `none()` renders what the evaluation sees."""

    light_scale: float = 1.0
    ambient: float = 0.0
    rgb_gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    contrast: float = 1.0
    height_offset_m: float = 0.0
    pitch_offset_rad: float = 0.0
    frame_jitter_m: float = 0.0
    frame_jitter_rad: float = 0.0

    @staticmethod
    def none() -> Augmentation:
        return Augmentation()

    @staticmethod
    def draw(rng: np.random.Generator) -> Augmentation:
        return Augmentation(
            light_scale=float(rng.uniform(0.6, 1.3)),
            ambient=float(rng.uniform(0.0, 0.15)),
            rgb_gain=tuple(float(g) for g in rng.uniform(0.85, 1.15, 3)),
            contrast=float(rng.uniform(0.8, 1.2)),
            height_offset_m=float(rng.uniform(-0.03, 0.03)),
            pitch_offset_rad=float(rng.uniform(-math.radians(4), math.radians(4))),
            frame_jitter_m=0.01,
            frame_jitter_rad=math.radians(1.5),
        )


def add_camera_rig(spec: mujoco.MjSpec) -> None:
    """A mocap body carrying a camera that looks along the body's +x with +z up (90 deg horizontal fov)."""
    body = spec.worldbody.add_body(name=RIG_BODY, mocap=True)
    camera = body.add_camera(name=RIG_CAMERA, fovy=vertical_fov_deg())
    # MuJoCo cameras look along their -z with +y up: x_cam = -y_body, y_cam = +z_body.
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.array([[0, 0, -1], [-1, 0, 0], [0, 1, 0]], dtype=float).ravel())
    camera.quat = quat
    spec.visual.quality.shadowsize = 0  # shadows cost 20x on a CPU renderer and are off in evaluation too


def _yaw_pitch_quat(yaw_rad: float, pitch_rad: float) -> np.ndarray:
    qy = np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])
    qp = np.array([math.cos(pitch_rad / 2), 0.0, math.sin(pitch_rad / 2), 0.0])
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, qy, qp)
    return out


def jitter_colours(frame: np.ndarray, aug: Augmentation) -> np.ndarray:
    """Contrast about mid-grey, then a per-channel gain (white balance)."""
    f = frame.astype(np.float32)
    f = (f - 128.0) * aug.contrast + 128.0
    f *= np.asarray(aug.rgb_gain, dtype=np.float32)
    return np.clip(f + 0.5, 0, 255).astype(np.uint8)


def resize_like_processor(frame: np.ndarray, size_px: int) -> np.ndarray:
    """Bicubic, as the SigLIP processor resizes the engine's frames at query time."""
    if frame.shape[0] == size_px and frame.shape[1] == size_px:
        return frame
    return np.asarray(Image.fromarray(frame).resize((size_px, size_px), Image.Resampling.BICUBIC))


class HeadCamera:
    """Renders one scene (its MjSpec with the rig added) from kinematic poses."""

    def __init__(
        self,
        spec: mujoco.MjSpec,
        floor_z_m: float,
        out_size_px: int,
        mount: CameraMount = CameraMount(),
        render_size_px: int = RENDER_SIZE_PX,
    ):
        add_camera_rig(spec)
        self.model = spec.compile()
        set_near_plane(self.model)
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, render_size_px, render_size_px)
        self.floor_z_m = floor_z_m
        self.out_size_px = out_size_px
        self.mount = mount
        self._mocap = self.model.body(RIG_BODY).mocapid[0]
        self._camera = self.model.camera(RIG_CAMERA).id
        self._light_diffuse = self.model.light_diffuse.copy()
        self._headlight_ambient = self.model.vis.headlight.ambient.copy()
        self.aug = Augmentation.none()

    def set_augmentation(self, aug: Augmentation) -> None:
        self.aug = aug
        self.model.light_diffuse[:] = self._light_diffuse * aug.light_scale
        self.model.vis.headlight.ambient[:] = self._headlight_ambient + aug.ambient

    def render(self, pose: Pose2D, rng: np.random.Generator | None = None) -> np.ndarray:
        aug, mount = self.aug, self.mount
        dz = dyaw = 0.0
        if rng is not None and aug.frame_jitter_m > 0:
            dz = float(rng.normal(0.0, aug.frame_jitter_m))
            dyaw = float(rng.normal(0.0, aug.frame_jitter_rad))
        yaw = pose.yaw_rad + dyaw
        heading = np.array([math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)])
        xy = np.asarray(pose.xy, dtype=float) + mount.forward_m * heading
        z = self.floor_z_m + mount.height_m + aug.height_offset_m + dz
        self.data.mocap_pos[self._mocap] = (xy[0], xy[1], z)
        self.data.mocap_quat[self._mocap] = _yaw_pitch_quat(yaw, mount.pitch_rad + aug.pitch_offset_rad)
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_camlight(self.model, self.data)
        self.renderer.update_scene(self.data, camera=self._camera)
        frame = self.renderer.render()
        return resize_like_processor(jitter_colours(frame, aug), self.out_size_px)

    def close(self) -> None:
        self.renderer.close()
