"""Generation constrained to NaVILA's answers: at each step a model may only write a token that continues
one of the sentences NaVILA writes (`llava_builder.action_sentences`, as the model's own tokenizer splits
them), then end of sequence. Its logits still choose among them, so a model with random weights answers
with a valid action at the cost of a real generation, token by token."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from vla_bridge.llava_builder import action_sentences

#: token ids so far -> the ids that may follow; the empty tuple is the root
Trie = dict[tuple[int, ...], tuple[int, ...]]


def answer_trie(encode: Callable[[str], Sequence[int]], eos_id: int, sentences: Sequence[str] = ()) -> Trie:
    """The prefixes of every answer's token ids (its text, then `eos_id`) mapped to the ids that may come
    next. `encode` is the tokenizer without special tokens; `sentences` default to NaVILA's answers."""
    trie: dict[tuple[int, ...], set[int]] = {}
    for sentence in sentences or action_sentences():
        ids = (*encode(sentence), eos_id)
        for i, token in enumerate(ids):
            trie.setdefault(tuple(ids[:i]), set()).add(token)
    return {prefix: tuple(sorted(tokens)) for prefix, tokens in trie.items()}


def allowed_tokens(trie: Trie, generated: Sequence[int], eos_id: int) -> list[int]:
    """The ids that may follow `generated`; end of sequence once an answer is complete (a finished
    sequence keeps being padded, and its pad ids lead nowhere in the trie)."""
    return list(trie.get(tuple(generated), (eos_id,)))


def prefix_allowed_tokens_fn(trie: Trie, prompt_len: int, eos_id: int) -> Callable:
    """`generate`'s hook for one batch whose (left-padded) prompts are `prompt_len` tokens long."""

    def allowed(_batch_id: int, input_ids) -> list[int]:
        return allowed_tokens(trie, input_ids[prompt_len:].tolist(), eos_id)

    return allowed
