"""Where a run's episodes and scenes come from: the built-in dataset (default) or a VLN-CE episode file
plus a scene folder. Each worker loads them itself from this small spec, so tasks stay tiny."""

from __future__ import annotations

import functools
from dataclasses import asdict, dataclass

from scenes.episode import Episode

BUILTIN = "builtin"


@dataclass(frozen=True)
class DatasetSpec:
    name: str = BUILTIN  # "builtin", or the path of a VLN-CE `{split}.json[.gz]` file
    split: str = "val_unseen"
    scenes_dir: str | None = None  # for a VLN-CE file: the folder its mesh scene ids resolve in
    convention: str | None = None  # for a VLN-CE file: its coordinate convention (scenes.vlnce)
    up_axis: str | None = None  # for a VLN-CE file's mesh scenes: y or z (default: the format's own)

    def __str__(self) -> str:
        return f"{self.name}:{self.split}" if self.name == BUILTIN else self.name

    def identity(self) -> dict:
        """The fields that make two datasets the same; an unset up axis is left out, so run folders
        whose run.json has no such field still resume."""
        body = asdict(self)
        if body["up_axis"] is None:
            del body["up_axis"]
        return body


@functools.cache
def dataset(spec: DatasetSpec):
    """The scenes package's dataset for this spec, loaded once per process; rejected episodes are left
    out (`.rejected` names file, episode and field; a run lists them before it starts)."""
    from scenes import dataset as scenes_dataset

    if spec.name == BUILTIN:
        return scenes_dataset.load_dataset(BUILTIN, spec.split)
    return scenes_dataset.load_dataset(
        spec.name, spec.split, spec.scenes_dir, spec.convention, up_axis=spec.up_axis
    )


def load_episodes(spec: DatasetSpec) -> list[Episode]:
    return list(dataset(spec).episodes)


def load_scene(spec: DatasetSpec, scene_id: str):
    return dataset(spec).scene(scene_id)
