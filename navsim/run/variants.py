"""Compressed variants of a model navigator: built once per run by `vla_bridge.compress`, cached as
safetensors in the run folder, calibrated on TRAIN-split observations only (never on the episodes being
evaluated); every worker then loads the cached weights instead of compressing again."""

from __future__ import annotations

import logging
import math
from pathlib import Path

import numpy as np

from locomotion.config import HEAD_CAM_HFOV_DEG
from navsim.run.results import VARIANTS_DIR, file_stem  # noqa: F401 - the cache's folder, named by results
from navsim.support import third_party
from scenes.errors import InputError

log = logging.getLogger(__name__)

DENSE = "dense"
#: train-split episodes whose views along the reference path calibrate Wanda / SparseGPT / EoRA statistics
CALIBRATION_EPISODES = 16
CALIBRATION_SEED = 0
#: views along each calibration episode's reference path (the first at its start)
CALIBRATION_VIEWS = 4


def is_dense(variant: str) -> bool:
    """Parsed by the toolkit's grammar (a bad spec is an InputError); plain `dense` needs no torch."""
    if variant == DENSE:
        return True
    from vla_bridge.compress import SpecError, parse_variant

    try:
        return parse_variant(variant).is_dense
    except SpecError as exc:
        raise InputError(f"variant {variant!r}: {exc}") from exc


def variant_path(cache_dir: Path, variant: str) -> Path:
    return cache_dir / f"{file_stem(variant)}.safetensors"


def calibration_observations(
    n_episodes: int,
    frame_size_px: int,
    seed: int = CALIBRATION_SEED,
    views_per_episode: int = CALIBRATION_VIEWS,
    hfov_deg: float = HEAD_CAM_HFOV_DEG,
) -> list:
    """Observations along the reference paths of `n_episodes` train-split episodes: the head-camera view
    at `views_per_episode` points of each path, facing along it, each with the views before it as its
    history, as a navigator sees them during an episode."""
    from navsim.engine.world import World
    from scenes.dataset import build_train_split
    from vla_bridge.observation import Observation

    train = build_train_split(n_episodes, seed)
    observations = []
    for episode in train.episodes:
        path = np.asarray(episode.reference_path)[:, :2]
        world = World(train.scene(episode.scene_id), episode, frame_size_px=frame_size_px, hfov_deg=hfov_deg)
        try:
            frames = [world.render()]
            observations.append(Observation(tuple(frames), episode.instruction, 0.0))
            for i in np.linspace(1, len(path) - 1, views_per_episode - 1).round().astype(int):
                heading = path[i] - path[i - 1]
                world.place_base(path[i - 1] + 0.5 * heading, math.atan2(heading[1], heading[0]))
                frames.append(world.render())
                observations.append(Observation(tuple(frames), episode.instruction, 0.0))
        finally:
            world.close()
    return observations


def model_of(navigator, spec: str):
    """The navigator's torch model and its `encode(observation) -> model inputs`, or why it has none."""
    import torch

    model, encode = getattr(navigator, "model", None), getattr(navigator, "encode", None)
    if model is None or not callable(encode):
        raise ValueError(
            f"navigator {spec!r} has no model to compress; compressed variants need a model navigator "
            "(reference, hf:PATH, or a plugin with `model` and `encode(observation)`)"
        )
    if not isinstance(model, torch.nn.Module):
        raise ValueError(f"navigator {spec!r}: `model` is a {type(model).__name__}, not a torch.nn.Module")
    return model, encode


def check_selections(model, variants: list[str]) -> None:
    """InputError naming the first variant whose selection matches no linear of `model` (which may be a
    skeleton on the meta device: only its module tree is read)."""
    from vla_bridge.compress import parse_variant, select_linears

    for variant in variants:
        try:
            select_linears(model, parse_variant(variant).selection)
        except ValueError as exc:
            raise InputError(f"variant {variant!r}: {exc}") from exc


class _Calibration:
    """The calibration batches, collected on first use and kept: a run whose variants need no statistics
    (magnitude pruning, plain SVD) renders no calibration views at all."""

    def __init__(self, frame_size_px: int, hfov_deg: float):
        self.frame_size_px, self.hfov_deg = frame_size_px, hfov_deg
        self._batches: list | None = None
        self.encode = None  # set to the model being compressed before it iterates

    def __iter__(self):
        if self._batches is None:
            views = calibration_observations(CALIBRATION_EPISODES, self.frame_size_px, hfov_deg=self.hfov_deg)
            self._batches = [self.encode(o) for o in views]
        return iter(self._batches)


def prepare_variants(
    navigator_spec: str,
    variants: tuple[str, ...],
    cache_dir: Path,
    frame_size_px: int,
    hfov_deg: float = HEAD_CAM_HFOV_DEG,
    **options,
) -> dict[str, str | None]:
    """variant -> path of its cached weights (None for dense). Builds the missing ones; `options` go to
    the navigator (``device="cuda"``)."""
    paths: dict[str, str | None] = {}
    calibration = _Calibration(frame_size_px, hfov_deg)
    for variant in variants:
        if is_dense(variant):
            paths[variant] = None
            continue
        path = variant_path(cache_dir, variant)
        paths[variant] = str(path)
        if path.exists():
            log.info("variant %s: cached at %s", variant, path)
            continue
        from vla_bridge import make_navigator  # only to build one: the compression toolkit imports torch
        from vla_bridge.compress import compress_, save_variant

        navigator = make_navigator(navigator_spec, **options)  # compress_ works in place: a fresh model
        third_party.warn_once_per_message()  # calibration encodes many views
        try:
            model, encode = model_of(navigator, navigator_spec)
            calibration.encode = encode  # the open model's; batches once encoded are kept
            report = compress_(model, variant, calibration=calibration)
            cache_dir.mkdir(parents=True, exist_ok=True)
            save_variant(model, path, report)
            log.info("variant %s: built and cached at %s", variant, path)
        finally:
            navigator.close()
    return paths


def load_navigator(navigator_spec: str, weights_path: str | None, **options):
    """The navigator of a worker: the dense model, with a variant's cached weights installed if given."""
    from vla_bridge import make_navigator

    navigator = make_navigator(navigator_spec, **options)
    third_party.warn_once_per_message()
    if weights_path is not None:
        from vla_bridge.compress import load_variant

        model, _ = model_of(navigator, navigator_spec)
        load_variant(model, weights_path)
    return navigator
