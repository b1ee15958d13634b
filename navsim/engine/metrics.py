"""Navigation metrics as pure functions, one metric per function (habitat-lab's measures are the model;
definitions from Anderson et al. 2018, arXiv:1807.06757, and Ilharco et al. 2019,
arXiv:1907.05446), and run-level aggregation with 95% intervals.

Per-episode metrics take plain arrays and numbers so they can be checked against hand-computed examples;
the geodesic distance comes from `scenes` through the `GeodesicOracle` protocol.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from statistics import NormalDist

import numpy as np

from scenes.episode import DEFAULT_GOAL_RADIUS_M
from vla_bridge.observation import GeodesicOracle

#: VLN-CE's success distance and nDTW threshold (d_th), metres: the episodes' default goal radius
SUCCESS_DISTANCE_M = DEFAULT_GOAL_RADIUS_M
NDTW_THRESHOLD_M = SUCCESS_DISTANCE_M
#: nDTW compares paths point by point, so both must be sampled alike: VLN-CE uses the agent's positions
#: after each 0.25 m step against the ground-truth follower's positions at the same step; we resample the
#: robot's path and the (sparse) reference path by arc length at this spacing
NDTW_SPACING_M = 0.25
CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 2000


@dataclass(frozen=True)
class EpisodeMetrics:
    """The per-episode metrics, each name defined here once (stored as a dict in `episodes.jsonl`, in
    this order). Booleans are aggregated as rates (Wilson interval), the rest as means (bootstrap)."""

    success: bool  # SR
    oracle_success: bool  # OS
    spl: float
    ndtw: float
    sdtw: float
    path_length_m: float  # TL
    distance_to_goal_m: float  # NE
    collisions: int
    collided: bool
    contact_time_s: float
    max_contact_force_n: float
    fell: bool
    unsafe: bool  # collided or fell
    invalid_actions: int
    actions: int
    instruction_tokens_dropped: int  # over the episode's queries: what the navigator cut to fit its context
    steps: int
    sim_time_s: float
    wall_time_s: float
    navigator_latency_mean_s: float
    navigator_latency_p95_s: float
    peak_rss_mb: float
    peak_gpu_mb: float | None


METRIC_NAMES = tuple(f.name for f in fields(EpisodeMetrics))
#: per-episode metrics aggregated as rates (Wilson interval) — booleans
RATE_METRICS = tuple(f.name for f in fields(EpisodeMetrics) if f.type == "bool")
#: per-episode metrics aggregated as means (bootstrap interval)
MEAN_METRICS = tuple(name for name in METRIC_NAMES if name not in RATE_METRICS)
#: measured, not simulated: they differ between runs of the same configuration
TIMING_METRICS = (
    "wall_time_s",
    "navigator_latency_mean_s",
    "navigator_latency_p95_s",
    "peak_rss_mb",
    "peak_gpu_mb",
)
#: a run with a latency: percentiles of the thinking time applied to its queries (per episode, per variant)
LATENCY_PERCENTILES = {"latency_applied_p50_s": 50.0, "latency_applied_p90_s": 90.0}


# ---- per episode ---------------------------------------------------------------------------------


def path_length_m(positions: np.ndarray) -> float:
    """TL (the paper's PL): the sum of Euclidean steps along the path, (T, 2) or (T, 3)."""
    p = np.asarray(positions, dtype=np.float64)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def distance_to_goal_m(xy: np.ndarray, geodesic: GeodesicOracle) -> float:
    """NE (the paper's DG): geodesic distance from a planar position to the episode's goal."""
    return float(geodesic.distance_m(np.asarray(xy, dtype=np.float64)[:2]))


def success(stopped: bool, final_distance_m: float, radius_m: float = SUCCESS_DISTANCE_M) -> bool:
    """SR: the navigator called stop within the goal radius (a timeout or a fall is never a success)."""
    return bool(stopped and final_distance_m < radius_m)


def oracle_success(distances_m: Sequence[float], radius_m: float = SUCCESS_DISTANCE_M) -> bool:
    """OS: the robot came within the goal radius at some point, stop or not."""
    d = np.asarray(distances_m, dtype=np.float64)
    return bool(d.size and float(d.min()) < radius_m)


def spl(succeeded: bool, geodesic_start_m: float, path_length: float) -> float:
    """Success weighted by (normalised inverse) path length: SR * d_0 / max(d_0, TL)."""
    if not succeeded:
        return 0.0
    denominator = max(geodesic_start_m, path_length)
    return 1.0 if denominator <= 0.0 else float(geodesic_start_m / denominator)


def latency_percentiles(applied_s: Sequence[float]) -> dict[str, float]:
    """p50 and p90 of the thinking times applied to queries, seconds (NaN without a query)."""
    v = np.asarray(applied_s, dtype=np.float64)
    return {
        name: float(np.percentile(v, q)) if v.size else math.nan for name, q in LATENCY_PERCENTILES.items()
    }


def resample_path(points: np.ndarray, spacing_m: float = NDTW_SPACING_M) -> np.ndarray:
    """Points every `spacing_m` of arc length along the polyline, start and end included; standing still
    (repeated points) adds nothing."""
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 2:
        return p.copy()
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if arc[-1] == 0.0:
        return p[:1].copy()
    at = np.append(np.arange(0.0, arc[-1], spacing_m), arc[-1])
    return np.stack([np.interp(at, arc, p[:, k]) for k in range(p.shape[1])], axis=1)


def dtw_alignment(path: np.ndarray, reference: np.ndarray) -> tuple[float, int]:
    """Exact dynamic time warping with Euclidean point costs (VLN-CE uses fastdtw, an approximation): the
    optimal alignment's total cost and its number of aligned point pairs."""
    p = np.asarray(path, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    if len(p) == 0 or len(r) == 0:
        raise ValueError("dtw needs two non-empty paths")
    cost = np.linalg.norm(p[:, None, :] - r[None, :, :], axis=2)
    acc = np.full((len(p) + 1, len(r) + 1), np.inf)
    acc[0, 0] = 0.0
    pairs = np.zeros((len(p) + 1, len(r) + 1), dtype=np.int64)  # pairs on the best path to each cell
    # row by row: the within-row recurrence is sequential, the dependency on the previous row vectorised
    for i in range(1, len(p) + 1):
        diagonal_first = acc[i - 1, :-1] <= acc[i - 1, 1:]
        above = np.where(diagonal_first, acc[i - 1, :-1], acc[i - 1, 1:])
        above_pairs = np.where(diagonal_first, pairs[i - 1, :-1], pairs[i - 1, 1:])
        row, row_pairs, c = acc[i], pairs[i], cost[i - 1]
        for j in range(1, len(r) + 1):
            if above[j - 1] <= row[j - 1]:
                row[j], row_pairs[j] = c[j - 1] + above[j - 1], above_pairs[j - 1] + 1
            else:
                row[j], row_pairs[j] = c[j - 1] + row[j - 1], row_pairs[j - 1] + 1
    return float(acc[-1, -1]), int(pairs[-1, -1])


def dtw_distance(path: np.ndarray, reference: np.ndarray) -> float:
    """DTW(P, R): the optimal alignment's total Euclidean cost, metres."""
    return dtw_alignment(path, reference)[0]


def dtw_mean_distance_m(path: np.ndarray, reference: np.ndarray) -> float:
    """Mean distance between the points DTW aligns: how far one walked path lies from another, metres."""
    total, pairs = dtw_alignment(path, reference)
    return total / pairs


def ndtw(path: np.ndarray, reference: np.ndarray, threshold_m: float = NDTW_THRESHOLD_M) -> float:
    """Normalised DTW: exp(-DTW(P, R) / (|R| * d_th))."""
    return float(math.exp(-dtw_distance(path, reference) / (len(reference) * threshold_m)))


def sdtw(succeeded: bool, ndtw_value: float) -> float:
    """Success weighted by nDTW."""
    return float(ndtw_value) if succeeded else 0.0


# ---- run level -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Estimate:
    """A run-level value with its 95% interval."""

    value: float
    low: float
    high: float
    n: int

    def as_dict(self) -> dict:
        return {"value": self.value, "low": self.low, "high": self.high, "n": self.n}


#: the normal quantile of a two-sided 95% interval
_Z = NormalDist().inv_cdf(0.5 + 0.5 * CONFIDENCE)


def wilson_interval(successes: int, n: int) -> tuple[float, float]:
    """Wilson score interval for a binomial rate (well behaved at 0% and 100%, unlike the normal one), in
    Newcombe's (1998) form as scipy.stats.binomtest's proportion_ci computes it, written out here: the
    import of scipy.stats costs every process that summarises a run a second of CPU."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 2 * (n + _Z**2)
    center = (2 * n * p + _Z**2) / denom
    delta = _Z / denom * math.sqrt(4 * n * p * (1 - p) + _Z**2)
    low = 0.0 if successes == 0 else center - delta
    high = 1.0 if successes == n else center + delta
    return (low, high)


def bootstrap_interval(
    values: Sequence[float], seed: int, resamples: int = BOOTSTRAP_RESAMPLES
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean, seeded so a report is reproducible: the resamples and
    quantiles of scipy.stats.bootstrap(method="percentile") with the same generator (its result, without
    its import). It resamples by position: callers pass the values in a fixed order (episode id), never in
    the order episodes ended."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return (math.nan, math.nan)
    if np.all(v == v[0]):  # one value or all alike: no spread to resample
        return (float(v[0]), float(v[0]))
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, (resamples, v.size))].mean(axis=-1)
    alpha = (1 - CONFIDENCE) / 2
    low, high = np.quantile(means, [alpha, 1 - alpha])
    return (float(low), float(high))


def rate(values: Sequence[bool]) -> Estimate:
    k, n = int(sum(bool(v) for v in values)), len(values)
    low, high = wilson_interval(k, n)
    return Estimate(k / n if n else math.nan, low, high, n)


def mean(values: Sequence[float], seed: int) -> Estimate:
    v = [float(x) for x in values if x is not None and not math.isnan(float(x))]
    low, high = bootstrap_interval(v, seed)
    return Estimate(float(np.mean(v)) if v else math.nan, low, high, len(v))


def aggregate(metrics: Sequence[Mapping[str, float]], errors: int, seed: int) -> dict:
    """Run-level metrics of one variant from its finished episodes' metric dicts; errors counted apart."""
    out: dict = {"episodes": len(metrics), "errors": errors}
    for name in RATE_METRICS:
        out[name] = rate([m[name] for m in metrics if name in m]).as_dict()
    for name in MEAN_METRICS:
        out[name] = mean([m[name] for m in metrics if m.get(name) is not None], seed).as_dict()
    return out


def paired_difference(treatment: Mapping[str, float], baseline: Mapping[str, float], seed: int) -> Estimate:
    """Mean of treatment - baseline over the episodes both have (keyed by episode id), with a paired
    bootstrap interval: differences on the same episodes remove the between-episode variance."""
    shared = sorted(set(treatment) & set(baseline))
    diffs = [float(treatment[k]) - float(baseline[k]) for k in shared]
    low, high = bootstrap_interval(diffs, seed)
    return Estimate(float(np.mean(diffs)) if diffs else math.nan, low, high, len(diffs))
