"""Kinematic success of a reference checkpoint on a built-in split: the learner's actions executed
kinematically (no walking robot), as the training run measures it after every round. The benchmark's
real numbers come from the evaluation engine (`navsim`) with the learned controller in the loop.

    python -m vla_bridge.reference.evaluate [--checkpoint DIR] [--split val_unseen] [--scenes 20]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import torch

from vla_bridge.llava_builder import ModelSize
from vla_bridge.reference import checkpoint_path
from vla_bridge.reference.inference import load_reference
from vla_bridge.reference.train import (
    CARD_NAME,
    TrainConfig,
    kinematic_success,
    rollout_learner,
    validation_episodes,
)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--checkpoint", type=Path, default=checkpoint_path())
    p.add_argument("--split", default="val_unseen")
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--episodes-per-scene", type=int, default=2)
    p.add_argument("--workers", type=int, default=0, help="rendering processes (0: in this one)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = p.parse_args()
    model, processor = load_reference(args.checkpoint, device=args.device)
    size = ModelSize(**json.loads((args.checkpoint / CARD_NAME).read_text())["size"])
    cfg = replace(TrainConfig(out=args.checkpoint), size=size, workers=args.workers, device=args.device)
    groups = validation_episodes(args.split, args.scenes, args.episodes_per_scene)
    start = time.perf_counter()
    records = rollout_learner(model, processor, groups, cfg, augment=False, beta=0.0, seed=0)
    result = {"split": args.split, **kinematic_success(records), "wall_s": time.perf_counter() - start}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
