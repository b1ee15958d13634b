"""Child processes that end with the process that started them, also when it is killed outright (SIGKILL,
the OOM killer), where none of its cleanup runs: Linux's parent-death signal (prctl(2)). Elsewhere the
callers do without it."""

from __future__ import annotations

import ctypes
import os
import select
import sys
import threading
from collections.abc import Callable

#: prctl's option that asks the kernel to signal a process when its parent dies (linux/prctl.h)
PR_SET_PDEATHSIG = 1
#: end_with_parent works (Linux's prctl); end_with_process also needs a pidfd (Linux 5.3, Python 3.9)
SUPPORTED = sys.platform.startswith("linux")
WATCH_SUPPORTED = SUPPORTED and hasattr(os, "pidfd_open")


def libc_prctl() -> Callable[..., int]:
    """prctl from the C library, loaded in the parent for a child that calls it between fork and exec."""
    return ctypes.CDLL(None, use_errno=True).prctl


def end_with_parent(parent_pid: int, signum: int, prctl: Callable[..., int] | None = None) -> None:
    """Called in the child: `signum` comes when its parent ends; if the parent ended already, exit now."""
    (prctl or libc_prctl())(PR_SET_PDEATHSIG, signum)
    if os.getppid() != parent_pid:  # the parent died before the call: no signal would come
        os._exit(1)


def end_with_process(pid: int, signum: int) -> None:
    """Called in a process that `pid` did not start itself (a fork server's child, whose parent-death
    signal would follow the server): `signum` comes when `pid` ends, seen through a pidfd by a daemon
    thread; if `pid` has ended already, exit now."""
    try:
        pidfd = os.pidfd_open(pid)
    except ProcessLookupError:
        os._exit(1)

    def watch() -> None:
        select.select([pidfd], [], [])  # readable once the process has ended
        os.kill(os.getpid(), signum)

    threading.Thread(target=watch, name="end-with-runner", daemon=True).start()
