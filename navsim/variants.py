"""Compressed variants of a model navigator: built once per run by `vla_bridge.compress`, cached as
safetensors in the run folder, calibrated on TRAIN-split observations only (never on the episodes being
evaluated); every worker then loads the cached weights instead of compressing again."""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger(__name__)

DENSE = "dense"
VARIANTS_DIR = "variants"
#: train-split episodes whose start views calibrate Wanda / SparseGPT / EoRA statistics
CALIBRATION_EPISODES = 16
CALIBRATION_SEED = 0


def is_dense(variant: str) -> bool:
    """Parsed by the toolkit's grammar (a bad spec raises its SpecError); plain `dense` needs no torch."""
    if variant == DENSE:
        return True
    from vla_bridge.compress import parse_variant

    return parse_variant(variant).is_dense


def variant_path(cache_dir: Path, variant: str) -> Path:
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in variant)
    return cache_dir / f"{safe}.safetensors"


def calibration_observations(n_episodes: int, frame_size_px: int, seed: int = CALIBRATION_SEED) -> list:
    """The head-camera view at the start of `n_episodes` train-split episodes, as navigator observations."""
    from navsim.world import World
    from scenes.dataset import build_train_split
    from vla_bridge.observation import Observation

    train = build_train_split(n_episodes, seed)
    observations = []
    for episode in train.episodes:
        world = World(train.scene(episode.scene_id), episode, frame_size_px=frame_size_px)
        try:
            observations.append(Observation((world.render(),), episode.instruction, 0.0))
        finally:
            world.close()
    return observations


def _model_of(navigator, spec: str):
    model, encode = getattr(navigator, "model", None), getattr(navigator, "encode", None)
    if model is None or encode is None:
        raise ValueError(
            f"navigator {spec!r} has no model to compress; compressed variants need a model navigator "
            "(reference, hf:PATH)"
        )
    return model, encode


def prepare_variants(
    navigator_spec: str, variants: tuple[str, ...], cache_dir: Path, frame_size_px: int
) -> dict[str, str | None]:
    """variant -> path of its cached weights (None for dense). Builds the missing ones."""
    from vla_bridge import make_navigator
    from vla_bridge.compress import compress_, save_variant

    paths: dict[str, str | None] = {}
    batches = None
    for variant in variants:
        if is_dense(variant):
            paths[variant] = None
            continue
        path = variant_path(cache_dir, variant)
        paths[variant] = str(path)
        if path.exists():
            log.info("variant %s: cached at %s", variant, path)
            continue
        navigator = make_navigator(navigator_spec)  # compress_ works in place: a fresh model per variant
        try:
            model, encode = _model_of(navigator, navigator_spec)
            if batches is None:
                batches = [encode(o) for o in calibration_observations(CALIBRATION_EPISODES, frame_size_px)]
            report = compress_(model, variant, calibration=batches)
            cache_dir.mkdir(parents=True, exist_ok=True)
            save_variant(model, path, report)
            log.info("variant %s: built and cached at %s", variant, path)
        finally:
            navigator.close()
    return paths


def load_navigator(navigator_spec: str, weights_path: str | None):
    """The navigator of a worker: the dense model, with a variant's cached weights installed if given."""
    from vla_bridge import make_navigator

    navigator = make_navigator(navigator_spec)
    if weights_path is not None:
        from vla_bridge.compress import load_variant

        model, _ = _model_of(navigator, navigator_spec)
        load_variant(model, weights_path)
    return navigator
