"""The oracle: follows the geodesic shortest path with NaVILA actions, reading the privileged state.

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
    #: aim at the first path corner at least this far away; nearer corners are as good as passed (a
    #: corner right under the robot would give an arbitrary heading)
    min_lookahead_m: float = 0.25
    #: turn when the target is further off the heading than this; half the smallest turn step, so that
    #: one turn always brings the error inside it
    heading_tolerance_deg: float = TURN_AMOUNTS_DEG[0] / 2


def wrap_angle_rad(angle_rad: float) -> float:
    """The same angle in [-pi, pi)."""
    return (angle_rad + math.pi) % (2 * math.pi) - math.pi


def next_target(path: np.ndarray, min_distance_m: float) -> np.ndarray:
    """The first waypoint after the start of ``path`` at least ``min_distance_m`` away (else its end).

    The segments of a simplified shortest path are in free space, so heading straight at a corner and
    stepping no further than it keeps the robot off obstacles, where aiming past it would cut it."""
    path = np.asarray(path, dtype=float)
    for waypoint in path[1:]:
        if np.linalg.norm(waypoint - path[0]) >= min_distance_m:
            return waypoint
    return path[-1]


class OracleNavigator(Navigator):
    needs_privileged = True

    def __init__(self, config: OracleConfig | None = None):
        self.config = config or OracleConfig()

    def act(self, observation: Observation) -> NavAction:
        state = observation.privileged
        if state is None:
            raise NavigatorError("the oracle needs privileged state (pose, goal, geodesic field)")
        return self.plan(state)

    def plan(self, state: PrivilegedState) -> NavAction:
        """The next action from the robot's pose and the geodesic field."""
        cfg = self.config
        xy = np.asarray(state.position, dtype=float)[:2]
        distance_m = state.geodesic.distance_m(xy)
        if distance_m < cfg.stop_distance_m:
            return STOP
        target = next_target(state.geodesic.path_from(xy), cfg.min_lookahead_m)
        offset = target - xy
        error_rad = wrap_angle_rad(math.atan2(offset[1], offset[0]) - state.yaw_rad)
        if abs(math.degrees(error_rad)) > cfg.heading_tolerance_deg:
            return turn(math.degrees(abs(error_rad)), left=error_rad > 0)
        # sized to the remaining distance: never past the corner, nor much past the goal
        reach_cm = 100 * min(float(np.linalg.norm(offset)), distance_m)
        steps = [cm for cm in FORWARD_AMOUNTS_CM if cm <= reach_cm] or [FORWARD_AMOUNTS_CM[0]]
        return forward(max(steps))
