"""The reference VLA's architecture, built from transformers classes so that module names
(`model.vision_tower`, `model.multi_modal_projector`, `model.language_model.layers.N.mlp.up_proj`, ...)
are those of a real LLaVA and the compression presets and the Hugging Face adapter need no special case."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from transformers import (
    LlamaConfig,
    LlavaConfig,
    LlavaForConditionalGeneration,
    PreTrainedTokenizerBase,
    SiglipVisionConfig,
)

from vla_bridge.llava_builder import IMAGE_TOKEN


@dataclass(frozen=True)
class ModelSize:
    """The knobs chosen by measurement (bench/reference.py); defaults are the shipped model's."""

    image_size_px: int = 64
    patch_size_px: int = 16
    vision_width: int = 256
    vision_mlp_width: int = 1024
    vision_layers: int = 4
    vision_heads: int = 4
    text_width: int = 384
    text_mlp_width: int = 1536
    text_layers: int = 4
    text_heads: int = 6
    text_kv_heads: int = 6
    max_positions: int = 512

    @property
    def tokens_per_frame(self) -> int:
        return (self.image_size_px // self.patch_size_px) ** 2

    def to_dict(self) -> dict:
        return asdict(self)


def build_config(size: ModelSize, tokenizer: PreTrainedTokenizerBase) -> LlavaConfig:
    """The LLaVA configuration of `size`, with the vocabulary and special tokens of `tokenizer`."""
    vocab_size = len(tokenizer)
    image_token_id = tokenizer.convert_tokens_to_ids(IMAGE_TOKEN)
    pad_token_id, bos_token_id = tokenizer.pad_token_id, tokenizer.bos_token_id
    eos_token_id = tokenizer.eos_token_id
    vision = SiglipVisionConfig(
        hidden_size=size.vision_width,
        intermediate_size=size.vision_mlp_width,
        num_hidden_layers=size.vision_layers,
        num_attention_heads=size.vision_heads,
        image_size=size.image_size_px,
        patch_size=size.patch_size_px,
        vision_use_head=False,
    )
    text = LlamaConfig(
        vocab_size=vocab_size,
        hidden_size=size.text_width,
        intermediate_size=size.text_mlp_width,
        num_hidden_layers=size.text_layers,
        num_attention_heads=size.text_heads,
        num_key_value_heads=size.text_kv_heads,
        max_position_embeddings=size.max_positions,
        pad_token_id=pad_token_id,
        bos_token_id=bos_token_id,
        eos_token_id=eos_token_id,
        tie_word_embeddings=False,
    )
    return LlavaConfig(
        vision_config=vision,
        text_config=text,
        image_token_index=image_token_id,
        image_seq_length=size.tokens_per_frame,
        vision_feature_select_strategy="full",  # SigLIP has no CLS token to drop
        vision_feature_layer=-1,
        projector_hidden_act="gelu",
    )


def build_model(config: LlavaConfig, seed: int) -> LlavaForConditionalGeneration:
    torch.manual_seed(seed)
    model = LlavaForConditionalGeneration(config)
    model.generation_config.pad_token_id = config.text_config.pad_token_id
    model.generation_config.eos_token_id = config.text_config.eos_token_id
    model.generation_config.bos_token_id = config.text_config.bos_token_id
    return model
