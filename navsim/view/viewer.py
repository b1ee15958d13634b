"""rerun's native viewer on a run's files, where a display can open one (the web viewer,
`navsim.view.webview`, serves where none can); rerun's processes themselves are
`navsim.support.rerun_process`'s."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from navsim.support.rerun_process import rerun_binary
from scenes.errors import InputError

#: the exit status of a command stopped with Ctrl-C
INTERRUPTED_STATUS = 130


def has_display() -> bool:
    """Whether a native window can open: X11 or Wayland on Linux; macOS and Windows always have one."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def no_display_error(advice: str) -> InputError:
    return InputError(f"no display (neither DISPLAY nor WAYLAND_DISPLAY is set): {advice}")


def require_display(command: str) -> None:
    """InputError pointing to `command --web` where no native window can open."""
    if not has_display():
        raise no_display_error(f"use `{command} --web` and open the URL it prints through an SSH tunnel")


def open_files(files: Sequence[Path], host: str) -> int:
    """rerun's native viewer on these recordings, its gRPC server on `host`, until the window is closed
    (or Ctrl-C); its exit status. The caller has checked for a display (`require_display`)."""
    try:
        return subprocess.call([rerun_binary(), "--bind", host, *map(str, files)])
    except KeyboardInterrupt:  # subprocess.call has stopped the viewer
        return INTERRUPTED_STATUS


