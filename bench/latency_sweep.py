"""SR, unsafe rate and DG against the navigator's thinking time, per variant: one run per latency on the
same episodes (each a run folder of its own under --out, resumed like any run), then sr_vs_latency.png.

    python -m bench.latency_sweep [--navigator reference] [--variants short|A,B] [--latencies 0,250,500,1000]
        [--while-thinking continue|stand] [--episodes 20] [--workers 2] [--max-steps N] [--out DIR]

Latencies are fixed milliseconds per query (`--latency MS` of each run). The last line is JSON: per
latency and variant, SR, unsafe rate and DG with their intervals.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from locomotion.gl import configure_gl

configure_gl()  # an entry point: the OpenGL backend, before mujoco is imported

from bench.entry import description  # noqa: E402
from navsim.cli import checked_spec  # noqa: E402
from navsim.engine.latency import WHILE_THINKING  # noqa: E402
from navsim.report.latency_sweep import PLOT_SWEEP, SWEEP_PANELS, plot_sweep, sweep_points  # noqa: E402
from navsim.run import study  # noqa: E402
from navsim.run.runner import run_eval  # noqa: E402
from navsim.support.argtypes import at_least  # noqa: E402
from scenes.errors import InputError  # noqa: E402


def _latencies_ms(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected milliseconds like 0,250,500, got {text!r}") from None
    if not values or len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"expected distinct milliseconds like 0,250,500, got {text!r}")
    return values


def _run(latency_ms: float, args) -> dict[str, dict]:
    variants = study.SHORT_VARIANTS if args.variants == "short" else args.variants
    spec = checked_spec(
        navigator=args.navigator,
        variants=variants,
        episodes=args.episodes,
        workers=args.workers,
        rerun="off",
        out=str(Path(args.out) / f"latency_{latency_ms:g}ms"),
        max_steps=args.max_steps,
        latency=f"{latency_ms:g}",
        while_thinking=args.while_thinking,
        fidelity=False,
    )
    return run_eval(spec).variants


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--navigator", default=study.NAVIGATOR)
    parser.add_argument("--variants", default="short", help="short | a comma-separated list")
    parser.add_argument("--latencies", type=_latencies_ms, default=[0.0, 250.0, 500.0, 1000.0], help="ms")
    parser.add_argument("--while-thinking", choices=WHILE_THINKING, default=WHILE_THINKING[0])
    parser.add_argument("--episodes", type=at_least(1), default=study.SHORT_EPISODES)
    parser.add_argument("--workers", type=at_least(1), default=2)
    parser.add_argument("--max-steps", type=at_least(1), default=None, help="the loop's step cap")
    parser.add_argument("--out", default="runs/latency_sweep", help="one run folder per latency in it")
    args = parser.parse_args(argv)
    summaries = {ms: _run(ms, args) for ms in args.latencies}
    if not any(summaries.values()):
        raise InputError("no variant finished an episode")
    points = sweep_points(summaries)
    plot = plot_sweep(points, Path(args.out) / PLOT_SWEEP, args.while_thinking)
    rows = {}
    for variant, series in points.items():
        for ms, aggregate in series:
            cells = {metric: aggregate[metric] for metric, _, _ in SWEEP_PANELS}
            rows.setdefault(variant, {})[f"{ms:g}"] = cells
            sr, unsafe, dg = (cells[m]["value"] for m, _, _ in SWEEP_PANELS)
            print(f"{variant} at {ms:g} ms: SR {sr:.3f}, unsafe {unsafe:.3f}, DG {dg:.2f} m")
    figures = {
        "navigator": args.navigator,
        "while_thinking": args.while_thinking,
        "episodes": args.episodes,
        "latencies_ms": args.latencies,
        "variants": rows,
        "plot": str(plot),
    }
    print(json.dumps(figures))
    return figures


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.latency_sweep")
