"""`QuantWeight`: a quantized weight in the form a kernel runs it, y = x W^T + b.

* int8 on CPU (`int8pack`): torch's weight-only int8 GEMM, `torch._weight_int8pack_mm(x, codes, scale)`
  (int8 codes, one scale per output channel in the model's dtype).
* int8 on CUDA (`int8triton`, bfloat16 and float16 models, where Triton is installed): our Triton kernel
  (int8_kernel.py) up to INT8_KERNEL_MAX_TOKENS tokens, reading the codes once and dequantizing them in
  registers; more tokens dequantize the codes straight into the model's dtype and call cuBLAS. torch's own
  CUDA int8 kernel is not used: on an H200 (torch 2.11) a 4096x4096 product took 130 us at 1 token and
  74 ms at 2,048 against dense's 35 us and 99 us, slower than dequantizing and calling cuBLAS (144 and
  220 us) from 4 tokens on.
* int4 on CPU: torch's int4 GEMM (the tinygemm layout of torchao), `torch._weight_int4pack_mm_for_cpu`,
  on codes packed by `torch._convert_weight_to_int4pack_for_cpu` (two to a byte) with a (groups, d_out, 2)
  table of scales and float zeros, w = (c - 8) * scale + zero_f. It takes groups of 32, 64, 128 or 256
  and a multiple of 16 outputs.
* int4 on CUDA: the same maths in tinygemm's tensor-core kernel, `torch._weight_int4pack_mm`, on codes
  packed by `torch._convert_weight_to_int4pack` (bfloat16 only, compute capability 8.0 and up, outputs
  a multiple of 8, inputs a multiple of 32). A decode kernel: on the H200, 4096x4096, 17 us at 1 to 4
  tokens against dense's 21 us, but 81 us at 64 and 2.4 ms at 2,048 (dense 16 and 90 us).
* Anywhere else: `unpacked`, the codes as held (int8, or int4 two to a byte) dequantized per call and a
  dense matmul. That is another device, int8 on CUDA without Triton, an int4 shape the kernel refuses, and
  float32 models: torch 2.13's CPU kernels are vectorized for bfloat16 and float16 only, and in float32
  ran a 1536x384 product 20 to 60 times slower than the dense float32 matmul on the 2-core AVX2 box they
  were timed on, while in bfloat16 they beat the dense bfloat16 matmul at 16 and 256 tokens.

The kernel form depends on the device and dtype, so moving the module (`.to`, `.cuda()`, `.half()`)
forms it again from the codes. Scales are held in the model's dtype, as the kernels read them; the
bytes held are the bytes counted.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from vla_bridge.compress.int8_kernel import INT8_KERNEL_MAX_TOKENS, int8_weight_matmul
from vla_bridge.compress.kernels import triton_available
from vla_bridge.compress.quantize import INT4_MAX, NIBBLE_BITS, QuantizedWeight, pack_nibbles, unpack_nibbles

#: group sizes the int4 kernels accept, and the multiple of outputs each device's kernel takes
INT4_KERNEL_GROUPS = (32, 64, 128, 256)
INT4_KERNEL_ROWS = {"cpu": 16, "cuda": 8}
#: the int4 kernels' codes are offset by this: w = (c - 8) * scale + zero_f
INT4_KERNEL_OFFSET = 8
#: inner-K tiles of the packed layout: the CPU kernel's only one; on CUDA the largest dividing d_in / 16
INT4_INNER_K_TILES = {"cpu": (1,), "cuda": (8, 4, 2)}
INT4_K_TILE = 16
#: (pack, matmul) ops of the int4 kernel, per device type
INT4_OPS = {
    "cpu": ("_convert_weight_to_int4pack_for_cpu", "_weight_int4pack_mm_for_cpu"),
    "cuda": ("_convert_weight_to_int4pack", "_weight_int4pack_mm"),
}
INT8_OP = "_weight_int8pack_mm"
QUANT_KERNELS = ("int8pack", "int8triton", "int4pack", "unpacked")
#: model dtypes the kernels serve, per device type (float32 runs unpacked, see above)
INT8_DTYPES = {"cpu": (torch.bfloat16, torch.float16), "cuda": (torch.bfloat16, torch.float16)}
INT4_DTYPES = {"cpu": (torch.bfloat16, torch.float16), "cuda": (torch.bfloat16,)}
#: tinygemm's tensor-core kernel needs this compute capability
INT4_CUDA_CAPABILITY = (8, 0)


def has_kernel(op: str, device: torch.device) -> bool:
    """True where this torch build registers `aten::op` for the device (CPU wheels have no CUDA ones)."""
    key = {"cpu": "CPU", "cuda": "CUDA"}.get(device.type)
    return (
        key is not None
        and hasattr(torch, op)
        and torch._C._dispatch_has_kernel_for_dispatch_key(f"aten::{op}", key)
    )


def int4_inner_k_tiles(device: torch.device, dtype: torch.dtype, shape: tuple[int, int], group_size: int):
    """The packed layout's inner-K tiles where the int4 kernel runs this weight, else None."""
    d_out, d_in = shape
    kind = device.type
    if (
        dtype not in INT4_DTYPES.get(kind, ())
        or group_size not in INT4_KERNEL_GROUPS
        or d_out % INT4_KERNEL_ROWS[kind]
        or not all(has_kernel(op, device) for op in INT4_OPS[kind])
        or (kind == "cuda" and torch.cuda.get_device_capability(device) < INT4_CUDA_CAPABILITY)
    ):
        return None
    return next((t for t in INT4_INNER_K_TILES[kind] if d_in % (t * INT4_K_TILE) == 0), None)


def int8_kernel(device: torch.device, dtype: torch.dtype) -> str:
    """The form an int8 weight runs in on this device and dtype (module docstring: which and why)."""
    if dtype not in INT8_DTYPES.get(device.type, ()):
        return "unpacked"
    if device.type == "cuda":
        return "int8triton" if triton_available(device) else "unpacked"
    return "int8pack" if has_kernel(INT8_OP, device) else "unpacked"


class QuantWeight(nn.Module):
    """The codes, scales and zero points of one linear's weight, held as its kernel reads them."""

    def __init__(self, qw: QuantizedWeight, dtype: torch.dtype, device: torch.device) -> None:
        super().__init__()
        self.bits, self.group_size = qw.bits, qw.group_size
        self.out_features, self.in_features = qw.shape
        self.register_buffer("codes", None)
        self.register_buffer("scale", None)
        self.register_buffer("zero", None)
        self.register_buffer("scale_zeros", None)  # the int4 kernel's (groups, d_out, 2) table
        self._form(qw, dtype, torch.device(device))

    def _form(self, qw: QuantizedWeight, dtype: torch.dtype, device: torch.device) -> None:
        """Hold `qw` in the form of the kernel that runs it on this device and dtype."""
        self.dtype, self.device = dtype, device
        scale = qw.scale.to(device=device, dtype=dtype)
        self.codes = self.scale = self.zero = self.scale_zeros = None
        tiles = None if self.bits == 8 else int4_inner_k_tiles(device, dtype, qw.shape, self.group_size)
        if self.bits == 8:
            self.kernel = int8_kernel(device, dtype)
            self.codes, self.scale = qw.codes.to(device), scale
        elif tiles is not None:
            self.kernel = "int4pack"
            self.codes = _int4_pack(qw.codes.to(device), tiles)
            self.scale_zeros = _scale_zeros(scale, qw.zero.to(device))
        else:
            self.kernel = "unpacked"
            self.codes, self.scale, self.zero = pack_nibbles(qw.codes).to(device), scale, qw.zero.to(device)

    def _apply(self, fn, recurse: bool = True):
        """A move to another device or dtype forms the weight again for that device's kernel."""
        target = fn(torch.zeros((), dtype=self.dtype, device=self.device))
        if (target.device, target.dtype) == (self.device, self.dtype):
            return super()._apply(fn, recurse)
        qw = self.quantized()
        self._form(qw, target.dtype, target.device)
        return self

    def forward(self, x2: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
        """x2 W^T + bias for x2 (tokens, d_in); the bias goes into the kernels that take one."""
        if self.kernel == "int8triton":
            scale = self.scale.to(x2.dtype)
            if x2.shape[0] <= INT8_KERNEL_MAX_TOKENS:
                return int8_weight_matmul(x2, self.codes, scale, bias)
            return F.linear(x2, self.codes * scale[:, None], bias)  # dequantized in x2's dtype, one pass
        if self.kernel == "int8pack":
            y = torch._weight_int8pack_mm(x2, self.codes, self.scale.to(x2.dtype))
        elif self.kernel == "int4pack":
            y = _int4_mm(x2, self.codes, self.group_size, self.scale_zeros.to(x2.dtype))
        else:
            y = F.linear(x2, self.dequantize(x2.dtype))
        return y if bias is None else y + bias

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
        codes = _int4_mm(eye, self.codes, self.group_size, unit).T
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


def _int4_pack(codes: torch.Tensor, inner_k_tiles: int) -> torch.Tensor:
    """uint8 codes (d_out, d_in) in the int4 kernel's packed layout for their device. The CPU packer
    takes int32 codes; the CUDA one bytes of two codes, the even input in the high nibble."""
    pack = getattr(torch, INT4_OPS[codes.device.type][0])
    if codes.device.type == "cpu":
        return pack(codes.to(torch.int32), inner_k_tiles)
    c = codes.to(torch.uint8)
    return pack(((c[:, 0::2] << NIBBLE_BITS) | c[:, 1::2]).contiguous(), inner_k_tiles)


def _int4_mm(x2: torch.Tensor, packed: torch.Tensor, group_size: int, scale_zeros: torch.Tensor):
    return getattr(torch, INT4_OPS[x2.device.type][1])(x2, packed, group_size, scale_zeros)


def _scale_zeros(scale: torch.Tensor, zero: torch.Tensor) -> torch.Tensor:
    """The int4 kernel's (groups, d_out, 2) table: scale and zero_f = (8 - zero point) * scale, so that
    (c - 8) * scale + zero_f = (c - zero point) * scale; computed in float32, held in `scale`'s dtype."""
    zero_f = (INT4_KERNEL_OFFSET - zero.float()) * scale.float()
    return torch.stack([scale.T, zero_f.T.to(scale.dtype)], dim=-1).contiguous()
