"""Per-family presets: tiny random models built from transformers configs (no download) and VILA- and
OpenVLA-shaped module trees; each preset must select exactly the expected linears."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import transformers
from torch import nn

from tests import family_checkpoints
from vla_bridge.compress import compress_, parse_variant, save_variant, select_linears
from vla_bridge.compress.families import FAMILIES, UnknownFamilyError, find_family
from vla_bridge.compress.selection import family_summary
from vla_bridge.compress.spec import SelectionConfig, SpecError
from vla_bridge.llava_builder import TINY_SIZE, build_config, build_model, build_tokenizer, navila_corpus

#: two decoder layers of a Llama-like text model: q, k, v, o, gate, up, down each
TEXT = dict(family_checkpoints.TEXT, vocab_size=64, pad_token_id=0, bos_token_id=1, eos_token_id=2)
#: two SigLIP encoder layers: q, k, v, out, fc1, fc2 each (and its pooling head, which no preset selects)
SIGLIP = dict(family_checkpoints.SIGLIP, num_hidden_layers=2, vision_use_head=True)
TEXT_LINEARS = 2 * 7
SIGLIP_LINEARS = 2 * 6


def llava():
    return build_model(build_config(TINY_SIZE, build_tokenizer(navila_corpus())), 0)


def llava_next(
    config_class=transformers.LlavaNextConfig, model_class=transformers.LlavaNextForConditionalGeneration
):
    config = config_class(
        text_config=dict(TEXT, model_type="llama"),
        vision_config=dict(SIGLIP, model_type="siglip_vision_model", vision_use_head=False),
        image_grid_pinpoints=[[32, 32]],
        vision_feature_layer=-1,
    )
    return model_class(config)


def llava_onevision():
    return llava_next(transformers.LlavaOnevisionConfig, transformers.LlavaOnevisionForConditionalGeneration)


def qwen2_5_vl():
    text = dict(TEXT, rope_parameters={"rope_type": "default", "mrope_section": [2, 3, 3]})
    vision = dict(
        depth=2,
        hidden_size=32,
        intermediate_size=64,
        num_heads=2,
        out_hidden_size=32,
        fullatt_block_indexes=[1],
        window_size=8,
        patch_size=2,
        spatial_merge_size=2,
        temporal_patch_size=1,
    )
    config = transformers.Qwen2_5_VLConfig(text_config=text, vision_config=vision)
    return transformers.Qwen2_5_VLForConditionalGeneration(config)


def idefics3():
    config = transformers.Idefics3Config(
        text_config=dict(TEXT, model_type="llama"), vision_config=SIGLIP, scale_factor=2
    )
    return transformers.Idefics3ForConditionalGeneration(config)


def smolvlm():
    config = transformers.SmolVLMConfig(
        text_config=dict(TEXT, model_type="llama"), vision_config=SIGLIP, scale_factor=2
    )
    return transformers.SmolVLMForConditionalGeneration(config)


def paligemma():
    config = transformers.PaliGemmaConfig(
        text_config=dict(TEXT, model_type="gemma", head_dim=16),
        vision_config=dict(SIGLIP, projection_dim=32, vision_use_head=False),
    )
    return transformers.PaliGemmaForConditionalGeneration(config)


def gemma3():
    config = transformers.Gemma3Config(
        text_config=dict(TEXT, head_dim=16, sliding_window=16),
        vision_config=dict(SIGLIP, vision_use_head=False),
        mm_tokens_per_image=4,
    )
    return transformers.Gemma3ForConditionalGeneration(config)


class Block(nn.Module):
    """A Llama-style decoder layer's seven linears."""

    def __init__(self, width: int = 16):
        super().__init__()
        self.self_attn = nn.ModuleDict(
            {k: nn.Linear(width, width) for k in ("q_proj", "k_proj", "v_proj", "o_proj")}
        )
        self.mlp = nn.ModuleDict({k: nn.Linear(width, width) for k in ("gate_proj", "up_proj", "down_proj")})


class ViTBlock(nn.Module):
    """A timm ViT block's four linears (qkv, proj, fc1, fc2)."""

    def __init__(self, width: int = 16):
        super().__init__()
        self.attn = nn.ModuleDict({"qkv": nn.Linear(width, 3 * width), "proj": nn.Linear(width, width)})
        self.mlp = nn.ModuleDict({"fc1": nn.Linear(width, 4 * width), "fc2": nn.Linear(4 * width, width)})


class CausalLM(nn.Module):
    def __init__(self, layers: int):
        super().__init__()
        self.model = nn.Module()
        self.model.layers = nn.ModuleList(Block() for _ in range(layers))
        self.lm_head = nn.Linear(16, 32)


def vila():
    """NaVILA's layout (VILA's LlavaLlamaModel): llm, vision_tower (wrapping SigLIP), mm_projector."""
    model = nn.Module()
    model.llm = CausalLM(3)
    model.vision_tower = nn.Module()
    model.vision_tower.vision_tower = nn.Module()
    model.vision_tower.vision_tower.layers = nn.ModuleList(ViTBlock() for _ in range(2))
    model.mm_projector = nn.Sequential(nn.Linear(16, 16), nn.GELU(), nn.Linear(16, 16))
    return model


def openvla():
    """OpenVLA's layout (Prismatic): language_model, vision_backbone (two fused ViTs), projector."""
    model = nn.Module()
    model.vision_backbone = nn.Module()
    model.vision_backbone.featurizer = nn.Module()
    model.vision_backbone.featurizer.blocks = nn.ModuleList(ViTBlock() for _ in range(2))
    model.vision_backbone.fused_featurizer = nn.Module()
    model.vision_backbone.fused_featurizer.blocks = nn.ModuleList(ViTBlock() for _ in range(1))
    model.projector = nn.Module()
    for name in ("fc1", "fc2", "fc3"):
        setattr(model.projector, name, nn.Linear(16, 16))
    model.language_model = CausalLM(2)
    return model


#: builder -> (family, linears of language, vision, projector)
CASES = {
    "llava": (llava, "llava", (2 * 7, 1 * 6, 2)),
    "llava-next": (llava_next, "llava", (TEXT_LINEARS, SIGLIP_LINEARS, 2)),
    "llava-onevision": (llava_onevision, "llava", (TEXT_LINEARS, SIGLIP_LINEARS, 2)),
    "qwen2.5-vl": (qwen2_5_vl, "qwen2-vl", (TEXT_LINEARS, 2 * 5, 2)),
    "idefics3": (idefics3, "idefics3", (TEXT_LINEARS, SIGLIP_LINEARS, 1)),
    "smolvlm": (smolvlm, "smolvlm", (TEXT_LINEARS, SIGLIP_LINEARS, 1)),
    "paligemma": (paligemma, "paligemma", (TEXT_LINEARS, SIGLIP_LINEARS, 1)),
    "gemma3": (gemma3, "gemma3", (TEXT_LINEARS, SIGLIP_LINEARS, 0)),
    "vila": (vila, "vila", (3 * 7, 2 * 4, 2)),
    "openvla": (openvla, "prismatic", (2 * 7, 3 * 4, 3)),
}


@pytest.fixture(scope="module", params=list(CASES))
def case(request):
    build, family, counts = CASES[request.param]
    return build(), family, counts


def test_each_preset_selects_exactly_the_families_linears(case):
    model, family, (n_language, n_vision, n_projector) = case
    match = find_family(model)
    assert match is not None and match.family.name == family
    language = select_linears(model, SelectionConfig("language"))
    assert len(language) == n_language
    assert all(".layers." in n for n in language), "the LM head and embeddings are never selected"
    vision = select_linears(model, SelectionConfig("vision"))
    assert len(vision) == n_vision
    if n_projector:
        projector = select_linears(model, SelectionConfig("projector"))
        assert len(projector) == n_projector
    else:  # Gemma 3 projects with a bare weight matrix, no nn.Linear
        with pytest.raises(ValueError, match="family gemma3"):
            select_linears(model, SelectionConfig("projector"))
        projector = {}
    assert not set(language) & set(vision) and not set(vision) & set(projector)
    full = select_linears(model)
    assert set(full) == set(language) | set(vision) | set(projector)
    summary = family_summary(model)
    assert summary.family == family
    assert summary.preset_linears == {
        "full": len(full),
        "language": n_language,
        "vision": n_vision,
        "projector": n_projector,
    }


def test_qwen_vision_preset_leaves_out_the_merger_nested_in_it():
    model = qwen2_5_vl()
    vision = select_linears(model, SelectionConfig("vision"))
    assert all(n.startswith("model.visual.blocks.") for n in vision)
    assert set(select_linears(model, SelectionConfig("projector"))) == {
        "model.visual.merger.mlp.0",
        "model.visual.merger.mlp.2",
    }


def test_a_wrapped_model_is_found_under_its_prefix():
    wrapper = nn.Module()
    wrapper.policy = nn.Module()
    wrapper.policy.net = vila()
    match = find_family(wrapper)
    assert (match.family.name, match.root) == ("vila", "policy.net.")
    language = select_linears(wrapper, SelectionConfig("language"))
    assert len(language) == 21 and all(n.startswith("policy.net.llm.model.layers.") for n in language)


def test_a_named_family_overrides_detection():
    model = paligemma()
    assert family_summary(model).family == "paligemma"
    named = select_linears(model, parse_variant("magnitude-2:4@llava.vision").selection)
    assert named == select_linears(model, SelectionConfig("vision"))
    assert family_summary(model, "llava").family == "llava"
    with pytest.raises(UnknownFamilyError, match=r"has no vila layout \(llm, vision_tower, mm_projector\)"):
        select_linears(model, SelectionConfig("language", family="vila"))


def test_an_unknown_family_is_a_clear_error_listing_its_modules():
    model = nn.Module()
    model.encoder = nn.Sequential(nn.Linear(8, 8))
    model.decoder = nn.Module()
    model.decoder.blocks = nn.ModuleList([nn.Linear(8, 8)])
    with pytest.raises(UnknownFamilyError) as info:
        select_linears(model, SelectionConfig("language"))
    message = str(info.value)
    assert "no known model family" in message and "vila" in message and "prismatic" in message
    assert "encoder (Sequential): 0; decoder (Module): blocks" in message
    assert "@{" in message and "include=" in message
    # `full` and explicit patterns need no family
    assert len(select_linears(model)) == 2
    patterns = parse_variant("magnitude-2:4@{decoder.*}").selection
    assert list(select_linears(model, patterns)) == ["decoder.blocks.0"]
    assert family_summary(model).family is None


def test_spec_grammar_names_a_family_or_patterns():
    spec = "wanda-2:4@vila.language:0.5:first+gluestick-16"
    config = parse_variant(spec)
    assert config.selection == SelectionConfig("language", 0.5, "first", family="vila")
    assert config.to_spec() == spec
    patterns = parse_variant("WANDA-2:4@{model.Text_Model.layers.*|model.connector.*}:0.5")
    assert patterns.selection.patterns == ("model.Text_Model.layers.*", "model.connector.*")
    assert parse_variant(patterns.to_spec()) == patterns
    for bad, words in (
        ("wanda-2:4@lava.language", "model family 'lava'"),
        ("wanda-2:4@vila.full", "not full"),
        ("wanda-2:4@{model.x", "without '}'"),
        ("wanda-2:4@{}", "non-empty"),
        ("wanda-2:4@{a}x", "':' after the target"),
    ):
        with pytest.raises(SpecError, match=words):
            parse_variant(bad)


def test_report_and_card_name_the_family_and_preset_counts(tmp_path):
    model = qwen2_5_vl()
    report = compress_(model, "magnitude-2:4@language")
    assert len(report.layers) == TEXT_LINEARS
    assert report.family == "qwen2-vl"
    assert report.preset_linears == {"full": 26, "language": 14, "vision": 10, "projector": 2}
    assert report.to_dict()["preset_linears"] == report.preset_linears
    saved = save_variant(model, tmp_path / "v.safetensors", report)
    card = json.loads(saved.card_path.read_text())
    assert card["family"] == "qwen2-vl"
    assert card["preset_linears"]["language"] == 14


def test_family_keyword_of_compress():
    model = paligemma()
    report = compress_(model, "magnitude-2:4@projector", family="llava")
    assert report.family == "llava" and [r.name for r in report.layers] == [
        "model.multi_modal_projector.linear"
    ]


def test_the_table_names_each_family_once():
    names = [f.name for f in FAMILIES]
    assert len(names) == len(set(names))


def test_the_docs_table_is_the_family_table():
    docs = (Path(__file__).parent.parent / "docs" / "model_families.md").read_text()
    rows = {
        tuple(cell.strip().strip("`") for cell in line.strip("|").split("|"))
        for line in docs.splitlines()
        if line.startswith("| `")
    }
    for family in FAMILIES:
        cells = (
            family.name,
            family.models,
            family.language,
            family.vision,
            family.projector,
            family.class_hint,
        )
        assert cells in rows, f"docs/model_families.md: no table row for {family.name} as in FAMILIES"
