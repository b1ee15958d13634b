"""The Go2-like quadruped, authored with MjSpec from primitive geoms, and its attachment to scenes.

Dimensions, masses and limits follow the public Go2 description (Unitree's specifications, MuJoCo
Menagerie's unitree_go2); link inertias are those of the primitive shapes with the link's mass.
"""

from __future__ import annotations

import functools
import math

import mujoco
import numpy as np

from locomotion import config as cfg

BASE_MASS_KG = 6.921
BASE_COM_M = (0.0211, 0.0, -0.0054)
BASE_INERTIA_KGM2 = (0.0245, 0.0981, 0.1070)  # roll, pitch, yaw
BASE_HALF_SIZE_M = (0.1881, 0.0468, 0.057)
HIP_MASS_KG = 0.678
THIGH_MASS_KG = 1.152
CALF_MASS_KG = 0.241
HIP_OFFSET_M = (0.1934, 0.0465)  # x, y of each hip joint from the base centre
THIGH_OFFSET_Y_M = 0.0955
THIGH_LENGTH_M = 0.213
CALF_LENGTH_M = 0.213
FOOT_RADIUS_M = 0.022
FOOT_OFFSET_X_M = -0.002
HIP_RADIUS_M, HIP_HALF_LENGTH_M = 0.046, 0.02
THIGH_HALF_SIZE_M = (0.017, 0.0123, THIGH_LENGTH_M / 2)
CALF_RADIUS_M = 0.012
ABDUCTION_RANGE_RAD = (-1.0472, 1.0472)
FRONT_THIGH_RANGE_RAD = (-1.5708, 3.4907)
REAR_THIGH_RANGE_RAD = (-0.5236, 4.5379)
KNEE_RANGE_RAD = (-2.7227, -0.8378)
HIP_TORQUE_LIMIT_NM = 23.7
KNEE_TORQUE_LIMIT_NM = 45.43
IMU_POS_M = (-0.0256, 0.0, 0.0423)
HEAD_CAM_POS_M = (0.34, 0.0, 0.03)
FOOT_FRICTION = (0.8, 0.02, 0.01)

# Collision bits: robot geoms touch ordinary scene geoms (contype = conaffinity = 1), never each other.
ROBOT_CONTYPE = 2
ROBOT_CONAFFINITY = 1

_GREY = (0.35, 0.35, 0.38, 1.0)
_DARK = (0.12, 0.12, 0.12, 1.0)


def _box_inertia(mass: float, half: tuple[float, float, float]) -> list[float]:
    a, b, c = (2 * h for h in half)
    return [mass / 12 * (b * b + c * c), mass / 12 * (a * a + c * c), mass / 12 * (a * a + b * b)]


def _cylinder_y_inertia(mass: float, radius: float, half_length: float) -> list[float]:
    """Inertia of a cylinder whose axis is the body's y axis."""
    side = mass * (3 * radius**2 + (2 * half_length) ** 2) / 12
    return [side, mass * radius**2 / 2, side]


def _rod_z_inertia(mass: float, length: float, radius: float) -> list[float]:
    side = mass * (3 * radius**2 + length**2) / 12
    return [side, side, mass * radius**2 / 2]


def _set_inertial(body: mujoco.MjsBody, mass: float, com, inertia) -> None:
    body.explicitinertial = True
    body.mass = mass
    body.ipos = list(com)
    body.inertia = list(inertia)


def _collision_geom(body: mujoco.MjsBody, name: str, rgba=_GREY, **kwargs) -> mujoco.MjsGeom:
    geom = body.add_geom(name=name, rgba=list(rgba), **kwargs)
    geom.contype = ROBOT_CONTYPE
    geom.conaffinity = ROBOT_CONAFFINITY
    geom.condim = 3
    return geom


def _add_joint(body, name: str, axis, joint_range) -> None:
    body.add_joint(
        name=name,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=list(axis),
        range=list(joint_range),
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        damping=cfg.JOINT_DAMPING_NMS_PER_RAD,
        armature=cfg.JOINT_ARMATURE_KGM2,
        frictionloss=cfg.JOINT_FRICTIONLOSS_NM,
    )


def _add_leg(spec: mujoco.MjSpec, base: mujoco.MjsBody, leg: str) -> None:
    front = 1.0 if leg[0] == "F" else -1.0
    side = 1.0 if leg[1] == "L" else -1.0
    cyl_y = [math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0]  # turns a geom's z axis onto y

    hip = base.add_body(name=f"{leg}_hip", pos=[front * HIP_OFFSET_M[0], side * HIP_OFFSET_M[1], 0.0])
    _set_inertial(hip, HIP_MASS_KG, (0, 0, 0), _cylinder_y_inertia(HIP_MASS_KG, HIP_RADIUS_M, 0.04))
    _add_joint(hip, f"{leg}_hip", (1, 0, 0), ABDUCTION_RANGE_RAD)
    _collision_geom(
        hip,
        f"{leg}_hip",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[HIP_RADIUS_M, HIP_HALF_LENGTH_M, 0],
        pos=[0, side * 0.045, 0],
        quat=cyl_y,
    )

    thigh = hip.add_body(name=f"{leg}_thigh", pos=[0, side * THIGH_OFFSET_Y_M, 0])
    _set_inertial(thigh, THIGH_MASS_KG, (-0.0037, 0, -0.0327), _box_inertia(THIGH_MASS_KG, THIGH_HALF_SIZE_M))
    _add_joint(thigh, f"{leg}_thigh", (0, 1, 0), FRONT_THIGH_RANGE_RAD if front > 0 else REAR_THIGH_RANGE_RAD)
    _collision_geom(
        thigh,
        f"{leg}_thigh",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=list(THIGH_HALF_SIZE_M),
        pos=[0, 0, -THIGH_LENGTH_M / 2],
    )

    calf = thigh.add_body(name=f"{leg}_calf", pos=[0, 0, -THIGH_LENGTH_M])
    _set_inertial(
        calf, CALF_MASS_KG, (0.0, 0, -0.11), _rod_z_inertia(CALF_MASS_KG, CALF_LENGTH_M, CALF_RADIUS_M)
    )
    _add_joint(calf, f"{leg}_calf", (0, 1, 0), KNEE_RANGE_RAD)
    _collision_geom(
        calf,
        f"{leg}_calf",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[CALF_RADIUS_M, 0, 0],
        fromto=[0, 0, -0.01, FOOT_OFFSET_X_M, 0, -(CALF_LENGTH_M - FOOT_RADIUS_M)],
        rgba=_DARK,
    )
    foot_pos = [FOOT_OFFSET_X_M, 0, -CALF_LENGTH_M]
    foot = _collision_geom(
        calf,
        f"{leg}_foot",
        type=mujoco.mjtGeom.mjGEOM_SPHERE,
        size=[FOOT_RADIUS_M, 0, 0],
        pos=foot_pos,
        rgba=_DARK,
    )
    foot.friction = list(FOOT_FRICTION)
    calf.add_site(name=f"{leg}_foot", pos=foot_pos, size=[FOOT_RADIUS_M, 0, 0])

    for joint, limit in zip(
        cfg.LEG_JOINTS, (HIP_TORQUE_LIMIT_NM, HIP_TORQUE_LIMIT_NM, KNEE_TORQUE_LIMIT_NM), strict=True
    ):
        act = spec.add_actuator(
            name=f"{leg}_{joint}", target=f"{leg}_{joint}", trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        act.set_to_position(kp=cfg.KP_NM_PER_RAD, inheritrange=True)
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-limit, limit]


def robot_spec() -> mujoco.MjSpec:
    """The robot alone: body `base` with a free joint at the origin of an otherwise empty world."""
    spec = mujoco.MjSpec()
    spec.modelname = "go2_like"
    spec.compiler.degree = False  # every angle here is in radians
    base = spec.worldbody.add_body(name=cfg.ROOT_BODY)
    base.add_freejoint(name="root")
    _set_inertial(base, BASE_MASS_KG, BASE_COM_M, BASE_INERTIA_KGM2)
    _collision_geom(base, "base", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(BASE_HALF_SIZE_M))
    _collision_geom(
        base,
        "head_upper",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[0.05, 0.045, 0],
        pos=[0.285, 0, 0.01],
        quat=[math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0],
    )
    _collision_geom(
        base, "head_lower", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.047, 0, 0], pos=[0.293, 0, -0.06]
    )
    base.add_site(name=cfg.IMU_SITE, pos=list(IMU_POS_M))
    # Looks along the body's +x with +z up (a MuJoCo camera looks down its own -z).
    base.add_camera(
        name=cfg.HEAD_CAM, pos=list(HEAD_CAM_POS_M), xyaxes=[0, -1, 0, 0, 0, 1], fovy=cfg.vertical_fov_deg()
    )
    for leg in cfg.LEGS:
        _add_leg(spec, base, leg)

    site = mujoco.mjtObj.mjOBJ_SITE
    for name, kind in (
        (cfg.SENSOR_GYRO, mujoco.mjtSensor.mjSENS_GYRO),
        (cfg.SENSOR_LOCAL_LINVEL, mujoco.mjtSensor.mjSENS_VELOCIMETER),
        (cfg.SENSOR_ACCELEROMETER, mujoco.mjtSensor.mjSENS_ACCELEROMETER),
        (cfg.SENSOR_UPVECTOR, mujoco.mjtSensor.mjSENS_FRAMEZAXIS),
    ):
        spec.add_sensor(name=name, type=kind, objtype=site, objname=cfg.IMU_SITE)
    return spec


def set_trained_options(spec: mujoco.MjSpec) -> None:
    """Physics options the policy was trained with (MJX-friendly, and identical on CPU)."""
    spec.option.timestep = cfg.PHYSICS_DT_S
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.iterations = cfg.SOLVER_ITERATIONS
    spec.option.ls_iterations = cfg.SOLVER_LS_ITERATIONS
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP


@functools.cache
def standing_height_m() -> float:
    """Base height above the floor at which the feet just touch it in the default pose."""
    model = robot_spec().compile()
    data = mujoco.MjData(model)
    data.qpos[7:] = cfg.DEFAULT_POSE
    mujoco.mj_kinematics(model, data)
    foot_z = [data.site_xpos[model.site(name).id][2] for name in cfg.FOOT_NAMES]
    return float(-min(foot_z) + FOOT_RADIUS_M)


def yaw_quat(yaw_rad: float) -> np.ndarray:
    return np.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])


def attach_robot(
    scene_spec: mujoco.MjSpec,
    position_xyz,
    yaw_rad: float,
    prefix: str = cfg.DEFAULT_PREFIX,
) -> mujoco.MjSpec:
    """Put the robot, standing in its default pose, with its feet on the floor point `position_xyz`.

    Also sets the scene's timestep and solver options to the trained ones. Returns `scene_spec`.
    Joint angles are not part of the spec: call `reset_standing` on the compiled model's data.
    """
    position = np.asarray(position_xyz, dtype=float).reshape(3)
    frame = scene_spec.worldbody.add_frame(
        pos=[position[0], position[1], position[2] + standing_height_m()], quat=list(yaw_quat(yaw_rad))
    )
    scene_spec.attach(robot_spec(), prefix=prefix, frame=frame)
    set_trained_options(scene_spec)
    return scene_spec


def reset_standing(model: mujoco.MjModel, data: mujoco.MjData, prefix: str = cfg.DEFAULT_PREFIX) -> None:
    """Put the robot's joints in the default pose at rest, keeping the base where it was attached."""
    for name, angle in zip(cfg.JOINT_NAMES, cfg.DEFAULT_POSE, strict=True):
        joint = model.joint(prefix + name)
        data.qpos[joint.qposadr[0]] = angle
        data.qvel[joint.dofadr[0]] = 0.0
        data.ctrl[model.actuator(prefix + name).id] = angle
    root = model.joint(model.body(prefix + cfg.ROOT_BODY).jntadr[0])
    data.qvel[root.dofadr[0] : root.dofadr[0] + 6] = 0.0
    mujoco.mj_forward(model, data)


def robot_body_ids(model: mujoco.MjModel, prefix: str = cfg.DEFAULT_PREFIX) -> np.ndarray:
    return np.array([i for i in range(model.nbody) if model.body(i).name.startswith(prefix)], dtype=int)


def robot_geom_ids(model: mujoco.MjModel, prefix: str = cfg.DEFAULT_PREFIX) -> np.ndarray:
    """Ids of every geom on the robot (all its bodies are named `prefix...`)."""
    bodies = set(robot_body_ids(model, prefix).tolist())
    return np.array([g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in bodies], dtype=int)


def foot_geom_ids(model: mujoco.MjModel, prefix: str = cfg.DEFAULT_PREFIX) -> np.ndarray:
    return np.array([model.geom(prefix + name).id for name in cfg.FOOT_NAMES], dtype=int)


def floor_spec(friction: float = 1.0, size_m: float = 50.0) -> mujoco.MjSpec:
    """A flat floor plane at z = 0 with a light: the scene of tests, benchmarks and training."""
    spec = mujoco.MjSpec()
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[size_m, size_m, 0.05],
        friction=[friction, 0.005, 0.0001],
        rgba=[0.55, 0.55, 0.5, 1],
    )
    return spec
