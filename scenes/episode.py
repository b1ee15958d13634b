"""The episode record that flows from `scenes` to the evaluation engine (MuJoCo frame: z up, metres)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DEFAULT_GOAL_RADIUS_M = 3.0


@dataclass(frozen=True)
class Goal:
    position: np.ndarray  # (3,) world frame, metres
    radius_m: float = DEFAULT_GOAL_RADIUS_M


@dataclass(frozen=True)
class Episode:
    """One VLN episode, already converted to the MuJoCo z-up frame (the file boundary converts)."""

    episode_id: str
    scene_id: str
    start_position: np.ndarray  # (3,) on the floor
    start_yaw_rad: float  # about +z; 0 faces +x
    goals: tuple[Goal, ...]
    reference_path: np.ndarray  # (N, 3), includes start and goal
    instruction: str
    geodesic_distance_m: float
    trajectory_id: int | None = None
    #: the file's other episode fields, written back as they came
    extra: dict = field(default_factory=dict, compare=False)
    #: the instruction's fields besides its text (RxR: instruction_id, language, timed words, ...), as the
    #: file has them
    instruction_fields: dict = field(default_factory=dict, compare=False)
    #: the episode id as the file typed it (RxR's are strings of digits), so that writing keeps its type
    file_episode_id: int | str | None = field(default=None, compare=False)

    @property
    def goal(self) -> Goal:
        return self.goals[0]

    @property
    def language(self) -> str | None:
        """RxR's language code of the instruction (en-US, hi-IN, ...); None for R2R's."""
        return self.instruction_fields.get("language")

    @property
    def instruction_id(self) -> str | None:
        """RxR's id of the instruction (one path has several), as text; None where the file has none."""
        value = self.instruction_fields.get("instruction_id")
        return None if value is None else str(value)
