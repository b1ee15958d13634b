"""The service's episode videos, written in a process of their own. Writing one renders with OpenGL
(Mesa's llvmpipe on a CPU machine) and encodes with x264, native code that must not take the server
down: the server's process holds PyTorch and Triton (model checks; Triton's bundled LLVM does not share
a process safely with llvmpipe's) and request threads that come and go with their GL contexts. In a
spawned process of its own a crash fails one request, and the next request starts a new writer."""

from __future__ import annotations

import multiprocessing
import signal
import threading
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path


class VideoWriterCrashed(RuntimeError):
    pass


def _start_writer() -> None:
    from locomotion.gl import configure_gl

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the server, which stops the writer
    configure_gl()


def _write(run_dir: Path, episode_id: str, variant: str) -> None:
    from navsim.report.video import write_run_videos

    write_run_videos(run_dir, [episode_id], variants=[variant])


class VideoWriter:
    """One video at a time, in one spawned process kept for the next request; `write(run_dir, episode_id,
    variant)` runs there (a module's function: the process imports it)."""

    def __init__(self, write: Callable[[Path, str, str], None] = _write):
        self._write = write
        self._lock = threading.Lock()
        self._pool: ProcessPoolExecutor | None = None

    def ensure(self, path: Path, run_dir: Path, episode_id: str, variant: str) -> None:
        """Write the video at `path` unless it is there (`navsim.run.results.video_path` names it)."""
        with self._lock:
            if path.is_file():
                return
            if self._pool is None:
                context = multiprocessing.get_context("spawn")
                self._pool = ProcessPoolExecutor(1, mp_context=context, initializer=_start_writer)
            try:
                self._pool.submit(self._write, run_dir, episode_id, variant).result()
            except BrokenProcessPool:
                self._pool.shutdown(wait=False)
                self._pool = None
                raise VideoWriterCrashed(f"the video writer died writing episode {episode_id!r}") from None

    def close(self) -> None:
        with self._lock:
            if self._pool is not None:
                self._pool.shutdown(cancel_futures=True)
                self._pool = None
