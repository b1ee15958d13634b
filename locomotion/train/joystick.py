"""MJX joystick task: track a body-frame (vx, vy, wz) command with the Go2-like robot.

In the style of MuJoCo Playground's Go1 joystick task. The robot, its options, the observation
layout and the control rate come from locomotion.config / locomotion.robot, as on the CPU runtime.
Training adds: a wall (a vertical plane at a random pose per world) that the body, head and feet
collide with, random pushes, observation noise and domain randomisation (randomize.py).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from locomotion import config as cfg
from locomotion import robot
from locomotion.observation import gravity_in_body, policy_observation
from locomotion.state import RobotIndex


@dataclasses.dataclass(frozen=True)
class RewardScales:
    tracking_lin_vel: float = 1.0
    tracking_lin_vel_fine: float = 0.5  # a narrow kernel: NaVILA needs 0.05 m/s, not 0.3
    tracking_ang_vel: float = 0.5
    tracking_ang_vel_fine: float = 0.25
    lin_vel_z: float = -0.5
    ang_vel_xy: float = -0.05
    orientation: float = -5.0
    dof_pos_limits: float = -1.0
    pose: float = 0.5
    termination: float = -1.0
    stand_still: float = -1.0
    torques: float = -2e-4
    action_rate: float = -0.01
    energy: float = -1e-3
    feet_clearance: float = -2.0
    feet_height: float = -0.2
    feet_slip: float = -0.1
    feet_air_time: float = 0.1


@dataclasses.dataclass(frozen=True)
class JoystickConfig:
    episode_length: int = 1000  # control steps (20 s)
    tracking_sigma: float = 0.25
    tracking_sigma_fine: float = 0.02
    max_foot_height_m: float = 0.08
    soft_joint_limit_factor: float = 0.95
    # Uniform observation noise half-widths.
    noise_linvel: float = 0.1
    noise_gyro: float = 0.2
    noise_gravity: float = 0.05
    noise_joint_pos: float = 0.03
    noise_joint_vel: float = 1.5
    # Commands: with this probability one of NaVILA's commands (config.NAVILA_COMMANDS), else
    # uniform in [COMMAND_MIN, COMMAND_MAX] with each axis kept with the probability below.
    navila_command_prob: float = 0.5
    keep_axis_prob: tuple[float, float, float] = (0.9, 0.4, 0.6)
    command_interval_s: tuple[float, float] = (0.5, 4.0)
    # Pushes: a horizontal base velocity change at random times.
    push_interval_s: tuple[float, float] = (1.0, 4.0)
    push_speed_mps: tuple[float, float] = (0.0, 0.6)
    # Reset noise.
    reset_xy_m: float = 0.5
    reset_joint_rad: float = 0.1
    reset_base_vel: float = 0.3
    rewards: RewardScales = dataclasses.field(default_factory=RewardScales)


# Collision bits inside the training scene (the CPU scene keeps robot.ROBOT_CONTYPE/CONAFFINITY):
# the floor touches only the feet; the wall touches the feet, the body and the head.
FLOOR_BIT, WALL_BIT = 1, 4
WALL_COLLIDERS = ("base", "head_upper", "head_lower")
WALL_GEOM = "wall"


def training_model() -> mujoco.MjModel:
    """Floor + wall plane + robot, with contacts pruned to what training needs (MJX cost)."""
    spec = robot.floor_spec(friction=0.6)
    spec.worldbody.add_geom(
        name=WALL_GEOM, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5.0, 1.0, 0.05], pos=[1000.0, 0, 0]
    )
    robot.attach_robot(spec, [0.0, 0.0, 0.0], 0.0)
    for geom in spec.geoms:
        name = geom.name.removeprefix(cfg.DEFAULT_PREFIX)
        if geom.name == "floor":
            geom.contype, geom.conaffinity = FLOOR_BIT, 0
        elif geom.name == WALL_GEOM:
            geom.contype, geom.conaffinity = WALL_BIT, 0
        elif name in cfg.FOOT_NAMES:
            geom.contype, geom.conaffinity = 0, FLOOR_BIT | WALL_BIT
        elif name in WALL_COLLIDERS:
            geom.contype, geom.conaffinity = 0, WALL_BIT
        else:
            geom.contype, geom.conaffinity = 0, 0
    return spec.compile()


def _uniform_noise(rng, x, scale):
    return x + (2.0 * jax.random.uniform(rng, x.shape) - 1.0) * scale


class Joystick(Env):
    """Brax `Env` over MJX. `sys` is the mjx.Model; Brax's DR wrapper swaps it per world."""

    def __init__(self, config: JoystickConfig = JoystickConfig()) -> None:
        self.config = config
        self.mj_model = training_model()
        self.sys = mjx.put_model(self.mj_model, impl="jax")
        self.idx = RobotIndex.build(self.mj_model)
        self.floor_geom_id = self.mj_model.geom("floor").id
        self.accel_adr = int(self.mj_model.sensor(cfg.DEFAULT_PREFIX + cfg.SENSOR_ACCELEROMETER).adr[0])
        self.wall_geom_id = self.mj_model.geom(WALL_GEOM).id
        self.foot_geom_ids = robot.foot_geom_ids(self.mj_model)
        self.foot_site_ids = np.array([self.mj_model.site(cfg.DEFAULT_PREFIX + n).id for n in cfg.FOOT_NAMES])
        self.init_qpos = jp.array(self.mj_model.qpos0).at[self.idx.joint_qpos_adr].set(cfg.DEFAULT_POSE)
        self.init_qpos = self.init_qpos.at[self.idx.root_qpos_adr + 2].set(robot.standing_height_m())
        lo, hi = self.mj_model.jnt_range[self.mj_model.actuator_trnid[self.idx.actuator_ids, 0]].T
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        self.soft_lo = jp.array(mid - config.soft_joint_limit_factor * half)
        self.soft_hi = jp.array(mid + config.soft_joint_limit_factor * half)
        self.default_pose = jp.array(cfg.DEFAULT_POSE)
        self.navila_commands = jp.array(cfg.NAVILA_COMMANDS)
        self.command_min = jp.array(cfg.COMMAND_MIN)
        self.command_max = jp.array(cfg.COMMAND_MAX)
        self._privileged_size = int(self._privileged(jp.zeros(cfg.OBS_SIZE), self._dummy_extras()).shape[0])

    # Brax Env interface.
    @property
    def observation_size(self) -> dict[str, tuple[int, ...]]:
        return {"state": (cfg.OBS_SIZE,), "privileged_state": (self._privileged_size,)}

    @property
    def action_size(self) -> int:
        return cfg.N_JOINTS

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return cfg.CONTROL_DT_S

    def _steps(self, seconds) -> jax.Array:
        return jp.round(jp.asarray(seconds) / self.dt).astype(jp.int32)

    def sample_command(self, rng: jax.Array) -> jax.Array:
        k_pick, k_navila, k_uniform, k_keep = jax.random.split(rng, 4)
        navila = self.navila_commands[jax.random.randint(k_navila, (), 0, self.navila_commands.shape[0])]
        uniform = jax.random.uniform(k_uniform, (3,), minval=self.command_min, maxval=self.command_max)
        uniform = uniform * jax.random.bernoulli(k_keep, jp.array(self.config.keep_axis_prob))
        return jp.where(jax.random.bernoulli(k_pick, self.config.navila_command_prob), navila, uniform)

    def reset(self, rng: jax.Array) -> State:
        c = self.config
        rng, k_xy, k_yaw, k_q, k_v, k_cmd, k_tc, k_tp = jax.random.split(rng, 8)
        qpos = self.init_qpos
        root = self.idx.root_qpos_adr
        qpos = qpos.at[root : root + 2].add(
            jax.random.uniform(k_xy, (2,), minval=-c.reset_xy_m, maxval=c.reset_xy_m)
        )
        yaw = jax.random.uniform(k_yaw, (), minval=-math.pi, maxval=math.pi)
        qpos = qpos.at[root + 3 : root + 7].set(jp.array([jp.cos(yaw / 2), 0.0, 0.0, jp.sin(yaw / 2)]))
        joint_noise = jax.random.uniform(
            k_q, (cfg.N_JOINTS,), minval=-c.reset_joint_rad, maxval=c.reset_joint_rad
        )
        qpos = qpos.at[self.idx.joint_qpos_adr].add(joint_noise)
        qvel = jp.zeros(self.mj_model.nv)
        rd = self.idx.root_dof_adr
        qvel = qvel.at[rd : rd + 6].set(
            jax.random.uniform(k_v, (6,), minval=-c.reset_base_vel, maxval=c.reset_base_vel)
        )

        data = mjx.make_data(self.sys, impl="jax")
        data = data.replace(qpos=qpos, qvel=qvel, ctrl=self.default_pose)
        data = mjx.forward(self.sys, data)

        info = {
            "rng": rng,
            "command": self.sample_command(k_cmd),
            "steps_until_command": self._steps(
                jax.random.uniform(k_tc, (), minval=c.command_interval_s[0], maxval=c.command_interval_s[1])
            ),
            "steps_until_push": self._steps(
                jax.random.uniform(k_tp, (), minval=c.push_interval_s[0], maxval=c.push_interval_s[1])
            ),
            "last_act": jp.zeros(cfg.N_JOINTS),
            "feet_air_time": jp.zeros(4),
            "last_contact": jp.zeros(4, dtype=bool),
            "swing_peak": jp.zeros(4),
            "last_foot_pos": data.site_xpos[self.foot_site_ids],
        }
        metrics = {f"reward/{k}": jp.zeros(()) for k in dataclasses.asdict(c.rewards)}
        obs = self._get_obs(data, info, self._extras(data, info, jp.zeros((4, 3)), jp.zeros(4, dtype=bool)))
        return State(data, obs, jp.zeros(()), jp.zeros(()), metrics, info)

    def _push(self, data: mjx.Data, info: dict[str, Any]) -> mjx.Data:
        c = self.config
        info["rng"], k_dir, k_mag, k_next = jax.random.split(info["rng"], 4)
        due = info["steps_until_push"] <= 0
        angle = jax.random.uniform(k_dir, (), minval=-math.pi, maxval=math.pi)
        speed = jax.random.uniform(k_mag, (), minval=c.push_speed_mps[0], maxval=c.push_speed_mps[1])
        kick = jp.array([jp.cos(angle), jp.sin(angle)]) * speed * due
        rd = self.idx.root_dof_adr
        info["steps_until_push"] = jp.where(
            due,
            self._steps(
                jax.random.uniform(k_next, (), minval=c.push_interval_s[0], maxval=c.push_interval_s[1])
            ),
            info["steps_until_push"] - 1,
        )
        return data.replace(qvel=data.qvel.at[rd : rd + 2].add(kick))

    def step(self, state: State, action: jax.Array) -> State:
        c = self.config
        info = dict(state.info)
        data = self._push(state.pipeline_state, info)
        targets = self.default_pose + cfg.ACTION_SCALE * action
        data = data.replace(ctrl=targets)

        def substep(d, _):
            return mjx.step(self.sys, d), None

        data, _ = jax.lax.scan(substep, data, (), cfg.N_SUBSTEPS)

        foot_pos = data.site_xpos[self.foot_site_ids]
        foot_vel = (foot_pos - info["last_foot_pos"]) / self.dt
        contact = foot_pos[:, 2] < robot.FOOT_RADIUS_M + 0.005
        contact_filt = contact | info["last_contact"]
        first_contact = (info["feet_air_time"] > 0.0) * contact_filt
        info["feet_air_time"] = info["feet_air_time"] + self.dt
        info["swing_peak"] = jp.maximum(info["swing_peak"], foot_pos[:, 2] - robot.FOOT_RADIUS_M)

        done = self._fallen(data)
        rewards = self._rewards(data, action, info, done, first_contact, contact, foot_pos, foot_vel)
        scales = dataclasses.asdict(c.rewards)
        rewards = {k: v * scales[k] for k, v in rewards.items()}
        reward = jp.clip(sum(rewards.values()) * self.dt, 0.0, 10000.0)

        extras = self._extras(data, info, foot_vel, contact)
        info["last_act"] = action
        info["feet_air_time"] = info["feet_air_time"] * ~contact
        info["last_contact"] = contact
        info["swing_peak"] = info["swing_peak"] * ~contact
        info["last_foot_pos"] = foot_pos
        info["rng"], k_cmd, k_t = jax.random.split(info["rng"], 3)
        due = info["steps_until_command"] <= 0
        info["command"] = jp.where(due, self.sample_command(k_cmd), info["command"])
        info["steps_until_command"] = jp.where(
            due,
            self._steps(
                jax.random.uniform(k_t, (), minval=c.command_interval_s[0], maxval=c.command_interval_s[1])
            ),
            info["steps_until_command"] - 1,
        )
        obs = self._get_obs(data, info, extras)
        metrics = {f"reward/{k}": v for k, v in rewards.items()}
        return state.replace(
            pipeline_state=data,
            obs=obs,
            reward=reward,
            done=done.astype(reward.dtype),
            metrics=metrics,
            info=info,
        )

    # Quantities.
    def _sensors(self, data: mjx.Data):
        i = self.idx
        linvel = data.sensordata[i.local_linvel_adr : i.local_linvel_adr + 3]
        gyro = data.sensordata[i.gyro_adr : i.gyro_adr + 3]
        up = data.sensordata[i.upvector_adr : i.upvector_adr + 3]
        gravity = gravity_in_body(data.site_xmat[i.imu_site_id])
        return linvel, gyro, up, gravity

    def _fallen(self, data: mjx.Data) -> jax.Array:
        _, _, up, _ = self._sensors(data)
        height = data.qpos[self.idx.root_qpos_adr + 2]
        return (up[2] < cfg.TRAIN_TERMINATION_MIN_UPRIGHT) | (height < cfg.FALL_MIN_BASE_HEIGHT_M)

    def _dummy_extras(self) -> dict[str, jax.Array]:
        return {
            "accel": jp.zeros(3),
            "angvel": jp.zeros(3),
            "height": jp.zeros(1),
            "force": jp.zeros(cfg.N_JOINTS),
            "contact": jp.zeros(4),
            "foot_vel": jp.zeros(12),
            "air_time": jp.zeros(4),
            "wall": jp.zeros(1),
        }

    def _extras(self, data, info, foot_vel, contact) -> dict[str, jax.Array]:
        i = self.idx
        base_xy = data.qpos[i.root_qpos_adr : i.root_qpos_adr + 2]
        wall_pos = data.geom_xpos[self.wall_geom_id]
        wall_normal = data.geom_xmat[self.wall_geom_id][:, 2]
        wall_distance = jp.dot(jp.append(base_xy, 0.0) - wall_pos, wall_normal)
        return {
            "accel": data.sensordata[self.accel_adr : self.accel_adr + 3],
            "angvel": data.qvel[i.root_dof_adr + 3 : i.root_dof_adr + 6],
            "height": data.qpos[i.root_qpos_adr + 2 : i.root_qpos_adr + 3],
            "force": data.actuator_force[i.actuator_ids],
            "contact": contact.astype(jp.float32),
            "foot_vel": foot_vel.reshape(-1),
            "air_time": info["feet_air_time"],
            "wall": jp.clip(wall_distance, 0.0, 3.0).reshape(1),
        }

    def _privileged(self, clean_obs, extras) -> jax.Array:
        return jp.concatenate([clean_obs] + [extras[k].reshape(-1) for k in sorted(extras)])

    def _get_obs(self, data, info, extras) -> dict[str, jax.Array]:
        c = self.config
        linvel, gyro, _, gravity = self._sensors(data)
        joint_pos = data.qpos[self.idx.joint_qpos_adr]
        joint_vel = data.qvel[self.idx.joint_dof_adr]
        info["rng"], *keys = jax.random.split(info["rng"], 6)
        noisy = policy_observation(
            jp,
            _uniform_noise(keys[0], linvel, c.noise_linvel),
            _uniform_noise(keys[1], gyro, c.noise_gyro),
            _uniform_noise(keys[2], gravity, c.noise_gravity),
            _uniform_noise(keys[3], joint_pos, c.noise_joint_pos),
            _uniform_noise(keys[4], joint_vel, c.noise_joint_vel),
            info["last_act"],
            info["command"],
        )
        clean = policy_observation(
            jp, linvel, gyro, gravity, joint_pos, joint_vel, info["last_act"], info["command"]
        )
        return {"state": noisy, "privileged_state": self._privileged(clean, extras)}

    def _rewards(
        self, data, action, info, done, first_contact, contact, foot_pos, foot_vel
    ) -> dict[str, jax.Array]:
        c = self.config
        cmd = info["command"]
        linvel, gyro, up, _ = self._sensors(data)
        joint_pos = data.qpos[self.idx.joint_qpos_adr]
        joint_vel = data.qvel[self.idx.joint_dof_adr]
        torque = data.actuator_force[self.idx.actuator_ids]
        world_vz = data.qvel[self.idx.root_dof_adr + 2]
        moving = jp.linalg.norm(cmd) > 0.01
        lin_err = jp.sum(jp.square(cmd[:2] - linvel[:2]))
        ang_err = jp.square(cmd[2] - gyro[2])
        slip_speed_sq = jp.sum(jp.square(foot_vel[:, :2]), axis=-1)
        swing_error = info["swing_peak"] / c.max_foot_height_m - 1.0
        foot_height = foot_pos[:, 2] - robot.FOOT_RADIUS_M
        return {
            "tracking_lin_vel": jp.exp(-lin_err / c.tracking_sigma),
            "tracking_lin_vel_fine": jp.exp(-lin_err / c.tracking_sigma_fine),
            "tracking_ang_vel": jp.exp(-ang_err / c.tracking_sigma),
            "tracking_ang_vel_fine": jp.exp(-ang_err / c.tracking_sigma_fine),
            "lin_vel_z": jp.square(world_vz),
            "ang_vel_xy": jp.sum(jp.square(gyro[:2])),
            "orientation": jp.sum(jp.square(up[:2])),
            "dof_pos_limits": jp.sum(
                jp.clip(self.soft_lo - joint_pos, 0.0) + jp.clip(joint_pos - self.soft_hi, 0.0)
            ),
            "pose": jp.exp(-jp.sum(jp.square(joint_pos - self.default_pose) * jp.array([1.0, 1.0, 0.1] * 4))),
            "termination": done.astype(jp.float32),
            "stand_still": jp.sum(jp.abs(joint_pos - self.default_pose)) * ~moving,
            "torques": jp.sqrt(jp.sum(jp.square(torque))) + jp.sum(jp.abs(torque)),
            "action_rate": jp.sum(jp.square(action - info["last_act"])),
            "energy": jp.sum(jp.abs(joint_vel) * jp.abs(torque)),
            "feet_clearance": jp.sum(
                jp.abs(foot_height - c.max_foot_height_m) * jp.sqrt(jp.sqrt(slip_speed_sq))
            ),
            "feet_height": jp.sum(jp.square(swing_error) * first_contact) * moving,
            "feet_slip": jp.sum(slip_speed_sq * contact) * moving,
            "feet_air_time": jp.sum((info["feet_air_time"] - 0.1) * first_contact) * moving,
        }
