"""Plumbing probes of the training stack: relabel oracle demonstrations by a plain function of one input
(turn left if it holds, else forward); a tiny model fitted on them must beat the majority answer, which it
cannot unless that input reaches the decoder (frame order and the history rule included). Each probe
blanks every other input, so the answer cannot be learnt from a stand-in (an episode recognised by its
instruction, a neighbouring frame): the history frames for the current frame, one instruction and black
frames after the first for the first frame, black frames for the instruction."""

import dataclasses
from collections.abc import Callable

import numpy as np
import pytest
import torch

from navsim.train.collect import collect
from navsim.train.config import TrainConfig
from navsim.train.dataset import TrainingSet, build_training_set
from navsim.train.demos import EpisodeRecord
from navsim.train.evaluate import frame_ablation
from navsim.train.fitting import fit, teacher_forced
from navsim.train.training import scene_jobs, train_episodes
from vla_bridge.actions import forward, turn
from vla_bridge.llava_builder import (
    TINY_SIZE,
    build_config,
    build_model,
    build_processor,
    build_tokenizer,
    navila_corpus,
)

#: TINY_SIZE with 16-px patches: 4 image tokens a frame instead of 16 (186 tokens a sample, not 282)
PROBE_SIZE = dataclasses.replace(TINY_SIZE, patch_size_px=16)
PROBE_BATCH, PROBE_LR = 24, 2e-3
#: steps of each probe's fit. At 100, answer accuracy with seeds 0 to 3 and one PyTorch thread (as a CI
#: worker has): current frame 0.93 to 0.95 (majority answer 0.50), first frame 1.0 (0.53), instruction
#: 1.0 (0.57); with two threads, seeds 0 and 1, the same within 0.02. At 60 each probe gives the majority
#: answer for one seed at least
PROBE_STEPS = 100


def _commonest_split_word(instructions: list[str]) -> str:
    """The word whose share of instructions is closest to one half (so neither answer dominates)."""
    words = sorted({w for text in instructions for w in text.lower().split()})
    return min(
        words, key=lambda w: abs(sum(w in t.lower().split() for t in instructions) / len(instructions) - 0.5)
    )


def _black_after(record: EpisodeRecord, first: int) -> EpisodeRecord:
    frames = record.frames.copy()
    frames[first:] = 0
    return dataclasses.replace(record, frames=frames)


def _black_history(data: TrainingSet) -> TrainingSet:
    """Every sample's frames but the current (last) one point to the black padding frame (index 0)."""
    frame_index = data.frame_index.clone()
    frame_index[:, :-1] = 0
    return dataclasses.replace(data, frame_index=frame_index)


@dataclasses.dataclass(frozen=True)
class Probe:
    """One input pathway: the value a query's label is cut from, and what of the rest is blanked."""

    feature: Callable[[EpisodeRecord, int, str], float]  # (record, frames stored at the query, split word)
    isolate_record: Callable[[EpisodeRecord, str], EpisodeRecord]  # (record, the one instruction)
    isolate_samples: Callable[[TrainingSet], TrainingSet] = lambda data: data
    sees_frames: bool = True  # the answer hangs on the frames, so taking them away must cost accuracy


PROBES = {
    "current frame": Probe(
        feature=lambda record, count, word: float(record.frames[count - 1].mean()),
        isolate_record=lambda record, instruction: dataclasses.replace(record, instruction=instruction),
        isolate_samples=_black_history,
    ),
    "first frame of the history": Probe(
        feature=lambda record, count, word: float(record.frames[0].mean()),
        isolate_record=lambda record, instruction: dataclasses.replace(
            _black_after(record, 1), instruction=instruction
        ),
    ),
    "instruction": Probe(
        feature=lambda record, count, word: float(word in record.instruction.lower().split()),
        isolate_record=lambda record, instruction: _black_after(record, 0),
        sees_frames=False,
    ),
}


def _cut(values: list[float]) -> float:
    """The median of the distinct values (0.5 for a yes/no): half of them on each side, so neither answer
    dominates; the majority answer each probe must beat is measured on the labels it gives."""
    return float(np.median(np.unique(values)))


@pytest.fixture(scope="module")
def probe_records():
    """Oracle demonstrations on 4 train scenes at the tiny size, rendered once for the pathway probes."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MUJOCO_GL", "egl")
        return collect(scene_jobs(train_episodes(range(4), 0, 1), PROBE_SIZE.image_size_px, True, 0), None, 0)


@pytest.mark.slow
@pytest.mark.parametrize("pathway", PROBES)
def test_the_model_learns_from_each_input_pathway(pathway, probe_records):
    probe = PROBES[pathway]
    left, ahead = turn(15, left=True).to_text(), forward(75).to_text()
    word = _commonest_split_word([r.instruction for r in probe_records])
    cut = _cut([probe.feature(r, n, word) for r in probe_records for n in r.query_frame_counts])
    relabelled = [
        dataclasses.replace(
            r, labels=tuple(left if probe.feature(r, n, word) > cut else ahead for n in r.query_frame_counts)
        )
        for r in probe_records
    ]
    records = [probe.isolate_record(r, probe_records[0].instruction) for r in relabelled]
    tokenizer = build_tokenizer(navila_corpus(sorted({r.instruction for r in records})))
    processor = build_processor(tokenizer, PROBE_SIZE)
    model = build_model(build_config(PROBE_SIZE, tokenizer), 0)
    data = probe.isolate_samples(build_training_set(records, processor))
    labels = [label for r in records for label in r.labels]
    majority = max(labels.count(left), labels.count(ahead)) / len(labels)
    cfg = TrainConfig(
        out="unused", size=PROBE_SIZE, batch_size=PROBE_BATCH, lr=PROBE_LR, warmup_steps=20,
        eval_every=PROBE_STEPS, device="cpu",
    )  # fmt: skip
    fit(model, data, data, cfg, steps=PROBE_STEPS, generator=torch.Generator().manual_seed(0), curve=[])
    accuracy = teacher_forced(model, data, "cpu", 256, len(data))["answer_accuracy"]
    assert accuracy > majority + 0.1, (accuracy, majority)
    if probe.sees_frames:
        ablation = frame_ablation(model, data, "cpu", len(data))
        assert ablation["real"]["answer_accuracy"] == pytest.approx(accuracy)
        assert ablation["shuffled"]["answer_accuracy"] < accuracy - 0.05, ablation
        assert ablation["black"]["answer_accuracy"] < accuracy - 0.05, ablation
