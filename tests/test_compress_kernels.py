"""Our 2:4 form and its Triton kernels (on the CPU through Triton's interpreter, see conftest)."""

import copy

import pytest
import torch
from torch import nn

from vla_bridge.compress import compress_, memory_report, share_low_rank_inputs, use_sparse_kernel
from vla_bridge.compress.kernels import (
    decompress_two_four,
    gemv_two_four,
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
