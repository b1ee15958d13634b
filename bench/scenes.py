"""Mesh-scene conversion speed: a 500k-triangle apartment mesh, converted cold and loaded from cache.

python -m bench.scenes [--triangles N] [--seed S]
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

from scenes.apartment import generate_apartment
from scenes.frames import Z_UP_TO_Y_UP
from scenes.glb import box_mesh
from scenes.mesh_scene import load_mesh_scene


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


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--triangles", type=int, default=500_000)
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
    }
    print(f"mesh: {triangles} triangles (apartment seed {args.seed})")
    print(f"convert (cold cache, 1 core): {convert_s:.2f} s")
    print(f"load from cache:              {cache_s:.3f} s")
    print(f"MjSpec build + compile:       {compile_s:.2f} s")
    print(f"collision boxes: {result['collision_boxes']}, floor boxes: {result['floor_boxes']}")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()
