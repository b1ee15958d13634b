"""What a navigator sees each time it is asked: frames and the instruction, and, only for navigators
that declare they need it, privileged state from the simulator."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


class GeodesicOracle(Protocol):
    """Shortest-path queries towards the episode's goal (implemented by `scenes`' navigation grid)."""

    def distance_m(self, xy: np.ndarray) -> float: ...

    def path_from(self, xy: np.ndarray, within_m: float | None = None) -> np.ndarray:
        """(K, 2) metric waypoints ending at the goal; with `within_m`, at the first that far along."""


@dataclass(frozen=True)
class PrivilegedState:
    position: np.ndarray  # (3,) robot base, world frame
    yaw_rad: float
    goal_position: np.ndarray  # (3,)
    goal_radius_m: float
    geodesic: GeodesicOracle


@dataclass(frozen=True)
class Observation:
    frames: tuple[np.ndarray, ...]  # all stored frames so far, uint8 H x W x 3, last = current
    instruction: str
    elapsed_s: float
    privileged: PrivilegedState | None = None

    @property
    def current_frame(self) -> np.ndarray:
        return self.frames[-1]
