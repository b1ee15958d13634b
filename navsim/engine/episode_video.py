"""One episode's MP4 from what its run kept (the frames of its trace, or others handed in): the pictures
are `navsim.engine.video_compose`'s, the file `navsim.engine.video_encode`'s. A run writes it as each
episode ends (`eval --video`); `navsim.report.video` makes a finished run's videos with it."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from navsim.engine.trace import EpisodeResult
from navsim.engine.video_compose import DEFAULT_LAYOUT, VIDEO_FPS, FloorMap, Footage, Layout, video_frames
from navsim.engine.video_encode import Encoded, encode_mp4
from scenes.episode import Episode

Frames = Sequence[tuple[float, np.ndarray]]


def floor_map(grid) -> FloorMap:
    return FloorMap(np.asarray(grid.walkable), tuple(map(float, grid.origin_xy)), float(grid.resolution_m))


def footage(label: str, episode: Episode, result: EpisodeResult, frames: Frames, rerendered: bool) -> Footage:
    """What a video shows of one variant's episode."""
    return Footage(
        label=label,
        instruction=episode.instruction,
        goal_xy=tuple(map(float, np.asarray(episode.goal.position)[:2])),
        goal_radius_m=float(episode.goal.radius_m),
        reference_xy=np.asarray(episode.reference_path, dtype=float)[:, :2],
        trajectory=np.asarray(result.trajectory, dtype=float).reshape(-1, 5),
        actions=result.actions,
        frames=frames,
        metrics=result.metrics,
        end_reason=result.end_reason,
        sim_time_s=float(result.metrics.get("sim_time_s", result.trajectory[-1][0])),
        rerendered=rerendered,
    )


def write_video(path: Path, shots: Sequence[Footage], grid, layout: Layout = DEFAULT_LAYOUT) -> Encoded:
    return encode_mp4(video_frames(shots, floor_map(grid), layout), path, VIDEO_FPS)


def write_from_trace(
    path: Path, label: str, episode: Episode, result: EpisodeResult, grid, layout: Layout = DEFAULT_LAYOUT
) -> Encoded:
    """An episode that has just run, from the frames its trace kept (`eval --video`)."""
    if result.trace is None or not result.trace.frames:
        raise ValueError(f"episode {episode.episode_id}: its trace kept no frames for a video")
    frames = [(time_s, frame) for _, time_s, frame in result.trace.frames]
    return write_video(path, [footage(label, episode, result, frames, False)], grid, layout)


# ---- a finished run's videos ---------------------------------------------------------------------------
