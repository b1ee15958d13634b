"""The `Scene` the evaluation engine builds a world from, and its construction from an apartment."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import mujoco
import numpy as np

from scenes.apartment import WALL_THICKNESS_CM, Apartment
from scenes.catalogue import ROOM_TYPE_BY_NAME
from scenes.glb import export_boxes_glb
from scenes.mjcf import add_box_objects, new_scene_spec
from scenes.navgrid import GRID_RESOLUTION_M, NavGrid, rasterize_boxes
from scenes.semantic import SemanticObject

GRID_MARGIN_M = 0.3


@dataclass(frozen=True)
class RoomRegion:
    """A named axis-aligned region of the floor (the apartment's rooms, inside their walls)."""

    name: str
    rect_m: tuple[float, float, float, float]  # x0, y0, x1, y1

    def contains(self, xy) -> bool:
        x0, y0, x1, y1 = self.rect_m
        return bool(x0 <= xy[0] <= x1 and y0 <= xy[1] <= y1)


@dataclass(frozen=True, eq=False)
class Scene:
    scene_id: str
    floor_height_m: float
    bounds_xy: np.ndarray  # (2, 2): [[xmin, ymin], [xmax, ymax]]
    grid: NavGrid
    objects: list[SemanticObject]  # furniture / landmarks
    walkable_geom_names: frozenset[str]  # contact with these is standing, not a collision
    glb_path: Path | None
    spec_factory: Callable[[], mujoco.MjSpec] = field(repr=False)
    structure: tuple[SemanticObject, ...] = ()  # walls and floors
    rooms: tuple[RoomRegion, ...] = ()

    def make_spec(self) -> mujoco.MjSpec:
        """A fresh spec of the scene alone (no robot); the floor's top is at `floor_height_m`."""
        return self.spec_factory()

    @cached_property
    def _by_geom(self) -> dict[str, SemanticObject]:
        return {o.name: o for o in (*self.objects, *self.structure)}

    def geom_object(self, name: str) -> SemanticObject | None:
        """The scene object a geom belongs to (walls are objects of category "wall")."""
        return self._by_geom.get(name)

    def room_at(self, xy) -> str | None:
        for room in self.rooms:
            if room.contains(xy):
                return room.name
        return None


def grid_from_objects(
    floors: Sequence[SemanticObject], obstacles: Sequence[SemanticObject], bounds_xy: np.ndarray
) -> NavGrid:
    res = GRID_RESOLUTION_M
    lo = np.asarray(bounds_xy[0], dtype=float) - GRID_MARGIN_M
    hi = np.asarray(bounds_xy[1], dtype=float) + GRID_MARGIN_M
    shape = (int(np.ceil((hi[1] - lo[1]) / res)) + 1, int(np.ceil((hi[0] - lo[0]) / res)) + 1)
    floor = rasterize_boxes(shape, lo, res, [o.footprint_corners() for o in floors])
    obstacle = rasterize_boxes(shape, lo, res, [o.footprint_corners() for o in obstacles if o.solid])
    return NavGrid.from_masks(floor, obstacle, lo, res)


def apartment_scene(apt: Apartment, cache_dir: Path | None) -> Scene:
    """A scene built straight from the apartment's boxes: exact, fast collision. The glb and the
    semantic JSON are written to `cache_dir/<scene_id>/` when a cache dir is given."""
    bounds = apt.bounds_xy
    structure = (*apt.floors, *apt.walls)
    everything = (*apt.floors, *apt.walls, *apt.objects)
    checker_rooms = tuple(r.name for r in apt.rooms if ROOM_TYPE_BY_NAME[r.name].floor_checker)
    light_xy = [r.rect_m.reshape(2, 2).mean(axis=0) for r in apt.rooms]

    def make_spec() -> mujoco.MjSpec:
        spec = new_scene_spec(apt.scene_id, bounds, light_xy)
        add_box_objects(spec, everything, checker_rooms)
        return spec

    glb_path = None
    if cache_dir is not None:
        folder = Path(cache_dir) / apt.scene_id
        glb_path = folder / f"{apt.scene_id}.glb"
        semantic_path = folder / f"{apt.scene_id}.semantic.json"
        text = apt.semantic_json()
        if not glb_path.exists() or not semantic_path.exists() or semantic_path.read_text() != text:
            export_boxes_glb(everything, glb_path)
            folder.mkdir(parents=True, exist_ok=True)
            semantic_path.write_text(text)
    t = WALL_THICKNESS_CM / 200.0
    rooms = tuple(
        RoomRegion(r.name, (r.rect_m[0] + t, r.rect_m[1] + t, r.rect_m[2] - t, r.rect_m[3] - t))
        for r in apt.rooms
    )
    return Scene(
        scene_id=apt.scene_id,
        floor_height_m=0.0,
        bounds_xy=bounds,
        grid=grid_from_objects(apt.floors, (*apt.walls, *apt.objects), bounds),
        objects=list(apt.objects),
        walkable_geom_names=frozenset(f.name for f in apt.floors),
        glb_path=glb_path,
        spec_factory=make_spec,
        structure=structure,
        rooms=rooms,
    )
