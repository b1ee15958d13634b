"""USD scenes: stages built here with pxr, read into the mesh pipeline; same room as glTF and as USD."""

import logging
import os
import subprocess
import sys
import warnings

import numpy as np
import pytest
from PIL import Image
from pxr import Gf, Sdf, Usd, UsdGeom, UsdShade, UsdUtils

from scenes.dataset import find_scene_file, load_dataset
from scenes.episode import Episode, Goal
from scenes.frames import zup_to_yup
from scenes.glb import export_boxes_glb
from scenes.mesh_scene import load_mesh_scene
from scenes.usd_diagnostics import prim_of
from scenes.usd_scene import UsdOptions, UsdSceneError, fan_triangles, load_usd_scene, read_stage
from scenes.vlnce import write_episodes
from tests.room_fixtures import two_rooms

CUBE_POINTS = [(x, y, z) for z in (0, 1) for y in (0, 1) for x in (0, 1)]
CUBE_QUADS = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]


def new_stage(path, up="Z", mpu=1.0) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, up)
    UsdGeom.SetStageMetersPerUnit(stage, mpu)
    return stage


def add_mesh(stage, prim_path, points, faces) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, prim_path)
    mesh.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    mesh.CreateFaceVertexCountsAttr([len(f) for f in faces])
    mesh.CreateFaceVertexIndicesAttr([int(i) for f in faces for i in f])
    return mesh


def add_floor(stage, prim_path="/World/floor", size=6.0):
    return add_mesh(
        stage, prim_path, [(0, 0, 0), (size, 0, 0), (size, size, 0), (0, size, 0)], [[0, 1, 2, 3]]
    )


def world_vertices(scene) -> np.ndarray:
    return np.vstack([g.vertices for g in scene.geometry.values()])


def has_vertex(scene, point, tol=1e-4) -> bool:
    return bool((np.linalg.norm(world_vertices(scene) - np.asarray(point), axis=1) < tol).any())


def test_nested_transforms_with_rotation_and_scale_place_known_vertices(tmp_path):
    path = tmp_path / "nested.usda"
    stage = new_stage(path)
    outer = UsdGeom.Xform.Define(stage, "/World")
    outer.AddTranslateOp().Set(Gf.Vec3d(1, 2, 0))
    outer.AddRotateZOp().Set(90.0)
    inner = UsdGeom.Xform.Define(stage, "/World/inner")
    inner.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    add_mesh(stage, "/World/inner/tri", [(1, 0, 0), (0, 1, 0), (0, 0, 1)], [[0, 1, 2]])
    stage.Save()
    scene = read_stage(path)
    # scale 2 -> (2, 0, 0); rotate 90 deg about z -> (0, 2, 0); translate -> (1, 4, 0)
    assert has_vertex(scene, (1, 4, 0))
    assert has_vertex(scene, (-1, 2, 0))  # (0, 1, 0) -> (0, 2, 0) -> (-2, 0, 0) -> (-1, 2, 0)
    assert has_vertex(scene, (1, 2, 2))


def test_centimetres_and_y_up_become_metres_z_up(tmp_path):
    path = tmp_path / "cm_yup.usda"
    stage = new_stage(path, up="Y", mpu=0.01)
    add_mesh(stage, "/World/tri", [(100, 50, -200), (0, 0, 0), (0, 50, 0)], [[0, 1, 2]])
    stage.Save()
    scene = read_stage(path)
    assert has_vertex(scene, (1.0, 2.0, 0.5))  # (x, y, z)_yup -> (x, -z, y)_zup, cm -> m
    # the user's override wins over the stage's metadata
    assert has_vertex(read_stage(path, UsdOptions(meters_per_unit=1.0, up_axis="z")), (100, 50, -200))


def test_unauthored_units_warn_and_take_usds_fallback(tmp_path):
    path = tmp_path / "bare.usda"
    stage = Usd.Stage.CreateNew(str(path))
    add_mesh(stage, "/tri", [(100, 0, 0), (0, 0, 100), (0, 0, 0)], [[0, 1, 2]])
    stage.Save()
    with pytest.warns(UserWarning) as record:
        scene = read_stage(path)
    messages = " ".join(str(w.message) for w in record)
    assert "metersPerUnit" in messages and "upAxis" in messages and "bare.usda" in messages
    assert has_vertex(scene, (1.0, 0.0, 0.0)) and has_vertex(scene, (0.0, -1.0, 0.0))  # cm, y up


def test_quads_and_a_pentagon_are_triangulated_with_their_area(tmp_path):
    assert fan_triangles([4, 5]).tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [4, 7, 8]]
    path = tmp_path / "polys.usda"
    stage = new_stage(path)
    quad = [(0, 0, 0), (2, 0, 0), (2, 1, 0), (0, 1, 0)]
    pentagon = [(3, 0, 0), (5, 0, 0), (5, 2, 0), (4, 3, 0), (3, 2, 0)]  # a house: 4 + 1 m^2
    add_mesh(stage, "/World/polys", quad + pentagon, [[0, 1, 2, 3], [4, 5, 6, 7, 8]])
    stage.Save()
    (mesh,) = read_stage(path).geometry.values()
    assert len(mesh.faces) == 5
    assert mesh.area == pytest.approx(2.0 + 5.0)
    assert (mesh.face_normals[:, 2] > 0.99).all()  # counter-clockwise stays counter-clockwise


def _furniture_file(path):
    """A 1 m cube 'table' authored in its own file, red by displayColor."""
    stage = new_stage(path)
    root = UsdGeom.Xform.Define(stage, "/Table")
    stage.SetDefaultPrim(root.GetPrim())
    mesh = add_mesh(stage, "/Table/top", CUBE_POINTS, CUBE_QUADS)
    mesh.CreateDisplayColorAttr([Gf.Vec3f(0.8, 0.1, 0.1)])
    stage.Save()


def test_referenced_and_instanced_furniture_and_a_point_instancer(tmp_path):
    _furniture_file(tmp_path / "table.usda")
    path = tmp_path / "room.usda"
    stage = new_stage(path)
    add_floor(stage)
    plain = UsdGeom.Xform.Define(stage, "/World/table_a")
    plain.AddTranslateOp().Set(Gf.Vec3d(1, 1, 0))
    plain.GetPrim().GetReferences().AddReference("table.usda")
    for k, x in enumerate((3.0, 4.5)):
        inst = UsdGeom.Xform.Define(stage, f"/World/table_i{k}")
        inst.AddTranslateOp().Set(Gf.Vec3d(x, 1, 0))
        inst.GetPrim().GetReferences().AddReference("table.usda")
        inst.GetPrim().SetInstanceable(True)
    pi = UsdGeom.PointInstancer.Define(stage, "/World/stools")
    cube = UsdGeom.Cube.Define(stage, "/World/stools/protos/stool")
    cube.CreateSizeAttr(0.5)
    cube.AddTranslateOp().Set(Gf.Vec3d(0, 0, 0.25))  # the prototype's own xform is part of each instance
    pi.CreatePrototypesRel().SetTargets([cube.GetPath()])
    pi.CreateProtoIndicesAttr([0, 0, 0])
    pi.CreatePositionsAttr([Gf.Vec3f(1, 4, 0), Gf.Vec3f(3, 4, 0), Gf.Vec3f(5, 4, 0)])
    pi.DeactivateIds([2])
    stage.Save()
    assert stage.GetPrimAtPath("/World/table_i1/top").IsInstanceProxy()
    scene = read_stage(path)
    for x in (1.0, 3.0, 4.5):
        assert has_vertex(scene, (x + 1, 2, 1))  # the cube's far corner, wherever it stands
    assert has_vertex(scene, (1.25, 4.25, 0.5)) and has_vertex(scene, (3.25, 4.25, 0.5))
    assert not has_vertex(scene, (5.25, 4.25, 0.5))  # the masked instance
    assert not has_vertex(scene, (0.25, 0.25, 0.5))  # the prototype itself is not drawn where it stands
    red = [
        g for g in scene.geometry.values() if tuple(g.visual.material.baseColorFactor[:3]) == (204, 26, 26)
    ]
    assert len(red) == 1 and len(red[0].faces) == 3 * 12


def test_guide_and_invisible_prims_are_skipped_unless_asked(tmp_path):
    path = tmp_path / "guide.usda"
    stage = new_stage(path)
    add_floor(stage)
    guide = UsdGeom.Cube.Define(stage, "/World/guide")
    guide.CreatePurposeAttr(UsdGeom.Tokens.guide)
    guide.AddTranslateOp().Set(Gf.Vec3d(10, 10, 10))
    hidden = UsdGeom.Xform.Define(stage, "/World/hidden")
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    UsdGeom.Sphere.Define(stage, "/World/hidden/ball").AddTranslateOp().Set(Gf.Vec3d(-10, 0, 0))
    stage.Save()
    assert world_vertices(read_stage(path)).max() == pytest.approx(6.0)
    assert world_vertices(read_stage(path)).min() == pytest.approx(0.0)
    with_guides = read_stage(path, UsdOptions(purposes=("default", "render", "guide")))
    assert world_vertices(with_guides).max() == pytest.approx(11.0)


def test_gprims_have_usd_sizes_and_axes(tmp_path):
    path = tmp_path / "gprims.usda"
    stage = new_stage(path)
    cyl = UsdGeom.Cylinder.Define(stage, "/cyl")
    cyl.CreateAxisAttr("X")
    cyl.CreateHeightAttr(4.0)
    cap = UsdGeom.Capsule.Define(stage, "/cap")
    cap.CreateRadiusAttr(0.5)
    cap.CreateHeightAttr(1.0)
    cap.AddTranslateOp().Set(Gf.Vec3d(10, 0, 0))
    plane = UsdGeom.Plane.Define(stage, "/plane")
    plane.CreateWidthAttr(3.0)
    plane.CreateLengthAttr(1.0)
    plane.AddTranslateOp().Set(Gf.Vec3d(20, 0, 0))
    stage.Save()
    v = world_vertices(read_stage(path))
    near = lambda x: v[np.abs(v[:, 0] - x) < 3]  # noqa: E731
    assert np.ptp(near(0), axis=0) == pytest.approx([4, 2, 2], abs=1e-6)  # along x, radius 1
    assert np.ptp(near(10), axis=0) == pytest.approx([1, 1, 2], abs=1e-6)  # spine 1 + two 0.5 caps
    assert np.ptp(near(20), axis=0) == pytest.approx([3, 1, 0], abs=1e-6)


def _textured_stage(path, texture_name):
    stage = new_stage(path)
    mesh = add_floor(stage)
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, "faceVarying")
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    material = UsdShade.Material.Define(stage, "/Looks/tiles")
    surface = UsdShade.Shader.Define(stage, "/Looks/tiles/surface")
    surface.CreateIdAttr("UsdPreviewSurface")
    reader = UsdShade.Shader.Define(stage, "/Looks/tiles/uv")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    tex = UsdShade.Shader.Define(stage, "/Looks/tiles/texture")
    tex.CreateIdAttr("UsdUVTexture")
    tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(texture_name)
    tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
    rgb = tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surface.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).ConnectToSource(rgb)
    material.CreateSurfaceOutput().ConnectToSource(surface.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    wall = add_mesh(stage, "/World/wall", [(0, 0, 0), (6, 0, 0), (6, 0.1, 2), (0, 0.1, 2)], [[0, 1, 2, 3]])
    plain = UsdShade.Material.Define(stage, "/Looks/paint")
    paint = UsdShade.Shader.Define(stage, "/Looks/paint/surface")
    paint.CreateIdAttr("UsdPreviewSurface")
    paint.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.0, 0.5, 1.0))
    plain.CreateSurfaceOutput().ConnectToSource(paint.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(wall.GetPrim()).Bind(plain)
    door = add_mesh(stage, "/World/door", [(0, 1, 0), (1, 1, 0), (1, 1, 2), (0, 1, 2)], [[0, 1, 2, 3]])
    omni = UsdShade.Material.Define(stage, "/Looks/omni")
    mdl = UsdShade.Shader.Define(stage, "/Looks/omni/Shader")
    mdl.SetSourceAsset(Sdf.AssetPath("OmniPBR.mdl"), "mdl")
    mdl.CreateInput("diffuse_color_constant", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(1.0, 0.5, 0.0))
    omni.CreateSurfaceOutput("mdl").ConnectToSource(mdl.ConnectableAPI(), "out")
    UsdShade.MaterialBindingAPI.Apply(door.GetPrim()).Bind(omni)
    stage.Save()


def test_preview_surface_texture_and_diffuse_colour_reach_the_mujoco_model(tmp_path):
    Image.new("RGB", (8, 8), (10, 200, 30)).save(tmp_path / "tiles.png")
    path = tmp_path / "textured.usda"
    _textured_stage(path, "tiles.png")
    by_colour = {tuple(g.visual.material.baseColorFactor[:3]): g for g in read_stage(path).geometry.values()}
    floor = by_colour[(255, 255, 255)]
    assert floor.visual.material.baseColorTexture.getpixel((0, 0))[:3] == (10, 200, 30)
    assert floor.visual.uv.shape == (len(floor.vertices), 2)
    assert (0, 128, 255) in by_colour  # the wall's diffuseColor
    assert (255, 128, 0) in by_colour  # the door's MDL diffuse_color_constant
    model = load_usd_scene(path, cache_dir=tmp_path / "cache").make_spec().compile()
    assert model.ntex >= 1 and model.nmat >= 1
    usdz = tmp_path / "packaged.usdz"  # the texture travels inside the package
    (tmp_path / "OmniPBR.mdl").write_text("mdl 1.4;\n")  # packaging wants every asset the stage names
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(path)), str(usdz))
    (tmp_path / "tiles.png").unlink()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        packaged = read_stage(usdz).geometry.values()
    assert any(g.visual.material.baseColorTexture is not None for g in packaged)


def _colour_material(stage, path, rgb):
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, f"{path}/surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*rgb))
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


def test_material_subsets_colour_their_faces(tmp_path):
    path = tmp_path / "subsets.usda"
    stage = new_stage(path)
    mesh = add_mesh(stage, "/World/cube", CUBE_POINTS, CUBE_QUADS)
    mesh.CreateDisplayColorAttr([Gf.Vec3f(0.0, 0.0, 1.0)])
    binding = UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim())
    for name, faces, rgb in (("bottom", [0], (1, 0, 0)), ("sides", [2, 3, 4], (0, 1, 0))):
        subset = binding.CreateMaterialBindSubset(name, [*faces])
        UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(
            _colour_material(stage, f"/Looks/{name}", rgb)
        )
    stage.Save()
    faces = {
        tuple(g.visual.material.baseColorFactor[:3]): len(g.faces) for g in read_stage(path).geometry.values()
    }
    assert faces == {(255, 0, 0): 2, (0, 255, 0): 6, (0, 0, 255): 4}


def test_a_missing_texture_is_a_warning_naming_its_path(tmp_path):
    path = tmp_path / "textured.usda"
    _textured_stage(path, "textures/nowhere.png")
    with pytest.warns(UserWarning, match="nowhere.png"):
        scene = read_stage(path)
    assert all(g.visual.material.baseColorTexture is None for g in scene.geometry.values())


def test_malformed_stages_are_refused_naming_file_and_prim(tmp_path):
    broken = tmp_path / "broken.usda"
    stage = new_stage(broken)
    add_floor(stage)
    stage.DefinePrim("/World/sofa").GetReferences().AddReference("furniture/sofa.usda")
    stage.Save()
    with pytest.raises(UsdSceneError, match=r"broken.usda: prim /World/sofa: .*sofa.usda"):
        read_stage(broken)
    nan = tmp_path / "nan.usda"
    stage = new_stage(nan)
    add_mesh(stage, "/World/bad", [(0, 0, 0), (1, 0, float("nan")), (0, 1, 0)], [[0, 1, 2]])
    stage.Save()
    with pytest.raises(UsdSceneError, match=r"nan.usda: prim /World/bad: points contain NaN"):
        read_stage(nan)
    holes = tmp_path / "holes.usda"
    stage = new_stage(holes)
    add_mesh(stage, "/World/holed", CUBE_POINTS, CUBE_QUADS).CreateHoleIndicesAttr([2])
    stage.Save()
    with pytest.raises(UsdSceneError, match=r"holes.usda: prim /World/holed: .*holes"):
        read_stage(holes)
    lost = tmp_path / "lost_proto.usda"
    stage = new_stage(lost)
    add_floor(stage)
    pi = UsdGeom.PointInstancer.Define(stage, "/World/chairs")
    pi.CreatePrototypesRel().SetTargets([Sdf.Path("/World/chairs/protos/chair")])
    pi.CreateProtoIndicesAttr([0])
    pi.CreatePositionsAttr([Gf.Vec3f(1, 1, 0)])
    stage.Save()
    with pytest.raises(
        UsdSceneError, match=r"lost_proto.usda: prim /World/chairs: prototype .*chair does not"
    ):
        read_stage(lost)
    empty = tmp_path / "empty.usda"
    stage = new_stage(empty)
    UsdGeom.Xform.Define(stage, "/World")
    stage.Save()
    with pytest.raises(UsdSceneError, match=r"empty.usda: no visible Mesh"):
        read_stage(empty)
    with pytest.raises(FileNotFoundError, match="absent.usd"):
        read_stage(tmp_path / "absent.usd")


def _rooms_usd(boxes, path):
    """The boxes as quad meshes in centimetres, y up, under two nested xforms (rotated and scaled):
    points are authored in the innermost frame so that the world geometry is the boxes'."""
    stage = new_stage(path, up="Y", mpu=0.01)
    house = UsdGeom.Xform.Define(stage, "/House")
    house.AddTranslateOp().Set(Gf.Vec3d(250, 0, -120))
    house.AddRotateYOp().Set(30.0)
    storey = UsdGeom.Xform.Define(stage, "/House/storey")
    storey.AddRotateYOp().Set(-75.0)
    storey.AddScaleOp().Set(Gf.Vec3f(0.5, 0.5, 0.5))
    to_local = np.linalg.inv(np.asarray(UsdGeom.XformCache().GetLocalToWorldTransform(storey.GetPrim())))
    for obj in boxes:
        lo, hi = np.subtract(obj.centre, obj.half_size), np.add(obj.centre, obj.half_size)
        corners = np.array(
            [[(lo, hi)[i][0], (lo, hi)[j][1], (lo, hi)[k][2]] for k in (0, 1) for j in (0, 1) for i in (0, 1)]
        )
        world_cm = zup_to_yup(corners) * 100.0
        local = np.c_[world_cm, np.ones(8)] @ to_local
        # z-up quads stay counter-clockwise seen from outside: the y-up frame is a rotation of it
        add_mesh(stage, f"/House/storey/{obj.name}", local[:, :3], CUBE_QUADS)
    stage.Save()
    return path


@pytest.fixture(scope="module")
def same_room(tmp_path_factory):
    root = tmp_path_factory.mktemp("same_room")
    boxes = two_rooms(0.80, with_table=True)
    glb = load_mesh_scene(export_boxes_glb(boxes, root / "rooms.glb"), cache_dir=root / "cache")
    usd = load_usd_scene(_rooms_usd(boxes, root / "rooms.usda"), cache_dir=root / "cache")
    return glb, usd


def _collision_boxes(scene) -> np.ndarray:
    return np.array(
        [
            np.r_[np.subtract(o.centre, o.half_size), np.add(o.centre, o.half_size)]
            for o in scene.structure
            if o.category != "floor"
        ]
    )


def test_usd_room_doorway_of_80cm_is_passable_and_its_wall_collides(same_room):
    _, scene = same_room
    a, b = np.array([2.0, 2.0]), np.array([6.0, 3.0])
    assert scene.floor_height_m == pytest.approx(0.0, abs=0.01)
    assert scene.grid.is_free(a) and scene.grid.is_free(b)
    assert scene.grid.component_of(a) == scene.grid.component_of(b)
    boxes = _collision_boxes(scene)

    def gap_m(p):  # distance from p to the nearest collision box
        d = np.maximum(np.maximum(boxes[:, :3] - p, p - boxes[:, 3:]), 0.0)
        return np.linalg.norm(d, axis=1).min()

    assert gap_m(np.array([3.94, 1.0, 1.0])) == 0.0  # the middle wall's face, beside the door
    assert gap_m(np.array([4.06, 5.0, 0.2])) == 0.0  # its other face, across the door
    assert gap_m(np.array([4.0, 3.0, 0.5])) > 0.3  # the doorway itself is open
    assert gap_m(np.array([1.5, 4.5, 0.5])) <= 0.05  # the table
    assert not scene.grid.is_free(np.array([4.0, 1.0]))


def test_same_room_as_gltf_and_as_usd_gives_the_same_floor_collision_and_geodesics(same_room):
    glb, usd = same_room
    assert usd.floor_height_m == pytest.approx(glb.floor_height_m, abs=0.01)
    assert usd.bounds_xy == pytest.approx(glb.bounds_xy, abs=0.01)

    def volume(scene):
        b = _collision_boxes(scene)
        return float(np.prod(b[:, 3:] - b[:, :3], axis=1).sum())

    assert volume(usd) == pytest.approx(volume(glb), rel=0.01)
    assert usd.grid.free.sum() == pytest.approx(glb.grid.free.sum(), rel=0.01)
    start = np.array([1.0, 1.0, 0.0])
    for goal in ([6.5, 5.0, 0.0], [3.0, 5.2, 0.0], [7.0, 0.8, 0.0]):
        d_glb = glb.grid.geodesic_field(np.array(goal)).distance_m(start)
        d_usd = usd.grid.geodesic_field(np.array(goal)).distance_m(start)
        assert np.isfinite(d_glb) and d_usd == pytest.approx(d_glb, rel=0.01)


def test_cached_usd_scene_is_reused_until_a_referenced_file_changes(tmp_path):
    _furniture_file(tmp_path / "table.usda")
    path = tmp_path / "room.usda"
    stage = new_stage(path)
    add_floor(stage)
    stage.DefinePrim("/World/table").GetReferences().AddReference("table.usda")
    stage.Save()
    first = load_usd_scene(path, cache_dir=tmp_path / "cache")
    again = load_usd_scene(path, cache_dir=tmp_path / "cache")
    assert again.glb_path == first.glb_path and first.glb_path.is_file()
    table = Usd.Stage.Open(str(tmp_path / "table.usda"))
    UsdGeom.Xform(table.GetPrimAtPath("/Table")).AddTranslateOp().Set(Gf.Vec3d(2, 2, 0))
    table.Save()
    moved = load_usd_scene(path, cache_dir=tmp_path / "cache")
    assert moved.glb_path != first.glb_path


def _tiny_room_usd(path):
    stage = new_stage(path)
    add_floor(stage)
    stage.Save()


def test_navila_bench_layout_and_glb_side_by_side_are_both_found(tmp_path, monkeypatch):
    monkeypatch.setenv("LEGNAV_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "scenes"
    (root / "zsNo4HB9uLZ").mkdir(parents=True)
    _tiny_room_usd(root / "zsNo4HB9uLZ" / "zsNo4HB9uLZ.usd")
    (root / "mp3d" / "QUCTc6BB5sX").mkdir(parents=True)
    export_boxes_glb(two_rooms(1.0, with_table=True), root / "mp3d" / "QUCTc6BB5sX" / "QUCTc6BB5sX.glb")
    usd_file = root / "zsNo4HB9uLZ" / "zsNo4HB9uLZ.usd"
    assert find_scene_file(root, "mp3d/zsNo4HB9uLZ/zsNo4HB9uLZ.glb") == usd_file.resolve()
    assert find_scene_file(root, "zsNo4HB9uLZ") == usd_file.resolve()
    glb_id = "mp3d/QUCTc6BB5sX/QUCTc6BB5sX.glb"
    assert find_scene_file(root, glb_id) == (root / glb_id).resolve()

    def episode(k, scene_id):
        p = np.array([2.0, 3.0, 0.0])
        return Episode(
            str(k), scene_id, p, 0.0, (Goal(p + [1.0, 0, 0]),), np.array([p, p + [1.0, 0, 0]]), "go", 1.0
        )

    ds_path = write_episodes(
        tmp_path / "r2r.json.gz",
        [episode(1, "mp3d/zsNo4HB9uLZ/zsNo4HB9uLZ.glb"), episode(2, glb_id)],
        "zup_wxyz",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ds = load_dataset(ds_path, scene_root=root)
    assert not ds.rejected and len(ds.episodes) == 2
    usd_scene = ds.scene("mp3d/zsNo4HB9uLZ/zsNo4HB9uLZ.glb")
    assert usd_scene.grid.is_free(np.array([3.0, 3.0]))
    assert ds.scene(glb_id).grid.is_free(np.array([2.0, 3.0]))
    lost = write_episodes(tmp_path / "m.json", [episode(3, "mp3d/nowhere/nowhere.glb")], "zup_wxyz")
    missing = load_dataset(lost, scene_root=root)
    assert len(missing.rejected) == 1 and "nowhere" in str(missing.rejected[0])


def test_scenes_info_build_and_view_take_a_usd_file(tmp_path, monkeypatch, capsys):
    from navsim.cli import main

    monkeypatch.setenv("LEGNAV_CACHE", str(tmp_path / "cache"))
    path = _rooms_usd(two_rooms(0.8, with_table=True), tmp_path / "rooms.usda")
    assert main(["scenes", "build", "--dataset", str(path)]) == 0
    assert "rooms.usda: built in" in capsys.readouterr().out
    assert main(["scenes", "info", "--dataset", str(path)]) == 0
    out = capsys.readouterr().out
    assert "floor height: 0.000 m" in out and "metersPerUnit 0.01, upAxis Y" in out and "walls" in out
    rrd = tmp_path / "rooms.rrd"
    assert main(["scenes", "view", str(path), "--save", str(rrd)]) == 0
    assert rrd.stat().st_size > 1000 and "free grid cells" in capsys.readouterr().out


def _unapplied_bindings_stage(path, boxes=3):
    """A floor and `boxes` cubes whose material:binding is authored without MaterialBindingAPI applied, as
    Apple RoomPlan scans write them: usd-core warns once per prim when the binding is read."""
    stage = new_stage(path)
    add_floor(stage)
    material = _colour_material(stage, "/World/Looks/oak", (0.6, 0.4, 0.2))
    for k in range(boxes):
        points = [(x + 2 * k + 1, y + 1, z) for x, y, z in CUBE_POINTS]
        cube = add_mesh(stage, f"/World/box{k}", points, CUBE_QUADS)
        cube.GetPrim().CreateRelationship("material:binding").SetTargets([material.GetPath()])
    stage.Save()
    return path


USD_LOGGER = "scenes.usd_diagnostics"


def test_usd_cores_warnings_are_one_line_per_kind_with_count_and_first_prim(tmp_path, caplog, capfd):
    path = _unapplied_bindings_stage(tmp_path / "scan.usda")
    with caplog.at_level(logging.DEBUG, logger=USD_LOGGER):
        read_stage(path)
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 1
    assert warned[0].startswith(f"{path}: usd-core warned 3 times: Found material bindings on prim")
    assert "MaterialBindingAPI is not applied" in warned[0] and "(first prim /World/box0;" in warned[0]
    each = [r.getMessage() for r in caplog.records if r.levelno == logging.DEBUG]
    assert [prim_of(m) for m in each] == ["/World/box0", "/World/box1", "/World/box2"]
    assert "Found material bindings" not in capfd.readouterr().err  # not usd-core's own line per prim


@pytest.mark.parametrize(("debug", "debug_lines"), [((), 0), (("--debug",), 2)])
def test_scenes_info_shows_every_usd_warning_only_with_debug(tmp_path, debug, debug_lines):
    """As a user runs it (its own process: no logging state left by other tests)."""
    path = _unapplied_bindings_stage(tmp_path / "scan.usda", boxes=2)
    env = {**os.environ, "LEGNAV_CACHE": str(tmp_path / "cache")}
    env.pop("NAVSIM_DEBUG", None)
    done = subprocess.run(
        [sys.executable, "-m", "navsim", "scenes", "info", str(path), *debug],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    summaries = [line for line in done.stderr.splitlines() if "usd-core warned 2 times" in line]
    each = [line for line in done.stderr.splitlines() if "usd-core (" in line]
    assert len(summaries) == 1 and len(each) == debug_lines, done.stderr
    assert "floor height: 0.000 m" in done.stdout


def _kitchen_block(path):
    """A kitchen block and nothing else: a 2.0 x 0.8 m cabinet whose worktop (1.6 m^2, 0.93 m up) is
    its largest upward surface, and a 2.5 x 1.4 m panel behind it (3.5 m^2 of vertical surface a side)."""
    stage = new_stage(path)  # upAxis Z
    for name, lo, hi in (
        ("cabinet", (0, 0, 0), (2.0, 0.8, 0.93)),
        ("splash", (-0.25, 0.9, 0.93), (2.25, 1.0, 2.33)),
    ):
        points = [tuple(lo[i] + c * (hi[i] - lo[i]) for i, c in enumerate(corner)) for corner in CUBE_POINTS]
        add_mesh(stage, f"/Kitchen/{name}", points, CUBE_QUADS)
    stage.Save()
    return path


def test_a_stage_with_no_floor_says_so_with_the_numbers_and_suggests_no_axis_it_declares(tmp_path):
    path = _kitchen_block(tmp_path / "kitchen.usda")
    with pytest.raises(UsdSceneError) as err:
        load_usd_scene(path, cache_dir=tmp_path / "cache")
    message = err.value.cli_message()
    assert message.startswith(
        f"{path}: no floor found: the largest upward surface, at z = 0.93 m, is 1.6 m^2"
    )
    assert "a vertical surface is 3.5 m^2" in message and "declares up axis Z" in message
    assert "--up-axis" not in message and err.value.fix is None


def test_a_stage_read_with_an_up_axis_given_is_told_to_try_the_other(tmp_path):
    path = _kitchen_block(tmp_path / "kitchen.usda")
    with pytest.raises(UsdSceneError) as err:
        load_usd_scene(path, up_axis="z", cache_dir=tmp_path / "cache")
    message = err.value.cli_message()
    assert message.startswith(
        f"{path}: no floor found with up axis 'z': the largest upward surface, at z = 0.93"
    )
    assert message.endswith("pass --up-axis y")
