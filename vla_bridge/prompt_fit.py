"""Fitting a query into the model's context: what a long instruction (RxR's are about three times R2R's)
meets in a model trained on fewer positions than its prompt would take.

The template and the frames stay whole; the instruction's tail is cut, in the model's own tokens, until the
prompt and its answer fit. How many of the instruction's tokens were cut goes with the answer
(`NavAction.instruction_tokens_dropped`), so that a long-instruction failure is visible as such.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence


def context_tokens(tokenizer, text_config) -> int | None:
    """The most tokens a prompt and its answer may hold: the smaller of the tokenizer's `model_max_length`
    and the language model's `max_position_embeddings` (None where neither names a real bound)."""
    bounds = [
        getattr(tokenizer, "model_max_length", None),
        getattr(text_config, "max_position_embeddings", None),
    ]
    # transformers writes int(1e30) as model_max_length when a tokenizer has no limit
    real = [b for b in bounds if isinstance(b, int) and 0 < b < 10**9]
    return min(real) if real else None


def instruction_prefix(tokenizer, instruction: str, cut_tokens: int) -> tuple[str, int]:
    """The instruction without its last `cut_tokens` tokens (as the tokenizer splits it alone), cut in
    its own characters so that the part kept is byte for byte the file's; and its count of tokens."""
    offsets = tokenizer(instruction, add_special_tokens=False, return_offsets_mapping=True)["offset_mapping"]
    keep = max(0, len(offsets) - cut_tokens)
    end = offsets[keep - 1][1] if keep else 0
    return instruction[:end], len(offsets)


def fit_instructions(
    instructions: Sequence[str],
    prompt_lengths: Callable[[list[str]], list[int]],
    *,
    tokenizer,
    budget_tokens: int | None,
) -> tuple[list[str], list[int]]:
    """The instructions, each cut so that its prompt (measured by `prompt_lengths`, the processor's
    token count with the frames' tokens) fits `budget_tokens`, and the count of tokens cut from each.
    An instruction whose prompt fits is returned as it is, with 0; None is no budget."""
    texts = list(instructions)
    dropped = [0] * len(texts)
    if budget_tokens is None:
        return texts, dropped
    lengths = prompt_lengths(texts)
    while True:
        over = [i for i, n in enumerate(lengths) if n > budget_tokens and texts[i]]
        if not over:
            return texts, dropped
        for i in over:
            cut = dropped[i] + lengths[i] - budget_tokens
            texts[i], total = instruction_prefix(tokenizer, instructions[i], cut)
            dropped[i] = min(total, cut)
        lengths = prompt_lengths(texts)
