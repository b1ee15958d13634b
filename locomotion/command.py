"""The velocity command that a navigator's action becomes and the controller tracks."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class VelocityCommand:
    vx_mps: float = 0.0  # forward, body frame
    vy_mps: float = 0.0  # left, body frame
    wz_radps: float = 0.0  # yaw rate, counter-clockwise positive
    duration_s: float = 0.0

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.vx_mps, self.vy_mps, self.wz_radps)
