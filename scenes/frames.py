"""Coordinate conventions and the conversions between them (used only at file boundaries).

MuJoCo (ours): z up, yaw about +z, yaw 0 faces +x. Habitat and glTF: y up; Habitat's agent faces -z
at identity, its quaternions are (x, y, z, w). A point maps as (x, y, z)_mujoco = (x, -z, y)_yup.
"""

from __future__ import annotations

import math

import numpy as np

#: homogeneous transform taking y-up coordinates (glTF, Habitat) to MuJoCo's z-up frame
Y_UP_TO_Z_UP = np.array([[1.0, 0, 0, 0], [0, 0, -1.0, 0], [0, 1.0, 0, 0], [0, 0, 0, 1.0]])
Z_UP_TO_Y_UP = Y_UP_TO_Z_UP.T.copy()
#: the up axes a mesh file may have: y (glTF, Habitat) or z (MuJoCo, many .obj / .ply exports)
UP_AXES = ("y", "z")


def yup_to_zup(p) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    return np.stack([p[..., 0], -p[..., 2], p[..., 1]], axis=-1)


def zup_to_yup(p) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    return np.stack([p[..., 0], p[..., 2], -p[..., 1]], axis=-1)


def _rotate(q_xyzw, v) -> np.ndarray:
    x, y, z, w = q_xyzw
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def habitat_quat_to_yaw(q_xyzw) -> float:
    """Yaw (about MuJoCo +z) of the agent's facing direction, -z_habitat rotated by q."""
    n = math.sqrt(sum(c * c for c in q_xyzw))
    if n == 0.0:
        raise ValueError("zero quaternion")
    fwd = yup_to_zup(_rotate([c / n for c in q_xyzw], [0.0, 0.0, -1.0]))
    return math.atan2(fwd[1], fwd[0])


def yaw_to_habitat_quat(yaw_rad: float) -> list[float]:
    """(x, y, z, w) with w >= 0: a rotation about Habitat's +y that turns -z onto the yaw direction."""
    theta = math.remainder(yaw_rad - math.pi / 2, 2 * math.pi)
    return [0.0, math.sin(theta / 2), 0.0, math.cos(theta / 2)]


def wxyz_quat_to_yaw(q_wxyz) -> float:
    """Yaw of a z-up (w, x, y, z) quaternion (NaVILA-Bench: the robot faces +x at identity)."""
    w, x, y, z = q_wxyz
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_to_wxyz_quat(yaw_rad: float) -> list[float]:
    yaw_rad = math.remainder(yaw_rad, 2 * math.pi)
    return [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]
