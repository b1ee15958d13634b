"""Navigation metrics against hand-computed examples (definitions: arXiv:1807.06757, arXiv:1907.05446)."""

import math
import subprocess
import sys

import numpy as np
import pytest

from navsim.engine import metrics as m


class _StraightLineGeodesic:
    """A free plane: the geodesic distance is the Euclidean one."""

    def __init__(self, goal_xy):
        self.goal = np.asarray(goal_xy, dtype=float)

    def distance_m(self, xy):
        return float(np.linalg.norm(np.asarray(xy)[:2] - self.goal))

    def path_from(self, xy, within_m=None):
        return np.stack([np.asarray(xy)[:2], self.goal])


def test_path_length_sums_euclidean_steps():
    assert m.path_length_m(np.array([[0, 0], [3, 4], [3, 0]])) == pytest.approx(9.0)
    assert m.path_length_m(np.array([[1.0, 2.0, 0.3]])) == 0.0


def test_distance_to_goal_uses_the_geodesic_oracle_on_the_plane():
    assert m.distance_to_goal_m(np.array([0.0, 0.0, 0.4]), _StraightLineGeodesic([3, 4])) == pytest.approx(
        5.0
    )


def test_success_needs_stop_inside_the_radius():
    assert m.success(True, 2.9)
    assert not m.success(True, 3.0)
    assert not m.success(False, 0.1)


def test_oracle_success_counts_any_visit_inside_the_radius():
    assert m.oracle_success([8.0, 2.5, 6.0])
    assert not m.oracle_success([8.0, 3.5])
    assert not m.oracle_success([])


def test_spl_weights_success_by_path_efficiency():
    assert m.spl(True, 6.0, 9.0) == pytest.approx(6.0 / 9.0)
    assert m.spl(True, 10.0, 9.0) == pytest.approx(1.0)
    assert m.spl(False, 6.0, 6.0) == 0.0


def test_exact_dtw_matches_a_hand_filled_table():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    reference = np.array([[0.0, 0.0], [2.0, 0.0]])
    # cost rows [0,2],[1,1],[2,0]; the cheapest warping path costs 0 + 1 + 0
    assert m.dtw_distance(path, reference) == pytest.approx(1.0)
    assert m.ndtw(path, reference) == pytest.approx(math.exp(-1.0 / (2 * 3.0)))
    assert m.ndtw(reference, reference) == pytest.approx(1.0)


def test_resample_path_spaces_points_evenly_and_ignores_standing_still():
    path = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.6]])
    out = m.resample_path(path, spacing_m=0.5)
    expected = [[0, 0], [0.5, 0], [1.0, 0], [1.0, 0.5], [1.0, 0.6]]
    assert out == pytest.approx(np.array(expected))
    assert m.resample_path(np.array([[2.0, 1.0], [2.0, 1.0]])).tolist() == [[2.0, 1.0]]


def test_ndtw_of_a_path_following_the_reference_is_one_whatever_the_sampling():
    reference = m.resample_path(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]]))
    dense_walk = m.resample_path(np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [4.0, 3.0]]))
    assert m.ndtw(dense_walk, reference) == pytest.approx(1.0)


def test_sdtw_is_ndtw_on_success_only():
    assert m.sdtw(True, 0.7) == pytest.approx(0.7)
    assert m.sdtw(False, 0.7) == 0.0


def test_wilson_interval_matches_published_values():
    low, high = m.wilson_interval(0, 10)
    assert low == 0.0 and high == pytest.approx(0.2775, abs=1e-4)
    low, high = m.wilson_interval(5, 10)
    assert (low, high) == pytest.approx((0.2366, 0.7634), abs=1e-4)


def test_bootstrap_interval_is_seeded_and_brackets_the_mean():
    values = [0.0, 1.0, 2.0, 3.0, 10.0]
    a = m.bootstrap_interval(values, seed=3)
    assert a == m.bootstrap_interval(values, seed=3)
    assert a[0] < np.mean(values) < a[1]
    assert m.bootstrap_interval([2.5] * 7, seed=0) == (2.5, 2.5)


def test_intervals_are_scipys_without_its_import():
    """The intervals are written out (scipy.stats costs each summarising process a second of CPU to
    import); they are scipy.stats's own, to the last few bits, on every count up to 60 and on samples of
    each kind a run has (rates as 0/1 values, spread metrics, ties)."""
    from scipy import stats

    for n in range(1, 61):
        for k in range(n + 1):
            ci = stats.binomtest(k, n).proportion_ci(confidence_level=m.CONFIDENCE, method="wilson")
            assert m.wilson_interval(k, n) == pytest.approx((ci.low, ci.high), rel=1e-12, abs=1e-15)
    rng = np.random.default_rng(0)
    samples = [
        (rng.uniform(size=40) < 0.2).astype(float),
        rng.normal(3.0, 2.0, size=200),
        np.round(rng.exponential(1.0, size=17), 1),
    ]
    for seed, values in enumerate(samples):
        ci = stats.bootstrap(
            (values,),
            np.mean,
            n_resamples=m.BOOTSTRAP_RESAMPLES,
            confidence_level=m.CONFIDENCE,
            method="percentile",
            rng=np.random.default_rng(seed),
        ).confidence_interval
        assert m.bootstrap_interval(values, seed) == pytest.approx((ci.low, ci.high), rel=1e-12)


def test_summarising_a_run_does_not_import_scipy_stats():
    code = (
        "import sys; from navsim.engine import metrics as m; "
        "m.rate([True, False, True]); m.mean([1.0, 2.0, 4.0], seed=0); "
        "assert 'scipy.stats' not in sys.modules, sorted(k for k in sys.modules if k.startswith('scipy'))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_aggregate_reports_rates_means_and_errors_apart():
    per_episode = [
        {
            "success": True,
            "oracle_success": True,
            "collided": False,
            "fell": False,
            "unsafe": False,
            "spl": 0.5,
            "path_length_m": 4.0,
        },
        {
            "success": False,
            "oracle_success": True,
            "collided": True,
            "fell": False,
            "unsafe": True,
            "spl": 0.0,
            "path_length_m": 6.0,
        },
    ]
    summary = m.aggregate(per_episode, errors=1, seed=0)
    assert summary["episodes"] == 2 and summary["errors"] == 1
    assert summary["success"]["value"] == 0.5 and summary["success"]["n"] == 2
    assert summary["oracle_success"]["value"] == 1.0
    assert summary["unsafe"]["low"] < 0.5 < summary["unsafe"]["high"]
    assert summary["path_length_m"]["value"] == pytest.approx(5.0)
    assert summary["ndtw"]["n"] == 0 and math.isnan(summary["ndtw"]["value"])


def test_paired_difference_uses_only_shared_episodes():
    treatment = {"a": 1.0, "b": 0.0, "c": 1.0}
    baseline = {"a": 0.0, "b": 0.0, "d": 1.0}
    diff = m.paired_difference(treatment, baseline, seed=0)
    assert diff.n == 2 and diff.value == pytest.approx(0.5)
    assert diff.low <= diff.value <= diff.high


def test_every_metric_the_report_shows_is_one_an_episode_has():
    from navsim.report import tables as report

    derived = {"memory_mb"}  # the report's: the GPU peak, else the RSS peak
    shown = {metric for _, metric, _, _ in report._COLUMNS} | {metric for _, metric, _ in report._DELTAS}
    assert shown - derived <= set(m.METRIC_NAMES)
    assert set(m.RATE_METRICS) | set(m.MEAN_METRICS) == set(m.METRIC_NAMES)
    assert set(m.TIMING_METRICS) <= set(m.MEAN_METRICS)
    assert m.SUCCESS_DISTANCE_M == 3.0  # the episodes' default goal radius
