"""usd-core's own warnings, said once per kind instead of once per prim.

usd-core writes each of its warnings straight to stderr: an Apple RoomPlan scan gives one `Found material
bindings on prim ... but MaterialBindingAPI is not applied` line per prim. While a stage is read they are
caught by usd-core's diagnostic delegate (`UsdUtils.CoalescingDiagnosticDelegate`, which groups them by
the code that issued them) and logged as one warning per kind, with its count and first prim; every one
is logged at DEBUG too, which `navsim --debug` shows.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

#: the versioned C++ namespace in front of usd-core's function names
_PXR_NAMESPACE = re.compile(r"^pxrInternal\w*::")
#: a prim path as usd-core's messages quote it: `<...>`, `(...)` or after "prim "
_PRIM_PATH = re.compile(r"<(/[^>]*)>|\((/[^)\s]*)\)|prim (/\S+)")


@dataclass(frozen=True)
class DiagnosticKind:
    """The warnings one piece of usd-core's code issued: how many, and each one's text."""

    source: str  # the usd-core function that issued them
    messages: tuple[str, ...]

    @property
    def first_prim(self) -> str | None:
        return next((prim for prim in map(prim_of, self.messages) if prim), None)

    def summary(self, path: Path) -> str:
        if len(self.messages) == 1:
            return f"{path}: usd-core: {self.messages[0]}"
        where = f"first prim {self.first_prim}; " if self.first_prim else ""
        return (
            f"{path}: usd-core warned {len(self.messages)} times: {self.messages[0]} "
            f"({where}--debug shows each)"
        )


def prim_of(message: str) -> str | None:
    """The first prim path a usd-core message names, if any."""
    match = _PRIM_PATH.search(message)
    return next(group for group in match.groups() if group) if match else None


def kinds_of(coalesced: Sequence) -> list[DiagnosticKind]:
    """CoalescingDiagnosticDelegate.TakeCoalescedDiagnostics() as kinds, in the order first issued."""
    return [
        DiagnosticKind(
            _PXR_NAMESPACE.sub("", item.sharedItem.sourceFunction) or "?",
            tuple(u.commentary.strip() for u in item.unsharedItems),
        )
        for item in coalesced
    ]


def report(path: Path, kinds: Sequence[DiagnosticKind]) -> None:
    for kind in kinds:
        log.warning("%s", kind.summary(path))
        for message in kind.messages:
            log.debug("%s: usd-core (%s): %s", path, kind.source, message)


@contextmanager
def usd_diagnostics(path: Path) -> Iterator[None]:
    """Catch usd-core's warnings and statuses issued inside the block and report them (`report`)."""
    from pxr import UsdUtils  # here, so that the command line names this module's logger without pxr

    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        yield
    finally:
        report(path, kinds_of(delegate.TakeCoalescedDiagnostics()))
