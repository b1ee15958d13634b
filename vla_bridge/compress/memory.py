"""Memory accounting of a (compressed) model: dense bytes, 2:4 bytes, correction bytes, measured peak.

A 2:4 weight is stored as its kept half plus 2 bits of position metadata per kept value: 0.5625 of the
dense bytes in 16 bits (what cuSPARSELt's form and ours hold, measured from their tensors when they
exist), 0.53 in 32 bits. It is counted so on every device, also where a masked dense weight stands in
for the kernel, so that memory figures describe the variant, not the machine. Other patterns (4:8,
unstructured) have no packed format here and count as their masked dense bytes. A quantized weight counts
the bytes of its tensors as held (codes, scales, zero points), pruned or not.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from vla_bridge.compress.modules import CompressedLinear, SharedLowRankInput
from vla_bridge.compress.quant_kernels import QuantWeight
from vla_bridge.compress.spec import TWO_FOUR

#: bits of 2:4 position metadata per kept value
METADATA_BITS_PER_KEPT = 2


def two_four_bytes(d_out: int, d_in: int, element_bytes: int) -> int:
    """Bytes of a 2:4 compressed (d_out, d_in) weight: half the values plus their metadata."""
    kept = d_out * d_in // 2
    return kept * element_bytes + kept * METADATA_BITS_PER_KEPT // 8


def _nbytes(t: torch.Tensor | None) -> int:
    return 0 if t is None else t.numel() * t.element_size()


@dataclass(frozen=True)
class LayerMemory:
    dense_bytes: int
    weight_bytes: int
    correction_bytes: int


def layer_memory(module: CompressedLinear) -> LayerMemory:
    ref = next((t for t in (module.weight, module.packed, module.values) if t is not None), None)
    dtype = ref.dtype if ref is not None else module.compute_dtype
    element = torch.empty((), dtype=dtype).element_size()
    dense = module.out_features * module.in_features * element + _nbytes(module.bias)
    if module.quant is not None:
        weight = sum(_nbytes(t) for t in module.quant.buffers())
    elif module.packed is not None:
        weight = _nbytes(module.packed)
    elif module.values is not None:
        weight = _nbytes(module.values) + _nbytes(module.meta)
    elif module.weight is None:
        weight = 0
    elif module.pattern == TWO_FOUR:
        weight = two_four_bytes(module.out_features, module.in_features, element)
    else:
        weight = _nbytes(module.weight)
    correction = _nbytes(module.a) + _nbytes(module.b_factor()) + _nbytes(module.scale)
    return LayerMemory(dense, weight + _nbytes(module.bias), correction)


@dataclass(frozen=True)
class MemoryReport:
    """Bytes of the compressed linears (as dense, as stored), their corrections, and everything else."""

    linear_dense_bytes: int
    linear_weight_bytes: int
    correction_bytes: int
    other_bytes: int
    peak_bytes: int | None = None

    @property
    def dense_total_bytes(self) -> int:
        return self.linear_dense_bytes + self.other_bytes

    @property
    def total_bytes(self) -> int:
        return self.linear_weight_bytes + self.correction_bytes + self.other_bytes

    @property
    def ratio(self) -> float:
        """Total over the dense model's bytes."""
        return self.total_bytes / self.dense_total_bytes

    def to_dict(self) -> dict[str, Any]:
        return {
            **asdict(self),
            "dense_total_bytes": self.dense_total_bytes,
            "total_bytes": self.total_bytes,
            "ratio": self.ratio,
        }


def memory_report(model: nn.Module, peak_bytes: int | None = None) -> MemoryReport:
    dense = weight = correction = other = 0
    for module in model.modules():
        if isinstance(module, CompressedLinear):
            mem = layer_memory(module)
            dense += mem.dense_bytes
            weight += mem.weight_bytes
            correction += mem.correction_bytes
        elif not isinstance(module, (SharedLowRankInput, QuantWeight)):
            tensors = [*module.parameters(recurse=False), *module.buffers(recurse=False)]
            other += sum(_nbytes(t) for t in tensors)
    return MemoryReport(dense, weight, correction, other, peak_bytes)


def measure_peak_bytes(fn: Callable[[], Any], device: torch.device) -> tuple[Any, int | None]:
    """Run `fn`; on CUDA also return the peak bytes allocated during it (None elsewhere: not tracked)."""
    if device.type != "cuda":
        return fn(), None
    torch.cuda.synchronize(device)
    torch.cuda.reset_peak_memory_stats(device)
    result = fn()
    torch.cuda.synchronize(device)
    return result, torch.cuda.max_memory_allocated(device)
