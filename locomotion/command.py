"""The velocity command that a navigator's action becomes and the controller tracks."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The runtime's command rate limits (vx m/s^2, vy m/s^2, wz rad/s^2). Training switches commands in one
#: step, and the policy falls in a few of those switches: fast forward with a turn and sideways speed,
#: then slow with the sideways speed reversed (bench.locomotion's reversal trials: 4 in 100). Ramping vx and
#: vy removes them (0 in 100; random-command falls 7 -> 1 in 1,200 episodes) and leaves NaVILA's commands
#: intact: vx reaches 0.5 m/s in 0.125 s, yaw rate is not limited (a limit there costs turn angle).
COMMAND_RATE_LIMITS = np.array([4.0, 1.5, np.inf])


@dataclass(frozen=True)
class VelocityCommand:
    vx_mps: float = 0.0  # forward, body frame
    vy_mps: float = 0.0  # left, body frame
    wz_radps: float = 0.0  # yaw rate, counter-clockwise positive
    duration_s: float = 0.0

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.vx_mps, self.vy_mps, self.wz_radps)


def rate_limited(previous: np.ndarray, target: np.ndarray, dt_s: float) -> np.ndarray:
    """The (vx, vy, wz) command one control step after `previous`, moved towards `target` within
    COMMAND_RATE_LIMITS."""
    step = COMMAND_RATE_LIMITS * dt_s
    return previous + np.clip(target - previous, -step, step)
