"""Pruning: masks have the requested pattern, Wanda scores follow the formula, SparseGPT compensates."""

import pytest
import torch

from vla_bridge.compress.calibration import FeatureStats
from vla_bridge.compress.prune import (
    check_nm,
    keep_mask,
    prune_magnitude,
    prune_sparsegpt,
    prune_wanda,
    wanda_scores,
)
from vla_bridge.compress.spec import SparsityPattern

PATTERNS = [
    SparsityPattern(n=2, m=4),
    SparsityPattern(n=4, m=8),
    SparsityPattern(n=1, m=4),
    SparsityPattern(ratio=0.5),
]


def _layer(d_out=24, d_in=64, tokens=256, seed=0):
    gen = torch.Generator().manual_seed(seed)
    weight = torch.randn(d_out, d_in, generator=gen)
    # correlated inputs with uneven feature scales, as real activations have
    mix = torch.randn(d_in, d_in, generator=gen) * 0.3 + torch.eye(d_in)
    x = (torch.randn(tokens, d_in, generator=gen) @ mix) * torch.linspace(0.2, 3.0, d_in)
    stats = FeatureStats.empty(d_in, torch.device("cpu"), covariance=True)
    stats.add(x)
    return weight, x, stats


def _kept_fraction(w):
    return (w != 0).float().mean().item()


@pytest.mark.parametrize("pattern", PATTERNS, ids=lambda p: p.to_spec())
def test_every_pruner_gives_the_pattern(pattern):
    weight, _, stats = _layer()
    for pruned in (
        prune_magnitude(weight, pattern),
        prune_wanda(weight, stats.sq_sum, pattern),
        prune_sparsegpt(weight, stats.xtx, pattern),
    ):
        if pattern.is_nm:
            assert check_nm(pruned, pattern.n, pattern.m)
            assert _kept_fraction(pruned) == pytest.approx(pattern.density)
        else:
            assert _kept_fraction(pruned) == pytest.approx(pattern.density, abs=0.02)


def test_check_nm_rejects_a_full_group():
    w = torch.ones(2, 8)
    assert not check_nm(w, 2, 4)
    w[:, [0, 1, 4, 5]] = 0
    assert check_nm(w, 2, 4)
    with pytest.raises(ValueError, match="multiple of the group size"):
        check_nm(torch.ones(2, 6), 2, 4)


def test_magnitude_keeps_the_largest_of_each_group():
    w = torch.tensor([[0.1, -0.9, 0.5, 0.2, 3.0, -2.0, 1.0, 0.0]])
    expected = torch.tensor([[0.0, -0.9, 0.5, 0.0, 3.0, -2.0, 0.0, 0.0]])
    assert torch.equal(prune_magnitude(w, SparsityPattern(n=2, m=4)), expected)


def test_wanda_score_matches_its_formula():
    w = torch.tensor([[1.0, -2.0, 0.5, 4.0], [-3.0, 0.1, 2.0, 1.0]])
    x = torch.tensor([[1.0, 0.0, 2.0, 0.5], [1.0, 1.0, 2.0, 0.5], [-1.0, 0.0, 0.0, 0.5]])
    stats = FeatureStats.empty(4, torch.device("cpu"), covariance=False)
    stats.add(x)
    norms = torch.tensor([3.0**0.5, 1.0, 8.0**0.5, 0.75**0.5])  # ||X_j||_2 by hand
    assert torch.allclose(wanda_scores(w, stats.sq_sum), w.abs() * norms)
    # row 0 scores: 1.73, 2.0, 1.41, 3.46 -> keep columns 1 and 3 (magnitude alone would keep 1 and 3 too);
    # row 1 scores: 5.20, 0.1, 5.66, 0.87 -> keep columns 0 and 2
    mask = keep_mask(wanda_scores(w, stats.sq_sum), SparsityPattern(n=2, m=4))
    assert mask.tolist() == [[False, True, False, True], [True, False, True, False]]
    # activations change the choice: feature 3 is weak, so the small weight of column 2 wins in row 0
    x_weak = x * torch.tensor([1.0, 1.0, 10.0, 0.01])
    stats2 = FeatureStats.empty(4, torch.device("cpu"), covariance=False)
    stats2.add(x_weak)
    assert prune_wanda(w, stats2.sq_sum, SparsityPattern(n=2, m=4))[0].tolist() == [0.0, -2.0, 0.5, 0.0]


def test_sparsegpt_output_error_below_wanda():
    for seed in range(3):
        weight, x, stats = _layer(seed=seed)
        dense_out = x @ weight.T
        for pattern in (SparsityPattern(n=2, m=4), SparsityPattern(ratio=0.5)):
            err_wanda = torch.linalg.matrix_norm(x @ prune_wanda(weight, stats.sq_sum, pattern).T - dense_out)
            err_sgpt = torch.linalg.matrix_norm(x @ prune_sparsegpt(weight, stats.xtx, pattern).T - dense_out)
            assert err_sgpt < err_wanda
