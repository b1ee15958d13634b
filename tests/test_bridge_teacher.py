"""The reference VLA's teacher: pure pursuit of the oracle's path, for labels a camera can predict."""

import numpy as np

from navsim.train.demos import run_oracle
from navsim.train.kinematic import Footprint
from scenes.builtin import EPISODES_PER_SCENE, builtin_scene, split_episodes
from vla_bridge.actions import STOP, forward, parse_action, turn
from vla_bridge.oracle import OracleNavigator
from vla_bridge.teacher import PursuitTeacher, label_shares, point_along


def test_point_along_a_polyline_is_clamped_to_its_ends():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    np.testing.assert_allclose(point_along(path, 0.5), [0.5, 0.0])
    np.testing.assert_allclose(point_along(path, 1.5), [1.0, 0.5])
    np.testing.assert_allclose(point_along(path, 9.0), [1.0, 2.0])
    np.testing.assert_allclose(point_along(path, -1.0), [0.0, 0.0])


def test_label_shares_count_small_turns_zigzags_and_long_steps():
    left, right = turn(15, left=True), turn(15, left=False)
    shares = label_shares([[left, forward(50), right, forward(75), turn(45, left=True), STOP]])
    assert shares["labels"] == 6
    assert shares["small_turn_share"] == 2 / 6
    assert shares["zigzag_share"] == 2 / 6  # right undoes left; the 45 to the left undoes right
    assert shares["longest_step_share"] == 1 / 6


def test_teacher_demonstrations_reach_the_goal_with_fewer_zigzags_than_the_oracle():
    scene = builtin_scene("apt_0000000", None)
    episodes = split_episodes("train", [0], 0, EPISODES_PER_SCENE)
    footprint = Footprint(scene.grid)
    runs = {}
    for name, navigator in (("oracle", OracleNavigator()), ("teacher", PursuitTeacher())):
        records = []
        for episode in episodes:
            geodesic = scene.grid.geodesic_field(np.asarray(episode.goal.position)[:2])
            blank = lambda pose: np.zeros((4, 4, 3), np.uint8)  # noqa: E731
            records.append(run_oracle(episode, blank, footprint, geodesic, navigator))
        runs[name] = records
    teacher = runs["teacher"]
    assert sum(r.success for r in teacher) >= 9 and sum(r.collisions for r in teacher) == 0
    shares = {n: label_shares([[parse_action(t) for t in r.labels] for r in rs]) for n, rs in runs.items()}
    assert shares["teacher"]["zigzag_share"] < shares["oracle"]["zigzag_share"]
    assert shares["teacher"]["small_turn_share"] < shares["oracle"]["small_turn_share"]
