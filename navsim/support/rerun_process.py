"""rerun as a child process, bound to loopback: the native viewer that `--rerun spawn` streams episodes
to, and the start, wait and stop that `navsim.view`'s viewers share. rerun's SDK `spawn` binds every
interface; these bind 127.0.0.1 unless asked otherwise."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from navsim.support import lifetime
from scenes.errors import InputError

LOOPBACK_HOST = "127.0.0.1"
#: rerun's own default gRPC port, where a native viewer receives recordings
GRPC_PORT = 9876
START_TIMEOUT_S = 30.0


def rerun_binary() -> str:
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


def _live_command(port: int) -> list[str]:
    return [rerun_binary(), "--bind", LOOPBACK_HOST, "--port", str(port), "--expect-data-soon"]


def spawn_live(port: int = GRPC_PORT) -> str:
    """The native viewer that `--rerun spawn` streams episodes to, its gRPC server on loopback; started
    unless one listens there already (every worker asks), in its own session so that it outlives the run.
    The URL a recording stream connects to."""
    url = f"rerun+http://{LOOPBACK_HOST}:{port}/proxy"
    if listening(port):
        return url
    fd, log = tempfile.mkstemp(prefix="navsim-rerun-viewer-", suffix=".log")
    os.close(fd)
    proc = start(_live_command(port), Path(log))
    try:
        wait_until_listening(proc, port, Path(log), "rerun's viewer")
    except InputError:
        if proc.poll() is None:
            stop(proc)
        if not listening(port):  # else a viewer that another worker started took the port first
            raise
    return url


def start(cmd: list[str], log: Path, *, ends_with_parent: bool = False) -> subprocess.Popen:
    """A rerun process in its own session (`rerun` is a Python wrapper around the real binary, so the whole
    group is stopped), its output in `log`; `ends_with_parent` ends it when this process dies, even by
    SIGKILL (Linux), where no `stop` runs."""
    setup = _end_with_parent() if ends_with_parent and lifetime.SUPPORTED else None
    with open(log, "wb") as out:
        return subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=setup,
        )


def _end_with_parent() -> Callable[[], None]:
    """The child's setup before exec: SIGINT when this process dies. SIGINT, not SIGTERM: the `rerun`
    wrapper then kills the binary it started (subprocess.call does on Ctrl-C), where SIGTERM would end the
    wrapper alone, the binary left running."""
    prctl, parent = lifetime.libc_prctl(), os.getpid()  # the child only calls it
    return lambda: lifetime.end_with_parent(parent, signal.SIGINT, prctl)


def listening(port: int) -> bool:
    try:
        socket.create_connection((LOOPBACK_HOST, port), timeout=0.5).close()
        return True
    except OSError:
        return False


def wait_until_listening(proc: subprocess.Popen, port: int, log: Path, what: str) -> None:
    deadline = time.monotonic() + START_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            tail = log.read_text(errors="replace").strip().splitlines()[-1:] or ["no output"]
            raise InputError(f"{what} exited with status {proc.returncode}: {tail[0]}")
        if listening(port):
            return
        time.sleep(0.1)
    raise InputError(f"{what} did not listen on {LOOPBACK_HOST}:{port} in {START_TIMEOUT_S} s")


def stop(proc: subprocess.Popen) -> None:
    """End a rerun process's group (the wrapper and the binary it started)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
