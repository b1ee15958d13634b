"""NaVILA's prompt, as chat content parts (text and image slots) that any processor's chat template renders.

The template is a format string with three fields: ``{history}`` (the history frames, each an image slot
followed by a newline, as NaVILA writes ``"<image>\\n" * 7``), ``{current}`` (the current frame's image
slot) and ``{instruction}``. The instruction only ever lands in text parts, so an instruction that happens
to contain an image token cannot add an image slot.
"""

from __future__ import annotations

import string

from vla_bridge.history import NUM_HISTORY_FRAMES

#: NaVILA's Habitat evaluator and NaVILA-Bench's VLM server, word for word
NAVILA_PROMPT_TEMPLATE = (
    "Imagine you are a robot programmed for navigation tasks. You have been given a video of historical "
    "observations {history}, and current observation {current}\n. "
    'Your assigned task is: "{instruction}" '
    "Analyze this series of images to decide your next action, which could be turning left or right by a "
    "specific degree, moving forward a certain distance, or stop if the task is completed."
)
_FIELDS = frozenset({"history", "current", "instruction"})


def validate_template(template: str) -> None:
    """Raise ValueError unless the template has exactly one of each field and nothing else."""
    try:
        fields = [f for _, f, _, _ in string.Formatter().parse(template) if f is not None]
    except ValueError as exc:
        raise ValueError(f"prompt template is not a valid format string: {exc}") from exc
    if sorted(fields) != sorted(_FIELDS):
        raise ValueError(
            f"prompt template must contain each of {{history}}, {{current}}, {{instruction}} exactly once; "
            f"found fields {fields}"
        )


def prompt_parts(
    instruction: str, template: str = NAVILA_PROMPT_TEMPLATE, num_history: int = NUM_HISTORY_FRAMES
) -> list[dict]:
    """Chat content: ``{"type": "text", "text": ...}`` and ``{"type": "image"}`` parts in prompt order."""
    validate_template(template)
    parts: list[dict] = []

    def text(value: str) -> None:
        if not value:
            return
        if parts and parts[-1]["type"] == "text":
            parts[-1] = {"type": "text", "text": parts[-1]["text"] + value}
        else:
            parts.append({"type": "text", "text": value})

    for literal, field, _, _ in string.Formatter().parse(template):
        text(literal)
        if field == "history":
            for _ in range(num_history):
                parts.append({"type": "image"})
                text("\n")
        elif field == "current":
            parts.append({"type": "image"})
        elif field == "instruction":
            text(instruction)
    return parts


def prompt_text(parts: list[dict], image_token: str) -> str:
    """The parts as one string with ``image_token`` in each image slot (for processors without a chat
    template, and for NaVILA's own ``<image>`` convention)."""
    return "".join(p["text"] if p["type"] == "text" else image_token for p in parts)
