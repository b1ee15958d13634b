"""Navigation grid: geodesic distances against layouts with known answers, doorways, shortest paths
and the clearance-keeping paths a navigator walks."""

import math

import numpy as np
import pytest

from scenes.navgrid import PLANNING_CLEARANCE_M, NavGrid, path_length_m, rasterize_boxes

RES = 0.05


def _grid(width_m, height_m, walls=(), radius_m=0.0):
    """A rectangular floor with axis-aligned wall rectangles (x0, y0, x1, y1) in metres."""
    shape = (int(round(height_m / RES)) + 1, int(round(width_m / RES)) + 1)
    origin = np.zeros(2)
    floor = np.ones(shape, dtype=bool)
    quads = [np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]) for x0, y0, x1, y1 in walls]
    obstacle = rasterize_boxes(shape, origin, RES, quads)
    # the floor's own edge is a boundary too
    floor[0, :] = floor[-1, :] = floor[:, 0] = floor[:, -1] = False
    return NavGrid.from_masks(floor, obstacle, origin, RES, radius_m)


@pytest.mark.parametrize("target", [(9.0, 5.0), (9.0, 1.6), (2.0, 5.5), (8.3, 3.9), (4.5, 1.0)])
def test_open_room_distance_is_euclidean_within_3_percent(target):
    grid = _grid(10.0, 6.0)
    field = grid.geodesic_field(np.array([1.0, 1.0]))
    true = math.dist((1.0, 1.0), target)
    assert field.distance_m(np.array(target)) == pytest.approx(true, rel=0.03)


def test_distance_around_a_wall_end_matches_the_taut_string():
    # wall x in [4.95, 5.05], y in [0, 7]: the shortest path from (2, 2) to (8, 2) bends over its end
    grid = _grid(10.0, 10.0, walls=[(4.95, 0.0, 5.05, 7.0)])
    field = grid.geodesic_field(np.array([8.0, 2.0]))
    corner_a, corner_b = (4.95, 7.0), (5.05, 7.0)
    true = math.dist((2.0, 2.0), corner_a) + 0.1 + math.dist(corner_b, (8.0, 2.0))
    assert field.distance_m(np.array([2.0, 2.0])) == pytest.approx(true, rel=0.03)
    path = field.shortest_path_from(np.array([2.0, 2.0]))
    assert path[0] == pytest.approx([2.0, 2.0])
    assert path[-1] == pytest.approx([8.0, 2.0])
    assert path_length_m(path) == pytest.approx(true, rel=0.03)
    assert path[:, 1].max() > 7.0  # it goes round the wall, not through it
    for a, b in zip(path[:-1], path[1:], strict=True):
        assert grid.line_of_sight(a, b)


def test_l_shaped_corridor_distance():
    # 2 m wide corridor going east along y in [0, 2] then north along x in [8, 10]
    grid = _grid(10.0, 10.0, walls=[(0.0, 2.0, 8.0, 10.0)], radius_m=0.0)
    field = grid.geodesic_field(np.array([9.0, 9.0]))
    start = np.array([1.0, 1.0])
    # taut string: from (1, 1) to the inner corner (8, 2), then to (9, 9)
    true = math.dist((1.0, 1.0), (8.0, 2.0)) + math.dist((8.0, 2.0), (9.0, 9.0))
    assert field.distance_m(start) == pytest.approx(true, rel=0.03)


def _doorway_grid(door_width_m, radius_m=0.25):
    # two rooms split by a 0.12 m wall at x = 5 with a doorway centred at y = 3
    lo, hi = 3.0 - door_width_m / 2, 3.0 + door_width_m / 2
    walls = [(4.94, 0.0, 5.06, lo), (4.94, hi, 5.06, 6.0)]
    return _grid(10.0, 6.0, walls=walls, radius_m=radius_m)


def test_80cm_doorway_is_passable_for_the_robot():
    grid = _doorway_grid(0.80)
    a, b = np.array([2.0, 3.0]), np.array([8.0, 3.0])
    assert grid.is_free(a) and grid.is_free(b)
    assert grid.component_of(a) == grid.component_of(b) != 0
    assert grid.geodesic_field(b).distance_m(a) == pytest.approx(6.0, rel=0.03)


def test_doorway_narrower_than_the_robot_is_not():
    grid = _doorway_grid(0.45)
    assert grid.component_of(np.array([2.0, 3.0])) != grid.component_of(np.array([8.0, 3.0]))


def test_points_off_the_free_space_get_a_finite_growing_distance():
    grid = _doorway_grid(0.80)
    field = grid.geodesic_field(np.array([8.0, 3.0]))
    inside = field.distance_m(np.array([9.5, 3.0]))
    in_wall = field.distance_m(np.array([5.0, 1.0]))
    off_grid = field.distance_m(np.array([30.0, 3.0]))
    assert math.isfinite(in_wall) and math.isfinite(off_grid)
    assert off_grid > inside + 19.0  # at least the straight distance back onto the grid
    assert in_wall > 0.0


def test_unreachable_part_of_the_grid_is_finite_not_inf():
    grid = _doorway_grid(0.30)  # closed for the robot: the left room cannot reach the goal
    field = grid.geodesic_field(np.array([8.0, 3.0]))
    assert math.isfinite(field.distance_m(np.array([2.0, 3.0])))


def test_components_count_separated_regions():
    grid = _grid(10.0, 4.0, walls=[(4.9, 0.0, 5.1, 4.0)], radius_m=0.1)
    labels = grid.components
    assert len(np.unique(labels[labels > 0])) == 2


def _min_clearance_m(grid, path):
    return min(grid.clearance_along_m(a, b) for a, b in zip(path[:-1], path[1:], strict=True))


def test_walked_path_keeps_clear_of_a_table_the_shortest_path_grazes():
    # a 1 x 1 m table in the middle of a 10 x 6 m room, start and goal level with its near edge
    grid = _grid(10.0, 6.0, walls=[(4.5, 2.0, 5.5, 3.0)], radius_m=0.25)
    start, goal = np.array([1.0, 2.75]), np.array([9.0, 2.75])
    field = grid.geodesic_field(goal)
    shortest = field.shortest_path_from(start)
    walked = field.path_from(start)
    assert _min_clearance_m(grid, shortest) < 0.35
    assert _min_clearance_m(grid, walked) >= PLANNING_CLEARANCE_M - 2 * RES
    assert walked[0] == pytest.approx(start) and walked[-1] == pytest.approx(goal)
    # the detour is short, and the metric distance is still the shortest path's
    assert path_length_m(walked) < 1.1 * path_length_m(shortest)
    assert field.distance_m(start) == pytest.approx(path_length_m(shortest), rel=0.03)


def _ys_where_path_crosses(path, x):
    """The y of every point where the polyline crosses the vertical line at x."""
    return [
        a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0])
        for a, b in zip(path[:-1], path[1:], strict=True)
        if a[0] != b[0] and min(a[0], b[0]) <= x <= max(a[0], b[0])
    ]


def test_walked_path_goes_through_the_middle_of_an_80cm_doorway():
    grid = _doorway_grid(0.80)
    # start and goal off the door's axis: the shortest path clips a jamb at the robot radius
    start, goal = np.array([2.0, 1.0]), np.array([8.0, 5.0])
    field = grid.geodesic_field(goal)
    assert _min_clearance_m(grid, field.shortest_path_from(start)) < 0.3
    walked = field.path_from(start)
    assert _min_clearance_m(grid, walked) >= 0.4 - 2 * RES  # 0.4 m is the middle of the doorway
    (y_door,) = _ys_where_path_crosses(walked, 5.0)
    assert y_door == pytest.approx(3.0, abs=2 * RES)


def test_walked_path_keeps_to_the_middle_of_a_corridor():
    # a 1.2 m wide corridor (y in [0, 1.2]: the floor's edge below, a wall above), start and goal
    # near its lower side, where the shortest path runs all the way
    grid = _grid(10.0, 3.0, walls=[(0.0, 1.2, 10.0, 3.0)], radius_m=0.25)
    start, goal = np.array([0.5, 0.35]), np.array([9.5, 0.35])
    walked = grid.geodesic_field(goal).path_from(start)
    for x in np.arange(2.0, 8.01, 0.5):
        (y,) = _ys_where_path_crosses(walked, x)
        assert 0.5 - RES <= y <= 0.7 + RES  # the band where the clearance is at least 0.5 m


def test_cells_of_many_points_are_each_points_cell_clipped_to_the_grid():
    grid = _grid(3.0, 2.0)
    points = np.random.default_rng(0).uniform(-1.0, 4.0, size=(500, 2))
    iy, ix = grid.cells_of(points)
    assert list(zip(iy.tolist(), ix.tolist(), strict=True)) == [grid.cell_of(p) for p in points]
