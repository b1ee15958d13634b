"""USD stages (.usd, .usda, .usdc, .usdz) as scenes, through the mesh pipeline.

The stage is read with Pixar's `pxr` (usd-core) into world-space triangles in MuJoCo's frame (z up,
metres), grouped by surface (colour, texture). That is written once as a glTF binary, which the mesh
pipeline (scenes.mesh_scene) turns into visual geoms, voxel-box collision, the floor and the
navigation grid, so both formats share one conversion and one cache. The glb is also what the rerun
viewer shows.

What is read: every UsdGeom.Mesh and the gprims Cube, Sphere, Cylinder, Capsule and Plane, with their
world transforms (xform ops, references, payloads, instanceable prims, point instancers). Invisible
prims and purposes other than those asked for (default and render) are skipped. Polygons are
fan-triangulated, as Hydra does; meshes with holes are refused. Colour comes from a bound
UsdPreviewSurface (diffuseColor, or its UsdUVTexture) or MDL surface (OmniPBR's diffuse inputs),
else from displayColor. Reading a stage runs no
code from it: USD layers are data, and no plugin is loaded on a file's behalf.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import re
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from pxr import Ar, Sdf, Tf, Usd, UsdGeom, UsdShade, UsdUtils

from scenes.errors import Fix, InputError
from scenes.files import write_atomic
from scenes.frames import UP_AXES, Y_UP_TO_Z_UP, Z_UP_TO_Y_UP
from scenes.mesh_scene import MeshSource, load_mesh_scene
from scenes.scene import Scene
from scenes.usd_diagnostics import usd_diagnostics

USD_CACHE_VERSION = "usd-v1"
DEFAULT_PURPOSES = ("default", "render")
DEFAULT_RGBA = (0.7, 0.7, 0.7, 1.0)
GPRIM_TYPES = ("Cube", "Sphere", "Cylinder", "Capsule", "Plane")
_ROUND_SEGMENTS = 24  # around the axis of a sphere, cylinder or capsule
_TIME = Usd.TimeCode.EarliestTime()  # static scenes: the default value, else the first time sample


class UsdSceneError(InputError):
    """A stage that cannot become a scene; the message names the file and the prim."""


@dataclass(frozen=True)
class UsdOptions:
    """How to read a stage; None takes the stage's own metadata (USD's fallbacks where unauthored)."""

    meters_per_unit: float | None = None
    up_axis: str | None = None  # "y" or "z"
    purposes: tuple[str, ...] = DEFAULT_PURPOSES  # add "guide" or "proxy" to see those prims

    def as_dict(self) -> dict:
        return {"meters_per_unit": self.meters_per_unit, "up_axis": self.up_axis, "purposes": self.purposes}


@dataclass(frozen=True)
class Surface:
    """What a prim looks like: a colour (sRGB 0..1) and possibly a diffuse texture with its uv primvar."""

    rgba: tuple[float, float, float, float] = DEFAULT_RGBA
    texture: str | None = None  # resolved asset path
    uv_primvar: str = "st"


@dataclass(frozen=True)
class LocalMesh:
    """Triangles of one prim in its own coordinates (uv per vertex when the prim has them)."""

    vertices: np.ndarray  # (N, 3)
    faces: np.ndarray  # (T, 3) counter-clockwise seen from outside
    uv: np.ndarray | None = None  # (N, 2)
    polygon: np.ndarray | None = None  # (T,) the authored face each triangle comes from (meshes)


@dataclass
class _Group:
    """World triangles of every prim sharing one surface."""

    surface: Surface
    vertices: list[np.ndarray] = field(default_factory=list)
    faces: list[np.ndarray] = field(default_factory=list)
    uv: list[np.ndarray] = field(default_factory=list)
    n_vertices: int = 0

    def add(self, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None) -> None:
        self.vertices.append(vertices)
        self.faces.append(faces + self.n_vertices)
        if uv is not None:
            self.uv.append(uv)
        self.n_vertices += len(vertices)


def _where(path: Path, prim: Usd.Prim | None = None) -> str:
    return f"{path}: prim {prim.GetPath()}" if prim is not None else str(path)


def open_stage(path: str | Path) -> Usd.Stage:
    """The composed stage, payloads loaded; composition errors (broken references, payloads,
    sublayers) are refused with the file and the prim that introduced them."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such USD file")
    delegate = UsdUtils.CoalescingDiagnosticDelegate()  # keeps pxr's own warnings off stderr
    try:
        stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise UsdSceneError(f"{path}: not a readable USD stage: {str(exc).strip()}") from exc
    finally:
        delegate.TakeUncoalescedDiagnostics()
    if stage is None:
        raise UsdSceneError(f"{path}: not a readable USD stage")
    errors = stage.GetCompositionErrors()
    if errors:
        lines = [f"{path}: prim {e.rootSite.path}: {str(e).strip()}" for e in errors]
        raise UsdSceneError("broken composition:\n  " + "\n  ".join(lines))
    return stage


def stage_frame(stage: Usd.Stage, options: UsdOptions) -> tuple[float, str]:
    """(metres per unit, up axis) of the stage, the options winning where given."""
    for key, given, fallback in (
        ("metersPerUnit", options.meters_per_unit, "0.01 (centimetres)"),
        ("upAxis", options.up_axis, "'Y'"),
    ):
        if given is None and not stage.HasAuthoredMetadata(key):
            warnings.warn(
                f"{stage.GetRootLayer().realPath}: the stage does not author {key}; USD's fallback"
                f" {fallback} applies (override it when loading)",
                stacklevel=3,
            )
    mpu = options.meters_per_unit or UsdGeom.GetStageMetersPerUnit(stage)
    up = (options.up_axis or str(UsdGeom.GetStageUpAxis(stage))).lower()
    if up not in ("y", "z"):
        raise UsdSceneError(f"up axis must be 'y' or 'z', got {up!r}", Fix("up_axis", UP_AXES))
    if not (math.isfinite(mpu) and mpu > 0):
        raise UsdSceneError(f"metersPerUnit must be a positive number, got {mpu!r}")
    return float(mpu), up


def _stage_to_world(mpu: float, up: str) -> np.ndarray:
    """Row-vector 4x4 taking stage coordinates to MuJoCo's frame (z up, metres)."""
    col = (Y_UP_TO_Z_UP if up == "y" else np.eye(4)) @ np.diag([mpu, mpu, mpu, 1.0])
    return col.T


def fan_triangles(counts: np.ndarray) -> np.ndarray:
    """(T, 3) corner indices of the fan triangulation of polygons with these vertex counts."""
    counts = np.asarray(counts, dtype=np.int64)
    starts = np.cumsum(counts) - counts
    n_tris = np.maximum(counts - 2, 0)
    first = np.repeat(starts, n_tris)
    k = np.arange(n_tris.sum()) - np.repeat(np.cumsum(n_tris) - n_tris, n_tris) + 1
    return np.stack([first, first + k, first + k + 1], axis=1)


def _array(attr: Usd.Attribute, dtype) -> np.ndarray:
    value = attr.Get(_TIME) if attr else None
    return np.asarray(value if value is not None else [], dtype=dtype)


def read_mesh(path: Path, prim: Usd.Prim, uv_primvar: str | None) -> LocalMesh:
    """A UsdGeom.Mesh triangulated; malformed topology is refused naming the prim."""
    mesh = UsdGeom.Mesh(prim)
    points = _array(mesh.GetPointsAttr(), np.float64).reshape(-1, 3)
    counts = _array(mesh.GetFaceVertexCountsAttr(), np.int64)
    indices = _array(mesh.GetFaceVertexIndicesAttr(), np.int64)
    where = _where(path, prim)
    if not np.isfinite(points).all():
        raise UsdSceneError(f"{where}: points contain NaN or infinite values")
    if len(_array(mesh.GetHoleIndicesAttr(), np.int64)):
        raise UsdSceneError(f"{where}: meshes with holes (holeIndices) are not supported")
    if (counts < 3).any():
        raise UsdSceneError(f"{where}: faceVertexCounts has faces of fewer than 3 vertices")
    if counts.sum() != len(indices):
        raise UsdSceneError(
            f"{where}: faceVertexCounts sum to {counts.sum()}, faceVertexIndices has {len(indices)}"
        )
    if len(indices) and (indices.min() < 0 or indices.max() >= len(points)):
        raise UsdSceneError(f"{where}: faceVertexIndices point outside its {len(points)} points")
    corners = fan_triangles(counts)
    if str(mesh.GetOrientationAttr().Get()) == UsdGeom.Tokens.leftHanded:
        corners = corners[:, ::-1]
    polygon = np.repeat(np.arange(len(counts)), counts - 2)
    uv = _read_uv(mesh, uv_primvar, len(points), len(indices)) if uv_primvar else None
    if uv is not None and len(uv) == len(indices):  # face-varying: one vertex per face corner
        return LocalMesh(points[indices], corners, uv, polygon)
    return LocalMesh(points, indices[corners], uv, polygon)


def _read_uv(mesh: UsdGeom.Mesh, name: str, n_points: int, n_corners: int) -> np.ndarray | None:
    primvar = UsdGeom.PrimvarsAPI(mesh.GetPrim()).GetPrimvar(name)
    if not primvar or not primvar.HasValue():
        return None
    values = primvar.ComputeFlattened(_TIME)
    uv = np.asarray(values if values is not None else [], dtype=np.float64).reshape(-1, 2)
    interpolation = primvar.GetInterpolation()
    if interpolation == UsdGeom.Tokens.faceVarying and len(uv) == n_corners:
        return uv
    if interpolation in (UsdGeom.Tokens.vertex, UsdGeom.Tokens.varying) and len(uv) == n_points:
        return uv
    return None


def _axis_rotation(axis: str) -> np.ndarray:
    """Column 4x4 taking a z-axis primitive onto the gprim's axis (X, Y or Z)."""
    if axis == "X":
        return trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0])
    if axis == "Y":
        return trimesh.transformations.rotation_matrix(-math.pi / 2, [1, 0, 0])
    return np.eye(4)


def read_gprim(path: Path, prim: Usd.Prim) -> LocalMesh:
    """Cube, Sphere, Cylinder, Capsule or Plane as triangles, centred at the origin as USD defines them."""
    kind = prim.GetTypeName()
    get = lambda name: prim.GetAttribute(name).Get(_TIME)  # noqa: E731
    if kind == "Cube":
        shape = trimesh.creation.box(extents=[float(get("size"))] * 3)
    elif kind == "Sphere":
        shape = trimesh.creation.uv_sphere(
            radius=float(get("radius")), count=[_ROUND_SEGMENTS // 2, _ROUND_SEGMENTS]
        )
    elif kind == "Cylinder":
        shape = trimesh.creation.cylinder(
            radius=float(get("radius")), height=float(get("height")), sections=_ROUND_SEGMENTS
        )
        shape.apply_transform(_axis_rotation(str(get("axis"))))
    elif kind == "Capsule":
        height = float(get("height"))
        shape = trimesh.creation.capsule(
            height=height, radius=float(get("radius")), count=[_ROUND_SEGMENTS, _ROUND_SEGMENTS]
        )
        shape.apply_translation(-(shape.bounds[0] + shape.bounds[1]) / 2)
        shape.apply_transform(_axis_rotation(str(get("axis"))))
    else:
        return _plane(prim, get)
    if not np.isfinite(shape.vertices).all():
        raise UsdSceneError(f"{_where(path, prim)}: size attributes are not finite")
    return LocalMesh(np.asarray(shape.vertices), np.asarray(shape.faces))


def _plane(prim: Usd.Prim, get) -> LocalMesh:
    """USD's Plane: width and length along the axes its `axis` table names, facing +axis (and -axis
    too when double-sided)."""
    u_axis, v_axis, n_axis = {"X": (2, 1, 0), "Y": (0, 2, 1), "Z": (0, 1, 2)}[str(get("axis"))]
    w, h = float(get("width")) / 2, float(get("length")) / 2
    verts = np.zeros((4, 3))
    verts[:, u_axis] = [-w, w, w, -w]
    verts[:, v_axis] = [-h, -h, h, h]
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if np.cross(verts[1] - verts[0], verts[2] - verts[0])[n_axis] < 0:
        faces = faces[:, ::-1]
    if get("doubleSided"):
        faces = np.vstack([faces, faces[:, ::-1]])
    return LocalMesh(verts, faces)


def _input_value(shader: UsdShade.Shader, name: str):
    """An input's value, or (the source shader, its output name) where the input is connected."""
    inp = shader.GetInput(name)
    if not inp:
        return None
    sources, _ = inp.GetConnectedSources()
    if sources:
        return UsdShade.Shader(sources[0].source.GetPrim()), sources[0].sourceName
    return inp.Get(_TIME)


def _primvar_colour(prim: Usd.Prim) -> tuple[float, float, float, float] | None:
    api = UsdGeom.PrimvarsAPI(prim)
    colour = api.FindPrimvarWithInheritance("displayColor")
    if not colour or not colour.HasValue():
        return None
    values = np.asarray(colour.ComputeFlattened(_TIME), dtype=float).reshape(-1, 3)
    if len(values) == 0:
        return None
    opacity = api.FindPrimvarWithInheritance("displayOpacity")
    alpha = np.asarray(opacity.ComputeFlattened(_TIME), dtype=float) if opacity and opacity.HasValue() else []
    rgb = np.clip(values.mean(axis=0), 0.0, 1.0)
    return (*map(float, rgb), float(np.mean(alpha)) if len(alpha) else 1.0)


def _texture_surface(asset, alpha: float, uv_name: str = "st") -> Surface | None:
    if not isinstance(asset, Sdf.AssetPath) or not asset.path:
        return None
    return Surface(rgba=(1.0, 1.0, 1.0, alpha), texture=asset.resolvedPath or asset.path, uv_primvar=uv_name)


def _preview_surface(shader: UsdShade.Shader) -> Surface | None:
    """UsdPreviewSurface: diffuseColor, or the UsdUVTexture (and its uv primvar) feeding it."""
    opacity = _input_value(shader, "opacity")
    alpha = float(opacity) if isinstance(opacity, float) else 1.0
    diffuse = _input_value(shader, "diffuseColor")
    if isinstance(diffuse, tuple):
        texture, _ = diffuse
        if texture.GetIdAttr().Get() != "UsdUVTexture":
            return None
        st = _input_value(texture, "st")
        reader_input = st[0].GetInput("varname") if isinstance(st, tuple) else None
        uv_name = str(reader_input.Get() or "st") if reader_input else "st"
        return _texture_surface(_input_value(texture, "file"), alpha, uv_name)
    return Surface(rgba=(*(float(c) for c in diffuse), alpha)) if diffuse is not None else None


def _mdl_surface(shader: UsdShade.Shader) -> Surface | None:
    """Omniverse's OmniPBR-style MDL shaders (what Isaac's converters write): diffuse_texture, else
    diffuse_color_constant."""
    texture = _texture_surface(_input_value(shader, "diffuse_texture"), 1.0)
    if texture is not None:
        return texture
    colour = _input_value(shader, "diffuse_color_constant")
    return Surface(rgba=(*(float(c) for c in colour), 1.0)) if colour is not None else None


def surfaces_of(prim: Usd.Prim) -> list[tuple[Surface, np.ndarray | None]]:
    """(surface, authored face indices or None for all) of a prim: a mesh's material GeomSubsets
    each with theirs, the faces no subset claims with the mesh's own."""
    own = surface_of(prim)
    subsets = UsdShade.MaterialBindingAPI(prim).GetMaterialBindSubsets() if prim.IsA(UsdGeom.Mesh) else []
    if not subsets:
        return [(own, None)]
    out, claimed = [], []
    for subset in subsets:
        faces = np.asarray(subset.GetIndicesAttr().Get(_TIME) or [], dtype=np.int64)
        out.append((surface_of(subset.GetPrim()), faces))
        claimed.append(faces)
    n_faces = len(UsdGeom.Mesh(prim).GetFaceVertexCountsAttr().Get(_TIME) or [])
    rest = np.setdiff1d(np.arange(n_faces), np.concatenate(claimed))
    return [*out, (own, rest)] if len(rest) else out


def surface_of(prim: Usd.Prim) -> Surface:
    """The bound material's diffuse colour or texture (UsdPreviewSurface, else an MDL surface);
    else displayColor; else grey."""
    base = Surface(rgba=_primvar_colour(prim) or DEFAULT_RGBA)
    material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
    if not material:
        return base
    shader, _, _ = material.ComputeSurfaceSource()
    if shader and shader.GetIdAttr().Get() == "UsdPreviewSurface":
        return _preview_surface(shader) or base
    shader, _, _ = material.ComputeSurfaceSource("mdl")
    if shader:
        return _mdl_surface(shader) or base
    return base


@dataclass
class _Reader:
    """One pass over a stage: local meshes cached per prototype, grouped by surface in world space."""

    path: Path
    stage: Usd.Stage
    options: UsdOptions
    to_world: np.ndarray
    xforms: UsdGeom.XformCache = field(default_factory=lambda: UsdGeom.XformCache(_TIME))
    groups: dict[Surface, _Group] = field(default_factory=dict)
    local: dict[tuple[str, str | None], LocalMesh] = field(default_factory=dict)
    n_prims: int = 0

    def prims(self, root: Usd.Prim) -> Iterator[Usd.Prim]:
        """Gprims under root (itself included), through instances, pruning invisible prims, other
        purposes and the prototypes beneath point instancers (handed to `instancer` instead)."""
        it = iter(Usd.PrimRange(root, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)))
        for prim in it:
            imageable = UsdGeom.Imageable(prim)
            if imageable:
                if imageable.GetVisibilityAttr().Get(_TIME) == UsdGeom.Tokens.invisible:
                    it.PruneChildren()
                    continue
                purpose = str(imageable.GetPurposeAttr().Get() or "default")
                if purpose not in self.options.purposes:
                    it.PruneChildren()
                    continue
            if prim.IsA(UsdGeom.PointInstancer):
                it.PruneChildren()
            yield prim

    def collect(self, root: Usd.Prim, correction: np.ndarray) -> None:
        """Every gprim under root; `correction` (row-vector) maps the prims' stage-world placement to
        where they really are (identity, or a point instance's placement)."""
        for prim in self.prims(root):
            if prim.IsA(UsdGeom.PointInstancer):
                self.instancer(prim, correction)
            elif prim.IsA(UsdGeom.Mesh) or prim.GetTypeName() in GPRIM_TYPES:
                self.add(prim, correction)

    def instancer(self, prim: Usd.Prim, correction: np.ndarray) -> None:
        pi = UsdGeom.PointInstancer(prim)
        targets = pi.GetPrototypesRel().GetForwardedTargets()
        protos = [self.stage.GetPrimAtPath(p) for p in targets]
        for target, proto in zip(targets, protos, strict=True):
            if not proto:
                raise UsdSceneError(f"{_where(self.path, prim)}: prototype {target} does not exist")
        indices = _array(pi.GetProtoIndicesAttr(), np.int64)
        if len(indices) and (indices.min() < 0 or indices.max() >= len(protos)):
            raise UsdSceneError(f"{_where(self.path, prim)}: protoIndices name prototypes it does not have")
        xforms = np.asarray(
            pi.ComputeInstanceTransformsAtTime(
                _TIME, _TIME, UsdGeom.PointInstancer.IncludeProtoXform, UsdGeom.PointInstancer.IgnoreMask
            )
        ).reshape(-1, 4, 4)
        if len(xforms) != len(indices):
            raise UsdSceneError(f"{_where(self.path, prim)}: positions and protoIndices differ in length")
        if not np.isfinite(xforms).all():
            raise UsdSceneError(
                f"{_where(self.path, prim)}: instance transforms contain NaN or infinite values"
            )
        mask = list(pi.ComputeMaskAtTime(_TIME)) or [True] * len(indices)
        to_protos = [np.linalg.inv(self.world(p)) for p in protos]
        after = self.world(prim) @ correction
        for k, (proto_index, xf) in enumerate(zip(indices, xforms, strict=True)):
            if mask[k]:
                self.collect(protos[proto_index], to_protos[proto_index] @ xf @ after)

    def world(self, prim: Usd.Prim) -> np.ndarray:
        return np.asarray(self.xforms.GetLocalToWorldTransform(prim), dtype=float)

    def add(self, prim: Usd.Prim, correction: np.ndarray) -> None:
        surfaces = surfaces_of(prim)
        uv_name = next((sf.uv_primvar for sf, _ in surfaces if sf.texture), None)
        key_prim = prim.GetPrimInPrototype() if prim.IsInstanceProxy() else prim
        key = (str(key_prim.GetPath()), uv_name)
        if key not in self.local:
            if prim.IsA(UsdGeom.Mesh):
                self.local[key] = read_mesh(self.path, prim, uv_name)
            else:
                self.local[key] = read_gprim(self.path, prim)
        mesh = self.local[key]
        m = self.world(prim) @ correction @ self.to_world
        vertices = mesh.vertices @ m[:3, :3] + m[3, :3]
        faces = mesh.faces[:, ::-1] if np.linalg.det(m[:3, :3]) < 0 else mesh.faces
        for surface, polygons in surfaces:
            part = faces if polygons is None else faces[np.isin(mesh.polygon, polygons)]
            if len(part) == 0:
                continue
            if surface.texture and mesh.uv is None:
                surface = Surface(rgba=_primvar_colour(prim) or DEFAULT_RGBA)
            if polygons is None:
                self.group(surface).add(vertices, part, mesh.uv)
                continue
            used, local_faces = np.unique(part, return_inverse=True)
            uv = mesh.uv[used] if mesh.uv is not None else None
            self.group(surface).add(vertices[used], local_faces.reshape(-1, 3), uv)
        self.n_prims += 1

    def group(self, surface: Surface) -> _Group:
        return self.groups.setdefault(surface, _Group(surface))


def read_stage(path: str | Path, options: UsdOptions | None = None) -> trimesh.Scene:
    """The stage's visible geometry in MuJoCo's frame (z up, metres): one mesh per surface, coloured
    with a glTF material (textures embedded). Missing textures warn and fall back to a colour."""
    path = Path(path)
    options = options or UsdOptions()
    stage = open_stage(path)
    mpu, up = stage_frame(stage, options)
    reader = _Reader(path, stage, options, _stage_to_world(mpu, up))
    with usd_diagnostics(path):
        reader.collect(stage.GetPseudoRoot(), np.eye(4))
    if not reader.groups:
        raise UsdSceneError(f"{path}: no visible Mesh or {', '.join(GPRIM_TYPES)} prims")
    images: dict[str, Image.Image | None] = {}
    scene = trimesh.Scene()
    for k, group in enumerate(reader.groups.values()):
        scene.add_geometry(_group_mesh(path, group, images), geom_name=f"surface_{k:04d}")
    return scene


def _load_texture(path: Path, resolved: str, cache: dict[str, Image.Image | None]) -> Image.Image | None:
    if resolved not in cache:
        asset = Ar.GetResolver().OpenAsset(Ar.ResolvedPath(resolved)) if resolved else None
        image = None
        if asset is not None:
            try:
                image = Image.open(io.BytesIO(asset.GetBuffer())).convert("RGBA")
            except (OSError, ValueError):
                image = None
        if image is None:
            warnings.warn(
                f"{path}: texture {resolved!r} is missing or unreadable; using a flat colour", stacklevel=3
            )
        cache[resolved] = image
    return cache[resolved]


def _group_mesh(path: Path, group: _Group, images: dict[str, Image.Image | None]) -> trimesh.Trimesh:
    surface = group.surface
    vertices = np.vstack(group.vertices)
    faces = np.vstack(group.faces)
    image = _load_texture(path, surface.texture, images) if surface.texture else None
    rgba = surface.rgba if image is not None or not surface.texture else DEFAULT_RGBA
    material = trimesh.visual.material.PBRMaterial(
        baseColorFactor=np.round(np.asarray(rgba) * 255).astype(np.uint8),
        baseColorTexture=image,
        metallicFactor=0.0,
        roughnessFactor=1.0,
    )
    uv = np.vstack(group.uv) if image is not None else None
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return mesh


def usd_content_hash(path: Path, options: UsdOptions) -> str:
    """sha256 of every file the stage is made of (its layers, the layers they reference, textures),
    the names of those that are missing, and the options."""
    h = hashlib.sha256()
    h.update(json.dumps({"version": USD_CACHE_VERSION, **options.as_dict()}, sort_keys=True).encode())
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        layers, assets, unresolved = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(path)))
    except Tf.ErrorException as exc:
        raise UsdSceneError(f"{path}: not a readable USD stage: {str(exc).strip()}") from exc
    finally:
        delegate.TakeUncoalescedDiagnostics()
    files = {str(path.resolve())}
    files |= {re.sub(r"\[.*\]$", "", layer.realPath) for layer in layers if layer.realPath}
    files |= {re.sub(r"\[.*\]$", "", a) for a in assets}
    for name in sorted(files):
        h.update(name.encode())
        if Path(name).is_file():
            h.update(Path(name).read_bytes())
    h.update(json.dumps(sorted(map(str, unresolved))).encode())
    return h.hexdigest()


def export_stage_glb(path: str | Path, out: Path, options: UsdOptions | None = None) -> Path:
    """The stage as a glTF binary (y up, as glTF says), written atomically."""
    scene = read_stage(path, options)
    for geometry in scene.geometry.values():
        geometry.apply_transform(Z_UP_TO_Y_UP)
    return write_atomic(out, scene.export(file_type="glb"))


def _mesh_source(path: Path, options: UsdOptions) -> MeshSource:
    """The stage as the floor check names it: its up axis, and whether the stage declares it (read from
    the root layer's metadata, without composing the stage again)."""
    if options.up_axis is not None:
        return MeshSource(path, options.up_axis)
    layer = Sdf.Layer.FindOrOpen(str(path))  # held: its specs expire with it
    if layer.pseudoRoot.HasInfo(UsdGeom.Tokens.upAxis):
        return MeshSource(path, str(layer.pseudoRoot.GetInfo(UsdGeom.Tokens.upAxis)).lower(), declared=True)
    return MeshSource(path, str(UsdGeom.GetFallbackUpAxis()).lower())


def load_usd_scene(
    path: str | Path,
    scene_id: str | None = None,
    *,
    meters_per_unit: float | None = None,
    up_axis: str | None = None,
    purposes: tuple[str, ...] = DEFAULT_PURPOSES,
    cache_dir: str | Path | None = None,
) -> Scene:
    """A Scene of a USD stage. With a cache dir the stage's glb is kept under
    cache_dir/usd-v1/<content hash>/ and its conversion under cache_dir/mesh-v1/, both reused while
    no file of the stage changes."""
    path = Path(path)
    options = UsdOptions(meters_per_unit, up_axis.lower() if up_axis else None, tuple(purposes))
    if cache_dir is not None:
        glb = Path(cache_dir) / USD_CACHE_VERSION / usd_content_hash(path, options) / "scene.glb"
    else:
        glb = Path(tempfile.mkdtemp(prefix="legnav_usd_")) / "scene.glb"
    if not glb.is_file():
        export_stage_glb(path, glb, options)
    source = _mesh_source(path, options)
    try:
        return load_mesh_scene(
            glb, scene_id=scene_id or path.name, up_axis="y", cache_dir=cache_dir, source=source
        )
    except InputError as exc:  # the mesh pipeline's word on the stage's geometry, told of the stage
        raise UsdSceneError(exc.message.replace(str(glb), str(path)), exc.fix) from exc
