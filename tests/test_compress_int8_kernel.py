"""Our int8 weight-only Triton kernel (on the CPU through Triton's interpreter, see conftest), and the
QuantWeight form that runs it on CUDA."""

import pytest
import torch
import torch.nn.functional as F

from vla_bridge.compress import kernels, quant_kernels
from vla_bridge.compress.int8_kernel import INT8_KERNEL_MAX_TOKENS, int8_weight_matmul
from vla_bridge.compress.kernels import triton_available
from vla_bridge.compress.quant_kernels import QuantWeight, int8_kernel
from vla_bridge.compress.quantize import quantize_rtn
from vla_bridge.compress.spec import QuantConfig

DEVICE = torch.device("cuda" if torch.cuda.is_available() else "cpu")
needs_triton = pytest.mark.skipif(not triton_available(DEVICE), reason="needs Triton (CUDA or interpreter)")
#: Triton's interpreter holds bfloat16 as uint16 and its tl.dot multiplies those bit patterns as integers
needs_bf16_dot = pytest.mark.skipif(DEVICE.type != "cuda", reason="bfloat16 tl.dot runs on CUDA only")
#: largest relative error (max |y - ref| / max |ref|) by activation dtype: the output's rounding
MAX_REL_ERR = {torch.float32: 1e-5, torch.float16: 1e-3, torch.bfloat16: 8e-3}


def max_rel_err(y: torch.Tensor, ref: torch.Tensor) -> float:
    return ((y.float() - ref.float()).abs().max() / ref.float().abs().max()).item()


def int8_weight(d_out: int, d_in: int, dtype: torch.dtype, seed: int = 0):
    """Random int8 codes (both extremes included) and per-channel scales in the model's dtype."""
    gen = torch.Generator().manual_seed(seed)
    codes = torch.randint(-127, 128, (d_out, d_in), generator=gen, dtype=torch.int8)
    codes[0, :2] = torch.tensor([-127, 127], dtype=torch.int8)
    scale = torch.rand(d_out, generator=gen) * 2e-3 + 1e-4
    return codes.to(DEVICE), scale.to(DEVICE, dtype)


def reference(x, codes, scale, bias) -> torch.Tensor:
    """The product in float32: x (codes * scale[:, None])^T + bias."""
    y = x.float() @ (codes.float() * scale.float()[:, None]).T
    return y if bias is None else y + bias.float()


@needs_triton
@pytest.mark.parametrize(
    ("d_out", "d_in", "tokens", "dtype", "bias"),
    [
        (40, 100, 1, torch.float32, False),  # d_out and d_in below one tile and not multiples of it
        (33, 300, 16, torch.float32, True),  # a partial input chunk; the most tokens the kernel serves
        (70, 129, 5, torch.float16, True),  # three row tiles, the last partial
        (16, 256, 16, torch.float16, False),
        pytest.param(48, 160, 1, torch.bfloat16, True, marks=needs_bf16_dot),
        pytest.param(48, 160, 16, torch.bfloat16, False, marks=needs_bf16_dot),
    ],
)
def test_kernel_is_the_dequantized_product(d_out, d_in, tokens, dtype, bias):
    torch.manual_seed(0)
    codes, scale = int8_weight(d_out, d_in, dtype)
    x = torch.randn(tokens, d_in, device=DEVICE).to(dtype)
    b = torch.randn(d_out, device=DEVICE).to(dtype) if bias else None
    y = int8_weight_matmul(x, codes, scale, b)
    assert y.shape == (tokens, d_out) and y.dtype == dtype
    assert max_rel_err(y, reference(x, codes, scale, b)) <= MAX_REL_ERR[dtype]


@needs_triton
@pytest.mark.parametrize(("block_n", "block_k"), [(16, 128), (64, 256), (128, 128)])
def test_kernel_agrees_in_other_tilings_the_autotuner_may_choose(monkeypatch, block_n, block_k):
    """The interpreter runs the first configuration only: these pin others (row tiles wider than the
    weight, input chunks that leave a partial one)."""
    from vla_bridge.compress import int8_kernel as module

    config = kernels.triton.Config({"BLOCK_N": block_n, "BLOCK_K": block_k}, num_warps=4)
    monkeypatch.setattr(module._int8_kernel, "configs", [config])
    codes, scale = int8_weight(40, 300, torch.float32)
    x = torch.randn(3, 300, device=DEVICE)
    y = int8_weight_matmul(x, codes, scale)
    assert max_rel_err(y, reference(x, codes, scale, None)) <= MAX_REL_ERR[torch.float32]


@needs_triton
def test_kernel_takes_no_tokens_and_strided_inputs():
    codes, scale = int8_weight(24, 64, torch.float32)
    assert int8_weight_matmul(torch.zeros(0, 64, device=DEVICE), codes, scale).shape == (0, 24)
    x = torch.randn(64, 2, device=DEVICE).T  # a transposed view: rows not contiguous
    y = int8_weight_matmul(x, codes, scale)
    assert max_rel_err(y, reference(x, codes, scale, None)) <= MAX_REL_ERR[torch.float32]


@needs_triton
def test_kernel_refuses_codes_that_do_not_fit():
    codes, scale = int8_weight(24, 64, torch.float32)
    x = torch.randn(1, 64, device=DEVICE)
    with pytest.raises(ValueError, match=r"inputs \(1, 32\)"):
        int8_weight_matmul(x[:, :32], codes, scale)
    with pytest.raises(ValueError, match=r"scales \(12,\)"):
        int8_weight_matmul(x, codes, scale[:12])
    with pytest.raises(ValueError, match="torch.int16"):
        int8_weight_matmul(x, codes.to(torch.int16), scale)


@needs_triton
def test_int8_runs_the_triton_form_on_cuda_in_16_bit_models_only(monkeypatch):
    """The rule QuantWeight forms an int8 weight by (no CUDA tensor is made: it reads the device's type)."""
    cuda, cpu = torch.device("cuda"), torch.device("cpu")
    assert int8_kernel(cuda, torch.bfloat16) == int8_kernel(cuda, torch.float16) == "int8triton"
    assert int8_kernel(cuda, torch.float32) == "unpacked"
    assert int8_kernel(cpu, torch.bfloat16) == "int8pack" and int8_kernel(cpu, torch.float32) == "unpacked"
    monkeypatch.setattr(kernels, "triton", None)  # an install without Triton
    assert int8_kernel(cuda, torch.bfloat16) == "unpacked"
    assert int8_kernel(cpu, torch.bfloat16) == "int8pack"


@needs_triton
@pytest.mark.parametrize("dtype", [torch.float32, torch.float16])
def test_the_triton_form_runs_the_kernel_for_few_tokens_and_dequantizes_for_more(monkeypatch, dtype):
    """The form's two paths, on this device (the form is chosen here as on CUDA): the kernel up to
    INT8_KERNEL_MAX_TOKENS tokens, above that the weight dequantized straight into the model's dtype (the
    same weight as through float32) and a dense matmul."""
    calls = []

    def kernel(*args):
        calls.append(args[0].shape[0])
        return int8_weight_matmul(*args)

    monkeypatch.setattr(quant_kernels, "int8_kernel", lambda device, dtype: "int8triton")
    monkeypatch.setattr(quant_kernels, "int8_weight_matmul", kernel)
    gen = torch.Generator().manual_seed(3)
    qw = quantize_rtn(torch.randn(20, 96, generator=gen) * 0.05, QuantConfig("rtn", 8))
    held = QuantWeight(qw, dtype, DEVICE)
    assert held.kernel == "int8triton" and held.codes.dtype == torch.int8
    bias = torch.randn(20, device=DEVICE).to(dtype)
    weight = held.dequantize(dtype)  # through float32, from the scales as held
    for tokens in (1, INT8_KERNEL_MAX_TOKENS, INT8_KERNEL_MAX_TOKENS + 1):
        x = torch.randn(tokens, 96, device=DEVICE).to(dtype)
        y = held(x, bias)
        assert y.dtype == dtype
        if tokens > INT8_KERNEL_MAX_TOKENS:
            assert torch.equal(y, F.linear(x, weight, bias))
        else:
            assert max_rel_err(y, reference(x, held.codes, held.scale, bias)) <= MAX_REL_ERR[dtype]
    assert calls == [1, INT8_KERNEL_MAX_TOKENS]
