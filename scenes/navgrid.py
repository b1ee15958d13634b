"""Navigation grid of the robot's footprint, geodesic distance fields and shortest paths.

The grid marks where the robot's centre may be: walkable floor, at least `robot_radius_m` from any
obstacle or floor edge (Go2 is about 0.70 x 0.31 m; the default 0.25 m radius lets it pass an 80 cm
doorway, a circle around the whole body, 0.38 m, would not).

Geodesic distances come from Dijkstra on a 32-connected cell graph (all moves (dx, dy) with
max(|dx|, |dy|) <= 3 and gcd 1, each of its Euclidean length, valid only when every cell it crosses
is free). Its worst-case overestimate of a straight free-space distance is 1/cos(9.2 deg) - 1 = 1.3%,
against 8.2% for plain 8-connected moves, which keeps distances within the 3% we promise.

Two fields come from that graph. The METRIC one (edges weighted by length) gives distances and the
shortest path (episode geodesic distance, distance to goal, SPL, reference paths). The PLANNING one
(each edge's length times a cost that grows as the clearance to the nearest obstacle falls below
`PLANNING_CLEARANCE_M`) gives the path a navigator should walk: the shortest path hugs corners at the
robot radius, where a 0.70 m long body touches them with its head and swings into them with its
rear when it turns; the planning path keeps to the middle of doorways and corridors and keeps
`PLANNING_CLEARANCE_M` from furniture where the room allows, at the price of a slightly longer walk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra

GRID_RESOLUTION_M = 0.05
ROBOT_RADIUS_M = 0.25
#: clearance a planned path keeps from obstacles where there is room: the body's half length (0.35 m)
#: plus the rear's swing when turning in place and the walking robot's tracking error
PLANNING_CLEARANCE_M = 0.5
#: cost per metre on top of 1 at the robot radius, falling quadratically to 0 at PLANNING_CLEARANCE_M;
#: large enough that a detour of a metre or two is worth keeping off a table's corner
PLANNING_COST_WEIGHT = 10.0
#: a shortcut of the planning path may cost this fraction more than the cells it replaces (sampling
#: the cost along a segment and along the cells' chain differ by about this much)
PLANNING_COST_SLACK = 0.02
_MOVE_RADIUS_CELLS = 3


def _moves() -> list[tuple[int, int]]:
    """Half of the 32 primitive moves (the graph is undirected)."""
    r = _MOVE_RADIUS_CELLS
    out = []
    for dy in range(0, r + 1):
        for dx in range(-r, r + 1):
            if (dy == 0 and dx <= 0) or math.gcd(abs(dx), dy) != 1:
                continue
            out.append((dx, dy))
    return out


def _crossed_cells(dx: int, dy: int) -> list[tuple[int, int]]:
    """Cells (excluding both ends) a move's straight segment passes through, by dense sampling."""
    n = 8 * max(abs(dx), abs(dy))
    cells = []
    for k in range(1, n):
        t = k / n
        c = (round(t * dx), round(t * dy))
        if c not in ((0, 0), (dx, dy)) and c not in cells:
            cells.append(c)
    return cells


def rasterize_boxes(
    shape: tuple[int, int], origin_xy: np.ndarray, resolution_m: float, corners
) -> np.ndarray:
    """Cells whose centre lies inside any of the convex quads `corners` ((4, 2) xy arrays, any order
    around the quad)."""
    mask = np.zeros(shape, dtype=bool)
    h, w = shape
    for quad in corners:
        quad = np.asarray(quad, dtype=float)
        lo = np.floor((quad.min(axis=0) - origin_xy) / resolution_m).astype(int)
        hi = np.ceil((quad.max(axis=0) - origin_xy) / resolution_m).astype(int)
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0] + 1, w), min(hi[1] + 1, h)
        if x0 >= x1 or y0 >= y1:
            continue
        xs = origin_xy[0] + resolution_m * np.arange(x0, x1)
        ys = origin_xy[1] + resolution_m * np.arange(y0, y1)
        px, py = np.meshgrid(xs, ys)
        inside = np.ones(px.shape, dtype=bool)
        sign = None
        for i in range(4):
            a, b = quad[i], quad[(i + 1) % 4]
            cross = (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])
            if sign is None:
                sign = 1.0 if _quad_area(quad) > 0 else -1.0
            inside &= sign * cross >= -1e-9
        mask[y0:y1, x0:x1] |= inside
    return mask


def _quad_area(q: np.ndarray) -> float:
    x, y = q[:, 0], q[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


@dataclass(frozen=True)
class SegmentCells:
    """Sampled points of several segments, concatenated: their cells (clipped to the grid), whether each
    point lies off the grid, and per segment its first point, its number of points and its length."""

    iy: np.ndarray
    ix: np.ndarray
    outside: np.ndarray
    starts: np.ndarray
    counts: np.ndarray
    lengths_m: np.ndarray


@dataclass(frozen=True, eq=False)
class NavGrid:
    """`free[iy, ix]` is True where the robot's centre may be; cell (0, 0)'s centre is `origin_xy`."""

    origin_xy: np.ndarray  # (2,)
    resolution_m: float
    walkable: np.ndarray  # (H, W) bool: floor not covered by an obstacle (before inflation)
    free: np.ndarray  # (H, W) bool: walkable and at least robot_radius_m from anything else
    robot_radius_m: float = ROBOT_RADIUS_M
    _fields: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_masks(
        cls,
        floor: np.ndarray,
        obstacle: np.ndarray,
        origin_xy: np.ndarray,
        resolution_m: float = GRID_RESOLUTION_M,
        robot_radius_m: float = ROBOT_RADIUS_M,
    ) -> NavGrid:
        walkable = floor & ~obstacle
        clearance_m = ndimage.distance_transform_edt(walkable) * resolution_m
        free = clearance_m > robot_radius_m
        return cls(np.asarray(origin_xy, dtype=float), resolution_m, walkable, free, robot_radius_m)

    @property
    def shape(self) -> tuple[int, int]:
        return self.free.shape

    def cell_of(self, xy: np.ndarray) -> tuple[int, int]:
        """(iy, ix) of the cell containing xy, clipped to the grid."""
        f = (np.asarray(xy, dtype=float)[:2] - self.origin_xy) / self.resolution_m
        ix = int(np.clip(np.floor(f[0] + 0.5), 0, self.shape[1] - 1))
        iy = int(np.clip(np.floor(f[1] + 0.5), 0, self.shape[0] - 1))
        return iy, ix

    def cells_of(self, points_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(iy, ix) arrays of the cells containing each of (N, 2+) points: `cell_of` for many at once."""
        f = (np.asarray(points_xy, dtype=float)[:, :2] - self.origin_xy) / self.resolution_m
        ix = np.clip(np.floor(f[:, 0] + 0.5), 0, self.shape[1] - 1).astype(int)
        iy = np.clip(np.floor(f[:, 1] + 0.5), 0, self.shape[0] - 1).astype(int)
        return iy, ix

    def cell_centre(self, iy, ix) -> np.ndarray:
        """The (2,) centre of cell (iy, ix), or the (N, 2) centres of arrays of them."""
        return self.origin_xy + self.resolution_m * np.stack([ix, iy], axis=-1).astype(float)

    def in_bounds(self, xy: np.ndarray) -> bool:
        f = (np.asarray(xy, dtype=float)[:2] - self.origin_xy) / self.resolution_m
        return bool(-0.5 <= f[0] < self.shape[1] - 0.5 and -0.5 <= f[1] < self.shape[0] - 0.5)

    def is_free(self, xy: np.ndarray) -> bool:
        return self.in_bounds(xy) and bool(self.free[self.cell_of(xy)])

    def _segment_cells(self, a: np.ndarray, ends: np.ndarray) -> SegmentCells:
        """The cells of points at most half a cell apart along each segment a -> ends[k], both ends
        included, all segments in one pass (a planner asks for many shortcuts from one point)."""
        offsets = ends - a
        lengths_m = np.sqrt((offsets * offsets).sum(axis=1))
        counts = np.maximum(2, np.ceil(lengths_m / (0.5 * self.resolution_m)).astype(int) + 1)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        # np.linspace(0, 1, count) for every segment at once: index times step, the last exactly 1
        index = np.arange(counts.sum()) - np.repeat(starts, counts)
        fraction = index * np.repeat(1.0 / (counts - 1), counts)
        fraction[starts + counts - 1] = 1.0
        points = a + fraction[:, None] * np.repeat(offsets, counts, axis=0)
        f = np.floor((points - self.origin_xy) / self.resolution_m + 0.5).astype(int)
        h, w = self.shape
        outside = (f[:, 0] < 0) | (f[:, 1] < 0) | (f[:, 0] >= w) | (f[:, 1] >= h)
        iy, ix = np.clip(f[:, 1], 0, h - 1), np.clip(f[:, 0], 0, w - 1)
        return SegmentCells(iy, ix, outside, starts, counts, lengths_m)

    def _cells_along(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """(iy, ix) of points at most half a cell apart from a to b, both ends included (None when the
        segment leaves the grid)."""
        a, b = np.asarray(a, dtype=float)[:2], np.asarray(b, dtype=float)[:2]
        cells = self._segment_cells(a, b[None])
        return None if cells.outside.any() else (cells.iy, cells.ix)

    def line_of_sight(self, a: np.ndarray, b: np.ndarray) -> bool:
        """True when every point of the segment a-b lies on a free cell."""
        cells = self._cells_along(a, b)
        return cells is not None and bool(self.free[cells].all())

    def clearance_along_m(self, a: np.ndarray, b: np.ndarray) -> float:
        """The smallest clearance of the cells the segment a-b crosses (0 when it leaves the grid)."""
        cells = self._cells_along(a, b)
        return 0.0 if cells is None else float(self.clearance_m[cells].min())

    @cached_property
    def components(self) -> np.ndarray:
        """(H, W) int labels of 8-connected free regions; 0 where not free."""
        labels, _ = ndimage.label(self.free, structure=np.ones((3, 3), dtype=int))
        return labels

    def component_of(self, xy: np.ndarray) -> int:
        return int(self.components[self.cell_of(xy)]) if self.in_bounds(xy) else 0

    def nearest_free_cell(self, xy: np.ndarray) -> tuple[int, int]:
        iy, ix = self.cell_of(xy)
        if self.free[iy, ix]:
            return iy, ix
        iy2, ix2 = self._nearest_free_index[:, iy, ix]
        return int(iy2), int(ix2)

    @cached_property
    def _nearest_free_index(self) -> np.ndarray:
        if not self.free.any():
            raise ValueError("navigation grid has no free cell")
        return ndimage.distance_transform_edt(~self.free, return_distances=False, return_indices=True)

    @cached_property
    def clearance_m(self) -> np.ndarray:
        """(H, W) distance from each cell to the nearest non-walkable cell (0 on obstacles)."""
        return ndimage.distance_transform_edt(self.walkable) * self.resolution_m

    def clearance_at(self, xy: np.ndarray) -> float:
        """Clearance of the cell containing xy (0 off the grid)."""
        return float(self.clearance_m[self.cell_of(xy)]) if self.in_bounds(xy) else 0.0

    @cached_property
    def _edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(source node, destination node, length m) of every move between free cells."""
        h, w = self.shape
        free = self.free
        idx = np.arange(h * w).reshape(h, w)
        rows, cols, lengths = [], [], []
        for dx, dy in _moves():
            # source cells (y, x) with destination (y + dy, x + dx) inside the grid
            ys = slice(0, h - dy)
            xs = slice(max(0, -dx), w - max(0, dx))
            ok = free[ys, xs] & free[dy:h, xs.start + dx : xs.stop + dx]
            for cx, cy in _crossed_cells(dx, dy):
                ok &= free[cy : h - dy + cy, xs.start + cx : xs.stop + cx]
            src = idx[ys, xs][ok]
            rows.append(src)
            cols.append(src + dy * w + dx)
            lengths.append(np.full(src.shape, self.resolution_m * math.hypot(dx, dy)))
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(lengths)

    def _csr(self, weights: np.ndarray) -> csr_matrix:
        r, c, _ = self._edges
        n = self.free.size
        return coo_matrix((weights, (r, c)), shape=(n, n)).tocsr()

    @cached_property
    def _graph(self) -> csr_matrix:
        return self._csr(self._edges[2])

    @cached_property
    def planning_cost(self) -> np.ndarray:
        """(H, W) cost per metre of walking through each cell for the planning field (>= 1)."""
        band = max(PLANNING_CLEARANCE_M - self.robot_radius_m, self.resolution_m)
        shortfall = np.clip((PLANNING_CLEARANCE_M - self.clearance_m) / band, 0.0, None)
        return 1.0 + PLANNING_COST_WEIGHT * shortfall**2

    @cached_property
    def _planning_graph(self) -> csr_matrix:
        r, c, length = self._edges
        cost = self.planning_cost.ravel()
        return self._csr(length * 0.5 * (cost[r] + cost[c]))

    def geodesic_field(self, goal_xy: np.ndarray) -> GeodesicField:
        """Distance field to a goal (cached per goal cell). A goal off the free space is moved to the
        nearest free cell and the distance of that move is added to every value."""
        goal_xy = np.asarray(goal_xy, dtype=float)[:2]
        cell = self.nearest_free_cell(goal_xy)
        key = (cell, float(goal_xy[0]), float(goal_xy[1]))
        if key not in self._fields:
            dist, pred = dijkstra(
                self._graph, directed=False, indices=self._node(cell), return_predecessors=True
            )
            offset = float(np.linalg.norm(self.cell_centre(*cell) - goal_xy))
            self._fields[key] = GeodesicField(self, goal_xy, dist.reshape(self.shape) + offset, pred)
        return self._fields[key]

    def _node(self, cell: tuple[int, int]) -> int:
        return cell[0] * self.shape[1] + cell[1]


@dataclass(frozen=True, eq=False)
class GeodesicField:
    """Shortest-path distance to one goal from anywhere, and the path to walk there (vla_bridge's
    GeodesicOracle protocol: `distance_m` is metric, `path_from` follows the planning field).

    A point off the grid, in an obstacle or on a part of the free space the goal cannot be reached
    from gets the value of the nearest cell that reaches the goal plus the straight distance to that
    cell's centre: finite always, and growing away from the reachable space."""

    grid: NavGrid
    goal_xy: np.ndarray
    distance: np.ndarray  # (H, W) metres; inf where the goal cannot be reached
    predecessor: np.ndarray  # (H * W,) next node towards the goal, -9999 at the goal / unreachable

    @cached_property
    def reachable(self) -> np.ndarray:
        return np.isfinite(self.distance)

    @cached_property
    def _nearest_reachable(self) -> np.ndarray:
        return ndimage.distance_transform_edt(~self.reachable, return_distances=False, return_indices=True)

    def _snap(self, xy: np.ndarray) -> tuple[int, int]:
        iy, ix = self.grid.cell_of(xy)
        if self.reachable[iy, ix]:
            return iy, ix
        iy2, ix2 = self._nearest_reachable[:, iy, ix]
        return int(iy2), int(ix2)

    def distance_m(self, xy: np.ndarray) -> float:
        """O(1): bilinear between the four surrounding cell centres when all reach the goal."""
        p = np.asarray(xy, dtype=float)[:2]
        g = self.grid
        f = (p - g.origin_xy) / g.resolution_m
        ix0, iy0 = int(math.floor(f[0])), int(math.floor(f[1]))
        h, w = g.shape
        if 0 <= ix0 < w - 1 and 0 <= iy0 < h - 1:
            d4 = self.distance[iy0 : iy0 + 2, ix0 : ix0 + 2]
            if np.isfinite(d4).all():
                tx, ty = f[0] - ix0, f[1] - iy0
                top = d4[0, 0] * (1 - tx) + d4[0, 1] * tx
                bottom = d4[1, 0] * (1 - tx) + d4[1, 1] * tx
                return float(top * (1 - ty) + bottom * ty)
        iy, ix = self._snap(p)
        return float(self.distance[iy, ix] + np.linalg.norm(p - g.cell_centre(iy, ix)))

    @cached_property
    def _planning_predecessor(self) -> np.ndarray:
        goal_node = self.grid._node(self.grid.nearest_free_cell(self.goal_xy))
        _, pred = dijkstra(
            self.grid._planning_graph, directed=False, indices=goal_node, return_predecessors=True
        )
        return pred

    def _walk(self, xy: np.ndarray, predecessor: np.ndarray) -> np.ndarray:
        """xy, the cell centres along `predecessor` from xy's (snapped) cell to the goal, the goal."""
        p = np.asarray(xy, dtype=float)[:2]
        g = self.grid
        node = g._node(self._snap(p))
        cells = [node]
        while predecessor[node] >= 0:
            node = int(predecessor[node])
            cells.append(node)
        cells = np.array(cells)
        return np.vstack([p, g.cell_centre(cells // g.shape[1], cells % g.shape[1]), self.goal_xy])

    def shortest_path_from(self, xy: np.ndarray) -> np.ndarray:
        """(K, 2) waypoints of the shortest path from xy to the goal (its length is `distance_m`)."""
        return simplify_path(self.grid, self._walk(xy, self.predecessor))

    def path_from(self, xy: np.ndarray, within_m: float | None = None) -> np.ndarray:
        """(K, 2) waypoints of the path to walk from xy to the goal: the planning field's, which keeps
        clear of obstacles where there is room (see the module docstring); simplified only where the
        straight line costs no more than the cells it replaces. With `within_m`, only its waypoints up to
        the first at least that far along it (the same ones): for a planner that looks no further, as
        simplifying costs per point."""
        walk = self._walk(xy, self._planning_predecessor)
        return simplify_path(self.grid, walk, keep_cost=True, within_m=within_m)


def simplify_path(
    grid: NavGrid, pts: np.ndarray, keep_cost: bool = False, within_m: float | None = None
) -> np.ndarray:
    """Greedy line-of-sight shortcutting: from each kept point jump to the last point still in
    sight (stopping at the first one that is not). With `keep_cost`, a shortcut must also cost no
    more in the planning field than the points it replaces (within PLANNING_COST_SLACK), so that
    shortcutting does not cut back into the band near obstacles the planning field kept out of.
    With `within_m`, it stops at the first kept point that far along the kept path."""
    pts = np.asarray(pts, dtype=float)[:, :2]
    n = len(pts)
    cumulative = None
    if keep_cost:
        # the legs of a chain of cells, each costed by its two ends' cells
        cost = grid.planning_cost[grid.cells_of(pts)]
        legs = np.linalg.norm(np.diff(pts, axis=0), axis=1) * 0.5 * (cost[:-1] + cost[1:])
        cumulative = np.concatenate([[0.0], np.cumsum(legs)])
    out = [pts[0]]
    i, kept_m = 0, 0.0
    while i < n - 1 and (within_m is None or kept_m < within_m):
        j = i + 1 + _shortcuts_in_a_row(grid, pts, i, cumulative)
        kept_m += float(np.linalg.norm(pts[j] - pts[i]))
        out.append(pts[j])
        i = j
    res = [out[0]]
    for q in out[1:]:
        if np.linalg.norm(q - res[-1]) > 1e-9:
            res.append(q)
    if len(res) == 1:
        res.append(res[0])
    return np.array(res)


#: shortcuts from one point checked together, in one pass over their sampled cells: a first window, then
#: doubling ones up to the largest (most runs end within the first few points)
_FIRST_WINDOW, _LARGEST_WINDOW = 4, 32


def _shortcuts_in_a_row(grid: NavGrid, pts: np.ndarray, i: int, cumulative: np.ndarray | None) -> int:
    """How many of i -> i+2, i -> i+3, ... are acceptable before the first that is not."""
    count, start, window = 0, i + 2, _FIRST_WINDOW
    while start < len(pts):
        ks = np.arange(start, min(start + window, len(pts)))
        ok = _acceptable_shortcuts(grid, pts, i, ks, cumulative)
        run = len(ok) if ok.all() else int(np.argmin(ok))
        count += run
        if run < len(ok):
            break
        start, window = start + window, min(2 * window, _LARGEST_WINDOW)
    return count


def _acceptable_shortcuts(
    grid: NavGrid, pts: np.ndarray, i: int, ks: np.ndarray, cumulative: np.ndarray | None
) -> np.ndarray:
    """Per k: the segment i -> k stays on free cells of the grid and, given the planning cost's
    `cumulative`, costs no more than the points it replaces."""
    cells = grid._segment_cells(pts[i], pts[ks])
    starts = cells.starts
    ok = ~np.logical_or.reduceat(cells.outside, starts) & np.logical_and.reduceat(
        grid.free[cells.iy, cells.ix], starts
    )
    if cumulative is None:
        return ok
    mean_cost = np.add.reduceat(grid.planning_cost[cells.iy, cells.ix], starts) / cells.counts
    replaced = (cumulative[ks] - cumulative[i]) * (1.0 + PLANNING_COST_SLACK)
    return ok & (cells.lengths_m * mean_cost <= replaced)


def path_length_m(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=1).sum())
