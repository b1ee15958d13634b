"""Scene meshes (glb, gltf, obj, ply) to MuJoCo, with a navigation grid, cached by content hash.

Rendering uses the mesh itself (non-colliding geoms, group 1, with the materials' colours and base
textures). Collision is separate, because MuJoCo collides a mesh as its convex hull and a room is
not convex: the band from the floor up to OBSTACLE_TOP_M is voxelised at VOXEL_M from the surface,
voxel columns are cut into vertical runs and runs of equal height are merged greedily into boxes
(group 3). The boxes lie within one voxel (5 cm) of the surface, which keeps thin walls and doorways
exact to the voxel, and box-box contacts are MuJoCo's cheapest and most robust. The floor is boxes
under the detected walkable surface, at its height.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from scenes.errors import Fix, InputError
from scenes.frames import UP_AXES, Y_UP_TO_Z_UP
from scenes.mjcf import GROUP_COLLISION_ONLY, GROUP_VISUAL, new_scene_spec
from scenes.navgrid import GRID_RESOLUTION_M, ROBOT_RADIUS_M, NavGrid
from scenes.scene import Scene
from scenes.semantic import SemanticObject

log = logging.getLogger(__name__)

MESH_CACHE_VERSION = "mesh-v1"
VOXEL_M = GRID_RESOLUTION_M  # voxels and grid cells coincide, so the grid reads the voxels directly
OBSTACLE_BOTTOM_M = 0.03  # above the floor: lower bumps are floor, not obstacles
OBSTACLE_TOP_M = 1.5  # voxelised up to here above the floor (the robot is about 0.4 m tall)
NAV_OBSTACLE_TOP_M = 1.0  # anything up to this height blocks the navigation grid
WALL_MIN_HEIGHT_M = 1.4  # a collision box at least this tall is called a wall
WALKABLE_NORMAL_Z = math.cos(math.radians(20))
FLOOR_BIN_M = 0.02
FLOOR_BOX_THICKNESS_M = 0.1
FLOOR_FACE_TOLERANCE_M = 0.05  # upward triangles this close to the floor height are floor
BELOW_MARGIN_M = 0.2  # a floor slab's underside and skirting are not "below the floor"
MAX_BELOW_FLOOR_FRACTION = 0.75  # a house of two storeys may have one below its largest floor
MAX_WALL_TO_FLOOR_AREA = 2.0
MIN_FLOOR_FOOTPRINT_FRACTION = 0.1


def default_up_axis(path: Path) -> str:
    """glTF is y-up by its specification; obj and ply carry no convention and must be told."""
    if path.suffix.lower() in (".glb", ".gltf"):
        return "y"
    raise InputError(f"{path}: {path.suffix} files do not say which axis is up", Fix("up_axis", UP_AXES))


def content_hash(path: Path, options: dict) -> str:
    """sha256 of the mesh bytes (and of the buffers and images a .gltf refers to) and the options."""
    h = hashlib.sha256()
    h.update(json.dumps({"version": MESH_CACHE_VERSION, **options}, sort_keys=True).encode())
    h.update(path.read_bytes())
    if path.suffix.lower() == ".gltf":
        try:
            doc = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InputError(f"{path}: cannot read as a .gltf mesh (not JSON: {exc})") from exc
        for item in [*doc.get("buffers", []), *doc.get("images", [])]:
            uri = item.get("uri", "")
            if uri and not uri.startswith("data:") and (path.parent / uri).is_file():
                h.update((path.parent / uri).read_bytes())
    return h.hexdigest()


def _greedy_rectangles(mask: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Cover a 2-D boolean mask with disjoint rectangles (r0, c0, r1, c1): row runs grown downwards."""
    used = np.zeros_like(mask)
    rects = []
    h = mask.shape[0]
    for r in range(h):
        row = mask[r] & ~used[r]
        if not row.any():
            continue
        padded = np.concatenate([[False], row, [False]])
        edges = np.flatnonzero(padded[1:] != padded[:-1])
        for c0, c1 in zip(edges[::2], edges[1::2], strict=True):
            r1 = r + 1
            while r1 < h and mask[r1, c0:c1].all() and not used[r1, c0:c1].any():
                r1 += 1
            used[r:r1, c0:c1] = True
            rects.append((r, int(c0), r1, int(c1)))
    return rects


def _surface_points(mesh: trimesh.Trimesh, face_mask: np.ndarray, spacing_m: float) -> np.ndarray:
    """Points on the selected faces no farther apart than spacing_m: a barycentric lattice per
    triangle, fine enough for its longest edge (triangles grouped by lattice size, vectorised)."""
    tris = mesh.triangles[face_mask]
    if len(tris) == 0:
        return np.zeros((0, 3))
    edges = np.linalg.norm(tris - np.roll(tris, 1, axis=1), axis=2).max(axis=1)
    steps = np.maximum(1, np.ceil(edges / spacing_m).astype(int))
    out = []
    for n in np.unique(steps):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = (i + j) <= n
        a, b = i[keep] / n, j[keep] / n
        weights = np.stack([1.0 - a - b, a, b], axis=1)  # (P, 3)
        out.append(np.einsum("pk,tkd->tpd", weights, tris[steps == n]).reshape(-1, 3))
    return np.vstack(out)


def _visual_parts(scene: trimesh.Scene, transform: np.ndarray, tex_dir: Path) -> list[dict]:
    parts = []
    for k, mesh in enumerate(scene.dump()):
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            continue
        mesh = mesh.copy()
        mesh.apply_transform(transform)
        part = {
            "vertices": mesh.vertices.astype(np.float32),
            "faces": mesh.faces.astype(np.int32),
            "rgba": [0.7, 0.7, 0.7, 1.0],
        }
        vis = mesh.visual
        if isinstance(vis, trimesh.visual.TextureVisuals):
            mat = vis.material
            colour = getattr(mat, "baseColorFactor", None)
            if colour is None:
                colour = getattr(mat, "main_color", None)
            if colour is not None:
                part["rgba"] = (np.asarray(colour, dtype=float)[:4] / 255.0).tolist()
            image = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
            if image is not None and vis.uv is not None and len(vis.uv) == len(mesh.vertices):
                tex_dir.mkdir(parents=True, exist_ok=True)
                tex_path = tex_dir / f"tex_{k:04d}.png"
                image.convert("RGB").save(tex_path)
                uv = np.asarray(vis.uv, dtype=np.float32).copy()
                uv[:, 1] = 1.0 - uv[:, 1]  # trimesh gives OpenGL (bottom-left) uv, MuJoCo reads top-left
                part["uv"] = uv
                part["texture"] = tex_path.name
        else:
            part["rgba"] = (np.asarray(vis.main_color, dtype=float)[:4] / 255.0).tolist()
        parts.append(part)
    return parts


@dataclass(frozen=True)
class GridFrame:
    """The voxel / grid cells of a mesh's xy bounds: cell (iy, ix) is centred at origin + (ix, iy) * res."""

    lo_xy: np.ndarray
    hi_xy: np.ndarray
    shape: tuple[int, int]  # (rows along y, columns along x)

    @classmethod
    def of(cls, mesh: trimesh.Trimesh, res: float) -> GridFrame:
        lo, hi = mesh.bounds[0, :2], mesh.bounds[1, :2]
        shape = (int(math.ceil((hi[1] - lo[1]) / res)) + 1, int(math.ceil((hi[0] - lo[0]) / res)) + 1)
        return cls(lo, hi, shape)


@dataclass(frozen=True)
class FloorStats:
    """What the floor check weighs: a floor lies under most of a scene, covers much of its footprint
    and is its largest flat surface; a wall taken for the floor (a wrong up axis) fails one of these."""

    floor_z_m: float
    floor_area_m2: float
    footprint_m2: float  # the mesh's xy bounding box
    below_fraction: float  # of the mesh's area, more than BELOW_MARGIN_M under the floor
    largest_wall_m2: float  # the largest vertical plane (axis-aligned, binned like the floor)


def read_mesh(path: Path) -> trimesh.Scene:
    """The file as a trimesh scene; an empty, truncated or corrupt file is an InputError naming it."""
    if path.stat().st_size == 0:
        raise InputError(f"{path}: empty file (0 bytes), not a mesh")
    try:
        return trimesh.load(path, force="scene")
    except Exception as exc:  # noqa: BLE001 - trimesh's readers raise many types; each means unreadable
        reason = f"{type(exc).__name__}: {exc}"
        raise InputError(f"{path}: cannot read as a {path.suffix} mesh ({reason})") from exc


def _whole_mesh(parts: list[dict]) -> trimesh.Trimesh:
    """All visual parts as one triangle soup (z up), for the floor and the collision voxels."""
    return trimesh.Trimesh(
        np.vstack([p["vertices"] for p in parts]).astype(float),
        np.vstack([p["faces"] + off for p, off in zip(parts, _offsets(parts), strict=True)]),
        process=False,
    )


@dataclass(frozen=True)
class MeshSource:
    """How the floor check names what the user gave: the file (a USD stage, for the glb made of it), the
    up axis it was read with, and whether that axis is the file's own declaration (a USD stage's upAxis),
    in which case a missing floor is the geometry's and no other axis is suggested."""

    path: Path
    up_axis: str
    declared: bool = False

    def no_floor(self, finding: str) -> InputError:
        """The error for a mesh without a floor: what was found, and the other axis unless declared."""
        if self.declared:
            return InputError(
                f"{self.path}: no floor found: {finding}; the file declares up axis "
                f"{self.up_axis.upper()}, so it holds no floor to walk on (a room's floor is its largest "
                "flat surface)"
            )
        return InputError(
            f"{self.path}: no floor found with up axis {self.up_axis!r}: {finding}",
            Fix("up_axis", _other_axis(self.up_axis)),
        )


def find_floor_z(whole: trimesh.Trimesh, source: MeshSource) -> float:
    """The most common height among upward triangles (area-weighted, FLOOR_BIN_M bins), refined to the
    area-weighted mean height of the triangles in that bin."""
    centroids_z = whole.triangles_center[:, 2]
    areas = whole.area_faces
    up = whole.face_normals[:, 2] > WALKABLE_NORMAL_Z
    if not up.any():
        raise source.no_floor("no upward-facing surface to walk on")
    bins = np.floor(centroids_z[up] / FLOOR_BIN_M).astype(int)
    uniq, inv = np.unique(bins, return_inverse=True)
    floor_bin = uniq[int(np.argmax(np.bincount(inv, weights=areas[up])))]
    in_bin = up & (np.floor(centroids_z / FLOOR_BIN_M).astype(int) == floor_bin)
    return float(np.average(centroids_z[in_bin], weights=areas[in_bin]))


def _floor_faces(whole: trimesh.Trimesh, floor_z: float) -> np.ndarray:
    up = whole.face_normals[:, 2] > WALKABLE_NORMAL_Z
    return up & (np.abs(whole.triangles_center[:, 2] - floor_z) < FLOOR_FACE_TOLERANCE_M)


def _largest_wall_m2(whole: trimesh.Trimesh) -> float:
    """The area of the largest plane facing along x or y (faces binned by offset like the floor)."""
    best = 0.0
    for axis in (0, 1):
        side = np.abs(whole.face_normals[:, axis]) > WALKABLE_NORMAL_Z
        if side.any():
            bins = np.floor(whole.triangles_center[side, axis] / FLOOR_BIN_M).astype(int)
            _, inv = np.unique(bins, return_inverse=True)
            best = max(best, float(np.bincount(inv, weights=whole.area_faces[side]).max()))
    return best


def floor_stats(whole: trimesh.Trimesh, floor_z: float) -> FloorStats:
    areas = whole.area_faces
    size = whole.bounds[1, :2] - whole.bounds[0, :2]
    below = whole.triangles_center[:, 2] < floor_z - BELOW_MARGIN_M
    return FloorStats(
        floor_z_m=floor_z,
        floor_area_m2=float(areas[_floor_faces(whole, floor_z)].sum()),
        footprint_m2=float(size[0] * size[1]),
        below_fraction=float(areas[below].sum() / areas.sum()),
        largest_wall_m2=_largest_wall_m2(whole),
    )


def check_floor(stats: FloorStats, source: MeshSource) -> None:
    """Refuse a floor that cannot be one (with the numbers, and the other up axis unless the file declares
    its own); warn when it covers little of the footprint (scans often carry stray triangles that widen
    the bounds)."""
    candidate = f"the largest upward surface, at z = {stats.floor_z_m:.2f} m,"
    if stats.below_fraction > MAX_BELOW_FLOOR_FRACTION:
        raise source.no_floor(
            f"{candidate} has {100 * stats.below_fraction:.0f}% of the mesh's area below it"
        )
    if stats.largest_wall_m2 > MAX_WALL_TO_FLOOR_AREA * stats.floor_area_m2:
        raise source.no_floor(
            f"{candidate} is {stats.floor_area_m2:.1f} m^2, but a vertical surface is "
            f"{stats.largest_wall_m2:.1f} m^2"
        )
    if stats.floor_area_m2 < MIN_FLOOR_FOOTPRINT_FRACTION * stats.footprint_m2:
        hint = (
            ""
            if source.declared
            else f"; if walls appear as floor, try up axis {_other_axis(source.up_axis)[0]!r}"
        )
        log.warning(
            "%s: the floor found at z = %.2f m covers %.1f m^2 of a %.1f m^2 footprint (%.0f%%)%s",
            source.path,
            stats.floor_z_m,
            stats.floor_area_m2,
            stats.footprint_m2,
            100 * stats.floor_area_m2 / max(stats.footprint_m2, 1e-12),
            hint,
        )


def _other_axis(up_axis: str) -> tuple[str, ...]:
    return tuple(a for a in UP_AXES if a != up_axis)


def _floor_mask(whole: trimesh.Trimesh, floor_z: float, frame: GridFrame) -> np.ndarray:
    """Grid cells under the floor's triangles (sampled at half a cell)."""
    floor_pts = _surface_points(whole, _floor_faces(whole, floor_z), VOXEL_M / 2)
    mask = np.zeros(frame.shape, dtype=bool)
    fi = _cells(floor_pts, frame.lo_xy, VOXEL_M, frame.shape)
    mask[fi[:, 1], fi[:, 0]] = True
    return mask


def _band_occupancy(whole: trimesh.Trimesh, floor_z: float, frame: GridFrame) -> np.ndarray:
    """(rows, cols, layers) voxels of the surface between OBSTACLE_BOTTOM_M and OBSTACLE_TOP_M above
    the floor."""
    res = VOXEL_M
    z0, z1 = floor_z + OBSTACLE_BOTTOM_M, floor_z + OBSTACLE_TOP_M
    tri_z = whole.triangles[:, :, 2]
    band_faces = (tri_z.max(axis=1) >= z0) & (tri_z.min(axis=1) <= z1)
    pts = _surface_points(whole, band_faces, res / 2)
    pts = pts[(pts[:, 2] >= z0) & (pts[:, 2] <= z1)]
    nz = int(math.ceil((z1 - z0) / res))
    occ = np.zeros((*frame.shape, nz), dtype=bool)
    ci = _cells(pts, frame.lo_xy, res, frame.shape)
    iz = np.clip(((pts[:, 2] - z0) / res).astype(int), 0, nz - 1)
    occ[ci[:, 1], ci[:, 0], iz] = True
    return occ


def _floor_boxes(floor_mask: np.ndarray, lo_xy: np.ndarray) -> np.ndarray:
    """(N, 4) [xmin, ymin, xmax, ymax] rectangles covering the floor cells."""
    res = VOXEL_M
    return np.array(
        [
            [
                lo_xy[0] + (c0 - 0.5) * res,
                lo_xy[1] + (r0 - 0.5) * res,
                lo_xy[0] + (c1 - 0.5) * res,
                lo_xy[1] + (r1 - 0.5) * res,
            ]
            for r0, c0, r1, c1 in _greedy_rectangles(floor_mask)
        ],
        dtype=float,
    ).reshape(-1, 4)


def _write_conversion(out_dir: Path, arrays: dict, parts: list[dict]) -> dict:
    """scene.npz (the arrays and each part's vertices, faces, uv) and meta.json (colours, textures)."""
    arrays = dict(arrays)
    meta = {"parts": []}
    for k, p in enumerate(parts):
        arrays[f"v{k}"] = p["vertices"]
        arrays[f"f{k}"] = p["faces"]
        if "uv" in p:
            arrays[f"uv{k}"] = p["uv"]
        meta["parts"].append({"rgba": p["rgba"], "texture": p.get("texture")})
    out_dir.mkdir(parents=True, exist_ok=True)
    np.savez(out_dir / "scene.npz", **arrays)
    (out_dir / "meta.json").write_text(json.dumps(meta))
    return {**arrays, "meta": meta}


def convert_mesh(path: Path, up_axis: str, out_dir: Path, source: MeshSource | None = None) -> dict:
    """The expensive part: everything a Scene needs, as arrays, written to out_dir; `source` says how the
    floor check names the file (by default the file itself, read with up_axis)."""
    source = source or MeshSource(path, up_axis)
    transform = Y_UP_TO_Z_UP if up_axis == "y" else np.eye(4)
    parts = _visual_parts(read_mesh(path), transform, out_dir / "textures")
    if not parts:
        raise InputError(f"{path}: no triangles in the file")
    whole = _whole_mesh(parts)
    floor_z = find_floor_z(whole, source)
    check_floor(floor_stats(whole, floor_z), source)
    frame = GridFrame.of(whole, VOXEL_M)
    occ = _band_occupancy(whole, floor_z, frame)
    z0 = floor_z + OBSTACLE_BOTTOM_M
    nav_layers = int(math.ceil((NAV_OBSTACLE_TOP_M - OBSTACLE_BOTTOM_M) / VOXEL_M))
    floor_mask = _floor_mask(whole, floor_z, frame)
    arrays = {
        "floor_z": np.array(floor_z),
        "origin_xy": frame.lo_xy.astype(float),
        "bounds_xy": np.array([frame.lo_xy, frame.hi_xy], dtype=float),
        "floor_mask": floor_mask,
        "obstacle_mask": occ[:, :, :nav_layers].any(axis=2),
        "boxes": _merge_voxels(occ, frame.lo_xy, z0, VOXEL_M),
        "floor_boxes": _floor_boxes(floor_mask, frame.lo_xy),
        "n_triangles": np.array(len(whole.faces)),
    }
    return _write_conversion(out_dir, arrays, parts)


def _offsets(parts: list[dict]) -> list[int]:
    out, n = [], 0
    for p in parts:
        out.append(n)
        n += len(p["vertices"])
    return out


def _cells(pts: np.ndarray, lo_xy: np.ndarray, res: float, shape: tuple[int, int]) -> np.ndarray:
    """(N, 2) (ix, iy) cell of each point (cell centres at lo_xy + k * res)."""
    c = np.floor((pts[:, :2] - lo_xy) / res + 0.5).astype(int)
    c[:, 0] = np.clip(c[:, 0], 0, shape[1] - 1)
    c[:, 1] = np.clip(c[:, 1], 0, shape[0] - 1)
    return c


def _merge_voxels(occ: np.ndarray, lo_xy: np.ndarray, z0: float, res: float) -> np.ndarray:
    """(N, 6) boxes [xmin, ymin, zmin, xmax, ymax, zmax]: vertical runs per column, then runs of
    the same extent merged over rectangles of columns."""
    padded = np.concatenate(
        [np.zeros((*occ.shape[:2], 1), bool), occ, np.zeros((*occ.shape[:2], 1), bool)], axis=2
    )
    d = np.diff(padded.astype(np.int8), axis=2)
    sy, sx, sz = np.nonzero(d == 1)
    ey, ex, ez = np.nonzero(d == -1)
    runs = np.stack([sz, ez], axis=1)
    keys, inverse = np.unique(runs, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    boxes = []
    for k, (za, zb) in enumerate(keys):
        sel = inverse == k
        ys, xs = sy[sel], sx[sel]
        ymin, xmin = ys.min(), xs.min()
        mask = np.zeros((ys.max() - ymin + 1, xs.max() - xmin + 1), dtype=bool)
        mask[ys - ymin, xs - xmin] = True
        for r0, c0, r1, c1 in _greedy_rectangles(mask):
            boxes.append(
                [
                    lo_xy[0] + (xmin + c0 - 0.5) * res,
                    lo_xy[1] + (ymin + r0 - 0.5) * res,
                    z0 + za * res,
                    lo_xy[0] + (xmin + c1 - 0.5) * res,
                    lo_xy[1] + (ymin + r1 - 0.5) * res,
                    z0 + zb * res,
                ]
            )
    return np.array(boxes, dtype=float).reshape(-1, 6)


def _box_object(name: str, category: str, b: np.ndarray) -> SemanticObject:
    centre = tuple(float(v) for v in (b[:3] + b[3:]) / 2)
    half = tuple(float(v) for v in (b[3:] - b[:3]) / 2)
    return SemanticObject(name=name, category=category, colour="", room="", centre=centre, half_size=half)


def load_mesh_scene(
    path: str | Path,
    scene_id: str | None = None,
    up_axis: str | None = None,
    cache_dir: str | Path | None = None,
    source: MeshSource | None = None,
) -> Scene:
    """A Scene of a mesh file. With a cache dir, the conversion is stored under
    cache_dir/mesh-v1/<content hash>/ and reused while the file's bytes do not change. `source`: how
    the floor check names the file, where it was made from another (scenes.usd_scene)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such mesh file" if not path.exists() else f"{path}: not a file")
    up_axis = up_axis or default_up_axis(path)
    if up_axis not in UP_AXES:
        raise InputError(f"{path}: unknown up axis {up_axis!r}", Fix("up_axis", UP_AXES))
    options = {"up_axis": up_axis, "voxel_m": VOXEL_M, "robot_radius_m": ROBOT_RADIUS_M}
    key = content_hash(path, options)
    out_dir = (
        Path(cache_dir) / MESH_CACHE_VERSION / key
        if cache_dir is not None
        else Path(tempfile.mkdtemp(prefix="legnav_mesh_"))
    )
    if (out_dir / "scene.npz").is_file() and (out_dir / "meta.json").is_file():
        with np.load(out_dir / "scene.npz", allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
        data["meta"] = json.loads((out_dir / "meta.json").read_text())
    else:
        data = convert_mesh(path, up_axis, out_dir, source)
    return _scene_from_arrays(scene_id or path.name, data, out_dir, path)


def _scene_from_arrays(scene_id: str, data: dict, out_dir: Path, source: Path) -> Scene:
    floor_z = float(data["floor_z"])
    grid = NavGrid.from_masks(data["floor_mask"], data["obstacle_mask"], data["origin_xy"], VOXEL_M)
    structure = []
    for k, b in enumerate(data["boxes"]):
        tall = b[5] - b[2] >= WALL_MIN_HEIGHT_M - 1e-9
        structure.append(_box_object(f"collision_{k:05d}", "wall" if tall else "obstacle", b))
    floors = []
    for k, (x0, y0, x1, y1) in enumerate(data["floor_boxes"]):
        b = np.array([x0, y0, floor_z - FLOOR_BOX_THICKNESS_M, x1, y1, floor_z])
        floors.append(_box_object(f"floor_{k:05d}", "floor", b))
    meta = data["meta"]
    bounds = np.asarray(data["bounds_xy"], dtype=float)

    def make_spec() -> mujoco.MjSpec:
        spec = new_scene_spec(scene_id, bounds)
        for k, part in enumerate(meta["parts"]):
            mesh = spec.add_mesh(name=f"visual_{k:04d}")
            mesh.uservert = data[f"v{k}"].ravel().tolist()
            mesh.userface = data[f"f{k}"].ravel().tolist()
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            geom = spec.worldbody.add_geom(
                name=f"visual_{k:04d}",
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=f"visual_{k:04d}",
                rgba=list(part["rgba"]),
                contype=0,
                conaffinity=0,
                group=GROUP_VISUAL,
            )
            if part.get("texture"):
                mesh.usertexcoord = data[f"uv{k}"].ravel().tolist()
                tex = spec.add_texture(
                    name=f"tex_{k:04d}",
                    type=mujoco.mjtTexture.mjTEXTURE_2D,
                    file=str(out_dir / "textures" / part["texture"]),
                )
                mat = spec.add_material(name=f"mat_{k:04d}", rgba=list(part["rgba"]))
                mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
                geom.material = mat.name
        for obj in (*floors, *structure):
            g = spec.worldbody.add_geom(
                name=obj.name,
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=list(obj.half_size),
                pos=list(obj.centre),
                rgba=[0.5, 0.5, 0.5, 1.0],
                group=GROUP_COLLISION_ONLY,
            )
            g.contype = 1
            g.conaffinity = 1
        return spec

    return Scene(
        scene_id=scene_id,
        floor_height_m=floor_z,
        bounds_xy=bounds,
        grid=grid,
        objects=[],
        walkable_geom_names=frozenset(f.name for f in floors),
        glb_path=source if source.suffix.lower() == ".glb" else None,
        spec_factory=make_spec,
        structure=(*floors, *structure),
    )
