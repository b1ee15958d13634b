"""Our int8 weight-only Triton kernel for decode: y = x (codes * scale[:, None])^T + bias, few tokens.

Why: on CUDA, dequantizing the int8 codes per call and calling cuBLAS took 4x dense's time at one token on
an H200, and torch's own int8 kernel (`torch._weight_int8pack_mm`) was slower still (quant_kernels.py).
Decode is memory-bound, so the win is reading the codes (half of a 16-bit weight's bytes) once and
nothing else of the weight's size: each program reads a (BLOCK_N, BLOCK_K) tile of codes once for every
token of the launch, converts it to the activations' dtype in registers (exact: |code| <= 127), multiplies
on the tensor cores with float32 accumulation, and applies the per-output-channel scale (and the bias)
once at the end. Tokens are padded to one `tl.dot` row tile (at least DOT_MIN_ROWS), so the launch serves
up to INT8_KERNEL_MAX_TOKENS tokens for the price of reading the codes once.

Inputs in float16, bfloat16 or float32 (float32 multiplies in IEEE float32, not TF32). Autotuned (row
and input block sizes, warps) on the first call for each shape and token tile: not inside a CUDA graph
capture, so warm it up first. Needs Triton and a CUDA device, or `TRITON_INTERPRET=1` (the tests).
"""

from __future__ import annotations

import torch

from vla_bridge.compress.kernels import autotune_configs, triton, triton_available

if triton is not None:
    import triton.language as tl

#: the most tokens the kernel is meant for (QuantWeight routes more to dequantization + cuBLAS). 16 is one
#: tensor-core row tile, the decode range it was written for; a choice to be measured on a GPU (bench.quant)
INT8_KERNEL_MAX_TOKENS = 16
#: the smallest row tile `tl.dot` takes on the GPU: fewer tokens are padded to it
DOT_MIN_ROWS = 16


if triton is not None:

    @triton.autotune(
        configs=autotune_configs({"BLOCK_N": (32, 16, 64, 128), "BLOCK_K": (128, 256)}, (4, 8)),
        key=["d_out", "d_in", "BLOCK_M"],
    )
    @triton.jit
    def _int8_kernel(
        x, codes, scale, bias, y,
        tokens, d_out, d_in,
        stride_x, stride_c, stride_y,
        HAS_BIAS: tl.constexpr, BLOCK_M: tl.constexpr, BLOCK_N: tl.constexpr, BLOCK_K: tl.constexpr,
    ):  # fmt: skip
        """BLOCK_N output channels for all tokens (padded to BLOCK_M): each code tile is read once."""
        rows = tl.program_id(0) * BLOCK_N + tl.arange(0, BLOCK_N)
        row_ok = rows < d_out
        m = tl.arange(0, BLOCK_M)
        m_ok = m < tokens
        acc = tl.zeros((BLOCK_M, BLOCK_N), dtype=tl.float32)
        for k0 in range(0, d_in, BLOCK_K):
            k = k0 + tl.arange(0, BLOCK_K)
            k_ok = k < d_in
            x_ok = m_ok[:, None] & k_ok[None, :]
            xv = tl.load(x + m[:, None] * stride_x + k[None, :], mask=x_ok, other=0.0)
            c_ok = row_ok[:, None] & k_ok[None, :]
            cv = tl.load(codes + rows[:, None] * stride_c + k[None, :], mask=c_ok, other=0)
            acc = tl.dot(xv, tl.trans(cv.to(xv.dtype)), acc, input_precision="ieee")
        acc *= tl.load(scale + rows, mask=row_ok, other=0.0).to(tl.float32)[None, :]
        if HAS_BIAS:
            acc += tl.load(bias + rows, mask=row_ok, other=0.0).to(tl.float32)[None, :]
        out = y + m[:, None] * stride_y + rows[None, :]
        tl.store(out, acc.to(y.dtype.element_ty), mask=m_ok[:, None] & row_ok[None, :])


def int8_weight_matmul(
    x2: torch.Tensor, codes: torch.Tensor, scale: torch.Tensor, bias: torch.Tensor | None = None
) -> torch.Tensor:
    """y (tokens, d_out) = x2 (codes * scale[:, None])^T + bias, in x2's dtype, for x2 (tokens, d_in),
    int8 `codes` (d_out, d_in) and one scale per output channel."""
    if not triton_available(codes.device):
        raise RuntimeError(f"the Triton int8 kernel needs Triton and a CUDA device, not {codes.device}")
    d_out, d_in = codes.shape
    if codes.dtype != torch.int8 or x2.shape[-1] != d_in or scale.shape != (d_out,):
        raise ValueError(
            f"int8 codes {codes.dtype} {tuple(codes.shape)} with scales {tuple(scale.shape)} do not fit "
            f"inputs {tuple(x2.shape)}: codes are int8 (d_out, d_in), scales (d_out,), inputs (tokens, d_in)"
        )
    tokens = x2.shape[0]
    x2, codes = x2.contiguous(), codes.contiguous()
    y = torch.empty(tokens, d_out, dtype=x2.dtype, device=x2.device)
    if tokens == 0:
        return y
    block_m = max(DOT_MIN_ROWS, triton.next_power_of_2(tokens))
    grid = lambda meta: (triton.cdiv(d_out, meta["BLOCK_N"]),)  # noqa: E731
    _int8_kernel[grid](
        x2, codes, scale, bias if bias is not None else scale, y,
        tokens, d_out, d_in,
        x2.stride(0), codes.stride(0), y.stride(0),
        HAS_BIAS=bias is not None, BLOCK_M=block_m,
    )  # fmt: skip
    return y
