"""One (variant, episode) as a worker runs it: `EpisodeTask`, self-contained so that it travels to a
process or a Ray node, and `evaluate_task`, which turns it into its `episodes.jsonl` record (any exception
an error record). Every backend runs this same function."""

from __future__ import annotations

import gc
import random
import sys
import time
import traceback
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np

from locomotion.config import HEAD_CAM_HFOV_DEG
from navsim.engine.embodiment import KINEMATIC
from navsim.engine.episode import LoopConfig
from navsim.engine.rerun_mode import RerunMode
from navsim.run import navigator_server as served
from navsim.run.results import (
    INFRASTRUCTURE,
    STATUS_ERROR,
    STATUS_OK,
)
from navsim.run.sources import DatasetSpec, load_episodes
from navsim.run.variants import load_navigator

#: the traceback kept with an error record: its last lines, enough to find the failing call
_TRACEBACK_LINES = 12



@dataclass(frozen=True)
class EpisodeTask:
    """One (variant, episode) for a worker; self-contained so it can travel to a process or a Ray node."""

    key: str
    variant: str
    episode_index: int
    navigator: str
    dataset: DatasetSpec
    loop: LoopConfig
    frame_size_px: int
    seed: int
    rerun: str
    recording_path: str | None
    recording_id: str
    weights_path: str | None = None  # a compressed variant's cached weights (None: dense)
    hfov_deg: float = HEAD_CAM_HFOV_DEG
    navigator_url: str | None = None  # the run's navigator server for this variant, if it has one
    video_path: str | None = None  # where this episode's MP4 goes (eval --video)
    keep_states: bool = False  # dense's episodes of a run with the fidelity stage: its replay needs them



def episode_seed(seed: int, variant: str, episode_id: str) -> int:
    """A per-episode seed that does not depend on the order or the worker the episode runs in."""
    return zlib.crc32(f"{seed}/{variant}/{episode_id}".encode()) & 0x7FFFFFFF



_worker_cache: dict = {}


def _seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.manual_seed(seed)


def _cached(key, build):
    if key not in _worker_cache:
        _worker_cache[key] = build()
    return _worker_cache[key]


def _navigator(task: EpisodeTask):
    """The worker holds one navigator at a time: another variant's model left resident would count in this
    episode's measured peak memory (tasks come variant by variant, so each worker loads each variant once)."""
    if task.navigator_url is not None:  # the variant's server: a client, kept beside other servers' clients
        key = ("client", task.navigator_url)
        return _cached(key, lambda: served.served_navigator(task.navigator_url))
    key = ("navigator", task.navigator, task.weights_path)
    stale = [k for k in _worker_cache if k[0] == "navigator" and k != key]
    for k in stale:
        del _worker_cache[k]
    if stale:
        gc.collect()
    return _cached(key, lambda: load_navigator(task.navigator, task.weights_path))


def world_class(embodiment: str) -> type:
    """The world that carries out commands as the run's embodiment does (imported here: MuJoCo)."""
    if embodiment == KINEMATIC:
        from navsim.engine.kinematic_world import KinematicWorld

        return KinematicWorld
    from navsim.engine.world import World

    return World


def _writers(mode: RerunMode, task: EpisodeTask) -> tuple[ModuleType | None, Callable | None]:
    """The recorder module and the video writer the task needs (None where it needs neither), imported
    before its episode starts: every episode of a worker then has them resident in its peak memory
    alike, where imported after its first episode, rerun (about 75 MB) would count in every episode's
    peak but the first's. Only runs that record import rerun."""
    recorder = write_video = None
    if mode.kind != "off":
        from navsim.engine import recorder
    if task.video_path is not None:
        from navsim.engine.episode_video import write_from_trace as write_video
    return recorder, write_video


def evaluate_task(task: EpisodeTask) -> dict:
    """Run one episode and return its record for `episodes.jsonl`; any exception becomes an error record."""
    from navsim.engine.episode import run_episode, with_timings
    from navsim.run.sources import load_scene

    base = {"key": task.key, "variant": task.variant, "seed": task.seed}
    episode = None
    try:
        episode = load_episodes(task.dataset)[task.episode_index]
        base.update(episode_id=episode.episode_id, scene_id=episode.scene_id)
        if episode.language is not None:  # RxR's: reports break results down by it
            base.update(language=episode.language, instruction_id=episode.instruction_id)
        scene = load_scene(task.dataset, episode.scene_id)
        navigator = _navigator(task)
        mode = RerunMode.parse(task.rerun)
        recorder, write_video = _writers(mode, task)
        _seed_everything(task.seed)
        t0 = time.perf_counter()
        world = world_class(task.loop.embodiment)(
            scene,
            episode,
            settle_s=task.loop.settle_s,
            frame_size_px=task.frame_size_px,
            hfov_deg=task.hfov_deg,
        )
        try:
            geodesic = scene.grid.geodesic_field(np.asarray(episode.goal.position)[:2])
            world_s = time.perf_counter() - t0  # assembly, settling and the goal's geodesic field
            keep_trace = recorder is not None or write_video is not None
            result = with_timings(
                run_episode(
                    world,
                    navigator,
                    episode,
                    geodesic,
                    task.loop,
                    keep_trace=keep_trace,
                    keep_states=task.keep_states,
                ),
                world_s=world_s,
            )
        finally:
            world.close()
        if recorder is not None:
            t0 = time.perf_counter()
            path = Path(task.recording_path) if task.recording_path else None
            recorder.record_episode(
                mode, task.recording_id, path, episode, result, scene.glb_path, task.variant
            )
            result = with_timings(result, recording_s=time.perf_counter() - t0)
        if write_video is not None:
            t0 = time.perf_counter()
            write_video(Path(task.video_path), task.variant, episode, result, scene.grid)
            result = with_timings(result, video_s=time.perf_counter() - t0)
        return {**base, "status": STATUS_OK, "result": result.to_json()}
    except Exception as exc:  # noqa: BLE001 - recorded as this episode's error; the batch goes on
        if episode is None:
            base.setdefault("episode_id", f"#{task.episode_index}")
        return error_record(base, exc)


def error_record(base: dict, exc: Exception) -> dict:
    """The record of a task that raised: its type, message and the traceback's last lines, flagged when
    the failure was the machine's (is_infrastructure)."""
    tb = traceback.format_exception(exc)
    error = {"type": type(exc).__name__, "message": str(exc), "traceback": "".join(tb[-_TRACEBACK_LINES:])}
    if is_infrastructure(exc):
        error[INFRASTRUCTURE] = True
    return {**base, "status": STATUS_ERROR, "error": error}


def is_infrastructure(exc: BaseException) -> bool:
    """A failure of what the episode runs on, not of the navigator under test: no OpenGL to render with,
    a navigator server that cannot be reached. Its record is not a result: a resume runs it again."""
    from vla_bridge.errors import NavigatorUnreachable

    gl_failed = type(exc).__name__ == "FatalError" and "OpenGL" in str(exc)  # mujoco.FatalError
    return gl_failed or isinstance(exc, NavigatorUnreachable)



def fidelity_task(task) -> dict:
    """A worker's fidelity-stage task: a floor episode, or an episode's replay (any exception its error)."""
    if isinstance(task, EpisodeTask):
        return evaluate_task(task)
    from navsim.run.replay import replay_task

    try:
        return replay_task(task)
    except Exception as exc:  # noqa: BLE001 - recorded as this replay's error; the stage goes on
        dense_id = task.dense_result.get("episode_id", f"#{task.episode_index}")
        return error_record({"key": task.key, "variant": "", "episode_id": dense_id}, exc)
