"""Compression toolkit for any PyTorch model: pruning, GLUESTICK and stronger low-rank corrections.

report = compress_(model, "wanda-2:4+gluestick-64", calibration=batches)
save_variant(model, "out/variant.safetensors", report)
"""

from vla_bridge.compress.apply import CompressionReport, LayerRecord, compress_
from vla_bridge.compress.io import VariantFileError, load_variant, save_variant
from vla_bridge.compress.memory import MemoryReport, memory_report
from vla_bridge.compress.modules import (
    CompressedLinear,
    share_low_rank_inputs,
    tune_sparse_kernels,
    use_sparse_kernel,
)
from vla_bridge.compress.prune import check_nm
from vla_bridge.compress.selection import select_linears
from vla_bridge.compress.spec import SpecError, VariantConfig, parse_variant

__all__ = [
    "CompressedLinear",
    "CompressionReport",
    "LayerRecord",
    "MemoryReport",
    "SpecError",
    "VariantConfig",
    "VariantFileError",
    "check_nm",
    "compress_",
    "load_variant",
    "memory_report",
    "parse_variant",
    "save_variant",
    "select_linears",
    "share_low_rank_inputs",
    "tune_sparse_kernels",
    "use_sparse_kernel",
]
