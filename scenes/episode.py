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
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def goal(self) -> Goal:
        return self.goals[0]
