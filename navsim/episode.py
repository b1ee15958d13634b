"""The legged benchmark's episode loop (NaVILA, arXiv:2412.04453): ask the navigator, turn its action into a
velocity command, run the learned controller at 50 Hz for int(duration / dt) control steps, store a frame
every 0.5 s of simulated time, ask again; end on stop, a fall, 2,500 control steps or 1,000 control steps
without moving. Navigator exceptions propagate: the runner records them as the episode's error.
"""

from __future__ import annotations

import contextlib
import math
import resource
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from navsim import metrics
from navsim.trace import (
    END_FALL,
    END_MAX_STEPS,
    END_STOP,
    END_STUCK,
    ActionRecord,
    CollisionEvent,
    EpisodeResult,
    EpisodeTrace,
)
from navsim.world import World
from scenes.episode import Episode
from vla_bridge.actions import ActionKind, NavAction
from vla_bridge.history import FRAME_PERIOD_S
from vla_bridge.navigator import Navigator
from vla_bridge.observation import GeodesicOracle, Observation, PrivilegedState

#: guards int(duration / dt) against 1.5 / 0.02 = 74.99999...
_STEP_EPS = 1e-9


@dataclass(frozen=True)
class LoopConfig:
    """The loop's limits; part of a run's configuration (changing any of them is a different run)."""

    max_steps: int = 2500  # 50 s at 50 Hz
    stuck_steps: int = 1000  # this many control steps without leaving a disc of stuck_radius_m ends it
    stuck_radius_m: float = 0.2
    frame_interval_s: float = FRAME_PERIOD_S
    settle_s: float = 1.0
    #: the stored trajectory and the path metrics (TL, nDTW, OS) sample the base every this many control
    #: steps (0.2 s): per-step positions would add the gait's sway to the path length
    sample_every_steps: int = 10


_PROC_STATUS = Path("/proc/self/status")
_PROC_CLEAR_REFS = Path("/proc/self/clear_refs")


def _cuda_torch():
    torch = sys.modules.get("torch")  # only if the navigator already uses it; never import it here
    return torch if torch is not None and torch.cuda.is_available() else None


def _reset_peaks() -> None:
    """Start the memory high-water marks afresh, so that an episode's peak is its own and not that of an
    earlier episode in the same worker (Linux: writing 5 to clear_refs resets VmHWM to the current RSS)."""
    with contextlib.suppress(OSError):  # elsewhere the peak is the process's since it started
        _PROC_CLEAR_REFS.write_text("5")
    torch = _cuda_torch()
    if torch is not None:
        torch.cuda.reset_peak_memory_stats()


def _peak_rss_mb() -> float:
    try:
        for line in _PROC_STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux reports KiB


def _peak_gpu_mb() -> float | None:
    torch = _cuda_torch()
    return None if torch is None else torch.cuda.max_memory_allocated() / 2**20


def _steps_for(duration_s: float, control_dt_s: float) -> int:
    return int(duration_s / control_dt_s + _STEP_EPS)


def run_episode(
    world: World,
    navigator: Navigator,
    episode: Episode,
    geodesic: GeodesicOracle,
    config: LoopConfig = LoopConfig(),
    keep_trace: bool = True,
) -> EpisodeResult:
    """Run one episode on an assembled (and settled) world. Deterministic for a deterministic navigator."""
    _reset_peaks()
    wall_start = time.perf_counter()
    dt = world.control_dt_s
    frame_every = max(1, round(config.frame_interval_s / dt))
    goal = episode.goal
    trace = EpisodeTrace()
    frames: list[np.ndarray] = []
    samples: list[tuple[float, float, float, float, float]] = []
    distances: list[float] = []
    actions: list[ActionRecord] = []
    collisions: list[CollisionEvent] = []
    navigator_s = 0.0
    step = 0
    fall = None
    stopped = False
    end_reason = END_MAX_STEPS

    def now_s() -> float:
        return step * dt

    def sample() -> None:
        p = world.base_position()
        samples.append(
            (round(now_s(), 6), float(p[0]), float(p[1]), float(p[2]), round(world.base_yaw_rad(), 6))
        )
        distances.append(metrics.distance_to_goal_m(p, geodesic))

    def store_frame() -> None:
        frame = world.render()
        frames.append(frame)
        if keep_trace:
            trace.frames.append((step, now_s(), frame))

    def trace_pose() -> None:
        if keep_trace:
            trace.steps.append(step)
            trace.times_s.append(now_s())
            trace.positions.append(world.base_position().copy())
            trace.quats_wxyz.append(world.base_quat_wxyz().copy())

    navigator.reset(episode.instruction)
    store_frame()
    sample()
    trace_pose()
    anchor = world.base_position()[:2].copy()
    anchor_step = 0
    while end_reason == END_MAX_STEPS and step < config.max_steps:
        privileged = None
        if navigator.needs_privileged:
            privileged = PrivilegedState(
                position=world.base_position().copy(),
                yaw_rad=world.base_yaw_rad(),
                goal_position=np.asarray(goal.position, dtype=np.float64),
                goal_radius_m=goal.radius_m,
                geodesic=geodesic,
            )
        observation = Observation(tuple(frames), episode.instruction, now_s(), privileged)
        query_distance = metrics.distance_to_goal_m(world.base_position(), geodesic)
        t0 = time.perf_counter()
        action: NavAction = navigator.act(observation)
        latency = time.perf_counter() - t0
        navigator_s += latency
        command = action.to_command()
        actions.append(
            ActionRecord(
                step=step,
                time_s=now_s(),
                text=action.raw_text or action.to_text(),
                kind=action.kind.value,
                amount=int(action.amount),
                parsed=bool(action.parsed),
                command=(command.vx_mps, command.vy_mps, command.wz_radps, command.duration_s),
                latency_s=latency,
                distance_to_goal_m=query_distance,
            )
        )
        if action.parsed and action.kind is ActionKind.STOP:
            stopped, end_reason = True, END_STOP
            break
        for _ in range(_steps_for(command.duration_s, dt)):
            collisions.extend(world.control_step(command, step))
            step += 1
            trace_pose()
            if step % frame_every == 0:
                store_frame()
            if step % config.sample_every_steps == 0:
                sample()
            fall = world.check_fall(step, now_s())
            if fall is not None:
                end_reason = END_FALL
                break
            xy = world.base_position()[:2]
            if np.linalg.norm(xy - anchor) > config.stuck_radius_m:
                anchor, anchor_step = xy.copy(), step
            elif step - anchor_step >= config.stuck_steps:
                end_reason = END_STUCK
                break
            if step >= config.max_steps:
                break
    if samples[-1][0] != round(now_s(), 6):
        sample()

    path_xy = np.asarray(samples, dtype=np.float64)[:, 1:3]
    final_distance = distances[-1]
    succeeded = metrics.success(stopped, final_distance, goal.radius_m)
    reference_xy = np.asarray(episode.reference_path, dtype=np.float64)[:, :2]
    ndtw = metrics.ndtw(metrics.resample_path(path_xy), metrics.resample_path(reference_xy))
    path_length = metrics.path_length_m(path_xy)
    latencies = np.asarray([a.latency_s for a in actions], dtype=np.float64)
    values = {
        "success": succeeded,
        "oracle_success": metrics.oracle_success(distances, goal.radius_m),
        "spl": metrics.spl(succeeded, episode.geodesic_distance_m, path_length),
        "ndtw": ndtw,
        "sdtw": metrics.sdtw(succeeded, ndtw),
        "path_length_m": path_length,
        "distance_to_goal_m": final_distance,
        "collisions": len(collisions),
        "collided": bool(collisions),
        "contact_time_s": world.contact_time_s,
        "max_contact_force_n": world.max_contact_force_n,
        "fell": fall is not None,
        "unsafe": bool(collisions) or fall is not None,
        "invalid_actions": sum(not a.parsed for a in actions),
        "actions": len(actions),
        "steps": step,
        "sim_time_s": now_s(),
        "wall_time_s": time.perf_counter() - wall_start,
        "navigator_latency_mean_s": float(latencies.mean()) if latencies.size else math.nan,
        "navigator_latency_p95_s": float(np.percentile(latencies, 95)) if latencies.size else math.nan,
        "peak_rss_mb": _peak_rss_mb(),
        "peak_gpu_mb": _peak_gpu_mb(),
    }
    timings = {**world.timings(), "navigator_s": navigator_s, "recording_s": 0.0}
    return EpisodeResult(
        episode_id=episode.episode_id,
        scene_id=episode.scene_id,
        metrics=values,
        end_reason=end_reason,
        trajectory=samples,
        actions=actions,
        collisions=collisions,
        fall=fall,
        timings=timings,
        trace=trace if keep_trace else None,
    )


def with_recording_time(result: EpisodeResult, recording_s: float) -> EpisodeResult:
    return replace(result, timings={**result.timings, "recording_s": recording_s})
