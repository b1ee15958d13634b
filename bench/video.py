"""Episode videos: seconds to write one and its size, for episodes of 20 s and 60 s of simulated time.

    python -m bench.video [--durations 20,60] [--camera-px 512]

Each episode is a real one: built-in val_unseen's first, walked by a navigator that never stops (forward,
then a turn, over and over) for the whole duration, its recording saved. Writing covers what `navsim
video RUN` does for it: reading the recorded frames, composing every picture and encoding the MP4, in wall
time and in this process's CPU time (which other work on the machine does not inflate; the load average is
printed with it); the re-render line is the same video for a run that kept no frames (`--rerun off`). The
last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

from locomotion.gl import configure_gl

configure_gl()  # an entry point: the OpenGL backend, before mujoco is imported

import av  # noqa: E402

from bench.entry import description, run_main  # noqa: E402
from navsim.engine.video_compose import Layout  # noqa: E402
from navsim.report.video import write_run_videos  # noqa: E402
from navsim.run.results import (  # noqa: E402
    RECORDINGS_DIR,
    load_run,
    results_of,  # noqa: E402
)
from navsim.run.runner import run_eval  # noqa: E402
from navsim.run.spec import eval_spec  # noqa: E402
from vla_bridge.actions import forward, turn  # noqa: E402
from vla_bridge.navigator import Navigator  # noqa: E402

NAVIGATOR = "py:bench.video:wander"
BAR_SIZE_MB = 2.0  # a one-minute episode at 512 px
BAR_WRITE_S = 10.0
_WALK = (forward(75), turn(30, left=True), forward(50), turn(45, left=False))


class Wander(Navigator):
    """Never stops, so that an episode lasts its whole step budget."""

    def __init__(self):
        self._next = 0

    def reset(self, instruction: str) -> None:
        self._next = 0

    def act(self, observation):
        action = _WALK[self._next % len(_WALK)]
        self._next += 1
        return action


def wander() -> Wander:
    return Wander()


def _decoded_duration_s(path: Path) -> float:
    with av.open(str(path)) as container:
        return container.duration / 1e6


def measure(duration_s: int, camera_px: int, root: Path) -> dict:
    out = root / f"run_{duration_s}s"
    spec = eval_spec(navigator=NAVIGATOR, episodes=1, max_steps=duration_s * 50, out=str(out))
    run_eval(spec)
    (result,) = results_of(load_run(out)[1])["dense"].values()
    layout = Layout(camera_px=camera_px)
    cpu_start = time.process_time()
    (recorded,) = write_run_videos(out, layout=layout)
    cpu_s = time.process_time() - cpu_start
    shutil.rmtree(out / RECORDINGS_DIR)
    (rerendered,) = write_run_videos(out, layout=layout)
    return {
        "sim_time_s": result.metrics["sim_time_s"],
        "end_reason": result.end_reason,
        "frames": recorded.encoded.frames,
        "size_px": list(layout.size_px),
        "size_mb": recorded.encoded.size_bytes / 1e6,
        "write_s": recorded.write_s,
        "write_cpu_s": cpu_s,  # all this process's threads: what a busy machine does not inflate
        "video_duration_s": _decoded_duration_s(recorded.encoded.path),
        "rerendered_write_s": rerendered.write_s,
        "rerendered_size_mb": rerendered.encoded.size_bytes / 1e6,
    }


def main() -> None:
    parser = argparse.ArgumentParser(prog="bench.video", description=description(__doc__))
    parser.add_argument("--durations", default="20,60", help="episode lengths (s of simulated time)")
    parser.add_argument("--camera-px", type=int, default=512)
    args = parser.parse_args()
    figures = {}
    with tempfile.TemporaryDirectory(prefix="bench_video_") as tmp:
        for duration_s in (int(d) for d in args.durations.split(",")):
            m = figures[f"{duration_s}s"] = measure(duration_s, args.camera_px, Path(tmp))
            print(
                f"{m['sim_time_s']:.1f} s episode ({m['end_reason']}): {m['frames']} frames of "
                f"{m['size_px'][0]} x {m['size_px'][1]} px, {m['size_mb']:.2f} MB, written in "
                f"{m['write_s']:.2f} s ({m['write_cpu_s']:.2f} s of CPU; bar {BAR_WRITE_S:g} s, "
                f"{BAR_SIZE_MB:g} MB a minute); re-rendered "
                f"{m['rerendered_write_s']:.2f} s, {m['rerendered_size_mb']:.2f} MB"
            )
    load = os.getloadavg()[0]
    print(f"load average while measured: {load:.1f} on {os.cpu_count()} cores")
    print(json.dumps({"camera_px": args.camera_px, "load_average": load, "episodes": figures}))


if __name__ == "__main__":
    run_main(main, "bench.video")
