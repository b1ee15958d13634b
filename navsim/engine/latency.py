"""The navigator's thinking time in the loop: a legged robot does not wait for its model (NaVILA-Bench's
robot goes on with its last command while the VLA answers). `Latency` says how much simulated time each
query takes and what the robot does meanwhile; `parse_latency` reads `--latency off|measured|MS|Fx` and
`--while-thinking continue|stand` (the command line's and the service's words) into one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from locomotion.command import VelocityCommand

OFF = "off"
MEASURED = "measured"
#: the suffix of a factor of the measured time: `2x` is twice the call's wall time
FACTOR_SUFFIX = "x"
CONTINUE = "continue"  # the robot goes on with its last command (NaVILA-Bench)
STAND = "stand"  # the robot stands still until the answer arrives
WHILE_THINKING = (CONTINUE, STAND)
FORMS = "off, measured, milliseconds (250) or a factor of the measured time (2x)"
#: what the robot holds while it thinks before its first answer, and with `stand`
STANDING = VelocityCommand()
#: guards ceil(latency / dt) against 0.2 / 0.02 = 10.000000000000002
_STEP_EPS = 1e-9


@dataclass(frozen=True)
class Latency:
    """Per query, simulated time advances by `fixed_s`, or by the call's measured wall time times
    `factor`; neither set is `off` (the world waits for the navigator, the default)."""

    fixed_s: float | None = None
    factor: float | None = None
    while_thinking: str = CONTINUE

    def __post_init__(self):
        if self.fixed_s is not None and self.factor is not None:
            raise ValueError("latency: a fixed time and a factor of the measured time exclude each other")
        if self.fixed_s is not None and not 0.0 <= self.fixed_s < math.inf:
            raise ValueError(
                f"latency must be a non-negative number of milliseconds, got {self.fixed_s * 1e3:g}"
            )
        if self.factor is not None and not 0.0 < self.factor < math.inf:
            raise ValueError(f"latency: the factor of the measured time must be > 0, got {self.factor:g}")
        if self.while_thinking not in WHILE_THINKING:
            raise ValueError(
                f"while_thinking must be one of {', '.join(WHILE_THINKING)}, got {self.while_thinking!r}"
            )
        if not self.on and self.while_thinking == STAND:
            raise ValueError(
                "while_thinking stand needs a latency: with latency off the world waits for the navigator"
            )

    @property
    def on(self) -> bool:
        return self.fixed_s is not None or self.factor is not None

    def applied_s(self, measured_s: float) -> float:
        """The thinking time of a query whose call took `measured_s` of wall time."""
        if self.fixed_s is not None:
            return self.fixed_s
        return 0.0 if self.factor is None else measured_s * self.factor

    def steps(self, measured_s: float, control_dt_s: float) -> int:
        """Control steps until the answer is acted on: the first step at or after it arrives."""
        return math.ceil(self.applied_s(measured_s) / control_dt_s - _STEP_EPS)

    def held(self, last: VelocityCommand) -> VelocityCommand:
        """The command the robot executes while the navigator thinks."""
        return last if self.while_thinking == CONTINUE else STANDING


#: the default: the world waits for the navigator
NO_LATENCY = Latency()


def parse_latency(text: str, while_thinking: str = CONTINUE) -> Latency:
    """`off`, `measured`, milliseconds (`250`) or a factor (`2x`); ValueError naming the field else."""
    word = str(text).strip().lower()
    if word == OFF:
        return Latency(while_thinking=while_thinking)
    if word == MEASURED:
        return Latency(factor=1.0, while_thinking=while_thinking)
    number = word.removesuffix(FACTOR_SUFFIX)
    try:
        value = float(number)
    except ValueError:
        raise ValueError(f"latency: expected {FORMS}, got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"latency: expected {FORMS}, got {text!r}")
    if number != word:
        return Latency(factor=value, while_thinking=while_thinking)
    return Latency(fixed_s=value / 1e3, while_thinking=while_thinking)
