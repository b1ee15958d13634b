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
import math
import tempfile
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from scenes.frames import Y_UP_TO_Z_UP
from scenes.mjcf import GROUP_COLLISION_ONLY, GROUP_VISUAL, new_scene_spec
from scenes.navgrid import GRID_RESOLUTION_M, ROBOT_RADIUS_M, NavGrid
from scenes.scene import Scene
from scenes.semantic import SemanticObject

MESH_CACHE_VERSION = "mesh-v1"
VOXEL_M = GRID_RESOLUTION_M  # voxels and grid cells coincide, so the grid reads the voxels directly
OBSTACLE_BOTTOM_M = 0.03  # above the floor: lower bumps are floor, not obstacles
OBSTACLE_TOP_M = 1.5  # voxelised up to here above the floor (the robot is about 0.4 m tall)
NAV_OBSTACLE_TOP_M = 1.0  # anything up to this height blocks the navigation grid
WALL_MIN_HEIGHT_M = 1.4  # a collision box at least this tall is called a wall
WALKABLE_NORMAL_Z = math.cos(math.radians(20))
FLOOR_BIN_M = 0.02
FLOOR_BOX_THICKNESS_M = 0.1
UP_AXES = ("y", "z")


def default_up_axis(path: Path) -> str:
    """glTF is y-up by its specification; obj and ply carry no convention and must be told."""
    if path.suffix.lower() in (".glb", ".gltf"):
        return "y"
    raise ValueError(f"{path}: {path.suffix} files do not say which axis is up: pass up_axis='y' or 'z'")


def content_hash(path: Path, options: dict) -> str:
    """sha256 of the mesh bytes (and of the buffers and images a .gltf refers to) and the options."""
    h = hashlib.sha256()
    h.update(json.dumps({"version": MESH_CACHE_VERSION, **options}, sort_keys=True).encode())
    h.update(path.read_bytes())
    if path.suffix.lower() == ".gltf":
        doc = json.loads(path.read_text())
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


def convert_mesh(path: Path, up_axis: str, out_dir: Path) -> dict:
    """The expensive part: everything a Scene needs, as arrays, written to out_dir."""
    loaded = trimesh.load(path, force="scene")
    transform = Y_UP_TO_Z_UP if up_axis == "y" else np.eye(4)
    parts = _visual_parts(loaded, transform, out_dir / "textures")
    if not parts:
        raise ValueError(f"{path}: no triangles")
    whole = trimesh.Trimesh(
        np.vstack([p["vertices"] for p in parts]).astype(float),
        np.vstack([p["faces"] + off for p, off in zip(parts, _offsets(parts), strict=True)]),
        process=False,
    )
    normals_z = whole.face_normals[:, 2]
    areas = whole.area_faces
    centroids_z = whole.triangles_center[:, 2]
    up = normals_z > WALKABLE_NORMAL_Z
    if not up.any():
        raise ValueError(f"{path}: no upward-facing surface to walk on (is up_axis={up_axis!r} right?)")
    bins = np.floor(centroids_z[up] / FLOOR_BIN_M).astype(int)
    uniq, inv = np.unique(bins, return_inverse=True)
    floor_bin = uniq[int(np.argmax(np.bincount(inv, weights=areas[up])))]
    in_bin = up & (np.floor(centroids_z / FLOOR_BIN_M).astype(int) == floor_bin)
    floor_z = float(np.average(centroids_z[in_bin], weights=areas[in_bin]))

    res = VOXEL_M
    lo_xy = whole.bounds[0, :2]
    hi_xy = whole.bounds[1, :2]
    shape = (int(math.ceil((hi_xy[1] - lo_xy[1]) / res)) + 1, int(math.ceil((hi_xy[0] - lo_xy[0]) / res)) + 1)
    floor_faces = up & (np.abs(centroids_z - floor_z) < 0.05)
    floor_pts = _surface_points(whole, floor_faces, res / 2)
    floor_mask = np.zeros(shape, dtype=bool)
    fi = _cells(floor_pts, lo_xy, res, shape)
    floor_mask[fi[:, 1], fi[:, 0]] = True

    z0, z1 = floor_z + OBSTACLE_BOTTOM_M, floor_z + OBSTACLE_TOP_M
    tri_z = whole.triangles[:, :, 2]
    band_faces = (tri_z.max(axis=1) >= z0) & (tri_z.min(axis=1) <= z1)
    pts = _surface_points(whole, band_faces, res / 2)
    pts = pts[(pts[:, 2] >= z0) & (pts[:, 2] <= z1)]
    nz = int(math.ceil((z1 - z0) / res))
    occ = np.zeros((*shape, nz), dtype=bool)
    ci = _cells(pts, lo_xy, res, shape)
    iz = np.clip(((pts[:, 2] - z0) / res).astype(int), 0, nz - 1)
    occ[ci[:, 1], ci[:, 0], iz] = True

    boxes = _merge_voxels(occ, lo_xy, z0, res)
    nav_layers = int(math.ceil((NAV_OBSTACLE_TOP_M - OBSTACLE_BOTTOM_M) / res))
    obstacle = occ[:, :, :nav_layers].any(axis=2)
    floor_rects = _greedy_rectangles(floor_mask)
    floor_boxes = np.array(
        [
            [
                lo_xy[0] + (c0 - 0.5) * res,
                lo_xy[1] + (r0 - 0.5) * res,
                lo_xy[0] + (c1 - 0.5) * res,
                lo_xy[1] + (r1 - 0.5) * res,
            ]
            for r0, c0, r1, c1 in floor_rects
        ],
        dtype=float,
    ).reshape(-1, 4)
    arrays = {
        "floor_z": np.array(floor_z),
        "origin_xy": lo_xy.astype(float),
        "bounds_xy": np.array([lo_xy, hi_xy], dtype=float),
        "floor_mask": floor_mask,
        "obstacle_mask": obstacle,
        "boxes": boxes,
        "floor_boxes": floor_boxes,
        "n_triangles": np.array(len(whole.faces)),
    }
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
) -> Scene:
    """A Scene of a mesh file. With a cache dir, the conversion is stored under
    cache_dir/mesh-v1/<content hash>/ and reused while the file's bytes do not change."""
    path = Path(path)
    up_axis = up_axis or default_up_axis(path)
    if up_axis not in UP_AXES:
        raise ValueError(f"up_axis must be one of {UP_AXES}, got {up_axis!r}")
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
        data = convert_mesh(path, up_axis, out_dir)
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
