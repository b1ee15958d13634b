"""Export box scenes as glTF binary (y up, as the glTF specification says), for other tools and
the rerun viewer."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from scenes.files import write_atomic
from scenes.frames import Z_UP_TO_Y_UP
from scenes.mjcf import object_rgb
from scenes.semantic import SemanticObject

if TYPE_CHECKING:
    import trimesh


def box_mesh(obj: SemanticObject) -> trimesh.Trimesh:
    """The object's box in the MuJoCo z-up frame, coloured."""
    import trimesh  # imported when a scene's file is first written: it takes a third of a second to load

    c, s = np.cos(obj.yaw_rad), np.sin(obj.yaw_rad)
    tf = np.eye(4)
    tf[:2, :2] = [[c, -s], [s, c]]
    tf[:3, 3] = obj.centre
    mesh = trimesh.creation.box(extents=2.0 * np.array(obj.half_size), transform=tf)
    rgba = np.array([*(int(round(255 * v)) for v in object_rgb(obj)), 255], dtype=np.uint8)
    mesh.visual.face_colors = np.tile(rgba, (len(mesh.faces), 1))
    return mesh


def export_boxes_glb(objects: Sequence[SemanticObject], path: Path) -> Path:
    import trimesh

    scene = trimesh.Scene()
    for obj in objects:
        mesh = box_mesh(obj)
        mesh.apply_transform(Z_UP_TO_Y_UP)
        scene.add_geometry(mesh, node_name=obj.name, geom_name=obj.name)
    return write_atomic(path, scene.export(file_type="glb"))
