"""Kinematic success of a reference checkpoint on a built-in split: the learner's actions executed
kinematically (no walking robot), as the training run measures it after every round. The benchmark's
real numbers come from the evaluation engine (`navsim`) with the learned controller in the loop.
`--frames-ablation` measures instead how much the answers depend on the frames: teacher-forced accuracy on
teacher demonstrations in train-split scenes the checkpoint never saw, with the true frames, black ones,
and frames of other samples.

    python -m navsim.train.evaluate [--checkpoint DIR] [--split val_unseen] [--scenes 20]
    python -m navsim.train.evaluate --frames-ablation [--scenes 6]
"""

from __future__ import annotations

import argparse
import json
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path

import torch

from locomotion.gl import configure_gl

if __name__ == "__main__":  # an entry point: the OpenGL backend, before mujoco is imported
    configure_gl()

from navsim.train.collect import collect  # noqa: E402
from navsim.train.config import TrainConfig  # noqa: E402
from navsim.train.dataset import TrainingSet, build_training_set  # noqa: E402
from navsim.train.fitting import teacher_forced  # noqa: E402
from navsim.train.training import (  # noqa: E402
    kinematic_success,
    rollout_learner,
    scene_jobs,
    scene_range,
    train_episodes,
    validation_episodes,
)
from vla_bridge.llava_builder import ModelSize  # noqa: E402
from vla_bridge.reference import checkpoint_path  # noqa: E402
from vla_bridge.reference.configuration import CARD_NAME  # noqa: E402
from vla_bridge.reference.modeling import load_reference  # noqa: E402

PROG = "python -m navsim.train.evaluate"  # the entry point, as the help shows it


def frame_ablation(model, data: TrainingSet, device: str, max_samples: int, seed: int = 0) -> dict:
    """Teacher-forced loss and answer accuracy with the true frames, all-black frames, and the frames of
    other samples (a fixed permutation): what the answers owe to what the model sees."""
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(seed))
    cases = {
        "real": data,
        "black": replace(data, frames=torch.zeros_like(data.frames)),
        "shuffled": replace(data, frame_index=data.frame_index[order.to(data.frame_index.device)]),
    }
    return {name: teacher_forced(model, d, device, 64, max_samples) for name, d in cases.items()}


def unseen_train_scenes(card: dict, count: int) -> range:
    """Train-split apartments after every one the card's runs used (demonstrations and DAgger rounds), its
    own and those of the checkpoints it continued (`init.card`, nested)."""
    first = 0
    while card is not None:
        t = card["training"]
        first = max(first, scene_range(t["train_scenes"], t["dagger_scenes"], t["dagger_rounds"]).stop)
        card = card.get("init", {}).get("card")
    return range(first, first + count)


def main() -> None:
    p = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", type=Path, default=checkpoint_path())
    p.add_argument("--split", default="val_unseen")
    p.add_argument("--scenes", type=int, default=20)
    p.add_argument("--episodes-per-scene", type=int, default=2)
    p.add_argument("--workers", type=int, default=0, help="rendering processes (0: in this one)")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--frames-ablation", action="store_true", help="see above; --scenes unseen train scenes")
    p.add_argument("--max-samples", type=int, default=2000, help="of the ablation's samples")
    args = p.parse_args()
    model, processor = load_reference(args.checkpoint, device=args.device)
    card = json.loads((args.checkpoint / CARD_NAME).read_text())
    size = ModelSize(**card["size"])
    if args.frames_ablation:
        scenes = unseen_train_scenes(card, args.scenes)
        groups = train_episodes(scenes, 0, max(1, args.workers))
        records = collect(scene_jobs(groups, size.image_size_px, True, 0), None, args.workers)
        data = build_training_set(records, processor).to(args.device)
        answers = Counter(label for r in records for label in r.labels)
        result = {
            "scenes": f"train {scenes.start}..{scenes.stop - 1}",
            "samples": min(len(data), args.max_samples),
            "commonest_answer_share": max(answers.values()) / sum(answers.values()),
            **frame_ablation(model, data, args.device, args.max_samples),
        }
        print(json.dumps(result))
        return
    cfg = replace(TrainConfig(out=args.checkpoint), size=size, workers=args.workers, device=args.device)
    groups = validation_episodes(args.split, args.scenes, args.episodes_per_scene)
    start = time.perf_counter()
    records = rollout_learner(model, processor, groups, cfg, augment=False, beta=0.0, seed=0)
    result = {"split": args.split, **kinematic_success(records), "wall_s": time.perf_counter() - start}
    print(json.dumps(result))


if __name__ == "__main__":
    main()
