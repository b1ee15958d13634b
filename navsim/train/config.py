"""What a training run is asked to do (`python -m navsim.train`'s flags): its own module, so that the
pieces that share the run out (navsim.train.budget) and run it (navsim.train.training) both read it."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import torch

from scenes.builtin import EPISODES_PER_SCENE
from vla_bridge.llava_builder import ModelSize
from vla_bridge.reference.configuration import REFERENCE_SIZE


@dataclass(frozen=True)
class TrainConfig:
    out: Path
    seed: int = 0
    train_scenes: int = 300  # EPISODES_PER_SCENE episodes each
    dagger_rounds: int = 2
    dagger_scenes: int = 100  # fresh train scenes per DAgger round
    dagger_betas: tuple[float, ...] = (0.5, 0.2)  # oracle-execution probability per round
    steps: tuple[int, ...] = (3000, 1500, 1500)  # optimiser steps after demos and after each round
    batch_size: int = 128
    lr: float = 5e-4
    warmup_steps: int = 200
    weight_decay: float = 0.05
    val_split: str = "val_unseen"
    val_scenes: int = 20  # the built-in split has 20
    val_episodes_per_scene: int = EPISODES_PER_SCENE
    heldout_fraction: float = 0.05  # of the demo records, for teacher-forced loss / accuracy curves
    eval_every: int = 250
    heldout_samples: int = 1024  # the curve's held-out points use the first this many samples
    workers: int = max(1, (os.cpu_count() or 1))
    device: str = "cuda" if torch.cuda.is_available() else "cpu"
    size: ModelSize = REFERENCE_SIZE
    time_limit_s: float = math.inf  # stop optimising early (recorded in the card) if the wall clock runs out
    init: Path | None = None  # a checkpoint to start from (its size and tokenizer are kept)
    pool: Path | None = None  # a folder of records: fitted with this run's, which are added to it
