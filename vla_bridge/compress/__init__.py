"""Compression toolkit for any PyTorch model: pruning, GLUESTICK and stronger low-rank corrections.

report = compress_(model, "wanda-2:4+gluestick-64", calibration=batches)
save_variant(model, "out/variant.safetensors", report)

The names below load on first use, so reading a variant spec (`parse_variant`, `compress.spec`) imports
no torch: a run's report or start check after its episodes have opened a GL context must not bring in
Triton, whose bundled LLVM crashes the process beside Mesa's.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "CompressionReport": "apply",
    "LayerRecord": "apply",
    "compress_": "apply",
    "VariantFileError": "io",
    "load_variant": "io",
    "save_variant": "io",
    "MemoryReport": "memory",
    "memory_report": "memory",
    "CompressedLinear": "modules",
    "share_low_rank_inputs": "modules",
    "tune_sparse_kernels": "modules",
    "use_fused_decode": "modules",
    "use_sparse_kernel": "modules",
    "check_nm": "prune",
    "select_linears": "selection",
    "SpecError": "spec",
    "VariantConfig": "spec",
    "parse_variant": "spec",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{_EXPORTS[name]}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return __all__
