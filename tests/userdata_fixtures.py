"""A user's own VLN-CE data, built small: a room mesh in any format and up axis, a Habitat-style episode
file, and the `navsim` command run as the user runs it."""

from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import trimesh

from scenes.frames import Z_UP_TO_Y_UP, zup_to_yup

REPO = Path(__file__).resolve().parents[1]
ROOM_PARTS = (  # a 6 m x 6 m room, z up: floor slab, four 2.5 m walls, a table
    ([-3, -3, -0.1], [3, 3, 0]),
    ([-3, -3, 0], [3, -2.9, 2.5]),
    ([-3, 2.9, 0], [3, 3, 2.5]),
    ([-3, -3, 0], [-2.9, 3, 2.5]),
    ([2.9, -3, 0], [3, 3, 2.5]),
    ([0, 0, 0], [1, 0.6, 0.75]),
)


def box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return trimesh.creation.box(
        extents=hi - lo, transform=trimesh.transformations.translation_matrix((lo + hi) / 2)
    )


def room_mesh() -> trimesh.Trimesh:
    return trimesh.util.concatenate([box(lo, hi) for lo, hi in ROOM_PARTS])


def write_room(path: Path, file_up_axis: str = "y") -> Path:
    """The room as `path` (.glb, .gltf, .obj, .ply), stored with the given up axis."""
    mesh = room_mesh()
    if file_up_axis == "y":
        mesh.apply_transform(Z_UP_TO_Y_UP)
    path.parent.mkdir(parents=True, exist_ok=True)
    mesh.export(path)
    return path


def habitat_record(episode_id, scene_id: str, start_xy=(-1.5, -1.5), goal_xy=(1.5, -1.5)) -> dict:
    """An R2R VLN-CE record in Habitat's y-up frame, for MuJoCo (z-up) start and goal points on the floor."""
    to_h = lambda xy: zup_to_yup([xy[0], xy[1], 0.0]).tolist()  # noqa: E731
    return {
        "episode_id": episode_id,
        "trajectory_id": 1,
        "scene_id": scene_id,
        "start_position": to_h(start_xy),
        "start_rotation": [0.0, 0.0, 0.0, 1.0],
        "info": {"geodesic_distance": float(np.hypot(*np.subtract(goal_xy, start_xy)))},
        "goals": [{"position": to_h(goal_xy), "radius": 0.5}],
        "instruction": {"instruction_text": "Walk along the wall to the corner."},
        "reference_path": [to_h(start_xy), to_h(goal_xy)],
    }


def write_episodes(path: Path, records: list) -> Path:
    """A Habitat-style file: gzip'd JSON without a coordinate_convention field, as VLN-CE ships it."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(json.dumps({"episodes": records}).encode()))
    return path


def user_dataset(
    root: Path, scene_file: str = "rooms/room.glb", file_up_axis: str = "y"
) -> tuple[Path, Path]:
    """(episode file, scene root) of a Habitat-style layout: data/datasets/... and data/scene_datasets/."""
    scenes = root / "data" / "scene_datasets"
    write_room(scenes / scene_file, file_up_axis)
    episodes = write_episodes(
        root / "data" / "datasets" / "val_unseen.json.gz", [habitat_record(1, scene_file)]
    )
    return episodes, scenes


def dataset_missing_scenes(
    root: Path, episodes_of: dict[str, int], present: str | None = None
) -> tuple[Path, Path]:
    """(episode file, scene root) whose scene ids (`episodes_of`: id -> its episode count) name files the
    root does not hold, as a real split downloaded without its meshes; `present`, if given, is the scene
    id of one more episode, whose room is there."""
    scenes = root / "data" / "scene_datasets"
    scenes.mkdir(parents=True, exist_ok=True)
    scene_ids = [sid for sid, n in episodes_of.items() for _ in range(n)]
    if present is not None:
        write_room(scenes / present)
        scene_ids.append(present)
    records = [habitat_record(i, sid) for i, sid in enumerate(scene_ids, start=1)]
    return write_episodes(root / "data" / "datasets" / "val_unseen.json.gz", records), scenes


def run_navsim(*args: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    """`python -m navsim ARGS` in a child process, with this tree first on its path and its own cache."""
    child_env = {k: v for k, v in os.environ.items() if k != "NAVSIM_DEBUG"}
    child_env.update({"PYTHONPATH": str(REPO), "LEGNAV_CACHE": str(cwd / "cache"), **(env or {})})
    return subprocess.run(
        [sys.executable, "-m", "navsim", *args],
        cwd=cwd,
        env=child_env,
        capture_output=True,
        text=True,
        timeout=300,
    )
