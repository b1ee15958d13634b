"""The reference navigation VLA trained in this project: a small LLaVA (SigLIP tower, projector, Llama
decoder) that speaks NaVILA's protocol, sized to run on a 2-core CPU and to break under 2:4 pruning."""

from __future__ import annotations

from pathlib import Path

from locomotion.gl import configure_gl

# training renders frames with MuJoCo, which picks its OpenGL backend when first imported
configure_gl()

CHECKPOINT_DIR = Path(__file__).resolve().parent / "checkpoint"


def checkpoint_path() -> Path:
    """The folder of the shipped checkpoint (weights, config, tokenizer, processor, model card)."""
    return CHECKPOINT_DIR
