"""The oracle: follows the planned path to the goal with NaVILA actions, reading the privileged state.

The path is the geodesic oracle's `path_from`: on the built-in grids, the shortest path pushed away
from obstacles where there is room, so that the walking robot's head does not clip corners and its
rear does not swing into furniture when it turns in place at the path's corners.

It is the benchmark's upper bound and the check that episodes are solvable with NaVILA's action set.
Each query it re-plans from where the robot actually is, so a walking robot's drift is corrected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vla_bridge.actions import FORWARD_AMOUNTS_CM, STOP, TURN_AMOUNTS_DEG, NavAction, forward, turn
from vla_bridge.errors import NavigatorError
from vla_bridge.navigator import Navigator
from vla_bridge.observation import Observation, PrivilegedState


@dataclass(frozen=True)
class OracleConfig:
    #: stop when the geodesic distance is below this; well inside the 3 m success radius, so the walking
    #: robot's tracking error cannot turn a stop into a failure
    stop_distance_m: float = 1.0
    #: head for the first path corner at least this far away; a nearer one is as good as reached (a
    #: corner right under the robot would give an arbitrary heading)
    min_lookahead_m: float = 0.1
    #: turn when the target is further off the heading than this; half the smallest turn step, so that
    #: one turn always brings the error inside it
    heading_tolerance_deg: float = TURN_AMOUNTS_DEG[0] / 2
    #: a forward step must stay this close to the planned path. The path (the geodesic's `path_from`,
    #: scenes' clearance-keeping planning path) keeps at least the grid's robot radius (0.25 m) from
    #: obstacles and 0.5 m where the room allows, so the body (half width 0.16 m) stays clear; this is
    #: what keeps a 15-degree heading grid from clipping door jambs when it cuts a corner
    path_tube_m: float = 0.08
    #: the step is checked at points this far apart
    check_spacing_m: float = 0.05
    #: how far along the path is planned at each query (None: to the goal); the target and the longest
    #: step with its tube lie within 1 m, and a later leg of the path never comes back within the tube of
    #: a step (obstacles keep its legs apart), so the actions are those of the whole path
    plan_within_m: float | None = 2.0


def wrap_angle_rad(angle_rad: float) -> float:
    """The same angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


def next_target(path: np.ndarray, min_distance_m: float) -> np.ndarray:
    """The first waypoint after the start of ``path`` at least ``min_distance_m`` away (else its end)."""
    path = np.asarray(path, dtype=float)
    for waypoint in path[1:]:
        if np.linalg.norm(waypoint - path[0]) >= min_distance_m:
            return waypoint
    return path[-1]


def distance_to_polyline_m(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """(N,) distance of each point to the nearest segment of the polyline ``path`` (K, 2)."""
    points, path = np.asarray(points, dtype=float), np.asarray(path, dtype=float)
    if len(path) == 1:
        return np.linalg.norm(points - path[0], axis=1)
    a, b = path[:-1], path[1:]
    ab = b - a
    length2 = np.maximum((ab**2).sum(axis=1), 1e-12)
    t = np.clip(((points[:, None, :] - a) * ab).sum(axis=2) / length2, 0.0, 1.0)
    nearest = a + t[..., None] * ab
    return np.linalg.norm(points[:, None, :] - nearest, axis=2).min(axis=1)


def privileged_state(observation: Observation, navigator_name: str) -> PrivilegedState:
    """The observation's privileged state; NavigatorError naming the navigator when it is missing."""
    if observation.privileged is None:
        raise NavigatorError(f"the {navigator_name} needs privileged state (pose, goal, geodesic field)")
    return observation.privileged


class OracleNavigator(Navigator):
    needs_privileged = True

    def __init__(self, config: OracleConfig | None = None):
        self.config = config or OracleConfig()

    def act(self, observation: Observation) -> NavAction:
        return self.plan(privileged_state(observation, "oracle"))

    def plan(self, state: PrivilegedState) -> NavAction:
        """The next action from the robot's pose and the geodesic field."""
        cfg = self.config
        xy = np.asarray(state.position, dtype=float)[:2]
        distance_m = state.geodesic.distance_m(xy)
        if distance_m < cfg.stop_distance_m:
            return STOP
        path = state.geodesic.path_from(xy, within_m=cfg.plan_within_m)
        target = next_target(path, cfg.min_lookahead_m)
        offset = target - xy
        error_rad = wrap_angle_rad(math.atan2(offset[1], offset[0]) - state.yaw_rad)
        if abs(math.degrees(error_rad)) > cfg.heading_tolerance_deg:
            return turn(math.degrees(abs(error_rad)), left=error_rad > 0)
        # the longest step that is no longer than what is left and stays on the planned path
        heading = np.array([math.cos(state.yaw_rad), math.sin(state.yaw_rad)])
        for step_cm in sorted(FORWARD_AMOUNTS_CM, reverse=True):
            step_m = step_cm / 100
            if step_m > distance_m:
                continue
            n = max(2, math.ceil(step_m / cfg.check_spacing_m) + 1)
            points = xy + np.linspace(0.0, step_m, n)[:, None] * heading
            if distance_to_polyline_m(points, path).max() <= cfg.path_tube_m:
                return forward(step_cm)
        return forward(FORWARD_AMOUNTS_CM[0])  # the shortest step along a heading within tolerance
