"""A task for worker pools that reports what the worker had imported when it ran it (this module imports
only what a dataclass needs, so the answer is the worker's own)."""

import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class Probe:
    names: tuple[str, ...]
    navigator: str = "forward"  # what a pool reads of its tasks: no model to preload


def imported(probe: Probe) -> dict[str, bool]:
    return {name: name in sys.modules for name in probe.names}
