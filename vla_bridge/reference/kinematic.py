"""Kinematic execution of NaVILA actions on a navigation grid: the fast stand-in for the walking robot
that demonstrations and DAgger roll-outs use (the evaluation engine walks the real robot).

An action is its velocity command integrated exactly, cut into 0.5-s slices, one stored frame after each
slice (the engine stores a frame every 0.5 s of simulated time); a slice that would bring the body into
an obstacle is not taken and ends the action, as a bump does. The body test uses the Go2's half width,
not the planner's inflated grid: the oracle plans on the inflated grid and may graze its margin, which a
real robot does without touching anything."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
from scipy import ndimage

from scenes.navgrid import NavGrid
from vla_bridge.actions import ActionKind, NavAction
from vla_bridge.history import FRAME_PERIOD_S

EPISODE_LIMIT_S = 50.0  # 2,500 control steps at 50 Hz
BODY_RADIUS_M = 0.18  # the Go2 is 0.31 m wide; a little margin for its swinging feet


class FreeSpace(Protocol):
    """What the kinematic world needs from a navigation grid (scenes.NavGrid has it)."""

    def line_of_sight(self, a: np.ndarray, b: np.ndarray) -> bool: ...


def body_grid(grid: NavGrid, radius_m: float = BODY_RADIUS_M) -> NavGrid:
    """The same grid with `free` meaning: the body's centre is at least `radius_m` from any obstacle."""
    clearance_m = ndimage.distance_transform_edt(grid.walkable) * grid.resolution_m
    return replace(grid, free=clearance_m > radius_m, robot_radius_m=radius_m, _fields={})


@dataclass(frozen=True)
class Pose2D:
    xy: np.ndarray  # (2,) world frame, metres
    yaw_rad: float


@dataclass(frozen=True)
class StepResult:
    poses: tuple[Pose2D, ...]  # one per completed 0.5-s slice; a frame is rendered at each
    collided: bool
    stopped: bool
    elapsed_s: float


def execute(grid: FreeSpace, pose: Pose2D, action: NavAction) -> StepResult:
    """Apply one action kinematically (unparsed text moves as the legged benchmark's default)."""
    if action.parsed and action.kind is ActionKind.STOP:
        return StepResult((), False, True, 0.0)
    command = action.to_command()
    slices = max(1, round(command.duration_s / FRAME_PERIOD_S))
    poses: list[Pose2D] = []
    xy, yaw = np.asarray(pose.xy, dtype=float), float(pose.yaw_rad)
    for _ in range(slices):
        heading = np.array([math.cos(yaw), math.sin(yaw)])
        nxt = xy + command.vx_mps * FRAME_PERIOD_S * heading
        if not grid.line_of_sight(xy, nxt):
            return StepResult(tuple(poses), True, False, FRAME_PERIOD_S * len(poses))
        xy = nxt
        yaw = math.remainder(yaw + command.wz_radps * FRAME_PERIOD_S, math.tau)
        poses.append(Pose2D(xy, yaw))
    return StepResult(tuple(poses), False, False, FRAME_PERIOD_S * len(poses))
