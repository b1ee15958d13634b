"""The locomotion gap of a report over walking and kinematic runs (`--embodiment`): per variant, SR,
unsafe rate and DG of the walking robot minus those of the kinematic one, paired on the episodes both
finished, so a reader sees how much of a variant's loss is the legs rather than the model."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

from navsim.engine import metrics
from navsim.engine.embodiment import KINEMATIC, WALKING

#: (column, metric, scale) of the gap table
GAP_COLUMNS = (
    ("ΔSR walking−kinematic", "success", 100.0),
    ("Δunsafe walking−kinematic", "unsafe", 100.0),
    ("ΔDG m walking−kinematic", "distance_to_goal_m", 1.0),
)


class EmbodiedRow(Protocol):
    """What the gap needs of a report row (navsim.report.tables.Row has it)."""

    navigator: str
    variant: str
    embodiment: str
    per_episode: dict[str, dict[str, float]]


@dataclass(frozen=True)
class Gap:
    navigator: str
    variant: str
    estimates: dict[str, metrics.Estimate]  # metric -> walking minus kinematic, paired


def gaps(rows: Sequence[EmbodiedRow], seed: int = 0) -> list[Gap]:
    """One gap per (navigator, variant) that has both a walking and a kinematic row, in the rows' order."""
    kinematic = {(r.navigator, r.variant): r for r in rows if r.embodiment == KINEMATIC}
    out = []
    for walking in (r for r in rows if r.embodiment == WALKING):
        other = kinematic.get((walking.navigator, walking.variant))
        if other is None:
            continue
        estimates = {
            metric: metrics.paired_difference(_values(walking, metric), _values(other, metric), seed)
            for _, metric, _ in GAP_COLUMNS
        }
        out.append(Gap(walking.navigator, walking.variant, estimates))
    return out


def _values(row: EmbodiedRow, metric: str) -> dict[str, float]:
    return {e: float(m[metric]) for e, m in row.per_episode.items()}


def gap_values(gap: Gap) -> dict:
    """A gap as a CSV row: each metric's paired difference, interval and number of pairs."""
    value: dict = {"navigator": gap.navigator, "variant": gap.variant}
    for metric, e in gap.estimates.items():
        name = f"gap_{metric}"
        value.update({name: e.value, f"{name}_low": e.low, f"{name}_high": e.high, f"{name}_pairs": e.n})
    return value
