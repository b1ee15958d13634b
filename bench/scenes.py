"""Scene conversion speed: a 500k-triangle apartment mesh (glb) and a 500k-triangle USD stage whose
furniture is instanced, each converted cold and loaded from cache.

python -m bench.scenes [--triangles N] [--usd-triangles N] [--seed S]
Pins itself to one CPU core. Prints the figures, then one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from pxr import Gf, Sdf, Usd, UsdGeom

from scenes.apartment import generate_apartment
from scenes.frames import Z_UP_TO_Y_UP
from scenes.glb import box_mesh
from scenes.mesh_scene import load_mesh_scene
from scenes.mjcf import object_rgb
from scenes.usd_scene import load_usd_scene


def dense_apartment_glb(seed: int, min_triangles: int, path: Path) -> int:
    """The apartment's boxes as one glb, subdividing the coarsest meshes until it has enough faces."""
    apt = generate_apartment(seed)
    meshes = [box_mesh(o) for o in (*apt.floors, *apt.walls, *apt.objects)]
    total = sum(len(m.faces) for m in meshes)
    while total < min_triangles:
        k = int(np.argmax([m.area / len(m.faces) for m in meshes]))
        colour = meshes[k].visual.face_colors[0]
        total -= len(meshes[k].faces)
        meshes[k] = meshes[k].subdivide()
        meshes[k].visual.face_colors = np.tile(colour, (len(meshes[k].faces), 1))
        total += len(meshes[k].faces)
    scene = trimesh.Scene()
    for i, m in enumerate(meshes):
        m.apply_transform(Z_UP_TO_Y_UP)
        scene.add_geometry(m, node_name=f"part_{i}")
    path.write_bytes(scene.export(file_type="glb"))
    return total


def _tessellated_unit_box(n: int) -> tuple[np.ndarray, np.ndarray]:
    """A unit cube centred at the origin, each side an n x n grid of quads: (points, quads)."""
    g = np.linspace(-0.5, 0.5, n + 1)
    u, v = np.meshgrid(g, g, indexing="ij")
    side = np.stack([u.ravel(), v.ravel(), np.full(u.size, 0.5)], axis=1)
    k = np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]
    quads = np.stack([k, k + n + 1, k + n + 2, k + 1], axis=-1).reshape(-1, 4)
    rotations = [np.eye(3)]
    rotations += [trimesh.transformations.rotation_matrix(a, ax)[:3, :3]
                  for a, ax in ((np.pi, [1, 0, 0]), (np.pi / 2, [1, 0, 0]), (-np.pi / 2, [1, 0, 0]),
                                (np.pi / 2, [0, 1, 0]), (-np.pi / 2, [0, 1, 0]))]  # fmt: skip
    points = np.vstack([side @ r.T for r in rotations])
    faces = np.vstack([quads + i * len(side) for i in range(len(rotations))])
    return points, faces


def dense_apartment_usd(seed: int, min_triangles: int, path: Path) -> int:
    """The apartment as a z-up USD stage in centimetres: floors and walls as box meshes, every piece
    of furniture an instanceable reference to one tessellated box, scaled and coloured per object."""
    apt = generate_apartment(seed)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    structure = (*apt.floors, *apt.walls)
    n = max(1, int(np.ceil(np.sqrt(max(0, min_triangles - 12 * len(structure)) / (12 * len(apt.objects))))))
    points, quads = _tessellated_unit_box(n)
    proto = UsdGeom.Mesh.Define(stage, "/Prototypes/box")
    stage.GetPrimAtPath("/Prototypes").SetSpecifier(Sdf.SpecifierClass)
    proto.CreatePointsAttr([Gf.Vec3f(*p) for p in points.tolist()])
    proto.CreateFaceVertexCountsAttr([4] * len(quads))
    proto.CreateFaceVertexIndicesAttr(quads.ravel().tolist())
    for k, obj in enumerate((*structure, *apt.objects)):
        xf = UsdGeom.Xform.Define(stage, f"/World/part_{k:04d}")
        xf.AddTranslateOp().Set(Gf.Vec3d(*(100.0 * np.array(obj.centre))))
        xf.AddRotateZOp().Set(float(np.degrees(obj.yaw_rad)))
        xf.AddScaleOp().Set(Gf.Vec3f(*(200.0 * np.array(obj.half_size))))
        UsdGeom.PrimvarsAPI(xf).CreatePrimvar(
            "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.constant
        ).Set([Gf.Vec3f(*object_rgb(obj))])
        if k < len(structure):
            mesh = UsdGeom.Mesh.Define(stage, f"/World/part_{k:04d}/box")
            b = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
            mesh.CreatePointsAttr([Gf.Vec3f(*p) for p in b.vertices.tolist()])
            mesh.CreateFaceVertexCountsAttr([3] * len(b.faces))
            mesh.CreateFaceVertexIndicesAttr(b.faces.ravel().tolist())
        else:
            xf.GetPrim().GetReferences().AddInternalReference("/Prototypes")
            xf.GetPrim().SetInstanceable(True)
    stage.Save()
    return 12 * len(structure) + 12 * n * n * len(apt.objects)


def _timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--triangles", type=int, default=500_000)
    ap.add_argument("--usd-triangles", type=int, default=500_000)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args(argv)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    with tempfile.TemporaryDirectory() as tmp:
        glb = Path(tmp) / "dense.glb"
        triangles = dense_apartment_glb(args.seed, args.triangles, glb)
        mesh_mb = round(glb.stat().st_size / 1e6, 1)
        cache = Path(tmp) / "cache"
        t0 = time.perf_counter()
        scene = load_mesh_scene(glb, cache_dir=cache)
        convert_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        cached = load_mesh_scene(glb, cache_dir=cache)
        cache_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        model = cached.make_spec().compile()
        compile_s = time.perf_counter() - t0
        usd = Path(tmp) / "dense.usd"
        usd_triangles = dense_apartment_usd(args.seed, args.usd_triangles, usd)
        usd_scene, usd_convert_s = _timed(load_usd_scene, usd, cache_dir=cache)
        _, usd_cache_s = _timed(load_usd_scene, usd, cache_dir=cache)
    result = {
        "triangles": triangles,
        "mesh_mb": mesh_mb,
        "convert_seconds": round(convert_s, 3),
        "cache_load_seconds": round(cache_s, 3),
        "spec_compile_seconds": round(compile_s, 3),
        "collision_boxes": sum(1 for o in scene.structure if o.category != "floor"),
        "floor_boxes": len(scene.walkable_geom_names),
        "model_geoms": int(model.ngeom),
        "free_cells": int(scene.grid.free.sum()),
        "usd_triangles": usd_triangles,
        "usd_convert_seconds": round(usd_convert_s, 3),
        "usd_cache_load_seconds": round(usd_cache_s, 3),
        "usd_free_cells": int(usd_scene.grid.free.sum()),
    }
    print(f"mesh: {triangles} triangles (apartment seed {args.seed})")
    print(f"convert (cold cache, 1 core): {convert_s:.2f} s")
    print(f"load from cache:              {cache_s:.3f} s")
    print(f"MjSpec build + compile:       {compile_s:.2f} s")
    print(f"collision boxes: {result['collision_boxes']}, floor boxes: {result['floor_boxes']}")
    print(f"USD stage: {usd_triangles} triangles, furniture instanced")
    print(f"USD convert (cold cache, 1 core): {usd_convert_s:.2f} s")
    print(f"USD load from cache:              {usd_cache_s:.3f} s")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.scenes")
