"""`compress_`: apply a whole variant to a model in place (in the style of torchao's `quantize_`).

Per selected linear: prune (magnitude / Wanda / SparseGPT), quantize (int8 / int4, round to nearest or
GPTQ), correct what those left (GLUESTICK / EoRA, uniform rank or per-layer ranks under the uniform rank's
byte budget) or replace by plain SVD factors, and swap in a `CompressedLinear`. On CUDA, 2:4 fp16/bf16
weights go to cuSPARSELt; quantized weights run in their kernels' forms (quant_kernels.py).

In the block-sequential procedure, activations propagate through the pruned blocks (Wanda's
procedure); corrections are attached when a block is done for uniform ranks, after all blocks for
budgeted ranks (the allocation needs every layer's spectrum).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import torch
from torch import nn

from vla_bridge.compress.calibration import (
    FeatureStats,
    Forward,
    StatsRecorder,
    capture_block_inputs,
    default_forward,
    replay_block,
    run_calibration,
)
from vla_bridge.compress.correct import (
    LowRank,
    Solver,
    SpectrumError,
    allocate_ranks,
    eora,
    gluestick,
    weight_error_curve,
)
from vla_bridge.compress.fingerprint import model_fingerprint
from vla_bridge.compress.memory import MemoryReport, memory_report
from vla_bridge.compress.modules import (
    FACTOR_ALIGN,
    FLOAT_FACTOR_DTYPES,
    SPARSE_KERNEL_DTYPES,
    CompressedLinear,
    sparse_kernel_available,
)
from vla_bridge.compress.prune import check_nm, prune_magnitude, prune_sparsegpt, prune_wanda
from vla_bridge.compress.quantize import check_group, quantize
from vla_bridge.compress.selection import block_lists, block_of, family_summary, select_linears
from vla_bridge.compress.spec import TWO_FOUR, VariantConfig, parse_variant

#: budgeted variants keep up to this many times the uniform rank per layer as candidates
BUDGET_RANK_CAP = 4
#: bytes of one int8 factor scale (float32, one per rank column)
INT8_SCALE_BYTES = 4


@dataclass(frozen=True)
class LayerRecord:
    """What was done to one linear; the weight error is ||W - W_q - A B^T|| / ||W||, W_q the pruned and
    quantized weight as it runs, before any quantization of the factors."""

    name: str
    shape: tuple[int, int]
    rank: int
    calibration_tokens: int
    relative_weight_error: float
    solver_error: SpectrumError | None = None


@dataclass
class CompressionReport:
    variant: str
    base_fingerprint: str
    procedure: str
    calibration_batches: int
    solver: str
    layers: list[LayerRecord] = field(default_factory=list)
    prune_seconds: float = 0.0
    prime_seconds: float = 0.0
    quantize_seconds: float = 0.0
    memory: MemoryReport | None = None
    #: the model family whose presets applied (None: none fits), and the linears each preset selects there
    family: str | None = None
    preset_linears: dict[str, int] = field(default_factory=dict)

    @property
    def ranks(self) -> dict[str, int]:
        return {layer.name: layer.rank for layer in self.layers}

    def calibration_summary(self) -> dict[str, Any]:
        tokens = [layer.calibration_tokens for layer in self.layers]
        return {
            "procedure": self.procedure,
            "batches": self.calibration_batches,
            "tokens_per_layer_min": min(tokens, default=0),
            "tokens_per_layer_max": max(tokens, default=0),
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "variant": self.variant,
            "base_fingerprint": self.base_fingerprint,
            "solver": self.solver,
            "family": self.family,
            "preset_linears": self.preset_linears,
            "calibration": self.calibration_summary(),
            "prune_seconds": self.prune_seconds,
            "prime_seconds": self.prime_seconds,
            "quantize_seconds": self.quantize_seconds,
            "layers": [asdict(layer) for layer in self.layers],
            "memory": None if self.memory is None else self.memory.to_dict(),
        }


def factor_bytes_per_rank(d_out: int, d_in: int, factor_dtype: str, native: torch.dtype) -> int:
    """Bytes one rank of A and B costs in the stored dtype (int8 adds its scale)."""
    if factor_dtype == "int8":
        return d_out + d_in + INT8_SCALE_BYTES
    dtype = native if factor_dtype == "native" else FLOAT_FACTOR_DTYPES[factor_dtype]
    return (d_out + d_in) * torch.empty((), dtype=dtype).element_size()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


class _Compressor:
    """Holds a variant's settings; `layer` compresses one linear, `finish` allocates budgets."""

    def __init__(
        self,
        config: VariantConfig,
        solver: Solver,
        svd_dtype: torch.dtype,
        sparse_kernel: bool | None,
        error_sample: set[str],
    ) -> None:
        self.config = config
        self.solver = solver
        self.svd_dtype = svd_dtype
        self.sparse_kernel = sparse_kernel
        self.error_sample = error_sample
        self.records: dict[str, LayerRecord] = {}
        self.candidates: dict[str, tuple[CompressedLinear, LowRank, torch.Tensor]] = {}
        self.prune_seconds = 0.0
        self.prime_seconds = 0.0
        self.quantize_seconds = 0.0
        self.native_dtype: torch.dtype | None = None

    @property
    def candidate_rank(self) -> int:
        corr = self.config.correction
        return corr.rank * BUDGET_RANK_CAP if corr.budget else corr.rank

    def _prune(self, name: str, weight: torch.Tensor, stats: FeatureStats | None) -> torch.Tensor:
        prune = self.config.prune
        if prune.method == "magnitude":
            pruned = prune_magnitude(weight, prune.pattern)
        elif prune.method == "wanda":
            pruned = prune_wanda(weight, stats.sq_sum, prune.pattern)
        else:
            pruned = prune_sparsegpt(weight, stats.xtx, prune.pattern)
        if prune.pattern.is_nm and not check_nm(pruned, prune.pattern.n, prune.pattern.m):
            raise AssertionError(f"layer {name}: pruned weight is not {prune.pattern.to_spec()}")
        return pruned

    def _quantize(self, name: str, module: CompressedLinear, weight: torch.Tensor, stats) -> None:
        """Replace the module's (pruned) weight by its quantized form, zeros kept."""
        quant = self.config.quant
        source = weight if module.weight is None else module.weight
        keep = None if self.config.prune is None else source != 0
        hessian = None if stats is None or stats.xtx is None else stats.xtx
        if quant.needs_hessian and hessian is None:
            raise ValueError(f"layer {name}: {quant.to_spec()} needs calibration inputs (X^T X)")
        start = time.perf_counter()
        module.set_quantized(quantize(source, quant, hessian, keep), weight.dtype)
        _sync(weight.device)
        self.quantize_seconds += time.perf_counter() - start

    def layer(self, name: str, linear: nn.Linear, stats: FeatureStats | None) -> CompressedLinear:
        weight = linear.weight.detach()
        device = weight.device
        self.native_dtype = weight.dtype
        prune, corr = self.config.prune, self.config.correction
        pruned = None
        if self.config.quant is not None:
            check_group(linear.in_features, self.config.quant, name, self.config.to_spec())
        if prune is not None:
            if prune.pattern.is_nm and linear.in_features % prune.pattern.m:
                raise ValueError(
                    f"layer {name}: in_features {linear.in_features} is not a multiple of M={prune.pattern.m}"
                )
            start = time.perf_counter()
            pruned = self._prune(name, weight, stats)
            _sync(device)
            self.prune_seconds += time.perf_counter() - start
        module = CompressedLinear.from_linear(linear, pruned, None if prune is None else prune.pattern)
        if self.config.quant is not None:
            self._quantize(name, module, weight, stats)
            pruned = module.dense_weight()
        weight_norm = torch.linalg.matrix_norm(weight.float()).clamp_min(1e-30).item()
        gap = weight.float() if pruned is None else weight.float() - pruned.float()
        shape = (linear.out_features, linear.in_features)
        tokens = 0 if stats is None else stats.n_tokens
        if corr is None:
            error = torch.linalg.matrix_norm(gap).item() / weight_norm
            self.records[name] = LayerRecord(name, shape, 0, tokens, error)
        else:
            start = time.perf_counter()
            check = name in self.error_sample
            if corr.method == "eora":
                factors = eora(
                    gap, stats.covariance(), self.candidate_rank, self.solver, self.svd_dtype, check
                )
            else:
                factors = gluestick(gap, self.candidate_rank, self.solver, self.svd_dtype, check)
            _sync(device)
            self.prime_seconds += time.perf_counter() - start
            curve = weight_error_curve(gap, factors) / weight_norm
            rank = min(corr.rank, factors.rank)
            self.records[name] = LayerRecord(
                name, shape, rank, tokens, curve[rank].item(), factors.solver_error
            )
            if corr.budget:
                self.candidates[name] = (module, factors, curve)
            else:
                module.set_factors(factors, corr.factor_dtype, weight.dtype)
        if self._use_kernel(module):
            module.enable_sparse_kernel()
        return module

    def _use_kernel(self, module: CompressedLinear) -> bool:
        eligible = (
            module.weight is not None
            and module.pattern == TWO_FOUR
            and module.weight.dtype in SPARSE_KERNEL_DTYPES
            and sparse_kernel_available(module.weight.device)
        )
        if self.sparse_kernel and not eligible:
            raise ValueError(
                "sparse_kernel=True needs 2:4 fp16/bf16 weights on a CUDA device with cuSPARSELt"
            )
        return eligible if self.sparse_kernel is None else self.sparse_kernel

    def finish(self) -> None:
        """Budgeted variants: choose per-layer ranks under the uniform rank's bytes, then store factors."""
        corr = self.config.correction
        if not self.candidates:
            return
        costs = {}
        budget = 0.0
        for name, (module, _, _) in self.candidates.items():
            costs[name] = factor_bytes_per_rank(
                module.out_features, module.in_features, corr.factor_dtype, module.compute_dtype
            )
            uniform = min(corr.rank, module.in_features, module.out_features)
            budget += costs[name] * (uniform + (-uniform) % FACTOR_ALIGN)  # as the uniform rank is stored
        candidates = {n: f for n, (_, f, _) in self.candidates.items()}
        ranks = allocate_ranks(candidates, costs, budget, align=FACTOR_ALIGN)
        native = self.native_dtype
        for name, (module, factors, curve) in self.candidates.items():
            module.set_factors(factors.truncate(ranks[name]), corr.factor_dtype, native)
            self.records[name] = replace(
                self.records[name], rank=ranks[name], relative_weight_error=curve[ranks[name]].item()
            )
        self.candidates = {}


def _error_sample(names: Sequence[str], count: int) -> set[str]:
    if count <= 0 or not names:
        return set()
    step = max(len(names) / count, 1.0)
    return {names[int(i * step)] for i in range(min(count, len(names)))}


def _one_pass(
    model: nn.Module,
    targets: Mapping[str, nn.Linear],
    batches: list[Any] | None,
    forward: Forward,
    covariance: bool,
    compressor: _Compressor,
) -> None:
    stats: dict[str, FeatureStats] = {}
    if batches is not None:
        with StatsRecorder(targets, covariance) as recorder:
            run_calibration(model, batches, forward)
        stats = recorder.stats
    for name, linear in targets.items():
        if batches is not None and name not in stats:
            raise ValueError(
                f"layer {name}: received no input during calibration (is it on the forward path?)"
            )
        model.set_submodule(name, compressor.layer(name, linear, stats.get(name)))


def _block_sequential(
    model: nn.Module,
    targets: Mapping[str, nn.Linear],
    batches: list[Any],
    forward: Forward,
    covariance: bool,
    compressor: _Compressor,
) -> None:
    lists = block_lists(model)
    by_block: dict[str, dict[int, dict[str, nn.Linear]]] = {}
    loose: dict[str, nn.Linear] = {}
    for name, linear in targets.items():
        ref = block_of(name, lists)
        if ref is None:
            loose[name] = linear
        else:
            by_block.setdefault(ref.list_name, {}).setdefault(ref.index, {})[name] = linear
    for list_name, blocks in by_block.items():
        module_list = lists[list_name]
        inputs = capture_block_inputs(model, module_list[0], batches, forward)
        last = max(blocks)
        for index in range(last + 1):
            block = module_list[index]
            if index in blocks:
                with StatsRecorder(blocks[index], covariance) as recorder:
                    replay_block(block, inputs)
                for name, linear in blocks[index].items():
                    if name not in recorder.stats:
                        raise ValueError(f"layer {name}: received no input when its block was replayed")
                    model.set_submodule(name, compressor.layer(name, linear, recorder.stats[name]))
            if index < last:
                inputs = replay_block(block, inputs)
    if loose:
        _one_pass(model, loose, batches, forward, covariance, compressor)


def compress_(
    model: nn.Module,
    variant: str | VariantConfig,
    calibration: Iterable[Any] | None = None,
    forward: Forward | None = None,
    *,
    include: Sequence[str] = (),
    exclude: Sequence[str] = (),
    family: str | None = None,
    sequential: bool = False,
    solver: Solver = "svd",
    svd_dtype: torch.dtype = torch.float32,
    sparse_kernel: bool | None = None,
    error_sample_layers: int = 4,
) -> CompressionReport:
    """Compress `model` in place to `variant` and report what was done.

    `calibration`: model inputs (dicts as a HF processor returns, or tensors), needed by Wanda, SparseGPT
    and EoRA; `forward(model, batch)` runs one (default `model(**batch)`). `sequential` selects Wanda's
    block-sequential procedure. `solver="randomized"` measures its error against the exact spectrum on
    `error_sample_layers` layers. `sparse_kernel=None` uses cuSPARSELt wherever it applies. `family`
    names the model family whose presets apply, instead of detecting it (a spec's `@FAMILY.PRESET` wins).
    """
    config = parse_variant(variant) if isinstance(variant, str) else variant
    fingerprint = model_fingerprint(model)
    gptq = config.quant is not None and config.quant.needs_hessian
    eora_cov = config.correction is not None and config.correction.needs_covariance
    needs_stats = (config.prune is not None and config.prune.method != "magnitude") or eora_cov or gptq
    covariance = (config.prune is not None and config.prune.method == "sparsegpt") or eora_cov or gptq
    if needs_stats and calibration is None:
        raise ValueError(f"variant {config.to_spec()!r} needs calibration inputs")
    batches = list(calibration) if needs_stats else None
    procedure = "none" if not needs_stats else "block-sequential" if sequential else "one-pass"
    report = CompressionReport(config.to_spec(), fingerprint, procedure, len(batches or ()), solver)
    summary = family_summary(model, config.selection.family or family)
    report.family, report.preset_linears = summary.family, summary.preset_linears
    if config.is_dense:
        report.memory = memory_report(model)
        return report
    targets = select_linears(model, config.selection, include=include, exclude=exclude, family=family)
    sample = _error_sample(list(targets), error_sample_layers) if solver == "randomized" else set()
    compressor = _Compressor(config, solver, svd_dtype, sparse_kernel, sample)
    forward = forward or default_forward
    with torch.no_grad():
        if sequential and needs_stats:
            _block_sequential(model, targets, batches, forward, covariance, compressor)
        else:
            _one_pass(model, targets, batches, forward, covariance, compressor)
        compressor.finish()
    report.layers = [compressor.records[name] for name in targets]
    report.prune_seconds = compressor.prune_seconds
    report.prime_seconds = compressor.prime_seconds
    report.quantize_seconds = compressor.quantize_seconds
    report.memory = memory_report(model)
    return report
