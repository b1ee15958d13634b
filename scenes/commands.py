"""What `navsim scenes build` and `navsim scenes info` do, as functions returning their report."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenes.dataset import (
    BUILTIN_SPLITS,
    SCENE_SUFFIXES,
    USD_SUFFIXES,
    Dataset,
    cache_root,
    load_dataset,
    load_scene_file,
)
from scenes.errors import Fix, InputError
from scenes.navgrid import path_length_m
from scenes.rxr import NO_LANGUAGE, language_counts
from scenes.vlnce import RejectedEpisode, group_rejections


def build(dataset: str | Path = "builtin", splits: Sequence[str] = BUILTIN_SPLITS, **load_kw) -> str:
    """Build (or find in the cache) every scene of the given splits (of a VLN-CE file: its own), or
    one scene file; one summary line per split."""
    if is_scene_file(dataset):
        t0 = time.perf_counter()
        load_scene_file(Path(dataset), cache_dir=cache_root(), up_axis=load_kw.get("up_axis"))
        return f"{dataset}: built in {time.perf_counter() - t0:.1f} s\nscene cache: {cache_root()}"
    unknown = [s for s in splits if s not in BUILTIN_SPLITS]
    if str(dataset) == "builtin" and unknown:
        raise InputError(
            f"unknown built-in split(s) {', '.join(map(repr, unknown))}", Fix("splits", BUILTIN_SPLITS)
        )
    lines = []
    for split in splits if str(dataset) == "builtin" else ("",):
        t0 = time.perf_counter()
        ds = load_dataset(dataset, split or "val_unseen", **load_kw)
        for scene_id in ds.scene_ids:
            ds.scene(scene_id)
        dt = time.perf_counter() - t0
        label = f"{ds.name}/{split}" if split else ds.name
        lines.append(
            f"{label}: {len(ds.episodes)} episodes, {len(ds.scene_ids)} scenes built in {dt:.1f} s,"
            f" {len(ds.rejected)} rejected"
        )
        lines += [f"  rejected: {r}" for r in group_rejections(ds.rejected)]
    lines.append(f"scene cache: {cache_root()}")
    return "\n".join(lines)


def is_scene_file(arg: str | Path) -> bool:
    """A mesh or USD file given where a dataset is expected (scenes info/build/view take either)."""
    path = Path(arg)
    return path.suffix.lower() in SCENE_SUFFIXES and path.is_file()


def describe_scene_file(path: str | Path, up_axis: str | None = None) -> str:
    """What a scene file becomes: floor, extent, walkable cells, collision boxes (and a stage's units)."""
    path = Path(path)
    scene = load_scene_file(path, cache_dir=cache_root(), up_axis=up_axis)
    (x0, y0), (x1, y1) = scene.bounds_xy
    solid = [o for o in scene.structure if o.category != "floor"]
    lines = [
        f"{path}",
        f"  floor height: {scene.floor_height_m:.3f} m   extent: {x1 - x0:.2f} x {y1 - y0:.2f} m",
        f"  walkable cells: {int(scene.grid.free.sum())} of {scene.grid.resolution_m:.2f} m",
        f"  collision boxes: {len(solid)} ({sum(o.category == 'wall' for o in solid)} walls),"
        f" floor boxes: {len(scene.walkable_geom_names)}",
    ]
    if path.suffix.lower() in USD_SUFFIXES:
        from scenes.usd_scene import UsdOptions, open_stage, stage_frame

        mpu, up = stage_frame(open_stage(path), UsdOptions())
        lines.append(f"  stage: metersPerUnit {mpu:g}, upAxis {up.upper()}")
    return "\n".join(lines)


def _stats(values: Sequence[float]) -> str:
    if not values:
        return "-"
    v = np.asarray(values, dtype=float)
    return f"min {v.min():.2f}  mean {v.mean():.2f}  max {v.max():.2f}"


def describe(ds: Dataset, verbose: bool = False) -> str:
    """A dataset's counts and statistics, then its rejected records: one line per reason (every episode
    of a missing scene on one line), or one line per record when `verbose`."""
    eps = ds.episodes
    lines = [
        f"{ds.name} [{ds.split}]" if ds.name == "builtin" else ds.name,
        f"  episodes: {len(eps)}   scenes: {len(ds.scene_ids)}   rejected: {len(ds.rejected)}",
        f"  geodesic distance (m): {_stats([e.geodesic_distance_m for e in eps])}",
        f"  reference path length (m): {_stats([path_length_m(e.reference_path) for e in eps])}",
        f"  instruction length (words): {_stats([len(e.instruction.split()) for e in eps])}",
    ]
    counts = language_counts(e.language for e in eps)
    if set(counts) - {NO_LANGUAGE}:  # an RxR file
        lines.append("  languages: " + ", ".join(f"{code} {n}" for code, n in counts.items()))
    rejected = _sorted(ds.rejected) if verbose else group_rejections(ds.rejected)
    lines += [f"  rejected: {r}" for r in rejected]
    if not eps:
        lines.append("  no usable episode: every record was rejected")
    return "\n".join(lines)


def _sorted(rejected: Sequence[RejectedEpisode]) -> list[RejectedEpisode]:
    return sorted(rejected, key=lambda r: (r.file, r.episode_id, r.field))


@dataclass(frozen=True)
class Info:
    """What `navsim scenes info` prints, and whether there is anything to run (its exit status)."""

    text: str
    usable: bool


def info(dataset_or_file: str | Path = "builtin", verbose: bool = False, **load_kw) -> Info:
    """Counts, path length statistics and rejected episodes of the built-in dataset (every split
    shipped), of one VLN-CE file (load_kw: scene_root, convention), or of one scene file. Not usable:
    a file none of whose episodes loads."""
    if is_scene_file(dataset_or_file):
        return Info(describe_scene_file(dataset_or_file, load_kw.get("up_axis")), usable=True)
    if str(dataset_or_file) == "builtin":
        return Info("\n".join(describe(load_dataset("builtin", s)) for s in BUILTIN_SPLITS), usable=True)
    ds = load_dataset(dataset_or_file, **load_kw)
    return Info(describe(ds, verbose), usable=bool(ds.episodes))
