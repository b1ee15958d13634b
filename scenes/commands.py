"""What `navsim scenes build` and `navsim scenes info` do, as functions returning their report."""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from scenes.dataset import BUILTIN_SPLITS, Dataset, cache_root, load_dataset
from scenes.navgrid import path_length_m
from scenes.vlnce import RejectedEpisode


def build(dataset: str | Path = "builtin", splits: Sequence[str] = BUILTIN_SPLITS, **load_kw) -> str:
    """Build (or find in the cache) every scene of the given splits (of a VLN-CE file: its own);
    one summary line per split."""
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
        lines += [f"  rejected: {r}" for r in ds.rejected]
    lines.append(f"scene cache: {cache_root()}")
    return "\n".join(lines)


def _stats(values: Sequence[float]) -> str:
    if not values:
        return "-"
    v = np.asarray(values, dtype=float)
    return f"min {v.min():.2f}  mean {v.mean():.2f}  max {v.max():.2f}"


def describe(ds: Dataset) -> str:
    eps = ds.episodes
    lines = [
        f"{ds.name} [{ds.split}]" if ds.name == "builtin" else ds.name,
        f"  episodes: {len(eps)}   scenes: {len(ds.scene_ids)}   rejected: {len(ds.rejected)}",
        f"  geodesic distance (m): {_stats([e.geodesic_distance_m for e in eps])}",
        f"  reference path length (m): {_stats([path_length_m(e.reference_path) for e in eps])}",
        f"  instruction length (words): {_stats([len(e.instruction.split()) for e in eps])}",
    ]
    lines += [f"  rejected: {r}" for r in _sorted(ds.rejected)]
    return "\n".join(lines)


def _sorted(rejected: Sequence[RejectedEpisode]) -> list[RejectedEpisode]:
    return sorted(rejected, key=lambda r: (r.file, r.episode_id, r.field))


def info(dataset_or_file: str | Path = "builtin", **load_kw) -> str:
    """Counts, path length statistics and rejected episodes of the built-in dataset (every split
    shipped) or of one VLN-CE file (load_kw: scene_root, convention)."""
    if str(dataset_or_file) == "builtin":
        return "\n".join(describe(load_dataset("builtin", s)) for s in BUILTIN_SPLITS)
    return describe(load_dataset(dataset_or_file, **load_kw))
