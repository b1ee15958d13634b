"""The body of `POST /runs`: the options of `navsim eval`, checked against what the service allows, and
turned into an `EvalSpec` by the command line's path (navsim.runner.eval_spec)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from navsim.runner import EvalSpec, eval_spec
from navsim.service.config import ServiceConfig, inside
from navsim.sources import BUILTIN
from navsim.variants import DENSE
from vla_bridge.compress import SpecError, parse_variant

MAX_EPISODE_IDS = 10_000
SPLITS = ("train", "val_seen", "val_unseen")


class RunRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")

    navigator: str = Field(min_length=1, max_length=512, examples=["oracle"])
    variants: list[str] = Field(default=[DENSE], min_length=1, max_length=32)
    dataset: str = Field(default=BUILTIN, max_length=1024, description="'builtin' or a VLN-CE file")
    split: Literal["train", "val_seen", "val_unseen"] = "val_unseen"
    scenes_dir: str | None = Field(default=None, max_length=1024)
    episodes: int | None = Field(default=None, ge=1, le=100_000)
    episode_ids: list[str] = Field(default=[], max_length=MAX_EPISODE_IDS)
    workers: int = Field(default=1, ge=1, le=256)
    rerun: Literal["off", "save"] = "save"
    seed: int = Field(default=0, ge=0, le=2**31 - 1)


class SpecRejected(ValueError):
    """A field names something the service does not allow; `field` is the field's name."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def _check_navigator(spec: str, config: ServiceConfig) -> None:
    kind, _, arg = spec.partition(":")
    if kind in ("http", "https", "navila-tcp"):
        if spec not in config.remote_navigators:
            raise SpecRejected("navigator", f"remote navigator {spec!r} is not in the service's allowed list")
    elif kind == "hf":
        if not arg or inside(arg, config.model_roots) is None:
            raise SpecRejected("navigator", f"{spec!r}: hf: checkpoints must lie inside the model roots")
    elif kind not in config.navigators:
        raise SpecRejected(
            "navigator", f"{spec!r}: allowed navigators are {', '.join(config.navigators)}, hf:PATH, URLs"
        )


def to_eval_spec(request: RunRequest, config: ServiceConfig, out: Path) -> EvalSpec:
    """Validate against the service's configuration; raises SpecRejected naming the field."""
    _check_navigator(request.navigator.strip(), config)
    for i, variant in enumerate(request.variants):
        try:
            parse_variant(variant)
        except SpecError as exc:
            raise SpecRejected(f"variants[{i}]", str(exc)) from exc
    dataset, scenes_dir = request.dataset, request.scenes_dir
    if dataset != BUILTIN:
        resolved = inside(dataset, config.dataset_roots)
        if resolved is None or not resolved.is_file():
            raise SpecRejected("dataset", f"{dataset!r} is not an episode file inside the dataset roots")
        dataset = str(resolved)
        if scenes_dir is not None:
            scenes = inside(scenes_dir, config.dataset_roots)
            if scenes is None or not scenes.is_dir():
                raise SpecRejected("scenes_dir", f"{scenes_dir!r} is not a folder inside the dataset roots")
            scenes_dir = str(scenes)
    elif scenes_dir is not None:
        raise SpecRejected("scenes_dir", "scenes_dir applies only to a VLN-CE episode file")
    if request.workers > config.max_workers_per_job:
        raise SpecRejected("workers", f"at most {config.max_workers_per_job} workers per job")
    try:
        return eval_spec(
            navigator=request.navigator,
            variants=request.variants,
            dataset=dataset,
            split=request.split,
            scenes_dir=scenes_dir,
            episodes=request.episodes,
            episode_ids=request.episode_ids,
            workers=request.workers,
            rerun=request.rerun,
            seed=request.seed,
            out=str(out),
        )
    except ValueError as exc:
        raise SpecRejected("body", str(exc)) from exc
