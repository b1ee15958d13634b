"""The Hugging Face adapter across families: tiny random checkpoints of LLaVA, Idefics3, PaliGemma, Qwen2-VL
and Qwen2.5-VL, each with its own offline tokenizer, processor and chat template, loaded from disk as a
downloaded one would be, and run end to end by `navsim eval` with a compressed variant."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import torch
from PIL import Image

import navsim  # noqa: F401  (headless GL before mujoco loads)
from navsim.cli import main
from navsim.run import variants
from navsim.run.results import EPISODES_FILE, read_episodes
from navsim.service.config import ServiceConfig
from navsim.service.spec import RunRequest, SpecRejected, to_eval_spec
from tests.family_checkpoints import BUILDERS
from vla_bridge.actions import NavAction
from vla_bridge.errors import NavigatorSpecError
from vla_bridge.hf import IMAGE_INPUTS, HFNavigator, ImageInputs
from vla_bridge.observation import Observation
from vla_bridge.specs import check_model_spec

#: family -> (model class, family the compression presets detect)
EXPECTED = {
    "llava": ("LlavaForConditionalGeneration", "llava"),
    "idefics3": ("Idefics3ForConditionalGeneration", "idefics3"),
    "paligemma": ("PaliGemmaForConditionalGeneration", "paligemma"),
    "qwen2_vl": ("Qwen2VLForConditionalGeneration", "qwen2-vl"),
    "qwen2_5_vl": ("Qwen2_5_VLForConditionalGeneration", "qwen2-vl"),
}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """family -> its checkpoint folder, each built once for the module, when first asked for."""
    paths = {}

    def build(family: str):
        if family not in paths:
            paths[family] = BUILDERS[family](tmp_path_factory.mktemp(family) / "ckpt")
        return paths[family]

    return build


@pytest.fixture(params=list(BUILDERS))
def checkpoint(request, built):
    return request.param, built(request.param)


def observations() -> list[Observation]:
    rng = np.random.default_rng(0)
    frames = tuple(rng.integers(0, 256, (64, 64, 3), dtype=np.uint8) for _ in range(5))
    return [
        Observation(frames[:1], "walk to the sofa", 0.0),
        Observation(frames, "turn left at the door", 2.0),
    ]


def frames_per_query(family: str, inputs: dict, batch: int) -> int:
    if "image_grid_thw" in inputs:  # Qwen: the patches of every image in one tensor, a grid per image
        return inputs["image_grid_thw"].shape[0] // batch
    pixels = inputs["pixel_values"]
    return pixels.shape[1] if family == "idefics3" else pixels.shape[0] // batch


def test_each_family_loads_with_its_own_processor_and_answers_greedily(checkpoint):
    family, path = checkpoint
    navigator = HFNavigator(path, max_new_tokens=6)
    assert type(navigator.model).__name__ == EXPECTED[family][0]
    batch = observations()
    inputs = navigator.encode_batch(batch)
    assert frames_per_query(family, inputs, len(batch)) == 8, "8 frames per query, as NaVILA sends them"
    assert "labels" not in inputs
    actions = navigator.act_batch(batch)
    assert len(actions) == 2 and all(isinstance(a, NavAction) for a in actions)
    assert [a.raw_text for a in navigator.act_batch(batch)] == [a.raw_text for a in actions], "greedy"
    with torch.inference_mode():
        assert navigator.model(**navigator.encode(batch[1])).logits.shape[0] == 1  # calibration input


@pytest.mark.skipif(importlib.util.find_spec("torchvision") is not None, reason="torchvision is installed")
def test_qwen_processors_are_built_without_their_video_processor(built):
    """Their video processors need torchvision; the image path does not, and is all a navigator uses."""
    for family in ("qwen2_vl", "qwen2_5_vl"):
        processor = HFNavigator(built(family)).processor
        assert type(processor.image_processor).__name__ == "Qwen2VLImageProcessorPil"
        assert not hasattr(processor, "video_processor")


def test_paligemma_gets_its_images_before_the_text(built):
    navigator = HFNavigator(built("paligemma"))
    assert navigator.image_inputs == ImageInputs(per_prompt=True, in_text=False)
    assert "<image>" not in navigator.prompt("go") and "\n" not in navigator.prompt("go")
    ids = navigator.encode(observations()[0])["input_ids"][0]
    image_id = navigator.processor.image_token_id
    n_images = int((ids == image_id).sum())
    assert n_images == 8 * 16 and bool((ids[:n_images] == image_id).all())


def test_idefics3_takes_one_tile_per_frame(built):
    navigator = HFNavigator(built("idefics3"))
    assert IMAGE_INPUTS["idefics3"].processor_options == {"do_image_splitting": False}
    batch = observations()
    texts = [navigator.prompt(o.instruction) for o in batch]
    images = [Image.fromarray(f) for o in batch for f in o.frames[:1] * 8]
    split = navigator.processor(text=texts, images=images, return_tensors="pt", padding=True)
    assert split["pixel_values"].shape[1] > 8, "the checkpoint's own processor splits frames into tiles"
    assert navigator.encode_batch(batch)["pixel_values"].shape[1] == 8


@pytest.mark.slow
def test_navsim_eval_runs_each_family_dense_and_compressed(checkpoint, tmp_path, monkeypatch):
    family, path = checkpoint
    monkeypatch.setattr(variants, "CALIBRATION_EPISODES", 1)
    out = tmp_path / "run"
    variant = "wanda-2:4@language+gluestick-16"
    args = ["eval", "--navigator", f"hf:{path}", "--variants", f"dense,{variant}", "--episodes", "1"]
    assert main([*args, "--max-steps", "15", "--rerun", "off", "--out", str(out)]) == 0
    records = read_episodes(out / EPISODES_FILE).records
    assert sorted(r["variant"] for r in records) == sorted(["dense", variant])
    assert all(isinstance(r["result"]["metrics"]["invalid_actions"], int) for r in records)
    (card_path,) = (out / variants.VARIANTS_DIR).glob("*.json")
    card = json.loads(card_path.read_text())
    assert card["family"] == EXPECTED[family][1]
    assert len(card["layers"]) == card["preset_linears"]["language"] == 2 * 7


def test_what_a_checkpoint_cannot_do_is_refused_before_the_run_folder_is_made(built, tmp_path, capsys):
    out = tmp_path / "run"
    spec = f"hf:{built('qwen2_vl')}?max_new_tokens=4"
    common = ["--episodes", "1", "--rerun", "off", "--out", str(out)]
    assert main(["eval", "--navigator", spec, "--variants", "dense,wanda-2:4@{nomatch.*}", *common]) == 2
    err = capsys.readouterr().err
    assert "variant 'wanda-2:4@{nomatch.*}'" in err and "matched no nn.Linear" in err
    assert main(["eval", "--navigator", f"{spec}&dtype=float64", *common]) == 2
    assert "dtype 'float64' is not one of" in capsys.readouterr().err
    assert not out.exists(), "a refused start writes nothing"


def test_the_service_refuses_at_submission_what_the_command_refuses_at_its_start(built, tmp_path):
    path = built("qwen2_vl")
    config = ServiceConfig(runs_dir=tmp_path / "runs", model_roots=(path.parent,))
    nomatch = RunRequest(navigator=f"hf:{path}", variants=["dense", "wanda-2:4@{nomatch.*}"])
    with pytest.raises(SpecRejected, match="matched no nn.Linear") as caught:
        to_eval_spec(nomatch, config, tmp_path / "run")
    assert caught.value.field == "variants"
    bad_option = RunRequest(navigator=f"hf:{path}?max_new_tokens=many")
    with pytest.raises(SpecRejected, match="option max_new_tokens='many' is not int") as caught:
        to_eval_spec(bad_option, config, tmp_path / "run")
    assert caught.value.field == "navigator"
    for navigator in (f"hf:{path}?max_new_tokens=4", "reference?max_new_tokens=4"):
        assert to_eval_spec(RunRequest(navigator=navigator), config, tmp_path / "run").navigator == navigator


def test_a_processor_that_needs_torchvision_is_refused_at_the_start_naming_the_fix(built, monkeypatch):
    def needs_torchvision(*args, **kwargs):
        raise ImportError("LlavaImageProcessorFast requires the Torchvision library but it was not found")

    monkeypatch.setattr("vla_bridge.hf.AutoProcessor.from_pretrained", needs_torchvision)
    with pytest.raises(NavigatorSpecError) as caught:
        check_model_spec(f"hf:{built('llava')}")
    message = str(caught.value)
    assert "its processor cannot be built" in message and "Torchvision library" in message
    assert "install a torchvision built for this torch" in message and "\n" not in message
