"""Where an evaluation's recordings go, parsed from `--rerun`. Kept apart from the recorder so that a
run with recording off never imports rerun."""

from __future__ import annotations

from dataclasses import dataclass
from urllib.parse import urlsplit

MODES = ("off", "save", "spawn", "connect")
#: the schemes rerun's gRPC endpoint takes, and the path its viewer listens on
CONNECT_SCHEMES = ("rerun", "rerun+http", "rerun+https")
CONNECT_PATH = "/proxy"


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
        if self.kind != "connect" and self.url:
            raise ValueError(f"--rerun {self.kind} takes nothing after it, got {self.url!r}")
        if self.kind == "connect":
            _check_connect_url(self.url)

    @classmethod
    def parse(cls, text: str) -> RerunMode:
        """`off`, `save`, `spawn`, or `connect URL` (also `connect=URL`)."""
        kind, _, url = text.replace("=", " ", 1).partition(" ")
        return cls(kind.strip(), url.strip() or None)

    def __str__(self) -> str:
        return f"{self.kind} {self.url}" if self.url else self.kind


def _check_connect_url(url: str) -> None:
    """The form rerun's gRPC sink accepts, checked when the run is specified, not by every episode."""
    try:
        parts = urlsplit(url)
        well_formed = (
            parts.scheme in CONNECT_SCHEMES and parts.hostname and parts.port and parts.path == CONNECT_PATH
        )
    except ValueError:  # a port that is not a number
        well_formed = False
    if not well_formed:
        schemes = ", ".join(f"{s}://" for s in CONNECT_SCHEMES)
        raise ValueError(
            f"--rerun connect takes a viewer's URL SCHEME://HOST:PORT{CONNECT_PATH} (scheme {schemes}), e.g. "
            f"rerun+http://127.0.0.1:9876{CONNECT_PATH}; got {url!r}"
        )
