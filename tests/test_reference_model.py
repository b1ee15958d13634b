"""The reference VLA's pieces: a LLaVA built from transformers classes that saves, reloads through the
bridge's Hugging Face adapter, and reads NaVILA's prompt with 8 frames."""

import numpy as np
import pytest
import torch

from navsim.train.dataset import IGNORE_INDEX, build_training_set
from navsim.train.demos import EpisodeRecord
from navsim.train.training import save_checkpoint
from vla_bridge.actions import parse_action
from vla_bridge.hf import HFNavigator
from vla_bridge.llava_builder import (
    IMAGE_TOKEN,
    TINY_SIZE,
    action_sentences,
    build_config,
    build_model,
    build_processor,
    build_tokenizer,
    navila_corpus,
)
from vla_bridge.observation import Observation
from vla_bridge.reference.configuration import CARD_NAME
from vla_bridge.reference.modeling import encode_queries, generate_texts

INSTRUCTION = "Walk past the blue sofa and stop beside the red lamp in the kitchen."


@pytest.fixture(scope="module")
def toy():
    tokenizer = build_tokenizer(navila_corpus([INSTRUCTION]))
    processor = build_processor(tokenizer, TINY_SIZE)
    config = build_config(TINY_SIZE, tokenizer)
    return processor, build_model(config, seed=0).eval()


def test_every_action_sentence_is_in_vocabulary_and_round_trips(toy):
    processor, _ = toy
    tok = processor.tokenizer
    for sentence in action_sentences():
        ids = tok(sentence, add_special_tokens=False).input_ids
        assert tok.unk_token_id not in ids
        assert parse_action(tok.decode(ids)).to_text() == sentence


def test_prompt_has_eight_frames_of_image_tokens(toy):
    processor, _ = toy
    frames = [np.full((48, 48, 3), k, np.uint8) for k in range(3)]  # 3 stored: 5 black pads
    inputs = encode_queries(processor, [frames], [INSTRUCTION])
    image_token = processor.tokenizer.convert_tokens_to_ids(IMAGE_TOKEN)
    assert int((inputs["input_ids"] == image_token).sum()) == 8 * TINY_SIZE.tokens_per_frame
    assert inputs["pixel_values"].shape == (8, 3, TINY_SIZE.image_size_px, TINY_SIZE.image_size_px)


def test_training_rows_mask_the_prompt_and_pad_history_with_black(toy):
    processor, _ = toy
    size = TINY_SIZE.image_size_px
    record = EpisodeRecord(
        "1",
        "apt_0000000",
        INSTRUCTION,
        np.full((3, size, size, 3), 200, np.uint8),
        np.array([1, 3]),
        (action_sentences()[0], action_sentences()[-1]),
        True,
        0.5,
        0,
        0,
    )
    data = build_training_set([record], processor)
    assert data.frame_index[0].tolist() == [0] * 7 + [1]  # current frame only, 7 black pads
    assert data.frame_index[1, -1] == 3
    answer = data.labels[0][data.labels[0] != IGNORE_INDEX].tolist()
    assert processor.tokenizer.decode(answer, skip_special_tokens=True) == action_sentences()[0].lower()
    batch = data.batch(torch.arange(2))
    assert float(batch["pixel_values"].min()) == -1.0  # the black pads, normalised


def test_checkpoint_loads_through_the_hf_adapter_and_answers_alike(toy, tmp_path):
    processor, model = toy
    save_checkpoint(model, processor, {"name": "toy"}, tmp_path)
    assert (tmp_path / CARD_NAME).is_file()
    navigator = HFNavigator(tmp_path)
    frames = tuple(np.random.default_rng(k).integers(0, 255, (48, 48, 3), dtype=np.uint8) for k in range(4))
    via_adapter = navigator.generate_text([Observation(frames, INSTRUCTION, 2.0)])[0]
    reloaded = navigator.model
    direct = generate_texts(reloaded, navigator.processor, [list(frames)], [INSTRUCTION])[0]
    assert via_adapter == direct.strip()
    # a prompt past the model's context is cut alike on both paths
    long = " ".join([INSTRUCTION] * 200)
    assert navigator.act(Observation(frames, long, 2.0)).instruction_tokens_dropped > 0
    via_adapter = navigator.generate_text([Observation(frames, long, 2.0)])[0]
    assert via_adapter == generate_texts(reloaded, navigator.processor, [list(frames)], [long])[0].strip()
