"""Episode throughput of the evaluation engine: the oracle on built-in val_unseen, rerun recording on.

    python -m bench.episodes [--quick] [--workers 2] [--episodes N] [--frame-sizes 128,384,512]

Wall time covers the whole batch as a user runs it (worker start-up, variant preparation, writing the run
folder, the rerun files), so episodes_per_hour is what `navsim eval` delivers; as there, the run's fork
server starts when its options are checked, and what is left of its imports after the check is counted.
The per-episode breakdown is the mean over episodes of the time each part took inside its worker;
overhead_s is the rest of a worker's time per episode (worker start, dataset load, world assembly and
settling, scheduling): wall_s x workers / episodes - episode_loop_s - recording_s, of which world_s is
the world's assembly and settling, measured in the worker. loop_bound_episodes_per_hour is what the loop
alone would allow (workers x 3600 / episode_loop_s); of_loop_bound, the share of it reached. The
rendering cost of one head-camera frame is measured apart, at each of `--frame-sizes` (a real VLA's
processor takes 384 px, NaVILA-Bench renders 512 px); the episodes render at the navigator's stated size,
128 px for the oracle. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from locomotion.gl import configure_gl

configure_gl()  # an entry point: the OpenGL backend, before mujoco is imported

from bench.entry import description  # noqa: E402
from navsim.run.results import EPISODES_FILE, STATUS_OK, read_episodes  # noqa: E402
from navsim.support.argtypes import at_least  # noqa: E402

PARTS = ("physics_s", "controller_s", "render_s", "navigator_s", "recording_s")
BAR_EPISODES_PER_HOUR = 600
RENDER_FRAMES = 20


def render_ms_per_frame(frame_size_px: int, frames: int = RENDER_FRAMES) -> float:
    """Mean wall time of one head-camera render at `frame_size_px`, at the first val_unseen start."""
    from navsim.engine.world import World
    from scenes.dataset import load_dataset

    dataset = load_dataset("builtin", "val_unseen")
    episode = dataset.episodes[0]
    world = World(dataset.scene(episode.scene_id), episode, settle_s=0.0, frame_size_px=frame_size_px)
    try:
        world.render()  # the first render allocates the GL buffers
        t0 = time.perf_counter()
        for _ in range(frames):
            world.render()
        return 1e3 * (time.perf_counter() - t0) / frames
    finally:
        world.close()


def breakdown(records: list[dict], *, wall_s: float, workers: int, episodes: int) -> dict[str, float]:
    """The per-episode means over the finished episodes: simulated time, the loop and its PARTS, world
    assembly, and overhead_s, the rest of a worker's time per episode (module docstring)."""
    ok = [r["result"] for r in records if r["status"] == STATUS_OK]

    def mean(values) -> float:
        return float(np.mean(list(values))) if ok else float("nan")

    figures = {
        "sim_time_s": mean(r["metrics"]["sim_time_s"] for r in ok),
        "episode_loop_s": mean(r["metrics"]["wall_time_s"] for r in ok),
        **{p: mean(r["timings"][p] for r in ok) for p in PARTS},
        "world_s": mean(r["timings"]["world_s"] for r in ok),
    }
    loop_and_recording_s = figures["episode_loop_s"] + figures["recording_s"]
    bound = workers * 3600.0 / figures["episode_loop_s"]
    return {
        **figures,
        "overhead_s": wall_s * workers / episodes - loop_and_recording_s,
        "loop_bound_episodes_per_hour": bound,
        "of_loop_bound": 3600.0 * episodes / wall_s / bound,
    }


def _frame_sizes(text: str) -> tuple[int, ...]:
    """`--frame-sizes`: comma-separated pixels, checked when parsed, not after the run they follow."""
    return tuple(at_least(1)(size) for size in text.split(",") if size)


def main(argv: list[str] | None = None) -> dict:
    # imported here, not above: each worker process imports this module again (multiprocessing's
    # __mp_main__) and needs neither the command line's options nor the runner
    from navsim.cli.options import add_rerun_option, checked_spec, rerun_mode
    from navsim.run.runner import run_eval

    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--quick", action="store_true", help="6 episodes instead of 20")
    parser.add_argument("--episodes", type=at_least(1), default=None, help="default 20 (--quick: 6)")
    parser.add_argument("--workers", type=at_least(1), default=2)
    parser.add_argument("--navigator", default="oracle")
    add_rerun_option(parser)
    parser.add_argument(
        "--frame-sizes",
        type=_frame_sizes,
        default="128,384,512",
        help="frame sizes (px) to time rendering at",
    )
    args = parser.parse_args(argv)
    args.rerun = rerun_mode(args.rerun)
    n = args.episodes or (6 if args.quick else 20)
    with tempfile.TemporaryDirectory(prefix="bench_episodes_") as out:
        spec = checked_spec(
            navigator=args.navigator, episodes=n, workers=args.workers, rerun=args.rerun, out=out
        )
        t0 = time.perf_counter()
        summary = run_eval(spec)
        wall_s = time.perf_counter() - t0
        records = read_episodes(Path(out) / EPISODES_FILE).records
    # after the run: importing torch (the run does) once a GL context exists crashes the process
    render_ms = {size: render_ms_per_frame(size) for size in args.frame_sizes}
    parts = breakdown(records, wall_s=wall_s, workers=args.workers, episodes=n)
    figures = {
        "episodes": n,
        "errors": summary.errors,
        "workers": args.workers,
        "navigator": args.navigator,
        "rerun": args.rerun,
        "frame_size_px": spec.frame_size_px,
        "wall_s": wall_s,
        "episodes_per_hour": 3600.0 * n / wall_s,
        "success_rate": summary.variants["dense"]["success"]["value"],
        **parts,
        "render_ms_per_frame": render_ms,
    }
    print(
        f"{n} episodes, {args.workers} workers, rerun {args.rerun}, {spec.frame_size_px} px frames: "
        f"{wall_s:.1f} s wall"
    )
    print(
        f"throughput {figures['episodes_per_hour']:.0f} episodes/hour (bar {BAR_EPISODES_PER_HOUR}), "
        f"{parts['of_loop_bound']:.0%} of the {parts['loop_bound_episodes_per_hour']:.0f} its loop allows"
    )
    print(
        f"per episode: {parts['sim_time_s']:.1f} s simulated, loop {parts['episode_loop_s']:.2f} s; "
        + ", ".join(f"{p} {parts[p]:.3f}" for p in PARTS)
    )
    print(
        f"overhead outside the loop and recording: {parts['overhead_s']:.2f} s of a worker per episode, of "
        f"which world assembly and settling {parts['world_s']:.3f} s (the rest: worker start, scheduling, "
        "the run folder)"
    )
    print(f"success rate {figures['success_rate']:.2f}, errors {summary.errors}")
    print("render per frame: " + ", ".join(f"{s} px {ms:.1f} ms" for s, ms in render_ms.items()))
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.episodes")
