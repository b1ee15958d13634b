"""The reference VLA's size: vla_bridge.llava_builder's LLaVA with the knobs chosen by measurement
(bench/reference.py), which the shipped checkpoint was trained at."""

from __future__ import annotations

from vla_bridge.llava_builder import ModelSize

#: the file in a checkpoint folder that tells how it was trained (size, data, curve, rounds)
CARD_NAME = "model_card.json"

REFERENCE_SIZE = ModelSize(
    image_size_px=64,
    patch_size_px=16,
    vision_width=256,
    vision_mlp_width=1024,
    vision_layers=4,
    vision_heads=4,
    text_width=384,
    text_mlp_width=1536,
    text_layers=4,
    text_heads=6,
    text_kv_heads=6,
    max_positions=512,
)
