"""Benchmark of 2:4 + GLUESTICK on a LLaMA-2-7B-shaped decoder stack (random weights, no download).

    python -m bench.compress [--device cuda|cpu] [--quick] [--json PATH] [--kernels cusparselt,triton]

Variants, built through `compress_` layer by layer: dense; 2:4; 2:4 + GLUESTICK-r (fp16 factors, q/k/v
and gate/up sharing one B); the same with int8 factors. On CUDA each sparse variant is timed in both
kernel forms: cuSPARSELt (cached compressed weight) and ours (Triton: a fused GEMV at decode,
decompression + cuBLAS at prefill); the headline ratios come from the form that decodes faster. In ours the
glued variants decode with their whole correction fused into the GEMV, and are timed again with it unfused
(x B by cuBLAS first: `decode_ratio_unfused`); `glued_kernels` times one glued linear of each shape both
ways, and dense, at 1, 4 and 16 tokens, with the largest relative errors against its float32 maths. Prefill of
2,048 tokens and decode of 32 tokens (KV cache, batch 1), each replayed as a CUDA graph so that kernel
time, not launch and plan-building overhead, is compared. Priming (the SVDs of all 224 linears) is timed
for the exact solver (`gram`: eigh of the Gram matrix) and the randomized one, whose error against the
exact spectrum is measured on sampled layers; `torch.linalg.svd` is timed on one block for reference.

On the CPU the same runs for a small stack in bfloat16, eagerly, with a masked dense weight (no sparse
kernel): its memory figures are the accounting, not a measurement.
"""

from __future__ import annotations

import argparse
import copy
import functools
import json
import statistics
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn

from bench.entry import description
from scenes.errors import InputError
from vla_bridge.compress import CompressionReport, compress_, memory_report, share_low_rank_inputs
from vla_bridge.compress.correct import LowRank
from vla_bridge.compress.kernels import (
    GEMV_MAX_TOKENS,
    GluedScratch,
    decompress_two_four,
    gemv_two_four,
    glued_gemv_two_four,
    pack_two_four,
)
from vla_bridge.compress.modules import (
    TOKEN_PAD,
    CompressedLinear,
    search_alg_id,
    sparse_kernel_available,
    sparse_linear,
    tune_sparse_kernels,
    use_fused_decode,
    use_sparse_kernel,
)
from vla_bridge.compress.spec import TWO_FOUR
from vla_bridge.compress.timing import cuda_graph

WEIGHT_STD = 0.02


@dataclass(frozen=True)
class StackShape:
    d_model: int
    d_ff: int
    n_layers: int
    n_heads: int
    prefill_tokens: int
    decode_tokens: int
    rank: int


SHAPES = {
    ("cuda", False): StackShape(4096, 11008, 32, 32, 2048, 32, 500),
    ("cuda", True): StackShape(4096, 11008, 2, 32, 2048, 32, 500),
    ("cpu", False): StackShape(512, 1376, 4, 8, 256, 8, 64),
    ("cpu", True): StackShape(256, 688, 2, 4, 64, 4, 32),
}


class DecoderLayer(nn.Module):
    """LLaMA block shape (RMSNorm, q/k/v/o, SwiGLU MLP) with a static KV cache; no RoPE (timing only)."""

    def __init__(self, shape: StackShape, dtype: torch.dtype, device: torch.device, seed: int) -> None:
        super().__init__()
        d, f = shape.d_model, shape.d_ff
        self.n_heads = shape.n_heads
        self.norm1 = nn.RMSNorm(d, device=device, dtype=dtype)
        self.norm2 = nn.RMSNorm(d, device=device, dtype=dtype)
        sizes = {"q_proj": (d, d), "k_proj": (d, d), "v_proj": (d, d), "o_proj": (d, d)}
        sizes |= {"gate_proj": (d, f), "up_proj": (d, f), "down_proj": (f, d)}
        gen = torch.Generator(device=device).manual_seed(seed)
        for name, (d_in, d_out) in sizes.items():
            linear = nn.Linear(d_in, d_out, bias=False, device=device, dtype=dtype)
            with torch.no_grad():
                linear.weight.normal_(0.0, WEIGHT_STD, generator=gen)
            self.add_module(name, linear)

    def forward(self, x, k_cache, v_cache, pos, visible):
        batch, tokens, d = x.shape
        heads = lambda t: t.view(batch, tokens, self.n_heads, -1).transpose(1, 2)  # noqa: E731
        h = self.norm1(x)
        q, k, v = heads(self.q_proj(h)), heads(self.k_proj(h)), heads(self.v_proj(h))
        k_cache.index_copy_(2, pos, k)
        v_cache.index_copy_(2, pos, v)
        attn = F.scaled_dot_product_attention(q, k_cache, v_cache, attn_mask=visible)
        x = x + self.o_proj(attn.transpose(1, 2).reshape(batch, tokens, d))
        h = self.norm2(x)
        return x + self.down_proj(F.silu(self.gate_proj(h)) * self.up_proj(h))


class Stack:
    """Runs a list of layers over shared static caches and inputs (one per run kind)."""

    def __init__(self, shape: StackShape, dtype: torch.dtype, device: torch.device) -> None:
        self.shape = shape
        length = shape.prefill_tokens + shape.decode_tokens
        head_dim = shape.d_model // shape.n_heads
        cache = (1, shape.n_heads, length, head_dim)
        self.k = [torch.zeros(cache, device=device, dtype=dtype) for _ in range(shape.n_layers)]
        self.v = [torch.zeros(cache, device=device, dtype=dtype) for _ in range(shape.n_layers)]
        self.positions = torch.arange(length, device=device)
        gen = torch.Generator(device=device).manual_seed(1234)
        self.prefill_x = torch.randn(
            1, shape.prefill_tokens, shape.d_model, device=device, dtype=dtype, generator=gen
        )
        self.decode_x = torch.randn(1, 1, shape.d_model, device=device, dtype=dtype, generator=gen)
        self.prefill_pos = torch.arange(shape.prefill_tokens, device=device)
        self.decode_pos = torch.tensor([shape.prefill_tokens], device=device)

    def cache_bytes(self) -> int:
        return sum(t.numel() * t.element_size() for t in self.k + self.v)

    def _run(self, layers: nn.ModuleList, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        visible = self.positions.unsqueeze(0) <= pos.unsqueeze(1)
        for layer, k, v in zip(layers, self.k, self.v, strict=True):
            x = layer(x, k, v, pos, visible)
        return x

    def prefill(self, layers: nn.ModuleList) -> torch.Tensor:
        return self._run(layers, self.prefill_x, self.prefill_pos)

    def decode_step(self, layers: nn.ModuleList) -> torch.Tensor:
        return self._run(layers, self.decode_x, self.decode_pos)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_seconds(run: Callable[[], None], device: torch.device, reps: int) -> float:
    times = []
    for _ in range(reps):
        _sync(device)
        start = time.perf_counter()
        run()
        _sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


@dataclass
class Timing:
    prefill_ms: float
    decode_ms: float
    weight_bytes: int
    inference_peak_bytes: int | None
    graphs: bool


@torch.no_grad()
def time_variant(stack: Stack, layers: nn.ModuleList, device: torch.device, reps: int) -> Timing:
    """Prefill and a full decode (decode_tokens steps), median of `reps`; peak bytes on CUDA."""
    weight_bytes = memory_report(layers).total_bytes
    steps = stack.shape.decode_tokens
    start_pos = stack.shape.prefill_tokens

    def decode_all(step: Callable[[], None]) -> None:
        for i in range(steps):
            stack.decode_pos.fill_(start_pos + i)
            step()

    def eager() -> Timing:
        prefill = _median_seconds(lambda: stack.prefill(layers), device, reps)
        decode = _median_seconds(lambda: decode_all(lambda: stack.decode_step(layers)), device, reps)
        return Timing(prefill * 1e3, decode * 1e3, weight_bytes, None, False)

    if device.type != "cuda":
        return eager()
    torch.cuda.empty_cache()
    before = torch.cuda.memory_allocated(device)
    torch.cuda.reset_peak_memory_stats(device)
    try:
        graphs = [cuda_graph(lambda: stack.prefill(layers)), cuda_graph(lambda: stack.decode_step(layers))]
    except RuntimeError as exc:  # capture refused: still time it, and say so
        print(f"    CUDA graph capture failed ({exc}); timing eagerly", flush=True)
        timing = eager()
        timing.inference_peak_bytes = torch.cuda.max_memory_allocated(device) - before
        return timing
    prefill = _median_seconds(graphs[0].replay, device, reps)
    decode = _median_seconds(lambda: decode_all(graphs[1].replay), device, reps)
    peak = torch.cuda.max_memory_allocated(device) - before
    graphs.clear()
    torch.cuda.empty_cache()
    return Timing(prefill * 1e3, decode * 1e3, weight_bytes, peak, True)


def _linear_shapes(shape: StackShape) -> tuple[tuple[int, int], ...]:
    """(d_in, d_out) of the stack's linears: q/k/v/o, gate/up, down."""
    d, f = shape.d_model, shape.d_ff
    return (d, d), (d, f), (f, d)


def _two_four_weight(d_out: int, d_in: int, device: torch.device) -> torch.Tensor:
    w = torch.randn(d_out, d_in, device=device, dtype=torch.float16) * WEIGHT_STD
    return w * (torch.arange(d_in, device=device) % 4 < 2)  # a valid 2:4 pattern


def _decompressed_linear(values: torch.Tensor, meta: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    return F.linear(x, decompress_two_four(values, meta))


def _graph_us(fn: Callable[[], torch.Tensor], device: torch.device, reps: int) -> float:
    return _median_seconds(cuda_graph(fn).replay, device, reps) * 1e6


@torch.no_grad()
def kernel_table(
    shape: StackShape, device: torch.device, alg_search: bool, triton: bool, reps: int = 50
) -> list[dict]:
    """One linear of each stack shape, dense cuBLAS against cuSPARSELt with its default algorithm (and
    with the searched one, if asked) and against our Triton form (the GEMV at one token, decompression +
    cuBLAS at the prefill length), at one decode token and at the prefill length (CUDA graphs, median
    of `reps`)."""
    rows = []
    for d_in, d_out in _linear_shapes(shape):
        w = _two_four_weight(d_out, d_in, device)
        packed = torch._cslt_compress(w)
        values, meta = pack_two_four(w)
        for tokens in (1, shape.prefill_tokens):
            x = torch.randn(tokens, d_in, device=device, dtype=torch.float16)
            padded = tokens + (-tokens) % TOKEN_PAD
            alg_id = search_alg_id(packed, d_in, padded) if alg_search else 0
            row = {
                "d_in": d_in,
                "d_out": d_out,
                "tokens": tokens,
                "alg_id": alg_id,
                "dense_us": _graph_us(functools.partial(F.linear, x, w), device, reps),
                "sparse_default_us": _graph_us(
                    functools.partial(sparse_linear, packed, x, {padded: 0}), device, reps
                ),
            }
            if alg_search:
                row["sparse_searched_us"] = _graph_us(
                    functools.partial(sparse_linear, packed, x, {padded: alg_id}), device, reps
                )
            if triton:
                ours = (
                    functools.partial(gemv_two_four, values, meta, x)
                    if tokens == 1
                    else functools.partial(_decompressed_linear, values, meta, x)
                )
                row["triton_us"] = _graph_us(ours, device, reps)
                reference = F.linear(x, w).float()
                error = (ours().float() - reference).abs().max() / reference.abs().max()
                row["triton_max_rel_err"] = error.item()
                if tokens > 1:
                    row["triton_decompress_us"] = _graph_us(
                        functools.partial(decompress_two_four, values, meta), device, reps
                    )
            rows.append(row)
            searched = f", alg {alg_id} {row['sparse_searched_us']:.1f} us" if alg_search else ""
            ours = f", ours (Triton) {row['triton_us']:.1f} us" if triton else ""
            print(
                f"  linear {d_in}->{d_out} x{tokens}: dense {row['dense_us']:.1f} us, 2:4 default "
                f"{row['sparse_default_us']:.1f} us{searched}{ours}",
                flush=True,
            )
    return rows


#: token counts the glued linear is timed at: decode, the GEMV's limit, and above it (where the module
#: runs the prefill path), so that the limit can be chosen per shape from the figures
GLUED_TOKENS = (1, GEMV_MAX_TOKENS, 16)
GLUED_FACTORS = ("native", "int8")


def glued_linear(w: torch.Tensor, rank: int, factor_dtype: str) -> CompressedLinear:
    """A glued linear in our 2:4 form: 2:4 weight `w`, random factors of `rank` stored as `factor_dtype`."""
    d_out, d_in = w.shape
    layer = CompressedLinear(d_in, d_out, w, None, TWO_FOUR)
    gen = torch.Generator(device=w.device).manual_seed(d_out * d_in)
    a, b = (torch.randn(n, rank, device=w.device, generator=gen) * WEIGHT_STD for n in (d_out, d_in))
    layer.set_factors(LowRank(a, b, torch.empty(0), 0.0), factor_dtype)
    layer.enable_sparse_kernel("triton")
    return layer


def _max_rel_err(y: torch.Tensor, reference: torch.Tensor) -> float:
    reference = reference.float()
    return ((y.float() - reference).abs().max() / reference.abs().max()).item()


@torch.no_grad()
def glued_row(layer: CompressedLinear, tokens: int, time_us: Callable[[Callable], float]) -> dict:
    """One glued linear at `tokens`: our fused kernel against the module with fused decode off (at up to
    GEMV_MAX_TOKENS our GEMV after x B by cuBLAS, above that the prefill path) and against dense cuBLAS,
    each timed by `time_us`; errors against the glued linear's float32 maths."""
    w = layer.dense_weight()
    x = torch.randn(tokens, layer.in_features, device=w.device, dtype=w.dtype)
    a, b, scale = layer.factors()
    t = x.float() @ b.float()
    exact = x.float() @ w.float().T + (t if scale is None else t * scale) @ a.float().T
    fused = functools.partial(
        glued_gemv_two_four, layer.values, layer.meta, x, layer.a, layer.b,
        scale=layer.scale, scratch=GluedScratch(),
    )  # fmt: skip
    was, layer.fused_decode = layer.fused_decode, False
    unfused_y, unfused_us = layer(x), time_us(functools.partial(layer, x))
    layer.fused_decode = was
    fused_y = fused()
    return {
        "d_in": layer.in_features,
        "d_out": layer.out_features,
        "rank": layer.rank,
        "factors": layer.factor_dtype,
        "tokens": tokens,
        "dense_us": time_us(functools.partial(F.linear, x, w)),
        "unfused_us": unfused_us,
        "fused_us": time_us(fused),
        "fused_max_rel_err": _max_rel_err(fused_y, exact),
        "unfused_max_rel_err": _max_rel_err(unfused_y, exact),
        "fused_vs_unfused_max_rel_err": _max_rel_err(fused_y, unfused_y),
    }


def glued_kernel_table(shape: StackShape, device: torch.device, reps: int = 50) -> list[dict]:
    """`glued_row` for each linear shape of the stack, factor dtype and GLUED_TOKENS (CUDA graphs, median
    of `reps`)."""
    time_us = functools.partial(_graph_us, device=device, reps=reps)
    rows = []
    for d_in, d_out in _linear_shapes(shape):
        w = _two_four_weight(d_out, d_in, device)
        for factor_dtype in GLUED_FACTORS:
            layer = glued_linear(w, shape.rank, factor_dtype)
            for tokens in GLUED_TOKENS:
                rows.append(row := glued_row(layer, tokens, time_us))
                print(
                    f"  glued {d_in}->{d_out} r{row['rank']} {row['factors']} x{tokens}: dense "
                    f"{row['dense_us']:.1f} us, unfused {row['unfused_us']:.1f} us, fused "
                    f"{row['fused_us']:.1f} us (max rel err {row['fused_max_rel_err']:.1e}, unfused "
                    f"{row['unfused_max_rel_err']:.1e})",
                    flush=True,
                )
    return rows


def _int8_copy(layer: nn.Module) -> nn.Module:
    """The glued layer with its factors re-stored as int8 (same W_p, same ranks)."""
    out = copy.deepcopy(layer)
    for module in out.modules():
        if isinstance(module, CompressedLinear) and module.rank:
            a, b, _ = module.factors()
            module.set_factors(LowRank(a.float(), b.float(), torch.empty(0), 0.0), "int8")
    return out


def _wall(device: torch.device) -> float:
    _sync(device)
    return time.perf_counter()


def build_variants(
    shape: StackShape, dtype: torch.dtype, device: torch.device
) -> tuple[dict[str, nn.ModuleList], float, CompressionReport]:
    """Dense, 2:4, 2:4+GLUESTICK (exact `gram` priming) and its int8 copy, layer by layer."""
    glue_spec = f"magnitude-2:4+gluestick-{shape.rank}"
    variants = {name: nn.ModuleList() for name in ("dense", "2:4", "2:4+glue", "2:4+glue-int8")}
    prime_exact = 0.0
    exact_layer0 = None
    for i in range(shape.n_layers):
        t0 = _wall(device)
        layer = DecoderLayer(shape, dtype, device, seed=i)
        sparse_layer = copy.deepcopy(layer)
        compress_(sparse_layer, "magnitude-2:4")
        t1 = _wall(device)
        glued_layer = copy.deepcopy(layer)
        exact = compress_(glued_layer, glue_spec, solver="gram")
        prime_exact += exact.prime_seconds
        exact_layer0 = exact_layer0 or exact
        t2 = _wall(device)
        glued_int8 = _int8_copy(glued_layer)
        share_low_rank_inputs(glued_layer)
        share_low_rank_inputs(glued_int8)
        for name, module in zip(variants, (layer, sparse_layer, glued_layer, glued_int8), strict=True):
            variants[name].append(module)
        t3 = _wall(device)
        print(
            f"  layer {i + 1}/{shape.n_layers}: dense+2:4 {t1 - t0:.2f} s, glued {t2 - t1:.2f} s "
            f"(prime {exact.prime_seconds:.2f} s, prune {exact.prune_seconds:.2f} s), "
            f"int8+share {t3 - t2:.2f} s",
            flush=True,
        )
    return variants, prime_exact, exact_layer0


def priming_extras(shape: StackShape, dense: nn.ModuleList, exact_layer0: CompressionReport) -> dict:
    """Randomized priming of all linears (error on 3 sampled ones); torch.linalg.svd on one block."""
    glue_spec = f"magnitude-2:4+gluestick-{shape.rank}"
    prime_randomized = 0.0
    errors = []
    for i, layer in enumerate(dense):
        report = compress_(
            copy.deepcopy(layer), glue_spec, solver="randomized", sparse_kernel=False,
            error_sample_layers=3 if i == 0 else 0,
        )  # fmt: skip
        prime_randomized += report.prime_seconds
        errors += [
            {"layer": f"{i}.{r.name}", **asdict(r.solver_error)} for r in report.layers if r.solver_error
        ]
    reference = compress_(copy.deepcopy(dense[0]), glue_spec, solver="svd", sparse_kernel=False)
    diff = max(
        abs(a.relative_weight_error - b.relative_weight_error)
        for a, b in zip(reference.layers, exact_layer0.layers, strict=True)
    )
    return {
        "prime_seconds_randomized": prime_randomized,
        "randomized_errors": errors,
        "svd_seconds_one_block": reference.prime_seconds,
        "gram_seconds_one_block": exact_layer0.prime_seconds,
        "svd_vs_gram_max_weight_error_diff": diff,
    }


SPARSE_VARIANTS = ("2:4", "2:4+glue", "2:4+glue-int8")
#: the glued variants and their ratio keys' suffixes; in our form their decode is also timed unfused
GLUED_VARIANTS = {"2:4+glue": "", "2:4+glue-int8": "_int8"}
#: suffix of the timing keys of a glued variant decoding with its correction unfused
UNFUSED = " unfused"
#: the 2:4 kernel forms `--kernels` may name: cuSPARSELt's and ours (Triton)
KERNEL_FORMS = ("cusparselt", "triton")


def kernel_ratios(timings: dict[str, Timing], total: Callable[[Timing], int], kernel: str) -> dict:
    """The targets' ratios over dense for the sparse variants timed with `kernel`."""
    base = timings["dense"]
    sparse, glue, glue8 = (timings[f"{name} {kernel}"] for name in SPARSE_VARIANTS)
    return {
        "prefill_ratio": glue.prefill_ms / base.prefill_ms,
        "decode_ratio": glue.decode_ms / base.decode_ms,
        "memory_ratio": total(glue) / total(base),
        "memory_ratio_int8": total(glue8) / total(base),
        "sparse_prefill_ratio": sparse.prefill_ms / base.prefill_ms,
        "sparse_decode_ratio": sparse.decode_ms / base.decode_ms,
        "prefill_ratio_int8": glue8.prefill_ms / base.prefill_ms,
        "decode_ratio_int8": glue8.decode_ms / base.decode_ms,
        **{
            f"decode_ratio{suffix}_unfused": timings[f"{name} {kernel}{UNFUSED}"].decode_ms / base.decode_ms
            for name, suffix in GLUED_VARIANTS.items()
            if f"{name} {kernel}{UNFUSED}" in timings
        },
    }


def _timed(key: str, stack: Stack, layers: nn.ModuleList, device: torch.device, reps: int) -> Timing:
    """time_variant, printed on one line."""
    started = time.perf_counter()
    t = time_variant(stack, layers, device, reps)
    peak = "n/a" if t.inference_peak_bytes is None else f"{t.inference_peak_bytes / 2**30:.2f} GiB"
    print(
        f"{key:>28}: prefill {t.prefill_ms:8.2f} ms  decode {t.decode_ms:8.2f} ms "
        f"({stack.shape.decode_tokens} tokens)  weights {t.weight_bytes / 2**30:6.2f} GiB  "
        f"peak above {peak}  [{time.perf_counter() - started:.0f} s]",
        flush=True,
    )
    return t


def run(
    device: torch.device,
    quick: bool,
    json_path: str | None = None,
    alg_search: bool = False,
    kernel_forms: tuple[str, ...] = KERNEL_FORMS,
) -> dict:
    """Every variant in every kernel form the device has: on CUDA cuSPARSELt's and ours (Triton), the
    headline ratios from the faster at decode; elsewhere the masked dense weight."""
    shape = SHAPES[(device.type, quick)]
    dtype = torch.float16 if device.type == "cuda" else torch.bfloat16
    reps = 5 if device.type == "cuda" else 3
    print(f"stack {asdict(shape)} dtype={dtype} device={device}", flush=True)
    variants, prime_exact, exact_layer0 = build_variants(shape, dtype, device)
    kernel = any(m.packed is not None for m in variants["2:4"].modules() if isinstance(m, CompressedLinear))
    triton = device.type == "cuda" and sparse_kernel_available(device, "triton")
    if kernel and alg_search:
        for name in SPARSE_VARIANTS:
            tune_sparse_kernels(variants[name])
    kernels = kernel_table(shape, device, alg_search, triton) if kernel else []
    forms = [f for f in KERNEL_FORMS if f in kernel_forms and {"cusparselt": kernel, "triton": triton}[f]]
    forms = forms or ["masked"]
    glued_kernels = glued_kernel_table(shape, device) if "triton" in forms else []
    stack = Stack(shape, dtype, device)
    timings: dict[str, Timing] = {}

    def total(t: Timing) -> int:
        """Weights + KV cache + the measured inference peak above them (CUDA only)."""
        return t.weight_bytes + stack.cache_bytes() + (t.inference_peak_bytes or 0)

    result = {
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "dtype": str(dtype),
        "shape": asdict(shape),
        "linears": 7 * shape.n_layers,
        "cusparselt": kernel,
        "cusparselt_alg_search": alg_search,
        "cusparselt_alg_ids": sorted(  # "padded tokens:algorithm" chosen by the search, over all linears
            {
                f"{n}:{a}"
                for m in variants["2:4"].modules()
                if isinstance(m, CompressedLinear)
                for n, a in m.alg_ids.items()
            }
        ),
        "kernels_timed": forms,
        "prime_seconds_exact": prime_exact,
        "prime_seconds_randomized": None,
        "kv_cache_bytes": stack.cache_bytes(),
        "kernels": kernels,
        "glued_kernels": glued_kernels,
    }
    for form in forms:
        for name in ["dense", *SPARSE_VARIANTS] if form == forms[0] else SPARSE_VARIANTS:
            layers = variants[name]
            if form != "masked":
                use_sparse_kernel(layers, form)
            use_fused_decode(layers, form == "triton")  # the glued headline is the fused kernel's
            key = name if name == "dense" else f"{name} {form}"
            timings[key] = _timed(key, stack, layers, device, reps)
        for name in GLUED_VARIANTS if form == "triton" else ():
            key = f"{name} {form}{UNFUSED}"
            use_fused_decode(variants[name], False)
            timings[key] = _timed(key, stack, variants[name], device, reps)
            use_fused_decode(variants[name], True)
        result["by_kernel"] = {f: kernel_ratios(timings, total, f) for f in forms if f"2:4 {f}" in timings}
        result["timings"] = {name: asdict(t) for name, t in timings.items()}
        _write(json_path, result)  # what is timed survives if a later step runs out of time
    headline = min(result["by_kernel"], key=lambda f: result["by_kernel"][f]["decode_ratio"])
    glue = timings[f"2:4+glue {headline}"]
    result |= {
        "kernel": headline,
        "cuda_graphs": timings["dense"].graphs,
        "memory_source": "measured" if timings["dense"].inference_peak_bytes is not None else "accounting",
        **result["by_kernel"][headline],
        "weight_memory_ratio": glue.weight_bytes / timings["dense"].weight_bytes,
        "weight_memory_ratio_int8": timings[f"2:4+glue-int8 {headline}"].weight_bytes
        / timings["dense"].weight_bytes,
    }
    _write(json_path, result)
    for name in SPARSE_VARIANTS:
        del variants[name]
    _sync(device)
    result |= priming_extras(shape, variants["dense"], exact_layer0)
    _write(json_path, result)
    return result


def _write(path: str | None, result: dict) -> None:
    if path:
        with open(path, "w") as handle:
            json.dump(result, handle, indent=2)


def _kernel_forms(text: str) -> tuple[str, ...]:
    """`--kernels`: a typo would quietly time the masked fallback instead of the form asked for."""
    forms = tuple(text.split(","))
    unknown = [f for f in forms if f not in KERNEL_FORMS]
    if unknown:
        raise argparse.ArgumentTypeError(
            f"unknown kernel form(s) {', '.join(map(repr, unknown))}; expected a comma-separated list of "
            + ", ".join(KERNEL_FORMS)
        )
    return forms


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument(
        "--device", choices=("cuda", "cpu"), default="cuda" if torch.cuda.is_available() else "cpu"
    )
    parser.add_argument("--quick", action="store_true", help="fewer layers (a smoke run)")
    parser.add_argument("--json", help="also write the result here")
    parser.add_argument(
        "--alg-search",
        action="store_true",
        help="time cuSPARSELt's algorithm ids per shape and run the fastest (the library's search crashes)",
    )
    parser.add_argument(
        "--kernels",
        type=_kernel_forms,
        default=",".join(KERNEL_FORMS),
        help="2:4 kernel forms to time the variants in (CUDA); cuSPARSELt's takes about 6 minutes there",
    )
    args = parser.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA device on this machine; use --device cpu")
    result = run(torch.device(args.device), args.quick, args.json, args.alg_search, args.kernels)
    for form, ratios in result["by_kernel"].items():
        print(f"{form}: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items()))
    print(f"headline kernel (faster decode): {result['kernel']}")
    for key in ("fused_max_rel_err", "unfused_max_rel_err") if result["glued_kernels"] else ():
        print(f"glued linears' largest {key}: {max(r[key] for r in result['glued_kernels']):.1e}")
    for key in ("prefill_ratio", "decode_ratio", "memory_ratio", "memory_ratio_int8", "sparse_prefill_ratio"):
        print(f"{key}: {result[key]:.3f}")
    print(f"prime_seconds_exact: {result['prime_seconds_exact']:.2f}")
    print(f"prime_seconds_randomized: {result['prime_seconds_randomized']:.2f}")
    for err in result["randomized_errors"]:
        print(
            f"  randomized on {err['layer']}: max rel singular error {err['max_rel_singular_error']:.3f}, "
            f"residual {err['residual_ratio']:.4f} x optimum"
        )
    print(json.dumps(result))


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.compress")
