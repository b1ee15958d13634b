"""Can a checkpoint's vision tower see that the way ahead is blocked? A probe with direct supervision.

Views are rendered at random poses of train-split apartments where the robot fits (the kinematic
`Footprint`: body and head clear), each labelled with the free distance straight ahead (the executor's
test, so "blocked" is exactly where a forward step would bump). A linear head on the tower's mean patch
feature is trained, with the tower, to tell "blocked within the shortest step" (a forward action would
bump at once) from free, on some apartments, and scored on others (balanced accuracy, as blocked views are
few).

    python -m navsim.train.probe [--checkpoint DIR] [--scenes 16] [--views 300] [--steps 800]
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from locomotion.gl import configure_gl

if __name__ == "__main__":  # an entry point: the OpenGL backend, before mujoco is imported
    configure_gl()

from navsim.train.camera import HeadCamera  # noqa: E402
from navsim.train.dataset import pixel_values  # noqa: E402
from navsim.train.evaluate import unseen_train_scenes  # noqa: E402
from navsim.train.kinematic import Footprint, Pose2D  # noqa: E402
from navsim.train.training import train_episodes  # noqa: E402
from scenes.builtin import builtin_scene  # noqa: E402
from scenes.navgrid import NavGrid  # noqa: E402
from vla_bridge.actions import FORWARD_AMOUNTS_CM  # noqa: E402
from vla_bridge.reference import checkpoint_path  # noqa: E402
from vla_bridge.reference.configuration import CARD_NAME  # noqa: E402
from vla_bridge.reference.modeling import load_reference  # noqa: E402

PROG = "python -m navsim.train.probe"  # the entry point, as the help shows it

BLOCKED_M = FORWARD_AMOUNTS_CM[0] / 100  # blocked: the shortest forward step would bump
FREE_PROBE_STEP_M = 0.05
FREE_PROBE_MAX_M = 1.5
MAX_DRAWS_PER_POSE = 50  # random poses drawn per view asked for before the scene is refused


@dataclass(frozen=True)
class Views:
    frames: np.ndarray  # (N, S, S, 3) uint8
    free_ahead_m: np.ndarray  # (N,) free distance straight ahead, capped at FREE_PROBE_MAX_M

    @property
    def blocked(self) -> np.ndarray:
        return self.free_ahead_m < BLOCKED_M


def free_ahead_m(footprint: Footprint, pose: Pose2D) -> float:
    """The longest multiple of FREE_PROBE_STEP_M the robot can move straight on (FREE_PROBE_MAX_M at most)."""
    heading = np.array([math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)])
    free = 0.0
    for s in np.arange(FREE_PROBE_STEP_M, FREE_PROBE_MAX_M + 1e-9, FREE_PROBE_STEP_M):
        if not footprint.can_move(pose, Pose2D(pose.xy + s * heading, pose.yaw_rad)):
            return free
        free = float(s)
    return free


def fitting_poses(footprint: Footprint, grid: NavGrid, count: int, rng: np.random.Generator) -> list[Pose2D]:
    """`count` random poses (a walkable cell, any heading) where the whole footprint fits."""
    cells = np.argwhere(grid.walkable)
    poses: list[Pose2D] = []
    draws = MAX_DRAWS_PER_POSE * count if len(cells) else 0
    for _ in range(draws):
        iy, ix = cells[rng.integers(len(cells))]
        pose = Pose2D(grid.cell_centre(iy, ix), float(rng.uniform(-math.pi, math.pi)))
        if footprint.fits(pose):
            poses.append(pose)
            if len(poses) == count:
                return poses
    raise ValueError(f"only {len(poses)} of {count} poses fit the robot in {draws} draws")


def render_views(scene_id: str, count: int, image_size_px: int, rng: np.random.Generator) -> Views:
    scene = builtin_scene(scene_id, None)
    footprint = Footprint(scene.grid)
    try:
        poses = fitting_poses(footprint, scene.grid, count, rng)
    except ValueError as error:
        raise ValueError(f"scene {scene_id}: {error}") from None
    camera = HeadCamera(scene.make_spec(), scene.floor_height_m, image_size_px)
    frames = np.stack([camera.render(pose) for pose in poses])
    camera.close()
    return Views(frames, np.array([free_ahead_m(footprint, pose) for pose in poses]))


def balanced_accuracy(predicted: np.ndarray, truth: np.ndarray) -> float:
    """The mean of the true-positive and true-negative rates (0.5 for any constant answer)."""
    rates = [(predicted[truth == c] == c).mean() for c in (True, False) if (truth == c).any()]
    return float(np.mean(rates))


def fit_blocked_probe(tower, train: Views, test: Views, steps: int, lr: float = 3e-4, seed: int = 0) -> dict:
    """Train tower + a linear head on `train` (class-balanced loss); balanced accuracy on both sets."""
    torch.manual_seed(seed)
    head = torch.nn.Linear(tower.config.hidden_size, 1)
    optimiser = torch.optim.AdamW([*tower.parameters(), *head.parameters()], lr=lr, weight_decay=0.01)
    x, y = pixel_values(torch.from_numpy(train.frames)), torch.from_numpy(train.blocked).float()
    positive = float(y.mean().clamp(1e-3, 1 - 1e-3))
    generator = torch.Generator().manual_seed(seed)

    def logits(frames: torch.Tensor) -> torch.Tensor:
        return head(tower(pixel_values=frames).last_hidden_state.mean(1))[:, 0]

    tower.train()
    for _ in range(steps):
        rows = torch.randint(0, len(x), (min(64, len(x)),), generator=generator)
        weight = torch.where(y[rows] > 0, 0.5 / positive, 0.5 / (1 - positive))
        loss = torch.nn.functional.binary_cross_entropy_with_logits(logits(x[rows]), y[rows], weight=weight)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    tower.eval()

    @torch.no_grad()
    def score(views: Views) -> float:
        chunks = [views.frames[i : i + 256] for i in range(0, len(views.frames), 256)]
        scores = torch.cat([logits(pixel_values(torch.from_numpy(c))) for c in chunks])
        return balanced_accuracy(scores.numpy() > 0, views.blocked)

    return {"train_balanced_accuracy": score(train), "test_balanced_accuracy": score(test)}


def _concat(views: list[Views]) -> Views:
    return Views(np.concatenate([v.frames for v in views]), np.concatenate([v.free_ahead_m for v in views]))


def main() -> None:
    p = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--checkpoint", type=Path, default=checkpoint_path())
    p.add_argument("--scenes", type=int, default=16, help="unseen train apartments; the last fifth: test")
    p.add_argument("--views", type=int, default=300, help="per apartment")
    p.add_argument("--steps", type=int, default=800)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    model, _ = load_reference(args.checkpoint)
    card = json.loads((args.checkpoint / CARD_NAME).read_text())
    scenes = unseen_train_scenes(card, args.scenes)
    scene_ids = [group[0].scene_id for group in train_episodes(scenes, 0, 1)]
    rng = np.random.default_rng(args.seed)
    views = [render_views(s, args.views, card["size"]["image_size_px"], rng) for s in scene_ids]
    cut = len(views) - max(1, len(views) // 5)
    train, test = _concat(views[:cut]), _concat(views[cut:])
    result = {
        "scenes": f"train {scenes.start}..{scenes.stop - 1} (test: the last {len(views) - cut})",
        "views": [len(train.frames), len(test.frames)],
        "blocked_share": [float(train.blocked.mean()), float(test.blocked.mean())],
        **fit_blocked_probe(model.model.vision_tower, train, test, args.steps, seed=args.seed),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
