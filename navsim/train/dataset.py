"""Training tensors from roll-out records: every stored frame once (index 0 is the black padding frame),
and per sample the 8 frame indices NaVILA's history rule picks, the prompt and the oracle's answer."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from transformers import LlavaProcessor

from navsim.train.demos import EpisodeRecord
from vla_bridge.history import select_frames
from vla_bridge.reference.processor import user_prompt

IGNORE_INDEX = -100  # positions the loss skips (the prompt and the padding)


def pixel_values(frames: torch.Tensor) -> torch.Tensor:
    """(N, S, S, 3) uint8 frames as the vision tower's input, normalised as SigLIP does: mean = std = 0.5."""
    return frames.permute(0, 3, 1, 2).float() / 127.5 - 1.0


@dataclass
class TrainingSet:
    frames: torch.Tensor  # (F, S, S, 3) uint8; frames[0] is black
    frame_index: torch.Tensor  # (N, 8) long
    input_ids: torch.Tensor  # (N, L) long, right-padded prompt + answer + eos
    labels: torch.Tensor  # (N, L) long, IGNORE_INDEX outside the answer
    lengths: torch.Tensor  # (N,) long

    def __len__(self) -> int:
        return int(self.lengths.shape[0])

    def to(self, device: torch.device | str) -> TrainingSet:
        return TrainingSet(
            *(
                t.to(device)
                for t in (self.frames, self.frame_index, self.input_ids, self.labels, self.lengths)
            )
        )

    def batch(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """Model inputs for these samples."""
        length = int(self.lengths[rows].max())
        input_ids = self.input_ids[rows, :length]
        pixels = pixel_values(self.frames[self.frame_index[rows].reshape(-1)])
        return {
            "input_ids": input_ids,
            "attention_mask": (
                torch.arange(length, device=input_ids.device)[None] < self.lengths[rows, None]
            ).long(),
            "pixel_values": pixels,
            "labels": self.labels[rows, :length],
        }


def _prompt_ids(processor: LlavaProcessor, instruction: str, image_size_px: int) -> list[int]:
    """The exact token ids the processor makes at query time (image placeholders expanded)."""
    black = [np.zeros((image_size_px, image_size_px, 3), np.uint8)] * 8
    encoded = processor(text=[user_prompt(processor, instruction)], images=[black], return_tensors="np")
    return encoded["input_ids"][0].tolist()


def build_training_set(records: Sequence[EpisodeRecord], processor: LlavaProcessor) -> TrainingSet:
    tokenizer = processor.tokenizer
    size = records[0].frames.shape[1]
    answers = {}
    prompts: dict[str, list[int]] = {}
    frame_chunks = [np.zeros((1, size, size, 3), np.uint8)]
    offset = 1
    rows_frames, rows_ids, rows_labels = [], [], []
    for record in records:
        if record.instruction not in prompts:
            prompts[record.instruction] = _prompt_ids(processor, record.instruction, size)
        prompt = prompts[record.instruction]
        ids_of_frames = [np.int64(offset + k) for k in range(len(record.frames))]
        for count, label in zip(record.query_frame_counts, record.labels, strict=True):
            # the history rule on frame indices; its black padding (zeros_like) is index 0
            rows_frames.append([int(i) for i in select_frames(ids_of_frames[:count])])
            if label not in answers:
                answers[label] = tokenizer(" " + label, add_special_tokens=False)["input_ids"] + [
                    tokenizer.eos_token_id
                ]
            rows_ids.append(prompt + answers[label])
            rows_labels.append([IGNORE_INDEX] * len(prompt) + answers[label])
        frame_chunks.append(record.frames)
        offset += len(record.frames)
    width = max(len(r) for r in rows_ids)
    input_ids = np.full((len(rows_ids), width), tokenizer.pad_token_id, np.int64)
    labels = np.full((len(rows_ids), width), IGNORE_INDEX, np.int64)
    for i, (ids, lab) in enumerate(zip(rows_ids, rows_labels, strict=True)):
        input_ids[i, : len(ids)] = ids
        labels[i, : len(lab)] = lab
    return TrainingSet(
        frames=torch.from_numpy(np.concatenate(frame_chunks)),
        frame_index=torch.tensor(rows_frames, dtype=torch.long),
        input_ids=torch.from_numpy(input_ids),
        labels=torch.from_numpy(labels),
        lengths=torch.tensor([len(r) for r in rows_ids], dtype=torch.long),
    )
