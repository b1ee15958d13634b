"""Fidelity to the dense model as pure functions: how closely a compressed variant does what dense does.

Action fidelity is measured teacher-forced, on dense's own roll-out: each of dense's queries is put to the
variant, which answers it (exact agreement: the same parsed action; kind agreement: the same kind of move)
and scores dense's answer tokens (the KL divergence of its next-token distributions from dense's, mean
over the answer's tokens, nats). Trajectory fidelity is closed loop: how far the path the variant walked
lies from dense's on the same episode (mean distance between DTW-aligned points, as GLUESTICK's
Spot figure measures it, and nDTW against dense's path).

Queries of one episode are not independent, so a variant's rates and means over queries get cluster
bootstrap intervals: episodes are resampled, each with all its queries.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from navsim.engine import metrics

#: per-query fields of a replay record, each a bool, or a float (KL) where the navigator exposes logits
QUERY_AGREE = "agree"
QUERY_KIND_AGREE = "kind_agree"
QUERY_INVALID = "invalid"
QUERY_KL = "kl_nats"
#: per-variant action fidelity (cluster-bootstrap intervals over episodes), in the report's order
ACTION_METRICS = (QUERY_AGREE, QUERY_KIND_AGREE, QUERY_KL, QUERY_INVALID)
#: per-episode trajectory fidelity against dense's walked path
DEVIATION_M = "dtw_deviation_m"
NDTW_TO_DENSE = "ndtw_to_dense"


@dataclass(frozen=True)
class Answer:
    """What a navigator answered to one query, as compared: the parsed action (or that it did not parse)."""

    kind: str
    amount: int
    parsed: bool


def query_fidelity(variant: Answer, dense: Answer, kl_nats: float | None) -> dict:
    """One query's record: two unparsed answers agree with each other (both invalid), never with an action."""
    same_kind = variant.parsed == dense.parsed and (not variant.parsed or variant.kind == dense.kind)
    return {
        QUERY_AGREE: same_kind and (not variant.parsed or variant.amount == dense.amount),
        QUERY_KIND_AGREE: same_kind,
        QUERY_INVALID: not variant.parsed,
        QUERY_KL: kl_nats,
    }


def kl_divergence_nats(dense_logprobs: np.ndarray, variant_logprobs: np.ndarray) -> float:
    """Mean over answer tokens of KL(p_dense || p_variant), from (tokens, vocabulary) log-probabilities."""
    p = np.asarray(dense_logprobs, dtype=np.float64)
    q = np.asarray(variant_logprobs, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or not len(p):
        raise ValueError(f"KL needs two equal (tokens, vocabulary) arrays, got {p.shape} and {q.shape}")
    support = p > -np.inf  # tokens dense gives no probability add nothing, whatever the variant gives them
    gap = np.subtract(p, q, out=np.zeros_like(p), where=support)
    per_token = (np.exp(p) * gap).sum(axis=1)
    return float(per_token.mean())


def cluster_ratio(
    sums: Sequence[float], counts: Sequence[int], seed: int, resamples: int = metrics.BOOTSTRAP_RESAMPLES
) -> metrics.Estimate:
    """sum(sums) / sum(counts) (a rate or mean over queries) with a percentile bootstrap interval that
    resamples clusters (episodes), given in a fixed order; n is the number of clusters with a count."""
    s = np.asarray(sums, dtype=np.float64)
    c = np.asarray(counts, dtype=np.float64)
    keep = c > 0
    s, c = s[keep], c[keep]
    if not c.size:
        return metrics.Estimate(math.nan, math.nan, math.nan, 0)
    value = float(s.sum() / c.sum())
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, c.size, size=(resamples, c.size))
    ratios = s[picks].sum(axis=1) / c[picks].sum(axis=1)
    alpha = (1.0 - metrics.CONFIDENCE) / 2.0
    low, high = np.quantile(ratios, [alpha, 1.0 - alpha])
    return metrics.Estimate(value, float(min(low, value)), float(max(high, value)), int(c.size))


def action_fidelity(per_episode: Sequence[Sequence[dict]], seed: int) -> dict[str, metrics.Estimate]:
    """Per metric of ACTION_METRICS, its estimate over a variant's queries; `per_episode` holds each
    episode's query records in a fixed (episode id) order. KL counts only queries that have one."""
    out = {}
    for name in ACTION_METRICS:
        values = [[float(q[name]) for q in queries if q.get(name) is not None] for queries in per_episode]
        out[name] = cluster_ratio([sum(v) for v in values], [len(v) for v in values], seed)
    return out


def trajectory_deviation(path_xy: np.ndarray, dense_xy: np.ndarray) -> dict[str, float]:
    """DEVIATION_M and NDTW_TO_DENSE of a walked path against dense's, both resampled by arc length as
    nDTW's paths are."""
    path = metrics.resample_path(np.asarray(path_xy, dtype=np.float64))
    dense = metrics.resample_path(np.asarray(dense_xy, dtype=np.float64))
    return {DEVIATION_M: metrics.dtw_mean_distance_m(path, dense), NDTW_TO_DENSE: metrics.ndtw(path, dense)}
