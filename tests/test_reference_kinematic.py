"""Kinematic execution of NaVILA actions and the bump-free expert used for the reference VLA's data."""

import math

import mujoco
import numpy as np

from scenes.builtin import EPISODES_PER_SCENE, builtin_scene, split_episodes
from scenes.navgrid import NavGrid
from vla_bridge.actions import STOP, ActionKind, forward, parse_action, turn
from vla_bridge.history import FRAME_PERIOD_S
from vla_bridge.oracle import OracleNavigator
from vla_bridge.reference.camera import CameraMount, HeadCamera
from vla_bridge.reference.demos import run_oracle, safe_expert
from vla_bridge.reference.kinematic import Pose2D, body_grid, execute


def _room(width_m: float = 4.0) -> NavGrid:
    """A square room, walls all round, a free interior."""
    n = int(width_m / 0.05) + 1
    floor = np.ones((n, n), bool)
    obstacle = np.zeros((n, n), bool)
    obstacle[[0, -1], :] = obstacle[:, [0, -1]] = True
    return body_grid(NavGrid.from_masks(floor, obstacle, np.zeros(2), 0.05))


def test_forward_moves_its_amount_with_a_frame_every_half_second():
    result = execute(_room(), Pose2D(np.array([1.0, 2.0]), 0.0), forward(75))
    assert len(result.poses) == 3 and not result.collided
    np.testing.assert_allclose(result.poses[-1].xy, [1.75, 2.0])
    assert result.elapsed_s == 3 * FRAME_PERIOD_S


def test_turns_rotate_in_place():
    result = execute(_room(), Pose2D(np.array([2.0, 2.0]), 0.0), turn(45, left=True))
    assert len(result.poses) == 3
    assert math.isclose(result.poses[-1].yaw_rad, math.pi / 4)
    np.testing.assert_allclose(result.poses[-1].xy, [2.0, 2.0])


def test_a_step_into_a_wall_is_not_taken():
    result = execute(_room(), Pose2D(np.array([3.5, 2.0]), 0.0), forward(75))
    assert result.collided
    assert all(p.xy[0] < 3.85 for p in result.poses)


def test_stop_and_unparsed_text():
    assert execute(_room(), Pose2D(np.zeros(2) + 2, 0.0), STOP).stopped
    garbage = execute(_room(), Pose2D(np.zeros(2) + 2, 0.0), parse_action("banana"))
    assert not garbage.stopped and len(garbage.poses) == 1  # the legged benchmark's 0.5 s forward


def test_safe_expert_shortens_a_blocked_step():
    grid = _room()
    pose = Pose2D(np.array([3.4, 2.0]), 0.0)
    action = safe_expert(forward(75), grid, pose, geodesic=None)
    assert action.kind is ActionKind.FORWARD and action.amount == 25


def test_oracle_demonstrations_reach_the_goal_without_bumping():
    scene = builtin_scene("apt_0000000", None)
    episodes = split_episodes("train", [0], 0, EPISODES_PER_SCENE)
    grid = body_grid(scene.grid)
    records = []
    for episode in episodes:
        geodesic = scene.grid.geodesic_field(np.asarray(episode.goal.position)[:2])
        records.append(
            run_oracle(episode, lambda pose: np.zeros((4, 4, 3), np.uint8), grid, geodesic, OracleNavigator())
        )
    assert sum(r.success for r in records) >= 9
    assert sum(r.collisions for r in records) == 0
    assert all(r.labels[-1] == STOP.to_text() for r in records if r.success)
    assert all(len(r.frames) >= r.query_frame_counts[-1] for r in records)


def test_the_head_camera_sees_a_wall_a_few_centimetres_ahead():
    # MuJoCo's default near plane is 1% of the extent (here 0.2 m): the camera used to see through the wall
    spec = mujoco.MjSpec()
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[10, 10, 0.1], rgba=[0.5, 0.5, 0.5, 1])
    wall = spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.05, 10, 2], rgba=[1, 0, 0, 1])
    wall.pos = [1.0, 0.0, 2.0]
    camera = HeadCamera(spec, 0.0, 32)
    assert camera.model.stat.extent > 10.0
    camera_x = 1.0 - 0.05 - 0.04  # 4 cm in front of the wall's face
    frame = camera.render(Pose2D(np.array([camera_x - CameraMount().forward_m, 0.0]), 0.0))
    camera.close()
    red, green, blue = frame[16, 16].astype(int)
    assert red > 100 and green < 30 and blue < 30  # the wall; through it the frame was near black
