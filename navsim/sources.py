"""Where a run's episodes and scenes come from: the built-in dataset (default) or a VLN-CE episode file
plus a scene folder. Each worker loads them itself from this small spec, so tasks stay tiny."""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass

from scenes.episode import Episode

log = logging.getLogger(__name__)

BUILTIN = "builtin"


@dataclass(frozen=True)
class DatasetSpec:
    name: str = BUILTIN  # "builtin", or the path of a VLN-CE `{split}.json[.gz]` file
    split: str = "val_unseen"
    scenes_dir: str | None = None  # for a VLN-CE file: the folder its mesh scene ids resolve in
    convention: str | None = None  # for a VLN-CE file: its coordinate convention (scenes.vlnce)

    def __str__(self) -> str:
        return f"{self.name}:{self.split}" if self.name == BUILTIN else self.name


@functools.cache
def dataset(spec: DatasetSpec):
    """The scenes package's dataset for this spec, loaded once per process; rejected episodes are
    logged (file, episode, reason) and left out."""
    from scenes import dataset as scenes_dataset

    if spec.name == BUILTIN:
        loaded = scenes_dataset.load_dataset(BUILTIN, spec.split)
    else:
        loaded = scenes_dataset.load_dataset(spec.name, spec.split, spec.scenes_dir, spec.convention)
    for rejected in loaded.rejected:
        log.warning("%s: episode left out: %s", spec, rejected)
    return loaded


def load_episodes(spec: DatasetSpec) -> list[Episode]:
    return list(dataset(spec).episodes)


def load_scene(spec: DatasetSpec, scene_id: str):
    return dataset(spec).scene(scene_id)
