"""Saving and loading a compressed variant: exact round trip; wrong base or shapes refused clearly."""

import json

import pytest
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from vla_bridge.compress import VariantFileError, compress_, load_variant, save_variant


class Block(nn.Module):
    def __init__(self, d=16, hidden=32):
        super().__init__()
        self.q_proj, self.k_proj, self.v_proj = nn.Linear(d, d), nn.Linear(d, d), nn.Linear(d, d)
        self.up_proj = nn.Linear(d, hidden, bias=False)
        self.down_proj = nn.Linear(hidden, d)

    def forward(self, x):
        x = x + self.q_proj(x) * torch.sigmoid(self.k_proj(x)) + self.v_proj(x)
        return x + self.down_proj(torch.relu(self.up_proj(x)))


class Tiny(nn.Module):
    def __init__(self, seed):
        super().__init__()
        torch.manual_seed(seed)
        self.layers = nn.ModuleList([Block(), Block()])
        self.lm_head = nn.Linear(16, 8)

    def forward(self, x):
        for layer in self.layers:
            x = layer(x)
        return self.lm_head(x)


def _data():
    gen = torch.Generator().manual_seed(5)
    return [torch.randn(4, 6, 16, generator=gen) for _ in range(3)]


@pytest.mark.parametrize(
    "variant", ["wanda-2:4+gluestick-4:int8", "sparsegpt-2:4+eora-budget-3", "magnitude-0.5", "svd-4:bf16"]
)
def test_round_trip_reproduces_the_compressed_model(tmp_path, variant):
    data = _data()
    compressed = Tiny(seed=0)
    report = compress_(compressed, variant, calibration=data)
    saved = save_variant(compressed, tmp_path / "variant", report)
    card = json.loads(saved.card_path.read_text())
    assert card["variant"] == variant and card["ranks"] == report.ranks
    assert card["calibration"]["batches"] == (0 if variant.startswith(("magnitude", "svd")) else 3)
    assert card["memory"]["total_bytes"] > 0
    loaded = Tiny(seed=0)
    load_variant(loaded, saved.tensors_path)
    with torch.no_grad():
        assert torch.equal(loaded(data[0]), compressed(data[0]))


def _saved(tmp_path):
    model = Tiny(seed=0)
    report = compress_(model, "wanda-2:4+gluestick-4", calibration=_data())
    return save_variant(model, tmp_path / "variant", report)


def test_loading_onto_a_different_base_is_refused(tmp_path):
    saved = _saved(tmp_path)
    other = Tiny(seed=1)
    with pytest.raises(VariantFileError, match="different base"):
        load_variant(other, saved.tensors_path)
    assert isinstance(other.layers[0].q_proj, nn.Linear)


def test_a_file_with_mismatched_shapes_is_refused(tmp_path):
    saved = _saved(tmp_path)
    tensors = load_file(str(saved.tensors_path))
    tensors["layers.1.up_proj.a"] = torch.zeros(32, 5)
    save_file(tensors, str(saved.tensors_path))
    base = Tiny(seed=0)
    with pytest.raises(VariantFileError, match=r"layer 'layers.1.up_proj': field 'a' has shape \(32, 5\)"):
        load_variant(base, saved.tensors_path)
    assert isinstance(base.layers[1].up_proj, nn.Linear)


def test_a_card_naming_missing_or_foreign_modules_is_refused(tmp_path):
    saved = _saved(tmp_path)
    card = json.loads(saved.card_path.read_text())
    card["layers"]["layers.7.q_proj"] = card["layers"].pop("layers.0.q_proj")
    tensors = load_file(str(saved.tensors_path))
    for field in ("weight", "bias", "a", "b"):
        tensors[f"layers.7.q_proj.{field}"] = tensors.pop(f"layers.0.q_proj.{field}")
    save_file(tensors, str(saved.tensors_path))
    saved.card_path.write_text(json.dumps(card))
    with pytest.raises(VariantFileError, match="layer 'layers.7.q_proj': the model has no such module"):
        load_variant(Tiny(seed=0), saved.tensors_path)
    saved.card_path.write_text(json.dumps({**card, "format": "something-else"}))
    with pytest.raises(VariantFileError, match="field 'format'"):
        load_variant(Tiny(seed=0), saved.tensors_path)
    saved.card_path.unlink()
    with pytest.raises(VariantFileError, match="card not found"):
        load_variant(Tiny(seed=0), saved.tensors_path)
