"""Contact classification on the real robot: walking into a wall is a collision, standing is not."""

import numpy as np
import pytest

from locomotion.command import VelocityCommand
from locomotion.config import CONTROL_DT_S
from navsim.engine.world import FRAME_SIZE_PX, StartPoseError, World, tilt_rad, yaw_rad
from tests.navsim_fixtures import ROOM_HALF_M, episode, room_scene


def _walk(world, command, seconds):
    events = []
    for k in range(int(round(seconds / CONTROL_DT_S))):
        events += world.control_step(command, k)
    return events


def test_standing_on_the_floor_is_not_a_collision():
    world = World(room_scene(), episode((0.0, 0.0), 0.0, (2.0, 0.0)))
    try:
        events = _walk(world, VelocityCommand(), 2.0)
        assert events == [] and world.contact_time_s == 0.0 and world.max_contact_force_n == 0.0
        assert world.check_fall(100, 2.0) is None
        frame = world.render()
        assert (
            frame.shape == (FRAME_SIZE_PX, FRAME_SIZE_PX, 3) and frame.dtype == np.uint8 and frame.std() > 0
        )
    finally:
        world.close()


def test_walking_into_a_wall_records_wall_collisions_with_force():
    start_x = ROOM_HALF_M - 1.2
    world = World(room_scene(), episode((start_x, 0.0), 0.0, (0.0, 0.0)))
    try:
        events = _walk(world, VelocityCommand(vx_mps=0.5), 5.0)
        assert events, "walking 2.5 m towards a wall 1.2 m away must touch it"
        assert {e.category for e in events} == {"wall"}
        assert all(e.scene_object == "wall_0" and e.robot_body.startswith("go2/") for e in events)
        assert world.max_contact_force_n > 0.0 and world.contact_time_s > 0.0
        assert max(e.position[0] for e in events) >= ROOM_HALF_M - 0.05
    finally:
        world.close()


def test_pose_helpers():
    half = np.pi / 8
    assert yaw_rad(np.array([np.cos(half), 0, 0, np.sin(half)])) == pytest.approx(np.pi / 4)
    assert tilt_rad(np.array([np.cos(0.4), np.sin(0.4), 0, 0])) == pytest.approx(0.8)


def test_a_start_pose_the_robot_cannot_stand_at_is_an_episode_error_not_a_fall():
    import dataclasses

    from navsim.run.sources import DatasetSpec, load_episodes, load_scene

    dataset = DatasetSpec()
    ep = next(e for e in load_episodes(dataset) if e.episode_id == "190")
    scene = load_scene(dataset, ep.scene_id)
    fridge = next(o for o in scene.objects if o.category == "fridge")
    # the base 5 cm from the fridge's face, facing it: the head and legs start inside it
    start = np.array([fridge.centre[0] + fridge.half_size[0] + 0.05, fridge.centre[1], scene.floor_height_m])
    blocked = dataclasses.replace(ep, start_position=start, start_yaw_rad=np.pi)
    with pytest.raises(StartPoseError, match=r"episode 190 in apt_\d+: the robot fell .* while settling"):
        World(scene, blocked)
    kept = []  # the failed world gave its render context back: the scene's next worlds share one
    for _ in range(2):
        world = World(scene, ep, settle_s=0.0)
        kept.append(world._renderer._context)
        world.close()
    assert kept[0] is kept[1]
