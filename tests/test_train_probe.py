"""The blocked-ahead probe: the free distance ahead, the score, and a fit that learns a visible rule."""

import numpy as np
import pytest
from transformers import SiglipVisionConfig, SiglipVisionModel

from navsim.train.kinematic import Footprint, Pose2D
from navsim.train.probe import (
    BLOCKED_M,
    FREE_PROBE_MAX_M,
    FREE_PROBE_STEP_M,
    Views,
    balanced_accuracy,
    fit_blocked_probe,
    fitting_poses,
    free_ahead_m,
    render_views,
)
from navsim.train.training import train_episodes
from scenes.navgrid import NavGrid


class WallAt:
    """Free space up to a wall at x = `x_m`."""

    def __init__(self, x_m: float):
        self.x_m = x_m

    def clearance_along_m(self, a, b) -> float:
        return self.x_m - max(a[0], b[0])


def test_free_ahead_is_the_way_the_head_has_to_the_wall_faced_and_capped_elsewhere():
    footprint = Footprint(WallAt(1.0))
    head_stops_m = 1.0 - footprint.head_clearance_m - footprint.head_forward_m
    steps = np.floor(head_stops_m / FREE_PROBE_STEP_M)
    assert free_ahead_m(footprint, Pose2D(np.zeros(2), 0.0)) == pytest.approx(steps * FREE_PROBE_STEP_M)
    assert free_ahead_m(footprint, Pose2D(np.zeros(2), np.pi)) == pytest.approx(FREE_PROBE_MAX_M)
    assert free_ahead_m(footprint, Pose2D(np.zeros(2), np.pi / 2)) == pytest.approx(FREE_PROBE_MAX_M)
    assert free_ahead_m(footprint, Pose2D(np.array([0.6, 0.0]), 0.0)) == 0.0


def _room(width_m: float) -> NavGrid:
    n = int(width_m / 0.05) + 1
    obstacle = np.zeros((n, n), bool)
    obstacle[[0, -1], :] = obstacle[:, [0, -1]] = True
    return NavGrid.from_masks(np.ones((n, n), bool), obstacle, np.zeros(2), 0.05)


def test_views_are_drawn_only_where_the_body_and_the_head_fit():
    grid = _room(1.5)
    footprint = Footprint(grid)
    poses = fitting_poses(footprint, grid, 50, np.random.default_rng(0))
    assert len(poses) == 50 and all(footprint.fits(p) for p in poses)
    heads = np.array([footprint.head_xy(p) for p in poses])
    assert (heads > 0.05).all() and (heads < 1.45).all()  # inside the walls, with the head's clearance


def test_a_room_too_small_for_the_robot_is_refused_not_sampled_for_ever():
    grid = _room(0.4)  # the body fits at the centre, but the head fits no heading
    with pytest.raises(ValueError, match="0 of 3 poses fit"):
        fitting_poses(Footprint(grid), grid, 3, np.random.default_rng(0))


def test_balanced_accuracy_gives_a_constant_answer_one_half():
    truth = np.array([True] + [False] * 9)
    assert balanced_accuracy(np.zeros(10, bool), truth) == 0.5
    assert balanced_accuracy(truth.copy(), truth) == 1.0


def test_the_probe_learns_a_rule_the_frames_show():
    rng = np.random.default_rng(0)

    def views(n):  # blocked views are dark, free ones bright
        free = rng.choice([0.1, 1.0], n)
        shade = np.where(free[:, None, None, None] < BLOCKED_M, 20, 230)
        frames = shade + rng.integers(-10, 10, (n, 16, 16, 3))
        return Views(frames.astype(np.uint8), free)

    config = SiglipVisionConfig(
        hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2, image_size=16,
        patch_size=8,
    )  # fmt: skip
    result = fit_blocked_probe(SiglipVisionModel(config), views(64), views(32), steps=40, lr=3e-3)
    assert result["test_balanced_accuracy"] == 1.0


def test_views_are_rendered_at_the_asked_size_each_with_its_free_distance():
    scene_id = train_episodes([300], 0, 1)[0][0].scene_id
    views = render_views(scene_id, 4, 32, np.random.default_rng(0))
    assert views.frames.shape == (4, 32, 32, 3) and views.frames.dtype == np.uint8
    assert ((views.free_ahead_m >= 0) & (views.free_ahead_m <= FREE_PROBE_MAX_M)).all()
