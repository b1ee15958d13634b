"""RxR-style instructions written from a path: what a guide says walking it (Ku et al. 2020,
arXiv:2010.07954), where R2R's say where to turn. The start is placed by its room and nearest landmark,
each room entered is described by what stands in it, every landmark passed is named with the side it is
on, and the stop by the target's room and neighbour; the spoken words get times at a speaking rate."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from scenes.instructions import PathEvents, path_events, pick, side
from scenes.semantic import SemanticObject

#: an RxR-style instruction names this many landmarks passed at most (R2R-style: MAX_LANDMARKS)
MAX_RXR_LANDMARKS = 3
#: the room described on entering it names at most this many of its objects
ROOM_OBJECTS_NAMED = 2
#: a landmark this close to the start or the goal places it
NEAR_M = 2.0
#: a guide's speaking rate, words per second (about 150 words a minute), and the pause after a sentence
WORDS_PER_S = 2.5
SENTENCE_PAUSE_S = 0.4
#: the share of a word's slot it is spoken in (the rest is the gap before the next)
SPOKEN_SHARE = 0.8

_START = ("You are standing in the {r}{near}.", "You start in the {r}{near}.", "You begin in the {r}{near}.")
_START_NEAR = (", next to the {o}", ", near the {o}", ", beside the {o}")
_ROOM_SEES = (
    "In the {r} you will see {objs}.",
    "This {r} has {objs}.",
    "Inside the {r} there is {objs}.",
)
_ROOM_EMPTY = ("Keep walking through the {r}.", "Go straight through the {r}.")
_PASS_SIDE = (
    "Walk past the {o} on your {d}.",
    "Keep the {o} on your {d} as you go past it.",
    "You will pass the {o}, which is on your {d}.",
    "Continue past the {o} to your {d}.",
)
_TURN_SENTENCE = ("Now {t}.", "Then {t}.", "Here, {t}.")
_STOP = (
    "Stop right in front of the {o} in the {r}{near}.",
    "Your goal is the {o} in the {r}{near}: stop next to it.",
    "Stop beside the {o} in the {r}{near}, and that is the end.",
)
_STOP_NEAR = (", just by the {o}", ", close to the {o}", ", not far from the {o}")


def _named(obj: SemanticObject) -> str:
    return f"{obj.colour} {obj.category}"


def _nearest(objects: Sequence[SemanticObject], xy: np.ndarray, exclude: str) -> SemanticObject | None:
    """The named solid object nearest `xy` within NEAR_M, other than `exclude`."""
    near = [
        (float(o.distance_xy(xy)), o.name, o) for o in objects if o.solid and o.colour and o.name != exclude
    ]
    near = [t for t in near if t[0] < NEAR_M]
    return min(near, key=lambda t: t[:2])[2] if near else None


def _landmark_side(walk: PathEvents, obj: SemanticObject, s_m: float) -> str:
    """Which hand the object is on where the path passes it."""
    k = min(int(np.searchsorted(walk.samples_s_m, s_m)), len(walk.samples_xy) - 2)
    heading = walk.samples_xy[k + 1] - walk.samples_xy[k]
    to_obj = np.asarray(obj.centre[:2]) - walk.samples_xy[k]
    return side(float(heading[0] * to_obj[1] - heading[1] * to_obj[0]))


def _room_sentence(
    room: str, objects: Sequence[SemanticObject], target: str, rng: np.random.Generator
) -> str:
    inside = [o for o in objects if o.room == room and o.solid and o.colour and o.name != target]
    inside.sort(key=lambda o: (-float(np.prod(o.half_size)), o.name))
    names = [f"a {_named(o)}" for o in inside[:ROOM_OBJECTS_NAMED]]
    if not names:
        return pick(rng, _ROOM_EMPTY).format(r=room)
    return pick(rng, _ROOM_SEES).format(r=room, objs=" and ".join(names))


def _capital(text: str) -> str:
    return text[0].upper() + text[1:]


def describe_long_path(
    path_xy: np.ndarray,
    start_yaw_rad: float,
    room_of: Callable[[np.ndarray], str | None],
    landmarks: Sequence[SemanticObject],
    target: SemanticObject,
    rng: np.random.Generator,
) -> str:
    """The RxR-style (English) instruction for following `path_xy` (K, 2) from a robot facing
    `start_yaw_rad` to stop at `target`: one sentence per step, the landmarks on their sides."""
    walk = path_events(path_xy, start_yaw_rad, room_of, landmarks, target, rng, MAX_RXR_LANDMARKS)
    by_name = {o.name: o for o in landmarks}
    start_xy = walk.samples_xy[0]
    near = _nearest(landmarks, start_xy, target.name)
    near_text = pick(rng, _START_NEAR).format(o=_named(near)) if near is not None else ""
    sentences = [pick(rng, _START).format(r=room_of(start_xy) or "hallway", near=near_text)]
    if walk.opening:
        sentences.append(walk.opening + ".")
    for event in walk.events:
        if event.kind == "turn":
            sentences.append(pick(rng, _TURN_SENTENCE).format(t=event.text))
        elif event.kind == "room":
            sentences.append(_capital(event.text) + ".")
            sentences.append(_room_sentence(event.subject, landmarks, target.name, rng))
        else:
            obj = by_name[event.subject]
            d = _landmark_side(walk, obj, event.s_m)
            sentences.append(pick(rng, _PASS_SIDE).format(o=_named(obj), d=d))
    goal_near = _nearest(landmarks, walk.samples_xy[-1], target.name)
    stop_near = pick(rng, _STOP_NEAR).format(o=_named(goal_near)) if goal_near is not None else ""
    sentences.append(pick(rng, _STOP).format(o=_named(target), r=target.room, near=stop_near))
    return " ".join(sentences)


def timed_words(text: str, words_per_s: float = WORDS_PER_S) -> list[dict]:
    """RxR's `timed_instruction` for `text` as if spoken at `words_per_s`: one {word, start_time,
    end_time} per word (s, to the centisecond), a pause after each sentence."""
    slot_s = 1.0 / words_per_s
    out, t = [], 0.0
    for word in text.split():
        out.append({"word": word, "start_time": round(t, 2), "end_time": round(t + SPOKEN_SHARE * slot_s, 2)})
        t += slot_s + (SENTENCE_PAUSE_S if word.endswith((".", ":")) else 0.0)
    return out
