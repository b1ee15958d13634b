"""Quantizing one weight matrix: round to nearest or GPTQ, int8 per output channel or int4 per group.

int8 is symmetric: code c in [-127, 127], w = c * scale[row]. int4 is asymmetric per group of
`group_size` consecutive inputs of a row: code c in [0, 15], w = (c - zero) * scale with an integer zero
point, so that 0 is represented exactly and a pruned weight keeps its zeros. Each group's range holds
0 (as GPTQ's quantizer does).

GPTQ (Frantar et al., 2022, IST-DASLab/gptq) rounds column by column and spreads each column's rounding
error over the columns not yet rounded through the inverse Hessian of the layer's inputs, as SparseGPT
does for pruning; with a `keep` mask (a pruned weight) the dropped weights are held at zero and their
error is spread too.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from vla_bridge.compress.correct import INT8_MAX
from vla_bridge.compress.prune import SPARSEGPT_BLOCK, SPARSEGPT_DAMP, inverse_hessian_factor
from vla_bridge.compress.spec import QuantConfig

INT4_MAX = 15
#: int4 codes held two to a byte, the even input in the low nibble
NIBBLE_BITS = 4


@dataclass(frozen=True)
class QuantizedWeight:
    """Codes (one per weight: int8 for int8, uint8 0..15 for int4), float32 scales, int4 zero points.

    `scale` is (d_out,) for int8 and (d_out, d_in / group_size) for int4, like `zero` (uint8).
    """

    codes: torch.Tensor
    scale: torch.Tensor
    zero: torch.Tensor | None
    bits: int
    group_size: int | None

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.codes.shape)

    def dequantize(self, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        if self.bits == 8:
            return (self.codes.float() * self.scale.float()[:, None]).to(dtype)
        g = self.group_size
        scale = self.scale.float().repeat_interleave(g, dim=1)
        zero = self.zero.float().repeat_interleave(g, dim=1)
        return ((self.codes.float() - zero) * scale).to(dtype)


def check_group(d_in: int, config: QuantConfig, layer: str, variant: str) -> None:
    """Refuse a group size that does not divide the layer's input width, naming variant and layer."""
    if config.group_size is not None and d_in % config.group_size:
        raise ValueError(
            f"variant {variant!r}, layer {layer}: group size {config.group_size} does not divide its "
            f"input width {d_in}"
        )


def _params(w: torch.Tensor, bits: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Scale (and int4 zero point) of each row of `w` (rows, n), from its range including 0."""
    if bits == 8:
        return (w.abs().amax(dim=1) / INT8_MAX).clamp_min(1e-12), None
    low, high = w.amin(dim=1).clamp_max(0.0), w.amax(dim=1).clamp_min(0.0)
    scale = ((high - low) / INT4_MAX).clamp_min(1e-12)
    return scale, torch.round(-low / scale).clamp(0, INT4_MAX)


def _codes(w: torch.Tensor, scale: torch.Tensor, zero: torch.Tensor | None, bits: int) -> torch.Tensor:
    """Codes of `w` (rows, n) for per-row `scale` (and `zero`), as floats."""
    if bits == 8:
        return torch.round(w / scale[:, None]).clamp(-INT8_MAX, INT8_MAX)
    return torch.round(w / scale[:, None] + zero[:, None]).clamp(0, INT4_MAX)


def _dequant(codes: torch.Tensor, scale: torch.Tensor, zero: torch.Tensor | None) -> torch.Tensor:
    return codes * scale[:, None] if zero is None else (codes - zero[:, None]) * scale[:, None]


def _assemble(codes: torch.Tensor, scale: torch.Tensor, zero: torch.Tensor | None, config: QuantConfig):
    dtype = torch.int8 if config.bits == 8 else torch.uint8
    return QuantizedWeight(
        codes.to(dtype).contiguous(),
        scale.float().contiguous(),
        None if zero is None else zero.to(torch.uint8).contiguous(),
        config.bits,
        config.group_size,
    )


def quantize_rtn(weight: torch.Tensor, config: QuantConfig) -> QuantizedWeight:
    """Round to nearest; zeros of `weight` stay exact zeros."""
    w = weight.float()
    d_out, d_in = w.shape
    if config.bits == 8:
        scale, zero = _params(w, 8)
        return _assemble(_codes(w, scale, None, 8), scale, None, config)
    groups = w.reshape(-1, config.group_size)
    scale, zero = _params(groups, 4)
    codes = _codes(groups, scale, zero, 4).reshape(d_out, d_in)
    n_groups = d_in // config.group_size
    return _assemble(codes, scale.reshape(d_out, n_groups), zero.reshape(d_out, n_groups), config)


def quantize_gptq(
    weight: torch.Tensor,
    hessian: torch.Tensor,
    config: QuantConfig,
    keep: torch.Tensor | None = None,
    *,
    damp: float = SPARSEGPT_DAMP,
) -> QuantizedWeight:
    """GPTQ of `weight` (d_out, d_in) for `hessian` = X^T X of its calibration inputs (any positive
    scale); `keep` (bool, like `weight`) holds pruned weights at exact zero."""
    w = weight.float().clone()
    d_out, d_in = w.shape
    mask = torch.ones_like(w, dtype=torch.bool) if keep is None else keep.bool()
    w[:, torch.diag(hessian) == 0] = 0.0
    w = w * mask
    hinv = inverse_hessian_factor(hessian.float(), damp)
    group = config.group_size
    block = SPARSEGPT_BLOCK if group is None else group * max(1, SPARSEGPT_BLOCK // group)
    codes = torch.zeros_like(w)
    scales, zeros = [], []
    scale, zero = _params(w, 8) if config.bits == 8 else (None, None)
    for i1 in range(0, d_in, block):
        i2 = min(i1 + block, d_in)
        w1, err1, hinv1 = w[:, i1:i2].clone(), torch.zeros(d_out, i2 - i1), hinv[i1:i2, i1:i2]
        for i in range(i2 - i1):
            if group is not None and i % group == 0:  # a group never straddles a block
                scale, zero = _params(w1[:, i : i + group] * mask[:, i1 + i : i1 + i + group], 4)
                scales.append(scale)
                zeros.append(zero)
            col = w1[:, i]
            code = _codes(col[:, None], scale, zero, config.bits)[:, 0]
            code = torch.where(mask[:, i1 + i], code, 0.0 if zero is None else zero)  # dropped: exact 0
            codes[:, i1 + i] = code
            err = (col - _dequant(code[:, None], scale, zero)[:, 0]) / hinv1[i, i]
            w1[:, i:] -= err[:, None] * hinv1[i, i:][None, :]
            err1[:, i] = err
        w[:, i2:] -= err1 @ hinv[i1:i2, i2:]
    if group is None:
        return _assemble(codes, scale, None, config)
    return _assemble(codes, torch.stack(scales, 1), torch.stack(zeros, 1), config)


def quantize(
    weight: torch.Tensor, config: QuantConfig, hessian: torch.Tensor | None, keep: torch.Tensor | None
) -> QuantizedWeight:
    """The variant's quantizer: GPTQ (needs `hessian`) or round to nearest."""
    if config.needs_hessian:
        return quantize_gptq(weight, hessian, config, keep)
    return quantize_rtn(weight, config)


def pack_nibbles(codes: torch.Tensor) -> torch.Tensor:
    """int4 codes (d_out, d_in) two to a byte (d_out, d_in / 2), the even input in the low nibble."""
    c = codes.to(torch.uint8)
    return (c[:, 0::2] | (c[:, 1::2] << NIBBLE_BITS)).contiguous()


def unpack_nibbles(packed: torch.Tensor) -> torch.Tensor:
    """`pack_nibbles` undone: uint8 codes (d_out, 2 * packed width)."""
    low, high = packed & INT4_MAX, packed >> NIBBLE_BITS
    return torch.stack([low, high], dim=-1).reshape(packed.shape[0], -1)
