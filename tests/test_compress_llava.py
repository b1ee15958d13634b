"""Presets and whole-variant application on a tiny random LlavaForConditionalGeneration (no network)."""

import dataclasses

import pytest
import torch
from transformers import LlavaForConditionalGeneration

from vla_bridge.compress import CompressedLinear, check_nm, compress_, select_linears
from vla_bridge.compress.spec import SelectionConfig
from vla_bridge.llava_builder import (
    IMAGE_TOKEN,
    TINY_SIZE,
    build_config,
    build_model,
    build_tokenizer,
    navila_corpus,
)

#: the builder's tiny LLaVA, deeper (2 vision, 4 text layers) so that per-block presets have blocks to pick
SIZE = dataclasses.replace(
    TINY_SIZE, vision_layers=2, text_width=32, text_mlp_width=64, text_heads=2, text_layers=4
)
TOKENIZER = build_tokenizer(navila_corpus())
IMAGE_TOKEN_ID = TOKENIZER.convert_tokens_to_ids(IMAGE_TOKEN)
PATCHES = SIZE.tokens_per_frame  # SigLIP has no CLS token


@pytest.fixture(scope="module")
def tiny_llava_state():
    config = build_config(SIZE, TOKENIZER)
    return config, build_model(config, 0).eval().state_dict()


def _model(state):
    config, weights = state
    model = LlavaForConditionalGeneration(config).eval()
    model.load_state_dict(weights)
    return model


def _batches(n=3, seed=1):
    gen = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(n):
        # text ids after the special tokens (pad, bos, eos, unk, image)
        text = torch.randint(IMAGE_TOKEN_ID + 1, len(TOKENIZER), (1, 8), generator=gen)
        ids = torch.cat([text[:, :2], torch.full((1, PATCHES), IMAGE_TOKEN_ID), text[:, 2:]], dim=1)
        out.append({"input_ids": ids, "pixel_values": torch.randn(1, 3, 32, 32, generator=gen)})
    return out


def test_presets_select_the_right_modules(tiny_llava_state):
    model = _model(tiny_llava_state)
    full = select_linears(model, SelectionConfig("full"))
    language = select_linears(model, SelectionConfig("language"))
    vision = select_linears(model, SelectionConfig("vision"))
    projector = select_linears(model, SelectionConfig("projector"))
    assert "lm_head" not in full
    assert len(language) == 4 * 7 and all(n.startswith("model.language_model.layers.") for n in language)
    assert all(n.startswith("model.vision_tower.") for n in vision) and len(vision) >= 2 * 6
    assert set(projector) == {"model.multi_modal_projector.linear_1", "model.multi_modal_projector.linear_2"}
    assert set(full) == set(language) | set(vision) | set(projector)
    # memory-matched: 3 of 4 decoder layers, the last three by default, the first three by rule
    matched = select_linears(model, SelectionConfig("language", 0.75))
    assert {n.split(".")[3] for n in matched} == {"1", "2", "3"}
    first = select_linears(model, SelectionConfig("language", 0.75, "first"))
    assert {n.split(".")[3] for n in first} == {"0", "1", "2"}
    assert set(select_linears(model, include=["*.mlp.down_proj"])) == {
        f"model.language_model.layers.{i}.mlp.down_proj" for i in range(4)
    }


def _logits(model, batch):
    with torch.no_grad():
        return model(**batch).logits


@pytest.mark.parametrize("sequential", [False, True], ids=["one-pass", "block-sequential"])
def test_wanda_gluestick_on_the_language_backbone(tiny_llava_state, sequential):
    model = _model(tiny_llava_state)
    batches = _batches()
    dense = _logits(model, batches[0])
    report = compress_(model, "wanda-2:4@language+gluestick-4", calibration=batches, sequential=sequential)
    assert report.procedure == ("block-sequential" if sequential else "one-pass")
    assert len(report.layers) == 28 and all(layer.rank == 4 for layer in report.layers)
    assert all(layer.calibration_tokens == 3 * (8 + PATCHES) for layer in report.layers)
    for name in report.ranks:
        module = model.get_submodule(name)
        assert isinstance(module, CompressedLinear) and check_nm(module.weight, 2, 4)
    assert isinstance(model.model.vision_tower.encoder.layers[0].mlp.fc1, torch.nn.Linear)
    out = _logits(model, batches[0])
    assert out.shape == dense.shape and torch.isfinite(out).all()
    assert not torch.allclose(out, dense)


def test_block_sequential_sees_pruned_activations(tiny_llava_state):
    one_pass = _model(tiny_llava_state)
    sequential = _model(tiny_llava_state)
    batches = _batches()
    compress_(one_pass, "wanda-2:4@language", calibration=batches)
    compress_(sequential, "wanda-2:4@language", calibration=batches, sequential=True)
    layer0 = "model.language_model.layers.0.self_attn.q_proj"
    layer3 = "model.language_model.layers.3.mlp.down_proj"
    # block 0 sees the same inputs either way; later blocks see the pruned model's activations
    assert torch.equal(one_pass.get_submodule(layer0).weight, sequential.get_submodule(layer0).weight)
    assert not torch.equal(one_pass.get_submodule(layer3).weight, sequential.get_submodule(layer3).weight)


def test_memory_matched_and_full_variants(tiny_llava_state):
    model = _model(tiny_llava_state)
    report = compress_(model, "magnitude-2:4@language:0.75")
    assert len(report.layers) == 21 and report.procedure == "none"
    model = _model(tiny_llava_state)
    report = compress_(model, "sparsegpt-2:4+eora-budget-4", calibration=_batches(2))
    full = len(select_linears(_model(tiny_llava_state)))
    assert len(report.layers) == full
    assert torch.isfinite(_logits(model, _batches(1)[0])).all()


def test_calibration_is_required_when_the_method_needs_it(tiny_llava_state):
    with pytest.raises(ValueError, match="needs calibration"):
        compress_(_model(tiny_llava_state), "wanda-2:4")
