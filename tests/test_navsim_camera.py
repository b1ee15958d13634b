"""The head camera's frame size and field of view are part of a run's configuration."""

from __future__ import annotations

import json

import numpy as np
import pydantic
import pytest
from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil
from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil
from transformers.models.siglip.image_processing_pil_siglip import SiglipImageProcessorPil
from transformers.models.smolvlm.image_processing_pil_smolvlm import SmolVLMImageProcessorPil

import navsim  # noqa: F401  (headless GL before mujoco loads)
from locomotion.config import DEFAULT_PREFIX, HEAD_CAM, vertical_fov_deg
from navsim.cli import build_parser, main
from navsim.engine.world import FRAME_SIZE_PX, World
from navsim.run.results import EPISODES_FILE, RUN_FILE
from navsim.run.spec import EvalSpec
from navsim.service.config import ServiceConfig
from navsim.service.spec import RunRequest, to_eval_spec
from navsim.train.camera import RENDER_SIZE_PX
from tests.navsim_fixtures import episode, room_scene
from vla_bridge.llava_builder import TINY_SIZE, build_llava
from vla_bridge.specs import preferred_frame_size_px, processor_image_size_px


def render(frame_size_px: int, hfov_deg: float) -> tuple[np.ndarray, float]:
    world = World(
        room_scene(), episode((0.0, 0.0), 0.0, (2.0, 0.0)), frame_size_px=frame_size_px, hfov_deg=hfov_deg
    )
    try:
        return world.render(), float(world.model.camera(DEFAULT_PREFIX + HEAD_CAM).fovy[0])
    finally:
        world.close()


def test_world_renders_at_the_runs_size_and_field_of_view():
    wide, wide_fovy = render(64, 90.0)
    narrow, narrow_fovy = render(64, 45.0)
    assert wide_fovy == pytest.approx(vertical_fov_deg(90.0)) and narrow_fovy == pytest.approx(45.0)
    assert wide.shape == narrow.shape == (64, 64, 3) and not np.array_equal(wide, narrow)
    large, _ = render(512, 97.0)  # NaVILA-Bench's frames: beyond MuJoCo's default 640 x 480 buffer height
    assert large.shape == (512, 512, 3) and large.std() > 0


def test_out_of_range_camera_settings_are_refused():
    with pytest.raises(ValueError, match="frame_size_px must be an integer in"):
        EvalSpec(frame_size_px=8)
    with pytest.raises(ValueError, match="hfov_deg must be in"):
        EvalSpec(hfov_deg=180.0)


def test_cli_and_service_carry_the_camera_into_run_json(tmp_path):
    out = tmp_path / "run"
    args = ["eval", "--navigator", "forward", "--episodes", "1", "--max-steps", "5", "--rerun", "off"]
    assert main([*args, "--frame-size-px", "32", "--hfov-deg", "60", "--out", str(out)]) == 0
    config = json.loads((out / RUN_FILE).read_text())["config"]
    assert (config["frame_size_px"], config["hfov_deg"]) == (32, 60.0)
    service = ServiceConfig(runs_dir=tmp_path)
    spec = to_eval_spec(RunRequest(navigator="forward", frame_size_px=384, hfov_deg=97.0), service, out)
    assert (spec.frame_size_px, spec.hfov_deg) == (384, 97.0)
    with pytest.raises(pydantic.ValidationError, match="hfov_deg"):
        RunRequest(navigator="forward", hfov_deg=200.0)


def test_a_run_renders_at_the_navigators_stated_size_by_default(tmp_path):
    checkpoint = build_llava(tmp_path / "tiny")
    assert preferred_frame_size_px(f"hf:{checkpoint}") == TINY_SIZE.image_size_px
    assert EvalSpec(navigator="reference").frame_size_px == RENDER_SIZE_PX == FRAME_SIZE_PX, "trained on"
    assert EvalSpec(navigator="oracle").frame_size_px == EvalSpec(navigator="forward").frame_size_px == 128
    assert preferred_frame_size_px("forward") is None and preferred_frame_size_px("hf:/no/such") is None
    out = tmp_path / "run"
    args = ["eval", "--navigator", f"hf:{checkpoint}", "--episodes", "1", "--max-steps", "5"]
    assert main([*args, "--rerun", "off", "--out", str(out)]) == 0
    assert json.loads((out / RUN_FILE).read_text())["config"]["frame_size_px"] == TINY_SIZE.image_size_px
    assert build_parser().parse_args([*args, "--frame-size-px", "48", "--out", "x"]).frame_size_px == 48
    assert EvalSpec(navigator=f"hf:{checkpoint}", frame_size_px=48).frame_size_px == 48, "a number wins"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval", "--navigator", "forward", "--frame-size-px", "big", "--out", "x"])


def test_an_hf_checkpoints_size_is_its_processors(tmp_path):
    checkpoint = build_llava(tmp_path / "tiny")
    saved = json.loads((checkpoint / "processor_config.json").read_text())
    saved["image_processor"]["size"] = {"height": 48, "width": 48}
    (checkpoint / "processor_config.json").write_text(json.dumps(saved))
    assert preferred_frame_size_px(f"hf:{checkpoint}") == 48, "the processor's, not the tower's"
    saved["image_processor"]["size"] = {"height": 2048, "width": 2048}
    (checkpoint / "processor_config.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match="states 2048 px frames, outside"):
        EvalSpec(navigator=f"hf:{checkpoint}")


@pytest.mark.parametrize(
    ("processor", "side_px"),
    [
        (CLIPImageProcessorPil(crop_size=336, size={"shortest_edge": 336}), 336),  # LLaVA 1.5: the crop
        (SiglipImageProcessorPil(size={"height": 224, "width": 224}), 224),  # PaliGemma
        (SmolVLMImageProcessorPil(), 364),  # one tile per frame: the tile
        (Qwen2VLImageProcessorPil(), None),  # a pixel budget: frames keep their resolution
    ],
)
def test_processor_image_size_per_family(processor, side_px):
    assert processor_image_size_px(processor.to_dict()) == side_px


def test_an_old_run_folder_of_128_px_resumes_under_the_default(tmp_path):
    out = tmp_path / "run"
    args = ["eval", "--navigator", "forward", "--episodes", "1", "--max-steps", "5", "--rerun", "off"]
    assert main([*args, "--frame-size-px", "128", "--out", str(out)]) == 0
    before = (out / RUN_FILE).read_bytes(), (out / EPISODES_FILE).read_bytes()
    assert main([*args, "--out", str(out)]) == 0
    assert ((out / RUN_FILE).read_bytes(), (out / EPISODES_FILE).read_bytes()) == before
    service = ServiceConfig(runs_dir=tmp_path)
    assert to_eval_spec(RunRequest(navigator="forward"), service, out).frame_size_px == 128
    assert RunRequest(navigator="forward", frame_size_px="auto").frame_size_px == "auto"
    with pytest.raises(pydantic.ValidationError, match="frame_size_px"):
        RunRequest(navigator="forward", frame_size_px="big")
