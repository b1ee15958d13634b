"""R2R-style instructions written from a path: rooms left and entered, turns, landmarks passed and
where to stop. Each kind of step has several phrasings, drawn at random, so that a model cannot key
on one sentence shape."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from scenes.semantic import SemanticObject

SAMPLE_STEP_M = 0.25
SIMPLIFY_TOLERANCE_M = 0.35
TURN_MIN_RAD = math.radians(35)
LANDMARK_RANGE_M = 1.0
MAX_LANDMARKS = 2

_TURN_AROUND = ("Turn around", "Turn back", "Face the other way")
_TURN_FIRST = ("Turn {d}", "Face {d}", "Turn to your {d}")
_LEAVE = ("walk out of the {a}", "leave the {a}", "exit the {a}", "head out of the {a}")
_ENTER = ("go into the {b}", "enter the {b}", "walk into the {b}", "continue into the {b}")
_TURN = ("turn {d}", "make a {d}", "take a {d} turn", "go {d}")
_PASS = ("walk past the {o}", "pass the {o}", "go by the {o}", "keep going past the {o}")
_STRAIGHT = ("walk straight ahead", "go forward", "walk forward")
_STOP = ("stop next to the {o}", "wait by the {o}", "stop in front of the {o}", "stop beside the {o}")
_STOP_ROOM = ("", " in the {r}", " in the {r}")
_JOIN = (", then ", " and ", ", ")


@dataclass(frozen=True)
class Event:
    s_m: float  # distance along the path where it happens
    kind: str  # "turn", "room" or "landmark"
    text: str
    subject: str = ""  # the room entered, the landmark's object name; empty for a turn


def pick(rng: np.random.Generator, options: Sequence[str]) -> str:
    return options[int(rng.integers(len(options)))]


def _rdp(pts: np.ndarray, tol: float) -> np.ndarray:
    """Ramer-Douglas-Peucker: the corners of the path that matter for turn-by-turn directions."""
    if len(pts) < 3:
        return pts
    a, b = pts[0], pts[-1]
    ab = b - a
    n = np.linalg.norm(ab)
    if n < 1e-9:
        dist = np.linalg.norm(pts - a, axis=1)
    else:
        dist = np.abs(ab[0] * (pts[:, 1] - a[1]) - ab[1] * (pts[:, 0] - a[0])) / n
    k = int(np.argmax(dist))
    if dist[k] <= tol:
        return np.array([a, b])
    left = _rdp(pts[: k + 1], tol)
    return np.vstack([left[:-1], _rdp(pts[k:], tol)])


def resample(path_xy: np.ndarray, step_m: float = SAMPLE_STEP_M) -> tuple[np.ndarray, np.ndarray]:
    """Points every step_m along the polyline and their distance from its start."""
    seg = np.linalg.norm(np.diff(path_xy, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(0.0, cum[-1] + 1e-9, step_m)
    pts = np.stack([np.interp(s, cum, path_xy[:, 0]), np.interp(s, cum, path_xy[:, 1])], axis=1)
    return pts, s


def wrap_angle(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def side(angle: float) -> str:
    return "left" if angle > 0 else "right"


@dataclass(frozen=True)
class PathEvents:
    """What a path does, in order: the opening turn (may be empty) and the turns, rooms entered and
    landmarks passed along it, each already phrased."""

    opening: str
    events: list[Event]
    samples_xy: np.ndarray  # the path every SAMPLE_STEP_M
    samples_s_m: np.ndarray  # their distance along it


def path_events(
    path_xy: np.ndarray,
    start_yaw_rad: float,
    room_of: Callable[[np.ndarray], str | None],
    landmarks: Sequence[SemanticObject],
    target: SemanticObject,
    rng: np.random.Generator,
    max_landmarks: int = MAX_LANDMARKS,
) -> PathEvents:
    """The turns, rooms and (the largest `max_landmarks`) landmarks of following `path_xy` (K, 2) from
    a robot facing `start_yaw_rad`, phrased with draws from `rng`."""
    pts, s = resample(np.asarray(path_xy, dtype=float)[:, :2])
    events: list[Event] = []
    corners = _rdp(np.asarray(path_xy, dtype=float)[:, :2], SIMPLIFY_TOLERANCE_M)
    corner_s = [0.0]
    for i in range(1, len(corners)):
        corner_s.append(corner_s[-1] + float(np.linalg.norm(corners[i] - corners[i - 1])))
    headings = [math.atan2(*(corners[i + 1] - corners[i])[::-1]) for i in range(len(corners) - 1)]

    opening = ""
    if headings:
        rel = wrap_angle(headings[0] - start_yaw_rad)
        if abs(rel) > math.radians(135):
            opening = pick(rng, _TURN_AROUND)
        elif abs(rel) > math.radians(45):
            opening = pick(rng, _TURN_FIRST).format(d=side(rel))
    for i in range(1, len(headings)):
        turn = wrap_angle(headings[i] - headings[i - 1])
        if abs(turn) >= TURN_MIN_RAD:
            events.append(Event(corner_s[i], "turn", pick(rng, _TURN).format(d=side(turn))))

    rooms = [room_of(p) for p in pts]
    current = next((r for r in rooms if r is not None), None)
    for k, r in enumerate(rooms):
        if r is not None and r != current:
            leave = pick(rng, _LEAVE).format(a=current) + pick(rng, (" and ", ", ")) if current else ""
            events.append(Event(float(s[k]), "room", leave + pick(rng, _ENTER).format(b=r), r))
            current = r

    passed = []
    end_s = float(s[-1])
    for obj in landmarks:
        if obj.name == target.name or not obj.solid or not obj.colour:
            continue
        d = obj.distance_xy(pts)
        k = int(np.argmin(d))
        if d[k] < LANDMARK_RANGE_M and 1.0 < s[k] < end_s - 1.5:
            passed.append((float(np.prod(obj.half_size)), float(s[k]), obj))
    passed.sort(key=lambda t: (-t[0], t[1], t[2].name))
    for _, sk, obj in passed[:max_landmarks]:
        text = pick(rng, _PASS).format(o=f"{obj.colour} {obj.category}")
        events.append(Event(sk, "landmark", text, obj.name))

    events.sort(key=lambda e: e.s_m)
    return PathEvents(opening, _thin(events), pts, s)


def describe_path(
    path_xy: np.ndarray,
    start_yaw_rad: float,
    room_of: Callable[[np.ndarray], str | None],
    landmarks: Sequence[SemanticObject],
    target: SemanticObject,
    rng: np.random.Generator,
) -> str:
    """The R2R-style instruction for following `path_xy` (K, 2) from a robot facing `start_yaw_rad` to
    stop at `target`. Landmarks are named by colour and category ("the blue sofa")."""
    walk = path_events(path_xy, start_yaw_rad, room_of, landmarks, target, rng)
    opening = walk.opening
    clauses = [e.text for e in walk.events]
    if not clauses and not opening:
        clauses = [pick(rng, _STRAIGHT)]
    stop = pick(rng, _STOP).format(o=f"{target.colour} {target.category}")
    stop += pick(rng, _STOP_ROOM).format(r=target.room)
    parts = ([opening] if opening else []) + clauses
    text = parts[0][0].upper() + parts[0][1:]
    for i, p in enumerate(parts[1:]):
        text += ". " + p[0].upper() + p[1:] if i % 3 == 2 else pick(rng, _JOIN) + p
    return text + pick(rng, (" and ", ", then ", ". Finally, ")) + stop + "."


def _thin(events: list[Event]) -> list[Event]:
    """Drop a turn within a metre of the previous step (the doorway or landmark already says it)."""
    out = []
    for e in events:
        if out and e.kind == "turn" and e.s_m - out[-1].s_m < 1.0:
            continue
        out.append(e)
    return out
