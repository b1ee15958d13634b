"""Batched greedy queries of the reference VLA: what the bench, the kinematic evaluation and DAgger
roll-outs call. The evaluation engine goes through the Hugging Face adapter instead; both build the
same prompt (processor.user_prompt) from the same frame rule (vla_bridge.history)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from transformers import LlavaForConditionalGeneration, LlavaProcessor

from vla_bridge.hf import LOCAL_LOAD
from vla_bridge.history import select_frames
from vla_bridge.prompt_fit import context_tokens, fit_instructions
from vla_bridge.reference.processor import user_prompt

MAX_NEW_TOKENS = 32  # NaVILA's Habitat evaluator


def load_reference(path: str | Path, device: str = "cpu", dtype: torch.dtype = torch.float32):
    """(model, processor) from a checkpoint folder; float32 on CPU, where bf16 matmuls are slower."""
    processor = LlavaProcessor.from_pretrained(path, local_files_only=True)
    model = LlavaForConditionalGeneration.from_pretrained(path, dtype=dtype, **LOCAL_LOAD).to(device).eval()
    return model, processor


def encode_queries(
    processor: LlavaProcessor,
    frame_histories: Sequence[Sequence[np.ndarray]],
    instructions: Sequence[str],
    budget_tokens: int | None = None,
) -> dict:
    """Tokens and pixels for a batch; each history is every stored frame so far, the last current. With
    `budget_tokens`, each instruction is cut to fit it as the Hugging Face adapter cuts it."""
    images = [list(select_frames(frames)) for frames in frame_histories]
    last: dict = {}

    def prompt_lengths(fitted: list[str]) -> list[int]:
        texts = [user_prompt(processor, instruction) for instruction in fitted]
        last["inputs"] = processor(text=texts, images=images, return_tensors="pt", padding=True)
        return last["inputs"]["attention_mask"].sum(dim=1).tolist()

    fitted, _ = fit_instructions(
        instructions, prompt_lengths, tokenizer=processor.tokenizer, budget_tokens=budget_tokens
    )
    if "inputs" not in last:  # no budget: nothing was measured, so nothing encoded yet
        prompt_lengths(fitted)
    return last["inputs"]


@torch.inference_mode()
def generate_texts(
    model: LlavaForConditionalGeneration,
    processor: LlavaProcessor,
    frame_histories: Sequence[Sequence[np.ndarray]],
    instructions: Sequence[str],
    max_new_tokens: int = MAX_NEW_TOKENS,
) -> list[str]:
    """Greedy answers, one per query, as text for vla_bridge.actions.parse_action; prompts fit the
    model's context as the Hugging Face adapter fits them."""
    context = context_tokens(processor.tokenizer, model.config.get_text_config())
    budget = None if context is None else context - max_new_tokens
    inputs = encode_queries(processor, frame_histories, instructions, budget).to(model.device)
    inputs["pixel_values"] = inputs["pixel_values"].to(model.dtype)
    output = model.generate(**inputs, max_new_tokens=max_new_tokens, do_sample=False)
    new_tokens = output[:, inputs["input_ids"].shape[1] :]
    return processor.batch_decode(new_tokens, skip_special_tokens=True)
