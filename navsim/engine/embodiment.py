"""How the robot carries out a command: `walking` is the Go2 with its learned controller in MuJoCo (the
benchmark); `kinematic` moves it exactly as the reference VLA's training world does (navsim.train's
footprint test, no physics, no falls), so that the two runs of one navigator on the same episodes tell
how much of its failures are the legs rather than the model (InternNav's VLN-PE compares idealised and
physical controllers likewise)."""

from __future__ import annotations

WALKING = "walking"
KINEMATIC = "kinematic"
EMBODIMENTS = (WALKING, KINEMATIC)


def check_embodiment(name: str) -> str:
    """The name, or ValueError naming the field and the choices."""
    if name not in EMBODIMENTS:
        raise ValueError(f"embodiment must be one of {', '.join(EMBODIMENTS)}, got {name!r}")
    return name
