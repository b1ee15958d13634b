"""Where the robot's state lives in an MjData of any scene it was attached to (by name prefix)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from locomotion import config as cfg


@dataclass(frozen=True)
class RobotIndex:
    """Addresses of the robot's state in one compiled model; build once, read every step."""

    prefix: str
    base_body_id: int
    root_qpos_adr: int
    root_dof_adr: int
    joint_qpos_adr: np.ndarray  # (12,) in config.JOINT_NAMES order
    joint_dof_adr: np.ndarray
    actuator_ids: np.ndarray
    imu_site_id: int
    gyro_adr: int
    local_linvel_adr: int
    upvector_adr: int

    @classmethod
    def build(cls, model: mujoco.MjModel, prefix: str = cfg.DEFAULT_PREFIX) -> RobotIndex:
        try:
            base = model.body(prefix + cfg.ROOT_BODY)
            joints = [model.joint(prefix + n) for n in cfg.JOINT_NAMES]
            root = model.joint(int(base.jntadr[0]))
            return cls(
                prefix=prefix,
                base_body_id=int(base.id),
                root_qpos_adr=int(root.qposadr[0]),
                root_dof_adr=int(root.dofadr[0]),
                joint_qpos_adr=np.array([int(j.qposadr[0]) for j in joints]),
                joint_dof_adr=np.array([int(j.dofadr[0]) for j in joints]),
                actuator_ids=np.array([model.actuator(prefix + n).id for n in cfg.JOINT_NAMES]),
                imu_site_id=int(model.site(prefix + cfg.IMU_SITE).id),
                gyro_adr=int(model.sensor(prefix + cfg.SENSOR_GYRO).adr[0]),
                local_linvel_adr=int(model.sensor(prefix + cfg.SENSOR_LOCAL_LINVEL).adr[0]),
                upvector_adr=int(model.sensor(prefix + cfg.SENSOR_UPVECTOR).adr[0]),
            )
        except KeyError as exc:
            raise ValueError(f"model has no robot with prefix {prefix!r}: {exc}") from exc

    def base_position(self, data: mujoco.MjData) -> np.ndarray:
        return data.qpos[self.root_qpos_adr : self.root_qpos_adr + 3].copy()

    def base_yaw_rad(self, data: mujoco.MjData) -> float:
        w, x, y, z = data.qpos[self.root_qpos_adr + 3 : self.root_qpos_adr + 7]
        return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))

    def upright(self, data: mujoco.MjData) -> float:
        """z of the body's up axis in the world: 1 standing level, 0 on its side."""
        return float(data.sensordata[self.upvector_adr + 2])

    def has_fallen(self, data: mujoco.MjData, floor_z_m: float = 0.0) -> bool:
        height = data.qpos[self.root_qpos_adr + 2] - floor_z_m
        return self.upright(data) < math.cos(cfg.FALL_TILT_RAD) or height < cfg.FALL_MIN_BASE_HEIGHT_M
