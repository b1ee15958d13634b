"""`QuantWeight`: a quantized weight in the form a kernel runs it, y = x W^T.

* int8 on CPU: torch's weight-only int8 GEMM, `torch._weight_int8pack_mm(x, codes, scale)` (int8 codes,
  one scale per output channel in the model's dtype).
* int4 on CPU: torch's int4 GEMM (the tinygemm layout of torchao), `torch._weight_int4pack_mm_for_cpu`,
  on codes packed by `torch._convert_weight_to_int4pack_for_cpu` (two to a byte) with a (groups, d_out, 2)
  table of scales and float zeros, w = (c - 8) * scale + zero_f. It takes groups of 32, 64, 128 or 256
  and a multiple of 16 outputs.
* Anywhere else: `unpacked`, the codes as held (int8, or int4 two to a byte) dequantized per call and a
  dense matmul. That is another device, an int4 shape the kernel refuses, and float32 models: torch 2.13's
  CPU kernels are vectorized for bfloat16 and float16 only, and in float32 ran a 1536x384 product 20 to
  60 times slower than the dense float32 matmul on the 2-core AVX2 box they were timed on, while in
  bfloat16 they beat the dense bfloat16 matmul at 16 and 256 tokens.

Scales are held in the model's dtype, as the kernels read them; the bytes held are the bytes counted.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vla_bridge.compress.quantize import INT4_MAX, QuantizedWeight, pack_nibbles, unpack_nibbles

#: group sizes and output multiple `torch._weight_int4pack_mm_for_cpu` accepts
INT4_KERNEL_GROUPS = (32, 64, 128, 256)
INT4_KERNEL_ROWS = 16
#: the int4 kernel's codes are offset by this: w = (c - 8) * scale + zero_f
INT4_KERNEL_OFFSET = 8
#: inner-K tiles argument of `_convert_weight_to_int4pack_for_cpu` (the CPU kernel's only layout)
INT4_INNER_K_TILES = 1
QUANT_KERNELS = ("int8pack", "int4pack", "unpacked")
#: model dtypes the CPU kernels serve (float32 runs unpacked, see above)
KERNEL_DTYPES = (torch.bfloat16, torch.float16)


def int4_kernel_fits(device: torch.device, dtype: torch.dtype, d_out: int, group_size: int) -> bool:
    return (
        device.type == "cpu"
        and dtype in KERNEL_DTYPES
        and hasattr(torch, "_weight_int4pack_mm_for_cpu")
        and group_size in INT4_KERNEL_GROUPS
        and d_out % INT4_KERNEL_ROWS == 0
    )


def int8_kernel_fits(device: torch.device, dtype: torch.dtype) -> bool:
    return device.type == "cpu" and dtype in KERNEL_DTYPES and hasattr(torch, "_weight_int8pack_mm")


class QuantWeight(nn.Module):
    """The codes, scales and zero points of one linear's weight, held as its kernel reads them."""

    def __init__(self, qw: QuantizedWeight, dtype: torch.dtype, device: torch.device) -> None:
        super().__init__()
        self.bits, self.group_size = qw.bits, qw.group_size
        self.out_features, self.in_features = qw.shape
        scale = qw.scale.to(device=device, dtype=dtype)
        self.register_buffer("codes", None)
        self.register_buffer("scale", None)
        self.register_buffer("zero", None)
        self.register_buffer("scale_zeros", None)  # the int4 kernel's (groups, d_out, 2) table
        if self.bits == 8:
            self.kernel = "int8pack" if int8_kernel_fits(device, dtype) else "unpacked"
            self.codes, self.scale = qw.codes.to(device), scale
        elif int4_kernel_fits(device, dtype, self.out_features, self.group_size):
            self.kernel = "int4pack"
            self.codes = torch._convert_weight_to_int4pack_for_cpu(
                qw.codes.to(device=device, dtype=torch.int32), INT4_INNER_K_TILES
            )
            self.scale_zeros = _scale_zeros(scale, qw.zero.to(device))
        else:
            self.kernel = "unpacked"
            self.codes, self.scale, self.zero = pack_nibbles(qw.codes).to(device), scale, qw.zero.to(device)

    def forward(self, x2: torch.Tensor) -> torch.Tensor:
        if self.kernel == "int8pack":
            return torch._weight_int8pack_mm(x2, self.codes, self.scale.to(x2.dtype))
        if self.kernel == "int4pack":
            return torch._weight_int4pack_mm_for_cpu(
                x2, self.codes, self.group_size, self.scale_zeros.to(x2.dtype)
            )
        return F.linear(x2, self.dequantize(x2.dtype))

    def quantized(self) -> QuantizedWeight:
        """The codes, scales and zero points back (exactly) from the kernel form."""
        if self.kernel != "int4pack":
            codes = self.codes if self.bits == 8 else unpack_nibbles(self.codes)
            return QuantizedWeight(codes, self.scale, self.zero, self.bits, self.group_size)
        scale = self.scale_zeros[..., 0].T.contiguous()
        ratio = self.scale_zeros[..., 1].float().T / scale.float().masked_fill(scale == 0, 1.0)
        zero = torch.round(INT4_KERNEL_OFFSET - ratio).masked_fill(scale == 0, 0).clamp(0, INT4_MAX)
        # scale 1 and zero_f 8: the kernel returns the codes, exact in bfloat16 (its fast path)
        ones = torch.ones_like(scale.T, dtype=torch.bfloat16)
        unit = torch.stack([ones, INT4_KERNEL_OFFSET * ones], dim=-1)
        eye = torch.eye(self.in_features, device=self.codes.device, dtype=torch.bfloat16)
        codes = torch._weight_int4pack_mm_for_cpu(eye, self.codes, self.group_size, unit).T
        return QuantizedWeight(
            torch.round(codes).to(torch.uint8).contiguous(),
            scale,
            zero.to(torch.uint8).contiguous(),
            self.bits,
            self.group_size,
        )

    def dequantize(self, dtype: torch.dtype) -> torch.Tensor:
        return self.quantized().dequantize(dtype)

    def extra_repr(self) -> str:
        group = "" if self.group_size is None else f", group={self.group_size}"
        return f"int{self.bits}{group}, kernel={self.kernel}"


def _scale_zeros(scale: torch.Tensor, zero: torch.Tensor) -> torch.Tensor:
    """The int4 kernel's (groups, d_out, 2) table: scale and zero_f = (8 - zero point) * scale, so that
    (c - 8) * scale + zero_f = (c - zero point) * scale; computed in float32, held in `scale`'s dtype."""
    zero_f = (INT4_KERNEL_OFFSET - zero.float()) * scale.float()
    return torch.stack([scale.T, zero_f.T.to(scale.dtype)], dim=-1).contiguous()
