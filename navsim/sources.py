"""Where a run's episodes and scenes come from: the built-in dataset (default) or a VLN-CE episode file
plus a scene folder. Each worker loads them itself from this small spec, so tasks stay tiny."""

from __future__ import annotations

from dataclasses import dataclass

from scenes.episode import Episode

BUILTIN = "builtin"


@dataclass(frozen=True)
class DatasetSpec:
    name: str = BUILTIN  # "builtin", or the path of a VLN-CE `{split}.json[.gz]` file
    split: str = "val_unseen"
    scenes_dir: str | None = None  # for a VLN-CE file: the folder its scene ids are relative to

    def __str__(self) -> str:
        return f"{self.name}:{self.split}" if self.name == BUILTIN else self.name


def _dataset(spec: DatasetSpec):
    from scenes import load_dataset

    if spec.name == BUILTIN:
        return load_dataset(BUILTIN, spec.split)
    return load_dataset(spec.name, spec.split, scenes_dir=spec.scenes_dir)


def load_episodes(spec: DatasetSpec) -> list[Episode]:
    return list(_dataset(spec).episodes)


def load_scene(spec: DatasetSpec, scene_id: str):
    return _dataset(spec).scene(scene_id)
