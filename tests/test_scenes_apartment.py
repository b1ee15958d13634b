"""Procedural apartments: determinism, content, and a MuJoCo world one can stand in."""

import hashlib

import mujoco
import numpy as np
import pytest
import trimesh

from scenes.apartment import MAX_ROOMS, MIN_ROOMS, generate_apartment
from scenes.catalogue import CATEGORIES, ROOM_TYPES
from scenes.frames import yup_to_zup
from scenes.scene import apartment_scene

SEEDS = (0, 3, 7, 12)


def test_same_seed_gives_the_same_semantic_json_bytes():
    a = generate_apartment(5).semantic_json().encode()
    b = generate_apartment(5).semantic_json().encode()
    assert hashlib.sha256(a).hexdigest() == hashlib.sha256(b).hexdigest()
    assert generate_apartment(6).semantic_json() != generate_apartment(5).semantic_json()


@pytest.mark.parametrize("seed", SEEDS)
def test_apartment_has_distinct_rooms_doorways_and_furniture(seed):
    apt = generate_apartment(seed)
    names = [r.name for r in apt.rooms]
    assert MIN_ROOMS <= len(names) <= MAX_ROOMS
    assert len(set(names)) == len(names)
    assert set(names) <= {t.name for t in ROOM_TYPES}
    assert apt.doors and all(d.width_m >= 0.9 for d in apt.doors)
    assert all(min(w.half_size[:2]) * 2 >= 0.1 for w in apt.walls)  # walls have thickness
    for obj in apt.objects:
        assert obj.room in names and obj.colour and obj.category
        assert apt.room_at(np.array(obj.centre[:2])).name == obj.room


def test_catalogue_is_rich_enough_to_tell_rooms_apart():
    assert len({c.name for c in CATEGORIES}) >= 15
    assert len({t.floor_rgb for t in ROOM_TYPES}) == len(ROOM_TYPES)
    used = {o.category for s in range(10) for o in generate_apartment(s).objects}
    assert len(used) >= 15


@pytest.mark.parametrize("seed", SEEDS)
def test_every_room_is_reachable_on_the_grid(seed):
    apt = generate_apartment(seed)
    scene = apartment_scene(apt, None)
    grid = scene.grid
    comps = set()
    for room in scene.rooms:
        x0, y0, x1, y1 = room.rect_m
        iy0, ix0 = grid.cell_of(np.array([x0, y0]))
        iy1, ix1 = grid.cell_of(np.array([x1, y1]))
        labels = grid.components[iy0 : iy1 + 1, ix0 : ix1 + 1]
        values, counts = np.unique(labels[labels > 0], return_counts=True)
        comps.add(int(values[np.argmax(counts)]))
    assert len(comps) == 1


def test_box_dropped_on_the_floor_comes_to_rest_on_it():
    scene = apartment_scene(generate_apartment(3), None)
    spec = scene.make_spec()
    grid = scene.grid
    free = np.argwhere(grid.free)
    drop_xy = grid.cell_centre(*free[len(free) // 2])
    body = spec.worldbody.add_body(name="probe", pos=[drop_xy[0], drop_xy[1], 0.5])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1], mass=1.0, name="probe_geom")
    model = spec.compile()
    data = mujoco.MjData(model)
    for _ in range(int(2.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    z = data.body("probe").xpos[2]
    assert z == pytest.approx(scene.floor_height_m + 0.1, abs=0.01)
    assert np.linalg.norm(data.body("probe").cvel) < 1e-2
    touched = {model.geom(data.contact[i].geom[k]).name for i in range(data.ncon) for k in (0, 1)}
    assert touched - {"probe_geom"} <= scene.walkable_geom_names


def test_scene_geoms_map_to_semantic_objects():
    scene = apartment_scene(generate_apartment(4), None)
    model = scene.make_spec().compile()
    names = [model.geom(i).name for i in range(model.ngeom)]
    walls = [n for n in names if scene.geom_object(n) and scene.geom_object(n).category == "wall"]
    assert walls
    for obj in scene.objects:
        assert obj.name in names and scene.geom_object(obj.name) is obj
    rugs = [o for o in scene.objects if not o.solid]
    for rug in rugs:
        assert model.geom(rug.name).contype == 0 and model.geom(rug.name).conaffinity == 0
    assert model.vis.quality.shadowsize == 0


def test_glb_export_is_y_up_and_matches_the_boxes(tmp_path):
    apt = generate_apartment(2)
    scene = apartment_scene(apt, tmp_path)
    assert scene.glb_path.is_file()
    assert (tmp_path / apt.scene_id / f"{apt.scene_id}.semantic.json").read_text() == apt.semantic_json()
    loaded = trimesh.load(scene.glb_path, force="scene")
    bounds_zup = yup_to_zup(loaded.bounds)
    lo, hi = bounds_zup.min(axis=0), bounds_zup.max(axis=0)
    assert lo[:2] == pytest.approx(scene.bounds_xy[0], abs=1e-3)
    assert hi[:2] == pytest.approx(scene.bounds_xy[1], abs=1e-3)
    assert hi[2] == pytest.approx(apt.wall_height_m, abs=1e-3)
