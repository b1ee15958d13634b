"""The Go2-like robot: its model, its attachment to scenes, and where its state is read."""

import math

import mujoco
import numpy as np
import pytest

from locomotion import config as cfg
from locomotion import robot
from locomotion.command import VelocityCommand, rate_limited
from locomotion.controller import VelocityController
from locomotion.state import RobotIndex


def _scene_with_table() -> mujoco.MjSpec:
    spec = robot.floor_spec()
    spec.worldbody.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.4, 0.4, 0.35], pos=[3, 3, 0.35]
    )
    return spec


def test_robot_has_go2_mass_joints_and_actuators():
    model = robot.robot_spec().compile()
    assert model.body_subtreemass[model.body(cfg.ROOT_BODY).id] == pytest.approx(15.205, abs=1e-3)
    assert [model.actuator(i).name for i in range(model.nu)] == list(cfg.JOINT_NAMES)
    knee = model.joint("FL_calf")
    assert tuple(knee.range) == pytest.approx(robot.KNEE_RANGE_RAD)
    assert model.actuator("FL_calf").forcerange[1] == pytest.approx(robot.KNEE_TORQUE_LIMIT_NM)
    assert model.actuator("FL_hip").gainprm[0] == pytest.approx(cfg.KP_NM_PER_RAD)


def test_head_camera_sees_90_degrees_horizontally_at_the_stated_aspect():
    model = robot.robot_spec().compile()
    fovy = model.cam(cfg.HEAD_CAM).fovy[0]
    hfov = 2 * math.degrees(math.atan(math.tan(math.radians(fovy) / 2) * cfg.HEAD_CAM_ASPECT))
    assert hfov == pytest.approx(cfg.HEAD_CAM_HFOV_DEG)
    assert cfg.vertical_fov_deg(90.0, 4 / 3) == pytest.approx(73.74, abs=0.01)


def test_attach_puts_robot_standing_at_the_start_pose_with_trained_options():
    spec = robot.attach_robot(_scene_with_table(), [1.0, -2.0, 0.0], yaw_rad=0.7)
    model = spec.compile()
    data = mujoco.MjData(model)
    robot.reset_standing(model, data)
    index = RobotIndex.build(model)
    assert index.base_position(data) == pytest.approx([1.0, -2.0, robot.standing_height_m()])
    assert index.base_yaw_rad(data) == pytest.approx(0.7)
    assert data.qpos[index.joint_qpos_adr] == pytest.approx(cfg.DEFAULT_POSE)
    assert model.opt.timestep == cfg.PHYSICS_DT_S
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert model.opt.iterations == cfg.SOLVER_ITERATIONS
    # The feet touch the floor, nothing else does.
    mujoco.mj_forward(model, data)
    touching = {model.geom(int(g)).name for c in data.contact[: data.ncon] for g in (c.geom1, c.geom2)}
    assert touching <= {"floor", *(cfg.DEFAULT_PREFIX + f for f in cfg.FOOT_NAMES)}


def test_robot_geoms_are_told_apart_from_the_scene_and_cover_every_link():
    model = robot.attach_robot(_scene_with_table(), [0, 0, 0], 0.0).compile()
    ids = robot.robot_geom_ids(model)
    names = {model.geom(int(i)).name for i in ids}
    assert "table" not in names and "floor" not in names
    assert all(n.startswith(cfg.DEFAULT_PREFIX) for n in names)
    for part in ("base", "head_upper", "FL_hip", "FR_thigh", "RL_calf", "RR_foot"):
        assert cfg.DEFAULT_PREFIX + part in names
    assert len(ids) == sum(1 for g in range(model.ngeom) if model.geom(g).name.startswith(cfg.DEFAULT_PREFIX))


def test_robot_collides_with_furniture_but_not_with_itself():
    spec = robot.floor_spec()
    spec.worldbody.add_geom(
        name="crate", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.5, 0.5], pos=[0.42, 0, 0.5]
    )
    model = robot.attach_robot(spec, [0, 0, 0], 0.0).compile()
    data = mujoco.MjData(model)
    robot.reset_standing(model, data)
    pairs = {
        (model.geom(int(c.geom1)).name, model.geom(int(c.geom2)).name) for c in data.contact[: data.ncon]
    }
    assert any("crate" in p and "go2/head_upper" in p for p in pairs)
    robot_ids = set(robot.robot_geom_ids(model).tolist())
    assert not any(int(c.geom1) in robot_ids and int(c.geom2) in robot_ids for c in data.contact[: data.ncon])


def test_two_robots_with_different_prefixes_share_one_scene():
    spec = robot.floor_spec()
    robot.attach_robot(spec, [0, 0, 0], 0.0, prefix="a/")
    robot.attach_robot(spec, [2, 0, 0], 0.0, prefix="b/")
    model = spec.compile()
    assert len(robot.robot_geom_ids(model, "a/")) == len(robot.robot_geom_ids(model, "b/"))
    with pytest.raises(ValueError, match="no robot with prefix 'c/'"):
        RobotIndex.build(model, "c/")


def test_fall_is_seen_when_the_body_lies_on_its_side():
    model = robot.attach_robot(robot.floor_spec(), [0, 0, 0], 0.0).compile()
    data = mujoco.MjData(model)
    robot.reset_standing(model, data)
    index = RobotIndex.build(model)
    assert not index.has_fallen(data)
    data.qpos[index.root_qpos_adr + 3 : index.root_qpos_adr + 7] = [math.sqrt(0.5), math.sqrt(0.5), 0, 0]
    mujoco.mj_forward(model, data)
    assert index.upright(data) == pytest.approx(0.0, abs=1e-9)
    assert index.has_fallen(data)
    assert np.isfinite(index.base_position(data)).all()


@pytest.mark.parametrize(("tilt_rad", "fallen"), [(0.75, False), (0.85, True)])
def test_a_fall_is_the_benchmarks_tilt_of_0_8_rad(tilt_rad, fallen):
    model = robot.attach_robot(robot.floor_spec(), [0, 0, 0], 0.0).compile()
    data = mujoco.MjData(model)
    robot.reset_standing(model, data)
    index = RobotIndex.build(model)
    data.qpos[index.root_qpos_adr + 3 : index.root_qpos_adr + 7] = [
        math.cos(tilt_rad / 2), math.sin(tilt_rad / 2), 0, 0
    ]  # fmt: skip
    mujoco.mj_forward(model, data)
    assert index.upright(data) == pytest.approx(math.cos(tilt_rad), abs=1e-9)
    assert index.has_fallen(data) == fallen


def test_controller_observation_follows_the_configured_layout():
    model = robot.attach_robot(robot.floor_spec(), [0, 0, 0], 0.3).compile()
    data = mujoco.MjData(model)
    robot.reset_standing(model, data)
    data.qpos[RobotIndex.build(model).joint_qpos_adr[4]] += 0.2  # FR thigh
    mujoco.mj_forward(model, data)
    controller = VelocityController(model, data)
    obs = controller.observation(data, VelocityCommand(0.5, -0.1, 0.2))
    assert obs.shape == (cfg.OBS_SIZE,)
    offsets = np.cumsum([0] + [n for _, n in cfg.OBS_LAYOUT])
    part = {name: obs[offsets[i] : offsets[i + 1]] for i, (name, _) in enumerate(cfg.OBS_LAYOUT)}
    assert part["gravity"] == pytest.approx([0, 0, -1], abs=1e-9)  # level body, any yaw
    assert part["joint_pos"][4] == pytest.approx(0.2) and np.count_nonzero(part["joint_pos"]) == 1
    assert part["command"] == pytest.approx([0.5, -0.1, 0.2])
    assert not part["last_action"].any()


def test_commands_reach_the_policy_rate_limited_on_the_linear_axes_and_at_once_in_yaw():
    dt_s = cfg.CONTROL_DT_S
    fast_left, slow_right = np.array([0.9, 0.3, 0.8]), np.array([0.2, -0.3, -0.5])
    first = rate_limited(fast_left, slow_right, dt_s)
    assert first == pytest.approx([0.9 - 4.0 * dt_s, 0.3 - 1.5 * dt_s, -0.5])
    command = fast_left
    for _ in range(round(0.6 / (1.5 * dt_s))):  # the 0.6 m/s sideways reversal takes 0.4 s
        command = rate_limited(command, slow_right, dt_s)
    assert command == pytest.approx(slow_right)


def test_the_controller_ramps_navilas_forward_command_and_starts_from_standing_after_reset():
    model = robot.attach_robot(robot.floor_spec(), [0, 0, 0], 0.0).compile()
    data = mujoco.MjData(model)
    robot.reset_standing(model, data)
    controller = VelocityController(model, data)
    seen = []
    for _ in range(8):
        controller.act(data, VelocityCommand(vx_mps=0.5))
        seen.append(controller.command[0])
    assert seen[0] == pytest.approx(4.0 * cfg.CONTROL_DT_S)
    assert seen[5] < 0.5 and seen[7] == pytest.approx(0.5)  # 0.125 s to NaVILA's speed
    controller.reset(data)
    assert not controller.command.any()
