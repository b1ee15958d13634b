"""A latency sweep's figure: SR, unsafe rate and DG against the navigator's thinking time, one line per
variant with its 95% intervals (`sr_vs_latency.png`), from the run-level metrics of one run per latency;
and the comparison of variants each at its own latency (`--latency Fx`), paired against dense."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from navsim.engine import metrics  # noqa: E402

PLOT_SWEEP = "sr_vs_latency.png"
#: (metric, axis label, scale) of the sweep's panels
SWEEP_PANELS = (
    ("success", "success rate (%)", 100.0),
    ("unsafe", "unsafe rate (%)", 100.0),
    ("distance_to_goal_m", "distance to goal (m)", 1.0),
)


def sweep_points(summaries: dict[float, dict[str, dict]]) -> dict[str, list[tuple[float, dict]]]:
    """latency ms -> variant -> run-level metrics, as variant -> [(latency ms, metrics)] by latency."""
    points: dict[str, list[tuple[float, dict]]] = {}
    for latency_ms in sorted(summaries):
        for variant, aggregate in summaries[latency_ms].items():
            points.setdefault(variant, []).append((latency_ms, aggregate))
    return points


def plot_sweep(points: dict[str, list[tuple[float, dict]]], path: Path, while_thinking: str) -> Path:
    fig, axes = plt.subplots(1, len(SWEEP_PANELS), figsize=(4.2 * len(SWEEP_PANELS), 3.6))
    for ax, (metric, label, scale) in zip(axes, SWEEP_PANELS, strict=True):
        for variant, series in points.items():
            xs = [ms for ms, _ in series]
            est = [a[metric] for _, a in series]
            ys = [(e["value"] or 0.0) * scale for e in est]
            low = [max(0.0, y - (e["low"] or 0.0) * scale) for y, e in zip(ys, est, strict=True)]
            high = [max(0.0, (e["high"] or 0.0) * scale - y) for y, e in zip(ys, est, strict=True)]
            ax.errorbar(xs, ys, yerr=[low, high], marker="o", capsize=3, label=variant)
        ax.set_xlabel(f"thinking time per query (ms; robot: {while_thinking})")
        ax.set_ylabel(label)
    axes[0].legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def paired_against_baseline(
    per_episode: Mapping[str, Mapping[str, Mapping[str, float]]], baseline: str, seed: int = 0
) -> dict[str, dict[str, metrics.Estimate]]:
    """variant -> episode id -> metrics, as variant -> panel metric -> its value minus the baseline
    variant's, paired on the episodes both finished (each variant at its own thinking time against
    dense at its own)."""
    base = per_episode[baseline]
    out = {}
    for variant, episodes in per_episode.items():
        if variant == baseline:
            continue
        out[variant] = {
            metric: metrics.paired_difference(
                {e: float(m[metric]) for e, m in episodes.items()},
                {e: float(m[metric]) for e, m in base.items()},
                seed,
            )
            for metric, _, _ in SWEEP_PANELS
        }
    return out
