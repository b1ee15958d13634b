"""Plumbing probes of the training stack: relabel oracle demonstrations by a plain function of one input
(turn left if it holds, else forward); a tiny model fitted on them must beat the majority answer, which it
cannot unless that input reaches the decoder (frame order and the history rule included). A rule that is
constant within an episode could also be learnt by recognising the episode from another input, so its
probe blanks the others: black frames for the instruction, one instruction and black frames after the
first for the first frame."""

import dataclasses

import numpy as np
import pytest
import torch

from navsim.train.collect import collect
from navsim.train.dataset import build_training_set
from navsim.train.evaluate import frame_ablation
from navsim.train.fitting import fit, teacher_forced
from navsim.train.training import TrainConfig, scene_jobs, train_episodes
from vla_bridge.actions import forward, turn
from vla_bridge.llava_builder import (
    TINY_SIZE,
    build_config,
    build_model,
    build_processor,
    build_tokenizer,
    navila_corpus,
)

#: TINY_SIZE with 16-px patches: 4 image tokens a frame instead of 16 (186 tokens a sample, not 282), and
#: each half of a frame still has patches of its own for the brightness rules
PROBE_SIZE = dataclasses.replace(TINY_SIZE, patch_size_px=16)
PROBE_BATCH, PROBE_LR = 24, 2e-3
#: steps a probe's fit takes. The current frame is the slow one: 400 steps end at 0.87 and 0.82 answer
#: accuracy (seeds 0 and 1) against 0.60 needed, 16-sample batches or 300 steps at a doubled rate at 0.61
#: to 0.75; the other two reach 1.0 within 150
PROBE_STEPS = {"current frame": 400, "first frame of the history": 150, "instruction": 150}


def _brighter_left(frame: np.ndarray) -> bool:
    halves = frame.reshape(frame.shape[0], 2, -1)
    return bool(halves[:, 0].mean() > halves[:, 1].mean())


def _commonest_split_word(instructions: list[str]) -> str:
    """The word whose share of instructions is closest to one half (so neither answer dominates)."""
    words = sorted({w for text in instructions for w in text.lower().split()})
    return min(
        words, key=lambda w: abs(sum(w in t.lower().split() for t in instructions) / len(instructions) - 0.5)
    )


# Each rule labels a query by one input pathway alone.
PATHWAY_RULES = {
    "current frame": lambda record, count, word: _brighter_left(record.frames[count - 1]),
    "first frame of the history": lambda record, count, word: _brighter_left(record.frames[0]),
    "instruction": lambda record, count, word: word in record.instruction.lower().split(),
}


def _black_after(record, first: int):
    frames = record.frames.copy()
    frames[first:] = 0
    return dataclasses.replace(record, frames=frames)


#: what each probe's records keep: everything but the pathway its rule reads is made uninformative
ISOLATE = {
    "current frame": lambda record, instruction: record,
    "first frame of the history": lambda record, instruction: dataclasses.replace(
        _black_after(record, 1), instruction=instruction
    ),
    "instruction": lambda record, instruction: _black_after(record, 0),
}


@pytest.fixture(scope="module")
def probe_records():
    """Oracle demonstrations on 4 train scenes at the tiny size, rendered once for the pathway probes."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MUJOCO_GL", "egl")
        return collect(scene_jobs(train_episodes(range(4), 0, 1), PROBE_SIZE.image_size_px, True, 0), None, 0)


@pytest.mark.slow
@pytest.mark.parametrize("pathway", PATHWAY_RULES)
def test_the_model_learns_from_each_input_pathway(pathway, probe_records):
    left, ahead = turn(15, left=True).to_text(), forward(75).to_text()
    word = _commonest_split_word([r.instruction for r in probe_records])
    rule = PATHWAY_RULES[pathway]
    records = [
        ISOLATE[pathway](
            dataclasses.replace(
                r, labels=tuple(left if rule(r, n, word) else ahead for n in r.query_frame_counts)
            ),
            probe_records[0].instruction,
        )
        for r in probe_records
    ]
    tokenizer = build_tokenizer(navila_corpus(sorted({r.instruction for r in records})))
    processor = build_processor(tokenizer, PROBE_SIZE)
    model = build_model(build_config(PROBE_SIZE, tokenizer), 0)
    data = build_training_set(records, processor)
    labels = [label for r in records for label in r.labels]
    majority = max(labels.count(left), labels.count(ahead)) / len(labels)
    steps = PROBE_STEPS[pathway]
    cfg = TrainConfig(
        out="unused", size=PROBE_SIZE, batch_size=PROBE_BATCH, lr=PROBE_LR, warmup_steps=20,
        eval_every=steps, device="cpu",
    )  # fmt: skip
    fit(model, data, data, cfg, steps=steps, generator=torch.Generator().manual_seed(0), curve=[])
    accuracy = teacher_forced(model, data, "cpu", 256, len(data))["answer_accuracy"]
    assert accuracy > majority + 0.1, (accuracy, majority)
    if pathway == "current frame":  # answers that hang on the frames: taking them away must cost accuracy
        # (the first frame's rule is constant within an episode, so its instruction can stand in for it)
        ablation = frame_ablation(model, data, "cpu", len(data))
        assert ablation["real"]["answer_accuracy"] == pytest.approx(accuracy)
        assert ablation["shuffled"]["answer_accuracy"] < accuracy - 0.05, ablation
        assert ablation["black"]["answer_accuracy"] < accuracy - 0.05, ablation
