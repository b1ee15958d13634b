"""SR, unsafe rate and DG against the navigator's thinking time, per variant: one run per latency on the
same episodes (each a run folder of its own under --out, resumed like any run), then sr_vs_latency.png.
With `--own-latency F`, instead one run where each variant thinks its own measured time per query times F
(`--latency Fx`: this machine to a target device), each variant paired against dense on the same episodes.

    python -m bench.latency_sweep [--navigator reference] [--variants short|A,B] [--latencies 0,250,500,1000]
        [--while-thinking continue|stand] [--episodes 20] [--workers 2] [--max-steps N] [--out DIR]
    python -m bench.latency_sweep --own-latency F [...]

Latencies are fixed milliseconds per query (`--latency MS` of each run). The last line is JSON: per
latency and variant, SR, unsafe rate and DG with their intervals; with `--own-latency`, per variant those,
its applied thinking time's p50 and p90, and its paired differences from dense.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from locomotion.gl import configure_gl

configure_gl()  # an entry point: the OpenGL backend, before mujoco is imported

from bench.entry import description  # noqa: E402
from navsim.cli.options import checked_spec  # noqa: E402
from navsim.engine import metrics  # noqa: E402
from navsim.engine.latency import FACTOR_SUFFIX, WHILE_THINKING, parse_latency  # noqa: E402
from navsim.report.latency_sweep import (  # noqa: E402
    PLOT_SWEEP,
    SWEEP_PANELS,
    paired_against_baseline,
    plot_sweep,
    sweep_points,
)
from navsim.report.tables import load_rows  # noqa: E402
from navsim.run import study  # noqa: E402
from navsim.run.runner import run_eval  # noqa: E402
from navsim.run.variants import is_dense  # noqa: E402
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


def _variants(args) -> tuple[str, ...]:
    return study.SHORT_VARIANTS if args.variants == "short" else tuple(args.variants.split(","))


def _spec(latency: str, folder: str, args):
    return checked_spec(
        navigator=args.navigator,
        variants=_variants(args),
        episodes=args.episodes,
        workers=args.workers,
        rerun="off",
        out=str(Path(args.out) / folder),
        max_steps=args.max_steps,
        latency=latency,
        while_thinking=args.while_thinking,
        fidelity=False,
    )


def _run(latency_ms: float, args) -> dict[str, dict]:
    return run_eval(_spec(f"{latency_ms:g}", f"latency_{latency_ms:g}ms", args)).variants


def _factor(text: str) -> float:
    """`--own-latency`'s device factor (`2` or `2x`), refused in one line unless a number > 0."""
    try:
        return parse_latency(f"{text.removesuffix(FACTOR_SUFFIX)}{FACTOR_SUFFIX}").factor
    except ValueError as exc:
        raise InputError(f"--own-latency: {exc}") from exc


def _own_latency(args) -> dict:
    """One run, each variant at its measured thinking time times the factor, paired against dense."""
    factor = _factor(args.own_latency)
    dense = next((v for v in _variants(args) if is_dense(v)), None)
    if dense is None:
        raise InputError(f"--own-latency pairs each variant against dense: add dense to {args.variants}")
    spec = _spec(f"{factor:g}{FACTOR_SUFFIX}", f"own_latency_{factor:g}x", args)
    summary = run_eval(spec).variants
    rows = {row.variant: row for row in load_rows([Path(spec.out)])}
    deltas = paired_against_baseline({v: r.per_episode for v, r in rows.items()}, dense)
    variants = {}
    for variant, aggregate in summary.items():
        cells = {metric: aggregate[metric] for metric, _, _ in SWEEP_PANELS}
        cells.update(metrics.latency_percentiles(rows[variant].latencies_s))
        cells.update({f"delta_{m}": e.as_dict() for m, e in deltas.get(variant, {}).items()})
        variants[variant] = cells
        print(_own_line(variant, factor, cells, deltas.get(variant)))
    return {"factor": factor, "run": spec.out, "variants": variants}


def _own_line(variant: str, factor: float, cells: dict, deltas: dict | None) -> str:
    sr, unsafe, dg = (cells[m]["value"] for m, _, _ in SWEEP_PANELS)
    line = f"{variant} at {factor:g}x its own time (p50 {cells['latency_applied_p50_s'] * 1e3:.0f} ms): "
    line += f"SR {sr:.3f}, unsafe {unsafe:.3f}, DG {dg:.2f} m"
    if deltas:
        line += f"; vs dense ΔSR {deltas['success'].value:+.3f}, Δunsafe {deltas['unsafe'].value:+.3f}, "
        line += f"ΔDG {deltas['distance_to_goal_m'].value:+.2f} m ({deltas['success'].n} pairs)"
    return line


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--navigator", default=study.NAVIGATOR)
    parser.add_argument("--variants", default="short", help="short | a comma-separated list")
    parser.add_argument("--latencies", type=_latencies_ms, default=[0.0, 250.0, 500.0, 1000.0], help="ms")
    parser.add_argument(
        "--own-latency",
        metavar="F",
        default=None,
        help="instead of the sweep: each variant at its own measured time per query times F, against dense",
    )
    parser.add_argument("--while-thinking", choices=WHILE_THINKING, default=WHILE_THINKING[0])
    parser.add_argument("--episodes", type=at_least(1), default=study.SHORT_EPISODES)
    parser.add_argument("--workers", type=at_least(1), default=2)
    parser.add_argument("--max-steps", type=at_least(1), default=None, help="the loop's step cap")
    parser.add_argument("--out", default="runs/latency_sweep", help="one run folder per latency in it")
    args = parser.parse_args(argv)
    if args.own_latency is not None:
        own = _own_latency(args)
        figures = {"navigator": args.navigator, "while_thinking": args.while_thinking}
        figures.update(episodes=args.episodes, own_latency=own)
        print(json.dumps(figures))
        return figures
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
