"""Low-rank corrections: exactness at full rank, Eckart-Young, EoRA vs GLUESTICK, budgets, int8 factors."""

import pytest
import torch

from vla_bridge.compress.calibration import FeatureStats
from vla_bridge.compress.correct import (
    LowRank,
    allocate_ranks,
    eora,
    gluestick,
    quantize_int8,
    weight_error_curve,
)
from vla_bridge.compress.modules import CompressedLinear
from vla_bridge.compress.prune import prune_wanda
from vla_bridge.compress.spec import TWO_FOUR


def _pruned_layer(d_out=48, d_in=32, tokens=200, seed=0):
    gen = torch.Generator().manual_seed(seed)
    linear = torch.nn.Linear(d_in, d_out).double()
    with torch.no_grad():
        linear.weight.copy_(torch.randn(d_out, d_in, generator=gen, dtype=torch.float64))
    mix = torch.randn(d_in, d_in, generator=gen, dtype=torch.float64) * 0.5 + torch.eye(
        d_in, dtype=torch.float64
    )
    x = torch.randn(tokens, d_in, generator=gen, dtype=torch.float64) @ mix
    stats = FeatureStats.empty(d_in, torch.device("cpu"), covariance=True)
    stats.add(x)
    pruned = prune_wanda(linear.weight.detach(), stats.sq_sum, TWO_FOUR)
    return linear, pruned, x, stats


def _corrected(linear, pruned, factors):
    module = CompressedLinear.from_linear(linear, pruned, TWO_FOUR)
    module.set_factors(factors, "native", torch.float64)
    return module


@pytest.mark.parametrize("solver", ["svd", "gram"])
def test_gluestick_at_full_rank_reproduces_the_dense_layer(solver):
    linear, pruned, x, _ = _pruned_layer()
    gap = linear.weight.detach() - pruned
    module = _corrected(linear, pruned, gluestick(gap, min(gap.shape), solver, torch.float64))
    assert torch.allclose(module(x), linear(x), atol=1e-9)


@pytest.mark.parametrize("solver", ["svd", "gram"])
def test_rank_r_weight_error_is_the_tail_of_the_spectrum(solver):
    linear, pruned, _, _ = _pruned_layer()
    gap = linear.weight.detach() - pruned
    singular = torch.linalg.svdvals(gap)
    for rank in (1, 5, 17):
        factors = gluestick(gap, rank, solver, torch.float64)
        error = torch.linalg.matrix_norm(gap - factors.a @ factors.b.T)
        tail = singular[rank:].square().sum().sqrt()
        assert error.item() == pytest.approx(tail.item(), rel=1e-9)
        assert factors.residual() == pytest.approx(tail.item(), rel=1e-6)  # spectrum kept in float32
        curve = weight_error_curve(gap, factors)
        assert curve[rank].item() == pytest.approx(tail.item(), rel=1e-6)
        assert curve[0].item() == pytest.approx(torch.linalg.matrix_norm(gap).item(), rel=1e-12)


def test_eora_output_error_at_most_gluestick_at_the_same_rank():
    for seed in range(3):
        linear, pruned, x, stats = _pruned_layer(seed=seed)
        gap = linear.weight.detach() - pruned
        for rank in (2, 8, 16):
            glue = gluestick(gap, rank, "svd", torch.float64)
            eo = eora(gap, stats.covariance(), rank, "svd", torch.float64)
            assert eo.rank == glue.rank == rank
            err_glue = torch.linalg.matrix_norm(x @ (gap - glue.a @ glue.b.T).T)
            err_eora = torch.linalg.matrix_norm(x @ (gap - eo.a @ eo.b.T).T)
            assert err_eora <= err_glue * (1 + 1e-9)
            # the whitened spectrum's tail is exactly EoRA's output error per token
            assert (err_eora.item() ** 2 / x.shape[0]) == pytest.approx(
                eo.residual() ** 2, rel=1e-5
            )  # float32 sums


def test_randomized_solver_reports_its_error_against_the_exact_spectrum():
    linear, pruned, _, _ = _pruned_layer(d_out=96, d_in=64)
    gap = (linear.weight.detach() - pruned).float()
    exact = gluestick(gap, 8, "svd", check_error=True)
    assert exact.solver_error.max_rel_singular_error < 1e-4
    assert exact.solver_error.residual_ratio == pytest.approx(1.0, abs=1e-4)
    approx = gluestick(gap, 8, "randomized", check_error=True)
    assert approx.solver_error.residual_ratio >= 1.0 - 1e-4
    assert approx.solver_error.max_rel_singular_error >= 0.0


def _candidate(spectrum):
    s = torch.tensor(spectrum)
    return LowRank(torch.zeros(4, len(spectrum)), torch.zeros(3, len(spectrum)), s, float(s.square().sum()))


def test_per_layer_ranks_respect_the_budget():
    cands = {"steep": _candidate([10.0, 5.0, 1.0, 0.1]), "flat": _candidate([3.0, 3.0, 3.0, 3.0])}
    costs = {"steep": 7.0, "flat": 3.0}
    for budget in (0.0, 6.0, 13.0, 20.0, 100.0):
        ranks = allocate_ranks(cands, costs, budget)
        assert sum(ranks[n] * costs[n] for n in ranks) <= budget
        assert all(0 <= ranks[n] <= cands[n].rank for n in ranks)
    # relative gains: steep's first rank is 79% of its energy, flat's each 25%
    assert allocate_ranks(cands, costs, 7.0) == {"steep": 1, "flat": 0}
    assert allocate_ranks(cands, costs, 100.0) == {"steep": 4, "flat": 4}


def test_aligned_ranks_are_priced_as_stored_padded_columns():
    cands = {"steep": _candidate([10.0, 5.0, 1.0]), "flat": _candidate([3.0, 3.0, 3.0, 3.0, 3.0])}
    costs = {"steep": 7.0, "flat": 3.0}
    for budget in (0.0, 6.0, 13.0, 20.0, 40.0, 100.0):
        ranks = allocate_ranks(cands, costs, budget, align=2)
        assert sum((ranks[n] + ranks[n] % 2) * costs[n] for n in ranks) <= budget
    assert allocate_ranks(cands, costs, 13.0, align=2) == {"steep": 0, "flat": 4}  # steep's step costs 14
    assert allocate_ranks(cands, costs, 14.0, align=2) == {"steep": 2, "flat": 0}
    assert allocate_ranks(cands, costs, 100.0, align=2) == {"steep": 3, "flat": 5}


def test_int8_factors_stay_close():
    linear, pruned, x, _ = _pruned_layer()
    gap = (linear.weight.detach() - pruned).float()
    factors = gluestick(gap, 8)
    q, scale = quantize_int8(factors.a)
    assert q.dtype == torch.int8 and scale.shape == (8,)
    assert torch.allclose(q.float() * scale, factors.a, atol=scale.max().item())
    module = CompressedLinear.from_linear(linear.float(), pruned.float(), TWO_FOUR)
    module.set_factors(factors, "int8")
    reference = CompressedLinear.from_linear(linear.float(), pruned.float(), TWO_FOUR)
    reference.set_factors(factors, "fp32")
    out, ref = module(x.float()), reference(x.float())
    assert (torch.linalg.matrix_norm(out - ref) / torch.linalg.matrix_norm(ref)).item() < 0.02
