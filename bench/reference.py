"""Latency of one reference-VLA query (processor + greedy generation) on this machine's CPU.

`python -m bench.reference` times the shipped checkpoint; `--sweep` times candidate sizes with random
weights, forced to write as many tokens as NaVILA's longest action sentence, which is how the shipped
size was chosen. Prints figures, then one JSON line."""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace

import numpy as np
import torch

from navsim.support.argtypes import at_least
from vla_bridge.llava_builder import (
    ModelSize,
    action_sentences,
    build_config,
    build_model,
    build_processor,
    build_tokenizer,
    navila_corpus,
)
from vla_bridge.reference import checkpoint_path
from vla_bridge.reference.configuration import CARD_NAME, REFERENCE_SIZE
from vla_bridge.reference.modeling import MAX_NEW_TOKENS, encode_queries, load_reference

INSTRUCTION = "Walk past the blue sofa in the living room and stop next to the wooden table in the kitchen."
SWEEP = {
    "text256x4_vis256x4_64px": replace(
        REFERENCE_SIZE, text_width=256, text_mlp_width=1024, text_heads=4, text_kv_heads=4
    ),
    "text384x4_vis256x4_64px (shipped)": REFERENCE_SIZE,
    "text384x6_vis256x4_64px": replace(REFERENCE_SIZE, text_layers=6),
    "text256x4_vis256x4_96px": replace(
        REFERENCE_SIZE, text_width=256, text_mlp_width=1024, text_heads=4, text_kv_heads=4, image_size_px=96
    ),
}


def _histories(rng: np.random.Generator, image_size_px: int, n: int) -> list[list[np.ndarray]]:
    """Frame histories of growing length, as an episode produces them."""
    return [
        [rng.integers(0, 256, (image_size_px, image_size_px, 3), dtype=np.uint8) for _ in range(1 + i)]
        for i in range(n)
    ]


def time_queries(model, processor, image_size_px: int, queries: int, forced_tokens: int | None) -> np.ndarray:
    rng = np.random.default_rng(0)
    histories = _histories(rng, image_size_px, queries + 2)
    extra = (
        {"min_new_tokens": forced_tokens, "max_new_tokens": forced_tokens}
        if forced_tokens
        else {"max_new_tokens": MAX_NEW_TOKENS}
    )
    times = []
    with torch.inference_mode():
        for frames in histories:
            start = time.perf_counter()
            inputs = encode_queries(processor, [frames], [INSTRUCTION])
            model.generate(**inputs, do_sample=False, **extra)
            times.append(time.perf_counter() - start)
    return np.asarray(times[2:]) * 1000.0  # the first two warm up


def _row(name: str, model, ms: np.ndarray, size: ModelSize) -> dict:
    params = sum(p.numel() for p in model.parameters())
    row = {
        "name": name,
        "params": params,
        "bytes_16bit": 2 * params,
        "tokens_per_frame": size.tokens_per_frame,
        "median_ms": float(np.median(ms)),
        "p90_ms": float(np.percentile(ms, 90)),
    }
    print(
        f"{name:28s} {params / 1e6:6.2f} M params  {2 * params / 2**20:6.1f} MiB@16bit  "
        f"{size.tokens_per_frame:3d} tok/frame median {row['median_ms']:6.1f} ms p90 {row['p90_ms']:6.1f} ms"
    )
    return row


def sweep(queries: int) -> list[dict]:
    tokenizer = build_tokenizer(navila_corpus([INSTRUCTION]))
    longest = max(len(tokenizer(s, add_special_tokens=False).input_ids) for s in action_sentences()) + 1
    rows = []
    for name, size in SWEEP.items():
        processor = build_processor(tokenizer, size)
        config = build_config(size, tokenizer)
        model = build_model(config, seed=0).eval()
        rows.append(
            _row(name, model, time_queries(model, processor, size.image_size_px, queries, longest), size)
        )
    return rows


def shipped(queries: int) -> list[dict]:
    model, processor = load_reference(checkpoint_path())
    size = ModelSize(**json.loads((checkpoint_path() / CARD_NAME).read_text())["size"])
    return [_row("shipped", model, time_queries(model, processor, size.image_size_px, queries, None), size)]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sweep", action="store_true", help="time candidate sizes with random weights")
    parser.add_argument("--queries", type=at_least(1), default=30)
    parser.add_argument("--threads", type=at_least(1), default=2, help="torch threads (this CPU has 2 cores)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = sweep(args.queries) if args.sweep else shipped(args.queries)
    print(json.dumps({"bench": "reference", "threads": args.threads, "queries": args.queries, "rows": rows}))


if __name__ == "__main__":
    from bench.entry import run_main

    run_main(main, "bench.reference")
