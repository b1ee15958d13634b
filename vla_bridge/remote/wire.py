"""What both protocols put on the wire: frames as base64 JPEG or PNG (decoded with limits, so that a bad
request cannot hurt a server), the answer text, and the 4xx-style request error."""

from __future__ import annotations

import base64
import binascii
import io
import struct
import zlib
from collections.abc import Sequence

import numpy as np
from PIL import Image

from vla_bridge.actions import NavAction
from vla_bridge.remote.validate import RequestError, parse_json

__all__ = ["RequestError"]  # defined with the other request checks, used through here by both servers

IMAGE_FORMATS = ("jpeg", "png")
PIL_FORMATS = ("JPEG", "PNG")
#: what PIL's JPEG and PNG readers may raise on bytes they cannot decode (a broken PNG chunk is a
#: SyntaxError); the messages are not passed on, as some name PIL's internal objects
DECODE_ERRORS = (
    OSError,
    ValueError,
    SyntaxError,
    EOFError,
    struct.error,
    zlib.error,
    Image.DecompressionBombError,
)
JPEG_QUALITY = 90
#: larger than any camera frame a navigator is shown; bigger ones are refused before being decoded
MAX_FRAME_SIDE_PX = 2048


class FrameError(ValueError):
    """A frame that cannot be used; the message names the frame."""


class FrameTooLarge(FrameError):
    """A frame larger than the server accepts (HTTP 413 rather than 422)."""


def answer_text(action: NavAction) -> str:
    """The text a server sends for an action: the model's own words when it wrote any."""
    return action.raw_text or action.to_text()


def encode_frame(frame: np.ndarray, image_format: str = "jpeg") -> str:
    """uint8 H x W x 3 -> base64 text of a JPEG (NaVILA-Bench's choice, small) or PNG (lossless)."""
    if image_format not in IMAGE_FORMATS:
        raise ValueError(f"image_format {image_format!r} is not one of {IMAGE_FORMATS}")
    buffer = io.BytesIO()
    image = Image.fromarray(np.ascontiguousarray(frame, dtype=np.uint8))
    if image_format == "jpeg":
        image.save(buffer, format="JPEG", quality=JPEG_QUALITY)
    else:
        image.save(buffer, format="PNG")
    return base64.b64encode(buffer.getvalue()).decode("ascii")


def encode_frames(frames: Sequence[np.ndarray], image_format: str = "jpeg") -> list[str]:
    return [encode_frame(f, image_format) for f in frames]


def decode_frame(text: object, index: int, max_side_px: int = MAX_FRAME_SIDE_PX) -> np.ndarray:
    """base64 JPEG/PNG -> uint8 H x W x 3; the size is checked from the header, before decoding pixels.
    Only PIL's JPEG and PNG readers are tried, so that no other format's parser sees a client's bytes."""
    if not isinstance(text, str):
        raise FrameError(f"frames[{index}]: expected a base64 string, got {type(text).__name__}")
    try:
        data = base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise FrameError(f"frames[{index}]: not valid base64 ({exc})") from None
    not_an_image = FrameError(f"frames[{index}]: not a JPEG or PNG image")
    try:
        image = Image.open(io.BytesIO(data), formats=PIL_FORMATS)
    except DECODE_ERRORS:
        raise not_an_image from None
    width, height = image.size
    if max(width, height) > max_side_px:
        raise FrameTooLarge(f"frames[{index}]: {width} x {height} px exceeds the {max_side_px} px limit")
    try:
        return np.asarray(image.convert("RGB"), dtype=np.uint8)
    except DECODE_ERRORS:
        raise not_an_image from None


def decode_frames(
    texts: object, expected: int, max_side_px: int = MAX_FRAME_SIDE_PX
) -> tuple[np.ndarray, ...]:
    if not isinstance(texts, list):
        raise FrameError(f"frames: expected a list of {expected} base64 images, got {type(texts).__name__}")
    if len(texts) != expected:
        raise FrameError(f"frames: expected {expected} frames (7 history + current), got {len(texts)}")
    return tuple(decode_frame(t, i, max_side_px) for i, t in enumerate(texts))


def request_frames(texts: object, expected: int, max_side_px: int) -> tuple[np.ndarray, ...]:
    """decode_frames for a server: a RequestError with 413 for oversized frames, 422 for the rest."""
    try:
        return decode_frames(texts, expected, max_side_px)
    except FrameTooLarge as exc:
        raise RequestError(413, str(exc)) from None
    except FrameError as exc:
        raise RequestError(422, str(exc)) from None


def request_json(body: bytes) -> dict:
    payload = parse_json(body)
    if not isinstance(payload, dict):
        raise RequestError(422, f"body must be a JSON object, got {type(payload).__name__}")
    return payload


def request_instruction(payload: dict, field: str, max_chars: int) -> str:
    instruction = payload.get(field)
    if not isinstance(instruction, str) or not instruction.strip():
        raise RequestError(422, f"{field}: missing or not a non-empty string")
    if len(instruction) > max_chars:
        limit = f"the {max_chars} character limit"
        raise RequestError(413, f"{field}: {len(instruction)} characters exceed {limit}")
    return instruction
