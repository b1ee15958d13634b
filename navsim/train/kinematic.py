"""Kinematic execution of NaVILA actions on a navigation grid: the fast stand-in for the walking robot
that demonstrations and DAgger roll-outs use (the evaluation engine walks the real robot).

An action is its velocity command integrated exactly, cut into 0.5-s slices, one stored frame after each
slice (the engine stores a frame every 0.5 s of simulated time); a slice that would bring the robot into
an obstacle is not taken and ends the action, as a bump does. The test is the robot's `Footprint`, not
the planner's inflated grid: the oracle plans on the inflated grid and may graze its margin, which a real
robot does without touching anything."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from locomotion.config import CONTROL_DT_S
from navsim.engine.episode import LoopConfig
from navsim.engine.footprint import Footprint, Pose2D, moved
from vla_bridge.actions import ActionKind, NavAction
from vla_bridge.history import FRAME_PERIOD_S

EPISODE_LIMIT_S = LoopConfig().max_steps * CONTROL_DT_S  # the evaluation loop's limit


@dataclass(frozen=True)
class StepResult:
    poses: tuple[Pose2D, ...]  # one per completed 0.5-s slice; a frame is rendered at each
    collided: bool
    stopped: bool
    elapsed_s: float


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
