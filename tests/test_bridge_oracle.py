"""The oracle reaches goals when its actions are applied kinematically (no physics), with collision
checks on the navigation grid; plus the model-free baselines."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy import ndimage

from scenes.navgrid import NavGrid
from vla_bridge.actions import ActionKind
from vla_bridge.baselines import ALL_ACTIONS, ForwardOnlyNavigator, RandomNavigator
from vla_bridge.errors import NavigatorError
from vla_bridge.observation import Observation, PrivilegedState
from vla_bridge.oracle import (
    OracleConfig,
    OracleNavigator,
    distance_to_polyline_m,
    next_target,
    wrap_angle_rad,
)

#: Go2's half width: the body touches an obstacle when its centre comes closer than this
BODY_HALF_WIDTH_M = 0.16
MAX_ACTIONS = 400
_FRAME = np.zeros((4, 4, 3), dtype=np.uint8)


@dataclass
class Rollout:
    xy: np.ndarray
    yaw_rad: float
    stopped: bool
    actions: int
    collisions: int
    taken: list  # the actions, in order


@functools.cache
def body_clear(grid: NavGrid) -> np.ndarray:
    """Cells where the robot's body, not its inflated footprint, touches nothing."""
    return ndimage.distance_transform_edt(grid.walkable) * grid.resolution_m > BODY_HALF_WIDTH_M


def segment_clear(grid: NavGrid, clear: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    n = max(2, int(np.linalg.norm(b - a) / (0.25 * grid.resolution_m)) + 1)
    points = a + np.linspace(0, 1, n)[:, None] * (b - a)
    inside = grid.in_bounds(a) and grid.in_bounds(b)  # the grid is a rectangle: then so is the segment
    return bool(inside and clear[grid.cells_of(points)].all())


def roll_out(navigator, grid: NavGrid, start_xy, start_yaw_rad: float, goal_xy, goal_radius_m=3.0) -> Rollout:
    """Apply each action's velocity command as an exact pose update; a blocked move leaves the robot."""
    geodesic = grid.geodesic_field(np.asarray(goal_xy, dtype=float))
    clear = body_clear(grid)
    xy, yaw = np.asarray(start_xy, dtype=float), float(start_yaw_rad)
    goal3 = np.array([goal_xy[0], goal_xy[1], 0.0])
    navigator.reset("go to the goal")
    collisions, taken = 0, []
    for step in range(MAX_ACTIONS):
        state = PrivilegedState(np.array([xy[0], xy[1], 0.0]), yaw, goal3, goal_radius_m, geodesic)
        action = navigator.act(Observation((_FRAME,), "go to the goal", 0.5 * step, state))
        taken.append(action)
        if action.kind is ActionKind.STOP:
            return Rollout(xy, yaw, True, step + 1, collisions, taken)
        cmd = action.to_command()
        yaw = wrap_angle_rad(yaw + cmd.wz_radps * cmd.duration_s)
        new_xy = xy + cmd.vx_mps * cmd.duration_s * np.array([math.cos(yaw), math.sin(yaw)])
        if segment_clear(grid, clear, xy, new_xy):
            xy = new_xy
        else:
            collisions += 1
    return Rollout(xy, yaw, False, MAX_ACTIONS, collisions, taken)


def two_rooms(door_width_m: float = 0.9) -> NavGrid:
    """Two 4 x 4 m rooms side by side, a 0.1 m wall between them with one door, a pillar in room A."""
    res = 0.05
    h, w = int(4.0 / res), int(8.1 / res)
    floor = np.ones((h, w), dtype=bool)
    obstacle = np.zeros_like(floor)
    obstacle[[0, -1], :] = obstacle[:, [0, -1]] = True  # outer walls
    wall_x = int(4.0 / res)
    obstacle[:, wall_x : wall_x + 2] = True
    door = slice(int((3.0 - door_width_m / 2) / res), int((3.0 + door_width_m / 2) / res))
    obstacle[door, wall_x : wall_x + 2] = False
    obstacle[int(1.5 / res) : int(2.2 / res), int(1.8 / res) : int(2.4 / res)] = True  # pillar
    return NavGrid.from_masks(floor, obstacle, origin_xy=np.zeros(2), resolution_m=res)


@pytest.mark.parametrize(
    ("start_xy", "start_yaw_rad", "goal_xy"),
    [
        ((0.6, 0.6), 0.0, (7.4, 0.6)),  # through the door, far corner to far corner
        ((0.6, 3.4), math.pi, (7.4, 3.4)),  # starts facing away from the goal
        ((1.0, 1.0), 0.7, (3.0, 3.0)),  # around the pillar
        ((7.0, 2.0), -2.0, (0.5, 1.8)),  # back through the door, behind the pillar
    ],
)
def test_oracle_reaches_the_goal_through_a_door_without_touching_walls(start_xy, start_yaw_rad, goal_xy):
    grid = two_rooms()
    oracle = OracleNavigator()
    out = roll_out(oracle, grid, start_xy, start_yaw_rad, goal_xy)
    final_m = grid.geodesic_field(np.asarray(goal_xy)).distance_m(out.xy)
    assert out.stopped
    assert final_m < oracle.config.stop_distance_m
    assert out.collisions == 0


def test_oracle_stop_margin_is_a_config():
    grid = two_rooms()
    near = roll_out(OracleNavigator(OracleConfig(stop_distance_m=0.3)), grid, (0.6, 0.6), 0.0, (3.4, 0.6))
    far = roll_out(OracleNavigator(OracleConfig(stop_distance_m=2.5)), grid, (0.6, 0.6), 0.0, (3.4, 0.6))
    geodesic = grid.geodesic_field(np.array([3.4, 0.6]))
    assert near.stopped and far.stopped
    assert geodesic.distance_m(near.xy) < 0.3
    assert 1.75 <= geodesic.distance_m(far.xy) < 2.5  # stopped as soon as inside, not later
    assert far.actions < near.actions


def test_oracle_takes_long_steps_in_the_open_and_turns_the_shortest_way():
    grid = two_rooms()
    geodesic = grid.geodesic_field(np.array([3.5, 3.0]))
    state = PrivilegedState(np.array([0.5, 3.0, 0.0]), 0.0, np.array([3.5, 3.0, 0.0]), 3.0, geodesic)
    action = OracleNavigator().act(Observation((_FRAME,), "", 0.0, state))
    assert (action.kind, action.amount) == (ActionKind.FORWARD, 75)
    facing_up = PrivilegedState(state.position, math.pi / 2 - 0.05, state.goal_position, 3.0, geodesic)
    action = OracleNavigator().act(Observation((_FRAME,), "", 0.0, facing_up))
    assert (action.kind, action.amount) == (ActionKind.TURN_RIGHT, 45)


def test_oracle_without_privileged_state_is_a_navigator_error():
    with pytest.raises(NavigatorError, match="privileged"):
        OracleNavigator().act(Observation((_FRAME,), "go", 0.0))
    assert OracleNavigator.needs_privileged


def test_next_target_skips_corners_already_under_the_robot():
    path = np.array([[0.0, 0.0], [0.1, 0.0], [1.0, 0.0], [1.0, 2.0]])
    np.testing.assert_allclose(next_target(path, 0.25), [1.0, 0.0])
    np.testing.assert_allclose(next_target(path, 5.0), [1.0, 2.0])


def test_distance_to_polyline():
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]])
    points = np.array([[1.0, 0.5], [3.0, 1.0], [-1.0, 0.0], [2.0, 2.0]])
    np.testing.assert_allclose(distance_to_polyline_m(points, path), [0.5, 1.0, 1.0, 0.0])


def test_forward_only_never_stops_and_runs_into_the_wall():
    out = roll_out(ForwardOnlyNavigator(), two_rooms(), (0.6, 0.6), math.pi, (7.4, 0.6))
    assert not out.stopped
    assert out.collisions > 0


def test_random_is_reproducible_per_episode_and_covers_every_action():
    obs = Observation((_FRAME,), "walk", 0.0)

    def episode(nav: RandomNavigator, instruction: str) -> list:
        nav.reset(instruction)
        return [nav.act(obs) for _ in range(200)]

    a, b = RandomNavigator(seed=3), RandomNavigator(seed=3)
    episode(b, "some other episode first")
    assert episode(a, "walk to the sofa") == episode(b, "walk to the sofa")
    assert episode(a, "walk to the sofa") != episode(RandomNavigator(seed=4), "walk to the sofa")
    assert set(episode(a, "x")) == set(ALL_ACTIONS)


@pytest.mark.slow  # with --check ~25 s: 200 episodes, ~4,500 oracle queries (RxR's: 40, twice as long)
@pytest.mark.parametrize("split", ["val_unseen", "rxr_val_unseen"])
def test_oracle_reaches_the_goal_of_every_builtin_episode(sweep, split):
    from scenes import load_dataset

    dataset = load_dataset("builtin", split)
    assert len(dataset.episodes) > 0 and not dataset.rejected
    failures = []
    for episode in sweep(dataset.episodes):
        grid = dataset.scene(episode.scene_id).grid
        goal_xy = np.asarray(episode.goal.position)[:2]
        out = roll_out(
            OracleNavigator(),
            grid,
            episode.start_position[:2],
            episode.start_yaw_rad,
            goal_xy,
            episode.goal.radius_m,
        )
        final_m = grid.geodesic_field(goal_xy).distance_m(out.xy)
        if not (out.stopped and final_m < episode.goal.radius_m and out.collisions == 0):
            failures.append((episode.episode_id, out.stopped, round(final_m, 2), out.collisions, out.actions))
    assert not failures, f"{len(failures)} of {len(dataset.episodes)} episodes failed: {failures[:10]}"


def test_planning_two_metres_ahead_takes_the_actions_of_planning_to_the_goal():
    from scenes import load_dataset

    dataset = load_dataset("builtin", "val_unseen")
    whole = OracleNavigator(OracleConfig(plan_within_m=None))
    for episode in dataset.episodes[:6]:
        grid, goal_xy = dataset.scene(episode.scene_id).grid, np.asarray(episode.goal.position)[:2]
        start = (grid, episode.start_position[:2], episode.start_yaw_rad, goal_xy)
        assert roll_out(OracleNavigator(), *start).taken == roll_out(whole, *start).taken, episode.episode_id
