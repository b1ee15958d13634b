"""NaVILA's text actions: parsing what a model writes, formatting what NaVILA writes, and the legged
benchmark's table from an action to a velocity command (reference/navila.md)."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import Enum

from locomotion.command import VelocityCommand


class ActionKind(str, Enum):
    FORWARD = "forward"
    TURN_LEFT = "turn_left"
    TURN_RIGHT = "turn_right"
    STOP = "stop"


FORWARD_AMOUNTS_CM = (25, 50, 75)
TURN_AMOUNTS_DEG = (15, 30, 45)
FORWARD_SPEED_MPS = 0.5
TURN_RATE_RADPS = math.pi / 6
#: seconds of command per unit of amount: 25 cm -> 0.5 s at 0.5 m/s, 15 deg -> 0.5 s at pi/6 rad/s
_SECONDS_PER_CM = 0.5 / 25
_SECONDS_PER_DEG = 0.5 / 15
#: what the legged benchmark does when the text is not an action: forward 0.5 m/s for 0.5 s
INVALID_ACTION_COMMAND = VelocityCommand(vx_mps=FORWARD_SPEED_MPS, duration_s=0.5)

# NaVILA's evaluator tries these in order; the bare forms ("move forward 75 cm") are accepted as well.
_KIND_PATTERNS = (
    (ActionKind.STOP, re.compile(r"\bstop\b", re.IGNORECASE)),
    (ActionKind.FORWARD, re.compile(r"\b(?:is )?move forward\b", re.IGNORECASE)),
    (ActionKind.TURN_LEFT, re.compile(r"\b(?:is )?turn left\b", re.IGNORECASE)),
    (ActionKind.TURN_RIGHT, re.compile(r"\b(?:is )?turn right\b", re.IGNORECASE)),
)
_FORWARD_AMOUNT = re.compile(r"move forward (\d+) ?cm", re.IGNORECASE)
_TURN_AMOUNT = re.compile(r"turn (?:left|right) (\d+) ?deg", re.IGNORECASE)
MAX_PARSED_TEXT_CHARS = 4096


def _snap(value: int, allowed: tuple[int, ...]) -> int:
    return min(allowed, key=lambda a: (abs(a - value), a))


@dataclass(frozen=True)
class NavAction:
    kind: ActionKind
    amount: int = 0  # cm for forward, degrees for turns, 0 for stop
    raw_text: str = ""
    parsed: bool = True

    def to_text(self) -> str:
        """The sentence NaVILA writes for this action."""
        if self.kind is ActionKind.STOP:
            return "The next action is stop"
        if self.kind is ActionKind.FORWARD:
            return f"The next action is move forward {self.amount} cm"
        side = "left" if self.kind is ActionKind.TURN_LEFT else "right"
        return f"The next action is turn {side} {self.amount} degrees"

    def to_command(self) -> VelocityCommand:
        if not self.parsed:
            return INVALID_ACTION_COMMAND
        if self.kind is ActionKind.STOP:
            return VelocityCommand()
        if self.kind is ActionKind.FORWARD:
            return VelocityCommand(vx_mps=FORWARD_SPEED_MPS, duration_s=self.amount * _SECONDS_PER_CM)
        sign = 1.0 if self.kind is ActionKind.TURN_LEFT else -1.0
        return VelocityCommand(wz_radps=sign * TURN_RATE_RADPS, duration_s=self.amount * _SECONDS_PER_DEG)


def forward(amount_cm: int) -> NavAction:
    return NavAction(ActionKind.FORWARD, _snap(amount_cm, FORWARD_AMOUNTS_CM))


def turn(amount_deg: int, left: bool) -> NavAction:
    kind = ActionKind.TURN_LEFT if left else ActionKind.TURN_RIGHT
    return NavAction(kind, _snap(amount_deg, TURN_AMOUNTS_DEG))


STOP = NavAction(ActionKind.STOP)


def parse_action(text: str) -> NavAction:
    """Parse a model's answer as NaVILA's evaluator does; text matching no action has `parsed=False`."""
    raw = text if isinstance(text, str) else ""
    probe = raw[:MAX_PARSED_TEXT_CHARS]
    for kind, pattern in _KIND_PATTERNS:
        if not pattern.search(probe):
            continue
        if kind is ActionKind.STOP:
            return NavAction(kind, 0, raw, True)
        if kind is ActionKind.FORWARD:
            m = _FORWARD_AMOUNT.search(probe)
            amount = _snap(int(m.group(1)), FORWARD_AMOUNTS_CM) if m else FORWARD_AMOUNTS_CM[0]
        else:
            m = _TURN_AMOUNT.search(probe)
            amount = _snap(int(m.group(1)), TURN_AMOUNTS_DEG) if m else TURN_AMOUNTS_DEG[0]
        return NavAction(kind, amount, raw, True)
    return NavAction(ActionKind.FORWARD, 0, raw, False)
