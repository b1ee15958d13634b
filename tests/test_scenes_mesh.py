"""Mesh scenes: y-up glTF to MuJoCo, collision geometry close to the surface, doorways, cache, up axes,
the floor check and unreadable files."""

import gzip
import json

import mujoco
import numpy as np
import pytest
import trimesh

from scenes import mesh_scene
from scenes.apartment import generate_apartment
from scenes.dataset import load_dataset
from scenes.episodes_gen import goal_point
from scenes.errors import InputError
from scenes.frames import zup_to_yup
from scenes.glb import box_mesh, export_boxes_glb
from scenes.mesh_scene import load_mesh_scene
from scenes.scene import apartment_scene
from tests.room_fixtures import two_rooms
from tests.userdata_fixtures import box, room_mesh, write_room


@pytest.fixture(scope="module")
def apartment_glb(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene_root")
    apt = generate_apartment(3)
    scene = apartment_scene(apt, root / "apts")
    return root, apt, scene


@pytest.fixture(scope="module")
def mesh_of_apartment(apartment_glb, tmp_path_factory):
    root, apt, scene = apartment_glb
    cache = tmp_path_factory.mktemp("cache")
    return load_mesh_scene(scene.glb_path, cache_dir=cache), cache


def test_habitat_episode_lands_in_the_right_place_of_a_y_up_gltf_scene(apartment_glb, tmp_path, monkeypatch):
    root, apt, boxes_scene = apartment_glb
    monkeypatch.setenv("LEGNAV_CACHE", str(tmp_path / "cache"))
    start_room, goal_room = apt.rooms[0].name, apt.rooms[-1].name
    grid = boxes_scene.grid
    start = next(
        grid.cell_centre(*c)
        for c in np.argwhere(grid.free)
        if boxes_scene.room_at(grid.cell_centre(*c)) == start_room
    )
    target = next(o for o in apt.objects if o.room == goal_room and o.solid)
    goal = goal_point(boxes_scene, target)
    rel = boxes_scene.glb_path.relative_to(root).as_posix()
    to_h = lambda xy: zup_to_yup([xy[0], xy[1], 0.0]).tolist()  # noqa: E731
    record = {
        "episode_id": 1,
        "scene_id": rel,
        "start_position": to_h(start),
        "start_rotation": [0.0, 0.0, 0.0, 1.0],
        "info": {"geodesic_distance": 1.0},
        "goals": [{"position": to_h(goal), "radius": 3.0}],
        "instruction": {"instruction_text": "go"},
        "reference_path": [to_h(start), to_h(goal)],
    }
    assert record["start_position"][1] == 0.0  # y is up in the file
    path = tmp_path / "val.json.gz"
    path.write_bytes(gzip.compress(json.dumps({"episodes": [record]}).encode()))
    ds = load_dataset(path, scene_root=root, convention="habitat")
    (ep,) = ds.episodes
    scene = ds.scene(ep.scene_id)
    assert ep.start_position[2] == pytest.approx(scene.floor_height_m, abs=0.02)
    assert scene.grid.is_free(ep.start_position)
    assert apt.room_at(ep.start_position[:2]).name == start_room
    assert apt.room_at(ep.goal.position[:2]).name == goal_room
    # the goal is as far along the floor as in the exact box scene (voxels cost at most a cell or two)
    exact = boxes_scene.grid.geodesic_field(goal).distance_m(start)
    assert scene.grid.geodesic_field(ep.goal.position).distance_m(ep.start_position) == pytest.approx(
        exact, rel=0.05
    )


def test_floor_and_bounds_come_from_the_mesh(apartment_glb, mesh_of_apartment):
    _, apt, boxes_scene = apartment_glb
    scene, _ = mesh_of_apartment
    assert scene.floor_height_m == pytest.approx(0.0, abs=0.01)
    assert scene.bounds_xy == pytest.approx(boxes_scene.bounds_xy, abs=1e-3)


def _box_distance(points, boxes):
    """Distance from each point to the nearest axis-aligned box [min xyz, max xyz]."""
    lo, hi = boxes[None, :, :3], boxes[None, :, 3:]
    d = np.maximum(np.maximum(lo - points[:, None, :], points[:, None, :] - hi), 0.0)
    return np.linalg.norm(d, axis=2).min(axis=1)


def test_collision_boxes_follow_the_surface_within_5cm_from_floor_to_1m(apartment_glb, mesh_of_apartment):
    _, apt, _ = apartment_glb
    scene, _ = mesh_of_apartment
    boxes = np.array(
        [np.r_[np.array(o.centre) - o.half_size, np.array(o.centre) + o.half_size] for o in scene.structure]
    )
    boxes = boxes[[o.category != "floor" for o in scene.structure]]
    solid = [o for o in (*apt.walls, *apt.objects) if o.solid]
    surface = trimesh.util.concatenate([box_mesh(o) for o in solid])
    pts, _ = trimesh.sample.sample_surface(surface, 6000, seed=1)
    pts = pts[(pts[:, 2] > 0.05) & (pts[:, 2] < 1.0)]
    assert len(pts) > 1000
    assert _box_distance(pts, boxes).max() <= 0.05  # every surface point is covered
    # and no box floats in free space: each one's centre is within 5 cm of a solid of the scene
    aabbs = np.array(
        [np.r_[surface_part.bounds[0], surface_part.bounds[1]] for surface_part in map(box_mesh, solid)]
    )
    centres = (boxes[:, :3] + boxes[:, 3:]) / 2
    assert _box_distance(centres, aabbs).max() <= 0.05


@pytest.mark.parametrize("width_m, passable", [(0.80, True), (0.40, False)])
def test_doorway_in_a_mesh_scene(tmp_path, width_m, passable):
    glb = export_boxes_glb(two_rooms(width_m), tmp_path / "rooms.glb")
    scene = load_mesh_scene(glb, cache_dir=tmp_path / "cache")
    a, b = np.array([2.0, 3.0]), np.array([6.0, 3.0])
    assert scene.grid.is_free(a) and scene.grid.is_free(b)
    assert (scene.grid.component_of(a) == scene.grid.component_of(b)) is passable


def test_mesh_scene_compiles_and_a_box_rests_on_its_floor(tmp_path):
    scene = load_mesh_scene(export_boxes_glb(two_rooms(1.0), tmp_path / "r.glb"))
    spec = scene.make_spec()
    body = spec.worldbody.add_body(name="probe", pos=[2.0, 3.0, 0.4])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1], mass=1.0)
    model = spec.compile()
    data = mujoco.MjData(model)
    for _ in range(int(1.5 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert data.body("probe").xpos[2] == pytest.approx(scene.floor_height_m + 0.1, abs=0.01)
    visual = [model.geom(i) for i in range(model.ngeom) if model.geom(i).name.startswith("visual_")]
    assert visual and all(g.contype == 0 and g.conaffinity == 0 for g in visual)


def test_second_load_comes_from_the_cache_and_new_bytes_miss_it(
    apartment_glb, mesh_of_apartment, monkeypatch, tmp_path
):
    _, _, boxes_scene = apartment_glb
    first, cache = mesh_of_apartment

    def fail(*a, **k):
        raise AssertionError("converted again")

    with monkeypatch.context() as m:
        m.setattr(mesh_scene, "convert_mesh", fail)
        again = load_mesh_scene(boxes_scene.glb_path, cache_dir=cache)
    assert np.array_equal(again.grid.free, first.grid.free)
    changed = tmp_path / "changed.glb"
    export_boxes_glb(two_rooms(1.0), changed)
    key_a = mesh_scene.content_hash(boxes_scene.glb_path, {"up_axis": "y"})
    key_b = mesh_scene.content_hash(changed, {"up_axis": "y"})
    assert key_a != key_b


def test_up_axis_must_be_given_for_formats_without_one(tmp_path):
    path = write_room(tmp_path / "m.obj", "z")
    with pytest.raises(InputError, match="m.obj: .obj files do not say which axis is up") as err:
        load_mesh_scene(path)
    assert err.value.cli_message().endswith("pass --up-axis y or z")


@pytest.mark.parametrize("suffix", [".obj", ".ply"])
@pytest.mark.parametrize("file_axis", ["y", "z"])
def test_an_obj_or_ply_room_loads_with_its_up_axis_and_refuses_the_other(tmp_path, suffix, file_axis):
    path = write_room(tmp_path / f"room{suffix}", file_axis)
    scene = load_mesh_scene(path, up_axis=file_axis, cache_dir=tmp_path / "cache")
    assert scene.floor_height_m == pytest.approx(0.0, abs=1e-6)
    assert scene.grid.is_free(np.array([-1.5, -1.5])) and not scene.grid.is_free(np.array([0.5, 0.3]))
    wrong = "z" if file_axis == "y" else "y"
    floor = (
        r"room\S*: no floor found with up axis '.': the largest upward surface, at z = 3.00 m, .* below it"
    )
    with pytest.raises(InputError, match=floor) as err:
        load_mesh_scene(path, up_axis=wrong, cache_dir=tmp_path / "cache")
    assert err.value.cli_message().endswith(f"pass --up-axis {file_axis}")


def test_a_wall_larger_than_the_floor_is_refused_with_the_numbers(tmp_path):
    """A floor 2 m x 2 m beside a 10 m x 3 m wall: nothing lies below the floor, but it cannot be one."""
    mesh = trimesh.util.concatenate([box([0, 0, -0.1], [2, 2, 0]), box([-4, -0.1, 0], [6, 0, 3])])
    mesh.export(tmp_path / "odd.obj")
    with pytest.raises(InputError, match=r"is 4.0 m\^2, but a vertical surface is 30.2 m\^2"):
        load_mesh_scene(tmp_path / "odd.obj", up_axis="z")


def _corrupt(kind: str, path):
    good = trimesh.Scene(room_mesh()).export(file_type="glb")
    data = {"empty": b"", "truncated": good[: len(good) // 2], "random": np.random.default_rng(0).bytes(2000)}
    path.write_bytes(data[kind])
    return path


@pytest.mark.parametrize("kind", ["empty", "truncated", "random"])
def test_an_unreadable_glb_is_an_error_naming_the_file(tmp_path, kind):
    path = _corrupt(kind, tmp_path / f"{kind}.glb")
    with pytest.raises(InputError, match=f"{kind}.glb: (empty file|cannot read as a .glb mesh)"):
        load_mesh_scene(path, cache_dir=tmp_path / "cache")


def test_a_mesh_without_triangles_or_a_file_is_an_error_naming_it(tmp_path):
    (tmp_path / "none.obj").write_text("# no faces\nv 0 0 0\n")
    with pytest.raises(InputError, match="none.obj: no triangles"):
        load_mesh_scene(tmp_path / "none.obj", up_axis="z")
    (tmp_path / "bad.gltf").write_text("{not json")
    with pytest.raises(InputError, match="bad.gltf: cannot read as a .gltf mesh"):
        load_mesh_scene(tmp_path / "bad.gltf")
    with pytest.raises(InputError, match="missing.glb: no such mesh file"):
        load_mesh_scene(tmp_path / "missing.glb")


def test_a_textured_mesh_renders_with_its_texture(tmp_path):
    """A floor quad textured red on its -x half and blue on its +x half, seen from above."""
    from PIL import Image

    pixels = np.zeros((64, 64, 3), np.uint8)
    pixels[:, :32] = (255, 0, 0)
    pixels[:, 32:] = (0, 0, 255)
    # glTF is y-up: the floor lies in x-z; u runs with x
    vertices = np.array([[-2.0, 0.0, -2.0], [2.0, 0.0, -2.0], [2.0, 0.0, 2.0], [-2.0, 0.0, 2.0]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 2, 1], [0, 3, 2]])  # normals up (+y)
    floor = trimesh.Trimesh(
        vertices,
        faces,
        visual=trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(pixels)),
        process=False,
    )
    glb = tmp_path / "textured.glb"
    trimesh.Scene(floor).export(glb)
    scene = load_mesh_scene(glb, cache_dir=tmp_path / "cache")
    spec = scene.make_spec()
    spec.worldbody.add_camera(name="above", pos=[0.0, 0.0, scene.floor_height_m + 2.0], fovy=60.0)
    model = spec.compile()
    assert model.ntex >= 1 and model.nmat >= 1
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, 64, 64) as renderer:
        renderer.update_scene(data, camera="above")
        image = renderer.render().astype(float)
    left, right = image[:, :24].mean(axis=(0, 1)), image[:, 40:].mean(axis=(0, 1))
    assert left[0] > 2 * left[2] + 20, left  # red where u < 0.5 (world -x, the image's left)
    assert right[2] > 2 * right[0] + 20, right  # blue where u > 0.5


def test_a_floor_covering_little_of_the_footprint_is_a_warning_with_both_areas(caplog, tmp_path):
    stats = mesh_scene.FloorStats(
        floor_z_m=0.0, floor_area_m2=4.0, footprint_m2=100.0, below_fraction=0.0, largest_wall_m2=3.0
    )
    mesh_scene.check_floor(stats, mesh_scene.MeshSource(tmp_path / "scan.glb", "y"))
    assert "scan.glb" in caplog.text and "4.0 m^2 of a 100.0 m^2 footprint (4%)" in caplog.text
    assert "try up axis 'z'" in caplog.text


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_gltf_rooms_need_no_up_axis(tmp_path, suffix):
    scene = load_mesh_scene(write_room(tmp_path / f"room{suffix}", "y"), cache_dir=tmp_path / "cache")
    assert scene.floor_height_m == pytest.approx(0.0, abs=1e-6)
