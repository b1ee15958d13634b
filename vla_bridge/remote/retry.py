"""Bounded retries for the remote clients: a flaky connection is retried, a dead server is an error."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

from vla_bridge.errors import NavigatorUnreachable

T = TypeVar("T")


def call_with_retries(
    call: Callable[[], T],
    retry_on: tuple[type[BaseException], ...],
    retries: int,
    backoff_s: float,
    what: str,
) -> T:
    """``call()``, again up to ``retries`` times (backoff doubling) while it raises one of ``retry_on``;
    then a NavigatorUnreachable naming ``what`` and the last failure."""
    delay_s = backoff_s
    for _ in range(retries):
        try:
            return call()
        except retry_on:
            time.sleep(delay_s)
            delay_s *= 2
    try:
        return call()
    except retry_on as exc:
        raise NavigatorUnreachable(f"{what}: failed after {retries + 1} attempts: {exc!r}") from exc
