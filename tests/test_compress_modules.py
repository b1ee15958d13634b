"""CompressedLinear paths: shared B, cuSPARSELt vs masked dense, and the memory accounting."""

import pytest
import torch
from torch import nn

from vla_bridge.compress import (
    CompressedLinear,
    compress_,
    memory_report,
    share_low_rank_inputs,
    tune_sparse_kernels,
)
from vla_bridge.compress.correct import LowRank
from vla_bridge.compress.memory import two_four_bytes
from vla_bridge.compress.modules import ALG_CANDIDATES, FACTOR_ALIGN, sparse_kernel_available


class Attention(nn.Module):
    def __init__(self, d=64):
        super().__init__()
        self.q_proj, self.k_proj, self.v_proj = nn.Linear(d, d, bias=False), nn.Linear(d, d), nn.Linear(d, d)
        self.o_proj = nn.Linear(d, d, bias=False)

    def forward(self, x):
        return self.o_proj(self.q_proj(x) * self.k_proj(x) + self.v_proj(x))


def _data(device="cpu", dtype=torch.float32):
    gen = torch.Generator().manual_seed(3)
    return [torch.randn(2, 5, 64, generator=gen).to(device, dtype) for _ in range(2)]


@pytest.mark.parametrize("variant", ["wanda-2:4+gluestick-8", "wanda-2:4+eora-budget-8:int8"])
def test_shared_b_gives_the_same_outputs(variant):
    torch.manual_seed(0)
    model = Attention()
    compress_(model, variant, calibration=_data())
    x = _data()[0]
    with torch.no_grad():
        before = model(x)
        bytes_before = memory_report(model).correction_bytes
        assert share_low_rank_inputs(model) == 1
        after = model(x)
    assert model.q_proj.b is None and model.q_proj.shared is model.k_proj.shared
    assert torch.allclose(before, after, atol=1e-6)
    assert memory_report(model).correction_bytes == bytes_before


def test_shared_b_is_one_matmul_and_holds_nothing_after_its_members_read_it():
    torch.manual_seed(0)
    model = Attention()
    compress_(model, "magnitude-2:4+gluestick-8")
    share_low_rank_inputs(model)
    shared = model.q_proj.shared
    calls = []
    original = shared.project

    def counting(x2):
        calls.append(shared._t is None)  # True when the product is computed, not read from the cache
        return original(x2)

    shared.project = counting
    with torch.no_grad():
        model(_data()[0])
    assert calls == [True, False, False]  # q computes, k and v read
    assert shared._x is None and shared._t is None  # the activations are not kept past the layer


@pytest.mark.parametrize("factor_dtype", ["native", "int8"])
def test_factors_are_stored_aligned_and_behave_as_their_rank(factor_dtype):
    """Rank 5 is held as 8 columns (FACTOR_ALIGN), the extra ones zero; rank, outputs and the shared B's
    slices are those of rank 5, and `factors()` gives back the unpadded A, B (and scales)."""
    torch.manual_seed(0)
    layer = CompressedLinear.from_linear(nn.Linear(16, 12), None, None)
    a, b = torch.randn(12, 5), torch.randn(16, 5)
    layer.set_factors(LowRank(a, b, torch.empty(0), 0.0), factor_dtype)
    assert (layer.rank, layer.stored_rank) == (5, FACTOR_ALIGN)
    assert not layer.a[:, 5:].any() and not layer.b[:, 5:].any()
    a5, b5, scale = layer.factors()
    assert a5.shape == (12, 5) and b5.shape == (16, 5) and (scale is None) == (factor_dtype == "native")
    x = torch.randn(3, 16)
    expected = (x @ b5.float() * (1 if scale is None else scale)) @ a5.float().T + layer.bias
    with torch.no_grad():
        torch.testing.assert_close(layer(x), expected)

    torch.manual_seed(0)
    model = Attention()
    compress_(model, "magnitude-2:4+gluestick-5")
    share_low_rank_inputs(model)
    starts = [m.shared_cols.start for m in (model.q_proj, model.k_proj, model.v_proj)]
    assert starts == [0, FACTOR_ALIGN, 2 * FACTOR_ALIGN]
    assert model.k_proj.factors()[1].shape == (64, 5)


def test_memory_accounting_of_two_four_fp16():
    torch.manual_seed(0)
    model = Attention().half()
    dense = memory_report(model)
    compress_(model, "magnitude-2:4")
    report = memory_report(model)
    linear_bytes = 4 * 64 * 64 * 2
    assert report.linear_dense_bytes == linear_bytes + 2 * 64 * 2  # two biases
    assert two_four_bytes(64, 64, 2) == 0.5625 * 64 * 64 * 2
    assert report.linear_weight_bytes == 4 * two_four_bytes(64, 64, 2) + 2 * 64 * 2
    assert report.correction_bytes == 0 and report.dense_total_bytes == dense.total_bytes
    compress_(glued := Attention().half(), "magnitude-2:4+gluestick-8:int8")
    assert memory_report(glued).correction_bytes == 4 * (8 * (64 + 64) + 8 * 4)


def test_two_four_counts_packed_in_any_precision():
    """Memory describes the variant, not the machine: fp32 2:4 on the CPU counts its packed bytes too."""
    torch.manual_seed(0)
    model = Attention()
    compress_(model, "magnitude-2:4")
    assert two_four_bytes(64, 64, 4) == 64 * 64 // 2 * 4 + 64 * 64 // 2 * 2 // 8
    assert memory_report(model).linear_weight_bytes == 4 * two_four_bytes(64, 64, 4) + 2 * 64 * 4


def test_kernel_tuning_is_opt_in_and_needs_the_kernel_form():
    model = nn.Sequential(nn.Linear(64, 32), nn.ReLU(), nn.Linear(32, 16))
    compress_(model, "magnitude-2:4", sparse_kernel=False)
    assert not model[0].alg_ids  # compression never searches
    assert tune_sparse_kernels(model) == 0  # masked dense layers have nothing to tune
    with pytest.raises(ValueError, match="enable_sparse_kernel first"):
        model[0].tune_sparse_kernel()


def test_plain_svd_layer_keeps_its_bias():
    torch.manual_seed(0)
    linear = nn.Linear(16, 8)
    model = nn.Sequential(linear)
    x = torch.randn(3, 16)
    with torch.no_grad():
        dense = model(x)
        compress_(model, "svd-8")
        assert isinstance(model[0], CompressedLinear) and model[0].weight is None
        assert torch.allclose(model(x), dense, atol=1e-5)  # rank 8 = full rank of an 8 x 16 weight


@pytest.mark.skipif(
    not sparse_kernel_available(torch.device("cuda" if torch.cuda.is_available() else "cpu")),
    reason="needs CUDA with cuSPARSELt",
)
@pytest.mark.parametrize("tokens", [1, 7, 64, 2048])
def test_sparse_kernel_agrees_with_masked_dense(tokens):
    torch.manual_seed(0)
    masked = nn.Sequential(nn.Linear(256, 512), nn.ReLU(), nn.Linear(512, 256, bias=False)).cuda().half()
    sparse = nn.Sequential(nn.Linear(256, 512), nn.ReLU(), nn.Linear(512, 256, bias=False)).cuda().half()
    sparse.load_state_dict(masked.state_dict())
    compress_(masked, "magnitude-2:4+gluestick-16", sparse_kernel=False)
    compress_(sparse, "magnitude-2:4+gluestick-16", sparse_kernel=True)
    assert sparse[0].packed is not None and masked[0].packed is None
    assert not sparse[0].alg_ids  # the default algorithm unless tune_sparse_kernels is asked for
    assert torch.equal(sparse[0].dense_weight(), masked[0].weight)
    x = torch.randn(tokens, 256, device="cuda", dtype=torch.float16)
    with torch.no_grad():
        torch.testing.assert_close(sparse(x), masked(x), rtol=1e-2, atol=1e-2)


@pytest.mark.skipif(
    not sparse_kernel_available(torch.device("cuda" if torch.cuda.is_available() else "cpu")),
    reason="needs CUDA with cuSPARSELt",
)
def test_tuned_algorithms_are_timed_once_per_shape_and_keep_the_outputs():
    torch.manual_seed(0)
    model = nn.Sequential(nn.Linear(256, 512), nn.ReLU(), nn.Linear(512, 256), nn.Linear(256, 512))
    model = model.cuda().half()
    compress_(model, "magnitude-2:4", sparse_kernel=True)
    x = torch.randn(64, 256, device="cuda", dtype=torch.float16)
    with torch.no_grad():
        before = model(x)
        assert tune_sparse_kernels(model, tokens=(16, 64)) == 3
        after = model(x)
    assert set(model[0].alg_ids) == {16, 64}
    assert set(model[0].alg_ids.values()) <= set(ALG_CANDIDATES)
    assert model[3].alg_ids == model[0].alg_ids  # the same shape: timed once
    torch.testing.assert_close(after, before, rtol=1e-2, atol=1e-2)


class Widths(nn.Module):
    """Linears of different shapes, so a budget has a choice to make."""

    def __init__(self):
        super().__init__()
        self.wide, self.square, self.narrow = nn.Linear(64, 96), nn.Linear(96, 96), nn.Linear(96, 32)

    def forward(self, x):
        return self.narrow(torch.relu(self.square(torch.relu(self.wide(x)))))


@pytest.mark.parametrize("rank", [3, 12, 20])
@pytest.mark.parametrize("dtype", ["", ":int8"])
def test_budgeted_ranks_store_no_more_bytes_than_the_uniform_rank(rank, dtype):
    """The budget prices what storage holds (ranks padded to FACTOR_ALIGN columns, int8 scales too)."""
    gen = torch.Generator().manual_seed(4)
    data = [torch.randn(2, 5, 64, generator=gen) for _ in range(2)]
    stored = {}
    for variant in (f"wanda-2:4+eora-{rank}{dtype}", f"wanda-2:4+eora-budget-{rank}{dtype}"):
        torch.manual_seed(0)
        model = Widths()
        report = compress_(model, variant, calibration=data)
        stored[variant] = memory_report(model).correction_bytes
        assert all(m.stored_rank % FACTOR_ALIGN == 0 for m in (model.wide, model.square, model.narrow))
    uniform, budgeted = stored.values()
    assert 0 < budgeted <= uniform
    assert report.ranks != dict.fromkeys(report.ranks, rank)  # the budget did reallocate
