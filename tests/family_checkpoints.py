"""Tiny random image-text-to-text checkpoints of several transformers families, written entirely offline:
a word-level tokenizer with the family's special tokens, the family's processor (PIL image processors, so
no torchvision) with a chat template of the family's shape, and a randomly initialised model. They load
through `HFNavigator` exactly as a downloaded checkpoint would (AutoProcessor + AutoModel, local files)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import torch
import transformers
from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, trainers

from vla_bridge.llava_builder import TINY_SIZE, build_llava, navila_corpus

TEXT = dict(
    hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2, num_key_value_heads=1
)
SIGLIP = dict(
    hidden_size=32,
    intermediate_size=64,
    num_hidden_layers=1,
    num_attention_heads=2,
    image_size=32,
    patch_size=8,
    vision_use_head=False,
)


def _chat_template(user: str, image: str, end: str, assistant: str) -> str:
    """A one-turn chat template: `user`, the content parts (each image part as `image`), `end`, and on
    `add_generation_prompt` the `assistant` prefix."""
    return (
        "{% for message in messages %}" + user + "{% for part in message['content'] %}"
        "{% if part['type'] == 'image' %}" + image + "{% else %}{{ part['text'] }}{% endif %}"
        "{% endfor %}" + end + "{% endfor %}"
        "{% if add_generation_prompt %}" + assistant + "{% endif %}"
    )


def _tokenizer(
    special: dict[str, str], extra: dict[str, str], words: str
) -> transformers.PreTrainedTokenizerFast:
    """Word-level tokenizer over NaVILA's sentences and `words`; `special` are pad/bos/eos/unk, `extra`
    the family's named special tokens (image_token, ...)."""
    tokens = [*special.values(), *extra.values()]
    tok = Tokenizer(models.WordLevel(unk_token=special["unk_token"]))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.train_from_iterator([*navila_corpus(), words], trainers.WordLevelTrainer(special_tokens=tokens))
    return transformers.PreTrainedTokenizerFast(
        tokenizer_object=tok, extra_special_tokens=extra, padding_side="left", **special
    )


SPECIAL = {"pad_token": "<pad>", "bos_token": "<s>", "eos_token": "</s>", "unk_token": "<unk>"}


def _ids(tokenizer) -> dict[str, int]:
    return {
        "pad_token_id": tokenizer.pad_token_id,
        "bos_token_id": tokenizer.bos_token_id,
        "eos_token_id": tokenizer.eos_token_id,
    }


def _save(path: Path, model: torch.nn.Module, processor, tokenizer) -> Path:
    model.generation_config.pad_token_id = tokenizer.pad_token_id
    model.generation_config.eos_token_id = tokenizer.eos_token_id
    model.eval().save_pretrained(path)
    processor.save_pretrained(path)
    return path


def build_idefics3(path: Path) -> Path:
    tokenizer = _tokenizer(
        SPECIAL,
        {
            "image_token": "<image>",
            "fake_image_token": "<fake_token_around_image>",
            "global_image_token": "<global-img>",
            "end_of_utterance_token": "<end_of_utterance>",
        },
        "user : assistant :",
    )
    from transformers.models.idefics3.image_processing_pil_idefics3 import Idefics3ImageProcessorPil

    # as released checkpoints: frames are split into tiles of the vision tower's size (the adapter asks
    # for one tile per frame)
    image_processor = Idefics3ImageProcessorPil(
        size={"longest_edge": 64}, max_image_size={"longest_edge": 32}, do_image_splitting=True
    )
    processor = transformers.Idefics3Processor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        image_seq_len=4,  # (32 / 8)^2 patches, merged 2 x 2
        chat_template=_chat_template("User:", "<image>", "<end_of_utterance>\n", "Assistant:"),
    )
    config = transformers.Idefics3Config(
        text_config=dict(TEXT, model_type="llama", vocab_size=len(tokenizer), **_ids(tokenizer)),
        vision_config=SIGLIP,
        scale_factor=2,
        image_token_id=tokenizer.convert_tokens_to_ids("<image>"),
        pad_token_id=tokenizer.pad_token_id,
        tie_word_embeddings=False,
    )
    torch.manual_seed(0)
    return _save(path, transformers.Idefics3ForConditionalGeneration(config), processor, tokenizer)


def build_paligemma(path: Path) -> Path:
    tokenizer = _tokenizer(SPECIAL, {"image_token": "<image>"}, "")
    from transformers.models.siglip.image_processing_pil_siglip import SiglipImageProcessorPil

    image_processor = SiglipImageProcessorPil(
        size={"height": 32, "width": 32}, image_mean=[0.5] * 3, image_std=[0.5] * 3
    )
    image_processor.image_seq_length = 16
    processor = transformers.PaliGemmaProcessor(image_processor=image_processor, tokenizer=tokenizer)
    config = transformers.PaliGemmaConfig(
        text_config=dict(TEXT, model_type="gemma", head_dim=16, vocab_size=len(tokenizer), **_ids(tokenizer)),
        vision_config=SIGLIP,
        projection_dim=TEXT["hidden_size"],
        image_token_id=tokenizer.convert_tokens_to_ids("<image>"),
        tie_word_embeddings=False,
    )
    torch.manual_seed(0)
    return _save(path, transformers.PaliGemmaForConditionalGeneration(config), processor, tokenizer)


QWEN_TOKENS = {
    "image_token": "<|image_pad|>",
    "video_token": "<|video_pad|>",
    "vision_start_token": "<|vision_start|>",
    "vision_end_token": "<|vision_end|>",
}
QWEN_VISION = dict(
    depth=1, hidden_size=32, num_heads=2, patch_size=8, spatial_merge_size=2, temporal_patch_size=2
)


def _image_only(processor_class: type) -> type:
    """`processor_class` without its video processor, which cannot be built without torchvision."""

    class ImageOnly(processor_class):
        def __init__(self, image_processor=None, tokenizer=None, chat_template=None, **kwargs):
            super().__init__(image_processor, tokenizer, None, chat_template=chat_template, **kwargs)

    return ImageOnly


def _save_as_released(path: Path, model, processor, tokenizer) -> Path:
    """As Qwen's released checkpoints are laid out: the image processor's settings flat in
    preprocessor_config.json, naming the processor class; no video processor file."""
    _save(path, model, processor, tokenizer)
    nested = path / "processor_config.json"
    settings = json.loads(nested.read_text())["image_processor"]
    settings["processor_class"] = type(processor).__mro__[1].__name__
    (path / "preprocessor_config.json").write_text(json.dumps(settings, indent=2))
    nested.unlink()
    return path


def _build_qwen(
    path: Path, processor_class: type, model_class: type, config_class: type, vision: dict
) -> Path:
    tokenizer = _tokenizer(SPECIAL, QWEN_TOKENS, "user assistant <|im_start|> <|im_end|>")
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    # a pixel budget of 1 to 4 32 x 32 tiles: the frame's resolution is kept within it
    image_processor = Qwen2VLImageProcessorPil(
        min_pixels=32 * 32, max_pixels=64 * 64, patch_size=8, merge_size=2, temporal_patch_size=2
    )
    template = _chat_template(
        "<|im_start|>user\n",
        "<|vision_start|><|image_pad|><|vision_end|>",
        "<|im_end|>\n",
        "<|im_start|>assistant\n",
    )
    processor = _image_only(processor_class)(
        image_processor=image_processor, tokenizer=tokenizer, chat_template=template
    )
    ids = {f"{name}_id": tokenizer.convert_tokens_to_ids(token) for name, token in QWEN_TOKENS.items()}
    # multimodal RoPE: the head's 16 dims / 2 split over time, height and width
    rope = {"rope_type": "default", "mrope_section": [2, 3, 3], "rope_theta": 10000.0}
    config = config_class(
        text_config=dict(TEXT, vocab_size=len(tokenizer), rope_parameters=rope, **_ids(tokenizer)),
        vision_config=vision,
        **ids,
    )
    torch.manual_seed(0)
    return _save_as_released(path, model_class(config), processor, tokenizer)


def build_qwen2_vl(path: Path) -> Path:
    vision = dict(QWEN_VISION, embed_dim=32)
    return _build_qwen(
        path,
        transformers.Qwen2VLProcessor,
        transformers.Qwen2VLForConditionalGeneration,
        transformers.Qwen2VLConfig,
        vision,
    )


def build_qwen2_5_vl(path: Path) -> Path:
    vision = dict(
        QWEN_VISION, intermediate_size=64, out_hidden_size=32, window_size=16, fullatt_block_indexes=[0]
    )
    return _build_qwen(
        path,
        transformers.Qwen2_5_VLProcessor,
        transformers.Qwen2_5_VLForConditionalGeneration,
        transformers.Qwen2_5_VLConfig,
        vision,
    )


def build_tiny_llava(path: Path) -> Path:
    return build_llava(path, TINY_SIZE)


BUILDERS: dict[str, Callable[[Path], Path]] = {
    "llava": build_tiny_llava,
    "idefics3": build_idefics3,
    "paligemma": build_paligemma,
    "qwen2_vl": build_qwen2_vl,
    "qwen2_5_vl": build_qwen2_5_vl,
}
