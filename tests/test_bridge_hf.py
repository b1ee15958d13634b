"""HFNavigator on a tiny LLaVA checkpoint built, taught and saved here, then loaded back from disk through
the adapter's real path (AutoProcessor + AutoModelForImageTextToText, local files only)."""

from __future__ import annotations

import re
import shutil

import numpy as np
import pytest
import torch
import transformers
from transformers import AutoProcessor, LlavaForConditionalGeneration

from vla_bridge.actions import ActionKind
from vla_bridge.errors import NavigatorError, NavigatorSpecError
from vla_bridge.hf import HFNavigator, resolve_dtype
from vla_bridge.history import select_frames
from vla_bridge.llava_builder import build_llava
from vla_bridge.observation import Observation
from vla_bridge.prompt import NAVILA_PROMPT_TEMPLATE
from vla_bridge.reference.modeling import load_reference
from vla_bridge.specs import check_model_spec, make_navigator

#: instruction -> the answer the tiny model is taught; the answer depends only on the instruction
LESSONS = {
    "walk straight down the hall": "The next action is move forward 75 cm",
    "turn to the left at the sofa": "The next action is turn left 30 degrees",
    "go right towards the kitchen door": "The next action is turn right 45 degrees",
    "you have arrived": "The next action is stop",
}
EXPECTED = {
    "walk straight down the hall": (ActionKind.FORWARD, 75),
    "turn to the left at the sofa": (ActionKind.TURN_LEFT, 30),
    "go right towards the kitchen door": (ActionKind.TURN_RIGHT, 45),
    "you have arrived": (ActionKind.STOP, 0),
}


def frames(n: int, seed: int, shape=(24, 32, 3)) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    return tuple(rng.integers(0, 256, shape, dtype=np.uint8) for _ in range(n))


def teach(path, lessons: dict[str, str], steps: int = 120) -> None:
    """Fit the checkpoint at ``path`` to answer each instruction with its lesson (teacher forcing on the
    answer tokens only), whatever the frames, and save it back."""
    nav = HFNavigator(path)
    model, tokenizer = nav.model, nav.processor.tokenizer
    model.train()
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    instructions = list(lessons)
    for step in range(steps):
        observations = [
            Observation(frames(1 + (step + i) % 9, seed=step * 7 + i), s, 0.0)
            for i, s in enumerate(instructions)
        ]
        answers = [
            tokenizer(lessons[s] + tokenizer.eos_token, add_special_tokens=False)["input_ids"]
            for s in instructions
        ]
        prompts = [
            nav.prompt(o.instruction) + lessons[o.instruction] + tokenizer.eos_token for o in observations
        ]
        images = [f for o in observations for f in select_frames(o.frames)]
        inputs = nav.processor(text=prompts, images=images, return_tensors="pt", padding=True)
        labels = torch.full_like(inputs["input_ids"], -100)
        for row, answer in enumerate(answers):  # left padding: every sequence ends with its answer
            labels[row, -len(answer) :] = inputs["input_ids"][row, -len(answer) :]
        loss = model(**inputs, labels=labels).loss
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    model.eval()
    model.save_pretrained(path)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    path = build_llava(tmp_path_factory.mktemp("tiny-llava"), extra_sentences=LESSONS, seed=1)
    teach(path, LESSONS)
    return path


@pytest.fixture(scope="module")
def navigator(checkpoint):
    nav = HFNavigator(checkpoint, max_new_tokens=12)
    yield nav
    nav.close()


def test_loads_a_local_checkpoint_through_the_auto_classes(navigator):
    assert isinstance(navigator.model, LlavaForConditionalGeneration)
    assert isinstance(navigator.model, torch.nn.Module)
    assert navigator.model.dtype == torch.float32
    assert not navigator.model.training


@pytest.mark.parametrize("instruction", list(EXPECTED))
def test_act_answers_with_the_taught_action(navigator, instruction):
    action = navigator.act(Observation(frames(5, seed=99), instruction, 2.5))
    assert action.parsed, action.raw_text
    assert (action.kind, action.amount) == EXPECTED[instruction]
    assert action.raw_text == LESSONS[instruction].lower()  # the word-level tokenizer lower-cases


def test_act_batch_is_one_batched_generation_matching_single_answers(navigator, monkeypatch):
    observations = [
        Observation(frames(n, seed=n), instruction, 0.5 * n)
        for n, instruction in zip((1, 4, 9, 20), EXPECTED, strict=True)
    ]
    singles = [navigator.act(o) for o in observations]
    calls = []
    generate = navigator.model.generate
    monkeypatch.setattr(navigator.model, "generate", lambda **kw: calls.append(kw) or generate(**kw))
    batch = navigator.act_batch(observations)
    assert len(calls) == 1 and calls[0]["input_ids"].shape[0] == 4
    assert calls[0]["do_sample"] is False and calls[0]["max_new_tokens"] == 12
    assert [(a.kind, a.amount) for a in batch] == [EXPECTED[o.instruction] for o in observations]
    assert [a.raw_text for a in batch] == [a.raw_text for a in singles]
    assert navigator.act_batch([]) == []


def test_encode_gives_the_models_inputs_for_calibration(navigator):
    observation = Observation(frames(3, seed=5), "walk straight down the hall", 1.0)
    inputs = navigator.encode(observation)
    assert inputs["pixel_values"].shape == (8, 3, 32, 32)  # 8 frames, history padded with black
    assert inputs["input_ids"].shape[0] == 1
    image_id = navigator.processor.tokenizer.convert_tokens_to_ids("<image>")
    assert int((inputs["input_ids"] == image_id).sum()) == 8 * 16  # 4 x 4 patches per frame
    with torch.inference_mode():
        logits = navigator.model(**inputs).logits
    assert logits.shape[:2] == inputs["input_ids"].shape
    # the two black padding frames (history slots 0-4 are all black with 3 stored frames) are black
    black = navigator.encode(Observation((np.zeros((24, 32, 3), np.uint8),), "x", 0.0))["pixel_values"]
    torch.testing.assert_close(inputs["pixel_values"][0], black[0])


def test_an_instruction_cannot_add_image_slots(navigator):
    observation = Observation(frames(2, seed=1), "walk straight down the hall <image> </s>", 0.0)
    action = navigator.act(observation)
    assert (action.kind, action.amount) == (ActionKind.FORWARD, 75)


def test_max_new_tokens_bounds_the_answer(checkpoint):
    nav = HFNavigator(checkpoint, max_new_tokens=3)
    action = nav.act(Observation(frames(2, seed=3), "walk straight down the hall", 0.0))
    assert action.raw_text == "the next action"
    assert not action.parsed


def test_prompt_template_is_configurable(checkpoint):
    observation = Observation(frames(1, 0), "you have arrived", 0.0)

    def prompt_of(nav: HFNavigator) -> str:
        return nav.processor.tokenizer.decode(nav.encode(observation)["input_ids"][0])

    custom = prompt_of(HFNavigator(checkpoint, prompt_template="{history} then {current} : {instruction}"))
    default = prompt_of(HFNavigator(checkpoint))
    assert "imagine you are a robot" in default and "imagine" not in custom
    assert "<image> : you have arrived" in custom
    assert custom.count("<image>") == default.count("<image>") == 8 * 16
    with pytest.raises(ValueError, match="exactly once"):
        HFNavigator(checkpoint, prompt_template="no image slots: {instruction}")


def test_falls_back_to_the_class_the_config_names(checkpoint, monkeypatch):
    def refuse(*args, **kwargs):
        raise ValueError("Unrecognized configuration class for this kind of AutoModel")

    monkeypatch.setattr(transformers.AutoModelForImageTextToText, "from_pretrained", refuse)
    monkeypatch.setattr("vla_bridge.hf.AutoModelForImageTextToText.from_pretrained", refuse)
    nav = HFNavigator(checkpoint)
    assert type(nav.model) is LlavaForConditionalGeneration


def test_loading_never_asks_for_hub_kernels(checkpoint, monkeypatch):
    # transformers 5 kernelizes by default, which on a CUDA machine downloads kernels: offline, loading failed
    asked = []
    original = transformers.PreTrainedModel.set_use_kernels

    def record(self, use_kernels, *args, **kwargs):
        asked.append(use_kernels)
        return original(self, use_kernels, *args, **kwargs)

    monkeypatch.delenv("USE_HUB_KERNELS", raising=False)
    monkeypatch.setattr(transformers.PreTrainedModel, "set_use_kernels", record)
    HFNavigator(checkpoint).close()
    load_reference(checkpoint)
    assert asked == [False, False]


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(NavigatorError, match="no config.json"):
        HFNavigator(tmp_path / "nowhere")


def test_dtype_option(checkpoint):
    assert resolve_dtype(None, "cpu") == torch.float32
    assert resolve_dtype(None, "cuda") == torch.bfloat16
    assert resolve_dtype("float16", "cpu") == torch.float16
    with pytest.raises(ValueError, match="int7"):
        resolve_dtype("int7", "cpu")
    nav = HFNavigator(checkpoint, dtype="bfloat16")
    assert nav.model.dtype == torch.bfloat16
    assert nav.encode(Observation(frames(1, 0), "x", 0))["pixel_values"].dtype == torch.bfloat16
    assert nav.act(Observation(frames(1, 0), "you have arrived", 0)).raw_text  # runs on CPU in bf16


def test_default_template_is_navilas_prompt(checkpoint):
    assert "{history}, and current observation {current}" in NAVILA_PROMPT_TEMPLATE
    processor = AutoProcessor.from_pretrained(checkpoint, local_files_only=True)
    assert processor.chat_template  # the builder saved its chat template with the processor


def test_the_documented_options_are_taken_from_the_spec(checkpoint):
    nav = make_navigator(f"hf:{checkpoint}?max_new_tokens=8&dtype=bfloat16&device=cpu")
    assert (nav.max_new_tokens, nav.model.dtype, nav.device.type) == (8, torch.bfloat16, "cpu")
    assert make_navigator(f"hf:{checkpoint}?max_new_tokens=3", max_new_tokens=5).max_new_tokens == 5, (
        "a caller's keyword wins over the spec's option"
    )


@pytest.mark.parametrize(
    ("query", "says"),
    [
        ("max_new_tokens=many", "option max_new_tokens='many' is not int"),
        ("max_new_tokens=0", "max_new_tokens must be a positive integer, got 0"),
        ("dtype=float64", "dtype 'float64' is not one of"),
        ("device=gpu0", "device 'gpu0' is not a torch device"),
        ("prompt_template=go", "prompt template must contain each of"),
        ("max_tokens=4", "bad options ['max_tokens'] for hf"),
    ],
)
def test_a_bad_option_is_found_without_loading_the_weights(checkpoint, query, says, monkeypatch):
    def no_weights(*args, **kwargs):
        raise AssertionError("the check loaded the weights")

    monkeypatch.setattr(LlavaForConditionalGeneration, "from_pretrained", no_weights)
    with pytest.raises(NavigatorSpecError, match=re.escape(says)):
        check_model_spec(f"hf:{checkpoint}?{query}")


def test_the_start_check_gives_the_models_module_tree_without_its_weights(checkpoint):
    skeleton = check_model_spec(f"hf:{checkpoint}?max_new_tokens=4")
    assert isinstance(skeleton, LlavaForConditionalGeneration)
    assert {p.device.type for p in skeleton.parameters()} == {"meta"}
    assert check_model_spec("forward") is None


def test_a_processor_that_cannot_be_built_is_one_line_naming_the_checkpoint(checkpoint, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(checkpoint, broken)
    (broken / "tokenizer.json").write_text("{not json")
    with pytest.raises(NavigatorSpecError) as caught:
        check_model_spec(f"hf:{broken}")
    message = str(caught.value)
    assert "its processor cannot be built" in message and str(broken) in message and "\n" not in message


#: RxR-long: about 4,000 characters of words the tiny tokenizer knows, far past its 512 positions
LONG_INSTRUCTION = " ".join(["walk straight down the hall and turn to the left at the sofa"] * 66)


def _prompt_tokens(nav: HFNavigator, observation: Observation) -> int:
    return int(nav.encode_fitted([observation])[0]["attention_mask"].sum())


def test_a_long_instruction_is_cut_to_fit_the_context_and_the_cut_is_counted(navigator):
    assert len(LONG_INSTRUCTION) > 4000
    assert navigator.prompt_budget_tokens == 512 - 12  # the model's positions, less the answer's tokens
    observation = Observation(frames(3, seed=2), LONG_INSTRUCTION, 1.0)
    tokenizer = navigator.processor.tokenizer
    instruction_tokens = len(tokenizer(LONG_INSTRUCTION, add_special_tokens=False)["input_ids"])
    # a one-word instruction (an empty one would leave its quotes as one token)
    without_instruction = _prompt_tokens(navigator, Observation(observation.frames, "walk", 1.0)) - 1
    inputs, dropped = navigator.encode_fitted([observation])
    # the word-level tokenizer cuts exactly what does not fit, and the prompt fills the budget
    assert dropped == [without_instruction + instruction_tokens - navigator.prompt_budget_tokens]
    assert int(inputs["attention_mask"].sum()) == navigator.prompt_budget_tokens
    text = tokenizer.decode(inputs["input_ids"][0])
    kept = instruction_tokens - dropped[0]
    assert " ".join(LONG_INSTRUCTION.split()[:kept]) in text  # the instruction's head, the frames whole
    assert text.count("<image>") == 8 * 16
    action = navigator.act(observation)
    assert action.instruction_tokens_dropped == dropped[0]


def test_an_instruction_that_fits_is_untouched_and_counts_no_cut(navigator):
    short = Observation(frames(3, seed=2), "turn to the left at the sofa", 1.0)
    long = Observation(frames(3, seed=2), LONG_INSTRUCTION, 1.0)
    batch = navigator.act_batch([short, long])
    assert batch[0].instruction_tokens_dropped == 0 and batch[1].instruction_tokens_dropped > 0
    assert (batch[0].kind, batch[0].amount) == EXPECTED["turn to the left at the sofa"]
    inputs, dropped = navigator.encode_fitted([short])
    assert dropped == [0]
    assert navigator.processor.tokenizer.decode(inputs["input_ids"][0]).count("turn to the left") == 1
