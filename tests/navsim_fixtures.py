"""Small worlds for the navsim tests: a walled room built from the scenes package's own pieces."""

from __future__ import annotations

import numpy as np

from scenes.episode import Episode, Goal
from scenes.mjcf import add_box_objects, new_scene_spec
from scenes.scene import Scene, grid_from_objects
from scenes.semantic import SemanticObject

ROOM_HALF_M = 3.0  # a 6 m x 6 m room centred on the origin
WALL_HALF_THICKNESS_M = 0.06


def room_scene(scene_id: str = "test_room") -> Scene:
    """Floor and four walls (category "wall"); walls are at x, y = +-ROOM_HALF_M."""
    floor = SemanticObject(
        "floor_0", "floor", "", "living room", (0.0, 0.0, -0.05), (ROOM_HALF_M, ROOM_HALF_M, 0.05)
    )
    h, t = ROOM_HALF_M, WALL_HALF_THICKNESS_M
    walls = tuple(
        SemanticObject(f"wall_{i}", "wall", "", "living room", centre, half)
        for i, (centre, half) in enumerate(
            [
                ((h + t, 0.0, 1.0), (t, h, 1.0)),
                ((-h - t, 0.0, 1.0), (t, h, 1.0)),
                ((0.0, h + t, 1.0), (h, t, 1.0)),
                ((0.0, -h - t, 1.0), (h, t, 1.0)),
            ]
        )
    )
    bounds = np.array([[-h, -h], [h, h]])

    def make_spec():
        spec = new_scene_spec(scene_id, bounds, [np.zeros(2)])
        add_box_objects(spec, (floor, *walls))
        return spec

    return Scene(
        scene_id=scene_id,
        floor_height_m=0.0,
        bounds_xy=bounds,
        grid=grid_from_objects((floor,), walls, bounds),
        objects=[],
        walkable_geom_names=frozenset({floor.name}),
        glb_path=None,
        spec_factory=make_spec,
        structure=(floor, *walls),
    )


def episode(start_xy, yaw_rad, goal_xy, episode_id="ep1", scene_id="test_room") -> Episode:
    start = np.array([*start_xy, 0.0])
    goal = np.array([*goal_xy, 0.0])
    return Episode(
        episode_id=episode_id,
        scene_id=scene_id,
        start_position=start,
        start_yaw_rad=yaw_rad,
        goals=(Goal(goal),),
        reference_path=np.stack([start, goal]),
        instruction="walk to the far wall",
        geodesic_distance_m=float(np.linalg.norm(goal - start)),
    )
