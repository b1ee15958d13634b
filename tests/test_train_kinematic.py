"""Kinematic execution of NaVILA actions and the bump-free expert used for the reference VLA's data."""

import math

import mujoco
import numpy as np

from navsim.train.camera import CameraMount, HeadCamera
from navsim.train.demos import run_oracle, safe_expert
from navsim.train.kinematic import Footprint, Pose2D, execute
from scenes.builtin import EPISODES_PER_SCENE, builtin_scene, split_episodes
from scenes.navgrid import NavGrid
from vla_bridge.actions import STOP, ActionKind, forward, parse_action, turn
from vla_bridge.history import FRAME_PERIOD_S
from vla_bridge.oracle import OracleNavigator


def _grid(width_m: float = 4.0) -> NavGrid:
    """A square room, walls all round (their cells' centres at 0 and `width_m`), a free interior."""
    n = int(width_m / 0.05) + 1
    floor = np.ones((n, n), bool)
    obstacle = np.zeros((n, n), bool)
    obstacle[[0, -1], :] = obstacle[:, [0, -1]] = True
    return NavGrid.from_masks(floor, obstacle, np.zeros(2), 0.05)


def _room(width_m: float = 4.0) -> Footprint:
    return Footprint(_grid(width_m))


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


def test_a_step_that_would_put_the_head_into_the_wall_faced_is_not_taken():
    room = _room()
    result = execute(room, Pose2D(np.array([3.3, 2.0]), 0.0), forward(50))
    # the second slice keeps the body's centre 0.2 m from the wall, but the head camera would be in it
    assert result.collided and len(result.poses) == 1
    assert room.head_xy(result.poses[0])[0] < 4.0 - room.head_clearance_m


def test_a_turn_that_would_sweep_the_head_into_a_wall_beside_is_not_taken():
    pose = Pose2D(np.array([2.0, 3.65]), math.pi / 4)  # the body's centre 0.35 m from the wall at y = 4
    assert execute(_room(), pose, turn(45, left=True)).collided
    assert not execute(_room(), pose, turn(45, left=False)).collided


def test_safe_expert_shortens_a_step_the_head_cannot_finish():
    action = safe_expert(forward(75), _room(), Pose2D(np.array([3.3, 2.0]), 0.0), geodesic=None)
    assert action.kind is ActionKind.FORWARD and action.amount == 25


def test_safe_expert_replaces_a_turn_the_head_cannot_make_by_one_it_can():
    grid = _grid()
    geodesic = grid.geodesic_field(np.array([1.0, 2.0]))
    pose = Pose2D(np.array([2.0, 3.65]), math.pi / 4)
    action = safe_expert(turn(45, left=True), _room(), pose, geodesic)
    assert action.kind is ActionKind.TURN_RIGHT
    assert not execute(_room(), pose, action).collided


def test_oracle_demonstrations_reach_the_goal_without_bumping():
    scene = builtin_scene("apt_0000000", None)
    episodes = split_episodes("train", [0], 0, EPISODES_PER_SCENE)
    footprint = Footprint(scene.grid)
    blank = lambda pose: np.zeros((4, 4, 3), np.uint8)  # noqa: E731
    records = []
    for episode in episodes:
        geodesic = scene.grid.geodesic_field(np.asarray(episode.goal.position)[:2])
        records.append(run_oracle(episode, blank, footprint, geodesic, OracleNavigator()))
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
