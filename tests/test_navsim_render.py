"""The shared-context renderer draws what mujoco.Renderer draws, in any thread, world after world."""

import threading

import mujoco
import numpy as np
import pytest

import navsim  # noqa: F401  (headless GL before mujoco loads)
from locomotion.config import DEFAULT_PREFIX, HEAD_CAM
from navsim.engine.render import CameraRenderer
from navsim.engine.world import World
from navsim.run.sources import DatasetSpec, load_episodes, load_scene

CAMERA = DEFAULT_PREFIX + HEAD_CAM


def _world(index: int = 0) -> World:
    dataset = DatasetSpec()
    episode = load_episodes(dataset)[index]
    return World(load_scene(dataset, episode.scene_id), episode, settle_s=0.1, frame_size_px=48)


def _reference_frame(world: World) -> np.ndarray:
    with mujoco.Renderer(world.model, 48, 48) as renderer:
        renderer.update_scene(world.data, camera=CAMERA)
        return renderer.render().copy()


def test_frames_are_those_of_mujocos_renderer_world_after_world():
    for index in (0, 1):
        world = _world(index)
        try:
            frame = world.render()
            assert frame.shape == (48, 48, 3) and frame.dtype == np.uint8 and frame.std() > 0
            assert np.array_equal(frame, _reference_frame(world))
            assert np.array_equal(world.render(), frame), "mujoco.Renderer's own context left ours usable"
        finally:
            world.close()


def test_each_thread_renders_in_its_own_context():
    world = _world()
    try:
        expected = world.render()
        frames = []
        thread = threading.Thread(target=lambda: frames.append(_thread_frame(world)))
        thread.start()
        thread.join()
        assert np.array_equal(frames[0], expected)
    finally:
        world.close()


def _thread_frame(world: World) -> np.ndarray:
    renderer = CameraRenderer(world.model, 48, 48)
    try:
        return renderer.render(world.data, CAMERA)
    finally:
        renderer.close()


def test_a_frame_larger_than_the_offscreen_buffer_is_refused():
    world = _world()
    try:
        with pytest.raises(ValueError, match="offscreen buffer"):
            CameraRenderer(world.model, 48, world.model.vis.global_.offwidth + 1)
    finally:
        world.close()


def _scene_episodes() -> tuple[object, list]:
    """A scene of the built-in split and two of its episodes, and an episode of another scene."""
    dataset = DatasetSpec()
    episodes = load_episodes(dataset)
    first = episodes[0]
    same = [e for e in episodes if e.scene_id == first.scene_id][:2]
    other = next(e for e in episodes if e.scene_id != first.scene_id)
    return dataset, [*same, other]


def test_the_next_world_of_a_scene_draws_with_its_kept_drawing_what_mujocos_renderer_draws():
    dataset, (first, second, _) = _scene_episodes()
    scene = load_scene(dataset, first.scene_id)
    world = World(scene, first, settle_s=0.1, frame_size_px=48)
    kept = (world._renderer._context, world._renderer._scene)
    world.close()
    world = World(scene, second, settle_s=0.1, frame_size_px=48)
    try:
        drawing = (world._renderer._context, world._renderer._scene)
        assert all(a is b for a, b in zip(drawing, kept, strict=True)), "the scene's drawing was made again"
        assert np.array_equal(world.render(), _reference_frame(world))
    finally:
        world.close()


def test_a_context_in_use_outlives_worlds_of_other_scenes():
    dataset, (first, second, other) = _scene_episodes()
    scene = load_scene(dataset, first.scene_id)
    alive = World(scene, first, settle_s=0.1, frame_size_px=48)
    try:
        expected = alive.render()
        for episode in (other, second):  # another scene's world, then one sharing alive's context
            world = World(load_scene(dataset, episode.scene_id), episode, settle_s=0.1, frame_size_px=48)
            try:
                assert np.array_equal(world.render(), _reference_frame(world))
            finally:
                world.close()
        assert np.array_equal(alive.render(), expected)
    finally:
        alive.close()
