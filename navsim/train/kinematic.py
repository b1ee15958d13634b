"""Kinematic execution of NaVILA actions on a navigation grid: the fast stand-in for the walking robot
that demonstrations and DAgger roll-outs use (the evaluation engine walks the real robot).

An action is its velocity command integrated exactly, cut into 0.5-s slices, one stored frame after each
slice (the engine stores a frame every 0.5 s of simulated time); a slice that would bring the robot into
an obstacle is not taken and ends the action, as a bump does. The test is the robot's `Footprint`, not
the planner's inflated grid: the oracle plans on the inflated grid and may graze its margin, which a real
robot does without touching anything."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from locomotion.command import VelocityCommand
from locomotion.config import CONTROL_DT_S
from locomotion.robot import HEAD_CAM_POS_M
from navsim.engine.episode import LoopConfig
from vla_bridge.actions import ActionKind, NavAction
from vla_bridge.history import FRAME_PERIOD_S

EPISODE_LIMIT_S = LoopConfig().max_steps * CONTROL_DT_S  # the evaluation loop's limit
BODY_RADIUS_M = 0.18  # the Go2 is 0.31 m wide; a little margin for its swinging feet
HEAD_CLEARANCE_M = 0.05  # the head camera's distance to any obstacle, as the Go2's nose keeps it


class Clearance(Protocol):
    """What the kinematic world needs from a navigation grid (scenes.NavGrid has it)."""

    def clearance_along_m(self, a: np.ndarray, b: np.ndarray) -> float: ...


@dataclass(frozen=True)
class Pose2D:
    xy: np.ndarray  # (2,) world frame, metres
    yaw_rad: float


@dataclass(frozen=True)
class Footprint:
    """Where the robot fits: its body's centre BODY_RADIUS_M from obstacles and its head camera,
    HEAD_CAM_POS_M ahead of the centre, HEAD_CLEARANCE_M from them. The centre alone let the camera end up
    inside a wall the robot faced, rendering the room behind it, so the learner never saw the wall."""

    grid: Clearance
    body_radius_m: float = BODY_RADIUS_M
    head_forward_m: float = HEAD_CAM_POS_M[0]
    head_clearance_m: float = HEAD_CLEARANCE_M

    def head_xy(self, pose: Pose2D) -> np.ndarray:
        return pose.xy + self.head_forward_m * np.array([math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)])

    def can_move(self, a: Pose2D, b: Pose2D) -> bool:
        """True when the body's centre and the head each go straight from pose a to pose b unobstructed."""
        return (
            self.grid.clearance_along_m(a.xy, b.xy) > self.body_radius_m
            and self.grid.clearance_along_m(self.head_xy(a), self.head_xy(b)) > self.head_clearance_m
        )

    def fits(self, pose: Pose2D) -> bool:
        return self.can_move(pose, pose)


@dataclass(frozen=True)
class StepResult:
    poses: tuple[Pose2D, ...]  # one per completed 0.5-s slice; a frame is rendered at each
    collided: bool
    stopped: bool
    elapsed_s: float


def moved(pose: Pose2D, command: VelocityCommand, duration_s: float) -> Pose2D:
    """The pose after `duration_s` of `command` integrated exactly (NaVILA's commands go straight or turn
    in place, never both, so heading held over the slice is exact)."""
    heading = np.array([math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)])
    return Pose2D(
        pose.xy + command.vx_mps * duration_s * heading,
        math.remainder(pose.yaw_rad + command.wz_radps * duration_s, math.tau),
    )


def execute(footprint: Footprint, pose: Pose2D, action: NavAction) -> StepResult:
    """Apply one action kinematically (unparsed text moves as the legged benchmark's default). Turns are
    checked too: in place, the head sweeps an arc that can meet a wall beside the robot."""
    if action.parsed and action.kind is ActionKind.STOP:
        return StepResult((), False, True, 0.0)
    command = action.to_command()
    slices = max(1, round(command.duration_s / FRAME_PERIOD_S))
    poses: list[Pose2D] = []
    current = Pose2D(np.asarray(pose.xy, dtype=float), float(pose.yaw_rad))
    for _ in range(slices):
        nxt = moved(current, command, FRAME_PERIOD_S)
        if not footprint.can_move(current, nxt):
            return StepResult(tuple(poses), True, False, FRAME_PERIOD_S * len(poses))
        current = nxt
        poses.append(current)
    return StepResult(tuple(poses), False, False, FRAME_PERIOD_S * len(poses))
