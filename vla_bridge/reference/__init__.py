"""The reference navigation VLA trained in this project: a small LLaVA (SigLIP tower, projector, Llama
decoder) that speaks NaVILA's protocol, sized to run on a 2-core CPU and to break under 2:4 pruning.

What ships, in LeRobot's shape: `configuration` (its size, the card's name), `processor` (the query
text), `modeling` (loading and batched greedy queries) and `checkpoint/`. Its training pipeline is
simulation work and lives in `navsim.train`."""

from __future__ import annotations

from pathlib import Path

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoint"
#: the square head-camera frames it was trained on (navsim.train renders them; its processor resizes them
#: to its vision tower's size): the frame size it states as its preference
TRAINING_FRAME_SIZE_PX = 128


def checkpoint_path() -> Path:
    """The folder of the shipped checkpoint (weights, config, tokenizer, processor, model card)."""
    return CHECKPOINT_DIR
