"""Build MuJoCo specs of scenes: boxes from semantic objects, lights, a neutral sky.

Every scene spec has no robot and no ceiling; renderers here want no shadows (shadowsize 0).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import mujoco
import numpy as np

from scenes.catalogue import COLOURS, MATERIALS, ROOM_TYPE_BY_NAME, WALL_COLOUR
from scenes.semantic import SemanticObject

#: geom groups: solid geoms that also render, visual-only geoms, invisible collision proxies
GROUP_SOLID = 0
GROUP_VISUAL = 1
GROUP_COLLISION_ONLY = 3
FLOOR_TILE_M = 0.5
_SKY_RGB = ((0.82, 0.82, 0.84), (0.62, 0.62, 0.65))


def yaw_quat(yaw_rad: float) -> list[float]:
    """MuJoCo (w, x, y, z) quaternion of a rotation about +z."""
    return [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]


def object_rgb(obj: SemanticObject) -> tuple[float, float, float]:
    if obj.category == "floor":
        return ROOM_TYPE_BY_NAME[obj.room].floor_rgb if obj.room in ROOM_TYPE_BY_NAME else (0.6, 0.6, 0.6)
    if obj.category == "wall":
        return WALL_COLOUR
    return COLOURS.get(obj.colour, (0.6, 0.6, 0.6))


def new_scene_spec(
    model_name: str, bounds_xy: np.ndarray, light_xy: Iterable[np.ndarray] = ()
) -> mujoco.MjSpec:
    """An empty world with the scene's lighting: one soft directional light and a point light over
    each given position (at most 7, MuJoCo renders 8 lights)."""
    spec = mujoco.MjSpec()
    spec.modelname = model_name
    spec.visual.quality.shadowsize = 0
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.3, 0.3, 0.3]
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=list(_SKY_RGB[0]),
        rgb2=list(_SKY_RGB[1]),
        width=64,
        height=64,
    )
    centre = np.asarray(bounds_xy, dtype=float).mean(axis=0)
    spec.worldbody.add_light(
        name="sun",
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        pos=[float(centre[0]), float(centre[1]), 6.0],
        dir=[0.3, 0.2, -1.0],
        diffuse=[0.5, 0.5, 0.5],
        castshadow=False,
    )
    for k, xy in enumerate(list(light_xy)[:7]):
        spec.worldbody.add_light(
            name=f"lamp_{k}",
            pos=[float(xy[0]), float(xy[1]), 2.3],
            dir=[0.0, 0.0, -1.0],
            diffuse=[0.35, 0.35, 0.33],
            attenuation=[1.0, 0.05, 0.0],
            cutoff=80.0,
            castshadow=False,
        )
    return spec


def add_box_objects(spec: mujoco.MjSpec, objects: Sequence[SemanticObject], checker_floor_rooms=()) -> None:
    """One box geom per object, named as the object. Solid objects collide and render (group 0);
    the others only render (group 1, contype = conaffinity = 0)."""
    materials: dict[tuple, str] = {}
    for obj in objects:
        rgb = object_rgb(obj)
        checker = obj.category == "floor" and obj.room in checker_floor_rooms
        key = (rgb, obj.material, checker)
        if key not in materials:
            materials[key] = _add_material(spec, f"mat_{len(materials):03d}", rgb, obj.material, checker)
        geom = spec.worldbody.add_geom(
            name=obj.name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(obj.half_size),
            pos=list(obj.centre),
            quat=yaw_quat(obj.yaw_rad),
            material=materials[key],
            rgba=[*rgb, 1.0],
        )
        if obj.solid:
            geom.group = GROUP_SOLID
        else:
            geom.contype = 0
            geom.conaffinity = 0
            geom.group = GROUP_VISUAL


def _add_material(spec: mujoco.MjSpec, name: str, rgb, material: str, checker: bool) -> str:
    specular, shininess, reflectance = MATERIALS.get(material, (0.2, 0.2, 0.0))
    mat = spec.add_material(name=name, rgba=[*rgb, 1.0])
    mat.specular = specular
    mat.shininess = shininess
    mat.reflectance = reflectance
    if checker:
        tex = f"{name}_tiles"
        dark = [0.82 * c for c in rgb]
        spec.add_texture(
            name=tex,
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            rgb1=list(rgb),
            rgb2=dark,
            width=64,
            height=64,
        )
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex
        mat.texrepeat = [1.0 / FLOOR_TILE_M, 1.0 / FLOOR_TILE_M]
        mat.texuniform = True
    return name
