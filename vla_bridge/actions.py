"""NaVILA's text actions: parsing what a model writes, formatting what NaVILA writes, and the legged
benchmark's table from an action to a velocity command (NaVILA, Cheng et al. 2024, arXiv:2412.04453)."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from types import MappingProxyType

from locomotion.command import VelocityCommand


class ActionKind(StrEnum):
    FORWARD = "forward"
    TURN_LEFT = "turn_left"
    TURN_RIGHT = "turn_right"
    STOP = "stop"


FORWARD_AMOUNTS_CM = (25, 50, 75)
TURN_AMOUNTS_DEG = (15, 30, 45)
FORWARD_SPEED_MPS = 0.5
TURN_RATE_RADPS = math.pi / 6

#: NaVILA's legged benchmark table; stop's command is empty because stop ends the episode
ACTION_COMMANDS: Mapping[tuple[ActionKind, int], VelocityCommand] = MappingProxyType(
    {
        (ActionKind.FORWARD, 25): VelocityCommand(vx_mps=FORWARD_SPEED_MPS, duration_s=0.5),
        (ActionKind.FORWARD, 50): VelocityCommand(vx_mps=FORWARD_SPEED_MPS, duration_s=1.0),
        (ActionKind.FORWARD, 75): VelocityCommand(vx_mps=FORWARD_SPEED_MPS, duration_s=1.5),
        (ActionKind.TURN_LEFT, 15): VelocityCommand(wz_radps=TURN_RATE_RADPS, duration_s=0.5),
        (ActionKind.TURN_LEFT, 30): VelocityCommand(wz_radps=TURN_RATE_RADPS, duration_s=1.0),
        (ActionKind.TURN_LEFT, 45): VelocityCommand(wz_radps=TURN_RATE_RADPS, duration_s=1.5),
        (ActionKind.TURN_RIGHT, 15): VelocityCommand(wz_radps=-TURN_RATE_RADPS, duration_s=0.5),
        (ActionKind.TURN_RIGHT, 30): VelocityCommand(wz_radps=-TURN_RATE_RADPS, duration_s=1.0),
        (ActionKind.TURN_RIGHT, 45): VelocityCommand(wz_radps=-TURN_RATE_RADPS, duration_s=1.5),
        (ActionKind.STOP, 0): VelocityCommand(),
    }
)
#: what the legged benchmark does when the text is not an action: forward 0.5 m/s for 0.5 s
INVALID_ACTION_COMMAND = VelocityCommand(vx_mps=FORWARD_SPEED_MPS, duration_s=0.5)

# NaVILA's evaluator tries these in order ("stop" first, so "do not stop" is a stop, as there);
# the bare forms ("move forward 75 cm") are accepted as well as "is move forward".
_KIND_PATTERNS = (
    (ActionKind.STOP, re.compile(r"\bstop\b", re.IGNORECASE)),
    (ActionKind.FORWARD, re.compile(r"\b(?:is )?move forward\b", re.IGNORECASE)),
    (ActionKind.TURN_LEFT, re.compile(r"\b(?:is )?turn left\b", re.IGNORECASE)),
    (ActionKind.TURN_RIGHT, re.compile(r"\b(?:is )?turn right\b", re.IGNORECASE)),
)
_NUMBER = r"(\d+(?:\.\d+)?)"
_AMOUNT_PATTERNS = {
    ActionKind.FORWARD: re.compile(rf"move forward {_NUMBER} ?cm", re.IGNORECASE),
    ActionKind.TURN_LEFT: re.compile(rf"turn left {_NUMBER} ?deg", re.IGNORECASE),
    ActionKind.TURN_RIGHT: re.compile(rf"turn right {_NUMBER} ?deg", re.IGNORECASE),
}
_ALLOWED_AMOUNTS = {
    ActionKind.FORWARD: FORWARD_AMOUNTS_CM,
    ActionKind.TURN_LEFT: TURN_AMOUNTS_DEG,
    ActionKind.TURN_RIGHT: TURN_AMOUNTS_DEG,
}
#: a degenerate model can write megabytes; only the head is searched (it holds any real answer)
MAX_PARSED_TEXT_CHARS = 4096


def _snap(value: float, allowed: tuple[int, ...]) -> int:
    """Nearest allowed amount; a tie goes to the smaller one. Clamped first, so a number too long for a
    float (inf) still snaps to the largest amount."""
    value = min(max(value, allowed[0]), allowed[-1])
    return min(allowed, key=lambda a: (abs(a - value), a))


@dataclass(frozen=True)
class NavAction:
    kind: ActionKind
    amount: int = 0  # cm for forward, degrees for turns, 0 for stop
    raw_text: str = ""
    parsed: bool = True
    #: the instruction's tokens the navigator cut from its prompt to fit its context (vla_bridge.prompt_fit)
    instruction_tokens_dropped: int = 0

    def __post_init__(self) -> None:
        if self.instruction_tokens_dropped < 0:
            raise ValueError(f"NavAction: instruction_tokens_dropped {self.instruction_tokens_dropped} < 0")
        if self.parsed and (self.kind, self.amount) not in ACTION_COMMANDS:
            raise ValueError(f"NavAction: {self.kind.value} {self.amount} is not a NaVILA action")

    def to_text(self) -> str:
        """The sentence NaVILA writes for this action; an unparsed action gives back the model's text."""
        if not self.parsed:
            return self.raw_text
        if self.kind is ActionKind.STOP:
            return "The next action is stop"
        if self.kind is ActionKind.FORWARD:
            return f"The next action is move forward {self.amount} cm"
        side = "left" if self.kind is ActionKind.TURN_LEFT else "right"
        return f"The next action is turn {side} {self.amount} degrees"

    def to_command(self) -> VelocityCommand:
        if not self.parsed:
            return INVALID_ACTION_COMMAND
        return ACTION_COMMANDS[(self.kind, self.amount)]


def forward(amount_cm: float) -> NavAction:
    return NavAction(ActionKind.FORWARD, _snap(amount_cm, FORWARD_AMOUNTS_CM))


def turn(amount_deg: float, left: bool) -> NavAction:
    kind = ActionKind.TURN_LEFT if left else ActionKind.TURN_RIGHT
    return NavAction(kind, _snap(amount_deg, TURN_AMOUNTS_DEG))


STOP = NavAction(ActionKind.STOP)


def parse_action(text: str) -> NavAction:
    """Parse a model's answer as NaVILA's evaluator does; text matching no action has `parsed=False`.

    Amounts snap to the nearest allowed one; a missing amount is the smallest (25 cm, 15 degrees)."""
    raw = text if isinstance(text, str) else ""
    probe = raw[:MAX_PARSED_TEXT_CHARS]
    for kind, pattern in _KIND_PATTERNS:
        if not pattern.search(probe):
            continue
        if kind is ActionKind.STOP:
            return NavAction(kind, 0, raw, True)
        allowed = _ALLOWED_AMOUNTS[kind]
        m = _AMOUNT_PATTERNS[kind].search(probe)
        amount = _snap(float(m.group(1)), allowed) if m else allowed[0]
        return NavAction(kind, amount, raw, True)
    return NavAction(ActionKind.FORWARD, 0, raw, False)
