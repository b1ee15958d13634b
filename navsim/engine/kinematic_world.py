"""The evaluation world with the kinematic embodiment (`--embodiment kinematic`): the same scene, robot,
camera and episode loop as the walking world, but each command is carried out as the reference VLA's
training world executes an action (`kinematic.execute`): integrated exactly in 0.5-s slices, a slice that
the robot's `Footprint` cannot take not taken and ending the command, as a bump does; no physics, so no
falls and no contact forces. The robot is posed at every control step, so frames, the trajectory and the
recorder see what the walking world's would."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from locomotion.command import VelocityCommand
from navsim.engine.footprint import Footprint, Pose2D, moved
from navsim.engine.trace import CollisionEvent, FallEvent
from navsim.engine.world import UNKNOWN_CATEGORY, World
from vla_bridge.history import FRAME_PERIOD_S

#: what a bump's collision event names: the footprint test meets the navigation grid, not a geom
BUMP_BODY = "footprint"
BUMP_GEOM = "navigation grid"


class KinematicWorld(World):
    """A `World` whose commands move the standing robot kinematically (see the module's note)."""

    def __init__(self, scene, episode, **world):
        super().__init__(scene, episode, **world)
        self.footprint = Footprint(scene.grid)
        self.slice_steps = max(1, round(FRAME_PERIOD_S / self.control_dt_s))
        start = np.asarray(episode.start_position, dtype=np.float64)[:2]
        self._pose = Pose2D(start, float(episode.start_yaw_rad))  # where the training world starts
        self.place_base(self._pose.xy, self._pose.yaw_rad)

    def run_command(
        self, command: VelocityCommand, steps: int, first_step: int
    ) -> Iterator[list[CollisionEvent]]:
        """Up to `steps` control steps of `command`, one 0.5-s slice (the last one shorter) tested at a
        time; a blocked slice takes one control step, its bump, and ends the command (so that a navigator
        pushing into a wall still meets the step limit or the stuck watch)."""
        step, end = first_step, first_step + steps
        still = command.vx_mps == 0.0 and command.wz_radps == 0.0  # standing never bumps
        while step < end:
            count = min(self.slice_steps, end - step)
            start = self._pose
            target = moved(start, command, count * self.control_dt_s)
            if not still and not self.footprint.can_move(start, target):
                yield [self._bump(step, target)]
                return
            for k in range(1, count + 1):
                pose = moved(start, command, k * self.control_dt_s)
                self.place_base(pose.xy, pose.yaw_rad)
                step += 1
                yield []
            self._pose = target

    def _bump(self, step: int, target: Pose2D) -> CollisionEvent:
        z = float(self.base_position()[2])
        return CollisionEvent(
            time_s=round((step + 1) * self.control_dt_s, 6),
            step=step,
            robot_body=BUMP_BODY,
            scene_geom=BUMP_GEOM,
            scene_object=BUMP_GEOM,
            category=UNKNOWN_CATEGORY,
            force_n=0.0,
            position=(float(target.xy[0]), float(target.xy[1]), z),
        )

    def check_fall(self, step: int, time_s: float) -> FallEvent | None:
        """The kinematic robot never falls."""
        return None
