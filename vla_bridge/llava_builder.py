"""Build a LLaVA-style image-text-to-text checkpoint from scratch, entirely offline.

Used by the tests (a tiny random model that exercises the real ``from_pretrained`` path of
`vla_bridge.hf.HFNavigator`) and as the starting point of the reference VLA, which trains one of these at a
larger size. Everything is made locally: a word-level tokenizer trained on NaVILA's prompt and actions
(plus any extra sentences), a PIL-backed CLIP image processor, a LlavaProcessor with a chat template, and a
randomly initialised LlavaForConditionalGeneration (CLIP vision tower + Llama text model).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import torch
from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, trainers
from transformers import (
    CLIPImageProcessorPil,
    CLIPVisionConfig,
    LlamaConfig,
    LlavaConfig,
    LlavaForConditionalGeneration,
    LlavaProcessor,
    PreTrainedTokenizerFast,
)

from vla_bridge.actions import FORWARD_AMOUNTS_CM, STOP, TURN_AMOUNTS_DEG, forward, turn
from vla_bridge.prompt import NAVILA_PROMPT_TEMPLATE

IMAGE_TOKEN = "<image>"
PAD_TOKEN, BOS_TOKEN, EOS_TOKEN, UNK_TOKEN = "<pad>", "<s>", "</s>", "<unk>"
SPECIAL_TOKENS = (PAD_TOKEN, BOS_TOKEN, EOS_TOKEN, UNK_TOKEN, IMAGE_TOKEN)

#: LLaVA-1.5's conversation shape; the user turn interleaves image slots and text as the content parts say
CHAT_TEMPLATE = (
    "{{ bos_token }}"
    "{% for message in messages %}"
    "{% if message['role'] == 'user' %}USER: {% else %}ASSISTANT: {% endif %}"
    "{% if message['content'] is string %}{{ message['content'] }}"
    "{% else %}{% for part in message['content'] %}"
    "{% if part['type'] == 'image' %}<image>{% else %}{{ part['text'] }}{% endif %}"
    "{% endfor %}{% endif %}"
    "{% if message['role'] == 'user' %}{{ '\\n' }}{% else %}{{ eos_token }}{{ '\\n' }}{% endif %}"
    "{% endfor %}"
    "{% if add_generation_prompt %}ASSISTANT:{% endif %}"
)


def action_sentences() -> list[str]:
    """Every sentence NaVILA writes as an answer."""
    actions = [forward(cm) for cm in FORWARD_AMOUNTS_CM]
    actions += [turn(deg, left) for deg in TURN_AMOUNTS_DEG for left in (True, False)]
    return [a.to_text() for a in [*actions, STOP]]


def navila_corpus(extra: Iterable[str] = ()) -> list[str]:
    """Sentences the tokenizer learns its vocabulary from: the prompt, the answers, and ``extra``."""
    prompt = NAVILA_PROMPT_TEMPLATE.format(history="", current="", instruction="")
    return [prompt, *action_sentences(), *extra]


def build_tokenizer(corpus: Iterable[str]) -> PreTrainedTokenizerFast:
    """A lower-cased word-level tokenizer (words and punctuation) with LLaVA's special tokens."""
    tok = Tokenizer(models.WordLevel(unk_token=UNK_TOKEN))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.train_from_iterator(list(corpus), trainers.WordLevelTrainer(special_tokens=list(SPECIAL_TOKENS)))
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        pad_token=PAD_TOKEN,
        bos_token=BOS_TOKEN,
        eos_token=EOS_TOKEN,
        unk_token=UNK_TOKEN,
        extra_special_tokens={"image_token": IMAGE_TOKEN},
        padding_side="left",
    )


@dataclass(frozen=True)
class LlavaSize:
    """Model dimensions; the defaults make a ~0.2 M-parameter model that runs in milliseconds on CPU."""

    image_size: int = 32
    patch_size: int = 8
    vision_hidden: int = 32
    vision_layers: int = 1
    vision_heads: int = 2
    text_hidden: int = 64
    text_layers: int = 2
    text_heads: int = 4
    text_kv_heads: int = 2
    max_positions: int = 2048


def build_llava(
    path: str | Path, size: LlavaSize = LlavaSize(), extra_sentences: Iterable[str] = (), seed: int = 0
) -> Path:
    """Write a randomly initialised LLaVA checkpoint (safetensors + processor files) to ``path``."""
    path = Path(path)
    tokenizer = build_tokenizer(navila_corpus(extra_sentences))
    image_processor = CLIPImageProcessorPil(
        size={"shortest_edge": size.image_size},
        crop_size={"height": size.image_size, "width": size.image_size},
    )
    processor = LlavaProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        patch_size=size.patch_size,
        vision_feature_select_strategy="default",
        chat_template=CHAT_TEMPLATE,
        num_additional_image_tokens=1,  # CLIP's CLS token, which the "default" strategy drops again
    )
    vision = CLIPVisionConfig(
        hidden_size=size.vision_hidden,
        intermediate_size=2 * size.vision_hidden,
        num_hidden_layers=size.vision_layers,
        num_attention_heads=size.vision_heads,
        image_size=size.image_size,
        patch_size=size.patch_size,
    )
    text = LlamaConfig(
        vocab_size=len(tokenizer),
        hidden_size=size.text_hidden,
        intermediate_size=2 * size.text_hidden,
        num_hidden_layers=size.text_layers,
        num_attention_heads=size.text_heads,
        num_key_value_heads=size.text_kv_heads,
        max_position_embeddings=size.max_positions,
        pad_token_id=tokenizer.pad_token_id,
        bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
    )
    config = LlavaConfig(
        vision_config=vision,
        text_config=text,
        image_token_id=tokenizer.convert_tokens_to_ids(IMAGE_TOKEN),
        vision_feature_layer=-1,
        vision_feature_select_strategy="default",
        projector_hidden_act="gelu",
    )
    torch.manual_seed(seed)
    model = LlavaForConditionalGeneration(config).eval()
    model.generation_config.pad_token_id = tokenizer.pad_token_id
    model.generation_config.eos_token_id = tokenizer.eos_token_id
    model.generation_config.bos_token_id = tokenizer.bos_token_id
    model.save_pretrained(path)
    processor.save_pretrained(path)
    return path
