"""Where an evaluation's recordings go, parsed from `--rerun`. Kept apart from the recorder so that a
run with recording off never imports rerun."""

from __future__ import annotations

from dataclasses import dataclass

MODES = ("off", "save", "spawn", "connect")


@dataclass(frozen=True)
class RerunMode:
    """Where recordings go: nowhere, one `.rrd` per episode, a spawned viewer, or a viewer at a URL."""

    kind: str = "save"
    url: str | None = None

    def __post_init__(self):
        if self.kind not in MODES:
            raise ValueError(f"--rerun must be one of {', '.join(MODES)}, got {self.kind!r}")
        if self.kind == "connect" and not self.url:
            raise ValueError("--rerun connect needs a URL, e.g. rerun+http://127.0.0.1:9876/proxy")

    @classmethod
    def parse(cls, text: str) -> RerunMode:
        """`off`, `save`, `spawn`, or `connect URL` (also `connect=URL`)."""
        kind, _, url = text.replace("=", " ", 1).partition(" ")
        return cls(kind.strip(), url.strip() or None)

    def __str__(self) -> str:
        return f"{self.kind} {self.url}" if self.url else self.kind
