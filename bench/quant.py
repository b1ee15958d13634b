"""Benchmark of quantized variants on a LLaMA-shaped decoder stack (random weights, no download).

    python -m bench.quant [--device cpu|cuda] [--quick] [--json PATH]

Variants, built through `compress_` layer by layer: dense; int8; int4-g128; 2:4; 2:4 + int8; and
2:4 + int8 + GLUESTICK-r fitted to what pruning and quantization left (magnitude pruning: the random stack
has no calibration data). Prefill and decode (KV cache, batch 1) are timed as in `bench.compress`
(replayed as CUDA graphs on CUDA, eagerly on the CPU), in bfloat16, where the quantized kernels run
(quant_kernels.py: torch's int8 and int4 kernels on CPU, our Triton int8 kernel and tinygemm's int4 one
on CUDA); each row names the kernels its layers ran. The weight bytes are those of the tensors held. The
layer widths are multiples of 128, so that int4's groups divide every linear; on CUDA the layers are
LLaMA-7B's (8 of its 32, so that six variants fit one GPU).
"""

from __future__ import annotations

import argparse
import copy
import json
from dataclasses import asdict

import torch
from torch import nn

from bench.compress import DecoderLayer, Stack, StackShape, time_variant
from bench.entry import description
from scenes.errors import InputError
from vla_bridge.compress import CompressedLinear, compress_, memory_report

SHAPES = {
    ("cuda", False): StackShape(4096, 11008, 8, 32, 2048, 32, 500),
    ("cuda", True): StackShape(4096, 11008, 2, 32, 2048, 32, 500),
    ("cpu", False): StackShape(512, 1536, 4, 8, 256, 8, 64),
    ("cpu", True): StackShape(256, 768, 2, 4, 64, 4, 32),
}


def variant_specs(rank: int) -> tuple[str, ...]:
    return (
        "dense",
        "int8",
        "int4-g128",
        "magnitude-2:4",
        "magnitude-2:4+int8",
        f"magnitude-2:4+int8+gluestick-{rank}",
    )


def build(shape: StackShape, dtype: torch.dtype, device: torch.device) -> dict[str, nn.ModuleList]:
    variants = {spec: nn.ModuleList() for spec in variant_specs(shape.rank)}
    for i in range(shape.n_layers):
        layer = DecoderLayer(shape, dtype, device, seed=i)
        for spec, layers in variants.items():
            compressed = copy.deepcopy(layer)
            compress_(compressed, spec)
            layers.append(compressed)
    return variants


def _kernels(layers: nn.ModuleList) -> list[str]:
    return sorted({m.kernel for m in layers.modules() if isinstance(m, CompressedLinear)})


@torch.no_grad()
def _output(stack: Stack, layers: nn.ModuleList) -> torch.Tensor:
    return stack.prefill(layers).float().flatten()


def run(device: torch.device, quick: bool, json_path: str | None = None) -> dict:
    shape = SHAPES[device.type, quick]
    dtype = torch.bfloat16
    print(f"stack {asdict(shape)} dtype={dtype} device={device}", flush=True)
    variants = build(shape, dtype, device)
    stack = Stack(shape, dtype, device)
    reference = _output(stack, variants["dense"])
    rows = {}
    for spec, layers in variants.items():
        t = time_variant(stack, layers, device, reps=3)
        cosine = torch.nn.functional.cosine_similarity(_output(stack, layers), reference, 0).item()
        rows[spec] = {
            **asdict(t),
            "kernels": _kernels(layers),
            "weight_bytes": memory_report(layers).total_bytes,
            "prefill_cosine_to_dense": cosine,
        }
        print(
            f"{spec:>32}: prefill {t.prefill_ms:8.2f} ms  decode {t.decode_ms:8.2f} ms "
            f"({shape.decode_tokens} tokens)  weights {rows[spec]['weight_bytes'] / 2**20:7.2f} MiB  "
            f"cosine {cosine:.4f}  kernels {','.join(rows[spec]['kernels'])}",
            flush=True,
        )
    base = rows["dense"]
    ratios = {
        spec: {
            "prefill_ratio": row["prefill_ms"] / base["prefill_ms"],
            "decode_ratio": row["decode_ms"] / base["decode_ms"],
            "weight_memory_ratio": row["weight_bytes"] / base["weight_bytes"],
            "prefill_cosine_to_dense": row["prefill_cosine_to_dense"],
        }
        for spec, row in rows.items()
        if spec != "dense"
    }
    result = {
        "device": device.type,
        "device_name": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "dtype": str(dtype),
        "threads": torch.get_num_threads(),
        "shape": asdict(shape),
        "timings": rows,
        "ratios": ratios,
    }
    if json_path:
        with open(json_path, "w") as handle:
            json.dump(result, handle, indent=2)
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=description(__doc__))
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--quick", action="store_true", help="fewer, narrower layers (a smoke run)")
    parser.add_argument("--json", help="also write the result here")
    args = parser.parse_args(argv)
    if args.device == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: torch sees no CUDA device on this machine; use --device cpu")
    result = run(torch.device(args.device), args.quick, args.json)
    for spec, ratios in result["ratios"].items():
        print(f"{spec}: " + ", ".join(f"{k} {v:.3f}" for k, v in ratios.items()))
    print(json.dumps(result))


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.quant")
