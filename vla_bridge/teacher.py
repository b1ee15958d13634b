"""The demonstrations' teacher: the oracle's planned path followed by pure pursuit, for labels that a
camera can predict.

The benchmark's oracle (vla_bridge.oracle) heads for the path's first corner within half a turn step
and keeps every forward step inside a tight tube around the path: right for the walking robot, but on
the 15-degree heading grid it zig-zags (left 15, forward, right 15, ...), corrections that depend on the
path's exact direction, which no frame shows. Measured on 200 train-split episodes (kinematic), 22% of its
labels were 15-degree turns and 16% undid a turn just made. Aiming at a point a metre along the path,
turning when it is more than 15 degrees off, cuts those shares to 10% and 2% and doubles that of the
longest step (28% to 56%), every episode still reached (`python -m bench.teacher`; the collision check is
navsim.train.demos.safe_expert's, applied after it as after the oracle). A 20-degree tolerance would
cut the small turns to 3%, but the walking robot then touches obstacles more: in the first 20 built-in
episodes of val_unseen 5 against none at 15 degrees, of val_seen 7 against 3 (the oracle's: 3); 19 or 20
of each 20 succeed (`navsim eval --navigator teacher --split S --episodes 20`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from vla_bridge.actions import (
    FORWARD_AMOUNTS_CM,
    STOP,
    TURN_AMOUNTS_DEG,
    ActionKind,
    NavAction,
    forward,
    turn,
)
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation
from vla_bridge.oracle import OracleConfig, privileged_state, wrap_angle_rad


@dataclass(frozen=True)
class TeacherConfig:
    stop_distance_m: float = OracleConfig.stop_distance_m
    #: the pursuit point: this far along the planned path (its end, when the path is shorter)
    carrot_m: float = 1.0
    #: turn when the pursuit point is further off the heading than this
    heading_tolerance_deg: float = 15.0


def point_along(path: np.ndarray, distance_m: float) -> np.ndarray:
    """The point `distance_m` along the polyline `path` (K, 2), clamped to its ends."""
    path = np.asarray(path, dtype=float)
    cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    s = min(max(distance_m, 0.0), float(cumulative[-1]))
    return np.array([np.interp(s, cumulative, path[:, 0]), np.interp(s, cumulative, path[:, 1])])


class PursuitTeacher(Navigator):
    needs_privileged = True

    def __init__(self, config: TeacherConfig | None = None):
        self.config = config or TeacherConfig()

    def act(self, observation: Observation) -> NavAction:
        state = privileged_state(observation, "teacher")
        cfg = self.config
        xy = np.asarray(state.position, dtype=float)[:2]
        distance_m = state.geodesic.distance_m(xy)
        if distance_m < cfg.stop_distance_m:
            return STOP
        offset = point_along(state.geodesic.path_from(xy, within_m=cfg.carrot_m), cfg.carrot_m) - xy
        error_rad = wrap_angle_rad(math.atan2(offset[1], offset[0]) - state.yaw_rad)
        if abs(math.degrees(error_rad)) > cfg.heading_tolerance_deg:
            return turn(math.degrees(abs(error_rad)), left=error_rad > 0)
        steps = [cm for cm in FORWARD_AMOUNTS_CM if cm / 100 <= distance_m]
        return forward(max(steps, default=FORWARD_AMOUNTS_CM[0]))


def label_shares(episodes_labels: Sequence[Sequence[NavAction]]) -> dict:
    """How predictable a teacher's labels are, over its episodes' action sequences: the shares of the
    smallest turns, of zig-zags (a turn undoing one made at most two actions before) and of the longest
    forward step."""
    turns = {ActionKind.TURN_LEFT, ActionKind.TURN_RIGHT}
    actions = [a for labels in episodes_labels for a in labels]
    zigzags = sum(
        1
        for labels in episodes_labels
        for i, a in enumerate(labels)
        if any({a.kind, b.kind} == turns for b in labels[max(0, i - 2) : i])
    )
    total = max(1, len(actions))
    return {
        "labels": len(actions),
        "small_turn_share": sum(a.kind in turns and a.amount == TURN_AMOUNTS_DEG[0] for a in actions) / total,
        "zigzag_share": zigzags / total,
        "longest_step_share": sum(
            a.kind is ActionKind.FORWARD and a.amount == FORWARD_AMOUNTS_CM[-1] for a in actions
        )
        / total,
    }
