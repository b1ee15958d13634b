"""Random-weight LLaVAs of a named shape, built in memory where they run (nothing downloaded or written):
what a GPU throughput study needs of a model is its size and its compute, not its skill.

``llava-8b`` has NaVILA's shapes (Cheng et al. 2024, arXiv:2412.04453; VILA-1.5-8B): a SigLIP-so400m
vision tower (1,152 wide, 27 layers, about 400M parameters) and a Llama-3-8B language model (4,096 wide,
32 layers, grouped-query attention with 8 key-value heads, 128,256 embedding rows), about 8.5B
parameters. NaVILA's projector merges 2 x 2 patches of 14 px, so each 384 px frame is 196 tokens of the
language model's sequence; here the tower takes 392 px frames in patches of 28 px, which gives the
language model the same 196 tokens a frame (the tower then sees 196 patches, not 729). ``llava-tiny`` is
the tests' tiny shape, for the CPU.

Random weights write nonsense, so the navigator's generation is constrained to NaVILA's moves and turns
(`vla_bridge.constrain`, `ANSWERS`): every query is a real prefill of eight frames and a token-by-token
greedy decode through the whole model, whose logits pick the action among the valid ones.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

import torch

from vla_bridge.actions import STOP
from vla_bridge.errors import NavigatorSpecError
from vla_bridge.hf import DEFAULT_MAX_NEW_TOKENS, HFNavigator, check_options, resolve_dtype
from vla_bridge.llava_builder import (
    TINY_SIZE,
    ModelSize,
    action_sentences,
    build_config,
    build_model,
    build_processor,
    build_tokenizer,
    navila_corpus,
)
from vla_bridge.prompt import NAVILA_PROMPT_TEMPLATE

#: what a shaped model may answer: NaVILA's moves and turns, never stop, so that each episode runs its full
#: time (or ends in a fall) and asks a known number of queries, as an episode of NaVILA that does not stop
ANSWERS = tuple(s for s in action_sentences() if s != STOP.to_text())
#: Llama 3's vocabulary: the embedding rows and LM head of the 8B shape (the tokenizer uses few of them)
LLAMA3_VOCAB_SIZE = 128_256

NAVILA_8B_SIZE = ModelSize(
    image_size_px=392,
    patch_size_px=28,
    vision_width=1152,
    vision_mlp_width=4304,
    vision_layers=27,
    vision_heads=16,
    text_width=4096,
    text_mlp_width=14336,
    text_layers=32,
    text_heads=32,
    text_kv_heads=8,
    max_positions=8192,
)


@dataclass(frozen=True)
class Shape:
    size: ModelSize
    vocab_size: int | None = None  # embedding rows; None: the tokenizer's own


SHAPES: Mapping[str, Shape] = MappingProxyType(
    {"llava-8b": Shape(NAVILA_8B_SIZE, LLAMA3_VOCAB_SIZE), "llava-tiny": Shape(TINY_SIZE)}
)


def shape_of(name: str) -> Shape:
    try:
        return SHAPES[name]
    except KeyError:
        raise NavigatorSpecError(
            f"'shaped:{name}': unknown shape {name!r}; expected one of {', '.join(SHAPES)}"
        ) from None


def _parts(name: str):
    shape = shape_of(name)
    tokenizer = build_tokenizer(navila_corpus())
    config = build_config(shape.size, tokenizer, shape.vocab_size)
    return build_processor(tokenizer, shape.size), config


def shaped_skeleton(name: str) -> torch.nn.Module:
    """The shape's model on the meta device (its module tree and sizes, in no memory)."""
    _, config = _parts(name)
    return build_model(config, 0, "meta")


def check_shaped(
    name: str,
    device: str = "cpu",
    dtype: str | None = None,
    max_new_tokens: int = DEFAULT_MAX_NEW_TOKENS,
    seed: int = 0,
) -> torch.nn.Module:
    """What `shaped_navigator` would refuse for these arguments (ValueError naming the option), found
    without making any weights; the shape's `shaped_skeleton`."""
    check_options(device, dtype, max_new_tokens, NAVILA_PROMPT_TEMPLATE)
    return shaped_skeleton(name)


def shaped_navigator(
    name: str,
    device: str = "cpu",
    dtype: str | None = None,
    max_new_tokens: int = DEFAULT_MAX_NEW_TOKENS,
    seed: int = 0,
) -> HFNavigator:
    """The shape's model, random weights from `seed` initialised on `device` in `dtype` (float32 on the
    CPU, bfloat16 on a GPU by default), answering in NaVILA's text."""
    check_options(device, dtype, max_new_tokens, NAVILA_PROMPT_TEMPLATE)
    processor, config = _parts(name)
    model = build_model(config, seed, device, resolve_dtype(dtype, device))
    return HFNavigator.from_model(
        processor, model, device=device, max_new_tokens=max_new_tokens, answers=ANSWERS
    )
