"""The learned velocity controller for CPU MuJoCo: numpy MLP at 50 Hz, no JAX."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from locomotion import config as cfg
from locomotion.command import VelocityCommand, rate_limited
from locomotion.observation import gravity_in_body, policy_observation
from locomotion.policy import DEFAULT_POLICY_PATH, load_policy
from locomotion.state import RobotIndex


class VelocityController:
    """Turns a body-frame velocity command into the 12 joint position targets, once per control step."""

    n_substeps = cfg.N_SUBSTEPS
    control_dt_s = cfg.CONTROL_DT_S

    def __init__(
        self,
        model: mujoco.MjModel,
        data: mujoco.MjData,
        policy_path: str | Path = DEFAULT_POLICY_PATH,
        prefix: str = cfg.DEFAULT_PREFIX,
    ) -> None:
        if abs(model.opt.timestep - cfg.PHYSICS_DT_S) > 1e-12:
            raise ValueError(
                f"model timestep is {model.opt.timestep} s, the policy was trained at {cfg.PHYSICS_DT_S} s "
                "(build the scene with locomotion.robot.attach_robot)"
            )
        self.index = RobotIndex.build(model, prefix)
        self.policy = load_policy(policy_path)
        self.reset(data)

    @property
    def actuator_ids(self) -> np.ndarray:
        return self.index.actuator_ids

    def reset(self, data: mujoco.MjData) -> None:
        del data  # the memory is the policy's last action and the command it last saw (standing: zero)
        self.last_action = np.zeros(cfg.N_JOINTS, dtype=np.float32)
        self.command = np.zeros(3)

    def observation(self, data: mujoco.MjData, command: VelocityCommand) -> np.ndarray:
        idx = self.index
        return policy_observation(
            np,
            data.sensordata[idx.local_linvel_adr : idx.local_linvel_adr + 3],
            data.sensordata[idx.gyro_adr : idx.gyro_adr + 3],
            gravity_in_body(data.site_xmat[idx.imu_site_id].reshape(3, 3)),
            data.qpos[idx.joint_qpos_adr],
            data.qvel[idx.joint_dof_adr],
            self.last_action,
            np.array(command.as_tuple()),
        )

    def act(self, data: mujoco.MjData, command: VelocityCommand) -> np.ndarray:
        """Joint position targets (rad, config.JOINT_NAMES order) for the next control step; the policy
        sees the command rate-limited (locomotion.command.COMMAND_RATE_LIMITS)."""
        self.command = rate_limited(self.command, np.array(command.as_tuple()), self.control_dt_s)
        observation = self.observation(data, VelocityCommand(*self.command))
        self.last_action = self.policy(observation).astype(np.float32)
        return cfg.DEFAULT_POSE + cfg.ACTION_SCALE * self.last_action


def step(
    model: mujoco.MjModel, data: mujoco.MjData, controller: VelocityController, command: VelocityCommand
):
    """One control step: new targets from the policy, then `n_substeps` physics steps."""
    data.ctrl[controller.actuator_ids] = controller.act(data, command)
    mujoco.mj_step(model, data, nstep=controller.n_substeps)
