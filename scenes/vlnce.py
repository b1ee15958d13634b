"""Read and write R2R VLN-CE episode files (.json, .json.gz) with their exact field names.

Coordinates are converted to MuJoCo's z-up frame here and nowhere else. A file's convention is an
explicit argument or the `coordinate_convention` field that the files we write carry; a file with
neither is refused rather than guessed:

* "habitat": y up, positions (x, y, z), rotations (x, y, z, w), the agent faces -z at identity;
* "zup_wxyz": NaVILA-Bench's variant, z up, rotations (w, x, y, z), the robot faces +x at identity.
"""

from __future__ import annotations

import gzip
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scenes.episode import DEFAULT_GOAL_RADIUS_M, Episode, Goal
from scenes.frames import (
    habitat_quat_to_yaw,
    wxyz_quat_to_yaw,
    yaw_to_habitat_quat,
    yaw_to_wxyz_quat,
    yup_to_zup,
    zup_to_yup,
)

CONVENTIONS = ("habitat", "zup_wxyz")
CONVENTION_FIELD = "coordinate_convention"
_KNOWN_FIELDS = frozenset(
    {
        "episode_id",
        "trajectory_id",
        "scene_id",
        "start_position",
        "start_rotation",
        "info",
        "goals",
        "instruction",
        "reference_path",
    }
)


@dataclass(frozen=True)
class RejectedEpisode:
    file: str
    episode_id: str  # "?" when the record has no readable id; "#k" gives its index then
    field: str
    reason: str

    def __str__(self) -> str:
        return f"{self.file}: episode {self.episode_id}: field '{self.field}': {self.reason}"


class EpisodeFormatError(ValueError):
    """A bad episode file or record; the message names the file, the episode and the field."""

    def __init__(self, rejected: RejectedEpisode):
        super().__init__(str(rejected))
        self.rejected = rejected


@dataclass(frozen=True)
class EpisodeFile:
    path: Path
    convention: str
    episodes: list[Episode]
    rejected: list[RejectedEpisode]


class _Bad(Exception):
    def __init__(self, field: str, reason: str):
        super().__init__(reason)
        self.field = field
        self.reason = reason


def _number(v, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _Bad(field, f"expected a number, got {type(v).__name__}")
    if not math.isfinite(v):
        raise _Bad(field, f"not finite ({v})")
    return float(v)


def _vector(v, n: int, field: str) -> list[float]:
    if not isinstance(v, list | tuple):
        raise _Bad(field, f"expected a list of {n} numbers, got {type(v).__name__}")
    if len(v) != n:
        raise _Bad(field, f"expected {n} numbers, got {len(v)}")
    return [_number(x, f"{field}[{i}]") for i, x in enumerate(v)]


def _require(record: dict, key: str, field: str | None = None):
    if key not in record:
        raise _Bad(field or key, "missing")
    return record[key]


def _to_mujoco_position(p: list[float], convention: str) -> np.ndarray:
    return yup_to_zup(p) if convention == "habitat" else np.array(p, dtype=float)


def _parse(record, convention: str, scene_check: Callable[[str], str | None] | None) -> Episode:
    if not isinstance(record, dict):
        raise _Bad("episode", f"expected an object, got {type(record).__name__}")
    raw_id = _require(record, "episode_id")
    if isinstance(raw_id, bool) or not isinstance(raw_id, int | str):
        raise _Bad("episode_id", f"expected an int or a string, got {type(raw_id).__name__}")
    scene_id = _require(record, "scene_id")
    if not isinstance(scene_id, str) or not scene_id:
        raise _Bad("scene_id", "expected a non-empty string")
    if scene_check is not None:
        problem = scene_check(scene_id)
        if problem:
            raise _Bad("scene_id", problem)
    start = _vector(_require(record, "start_position"), 3, "start_position")
    rot = _vector(_require(record, "start_rotation"), 4, "start_rotation")
    if not any(rot):
        raise _Bad("start_rotation", "zero quaternion")
    yaw = habitat_quat_to_yaw(rot) if convention == "habitat" else wxyz_quat_to_yaw(rot)
    goals_raw = _require(record, "goals")
    if not isinstance(goals_raw, list):
        raise _Bad("goals", f"expected a list, got {type(goals_raw).__name__}")
    if not goals_raw:
        raise _Bad("goals", "empty: an episode needs at least one goal")
    goals = []
    for i, g in enumerate(goals_raw):
        if not isinstance(g, dict):
            raise _Bad(f"goals[{i}]", f"expected an object, got {type(g).__name__}")
        pos = _vector(_require(g, "position", f"goals[{i}].position"), 3, f"goals[{i}].position")
        raw_radius = g.get("radius")
        radius = DEFAULT_GOAL_RADIUS_M if raw_radius is None else _number(raw_radius, f"goals[{i}].radius")
        if radius <= 0:
            raise _Bad(f"goals[{i}].radius", f"must be positive, got {radius}")
        goals.append(Goal(_to_mujoco_position(pos, convention), radius))
    instr = _require(record, "instruction")
    if not isinstance(instr, dict):
        raise _Bad("instruction", f"expected an object, got {type(instr).__name__}")
    text = _require(instr, "instruction_text", "instruction.instruction_text")
    if not isinstance(text, str):
        raise _Bad("instruction.instruction_text", f"expected a string, got {type(text).__name__}")
    path_raw = _require(record, "reference_path")
    if not isinstance(path_raw, list) or not path_raw:
        raise _Bad("reference_path", "expected a non-empty list of points")
    path = np.array(
        [_vector(p, 3, f"reference_path[{i}]") for i, p in enumerate(path_raw)], dtype=float
    ).reshape(-1, 3)
    info = _require(record, "info")
    if not isinstance(info, dict):
        raise _Bad("info", f"expected an object, got {type(info).__name__}")
    geodesic = _number(
        _require(info, "geodesic_distance", "info.geodesic_distance"), "info.geodesic_distance"
    )
    traj = record.get("trajectory_id")
    if traj is not None and (isinstance(traj, bool) or not isinstance(traj, int)):
        raise _Bad("trajectory_id", f"expected an int, got {type(traj).__name__}")
    extra = {k: v for k, v in record.items() if k not in _KNOWN_FIELDS}
    if "instruction_tokens" in instr:
        extra["instruction_tokens"] = instr["instruction_tokens"]
    return Episode(
        episode_id=str(raw_id),
        scene_id=scene_id,
        start_position=_to_mujoco_position(start, convention),
        start_yaw_rad=yaw,
        goals=tuple(goals),
        reference_path=yup_to_zup(path) if convention == "habitat" else path,
        instruction=text,
        geodesic_distance_m=geodesic,
        trajectory_id=traj,
        extra=extra,
    )


def _open_json(path: Path):
    data = path.read_bytes()
    if path.name.endswith(".gz"):
        data = gzip.decompress(data)
    return json.loads(data)


def read_episodes(
    path: str | Path,
    convention: str | None = None,
    on_error: str = "raise",
    scene_check: Callable[[str], str | None] | None = None,
) -> EpisodeFile:
    """Read a VLN-CE file. on_error="raise" stops at the first bad record; "collect" keeps the good
    ones and returns the rest in `rejected`. `scene_check(scene_id)` returns why a scene id is not
    acceptable (unknown, escaping the scene root) or None."""
    path = Path(path)
    if on_error not in ("raise", "collect"):
        raise ValueError(f"on_error must be 'raise' or 'collect', got {on_error!r}")

    def file_error(field: str, reason: str) -> EpisodeFormatError:
        return EpisodeFormatError(RejectedEpisode(str(path), "-", field, reason))

    try:
        data = _open_json(path)
    except (OSError, ValueError, EOFError) as e:
        raise file_error("-", f"cannot read as JSON: {e}") from e
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise file_error("episodes", "the top level must be an object with an 'episodes' list")
    declared = data.get(CONVENTION_FIELD)
    if declared is not None and declared not in CONVENTIONS:
        raise file_error(CONVENTION_FIELD, f"unknown convention {declared!r}, expected one of {CONVENTIONS}")
    if convention is not None and convention not in CONVENTIONS:
        raise ValueError(f"unknown convention {convention!r}, expected one of {CONVENTIONS}")
    if declared and convention and declared != convention:
        raise file_error(CONVENTION_FIELD, f"file says {declared!r} but {convention!r} was asked for")
    conv = convention or declared
    if conv is None:
        raise file_error(
            CONVENTION_FIELD, f"the file does not name its coordinate convention: pass one of {CONVENTIONS}"
        )
    episodes, rejected = [], []
    for k, record in enumerate(data["episodes"]):
        raw_id = record.get("episode_id") if isinstance(record, dict) else None
        ep_id = raw_id if isinstance(raw_id, int | str) and not isinstance(raw_id, bool) else f"#{k}"
        try:
            episodes.append(_parse(record, conv, scene_check))
        except _Bad as bad:
            rej = RejectedEpisode(str(path), str(ep_id), bad.field, bad.reason)
            if on_error == "raise":
                raise EpisodeFormatError(rej) from None
            rejected.append(rej)
    return EpisodeFile(path, conv, episodes, rejected)


def _file_id(episode_id: str) -> int | str:
    return int(episode_id) if episode_id.isdigit() else episode_id


def episode_record(ep: Episode, convention: str) -> dict:
    """One episode as VLN-CE writes it, in the given convention."""
    habitat = convention == "habitat"

    def pos(p) -> list[float]:
        return [float(v) for v in (zup_to_yup(p) if habitat else np.asarray(p, dtype=float))]

    record = {
        "episode_id": _file_id(ep.episode_id),
        "trajectory_id": ep.trajectory_id,
        "scene_id": ep.scene_id,
        "start_position": pos(ep.start_position),
        "start_rotation": yaw_to_habitat_quat(ep.start_yaw_rad)
        if habitat
        else yaw_to_wxyz_quat(ep.start_yaw_rad),
        "info": {"geodesic_distance": float(ep.geodesic_distance_m)},
        "goals": [{"position": pos(g.position), "radius": float(g.radius_m)} for g in ep.goals],
        "instruction": {"instruction_text": ep.instruction},
        "reference_path": [pos(p) for p in np.asarray(ep.reference_path)],
    }
    extra = dict(ep.extra)
    tokens = extra.pop("instruction_tokens", None)
    if tokens is not None:
        record["instruction"]["instruction_tokens"] = tokens
    for key, value in extra.items():
        if key not in record:
            record[key] = value
    return record


def write_episodes(path: str | Path, episodes: Sequence[Episode], convention: str = "habitat") -> Path:
    """Write a VLN-CE file (gzip when the name ends in .gz; no timestamp, so the bytes depend only
    on the episodes). The file names its convention in `coordinate_convention`."""
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown convention {convention!r}, expected one of {CONVENTIONS}")
    path = Path(path)
    doc = {CONVENTION_FIELD: convention, "episodes": [episode_record(e, convention) for e in episodes]}
    data = (json.dumps(doc, indent=None, separators=(",", ":")) + "\n").encode()
    if path.name.endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def resolve_scene_path(scene_root: str | Path, scene_id: str) -> Path:
    """The file a scene id names inside scene_root; ids that are absolute or climb out with '..'
    (also through symbolic links) are refused with ValueError."""
    root = Path(scene_root).resolve()
    rel = Path(scene_id)
    if rel.is_absolute() or scene_id.startswith(("/", "\\")):
        raise ValueError(f"scene id {scene_id!r} is an absolute path; it must be relative to the scene root")
    candidate = (root / rel).resolve()
    if not candidate.is_relative_to(root):
        raise ValueError(f"scene id {scene_id!r} escapes the scene root {root}")
    return candidate
