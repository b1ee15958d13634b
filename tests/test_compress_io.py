"""Saving and loading a compressed variant: exact round trip; wrong base or shapes refused clearly."""

import json

import pytest
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from vla_bridge.compress import CompressedLinear, VariantFileError, compress_, load_variant, save_variant
from vla_bridge.compress.kernels import unpack_two_four
from vla_bridge.compress.memory import two_four_bytes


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


def _untouched(model) -> bool:
    """No layer replaced and every tensor as `Tiny(seed=0)` builds it: a refused load changed nothing."""
    state, built = model.state_dict(), Tiny(seed=0).state_dict()
    replaced = any(isinstance(m, CompressedLinear) for m in model.modules())
    same = state.keys() == built.keys() and all(torch.equal(v, built[k]) for k, v in state.items())
    return not replaced and same


def _edit_card(saved, edit):
    card = json.loads(saved.card_path.read_text())
    edit(card)
    saved.card_path.write_text(json.dumps(card))


def _edit_tensors(saved, edit):
    tensors = load_file(str(saved.tensors_path))
    edit(tensors)
    save_file(tensors, str(saved.tensors_path))


LAST = "layers.1.down_proj"  # the last layer the card lists (the LM head stays dense)
AT = f"layer '{LAST}'"


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda c: c["layers"][LAST].update(pattern="x:y"), rf"{AT}: field 'pattern' is 'x:y'"),
        (lambda c: c["layers"][LAST].pop("in_features"), rf"{AT}: field 'in_features' is missing"),
        (lambda c: c["layers"][LAST].update(rank="4"), r"field 'rank' is '4', not a non-negative integer"),
        (lambda c: c.update(variant="wanda-2:4"), r"field 'rank' is 4, the variant has no correction"),
        (lambda c: c.update(variant="magnitude-4:8+gluestick-4"), r"field 'pattern' is '2:4', the variant"),
        (lambda c: c.update(variant="wanda-2:4+gluestick-4:int8"), r"field 'factor_dtype' is 'fp32'"),
        (lambda c: c["layers"][LAST].update(factor_dtype="bf16"), r"field 'a' is torch.float32"),
        (lambda c: c["layers"][LAST]["fields"]["a"].pop("sha256"), r"field 'a' has no sha256"),
        (lambda c: c.update(variant="wanda-9:4"), r"field 'variant'"),
        (lambda c: c.pop("layers"), r"field 'layers' is missing"),
    ],
    ids=[
        "bad-pattern",
        "no-in-features",
        "rank-text",
        "no-correction",
        "other-pattern",
        "int8-variant",
        "factor-dtype",
        "no-digest",
        "bad-variant",
        "no-layers",
    ],  # fmt: skip
)
def test_a_bad_card_is_refused_naming_file_layer_and_field_and_nothing_changes(tmp_path, edit, message):
    saved = _saved(tmp_path)
    _edit_card(saved, edit)
    base = Tiny(seed=0)
    with pytest.raises(VariantFileError, match=message) as refused:
        load_variant(base, saved.tensors_path)
    assert str(saved.tensors_path.with_suffix("")) in str(refused.value)  # the card or its tensors
    assert _untouched(base)


def _inf_in_a(tensors):
    tensors[f"{LAST}.a"][0, 0] = float("inf")


def _nudge_a_value(tensors):
    tensors[f"{LAST}.a"][1, 1] += 1e-3


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (_inf_in_a, rf"{AT}: field 'a' holds non-finite values"),
        (_nudge_a_value, rf"{AT}: field 'a' does not match its sha256"),
        (lambda t: t.pop(f"{LAST}.b"), r"field 'b' is in the card, not in the file"),
        (
            lambda t: t.update({f"{LAST}.scale": torch.ones(4)}),
            r"field 'scale' is in the file, not in the card",
        ),
    ],
    ids=["inf", "edited", "missing", "extra"],
)
def test_bad_tensors_are_refused_before_any_layer_is_installed(tmp_path, edit, message):
    saved = _saved(tmp_path)
    _edit_tensors(saved, edit)
    base = Tiny(seed=0)
    with pytest.raises(VariantFileError, match=message):
        load_variant(base, saved.tensors_path)
    assert _untouched(base)


def test_a_truncated_tensor_file_is_refused_naming_it(tmp_path):
    saved = _saved(tmp_path)
    data = saved.tensors_path.read_bytes()
    saved.tensors_path.write_bytes(data[: len(data) // 2])
    with pytest.raises(VariantFileError, match=rf"{saved.tensors_path}: cannot read the tensors"):
        load_variant(Tiny(seed=0), saved.tensors_path)


def test_a_layer_that_cannot_be_built_leaves_every_layer_unchanged(tmp_path):
    saved = _saved(tmp_path)
    base = Tiny(seed=0)
    with pytest.raises(VariantFileError, match="cannot be built"):
        load_variant(base, saved.tensors_path, sparse_kernel=True)  # no 2:4 kernel for fp32 on the CPU
    assert _untouched(base)


class Wide(nn.Module):
    """Input widths that are multiples of 32: every 2:4 weight is stored packed."""

    def __init__(self, seed):
        super().__init__()
        torch.manual_seed(seed)
        self.up, self.down = nn.Linear(64, 128), nn.Linear(128, 64)

    def forward(self, x):
        return self.down(torch.relu(self.up(x)))


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_two_four_weights_are_stored_as_kept_values_and_positions(tmp_path, dtype):
    data = [torch.randn(4, 64, generator=torch.Generator().manual_seed(2)).to(dtype)]
    model = Wide(seed=0).to(dtype)
    dense_path = tmp_path / "dense.safetensors"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(dense_path))
    report = compress_(model, "wanda-2:4+gluestick-4", calibration=data)
    saved = save_variant(model, tmp_path / "variant", report)
    tensors = load_file(str(saved.tensors_path))
    assert "up.weight" not in tensors and tensors["up.meta"].dtype == torch.int32
    stored = tensors["up.values"].nbytes + tensors["up.meta"].nbytes
    assert stored == two_four_bytes(128, 64, dtype.itemsize)  # 0.5625 of 16-bit dense, 0.53 of 32-bit
    assert saved.tensors_path.stat().st_size < dense_path.stat().st_size  # glued, and still smaller
    loaded = Wide(seed=0).to(dtype)
    load_variant(loaded, saved.tensors_path)
    with torch.no_grad():
        assert torch.equal(loaded(data[0]), model(data[0]))


def test_a_file_in_the_dense_layout_of_format_1_still_loads(tmp_path):
    data = [torch.randn(4, 64, generator=torch.Generator().manual_seed(2))]
    model = Wide(seed=0)
    report = compress_(model, "wanda-2:4+gluestick-4", calibration=data)
    saved = save_variant(model, tmp_path / "variant", report)

    def to_dense_layout(tensors):
        for name in ("up", "down"):
            values, meta = tensors.pop(f"{name}.values"), tensors.pop(f"{name}.meta")
            tensors[f"{name}.weight"] = unpack_two_four(values, meta)

    def to_format_1(card):
        card["format"] = "legnav-compressed-variant/1"
        for name, layer in card["layers"].items():
            fields = layer["fields"]
            fields.pop("values"), fields.pop("meta")
            fields["weight"] = {
                "shape": [layer["out_features"], layer["in_features"]],
                "dtype": "torch.float32",
            }
            for entry in fields.values():
                entry.pop("sha256", None)
            assert name in ("up", "down")

    _edit_tensors(saved, to_dense_layout)
    _edit_card(saved, to_format_1)
    loaded = Wide(seed=0)
    load_variant(loaded, saved.tensors_path)
    with torch.no_grad():
        assert torch.equal(loaded(data[0]), model(data[0]))
