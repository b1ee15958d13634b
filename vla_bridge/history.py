"""NaVILA's frame-history rule: which stored frames the model sees at each query.

NaVILA (Habitat evaluator ``sample_and_pad_images``, NaVILA-Bench ``sample_images_and_send_to_vlm``) pads
the stored frames (the current one included, as the last) at the front with black frames up to 8, picks 7
by ``numpy.linspace(0, n - 1, 7, endpoint=False)`` (floored to ints) over all n of them, and appends the
current frame. The linspace never reaches index n - 1, so the current frame is not repeated among the 7.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

NUM_FRAMES = 8  # what NaVILA's released model takes: 7 history frames + the current one
NUM_HISTORY_FRAMES = NUM_FRAMES - 1
FRAME_PERIOD_S = 0.5  # a frame is stored every 0.5 s of simulated time (NaVILA's legged benchmark)


def select_frames(frames: Sequence[np.ndarray], num_frames: int = NUM_FRAMES) -> tuple[np.ndarray, ...]:
    """The ``num_frames`` frames to show the model; ``frames`` are all stored frames, last = current.

    Black padding takes the current frame's shape (NaVILA-Bench does the same; the Habitat evaluator uses
    512 x 512, which a processor resizes anyway)."""
    if not frames:
        raise ValueError("select_frames needs at least the current frame")
    if num_frames < 2:
        raise ValueError(f"num_frames must be >= 2 (history + current), got {num_frames}")
    current = frames[-1]
    black = np.zeros_like(current)
    padded = [black] * max(0, num_frames - len(frames)) + list(frames)
    indices = np.linspace(0, len(padded) - 1, num_frames - 1, endpoint=False, dtype=int)
    return tuple(padded[i] for i in indices) + (current,)
