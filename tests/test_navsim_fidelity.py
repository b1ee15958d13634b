"""Fidelity metrics on hand-made inputs: query agreement, KL, DTW deviation and the cluster bootstrap."""

import math

import numpy as np
import pytest

from navsim.engine import fidelity, metrics

FWD_75 = fidelity.Answer("forward", 75, True)


def test_agreement_needs_kind_and_amount_and_two_invalid_answers_agree():
    assert fidelity.query_fidelity(FWD_75, FWD_75, 0.0)[fidelity.QUERY_AGREE]
    other_amount = fidelity.query_fidelity(fidelity.Answer("forward", 50, True), FWD_75, None)
    assert not other_amount[fidelity.QUERY_AGREE] and other_amount[fidelity.QUERY_KIND_AGREE]
    invalid = fidelity.Answer("stop", 0, False)
    against_action = fidelity.query_fidelity(invalid, FWD_75, None)
    assert not against_action[fidelity.QUERY_KIND_AGREE] and against_action[fidelity.QUERY_INVALID]
    assert fidelity.query_fidelity(invalid, fidelity.Answer("turn_left", 15, False), None)[
        fidelity.QUERY_AGREE
    ]


def test_kl_is_the_mean_over_tokens_of_the_hand_computed_divergence():
    p = np.log(np.array([[0.5, 0.5, 1.0], [0.9, 0.05, 0.05]]))
    q = np.log(np.array([[0.25, 0.75, 1.0], [1 / 3, 1 / 3, 1 / 3]]))
    p[0, 2] = q[0, 2] = -np.inf  # a token neither gives any probability
    first = 0.5 * math.log(0.5 / 0.25) + 0.5 * math.log(0.5 / 0.75)  # the zero-probability token adds 0
    second = 0.9 * math.log(0.9 * 3) + 2 * 0.05 * math.log(0.05 * 3)
    assert fidelity.kl_divergence_nats(p, q) == pytest.approx((first + second) / 2)
    assert fidelity.kl_divergence_nats(q, q) == 0.0
    with pytest.raises(ValueError, match="equal"):
        fidelity.kl_divergence_nats(p, q[:1])


def test_dtw_mean_distance_is_the_mean_gap_between_aligned_points():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert metrics.dtw_mean_distance_m(path, path + [0.0, 0.5]) == pytest.approx(0.5)
    # a path that lingers at its start: 4 pairs (0-0, 0-0, 1-1, 2-2) of cost 0, 0, 0, 0
    lingering = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    assert metrics.dtw_alignment(lingering, path) == (0.0, 4)
    # one point against three: every pair is aligned to it, mean |(0,0)-(x,0)| over x = 0, 1, 2
    assert metrics.dtw_mean_distance_m(path[:1], path) == pytest.approx(1.0)
    assert metrics.dtw_distance(path[:1], path) == pytest.approx(3.0)


def test_trajectory_deviation_of_dense_from_itself_is_zero():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    deviation = fidelity.trajectory_deviation(path, path)
    assert deviation == {fidelity.DEVIATION_M: 0.0, fidelity.NDTW_TO_DENSE: 1.0}


def test_cluster_ratio_weights_queries_and_resamples_whole_episodes():
    # episode A: 9 of 10 queries agree; B: 0 of 2; C: 3 of 4 -> 12 / 16 over queries, not the episode mean
    estimate = fidelity.cluster_ratio([9, 0, 3], [10, 2, 4], seed=0)
    assert estimate.value == pytest.approx(12 / 16) and estimate.n == 3
    assert 0.0 <= estimate.low < estimate.value < estimate.high <= 1.0
    # the interval is bounded by what resampling whole episodes can give: all of B (0) to all of A (0.9)
    assert estimate.low >= 0.0 and estimate.high <= 0.9
    assert fidelity.cluster_ratio([9, 0, 3], [10, 2, 4], seed=0) == estimate  # seeded
    alike = fidelity.cluster_ratio([2, 4], [2, 4], seed=1)
    assert (alike.value, alike.low, alike.high) == (1.0, 1.0, 1.0)
    assert math.isnan(fidelity.cluster_ratio([], [], seed=0).value)


def test_action_fidelity_counts_kl_only_where_the_navigator_has_logits():
    def q(agree, kl):
        return {"agree": agree, "kind_agree": True, "invalid": False, "kl_nats": kl}

    estimates = fidelity.action_fidelity([[q(True, 0.0), q(False, 0.4)], [q(True, None)]], seed=0)
    assert estimates[fidelity.QUERY_AGREE].value == pytest.approx(2 / 3)
    assert estimates[fidelity.QUERY_KL].value == pytest.approx(0.2) and estimates[fidelity.QUERY_KL].n == 1
