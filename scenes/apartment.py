"""Deterministic procedural apartments: rooms, doorways, walls with thickness and furniture.

Seed in, same apartment out on any machine: every draw comes from a numpy PCG64 Generator seeded
explicitly, every length is an integer number of centimetres, and nothing iterates over a set or
depends on dict order. The layout is a binary space partition of a rectangle; doors form a random
spanning tree of the rooms' adjacency (plus a few extra loops); furniture is placed by rejection
sampling that keeps every room's free space one connected piece reachable from its doors.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from scenes.catalogue import CATEGORY_BY_NAME, ROOM_TYPE_BY_NAME, ROOM_TYPES, Category
from scenes.navgrid import GRID_RESOLUTION_M, ROBOT_RADIUS_M, rasterize_boxes
from scenes.semantic import SemanticObject

GENERATOR_VERSION = "apartment-v1"
WALL_THICKNESS_CM = 12
WALL_HEIGHT_CM = 250
FLOOR_THICKNESS_CM = 10
MIN_ROOM_CM = 250
DOOR_HALF_WIDTH_CM = (45, 55)  # doorways 0.90 - 1.10 m wide
DOOR_END_MARGIN_CM = 50  # a doorway keeps this far from the end of the wall it is cut in
DOOR_CLEARANCE_DEPTH_CM = 110  # no furniture this deep in front of a doorway
EXTRA_DOOR_PROBABILITY = 0.3
MIN_ROOMS, MAX_ROOMS = 3, 8
_MIN_COMPONENT_CELLS = 100  # free pieces smaller than 0.25 m^2 are not places to go


@dataclass(frozen=True)
class Room:
    name: str
    rect_cm: tuple[int, int, int, int]  # x0, y0, x1, y1 of the wall centre lines

    @property
    def rect_m(self) -> np.ndarray:
        return np.array(self.rect_cm, dtype=float) / 100.0

    def contains(self, xy: np.ndarray) -> bool:
        """Inside the room's walls (the wall thickness itself belongs to no room)."""
        x0, y0, x1, y1 = self.rect_m
        t = WALL_THICKNESS_CM / 200.0
        return bool(x0 + t <= xy[0] <= x1 - t and y0 + t <= xy[1] <= y1 - t)


@dataclass(frozen=True)
class Door:
    rooms: tuple[str, str]
    axis: str  # "x": in a wall running along x (at y = line_cm); "y": along y (at x = line_cm)
    line_cm: int
    centre_cm: int  # along the wall
    half_width_cm: int

    @property
    def centre_xy_m(self) -> np.ndarray:
        if self.axis == "x":
            return np.array([self.centre_cm, self.line_cm], dtype=float) / 100.0
        return np.array([self.line_cm, self.centre_cm], dtype=float) / 100.0

    @property
    def width_m(self) -> float:
        return 2 * self.half_width_cm / 100.0


@dataclass(frozen=True)
class Apartment:
    seed: int
    scene_id: str
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    walls: tuple[SemanticObject, ...]
    floors: tuple[SemanticObject, ...]
    objects: tuple[SemanticObject, ...]  # furniture

    @property
    def wall_height_m(self) -> float:
        return WALL_HEIGHT_CM / 100.0

    @property
    def bounds_xy(self) -> np.ndarray:
        r = np.array([room.rect_cm for room in self.rooms], dtype=float) / 100.0
        t = WALL_THICKNESS_CM / 200.0
        return np.array([[r[:, 0].min() - t, r[:, 1].min() - t], [r[:, 2].max() + t, r[:, 3].max() + t]])

    def room_at(self, xy: np.ndarray) -> Room | None:
        for room in self.rooms:
            if room.contains(xy):
                return room
        return None

    def semantic_dict(self) -> dict:
        return {
            "generator_version": GENERATOR_VERSION,
            "seed": self.seed,
            "scene_id": self.scene_id,
            "floor_height_m": 0.0,
            "wall_height_m": self.wall_height_m,
            "rooms": [{"name": r.name, "rect_m": [v / 100.0 for v in r.rect_cm]} for r in self.rooms],
            "doors": [
                {"rooms": list(d.rooms), "centre_xy_m": d.centre_xy_m.tolist(), "width_m": d.width_m}
                for d in self.doors
            ],
            "objects": [o.to_json() for o in self.objects],
            "walls": [o.to_json() for o in self.walls],
            "floors": [o.to_json() for o in self.floors],
        }

    def semantic_json(self) -> str:
        """Canonical text: same seed, same bytes."""
        return json.dumps(self.semantic_dict(), sort_keys=True, indent=1) + "\n"


def scene_id_for_seed(seed: int) -> str:
    return f"apt_{seed:07d}"


def generate_apartment(seed: int) -> Apartment:
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0xA9A7]))
    for _attempt in range(100):
        layout = _layout(rng)
        if layout is not None:
            break
    else:  # pragma: no cover - a layout is found within a few attempts for every seed tried
        raise RuntimeError(f"no connected apartment layout for seed {seed}")
    rects, doors_raw = layout
    names = _room_names(rng, rects)
    rooms = tuple(Room(names[i], rects[i]) for i in range(len(rects)))
    doors = tuple(
        Door((names[i], names[j]), axis, line, centre, hw) for i, j, axis, line, centre, hw in doors_raw
    )
    walls = _walls(rooms, doors)
    floors = tuple(
        SemanticObject(
            name=f"floor_{k:02d}",
            category="floor",
            colour="",
            room=room.name,
            centre=(
                (room.rect_cm[0] + room.rect_cm[2]) / 200.0,
                (room.rect_cm[1] + room.rect_cm[3]) / 200.0,
                -FLOOR_THICKNESS_CM / 200.0,
            ),
            half_size=(
                (room.rect_cm[2] - room.rect_cm[0]) / 200.0,
                (room.rect_cm[3] - room.rect_cm[1]) / 200.0,
                FLOOR_THICKNESS_CM / 200.0,
            ),
            material="floor",
        )
        for k, room in enumerate(rooms)
    )
    objects = _furnish(rng, rooms, doors)
    return Apartment(seed, scene_id_for_seed(seed), rooms, doors, walls, floors, objects)


def _cm(rng: np.random.Generator, lo: int, hi: int) -> int:
    """Uniform integer in [lo, hi] (inclusive)."""
    return int(rng.integers(lo, hi + 1))


def _layout(rng: np.random.Generator):
    n = _cm(rng, MIN_ROOMS, MAX_ROOMS)
    area_cm2 = n * _cm(rng, 12, 18) * 10_000
    aspect = _cm(rng, 100, 160) / 100.0
    width = int(round(math.sqrt(area_cm2 * aspect) / 10.0)) * 10
    depth = int(round(area_cm2 / width / 10.0)) * 10
    rects = [(0, 0, width, depth)]
    while len(rects) < n:
        order = sorted(range(len(rects)), key=lambda i: (-_area(rects[i]), i))
        for i in order:
            x0, y0, x1, y1 = rects[i]
            along_x = (x1 - x0) >= (y1 - y0)
            length = (x1 - x0) if along_x else (y1 - y0)
            if length < 2 * MIN_ROOM_CM:
                continue
            cut = _cm(rng, MIN_ROOM_CM // 10, (length - MIN_ROOM_CM) // 10) * 10
            if along_x:
                rects[i : i + 1] = [(x0, y0, x0 + cut, y1), (x0 + cut, y0, x1, y1)]
            else:
                rects[i : i + 1] = [(x0, y0, x1, y0 + cut), (x0, y0 + cut, x1, y1)]
            break
        else:
            return None
    candidates = _adjacent_pairs(rects)
    parent = list(range(n))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    doors = []
    for k in rng.permutation(len(candidates)):
        i, j, axis, line, lo, hi = candidates[int(k)]
        joins = find(i) != find(j)
        if joins or rng.random() < EXTRA_DOOR_PROBABILITY:
            if joins:
                parent[find(i)] = find(j)
            hw = _cm(rng, *DOOR_HALF_WIDTH_CM)
            centre = _cm(rng, lo + DOOR_END_MARGIN_CM + hw, hi - DOOR_END_MARGIN_CM - hw)
            doors.append((i, j, axis, line, centre, hw))
    if len({find(i) for i in range(n)}) != 1:
        return None
    doors.sort(key=lambda d: (d[0], d[1], d[2], d[3], d[4]))
    return rects, doors


def _area(r) -> int:
    return (r[2] - r[0]) * (r[3] - r[1])


def _adjacent_pairs(rects):
    """(i, j, axis, line, lo, hi): rooms i and j share the wall segment lo..hi on `line`."""
    need = 2 * (DOOR_END_MARGIN_CM + DOOR_HALF_WIDTH_CM[1])
    out = []
    for i, a in enumerate(rects):
        for j in range(i + 1, len(rects)):
            b = rects[j]
            for axis, line_ok, line, lo, hi in (
                (
                    "y",
                    a[2] == b[0] or b[2] == a[0],
                    a[2] if a[2] == b[0] else a[0],
                    max(a[1], b[1]),
                    min(a[3], b[3]),
                ),
                (
                    "x",
                    a[3] == b[1] or b[3] == a[1],
                    a[3] if a[3] == b[1] else a[1],
                    max(a[0], b[0]),
                    min(a[2], b[2]),
                ),
            ):
                if line_ok and hi - lo >= need:
                    out.append((i, j, axis, line, lo, hi))
    return out


def _room_names(rng: np.random.Generator, rects) -> list[str]:
    """Distinct room types: the largest room is the living room, the most elongated the hallway
    (when the apartment has one), the rest at random."""
    n = len(rects)
    others = [t.name for t in ROOM_TYPES if t.name != "living room"]
    chosen = [others[int(k)] for k in rng.permutation(len(others))[: n - 1]]
    names: list[str | None] = [None] * n
    by_area = sorted(range(n), key=lambda i: (-_area(rects[i]), i))
    names[by_area[0]] = "living room"
    if "hallway" in chosen:
        rest = [i for i in range(n) if names[i] is None]
        elong = max(rest, key=lambda i: (_elongation(rects[i]), -i))
        names[elong] = "hallway"
        chosen.remove("hallway")
    free_slots = [i for i in range(n) if names[i] is None]
    for i, name in zip(free_slots, chosen, strict=True):
        names[i] = name
    return names


def _elongation(r) -> float:
    w, h = r[2] - r[0], r[3] - r[1]
    return max(w, h) / min(w, h)


#: a wall line: its axis ("x": the wall runs along x) and its fixed coordinate, cm
_WallLine = tuple[str, int]


def _wall_lines(rooms: tuple[Room, ...]) -> dict[_WallLine, list[list]]:
    """Every room side as a segment [lo, hi, room name] on its wall line."""
    lines: dict[_WallLine, list[list]] = {}
    for room in rooms:
        x0, y0, x1, y1 = room.rect_cm
        for key, lo, hi in (
            (("x", y0), x0, x1),
            (("x", y1), x0, x1),
            (("y", x0), y0, y1),
            (("y", x1), y0, y1),
        ):
            lines.setdefault(key, []).append([lo, hi, room.name])
    return lines


def _merged(segments: list[list]) -> list[list[int]]:
    """Overlapping or touching segments (sorted) joined into spans [lo, hi]."""
    merged: list[list[int]] = []
    for lo, hi, _ in segments:
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    return merged


def _door_cuts(doors: tuple[Door, ...], line: _WallLine) -> list[tuple[int, int]]:
    axis, at = line
    return sorted(
        (d.centre_cm - d.half_width_cm, d.centre_cm + d.half_width_cm)
        for d in doors
        if d.axis == axis and d.line_cm == at
    )


def _pieces(lo: int, hi: int, cuts: list[tuple[int, int]]) -> list[tuple[int, int, bool, bool]]:
    """The span cut at its doorways: (start, end, start is the span's end, end is the span's end)."""
    pieces = []
    start, start_is_end = lo, True
    for c0, c1 in cuts:
        if lo <= c0 and c1 <= hi:
            pieces.append((start, c0, start_is_end, False))
            start, start_is_end = c1, False
    pieces.append((start, hi, start_is_end, True))
    return [p for p in pieces if p[1] > p[0]]


def _wall_box(line: _WallLine, piece: tuple[int, int, bool, bool]):
    """Centre and half size (m) of a wall piece; along x, ends that are not doorway edges are lengthened
    by half the thickness, which closes the corners."""
    (axis, at), (a, b, ext_a, ext_b) = line, piece
    t, h = WALL_THICKNESS_CM, WALL_HEIGHT_CM
    if axis == "x":
        a2 = a - (t // 2 if ext_a else 0)
        b2 = b + (t // 2 if ext_b else 0)
        return ((a2 + b2) / 200.0, at / 100.0, h / 200.0), ((b2 - a2) / 200.0, t / 200.0, h / 200.0)
    return (at / 100.0, (a + b) / 200.0, h / 200.0), (t / 200.0, (b - a) / 200.0, h / 200.0)


def _walls(rooms: tuple[Room, ...], doors: tuple[Door, ...]) -> tuple[SemanticObject, ...]:
    """One box per straight wall piece between doorways, named by the rooms it touches."""
    lines = _wall_lines(rooms)
    walls = []
    for line in sorted(lines):
        segments = sorted(lines[line])
        cuts = _door_cuts(doors, line)
        for lo, hi in _merged(segments):
            for piece in _pieces(lo, hi, cuts):
                a, b = piece[0], piece[1]
                touching = sorted({name for s_lo, s_hi, name in segments if s_lo < b and a < s_hi})
                centre, half = _wall_box(line, piece)
                walls.append(
                    SemanticObject(
                        name=f"wall_{len(walls):03d}",
                        category="wall",
                        colour="white",
                        room="/".join(touching),
                        centre=centre,
                        half_size=half,
                        material="plaster",
                    )
                )
    return tuple(walls)


@dataclass
class _RoomPlan:
    """Room-local occupancy used while placing furniture (5 cm cells, same inflation as the grid)."""

    room: Room
    interior_cm: tuple[int, int, int, int]
    door_zones_cm: list[tuple[int, int, int, int]]
    entries_cm: list[tuple[int, int]]
    solids_cm: list[tuple[int, int, int, int]]
    rugs_cm: list[tuple[int, int, int, int]]

    def connected_with(self, rect: tuple[int, int, int, int]) -> bool:
        x0, y0, x1, y1 = self.interior_cm
        res = GRID_RESOLUTION_M
        origin = np.array([x0, y0], dtype=float) / 100.0 + res / 2
        shape = (int((y1 - y0) / 100.0 / res), int((x1 - x0) / 100.0 / res))
        quads = [_rect_quad(r) for r in [*self.solids_cm, rect]]
        occupied = rasterize_boxes(shape, origin, res, quads)
        # the room's doorways open its free space beyond the interior edge: pad there with floor
        clearance = ndimage.distance_transform_edt(np.pad(~occupied, 1, constant_values=False))[1:-1, 1:-1]
        free = clearance * res > ROBOT_RADIUS_M
        for ex, ey in self.entries_cm:
            ix = int((ex - x0) / 100.0 / res)
            iy = int((ey - y0) / 100.0 / res)
            ix, iy = min(max(ix, 0), shape[1] - 1), min(max(iy, 0), shape[0] - 1)
            free[max(iy - 6, 0) : iy + 7, max(ix - 6, 0) : ix + 7] = True
        labels, n = ndimage.label(free, structure=np.ones((3, 3), dtype=int))
        sizes = np.bincount(labels.ravel())[1:]
        big = [k + 1 for k in range(n) if sizes[k] >= _MIN_COMPONENT_CELLS]
        if len(big) != 1:
            return False
        for ex, ey in self.entries_cm:
            ix = min(max(int((ex - x0) / 100.0 / res), 0), shape[1] - 1)
            iy = min(max(int((ey - y0) / 100.0 / res), 0), shape[0] - 1)
            if labels[iy, ix] != big[0]:
                return False
        return True


def _rect_quad(r: tuple[int, int, int, int]) -> np.ndarray:
    x0, y0, x1, y1 = (v / 100.0 for v in r)
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])


def _overlaps(a, b, margin: int) -> bool:
    return a[0] < b[2] + margin and b[0] < a[2] + margin and a[1] < b[3] + margin and b[1] < a[3] + margin


def _room_plan(room: Room, doors: tuple[Door, ...]) -> _RoomPlan:
    x0, y0, x1, y1 = room.rect_cm
    t = WALL_THICKNESS_CM // 2 + 1
    interior = (x0 + t, y0 + t, x1 - t, y1 - t)
    zones, entries = [], []
    depth = DOOR_CLEARANCE_DEPTH_CM
    for d in doors:
        if room.name not in d.rooms:
            continue
        a, b = d.centre_cm - d.half_width_cm - 20, d.centre_cm + d.half_width_cm + 20
        if d.axis == "x":
            inward = 1 if d.line_cm == y0 else -1
            zones.append(
                (a, min(d.line_cm, d.line_cm + inward * depth), b, max(d.line_cm, d.line_cm + inward * depth))
            )
            entries.append((d.centre_cm, d.line_cm + inward * (t + 5)))
        else:
            inward = 1 if d.line_cm == x0 else -1
            zones.append(
                (min(d.line_cm, d.line_cm + inward * depth), a, max(d.line_cm, d.line_cm + inward * depth), b)
            )
            entries.append((d.line_cm + inward * (t + 5), d.centre_cm))
    return _RoomPlan(room, interior, zones, entries, [], [])


def _furnish(rng: np.random.Generator, rooms: tuple[Room, ...], doors: tuple[Door, ...]):
    used_colours: dict[str, list[str]] = {}
    objects: list[SemanticObject] = []
    for room in rooms:
        rtype = ROOM_TYPE_BY_NAME[room.name]
        plan = _room_plan(room, doors)
        area_m2 = _area(room.rect_cm) / 10_000
        n_extra = min(len(rtype.optional), int(np.clip(area_m2 // 4, 2, 6)))
        extra = [rtype.optional[int(k)] for k in rng.permutation(len(rtype.optional))[:n_extra]]
        for cat_name in [*rtype.required, *extra]:
            cat = CATEGORY_BY_NAME[cat_name]
            placed = _place(rng, plan, cat)
            if placed is None:
                continue
            rect, yaw, size = placed
            colour = _pick_colour(rng, cat, used_colours)
            w, d, h = size
            z = h / 200.0
            objects.append(
                SemanticObject(
                    name=f"{cat.name.replace(' ', '_')}_{len(objects):03d}",
                    category=cat.name,
                    colour=colour,
                    room=room.name,
                    centre=((rect[0] + rect[2]) / 200.0, (rect[1] + rect[3]) / 200.0, z),
                    half_size=(w / 200.0, d / 200.0, h / 200.0),
                    yaw_rad=yaw,
                    material=cat.material,
                    solid=cat.solid,
                )
            )
    return tuple(objects)


def _pick_colour(rng: np.random.Generator, cat: Category, used: dict[str, list[str]]) -> str:
    """A colour not yet used by this category in the apartment when one is left, so that "the blue
    sofa" names one object."""
    taken = used.setdefault(cat.name, [])
    left = [c for c in cat.colours if c not in taken] or list(cat.colours)
    colour = left[int(rng.integers(len(left)))]
    taken.append(colour)
    return colour


_YAW_BY_WALL = (0.0, math.pi, -math.pi / 2, math.pi / 2)  # south, north, west, east: front faces inward


def _place(rng: np.random.Generator, plan: _RoomPlan, cat: Category):
    ix0, iy0, ix1, iy1 = plan.interior_cm
    for _ in range(40):
        w = _cm(rng, *cat.width_cm)
        d = _cm(rng, *cat.depth_cm)
        h = _cm(rng, *cat.height_cm)
        if cat.against_wall:
            side = int(rng.integers(4))
            yaw = _YAW_BY_WALL[side]
            fw, fd = (w, d) if side < 2 else (d, w)
            if fw > ix1 - ix0 or fd > iy1 - iy0:
                continue
            if side < 2:
                x = _cm(rng, ix0, ix1 - fw)
                y = iy0 if side == 0 else iy1 - fd
            else:
                y = _cm(rng, iy0, iy1 - fd)
                x = ix0 if side == 2 else ix1 - fw
        else:
            quarter = int(rng.integers(2))
            yaw = (0.0, math.pi / 2)[quarter]
            fw, fd = (w, d) if quarter == 0 else (d, w)
            margin = 40
            if fw + 2 * margin > ix1 - ix0 or fd + 2 * margin > iy1 - iy0:
                continue
            x = _cm(rng, ix0 + margin, ix1 - margin - fw)
            y = _cm(rng, iy0 + margin, iy1 - margin - fd)
        rect = (x, y, x + fw, y + fd)
        if not cat.solid:
            if any(_overlaps(rect, r, 10) for r in plan.rugs_cm):
                continue
            plan.rugs_cm.append(rect)
            return rect, yaw, (w, d, h)
        if any(_overlaps(rect, r, 10) for r in plan.solids_cm):
            continue
        if any(_overlaps(rect, z, 0) for z in plan.door_zones_cm):
            continue
        if not plan.connected_with(rect):
            continue
        plan.solids_cm.append(rect)
        return rect, yaw, (w, d, h)
    return None
