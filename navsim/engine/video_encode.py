"""MP4 files that browsers play: H.264 (libx264, inside PyAV's wheel, so no system ffmpeg), yuv420p, the
index at the front (faststart) so that playback starts before the download ends. A video is written to a
temporary name and renamed, so that a reader (the service) never sees half a file."""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

CODEC = "libx264"
PIXEL_FORMAT = "yuv420p"
#: x264's constant rate factor: mostly still indoor frames stay sharp and small at this quality
CRF = 26
PRESET = "veryfast"


@dataclass(frozen=True)
class Encoded:
    path: Path
    frames: int
    size_bytes: int


def encode_mp4(frames: Iterable[np.ndarray], path: Path, fps: int) -> Encoded:
    """Write `frames` (uint8 H x W x 3, all one even size) as an MP4 at `fps` frames per second."""
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial")
    count = 0
    try:
        with av.open(str(partial), mode="w", format="mp4", options={"movflags": "+faststart"}) as container:
            stream = container.add_stream(CODEC, rate=Fraction(fps))
            stream.pix_fmt = PIXEL_FORMAT
            stream.options = {"crf": str(CRF), "preset": PRESET}
            for frame in frames:
                if count == 0:
                    stream.height, stream.width = _even_size(frame)
                picture = av.VideoFrame.from_ndarray(np.ascontiguousarray(frame), format="rgb24")
                container.mux(stream.encode(picture))
                count += 1
            if count == 0:
                raise ValueError(f"{path}: no frames to write")
            container.mux(stream.encode(None))
        os.replace(partial, path)
    finally:
        partial.unlink(missing_ok=True)
    return Encoded(path, count, path.stat().st_size)


def _even_size(frame: np.ndarray) -> tuple[int, int]:
    height, width = frame.shape[:2]
    if height % 2 or width % 2:
        raise ValueError(f"yuv420p needs even frame sizes, got {width} x {height}")
    return height, width
