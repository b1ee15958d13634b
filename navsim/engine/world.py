"""One episode's world: the scene with the robot attached at the start pose, the learned controller,
the head-camera renderer, contact classification and fall detection.

* Rendering is headless (`locomotion.gl` picks EGL, else OSMesa) at FRAME_SIZE_PX square by default,
  shadows off (with Mesa a 128 x 128 frame costs about 3 ms without shadows and 55 ms with them), at the
  head camera's horizontal field of view (90 degrees unless the run sets another).
* A collision is contact between any robot geom and any scene geom that is not walkable floor; each
  contact onset of a robot-geom / scene-geom pair is an event, the pair having been apart for more than
  CONTACT_GAP_S. Contacts are checked after every physics substep so that brief touches are not missed.
* A robot that falls while settling at the start pose raises StartPoseError (the episode's error).
* A fall: locomotion.config's, the benchmark's: the base's tilt from upright exceeds FALL_TILT_RAD (0.8 rad)
  or the base sinks below FALL_MIN_BASE_HEIGHT_M over the floor.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import mujoco
import numpy as np

from locomotion.command import VelocityCommand
from locomotion.config import (
    CONTROL_DT_S,
    DEFAULT_PREFIX,
    FALL_MIN_BASE_HEIGHT_M,
    FALL_TILT_RAD,
    FRAME_SIZE_PX,
    HEAD_CAM,
    HEAD_CAM_HFOV_DEG,
    N_SUBSTEPS,
    ROOT_BODY,
    SETTLE_S,
    set_near_plane,
    vertical_fov_deg,
)
from locomotion.controller import VelocityController
from locomotion.robot import attach_robot, reset_standing, robot_geom_ids
from navsim.engine.render import CameraRenderer
from navsim.engine.trace import CollisionEvent, FallEvent
from scenes.episode import Episode

#: a pair back in contact within this time is the same collision (a trotting leg brushing a wall
#: touches and lifts off every stride; without it one scrape would count as dozens of collisions)
CONTACT_GAP_S = 0.1
UNKNOWN_CATEGORY = "unknown"
_ZERO_COMMAND = VelocityCommand()


def tilt_rad(quat_wxyz: np.ndarray) -> float:
    """Angle between the body's up axis and the world's +z."""
    w, x, y, z = quat_wxyz
    up_z = 1.0 - 2.0 * (x * x + y * y)
    return math.acos(max(-1.0, min(1.0, up_z)))


def yaw_rad(quat_wxyz: np.ndarray) -> float:
    w, x, y, z = quat_wxyz
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class StartPoseError(RuntimeError):
    """The episode cannot start: the robot does not stand at its start pose (an episode defect, not a
    navigator failure, so it is recorded as the episode's error)."""


class World:
    """The compiled scene + robot for one episode; settles on construction (not counted)."""

    control_dt_s = CONTROL_DT_S

    def __init__(
        self,
        scene,
        episode: Episode,
        settle_s: float = SETTLE_S,
        frame_size_px: int = FRAME_SIZE_PX,
        hfov_deg: float = HEAD_CAM_HFOV_DEG,
    ):
        start = np.asarray(episode.start_position, dtype=np.float64)
        self.model = attach_robot(scene.make_spec(), start, episode.start_yaw_rad).compile()
        self.model.vis.quality.shadowsize = 0
        set_near_plane(self.model)
        self.data = mujoco.MjData(self.model)
        reset_standing(self.model, self.data)
        self.controller = VelocityController(self.model, self.data)
        self.floor_z_m = float(scene.floor_height_m)
        self._base = self.model.body(DEFAULT_PREFIX + ROOT_BODY).id
        self._camera = DEFAULT_PREFIX + HEAD_CAM
        self.model.camera(self._camera).fovy[0] = vertical_fov_deg(hfov_deg)
        offscreen = self.model.vis.global_  # MuJoCo's offscreen buffer is 640 x 480 unless made larger
        offscreen.offwidth = max(offscreen.offwidth, frame_size_px)
        offscreen.offheight = max(offscreen.offheight, frame_size_px)
        self._renderer = CameraRenderer(self.model, frame_size_px, frame_size_px, shared_by=scene)
        self._classify_geoms(scene)
        self._last_touch_s: dict[tuple[int, int], float] = {}
        self._force = np.zeros(6)
        self.contact_time_s = 0.0
        self.max_contact_force_n = 0.0
        self._physics_s = self._controller_s = self._render_s = 0.0
        self._posed_qpos = self.data.qpos.copy()
        try:
            self._settle(settle_s, scene.scene_id, episode, start)
        except BaseException:  # the render context goes back (it may be the scene's, kept for the next)
            self.close()
            raise

    def _settle(self, settle_s: float, scene_id: str, episode: Episode, start: np.ndarray) -> None:
        """Stand at the start pose for `settle_s` under the zero command, then start the counts afresh."""
        touched = set()
        for _ in range(int(round(settle_s / CONTROL_DT_S))):
            touched.update(self._geom_info[onset[1]][1] for onset in self._advance(_ZERO_COMMAND))
        fall = self.check_fall(0, 0.0)
        if fall is not None:
            raise StartPoseError(
                f"episode {episode.episode_id} in {scene_id}: the robot fell ({fall.reason}) while "
                f"settling at its start pose {start.round(2).tolist()}, yaw {episode.start_yaw_rad:.2f} rad, "
                f"touching {', '.join(sorted(touched)) or 'nothing'}: the start is too close to an obstacle"
            )
        self._last_touch_s.clear()
        self.contact_time_s = self.max_contact_force_n = 0.0
        self._physics_s = self._controller_s = 0.0

    def _classify_geoms(self, scene) -> None:
        m = self.model
        self._is_robot = np.zeros(m.ngeom, dtype=bool)
        self._is_robot[list(robot_geom_ids(m))] = True
        walkable = set(scene.walkable_geom_names)
        self._is_obstacle = np.zeros(m.ngeom, dtype=bool)
        self._geom_info: dict[int, tuple[str, str, str]] = {}
        for g in range(m.ngeom):
            if self._is_robot[g]:
                continue
            name = m.geom(g).name
            if name in walkable:
                continue
            self._is_obstacle[g] = True
            obj = scene.geom_object(name) if name else None
            self._geom_info[g] = (
                name or f"geom{g}",
                obj.name if obj is not None else (name or f"geom{g}"),
                obj.category if obj is not None else UNKNOWN_CATEGORY,
            )
        pairs = np.outer(self._is_robot, self._is_obstacle)
        self._robot_vs_obstacle: list[list[bool]] = (pairs | pairs.T).tolist()

    # ---- stepping -----------------------------------------------------------------------------

    def _advance(self, command: VelocityCommand) -> list[tuple[int, int, float, np.ndarray, int]]:
        """One control step: the controller, then N_SUBSTEPS physics steps with a contact scan after
        each; returns the collision onsets as (robot geom, scene geom, force N, position, substep)."""
        t0 = time.perf_counter()
        self.data.ctrl[self.controller.actuator_ids] = self.controller.act(self.data, command)
        t1 = time.perf_counter()
        self._controller_s += t1 - t0
        onsets = []
        for sub in range(N_SUBSTEPS):
            if sub == N_SUBSTEPS - 1:
                self._posed_qpos[:] = self.data.qpos  # mj_step poses the bodies, then moves qpos on
            mujoco.mj_step(self.model, self.data)
            onsets += [(*onset, sub) for onset in self._scan_contacts()]
        if not np.all(np.isfinite(self.data.qpos)):
            raise FloatingPointError("simulation became unstable (non-finite state)")
        self._physics_s += time.perf_counter() - t1
        return onsets

    def _scan_contacts(self) -> list[tuple[int, int, float, np.ndarray]]:
        """Robot-vs-obstacle contacts of the current physics step: accumulate contact time and the maximum
        normal force, return the onsets (pairs out of contact for more than CONTACT_GAP_S before). Runs
        after every substep and almost always finds only feet on the floor: the pairs are looked up in
        nested lists, a few microseconds where numpy indexing of a handful of contacts took tens."""
        d = self.data
        if d.ncon == 0:
            return []
        hits = self._robot_vs_obstacle
        geoms = d.contact.geom[: d.ncon].tolist()
        touching = [i for i, (a, b) in enumerate(geoms) if hits[a][b]]
        if not touching:
            return []
        now: dict[tuple[int, int], tuple[float, np.ndarray]] = {}
        for i in touching:
            a, b = geoms[i]
            pair = (a, b) if self._is_robot[a] else (b, a)
            mujoco.mj_contactForce(self.model, d, i, self._force)
            force = abs(float(self._force[0]))
            self.max_contact_force_n = max(self.max_contact_force_n, force)
            if force >= now.get(pair, (-1.0,))[0]:
                now[pair] = (force, d.contact.pos[i].copy())
        if now:
            self.contact_time_s += self.model.opt.timestep
        onsets = [
            (r, s, *now[(r, s)])
            for r, s in sorted(now)
            if d.time - self._last_touch_s.get((r, s), -math.inf) > CONTACT_GAP_S
        ]
        self._last_touch_s.update(dict.fromkeys(now, d.time))
        return onsets

    def control_step(self, command: VelocityCommand, step: int) -> list[CollisionEvent]:
        """Advance control step `step` (counted from 0 after settling); returns its collision onsets."""
        start_s = step * CONTROL_DT_S
        events = []
        for robot_geom, scene_geom, force, pos, sub in self._advance(command):
            name, obj, category = self._geom_info[scene_geom]
            events.append(
                CollisionEvent(
                    time_s=round(start_s + (sub + 1) * self.model.opt.timestep, 6),
                    step=step,
                    robot_body=self.model.body(self.model.geom_bodyid[robot_geom]).name,
                    scene_geom=name,
                    scene_object=obj,
                    category=category,
                    force_n=force,
                    position=(float(pos[0]), float(pos[1]), float(pos[2])),
                )
            )
        return events

    def run_command(
        self, command: VelocityCommand, steps: int, first_step: int
    ) -> Iterator[list[CollisionEvent]]:
        """Execute `command` for `steps` control steps from `first_step`, yielding each step's collision
        onsets as it is taken (the episode loop stops early on a fall)."""
        for step in range(first_step, first_step + steps):
            yield self.control_step(command, step)

    # ---- state ----------------------------------------------------------------------------------

    def base_position(self) -> np.ndarray:
        return self.data.xpos[self._base]

    def base_quat_wxyz(self) -> np.ndarray:
        return self.data.xquat[self._base]

    def base_yaw_rad(self) -> float:
        return yaw_rad(self.base_quat_wxyz())

    def check_fall(self, step: int, time_s: float) -> FallEvent | None:
        height = float(self.base_position()[2]) - self.floor_z_m
        tilt = tilt_rad(self.base_quat_wxyz())
        if tilt > FALL_TILT_RAD or height < FALL_MIN_BASE_HEIGHT_M:
            reason = "tilt" if tilt > FALL_TILT_RAD else "height"
            return FallEvent(time_s=time_s, step=step, reason=reason, base_height_m=height, tilt_rad=tilt)
        return None

    def place_base(self, xy: np.ndarray, yaw_rad: float) -> None:
        """Move the standing robot kinematically (no physics) to `xy` facing `yaw_rad`: for views along a
        path, such as calibration frames, and the kinematic embodiment's steps."""
        adr = self.controller.index.root_qpos_adr
        self.data.qpos[adr : adr + 2] = xy
        self.data.qpos[adr + 3 : adr + 7] = (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))
        self.pose(self.data.qpos.copy())

    def posed_qpos(self) -> np.ndarray:
        """The configuration the bodies are posed at, and so what a frame shows: after a physics step
        MuJoCo's qpos has moved one step past the poses it computed."""
        return self._posed_qpos.copy()

    def pose(self, qpos: np.ndarray) -> None:
        """Pose the bodies at a recorded configuration (no physics), to render a stored frame again."""
        self.data.qpos[:] = qpos
        self._posed_qpos[:] = qpos
        mujoco.mj_forward(self.model, self.data)

    def render(self) -> np.ndarray:
        t0 = time.perf_counter()
        frame = self._renderer.render(self.data, self._camera)
        self._render_s += time.perf_counter() - t0
        return frame

    def timings(self) -> dict[str, float]:
        return {"physics_s": self._physics_s, "controller_s": self._controller_s, "render_s": self._render_s}

    def close(self) -> None:
        self._renderer.close()
