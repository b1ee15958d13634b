"""Read and write VLN-CE episode files (.json, .json.gz) with their exact field names: R2R's, and RxR's
with its instruction fields (scenes.rxr), every field kept and written back.

Coordinates are converted to MuJoCo's z-up frame here and nowhere else. A file's convention is an
explicit argument or the `coordinate_convention` field that the files we write carry; a file with
neither is refused rather than guessed:

* "habitat": y up, positions (x, y, z), rotations (x, y, z, w), the agent faces -z at identity;
* "zup_wxyz": NaVILA-Bench's variant, z up, rotations (w, x, y, z), the robot faces +x at identity.
"""

from __future__ import annotations

import gzip
import json
import reprlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from scenes.episode import DEFAULT_GOAL_RADIUS_M, Episode, Goal
from scenes.errors import Fix, InputError
from scenes.frames import (
    habitat_quat_to_yaw,
    wxyz_quat_to_yaw,
    yaw_to_habitat_quat,
    yaw_to_wxyz_quat,
    yup_to_zup,
    zup_to_yup,
)
from scenes.rxr import RxRInstructionFields

CONVENTIONS = ("habitat", "zup_wxyz")
CONVENTION_FIELD = "coordinate_convention"
_REPR_CHARS = 40

Number = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Vector3 = Annotated[list[Number], Field(min_length=3, max_length=3)]
Quaternion = Annotated[list[Number], Field(min_length=4, max_length=4)]


class _Record(BaseModel):
    """Fields VLN-CE files carry; other keys are allowed and kept (strict: no "1.0" taken for 1.0)."""

    model_config = ConfigDict(strict=True, extra="allow", frozen=True)


class GoalRecord(_Record):
    position: Vector3
    radius: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)] | None = None


class InstructionRecord(RxRInstructionFields):
    instruction_text: str


class InfoRecord(_Record):
    geodesic_distance: Number


class EpisodeRecord(_Record):
    """One R2R VLN-CE episode as the file has it (before any change of frame)."""

    episode_id: int | str
    trajectory_id: int | None = None
    scene_id: Annotated[str, Field(min_length=1)]
    start_position: Vector3
    start_rotation: Quaternion
    info: InfoRecord
    goals: Annotated[list[GoalRecord], Field(min_length=1)]
    instruction: InstructionRecord
    reference_path: Annotated[list[Vector3], Field(min_length=1)]

    @field_validator("episode_id", mode="plain")
    @classmethod
    def _id(cls, v):
        if isinstance(v, bool) or not isinstance(v, int | str):
            raise ValueError(f"expected an int or a string, got {type(v).__name__}")
        return v

    @field_validator("start_rotation")
    @classmethod
    def _nonzero(cls, v: list[float]) -> list[float]:
        if not any(v):
            raise ValueError("zero quaternion")
        return v


#: the episode id or field of an error about the whole file (missing, unreadable), left out of its message
FILE_LEVEL = "-"
#: the first two bytes of every gzip stream
GZIP_MAGIC = b"\x1f\x8b"


@dataclass(frozen=True)
class RejectedEpisode:
    file: str
    episode_id: str  # "?" when the record has no readable id; "#k" gives its index then
    field: str
    reason: str

    def __str__(self) -> str:
        where = [self.file]
        if self.episode_id != FILE_LEVEL:
            where.append(f"episode {self.episode_id}")
        if self.field != FILE_LEVEL:
            where.append(f"field '{self.field}'")
        return ": ".join([*where, self.reason])


#: episode ids a grouped rejection names before it only counts the rest
SHOWN_EPISODE_IDS = 3


@dataclass(frozen=True)
class RejectionGroup:
    """Records of one file refused for one reason in one field, e.g. every episode of a scene that is
    missing: a real dataset without its meshes has thousands, and they read as one line each."""

    file: str
    field: str
    reason: str
    episode_ids: tuple[str, ...]

    def __str__(self) -> str:
        if len(self.episode_ids) == 1:
            return str(RejectedEpisode(self.file, self.episode_ids[0], self.field, self.reason))
        shown = ", ".join(self.episode_ids[:SHOWN_EPISODE_IDS])
        more = ", ..." if len(self.episode_ids) > SHOWN_EPISODE_IDS else ""
        where = [self.file] + ([f"field '{self.field}'"] if self.field != FILE_LEVEL else [])
        return ": ".join([*where, f"{self.reason} ({len(self.episode_ids)} episodes: {shown}{more})"])


def group_rejections(rejected: Sequence[RejectedEpisode]) -> list[RejectionGroup]:
    """The rejected records grouped by file, field and reason, the largest group first (then as read)."""
    groups: dict[tuple[str, str, str], list[str]] = {}
    for r in rejected:
        groups.setdefault((r.file, r.field, r.reason), []).append(r.episode_id)
    ordered = sorted(groups.items(), key=lambda item: -len(item[1]))  # stable: ties keep file order
    return [RejectionGroup(file, field, reason, tuple(ids)) for (file, field, reason), ids in ordered]


class EpisodeFormatError(InputError):
    """A bad episode file or record; the message names the file, the episode and the field."""

    def __init__(self, rejected: RejectedEpisode, fix: Fix | None = None):
        super().__init__(str(rejected), fix)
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


def field_path(loc: tuple) -> str:
    """pydantic's error location as the file's field: ("goals", 0, "position") -> goals[0].position."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "episode"


def _bad_of(error: ValidationError) -> _Bad:
    """The first error of a record, in the file's terms (field path, what is wrong, what was there)."""
    errors = error.errors(include_url=False)
    first = errors[0]
    if first["type"] == "missing":
        reason = "missing"
    else:
        reason = first["msg"].removeprefix("Value error, ").replace(" after validation", "")
        if first["type"] != "value_error":
            reason += f", got {reprlib.repr(first['input'])[:_REPR_CHARS]}"
    if len(errors) > 1:
        reason += f" (and {len(errors) - 1} more)"
    return _Bad(field_path(first["loc"]), reason)


def _to_mujoco_position(p: list[float], convention: str) -> np.ndarray:
    return yup_to_zup(p) if convention == "habitat" else np.array(p, dtype=float)


def _parse(record, convention: str, scene_check: Callable[[str], str | None] | None) -> Episode:
    try:
        rec = EpisodeRecord.model_validate(record)
    except ValidationError as error:
        raise _bad_of(error) from None
    if scene_check is not None:
        problem = scene_check(rec.scene_id)
        if problem:
            raise _Bad("scene_id", problem)
    habitat = convention == "habitat"
    yaw = habitat_quat_to_yaw(rec.start_rotation) if habitat else wxyz_quat_to_yaw(rec.start_rotation)
    goals = tuple(
        Goal(
            _to_mujoco_position(g.position, convention),
            DEFAULT_GOAL_RADIUS_M if g.radius is None else g.radius,
        )
        for g in rec.goals
    )
    path = np.array(rec.reference_path, dtype=float).reshape(-1, 3)
    instruction_fields = {k: v for k, v in record["instruction"].items() if k != "instruction_text"}
    return Episode(
        episode_id=str(rec.episode_id),
        scene_id=rec.scene_id,
        start_position=_to_mujoco_position(rec.start_position, convention),
        start_yaw_rad=yaw,
        goals=goals,
        reference_path=yup_to_zup(path) if habitat else path,
        instruction=rec.instruction.instruction_text,
        geodesic_distance_m=rec.info.geodesic_distance,
        trajectory_id=rec.trajectory_id,
        extra=dict(rec.model_extra or {}),
        instruction_fields=instruction_fields,
        file_episode_id=rec.episode_id,
    )


def _open_json(path: Path):
    data = path.read_bytes()
    if data[:2] == GZIP_MAGIC:  # by its content: a gzipped file named .json is read as well
        data = gzip.decompress(data)
    return json.loads(data)


def _convention(declared, asked: str | None, file_error) -> str:
    """The file's convention: what it declares and what the caller asked for must agree; neither is
    guessed."""
    fix = Fix("convention", CONVENTIONS)
    if declared is not None and declared not in CONVENTIONS:
        raise file_error(CONVENTION_FIELD, f"unknown convention {declared!r}, expected one of {CONVENTIONS}")
    if asked is not None and asked not in CONVENTIONS:
        raise InputError(f"unknown coordinate convention {asked!r}", fix)
    if declared and asked and declared != asked:
        raise file_error(CONVENTION_FIELD, f"the file says {declared!r} but {asked!r} was asked for")
    if asked or declared:
        return asked or declared
    raise file_error(CONVENTION_FIELD, "the file does not name its coordinate convention", fix)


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

    def file_error(field: str, reason: str, fix: Fix | None = None) -> EpisodeFormatError:
        return EpisodeFormatError(RejectedEpisode(str(path), FILE_LEVEL, field, reason), fix)

    if not path.is_file():
        raise file_error(FILE_LEVEL, "no such file" if not path.exists() else "not a file")
    try:
        data = _open_json(path)
    except (OSError, ValueError, EOFError) as e:
        raise file_error(FILE_LEVEL, f"cannot read as JSON: {e}") from e
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise file_error("episodes", "the top level must be an object with an 'episodes' list")
    conv = _convention(data.get(CONVENTION_FIELD), convention, file_error)
    episodes, rejected = [], []
    first_record: dict[str, int] = {}  # results are kept by episode id, so an id names one record
    for k, record in enumerate(data["episodes"]):
        raw_id = record.get("episode_id") if isinstance(record, dict) else None
        ep_id = raw_id if isinstance(raw_id, int | str) and not isinstance(raw_id, bool) else f"#{k}"
        try:
            episode = _parse(record, conv, scene_check)
            if episode.episode_id in first_record:
                raise _Bad("episode_id", f"repeats the id of record #{first_record[episode.episode_id]}")
            first_record[episode.episode_id] = k
            episodes.append(episode)
        except _Bad as bad:
            rej = RejectedEpisode(str(path), str(ep_id), bad.field, bad.reason)
            if on_error == "raise":
                raise EpisodeFormatError(rej) from None
            rejected.append(rej)
    return EpisodeFile(path, conv, episodes, rejected)


def _file_id(ep: Episode) -> int | str:
    """The id as the file typed it where the episode came from one, else a number where it is one."""
    if ep.file_episode_id is not None and str(ep.file_episode_id) == ep.episode_id:
        return ep.file_episode_id
    return int(ep.episode_id) if ep.episode_id.isdigit() else ep.episode_id


def episode_record(ep: Episode, convention: str) -> dict:
    """One episode as VLN-CE writes it, in the given convention."""
    habitat = convention == "habitat"

    def pos(p) -> list[float]:
        return [float(v) for v in (zup_to_yup(p) if habitat else np.asarray(p, dtype=float))]

    record = {
        "episode_id": _file_id(ep),
        "trajectory_id": ep.trajectory_id,
        "scene_id": ep.scene_id,
        "start_position": pos(ep.start_position),
        "start_rotation": yaw_to_habitat_quat(ep.start_yaw_rad)
        if habitat
        else yaw_to_wxyz_quat(ep.start_yaw_rad),
        "info": {"geodesic_distance": float(ep.geodesic_distance_m)},
        "goals": [{"position": pos(g.position), "radius": float(g.radius_m)} for g in ep.goals],
        "instruction": {"instruction_text": ep.instruction, **ep.instruction_fields},
        "reference_path": [pos(p) for p in np.asarray(ep.reference_path)],
    }
    for key, value in ep.extra.items():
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
    data = (json.dumps(doc, indent=None, separators=(",", ":"), ensure_ascii=False) + "\n").encode()
    if path.name.endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def resolve_scene_path(scene_root: str | Path, scene_id: str) -> Path:
    """The file a scene id names inside scene_root. The id is what an episode file says, so it must
    stay inside by its own words: absolute ids and '..' parts are refused (ValueError). Symbolic links
    inside the root were made by whoever laid it out (Habitat's data/scene_datasets often links scene
    folders) and are followed."""
    if Path(scene_id).is_absolute() or scene_id.startswith(("/", "\\")):
        raise ValueError(f"scene id {scene_id!r} is an absolute path; it must be relative to the scene root")
    parts = scene_id.replace("\\", "/").split("/")
    if ".." in parts:
        raise ValueError(
            f"scene id {scene_id!r} climbs out with '..'; it must name a file inside the scene root"
        )
    return Path(scene_root).absolute() / Path(*parts)
