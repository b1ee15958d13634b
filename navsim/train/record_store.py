"""Roll-out records on disk, so that DAgger can aggregate the data of several training runs: a device
budget splits training into runs, and DAgger's guarantee rests on fitting every round's data, not only
the last round's. One .npz of plain arrays per batch of records, read with allow_pickle=False."""

from __future__ import annotations

import os
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from navsim.train.demos import EpisodeRecord

FORMAT_VERSION = 1
SUFFIX = ".npz"
_STRINGS = ("episode_id", "scene_id", "instruction")
_SCALARS = {
    "success": bool,
    "final_distance_m": float,
    "collisions": int,
    "learner_actions": int,
    "invalid_actions": int,
}
_FIELDS = (
    "format_version", "frames", "frame_counts", "query_frame_counts", "query_counts", "labels",
    *_STRINGS, *_SCALARS,
)  # fmt: skip


def save_records(records: Sequence[EpisodeRecord], path: Path) -> None:
    """Write `records` to `path` atomically (a temporary file, then a rename): a run killed while writing
    leaves no half file for the next run to read."""
    if not records:
        raise ValueError(f"{path}: no records to save")
    arrays = {
        "format_version": np.array(FORMAT_VERSION),
        "frames": np.concatenate([r.frames for r in records]),
        "frame_counts": np.array([len(r.frames) for r in records], np.int64),
        "query_frame_counts": np.concatenate([r.query_frame_counts for r in records]).astype(np.int64),
        "query_counts": np.array([len(r.labels) for r in records], np.int64),
        "labels": np.array([label for r in records for label in r.labels], dtype=str),
        **{name: np.array([getattr(r, name) for r in records], dtype=str) for name in _STRINGS},
        **{name: np.array([getattr(r, name) for r in records], kind) for name, kind in _SCALARS.items()},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    with open(partial, "wb") as f:
        np.savez(f, **arrays)
    os.replace(partial, path)


def load_records(path: Path) -> list[EpisodeRecord]:
    """The records of one file; a file that is not one of ours, or is inconsistent, is refused with its
    name and the field (or the record) at fault."""
    try:
        with np.load(path, allow_pickle=False) as stored:
            missing = [name for name in _FIELDS if name not in stored.files]
            if missing:
                raise ValueError(f"{path}: not a record file, missing field(s) {', '.join(missing)}")
            z = {name: stored[name] for name in _FIELDS}
    except (OSError, EOFError, zipfile.BadZipFile) as error:  # cut short or not an .npz at all
        raise ValueError(f"{path}: not a readable record file ({error})") from error
    if int(z["format_version"]) != FORMAT_VERSION:
        raise ValueError(f"{path}: field format_version is {int(z['format_version'])}, not {FORMAT_VERSION}")
    n = len(z["frame_counts"])
    for name in ("query_counts", *_STRINGS, *_SCALARS):
        if len(z[name]) != n:
            raise ValueError(f"{path}: field {name} has {len(z[name])} entries for {n} records")
    for name, total, of in (
        ("frames", z["frame_counts"].sum(), "frame_counts"),
        ("query_frame_counts", z["query_counts"].sum(), "query_counts"),
        ("labels", z["query_counts"].sum(), "query_counts"),
    ):
        if len(z[name]) != total:
            raise ValueError(f"{path}: field {name} has {len(z[name])} entries, {of} sums to {total}")
    frame_ends, query_ends = np.cumsum(z["frame_counts"]), np.cumsum(z["query_counts"])
    records = []
    for i in range(n):
        frames = z["frames"][frame_ends[i] - z["frame_counts"][i] : frame_ends[i]]
        queries = slice(query_ends[i] - z["query_counts"][i], query_ends[i])
        counts = z["query_frame_counts"][queries]
        if len(counts) and (counts.min() < 1 or counts.max() > len(frames)):
            raise ValueError(
                f"{path}: record {i} ({z['episode_id'][i]}): field query_frame_counts must lie in "
                f"1..{len(frames)} (its frames)"
            )
        records.append(
            EpisodeRecord(
                **{name: str(z[name][i]) for name in _STRINGS},
                frames=frames,
                query_frame_counts=counts,
                labels=tuple(str(label) for label in z["labels"][queries]),
                **{name: kind(z[name][i]) for name, kind in _SCALARS.items()},
            )
        )
    return records


def load_record_dir(directory: Path) -> tuple[list[EpisodeRecord], list[str]]:
    """Every record file in `directory` (none if it does not exist yet), in name order, and their names."""
    paths = sorted(directory.glob(f"*{SUFFIX}")) if directory.is_dir() else []
    return [r for p in paths for r in load_records(p)], [p.name for p in paths]
