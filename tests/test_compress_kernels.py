"""Our 2:4 form and its Triton kernels (on the CPU through Triton's interpreter, see conftest)."""

import copy

import pytest
import torch
from torch import nn

from vla_bridge.compress import (
    compress_,
    memory_report,
    share_low_rank_inputs,
    use_fused_decode,
    use_sparse_kernel,
)
from vla_bridge.compress.kernels import (
    GluedScratch,
    decompress_two_four,
    gemv_two_four,
    glued_gemv_two_four,
    pack_two_four,
    triton_available,
    unpack_two_four,
)
from vla_bridge.compress.memory import two_four_bytes

DEVICE = torch.device("cuda" if torch.cuda.is_available() else "cpu")
needs_triton = pytest.mark.skipif(not triton_available(DEVICE), reason="needs Triton (CUDA or interpreter)")


def two_four_weight(d_out: int, d_in: int, dtype=torch.float16, seed: int = 0) -> torch.Tensor:
    """A random 2:4 weight with some groups holding fewer than 2 non-zeros."""
    gen = torch.Generator().manual_seed(seed)
    w = torch.randn(d_out, d_in, generator=gen)
    groups = w.reshape(d_out, d_in // 4, 4)
    keep = groups.abs().topk(2, dim=-1).indices
    w = (w * torch.zeros_like(groups).scatter_(-1, keep, 1.0).reshape(d_out, d_in)).to(dtype)
    w[0, :4] = 0
    w[1, 4:8] = torch.tensor([0.0, 0.0, 0.0, 1.5], dtype=dtype)
    return w.to(DEVICE)


def test_pack_round_trips_and_holds_the_two_four_bytes():
    w = two_four_weight(24, 64)
    values, meta = pack_two_four(w)
    assert values.shape == (24, 32) and meta.shape == (24, 2) and meta.dtype == torch.int32
    assert torch.equal(unpack_two_four(values, meta), w)
    stored = values.numel() * values.element_size() + meta.numel() * meta.element_size()
    assert stored == two_four_bytes(24, 64, 2)


def test_pack_refuses_what_it_cannot_hold():
    with pytest.raises(ValueError, match="not 2:4"):
        pack_two_four(torch.ones(4, 32))
    with pytest.raises(ValueError, match="divisible by 32"):
        pack_two_four(torch.zeros(4, 48))


@needs_triton
@pytest.mark.parametrize("dtype", [torch.float16, torch.bfloat16])
def test_decompression_kernel_is_exact(dtype):
    w = two_four_weight(40, 96, dtype)
    assert torch.equal(decompress_two_four(*pack_two_four(w)), w)


@needs_triton
@pytest.mark.parametrize(("tokens", "rank", "bias"), [(1, 0, False), (3, 5, True), (2, 70, True)])
def test_gemv_is_the_sparse_product_plus_correction_and_bias(tokens, rank, bias):
    torch.manual_seed(1)
    w = two_four_weight(33, 128)
    x = torch.randn(tokens, 128, dtype=torch.float16, device=DEVICE)
    a = torch.randn(33, rank, dtype=torch.float16, device=DEVICE) if rank else None
    t = torch.randn(tokens, rank, dtype=torch.float16, device=DEVICE) if rank else None
    b = torch.randn(33, dtype=torch.float16, device=DEVICE) if bias else None
    y = gemv_two_four(*pack_two_four(w), x, a, t, b)
    ref = x.float() @ w.float().T
    if rank:
        ref += t.float() @ a.float().T
    if bias:
        ref += b.float()
    assert y.dtype == torch.float16
    torch.testing.assert_close(y.float(), ref, atol=2e-2, rtol=2e-3)


@needs_triton
def test_gemv_reads_int8_factors_directly():
    w = two_four_weight(16, 64)
    x = torch.randn(1, 64, dtype=torch.float16, device=DEVICE)
    a = torch.randint(-127, 128, (16, 8), dtype=torch.int8, device=DEVICE)
    t = torch.randn(1, 8, dtype=torch.float16, device=DEVICE) * 0.01
    y = gemv_two_four(*pack_two_four(w), x, a, t)
    ref = x.float() @ w.float().T + t.float() @ a.float().T
    torch.testing.assert_close(y.float(), ref, atol=2e-2, rtol=2e-3)


#: largest relative error (max |y - ref| / max |ref|) the glued kernel may have, by activation dtype
GLUED_MAX_REL_ERR = {torch.float16: 1e-3, torch.bfloat16: 8e-3}


def max_rel_err(y: torch.Tensor, ref: torch.Tensor) -> float:
    return ((y.float() - ref.float()).abs().max() / ref.float().abs().max()).item()


def glued_factors(d_out: int, d_in: int, rank: int, dtype: torch.dtype, seed: int = 0):
    """A (d_out, rank), B (d_in, rank) and, for int8, the per-rank scales, sized so that the correction
    is comparable with the sparse product."""
    gen = torch.Generator().manual_seed(seed)
    if dtype == torch.int8:
        a, b = (torch.randint(-127, 128, (n, rank), generator=gen, dtype=torch.int8) for n in (d_out, d_in))
        scale = torch.rand(rank, generator=gen) * 2e-4 + 1e-5
        return a.to(DEVICE), b.to(DEVICE), scale.to(DEVICE)
    a, b = (torch.randn(n, rank, generator=gen) * 0.3 for n in (d_out, d_in))
    return a.to(DEVICE, dtype), b.to(DEVICE, dtype), None


def glued_reference(w, x, a, b, scale, bias) -> torch.Tensor:
    """The glued linear's maths in float32: x W_p^T + ((x B) * scale) A^T + bias."""
    t = x.float() @ b.float()
    if scale is not None:
        t = t * scale.float()
    y = x.float() @ w.float().T + t @ a.float().T
    return y if bias is None else y + bias.float()


@needs_triton
@pytest.mark.parametrize(
    ("d_out", "d_in", "rank", "tokens", "factors", "dtype"),
    [
        (33, 128, 5, 1, torch.float16, torch.float16),  # rank and rows below one tile
        (16, 64, 70, 16, torch.float16, torch.float16),  # rank over two RANK_TILE-wide tiles; a batch of 16
        (17, 160, 64, 3, torch.bfloat16, torch.float16),  # rank of exactly one tile; 160 inputs
        (24, 96, 9, 2, torch.int8, torch.float16),  # int8 factors, dequantised in the kernel
        (40, 64, 12, 4, torch.bfloat16, torch.bfloat16),  # a bfloat16 model
    ],
)
def test_glued_kernel_is_the_glued_linears_maths(d_out, d_in, rank, tokens, factors, dtype):
    torch.manual_seed(2)
    w = two_four_weight(d_out, d_in, dtype)
    x = torch.randn(tokens, d_in, dtype=dtype, device=DEVICE)
    a, b, scale = glued_factors(d_out, d_in, rank, factors)
    bias = torch.randn(d_out, dtype=dtype, device=DEVICE)
    y = glued_gemv_two_four(*pack_two_four(w), x, a, b, scale=scale, bias=bias)
    assert y.shape == (tokens, d_out) and y.dtype == dtype
    assert max_rel_err(y, glued_reference(w, x, a, b, scale, bias)) <= GLUED_MAX_REL_ERR[dtype]


@needs_triton
@pytest.mark.parametrize(
    ("grouped", "block_n", "block_p"),
    [(0, 4, 64), (1, 32, 64), (0, 16, 128)],  # gathered loads; a row tile wider than the weight
)
def test_glued_kernel_agrees_in_other_tilings_the_autotuner_may_choose(
    monkeypatch, grouped, block_n, block_p
):
    """The interpreter runs the first configuration only: these pin others (160 inputs in chunks of 64
    leave a partial projection chunk)."""
    from vla_bridge.compress import kernels

    config = kernels.triton.Config({"GROUPED": grouped, "BLOCK_N": block_n, "BLOCK_P": block_p}, num_warps=4)
    monkeypatch.setattr(kernels._glued_kernel, "configs", [config])
    w = two_four_weight(20, 160)
    x = torch.randn(2, 160, dtype=torch.float16, device=DEVICE)
    a, b, scale = glued_factors(20, 160, 70, torch.int8)
    y = glued_gemv_two_four(*pack_two_four(w), x, a, b, scale=scale)
    assert max_rel_err(y, glued_reference(w, x, a, b, scale, None)) <= 1e-3


@needs_triton
def test_glued_kernel_at_rank_zero_is_the_sparse_product():
    w = two_four_weight(20, 64)
    x = torch.randn(2, 64, dtype=torch.float16, device=DEVICE)
    empty_a, empty_b = torch.zeros(20, 0, device=DEVICE).half(), torch.zeros(64, 0, device=DEVICE).half()
    y = glued_gemv_two_four(*pack_two_four(w), x, empty_a, empty_b)
    assert torch.equal(y, gemv_two_four(*pack_two_four(w), x))


@needs_triton
@pytest.mark.parametrize("factors", [torch.float16, torch.int8])
def test_glued_kernel_reads_a_members_columns_of_a_shared_b(factors):
    """q/k/v share one concatenated B; each member's kernel reads its own column slice of it."""
    w = two_four_weight(24, 64)
    x = torch.randn(1, 64, dtype=torch.float16, device=DEVICE)
    members = [glued_factors(24, 64, rank, factors, seed=rank) for rank in (8, 16, 8)]
    b_cat = torch.cat([b for _, b, _ in members], dim=1)
    start = 0
    for a, b, scale in members:
        member_b = b_cat[:, start : start + b.shape[1]]
        start += b.shape[1]
        assert not member_b.is_contiguous()
        y = glued_gemv_two_four(*pack_two_four(w), x, a, member_b, scale=scale)
        assert max_rel_err(y, glued_reference(w, x, a, b, scale, None)) <= 1e-3


@needs_triton
def test_glued_kernel_leaves_its_scratch_zeroed_for_the_next_call():
    w = two_four_weight(16, 64)
    values, meta = pack_two_four(w)
    scratch = GluedScratch()
    outputs = []
    for tokens, rank in ((1, 8), (3, 24), (1, 8)):  # the scratch grows for the second call
        x = torch.randn(tokens, 64, dtype=torch.float16, device=DEVICE)
        a, b, _ = glued_factors(16, 64, rank, torch.float16, seed=rank)
        y = glued_gemv_two_four(values, meta, x, a, b, scratch=scratch)
        assert max_rel_err(y, glued_reference(w, x, a, b, None, None)) <= 1e-3
        outputs.append(glued_gemv_two_four(values, meta, x, a, b, scratch=scratch))
        assert torch.equal(outputs[-1], y)
        counters, proj = scratch.take(DEVICE, tokens * rank)
        assert not counters.any() and not proj.any()
    assert glued_gemv_two_four(values, meta, x[:0], a, b, scratch=scratch).shape == (0, 16)
    assert not scratch.take(DEVICE, 8)[0].any()


@needs_triton
def test_glued_kernel_refuses_factors_that_do_not_fit_the_weight():
    values, meta = pack_two_four(two_four_weight(16, 64))
    x = torch.randn(1, 64, dtype=torch.float16, device=DEVICE)
    a, b, _ = glued_factors(16, 64, 8, torch.float16)
    with pytest.raises(ValueError, match=r"B \(32, 8\).*do not fit a \(16, 64\) weight"):
        glued_gemv_two_four(values, meta, x, a, b[:32])
    with pytest.raises(ValueError, match="scales .* do not match rank 8"):
        glued_gemv_two_four(values, meta, x, a, b, scale=torch.ones(4, device=DEVICE))


class Block(nn.Module):
    """q/k/v read one input (their B factors can be shared), then an MLP with a bias."""

    def __init__(self) -> None:
        super().__init__()
        self.q_proj, self.k_proj, self.v_proj = (nn.Linear(64, 64, bias=False) for _ in range(3))
        self.up = nn.Linear(64, 128)

    def forward(self, x):
        return self.up(self.q_proj(x) + self.k_proj(x) * self.v_proj(x))


@needs_triton
@pytest.mark.parametrize("factors", ["", "+gluestick-8", "+gluestick-8:int8"])
@pytest.mark.parametrize("tokens", [1, 7])  # the GEMV, then decompression + dense matmul
def test_triton_form_agrees_with_the_masked_form(factors, tokens):
    torch.manual_seed(0)
    masked = Block().half().to(DEVICE)
    compress_(masked, f"magnitude-2:4{factors}", sparse_kernel=False)
    share_low_rank_inputs(masked)
    fast = copy.deepcopy(masked)
    assert use_sparse_kernel(fast, "triton") == 4 and use_sparse_kernel(fast, "triton") == 0
    assert fast.q_proj.kernel == "triton" and fast.q_proj.weight is None
    assert torch.equal(fast.up.dense_weight(), masked.up.weight)
    assert memory_report(fast).total_bytes == memory_report(masked).total_bytes
    x = torch.randn(1, tokens, 64, dtype=torch.float16, device=DEVICE)
    with torch.no_grad():
        torch.testing.assert_close(fast(x).float(), masked(x).float(), atol=2e-2, rtol=1e-2)


@needs_triton
@pytest.mark.parametrize("factors", ["+gluestick-8", "+gluestick-8:int8"])
def test_fused_decode_is_each_glued_linears_maths(factors):
    """Fused (opt-in) or not, q/k/v (sharing one B) and the MLP decode to their float32 maths, and
    to each other, within 1e-3 in fp16."""
    torch.manual_seed(0)
    fused = Block().half().to(DEVICE)
    compress_(fused, f"magnitude-2:4{factors}", sparse_kernel=False)
    share_low_rank_inputs(fused)
    use_sparse_kernel(fused, "triton")
    unfused = copy.deepcopy(fused)
    assert use_fused_decode(fused) == 4 and fused.up.fused_decode and not unfused.up.fused_decode
    x = torch.randn(1, 64, dtype=torch.float16, device=DEVICE)
    with torch.no_grad():
        for name in ("q_proj", "k_proj", "v_proj", "up"):
            layer = getattr(fused, name)
            exact = glued_reference(layer.dense_weight(), x, *layer.factors(), layer.bias)
            fused_y, unfused_y = layer(x), getattr(unfused, name)(x)
            assert max(max_rel_err(fused_y, exact), max_rel_err(unfused_y, exact)) <= 1e-3
            assert max_rel_err(fused_y, unfused_y) <= 1e-3
        torch.testing.assert_close(fused(x).float(), unfused(x).float(), atol=2e-2, rtol=1e-2)


@needs_triton
@pytest.mark.parametrize(("factors", "stored"), [("native", "fp16"), ("int8", "int8")])
def test_benchmarks_glued_row_times_both_paths_and_checks_them_against_the_maths(factors, stored):
    from bench.compress import glued_linear, glued_row

    layer = glued_linear(two_four_weight(24, 64), 12, factors)
    outputs = []
    row = glued_row(layer, 2, lambda fn: outputs.append(fn()) or 1.0)
    assert [y.shape for y in outputs] == [(2, 24)] * 3  # unfused, dense, fused
    assert (row["tokens"], row["rank"], row["factors"], row["fused_us"]) == (2, 12, stored, 1.0)
    errors = ("fused_max_rel_err", "unfused_max_rel_err", "fused_vs_unfused_max_rel_err")
    assert max(row[key] for key in errors) <= 1e-3
    assert not layer.fused_decode  # left as the module runs (unfused by default)
