"""The one place for everything the MJX training env and the CPU runtime must agree on.

If any value here changes, the committed policy no longer matches the robot: retrain.
"""

from __future__ import annotations

import math

import numpy as np

LEGS = ("FL", "FR", "RL", "RR")
LEG_JOINTS = ("hip", "thigh", "calf")  # abduction, hip pitch, knee
# Joint (and actuator, and action, and observation) order: FL, FR, RL, RR x (hip, thigh, calf).
JOINT_NAMES = tuple(f"{leg}_{joint}" for leg in LEGS for joint in LEG_JOINTS)
N_JOINTS = len(JOINT_NAMES)
DEFAULT_POSE = np.array([0.0, 0.9, -1.8] * len(LEGS))  # rad, the standing ("home") pose
FOOT_NAMES = tuple(f"{leg}_foot" for leg in LEGS)

ROOT_BODY = "base"
IMU_SITE = "imu"
HEAD_CAM = "head_cam"
DEFAULT_PREFIX = "go2/"

CONTROL_DT_S = 0.02  # 50 Hz policy
PHYSICS_DT_S = 0.004
N_SUBSTEPS = round(CONTROL_DT_S / PHYSICS_DT_S)
SOLVER_ITERATIONS = 1
SOLVER_LS_ITERATIONS = 5

ACTION_SCALE = 0.5  # joint target = DEFAULT_POSE + ACTION_SCALE * tanh(policy output)
KP_NM_PER_RAD = 35.0
JOINT_DAMPING_NMS_PER_RAD = 0.5
JOINT_ARMATURE_KGM2 = 0.01
JOINT_FRICTIONLOSS_NM = 0.1

# Sensor names (prefixed like every other robot element when attached).
SENSOR_GYRO = "gyro"
SENSOR_LOCAL_LINVEL = "local_linvel"
SENSOR_ACCELEROMETER = "accelerometer"
SENSOR_UPVECTOR = "upvector"

# The 48-dim policy observation, in order. Joint positions are relative to DEFAULT_POSE.
OBS_LAYOUT = (
    ("local_linvel", 3),
    ("gyro", 3),
    ("gravity", 3),
    ("joint_pos", N_JOINTS),
    ("joint_vel", N_JOINTS),
    ("last_action", N_JOINTS),
    ("command", 3),
)
OBS_SIZE = sum(n for _, n in OBS_LAYOUT)

# A fall as the benchmark counts it (NaVILA-Bench): the base tilts more than 0.8 rad (46 degrees) from
# upright or sinks below this height over the floor. navsim's episodes and bench.locomotion both use it.
FALL_TILT_RAD = 0.8
FALL_MIN_BASE_HEIGHT_M = 0.14
# Training ends an episode later, at 60 degrees (z of the body's up axis below 0.5), so that the policy
# also learns to recover from a stumble that the benchmark would already count.
TRAIN_TERMINATION_MIN_UPRIGHT = 0.5

# Head camera: 90 degrees horizontal field of view at a square (1:1) render; MuJoCo's fovy is vertical.
HEAD_CAM_HFOV_DEG = 90.0
HEAD_CAM_ASPECT = 1.0  # width / height the evaluation renders at
#: the head camera's square frames unless a run asks for another size
FRAME_SIZE_PX = 128
#: simulated seconds the robot stands on the spot before an episode starts (not counted)
SETTLE_S = 1.0


def vertical_fov_deg(hfov_deg: float = HEAD_CAM_HFOV_DEG, aspect: float = HEAD_CAM_ASPECT) -> float:
    """MuJoCo's camera fovy that gives `hfov_deg` horizontally at width/height `aspect`."""
    return math.degrees(2.0 * math.atan(math.tan(math.radians(hfov_deg) / 2.0) / aspect))


#: the head camera's near clipping plane. MuJoCo's default is 1% of the model's extent: 0.18 m in a 17.5-m
#: apartment, so a camera that close to a wall rendered the room behind it
HEAD_CAM_NEAR_M = 0.01


def set_near_plane(model, near_m: float = HEAD_CAM_NEAR_M) -> None:
    """Set a compiled mujoco.MjModel's near clipping plane to `near_m` (MuJoCo stores it per extent)."""
    model.vis.map.znear = near_m / model.stat.extent


# Command ranges the policy is trained on (body frame); NaVILA's commands are inside.
COMMAND_MIN = np.array([-0.5, -0.3, -1.0])  # vx m/s, vy m/s, wz rad/s
COMMAND_MAX = np.array([1.0, 0.3, 1.0])
NAVILA_COMMANDS = np.array(
    [[0.5, 0.0, 0.0], [0.0, 0.0, math.pi / 6], [0.0, 0.0, -math.pi / 6], [0.0, 0.0, 0.0]]
)
