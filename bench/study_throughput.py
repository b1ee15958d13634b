"""Throughput of the reference study on a GPU box: simulation workers and one navigator server per variant.

    python -m bench.study_throughput [--episodes 200] [--workers 15] [--variants all|short|A,B]
                                     [--navigator-server auto] [--rerun save]

Runs `navsim study`'s variants (navsim.run.study) as `navsim eval --navigator-server` runs them: variant by
variant, each built once in its own server process, every worker's queries batched there. Wall time is the
whole run as a user starts it (worker start-up, each server's start and variant build, the run folder).
`full_study_s` scales it to the full study (11 variants x 200 episodes) when fewer were run. The GPU's
utilisation and memory are sampled through NVML while the run lasts (absent without a GPU). The per-part
breakdown is the mean over episodes of the time each part took inside its worker. The last line is JSON.
`--out` keeps the run folder; one that holds a run already is refused (it would resume, not be timed). The
temporary default is removed after the run, but kept when a navigator server failed: its log is in there.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from locomotion.gl import configure_gl

configure_gl()  # an entry point: the OpenGL backend, before mujoco is imported

from bench.entry import description  # noqa: E402
from bench.episodes import PARTS, breakdown  # noqa: E402
from navsim.cli import add_rerun_option, checked_spec, rerun_mode  # noqa: E402
from navsim.run import study  # noqa: E402
from navsim.run.navigator_server import SERVER_MODES, NavigatorServerError  # noqa: E402
from navsim.run.results import EPISODES_FILE, RUN_FILE, read_episodes  # noqa: E402
from navsim.run.runner import run_eval  # noqa: E402
from navsim.support.argtypes import at_least  # noqa: E402

FULL_STUDY_EPISODES = len(study.STUDY_VARIANTS) * 200
TARGET_FULL_STUDY_S = 15 * 60
GPU_SAMPLE_S = 0.5


class GpuSampler:
    """NVML readings of GPU 0 in a background thread: utilisation (%) and memory used (GiB)."""

    def __init__(self) -> None:
        self.utilisation: list[float] = []
        self.memory_gib: list[float] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.name: str | None = None

    def __enter__(self) -> GpuSampler:
        try:
            import pynvml

            pynvml.nvmlInit()
            handle = pynvml.nvmlDeviceGetHandleByIndex(0)
        except Exception:  # no NVML or no GPU: nothing to sample
            return self
        self.name = pynvml.nvmlDeviceGetName(handle)

        def sample() -> None:
            while not self._stop.wait(GPU_SAMPLE_S):
                self.utilisation.append(float(pynvml.nvmlDeviceGetUtilizationRates(handle).gpu))
                self.memory_gib.append(pynvml.nvmlDeviceGetMemoryInfo(handle).used / 2**30)

        self._thread = threading.Thread(target=sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def figures(self) -> dict:
        if not self.utilisation:
            return {
                "gpu": self.name,
                "gpu_util_mean_pct": None,
                "gpu_util_max_pct": None,
                "gpu_mem_max_gib": None,
            }
        return {
            "gpu": self.name,
            "gpu_util_mean_pct": float(np.mean(self.utilisation)),
            "gpu_util_max_pct": float(np.max(self.utilisation)),
            "gpu_mem_max_gib": float(np.max(self.memory_gib)),
        }


@contextmanager
def variant_clock(variants: tuple[str, ...]):
    """A progress callback that notes when each variant's last episode ended; yields (callback, spans),
    spans[variant] = seconds from the previous variant's last episode (or the start) to its own last one,
    i.e. its server's start, its build and its episodes."""
    ends: dict[str, float] = {}

    def callback(p) -> None:
        variant = max((v for v in variants if p.key.startswith(f"{v}/")), key=len)
        if variant not in ends:
            print(f"{p.elapsed_s:7.1f} s  {p.done}/{p.total} done: {variant}'s first episode", flush=True)
        ends[variant] = p.elapsed_s

    spans: dict[str, float] = {}
    yield callback, spans
    previous = 0.0
    for variant in variants:
        if variant in ends:
            spans[variant] = ends[variant] - previous
            previous = ends[variant]


def _variants(text: str) -> tuple[str, ...]:
    if text == "all":
        return study.STUDY_VARIANTS
    if text == "short":
        return study.SHORT_VARIANTS
    return tuple(v.strip() for v in text.split(",") if v.strip())


def _fresh_out(text: str) -> str:
    """`--out`: a benchmark times a fresh run, and a folder holding one would resume (and skip) it all."""
    if (Path(text) / RUN_FILE).exists():
        raise argparse.ArgumentTypeError(f"{text} holds a run already ({RUN_FILE}); give a new folder")
    return text


@contextmanager
def _run_folder(out: str | None):
    """`--out`, else a temporary folder removed after the run; kept when a navigator server failed, as its
    error names the server's log in there."""
    if out is not None:
        yield out
        return
    tmp = tempfile.mkdtemp(prefix="bench_study_")
    server_failed = False
    try:
        yield tmp
    except NavigatorServerError:
        server_failed = True
        raise
    finally:
        if not server_failed:
            shutil.rmtree(tmp, ignore_errors=True)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument(
        "--episodes", type=at_least(1), default=200, help="episodes of val_unseen per variant"
    )
    parser.add_argument("--workers", type=at_least(1), default=15)
    parser.add_argument("--variants", default="all", help="all | short | a comma-separated list")
    parser.add_argument("--navigator-server", choices=SERVER_MODES, default="auto")
    add_rerun_option(parser)
    parser.add_argument(
        "--out", type=_fresh_out, default=None, help="keep the run folder here (default: a temporary one)"
    )
    args = parser.parse_args(argv)
    args.rerun = rerun_mode(args.rerun)
    variants = _variants(args.variants)
    with _run_folder(args.out) as out:
        spec = checked_spec(
            navigator=study.NAVIGATOR,
            variants=variants,
            episodes=args.episodes,
            workers=args.workers,
            rerun=args.rerun,
            navigator_server=args.navigator_server,
            out=out,
        )
        with GpuSampler() as gpu, variant_clock(variants) as (progress, spans):
            t0 = time.perf_counter()
            summary = run_eval(spec, progress=progress)
            wall_s = time.perf_counter() - t0
        records = read_episodes(Path(spec.out) / EPISODES_FILE).records
    n = len(variants) * args.episodes
    parts = breakdown(records, wall_s=wall_s, workers=args.workers, episodes=n)
    figures = {
        "variants": list(variants),
        "episodes_per_variant": args.episodes,
        "episodes": n,
        "errors": summary.errors,
        "workers": args.workers,
        "navigator_server": args.navigator_server,
        "rerun": args.rerun,
        "wall_s": wall_s,
        "episodes_per_hour": 3600.0 * n / wall_s,
        "full_study_s": wall_s * FULL_STUDY_EPISODES / n,
        "target_full_study_s": TARGET_FULL_STUDY_S,
        "variant_span_s": spans,
        "success_rate": {v: summary.variants[v]["success"]["value"] for v in variants},
        **parts,
        **gpu.figures(),
    }
    print(f"{n} episodes ({len(variants)} variants), {args.workers} workers, server {args.navigator_server}")
    print(f"wall {wall_s:.1f} s: {figures['episodes_per_hour']:.0f} episodes/hour")
    print(f"full study ({FULL_STUDY_EPISODES} episodes): {figures['full_study_s'] / 60:.1f} min (target 15)")
    print(
        f"per episode: loop {parts['episode_loop_s']:.2f} s; "
        + ", ".join(f"{p} {parts[p]:.3f}" for p in PARTS)
    )
    print(f"overhead outside the loop and recording: {figures['overhead_s']:.2f} s of a worker per episode")
    print(
        "per variant (server start, build, episodes): "
        + ", ".join(f"{v} {s:.0f} s" for v, s in spans.items())
    )
    if figures["gpu_util_mean_pct"] is not None:
        print(
            f"{figures['gpu']}: utilisation mean {figures['gpu_util_mean_pct']:.0f}%, "
            f"max {figures['gpu_util_max_pct']:.0f}%, memory max {figures['gpu_mem_max_gib']:.1f} GiB"
        )
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.study_throughput")
