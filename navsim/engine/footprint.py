"""The robot as a point on the floor plan: its 2-D pose, the footprint that must stay clear of obstacles
(body and head camera), and a velocity command integrated exactly. The training world (navsim.train) and
the kinematic embodiment of the evaluation (kinematic_world) both move the robot with these."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from locomotion.command import VelocityCommand
from locomotion.robot import HEAD_CAM_POS_M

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


def moved(pose: Pose2D, command: VelocityCommand, duration_s: float) -> Pose2D:
    """The pose after `duration_s` of `command` integrated exactly (NaVILA's commands go straight or turn
    in place, never both, so heading held over the slice is exact)."""
    heading = np.array([math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)])
    return Pose2D(
        pose.xy + command.vx_mps * duration_s * heading,
        math.remainder(pose.yaw_rad + command.wz_radps * duration_s, math.tau),
    )
