"""Datasets: episodes of one split plus the scenes they happen in, built on demand and cached.

Scene files (glb, semantic JSON, converted meshes) go to `~/.cache/legnav/scenes`, or to the
folder named by the environment variable LEGNAV_CACHE.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from scenes.apartment import GENERATOR_VERSION
from scenes.builtin import (
    BUILTIN_DIR,
    EPISODES_PER_SCENE,
    RXR_SPLIT,
    VAL_UNSEEN_SEED_START,
    builtin_scene,
    check_scene_id,
    split_episodes,
)
from scenes.episode import Episode
from scenes.errors import Fix, InputError
from scenes.frames import UP_AXES
from scenes.scene import Scene
from scenes.vlnce import RejectedEpisode, read_episodes, resolve_scene_path

CACHE_ENV = "LEGNAV_CACHE"
BUILTIN_SPLITS = ("val_seen", "val_unseen", RXR_SPLIT)
MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply")
USD_SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
SCENE_SUFFIXES = MESH_SUFFIXES + USD_SUFFIXES

_SCENES: dict[tuple[str, str], Scene] = {}


def cache_root() -> Path:
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else Path.home() / ".cache" / "legnav" / "scenes"


@dataclass(eq=False)
class Dataset:
    name: str
    split: str
    episodes: list[Episode]
    rejected: list[RejectedEpisode]
    scene_loader: Callable[[str], Scene] = field(repr=False)
    loader_key: str = field(repr=False, default="")
    #: why a scene id is not one of this dataset's scenes (None when it is), asked before loading one
    scene_check: Callable[[str], str | None] | None = field(repr=False, default=None)

    @property
    def scene_ids(self) -> list[str]:
        return sorted({e.scene_id for e in self.episodes})

    def scene(self, scene_id: str) -> Scene:
        """The scene of that id, built once per process."""
        key = (self.loader_key, scene_id)
        problem = self.scene_check(scene_id) if self.scene_check is not None else None
        if problem is not None:
            raise InputError(problem)
        if key not in _SCENES:
            _SCENES[key] = self.scene_loader(scene_id)
        return _SCENES[key]


def _builtin_loader() -> tuple[Callable[[str], Scene], str]:
    cache = cache_root() / GENERATOR_VERSION
    return (lambda sid: builtin_scene(sid, cache)), f"builtin:{cache}"


def find_scene_file(scene_root: str | Path, scene_id: str) -> Path:
    """The scene file of an id: the id as a path under the root if that file exists; else the same
    path with a USD suffix; else `<stem>/<stem>.usd` (NaVILA-Bench's matterport_usd layout, where
    the id `mp3d/<scene>/<scene>.glb` names `<scene>/<scene>.usd`), each USD suffix in the order of
    USD_SUFFIXES. Without any, the id's own path (which then does not exist)."""
    exact = resolve_scene_path(scene_root, scene_id)
    stem = Path(scene_id).stem
    base = scene_id[: len(scene_id) - len(Path(scene_id).suffix)]
    for rel in (base, f"{stem}/{stem}"):
        for suffix in USD_SUFFIXES if not exact.is_file() else ():
            candidate = resolve_scene_path(scene_root, rel + suffix)
            if candidate.is_file():
                return candidate
    return exact


def load_scene_file(
    path: Path, scene_id: str | None = None, cache_dir: Path | None = None, up_axis: str | None = None
) -> Scene:
    """A mesh or USD scene file as a Scene, converted once into the cache; `up_axis` overrides the
    file's own (a USD stage's upAxis, a glTF's y) and is needed for .obj and .ply."""
    if path.suffix.lower() in USD_SUFFIXES:
        from scenes.usd_scene import load_usd_scene

        return load_usd_scene(path, scene_id=scene_id, up_axis=up_axis, cache_dir=cache_dir)
    from scenes.mesh_scene import load_mesh_scene

    return load_mesh_scene(path, scene_id=scene_id, up_axis=up_axis, cache_dir=cache_dir)


def _mesh_loader(
    scene_root: Path, up_axis: str | None
) -> tuple[Callable[[str], str | None], Callable[[str], Scene], str]:
    def check(scene_id: str) -> str | None:
        try:
            path = find_scene_file(scene_root, scene_id)
        except ValueError as e:
            return str(e)
        if path.suffix.lower() not in SCENE_SUFFIXES:
            return f"unknown scene {scene_id!r}: not a scene file ({', '.join(SCENE_SUFFIXES)})"
        if not path.is_file():
            return f"unknown scene {scene_id!r}: no such file {path}"
        return None

    def load(scene_id: str) -> Scene:
        return load_scene_file(find_scene_file(scene_root, scene_id), scene_id, cache_root(), up_axis)

    return check, load, f"mesh:{Path(scene_root).resolve()}:{up_axis}"


def _check_scene_root(scene_root: Path) -> None:
    if not scene_root.is_dir():
        what = "no such folder" if not scene_root.exists() else "not a folder"
        raise InputError(f"{scene_root}: scene root: {what}")


def load_dataset(
    name_or_path: str | Path = "builtin",
    split: str = "val_unseen",
    scene_root: str | Path | None = None,
    convention: str | None = None,
    on_error: str = "collect",
    up_axis: str | None = None,
) -> Dataset:
    """The built-in dataset's split, or a VLN-CE file (then `split` is the file's name). Its scene ids
    resolve inside `scene_root` (mesh files, read with `up_axis`, by default the format's own); without
    one they must be procedural apartment ids. Bad episodes are kept out and listed in `.rejected`
    (on_error="collect") or raise (on_error="raise")."""
    if str(name_or_path) == "builtin":
        if split == "train":
            raise InputError("the built-in train split is built on demand: scenes.build_train_split(n, seed)")
        if split not in BUILTIN_SPLITS:
            raise InputError(f"unknown built-in split {split!r}", Fix("split", BUILTIN_SPLITS))
        loader, key = _builtin_loader()
        f = read_episodes(BUILTIN_DIR / f"{split}.json.gz", convention, on_error, check_scene_id)
        return Dataset("builtin", split, f.episodes, f.rejected, loader, key, check_scene_id)
    path = Path(name_or_path)
    if path.suffix.lower() in SCENE_SUFFIXES and path.is_file():  # (a missing one: "no such file" below)
        raise InputError(
            f"{path}: a scene file ({path.suffix}), not an episodes file (VLN-CE .json or .json.gz)"
        )
    if up_axis is not None and up_axis not in UP_AXES:
        raise InputError(f"unknown up axis {up_axis!r}", Fix("up_axis", UP_AXES))
    if scene_root is None:
        check, (loader, key) = check_scene_id, _builtin_loader()
    else:
        _check_scene_root(Path(scene_root))
        check, loader, key = _mesh_loader(Path(scene_root), up_axis)
    f = read_episodes(path, convention, on_error, check)
    return Dataset(str(path), path.name, f.episodes, f.rejected, loader, key, check)


def build_train_split(n_episodes: int, seed: int = 0) -> Dataset:
    """A train split of n_episodes over training apartments 0, 1, 2, ... (never val_unseen's)."""
    if n_episodes <= 0:
        raise ValueError(f"n_episodes must be positive, got {n_episodes}")
    n_scenes = math.ceil(n_episodes / EPISODES_PER_SCENE)
    if n_scenes > VAL_UNSEEN_SEED_START:
        raise ValueError(f"at most {VAL_UNSEEN_SEED_START * EPISODES_PER_SCENE} train episodes")
    episodes = split_episodes("train", list(range(n_scenes)), seed, EPISODES_PER_SCENE)[:n_episodes]
    loader, key = _builtin_loader()
    return Dataset("builtin", "train", episodes, [], loader, key, check_scene_id)
