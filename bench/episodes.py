"""Episode throughput of the evaluation engine: the oracle on built-in val_unseen, rerun recording on.

    python -m bench.episodes [--quick] [--workers 2] [--episodes N]

Wall time covers the whole batch as a user runs it (worker start-up, variant preparation, writing the run
folder, the rerun files), so episodes_per_hour is what `navsim eval` delivers. The per-episode breakdown
is the mean over episodes of the time each part took inside its worker; overhead_s is the rest of a
worker's time per episode (worker start, dataset load, world assembly and settling, scheduling):
wall_s x workers / episodes - episode_loop_s - recording_s. The last line is JSON.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

import navsim  # noqa: F401  (headless GL before mujoco loads)
from navsim.results import EPISODES_FILE, STATUS_OK, read_episodes
from navsim.runner import EvalSpec, run_eval

PARTS = ("physics_s", "controller_s", "render_s", "navigator_s", "recording_s")
BAR_EPISODES_PER_HOUR = 600


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="6 episodes instead of 20")
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--navigator", default="oracle")
    parser.add_argument("--rerun", default="save")
    args = parser.parse_args(argv)
    n = args.episodes or (6 if args.quick else 20)
    with tempfile.TemporaryDirectory(prefix="bench_episodes_") as out:
        spec = EvalSpec(navigator=args.navigator, episodes=n, workers=args.workers, rerun=args.rerun, out=out)
        t0 = time.perf_counter()
        summary = run_eval(spec)
        wall_s = time.perf_counter() - t0
        records = read_episodes(Path(out) / EPISODES_FILE).records
    ok = [r["result"] for r in records if r["status"] == STATUS_OK]
    parts = {p: float(np.mean([r["timings"][p] for r in ok])) if ok else float("nan") for p in PARTS}
    sim_s = float(np.mean([r["metrics"]["sim_time_s"] for r in ok])) if ok else float("nan")
    episode_wall_s = float(np.mean([r["metrics"]["wall_time_s"] for r in ok])) if ok else float("nan")
    overhead_s = wall_s * args.workers / n - episode_wall_s - parts["recording_s"]
    figures = {
        "episodes": n,
        "errors": summary.errors,
        "workers": args.workers,
        "navigator": args.navigator,
        "rerun": args.rerun,
        "wall_s": wall_s,
        "episodes_per_hour": 3600.0 * n / wall_s,
        "success_rate": summary.variants["dense"]["success"]["value"],
        "sim_time_s": sim_s,
        "episode_loop_s": episode_wall_s,
        **parts,
        "overhead_s": overhead_s,
    }
    print(f"{n} episodes, {args.workers} workers, rerun {args.rerun}: {wall_s:.1f} s wall")
    print(f"throughput {figures['episodes_per_hour']:.0f} episodes/hour (bar {BAR_EPISODES_PER_HOUR})")
    print(
        f"per episode: {sim_s:.1f} s simulated, loop {episode_wall_s:.2f} s; "
        + ", ".join(f"{p} {parts[p]:.3f}" for p in PARTS)
    )
    print(f"overhead outside the loop and recording: {overhead_s:.2f} s of a worker per episode")
    print(f"success rate {figures['success_rate']:.2f}, errors {summary.errors}")
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    main()
