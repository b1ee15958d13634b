"""Episode videos of a run (`RUN/videos`, named by `navsim.run.results.video_path`; the variants side by side
in `videos/comparisons`): from the frames the episode kept in memory (`eval --video`), else those of its
recording (`--rerun save`), else re-rendered by placing the robot along its stored trajectory (`--rerun
off`), which the video then says. The pictures are `navsim.engine.video_compose`'s, the file
`navsim.engine.video_encode`'s."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from locomotion.config import HEAD_CAM_HFOV_DEG
from navsim.engine.episode_video import Frames, footage, write_video
from navsim.engine.trace import EpisodeResult
from navsim.engine.video_compose import (
    DEFAULT_LAYOUT,
    Layout,
    pose_at,
)
from navsim.engine.video_encode import Encoded
from navsim.run.results import VIDEOS_DIR, comparison_video_path, load_run, video_path
from navsim.run.sources import DatasetSpec, load_episodes, load_scene
from scenes.episode import Episode
from scenes.errors import InputError


@dataclass(frozen=True)
class Written:
    """A video written and what writing it cost (seconds, this process)."""

    encoded: Encoded
    episode_id: str
    variants: tuple[str, ...]
    rerendered: bool
    write_s: float


@dataclass(frozen=True)
class RunCamera:
    """How the run's head camera saw, from its run.json: to re-render frames it did not keep."""

    frame_size_px: int
    hfov_deg: float
    frame_interval_s: float
    settle_s: float

    @classmethod
    def of(cls, config: Mapping) -> RunCamera:
        loop = config.get("loop", {})
        return cls(
            int(config["frame_size_px"]),
            float(config.get("hfov_deg", HEAD_CAM_HFOV_DEG)),
            float(loop.get("frame_interval_s", 0.5)),
            float(loop.get("settle_s", 1.0)),
        )


def rerender(
    scene, episode: Episode, result: EpisodeResult, camera: RunCamera
) -> list[tuple[float, np.ndarray]]:
    """Head-camera frames at the run's frame times, the standing robot placed at the trajectory's pose."""
    from navsim.engine.world import World

    trajectory = np.asarray(result.trajectory, dtype=float).reshape(-1, 5)
    end_s = float(result.metrics.get("sim_time_s", trajectory[-1, 0]))
    times = np.arange(0.0, end_s + 1e-9, camera.frame_interval_s)
    world = World(
        scene, episode, settle_s=camera.settle_s, frame_size_px=camera.frame_size_px, hfov_deg=camera.hfov_deg
    )
    try:
        frames = []
        for time_s in times:
            xy, yaw = pose_at(trajectory, float(time_s))
            world.place_base(xy, yaw)
            frames.append((float(time_s), world.render()))
        return frames
    finally:
        world.close()


def _kept_frames(run: Path, variant: str, episode_id: str) -> Frames | None:
    from navsim.run.results import RECORDINGS_DIR, recording_path

    path = recording_path(run / RECORDINGS_DIR, variant, episode_id)
    if not path.exists():
        return None
    from navsim.engine.recorder import read_frames  # rerun: only for runs that saved recordings

    frames = [(time_s, frame) for _, time_s, frame in read_frames(path)]
    return frames or None


def _finished_ids(results: Mapping[str, Mapping[str, EpisodeResult]]) -> list[str]:
    ids = {e for by_episode in results.values() for e in by_episode}
    return sorted(ids, key=lambda e: (len(e), e))


def _chosen_ids(run: Path, results, episode_ids: Sequence[str]) -> list[str]:
    finished = _finished_ids(results)
    if not finished:
        raise InputError(f"{run}: no finished episodes to make videos of")
    missing = [e for e in episode_ids if e not in finished]
    if missing:
        shown = ", ".join(finished[:5]) + (f", ... ({len(finished)} in all)" if len(finished) > 5 else "")
        raise InputError(
            f"{run}: episode {', '.join(missing)} has no finished results; episodes that have: {shown}"
        )
    return list(dict.fromkeys(episode_ids)) or finished


def write_run_videos(
    run: str | Path,
    episode_ids: Sequence[str] = (),
    *,
    compare: bool = False,
    variants: Sequence[str] = (),
    layout: Layout = DEFAULT_LAYOUT,
) -> list[Written]:
    """Videos of a run's finished episodes (all, or `episode_ids`; of all its variants, or `variants`):
    one per variant and episode, or with `compare` one per episode with its variants side by side."""
    from navsim.run.results import results_of

    run = Path(run)
    body, records = load_run(run, required=("variants", "dataset", "frame_size_px"))
    config = body["config"]
    results = results_of(records)
    unknown = [v for v in variants if v not in config["variants"]]
    if unknown:
        raise InputError(
            f"{run}: no variant {', '.join(unknown)}; the run's: {', '.join(config['variants'])}"
        )
    chosen_variants = [v for v in (variants or config["variants"]) if v in results]
    dataset = DatasetSpec(**config["dataset"])
    ids = _chosen_ids(run, {v: results[v] for v in chosen_variants}, episode_ids)
    by_id = {e.episode_id: e for e in load_episodes(dataset)}
    camera = RunCamera.of(config)
    written = []
    for episode_id in ids:
        episode = by_id.get(episode_id)
        if episode is None:
            raise InputError(f"{run}: no episode {episode_id} in {dataset}")
        scene = load_scene(dataset, episode.scene_id)
        shown = {v: results[v][episode_id] for v in chosen_variants if episode_id in results[v]}
        if compare:
            written.append(
                _write(
                    comparison_video_path(run / VIDEOS_DIR, episode_id),
                    run,
                    scene,
                    episode,
                    shown,
                    camera,
                    layout,
                )
            )
        else:
            for variant, result in shown.items():
                path = video_path(run / VIDEOS_DIR, variant, episode_id)
                written.append(_write(path, run, scene, episode, {variant: result}, camera, layout))
    return written


def _write(
    path: Path, run: Path, scene, episode: Episode, shown, camera: RunCamera, layout: Layout
) -> Written:
    started = time.perf_counter()
    shots = []
    for variant, result in shown.items():
        frames = _kept_frames(run, variant, episode.episode_id)
        shots.append(
            footage(
                variant, episode, result, frames or rerender(scene, episode, result, camera), frames is None
            )
        )
    encoded = write_video(path, shots, scene.grid, layout)
    return Written(
        encoded,
        episode.episode_id,
        tuple(shown),
        any(s.rerendered for s in shots),
        time.perf_counter() - started,
    )
