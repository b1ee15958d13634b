"""Scenes and episodes for the legged-navigation benchmark.

Importing the package is cheap; the heavy modules load on first use of a name below.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Scene": "scenes.scene",
    "Dataset": "scenes.dataset",
    "load_dataset": "scenes.dataset",
    "build_train_split": "scenes.dataset",
    "load_mesh_scene": "scenes.mesh_scene",
    "InputError": "scenes.errors",
    "NavGrid": "scenes.navgrid",
    "GeodesicField": "scenes.navgrid",
    "SemanticObject": "scenes.semantic",
    "Episode": "scenes.episode",
    "Goal": "scenes.episode",
    "generate_apartment": "scenes.apartment",
}
_SUBMODULES = ("commands",)

__all__ = [*_EXPORTS, *_SUBMODULES]


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    if name in _SUBMODULES:
        return importlib.import_module(f"scenes.{name}")
    raise AttributeError(f"module 'scenes' has no attribute {name!r}")
