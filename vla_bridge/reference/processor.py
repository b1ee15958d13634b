"""The reference VLA's query text: NaVILA's prompt (vla_bridge.prompt) as the user turn of the chat
template (vla_bridge.llava_builder), rendered exactly as the Hugging Face adapter renders it, so training
and evaluation see the same tokens."""

from __future__ import annotations

from transformers import LlavaProcessor

from vla_bridge.prompt import prompt_parts


def user_prompt(processor: LlavaProcessor, instruction: str) -> str:
    """NaVILA's prompt as the user turn of the chat template, ending where the answer starts."""
    messages = [{"role": "user", "content": prompt_parts(instruction)}]
    return processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
