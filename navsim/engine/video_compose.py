"""The pictures of an episode video, as pure functions of what a run kept: the robot's camera upscaled,
beside it a top-down map with the path so far, the goal circle and the robot, under it the instruction,
the action being executed and the clock; after the last step, a card with the episode's metrics.
`--compare` puts one such panel per variant side by side, all at the same simulated time.

Video time is simulated time: frame k shows the episode at k / fps seconds; the camera shows the latest
frame the run kept at or before that time (the run keeps one every 0.5 s)."""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from navsim.engine.trace import ActionRecord

VIDEO_FPS = 10
#: seconds the metrics card is held after the episode's last step
END_CARD_S = 3.0
#: the smallest camera panel a video shows (px): 128 px frames upscaled, so that a viewer can read them
MIN_CAMERA_PX = 384
REFRESH_NOTE = "re-rendered from the trajectory (the run kept no frames)"
#: result.metrics keys shown on the end card, in order
END_CARD_METRICS = ("success", "spl", "ndtw", "distance_to_goal_m", "path_length_m", "collisions", "fell")
_MAP_MARGIN_M = 0.5
_EPS_S = 1e-6
_BACKGROUND = (24, 24, 28)
_TEXT = (235, 235, 235)
_MUTED = (160, 160, 170)
_WARN = (255, 170, 60)
_FREE = (230, 230, 230)
_BLOCKED = (90, 90, 95)
_REFERENCE = (60, 60, 60)
_GOAL = (0, 170, 70)
_PATH = (31, 119, 180)
_ROBOT = (214, 39, 40)


@dataclass(frozen=True)
class Layout:
    """Panel sizes (px): the camera square, the map column beside it, the caption band under both."""

    camera_px: int = 512
    map_px: int = 256
    caption_px: int = 80

    def __post_init__(self):
        if self.camera_px < MIN_CAMERA_PX:
            raise ValueError(f"camera_px must be at least {MIN_CAMERA_PX}, got {self.camera_px}")

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height), both even as yuv420p needs."""
        return _even(self.camera_px + self.map_px), _even(self.camera_px + self.caption_px)

    @property
    def font_px(self) -> int:
        return max(12, self.camera_px // 30)


DEFAULT_LAYOUT = Layout()


@dataclass(frozen=True)
class FloorMap:
    """The navigation grid's walkable cells, `walkable[iy, ix]`; cell (0, 0)'s centre is `origin_xy`."""

    walkable: np.ndarray
    origin_xy: tuple[float, float]
    resolution_m: float

    def extent_m(self) -> tuple[float, float, float, float]:
        h, w = self.walkable.shape
        x0 = self.origin_xy[0] - self.resolution_m / 2
        y0 = self.origin_xy[1] - self.resolution_m / 2
        return x0, x0 + w * self.resolution_m, y0, y0 + h * self.resolution_m


@dataclass(frozen=True)
class Footage:
    """One variant's episode as a video shows it."""

    label: str
    instruction: str
    goal_xy: tuple[float, float]
    goal_radius_m: float
    reference_xy: np.ndarray  # (N, 2)
    trajectory: np.ndarray  # (N, 5): time_s, x, y, z, yaw_rad
    actions: Sequence[ActionRecord]
    frames: Sequence[tuple[float, np.ndarray]]  # (time_s, H x W x 3 uint8), by time
    metrics: dict
    end_reason: str
    sim_time_s: float
    rerendered: bool = False


def _even(n: int) -> int:
    return n + n % 2


def frame_times_s(sim_time_s: float, fps: int = VIDEO_FPS) -> np.ndarray:
    """The simulated time each video frame of the episode shows, from 0 to the last step."""
    return np.arange(math.floor(sim_time_s * fps + _EPS_S) + 1) / fps


def frame_count(sim_time_s: float, fps: int = VIDEO_FPS, end_card_s: float = END_CARD_S) -> int:
    """Frames of an episode's video: its steps' pictures, then the metrics card."""
    return len(frame_times_s(sim_time_s, fps)) + round(end_card_s * fps)


def _font(size_px: int) -> ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size_px)


def _wrap(text: str, font, width_px: int, max_lines: int) -> list[str]:
    """Greedy word wrap to `width_px`; a text that needs more than `max_lines` ends with an ellipsis."""
    lines: list[str] = []
    for word in text.split():
        if lines and font.getlength(f"{lines[-1]} {word}") <= width_px:
            lines[-1] = f"{lines[-1]} {word}"
        else:
            lines.append(word)
    if len(lines) > max_lines:
        lines = lines[:max_lines]
        lines[-1] = lines[-1] + " ..."
    return lines


# ---- the map -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MapCanvas:
    """The map's fixed picture (floor, reference path, goal) and its world-to-pixel transform."""

    image: Image.Image
    scale_px_per_m: float
    low_m: tuple[float, float]
    offset_px: tuple[float, float]

    def to_px(self, xy: np.ndarray) -> list[tuple[float, float]]:
        xy = np.atleast_2d(np.asarray(xy, dtype=float))[:, :2]
        px = (xy - self.low_m) * self.scale_px_per_m + self.offset_px
        size = self.image.size[1]
        return [(float(x), float(size - y)) for x, y in px]


def map_canvas(floor: FloorMap, shots: Sequence[Footage], size_px: int) -> MapCanvas:
    """A square map holding the whole floor, the goal circle and everything the episodes' paths reached."""
    x0, x1, y0, y1 = floor.extent_m()
    points = [np.array([[x0, y0], [x1, y1]])]
    for shot in shots:
        goal = np.asarray(shot.goal_xy) + np.array([[-1.0], [1.0]]) * shot.goal_radius_m  # the circle's box
        points += [shot.reference_xy[:, :2], goal, shot.trajectory[:, 1:3]]
    everything = np.concatenate(points)
    low, high = everything.min(0) - _MAP_MARGIN_M, everything.max(0) + _MAP_MARGIN_M
    scale = size_px / float(np.max(high - low))
    offset = (size_px - (high - low) * scale) / 2
    image = Image.new("RGB", (size_px, size_px), _BLOCKED)
    canvas = MapCanvas(image, scale, (float(low[0]), float(low[1])), (float(offset[0]), float(offset[1])))
    floor_rgb = np.where(np.flipud(floor.walkable)[..., None], _FREE, _BLOCKED).astype(np.uint8)
    (left, top), (right, bottom) = canvas.to_px(np.array([[x0, y1], [x1, y0]]))
    width, height = max(1, round(right - left)), max(1, round(bottom - top))
    image.paste(Image.fromarray(floor_rgb).resize((width, height), Image.NEAREST), (round(left), round(top)))
    draw = ImageDraw.Draw(image)
    first = shots[0]
    draw.line(canvas.to_px(first.reference_xy), fill=_REFERENCE, width=2)
    ((gx, gy),) = canvas.to_px(np.array(first.goal_xy))
    r = first.goal_radius_m * scale
    draw.ellipse((gx - r, gy - r, gx + r, gy + r), outline=_GOAL, width=2)
    draw.ellipse((gx - 3, gy - 3, gx + 3, gy + 3), fill=_GOAL)
    return canvas


def pose_at(trajectory: np.ndarray, time_s: float) -> tuple[np.ndarray, float]:
    """The base's (x, y) and yaw at `time_s`, interpolated between the trajectory's samples."""
    times = trajectory[:, 0]
    xy = np.array([np.interp(time_s, times, trajectory[:, i]) for i in (1, 2)])
    yaw = float(np.interp(time_s, times, np.unwrap(trajectory[:, 4])))
    return xy, yaw


def _map_at(canvas: MapCanvas, shot: Footage, time_s: float) -> Image.Image:
    image = canvas.image.copy()
    draw = ImageDraw.Draw(image)
    xy, yaw = pose_at(shot.trajectory, time_s)
    done = shot.trajectory[shot.trajectory[:, 0] <= time_s + _EPS_S, 1:3]
    path = canvas.to_px(np.concatenate([done, xy[None]]))
    if len(path) >= 2:
        draw.line(path, fill=_PATH, width=3)
    ((rx, ry),) = canvas.to_px(xy)
    size = max(4.0, canvas.image.size[0] / 40)
    draw.ellipse((rx - size, ry - size, rx + size, ry + size), fill=_ROBOT)
    draw.line(
        [(rx, ry), (rx + 2 * size * math.cos(yaw), ry - 2 * size * math.sin(yaw))], fill=_ROBOT, width=3
    )
    return image


# ---- one panel ---------------------------------------------------------------------------------------


def _end_lines(shot: Footage) -> list[str]:
    lines = [f"{shot.label}: ended by {shot.end_reason} at {shot.sim_time_s:.1f} s"]
    for key in END_CARD_METRICS:
        if key in shot.metrics:
            value = shot.metrics[key]
            text = (
                ("yes" if value else "no")
                if isinstance(value, bool)
                else (f"{value:.2f}" if isinstance(value, float) else str(value))
            )
            lines.append(f"{key}: {text}")
    return lines


class Painter:
    """One variant's panels. What does not change within an episode (the instruction, the label, the
    note of a re-render) is drawn once, each camera frame is upscaled once and each action's text wrapped
    once: a frame then costs its map, its clock and a few pastes."""

    def __init__(self, shot: Footage, canvas: MapCanvas, layout: Layout):
        self.shot, self.canvas, self.layout = shot, canvas, layout
        self.font, self.small = _font(layout.font_px), _font(max(10, layout.font_px * 4 // 5))
        self.line_px = layout.font_px + layout.font_px // 3
        self.side_x, self.side_w = layout.camera_px + self.line_px // 2, layout.map_px - self.line_px
        self._base = self._background()
        self._cameras: dict[tuple[int, bool], Image.Image] = {}
        self._action_lines: dict[int, list[str]] = {}

    def _background(self) -> Image.Image:
        layout, shot, line_px = self.layout, self.shot, self.line_px
        image = Image.new("RGB", layout.size_px, _BACKGROUND)
        draw = ImageDraw.Draw(image)
        draw.text((self.side_x, layout.map_px + line_px // 2), shot.label, font=self.font, fill=_TEXT)
        if shot.rerendered:
            for i, line in enumerate(_wrap(REFRESH_NOTE, self.small, self.side_w, 3)):
                draw.text(
                    (self.side_x, layout.camera_px - line_px * (3 - i)), line, font=self.small, fill=_WARN
                )
        width = layout.size_px[0] - 2 * line_px
        for i, line in enumerate(_wrap(shot.instruction, self.font, width, 3)):
            draw.text(
                (line_px, layout.camera_px + line_px // 2 + i * line_px), line, font=self.font, fill=_TEXT
            )
        return image

    def _camera(self, time_s: float, ended: bool) -> Image.Image:
        times = [t for t, _ in self.shot.frames]
        index = max(0, int(np.searchsorted(times, time_s + _EPS_S, side="right")) - 1)
        if (index, ended) not in self._cameras:
            size = (self.layout.camera_px, self.layout.camera_px)
            camera = Image.fromarray(self.shot.frames[index][1]).resize(size, Image.BILINEAR)
            if ended:
                camera = Image.blend(camera, Image.new("RGB", size, (0, 0, 0)), 0.65)
                draw = ImageDraw.Draw(camera)
                for i, line in enumerate(_end_lines(self.shot)):
                    draw.text((self.line_px, self.line_px * (i + 1)), line, font=self.font, fill=_TEXT)
            self._cameras[index, ended] = camera
        return self._cameras[index, ended]

    def _action(self, draw: ImageDraw.ImageDraw, time_s: float, top_px: float) -> None:
        current = [i for i, a in enumerate(self.shot.actions) if a.time_s <= time_s + _EPS_S]
        if not current:
            return
        action = self.shot.actions[current[-1]]
        if current[-1] not in self._action_lines:
            label = action.text if action.parsed else f"invalid: {action.text!r}"
            self._action_lines[current[-1]] = _wrap(label, self.small, self.side_w, 3)
        fill = _TEXT if action.parsed else _WARN
        for i, line in enumerate(self._action_lines[current[-1]]):
            draw.text((self.side_x, top_px + self.line_px * i), line, font=self.small, fill=fill)

    def at(self, time_s: float) -> np.ndarray:
        """The panel at `time_s`; after the episode's last step, its metrics card over its last frame."""
        shot, layout, line_px = self.shot, self.layout, self.line_px
        shown_s = min(time_s, shot.sim_time_s)
        image = self._base.copy()
        image.paste(self._camera(shown_s, time_s > shot.sim_time_s + _EPS_S), (0, 0))
        image.paste(_map_at(self.canvas, shot, shown_s), (layout.camera_px, 0))
        draw = ImageDraw.Draw(image)
        top = layout.map_px + line_px // 2
        clock = f"t = {shown_s:.1f} s of {shot.sim_time_s:.1f} s"
        draw.text((self.side_x, top + line_px), clock, font=self.small, fill=_MUTED)
        self._action(draw, time_s, top + line_px * 2.5)
        return np.asarray(image)


def video_frames(
    shots: Sequence[Footage], floor: FloorMap, layout: Layout = DEFAULT_LAYOUT, fps: int = VIDEO_FPS
) -> Iterator[np.ndarray]:
    """The frames of one episode's video: one panel per footage, side by side, at the same simulated time,
    until the longest has ended, then the metrics cards for END_CARD_S."""
    canvas = map_canvas(floor, shots, layout.map_px)
    painters = [Painter(shot, canvas, layout) for shot in shots]
    longest = max(shot.sim_time_s for shot in shots)
    times = frame_times_s(longest, fps)
    card = [longest + (k + 1) / fps for k in range(round(END_CARD_S * fps))]
    for time_s in [*times, *card]:
        yield np.concatenate([p.at(time_s) for p in painters], axis=1)
