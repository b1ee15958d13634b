"""Generate VLN episodes in a scene: a landmark goal, a start on the same free component 4-15 m
away along the geodesic (R2R style; RxR style: 14.5-30 m through at least three rooms), the reference
(shortest) path, a random start yaw and an instruction.

Starts and goal points keep `POSE_CLEARANCE_M` from every obstacle: the robot is placed there at any
yaw and must be able to stand and turn in place without touching anything."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from scenes.episode import Episode, Goal
from scenes.instructions import describe_path, resample
from scenes.navgrid import NavGrid, path_length_m
from scenes.rxr_instructions import describe_long_path, timed_words
from scenes.scene import Scene
from scenes.semantic import SemanticObject

MIN_GEODESIC_M = 4.0
MAX_GEODESIC_M = 15.0
GOAL_STANDOFF_MAX_M = 1.0  # the goal point is the free cell nearest the target, at most this far
#: the Go2 body's half diagonal (0.35 x 0.155 m) is 0.38 m; its feet and the walking robot's settling
#: drift need a few centimetres more
POSE_CLEARANCE_M = 0.45


@dataclass(frozen=True)
class EpisodeStyle:
    """How long an episode's path is, how many rooms it crosses and how its instruction is written."""

    min_geodesic_m: float
    max_geodesic_m: float
    describe: Callable[..., str]  # describe_path's signature
    min_rooms: int = 1  # distinct rooms the reference path passes through
    words: tuple[int, int] | None = None  # the instruction's length in words, both ends included
    #: the instruction's fields besides its text (RxR's), from the text and the episode's number
    fields: Callable[[str, int], dict] | None = None


def rxr_fields(text: str, number: int) -> dict:
    """RxR's instruction fields for a generated English instruction: spoken by no one, never edited."""
    return {
        "instruction_id": number,
        "language": "en-US",
        "annotator_id": 0,
        "edit_distance": 0.0,
        "timed_instruction": timed_words(text),
    }


R2R_STYLE = EpisodeStyle(MIN_GEODESIC_M, MAX_GEODESIC_M, describe_path)
#: RxR's paths are about twice as long as R2R's and its instructions about three times (Ku et al. 2020)
RXR_STYLE = EpisodeStyle(14.5, 30.0, describe_long_path, min_rooms=3, words=(60, 150), fields=rxr_fields)


def rooms_crossed(scene: Scene, path_xy: np.ndarray) -> int:
    """The distinct rooms a path passes through (sampled every 0.25 m)."""
    return len({r for r in map(scene.room_at, resample(np.asarray(path_xy)[:, :2])[0]) if r is not None})


def pose_room(grid: NavGrid) -> np.ndarray:
    """(H, W) cells where the robot can stand at any yaw: free and POSE_CLEARANCE_M from obstacles."""
    return grid.free & (grid.clearance_m >= POSE_CLEARANCE_M)


def goal_point(scene: Scene, obj: SemanticObject) -> np.ndarray | None:
    """The cell nearest the object's footprint with room for the robot at any yaw (None when none is
    within reach)."""
    g = scene.grid
    r = max(obj.half_size[0], obj.half_size[1]) + GOAL_STANDOFF_MAX_M
    lo = g.cell_of(np.array(obj.centre[:2]) - r)
    hi = g.cell_of(np.array(obj.centre[:2]) + r)
    iy, ix = np.mgrid[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1]
    free = pose_room(g)[iy, ix]
    if not free.any():
        return None
    xy = g.origin_xy + g.resolution_m * np.stack([ix[free], iy[free]], axis=1)
    d = obj.distance_xy(xy)
    k = int(np.argmin(d))
    return xy[k] if d[k] <= GOAL_STANDOFF_MAX_M else None


def generate_episodes(
    scene: Scene,
    n_episodes: int,
    seed: int | Sequence[int],
    first_id: int = 1,
    style: EpisodeStyle = R2R_STYLE,
) -> list[Episode]:
    """`n_episodes` distinct episodes (ids first_id, first_id + 1, ...) of `style`, deterministic in
    seed (an int or a tuple of ints, e.g. (split tag, user seed, scene seed)); ValueError when the scene
    has too few such paths."""
    entropy = [seed] if isinstance(seed, int) else list(seed)
    rng = np.random.default_rng(np.random.SeedSequence([*entropy, 0xE915]))
    g = scene.grid
    targets = [o for o in scene.objects if o.solid and o.colour]
    goals = [(o, goal_point(scene, o)) for o in targets]
    goals = [(o, p) for o, p in goals if p is not None]
    if not goals:
        raise ValueError(f"scene {scene.scene_id}: no reachable landmark to use as a goal")
    episodes: list[Episode] = []
    seen: set[tuple[str, int]] = set()
    for _attempt in range(50 * n_episodes):
        if len(episodes) == n_episodes:
            break
        target, goal_xy = goals[int(rng.integers(len(goals)))]
        field = g.geodesic_field(goal_xy)
        comp = g.components[g.cell_of(goal_xy)]
        ok = (
            pose_room(g)
            & (g.components == comp)
            & (field.distance >= style.min_geodesic_m)
            & (field.distance <= style.max_geodesic_m)
        )
        cells = np.argwhere(ok)
        if len(cells) == 0:
            continue
        other_room = [c for c in cells if scene.room_at(g.cell_centre(*c)) not in (None, target.room)]
        pool = np.array(other_room) if other_room else cells
        iy, ix = pool[int(rng.integers(len(pool)))]
        key = (target.name, int(iy) * g.shape[1] + int(ix))
        if key in seen:
            continue
        seen.add(key)
        start_xy = g.cell_centre(int(iy), int(ix))
        yaw = round(float(rng.uniform(-math.pi, math.pi)), 4)
        path = field.shortest_path_from(start_xy)
        if style.min_rooms > 1 and rooms_crossed(scene, path) < style.min_rooms:
            continue
        geodesic = field.distance_m(start_xy)
        instruction = style.describe(path, yaw, scene.room_at, scene.objects, target, rng)
        if style.words is not None and not style.words[0] <= len(instruction.split()) <= style.words[1]:
            continue
        z = scene.floor_height_m
        episode_id = first_id + len(episodes)
        episodes.append(
            Episode(
                episode_id=str(episode_id),
                scene_id=scene.scene_id,
                start_position=np.array([start_xy[0], start_xy[1], z]),
                start_yaw_rad=yaw,
                goals=(Goal(np.array([goal_xy[0], goal_xy[1], z])),),
                reference_path=np.column_stack([path, np.full(len(path), z)]),
                instruction=instruction,
                geodesic_distance_m=round(geodesic, 4),
                trajectory_id=episode_id,
                extra={"goal_object": target.name, "reference_path_length_m": round(path_length_m(path), 4)},
                instruction_fields=style.fields(instruction, episode_id) if style.fields else {},
            )
        )
    if len(episodes) < n_episodes:
        raise ValueError(f"scene {scene.scene_id}: only {len(episodes)} of {n_episodes} episodes found")
    return episodes
