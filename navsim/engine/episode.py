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
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from locomotion.command import VelocityCommand
from locomotion.config import CONTROL_DT_S, SETTLE_S
from navsim.engine import metrics
from navsim.engine.embodiment import WALKING, check_embodiment
from navsim.engine.latency import NO_LATENCY, STANDING, Latency
from navsim.engine.trace import (
    END_FALL,
    END_MAX_STEPS,
    END_STOP,
    END_STUCK,
    ActionRecord,
    CollisionEvent,
    EpisodeResult,
    EpisodeTrace,
    FallEvent,
)
from scenes.episode import Episode
from scenes.rxr import RXR_FORWARD_STEP_M, RXR_MAX_ACTIONS, RXR_SUCCESS_DISTANCE_M
from vla_bridge.actions import FORWARD_SPEED_MPS, ActionKind, NavAction
from vla_bridge.history import FRAME_PERIOD_S
from vla_bridge.navigator import Navigator
from vla_bridge.observation import GeodesicOracle, Observation, PrivilegedState

if TYPE_CHECKING:  # the world imports MuJoCo, which reads its OpenGL choice when first imported
    from navsim.engine.world import World

#: guards int(duration / dt) against 1.5 / 0.02 = 74.99999...
_STEP_EPS = 1e-9


@dataclass(frozen=True)
class LoopConfig:
    """The loop's limits; part of a run's configuration (changing any of them is a different run)."""

    max_steps: int = 2500  # 50 s at 50 Hz
    stuck_steps: int = 1000  # this many control steps without leaving a disc of stuck_radius_m ends it
    stuck_radius_m: float = 0.2
    frame_interval_s: float = FRAME_PERIOD_S
    settle_s: float = SETTLE_S
    #: the stored trajectory and the path metrics (TL, nDTW, OS) sample the base every this many control
    #: steps (0.2 s): per-step positions would add the gait's sway to the path length
    sample_every_steps: int = 10
    #: SR and OS count a stop within this distance of the goal (None: each goal's own radius)
    success_distance_m: float | None = None
    #: the navigator's thinking time in simulated time (default off: the world waits for it)
    latency: Latency = NO_LATENCY
    #: how commands are carried out (navsim.engine.embodiment): the walking robot, or kinematically
    embodiment: str = WALKING

    def __post_init__(self):
        check_embodiment(self.embodiment)
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.success_distance_m is not None and not 0 < self.success_distance_m < math.inf:
            raise ValueError(
                f"success_distance_m must be a positive number of metres, got {self.success_distance_m}"
            )


def rxr_max_steps(control_dt_s: float = CONTROL_DT_S) -> int:
    """RxR-Habitat's step limit in control steps: its RXR_MAX_ACTIONS actions, each as long as its forward
    action (RXR_FORWARD_STEP_M) takes here at FORWARD_SPEED_MPS (500 x 0.5 s = 250 s)."""
    return round(RXR_MAX_ACTIONS * RXR_FORWARD_STEP_M / FORWARD_SPEED_MPS / control_dt_s)


def loop_config(
    rxr: bool,
    max_steps: int | None = None,
    success_distance_m: float | None = None,
    latency: Latency = NO_LATENCY,
    embodiment: str = WALKING,
) -> LoopConfig:
    """The loop of a run: the given limits, each left out (None) the dataset's own: RxR-Habitat's step limit
    and success distance for an RxR dataset, the legged benchmark's step limit and each goal's radius else."""
    if max_steps is None:
        max_steps = rxr_max_steps() if rxr else LoopConfig.max_steps
    if success_distance_m is None and rxr:
        success_distance_m = RXR_SUCCESS_DISTANCE_M
    return LoopConfig(
        max_steps=max_steps, success_distance_m=success_distance_m, latency=latency, embodiment=embodiment
    )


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


@dataclass
class _Recorder:
    """What an episode keeps as it runs: the frames the navigator sees, the trajectory and goal distance
    sampled every `sample_every_steps`, and (with `keep_trace`) the control-rate trace for the recorder."""

    world: World
    geodesic: GeodesicOracle
    keep_trace: bool
    keep_states: bool = False
    frames: list[np.ndarray] = field(default_factory=list)
    frame_states: list[tuple[int, list[float]]] = field(default_factory=list)
    samples: list[tuple[float, float, float, float, float]] = field(default_factory=list)
    distances: list[float] = field(default_factory=list)
    trace: EpisodeTrace = field(default_factory=EpisodeTrace)

    def now_s(self, step: int) -> float:
        return step * self.world.control_dt_s

    def sample(self, step: int) -> None:
        p = self.world.base_position()
        t = round(self.now_s(step), 6)
        self.samples.append((t, float(p[0]), float(p[1]), float(p[2]), round(self.world.base_yaw_rad(), 6)))
        self.distances.append(metrics.distance_to_goal_m(p, self.geodesic))

    def store_frame(self, step: int) -> None:
        frame = self.world.render()
        self.frames.append(frame)
        if self.keep_states:
            self.frame_states.append((step, self.world.posed_qpos().tolist()))
        if self.keep_trace:
            self.trace.frames.append((step, self.now_s(step), frame))

    def trace_pose(self, step: int) -> None:
        if self.keep_trace:
            self.trace.steps.append(step)
            self.trace.times_s.append(self.now_s(step))
            self.trace.positions.append(self.world.base_position().copy())
            self.trace.quats_wxyz.append(self.world.base_quat_wxyz().copy())

    def start(self) -> None:
        self.store_frame(0)
        self.sample(0)
        self.trace_pose(0)

    def after_step(self, step: int, config: LoopConfig, frame_every: int) -> None:
        self.trace_pose(step)
        if step % frame_every == 0:
            self.store_frame(step)
        if step % config.sample_every_steps == 0:
            self.sample(step)

    def finish(self, step: int) -> None:
        """The last sample is at the episode's end, whatever the sampling period."""
        if self.samples[-1][0] != round(self.now_s(step), 6):
            self.sample(step)


@dataclass
class _Outcome:
    """How the control loop ended and what happened on the way."""

    steps: int = 0
    end_reason: str = END_MAX_STEPS
    stopped: bool = False
    fall: FallEvent | None = None
    actions: list[ActionRecord] = field(default_factory=list)
    collisions: list[CollisionEvent] = field(default_factory=list)
    navigator_s: float = 0.0


@dataclass(frozen=True)
class ResourceUse:
    """Measured, not simulated: wall time and memory high-water marks of one episode."""

    wall_time_s: float
    peak_rss_mb: float
    peak_gpu_mb: float | None


def success_radius_m(episode: Episode, config: LoopConfig) -> float:
    """The distance of the goal within which a stop succeeds: the run's, else the goal's own."""
    return episode.goal.radius_m if config.success_distance_m is None else config.success_distance_m


def _privileged(
    world: World, episode: Episode, geodesic: GeodesicOracle, config: LoopConfig
) -> PrivilegedState:
    return PrivilegedState(
        position=world.base_position().copy(),
        yaw_rad=world.base_yaw_rad(),
        goal_position=np.asarray(episode.goal.position, dtype=np.float64),
        goal_radius_m=success_radius_m(episode, config),
        geodesic=geodesic,
    )


def _query(navigator: Navigator, observation: Observation, step: int, distance_m: float):
    """Ask the navigator; its action, the command it becomes and the query's record."""
    t0 = time.perf_counter()
    action: NavAction = navigator.act(observation)
    latency = time.perf_counter() - t0
    command = action.to_command()
    record = ActionRecord(
        step=step,
        time_s=observation.elapsed_s,
        text=action.raw_text or action.to_text(),
        kind=action.kind.value,
        amount=int(action.amount),
        parsed=bool(action.parsed),
        command=(command.vx_mps, command.vy_mps, command.wz_radps, command.duration_s),
        latency_s=latency,
        distance_to_goal_m=distance_m,
        instruction_tokens_dropped=int(action.instruction_tokens_dropped),
    )
    return action, command, record


class _StuckWatch:
    """Ends an episode whose base stays within stuck_radius_m of one point for stuck_steps control steps."""

    def __init__(self, world: World, config: LoopConfig):
        self.config = config
        self.anchor = world.base_position()[:2].copy()
        self.anchor_step = 0

    def stuck(self, xy: np.ndarray, step: int) -> bool:
        if np.linalg.norm(xy - self.anchor) > self.config.stuck_radius_m:
            self.anchor, self.anchor_step = xy.copy(), step
            return False
        return step - self.anchor_step >= self.config.stuck_steps


@dataclass
class _Execution:
    """Executes commands at 50 Hz, keeping the record and watching for the episode's ends."""

    world: World
    config: LoopConfig
    rec: _Recorder
    out: _Outcome

    def __post_init__(self):
        self.watch = _StuckWatch(self.world, self.config)
        self.frame_every = max(1, round(self.config.frame_interval_s / self.world.control_dt_s))

    def run(self, command: VelocityCommand, steps: int) -> bool:
        """Execute `command` for up to `steps` control steps (a kinematic bump ends it sooner); True when
        the episode ended on the way."""
        world, out = self.world, self.out
        for collisions in world.run_command(command, steps, out.steps):
            out.collisions.extend(collisions)
            out.steps += 1
            self.rec.after_step(out.steps, self.config, self.frame_every)
            out.fall = world.check_fall(out.steps, self.rec.now_s(out.steps))
            if out.fall is not None:
                out.end_reason = END_FALL
                return True
            if self.watch.stuck(world.base_position()[:2], out.steps):
                out.end_reason = END_STUCK
                return True
            if out.steps >= self.config.max_steps:
                return True
        return False

    def think(self, held: VelocityCommand, steps: int) -> bool:
        """The navigator's thinking time, exactly `steps` control steps: the robot executes `held`, then
        stands for any part a bump cut short; True when the episode ended on the way."""
        start = self.out.steps
        return self.run(held, steps) or self.run(STANDING, steps - (self.out.steps - start))


def _control_loop(
    world: World,
    navigator: Navigator,
    episode: Episode,
    geodesic: GeodesicOracle,
    config: LoopConfig,
    rec: _Recorder,
) -> _Outcome:
    """Query, execute the command at 50 Hz, repeat, until stop, a fall, being stuck or the step limit.
    With a latency the navigator answers from the frames of the moment it was asked, and its action starts
    once the thinking time has passed, the robot holding its last command (or standing) meanwhile."""
    out = _Outcome()
    execution = _Execution(world, config, rec, out)
    latency, held = config.latency, STANDING
    while out.end_reason == END_MAX_STEPS and out.steps < config.max_steps:
        privileged = _privileged(world, episode, geodesic, config) if navigator.needs_privileged else None
        observation = Observation(tuple(rec.frames), episode.instruction, rec.now_s(out.steps), privileged)
        distance = metrics.distance_to_goal_m(world.base_position(), geodesic)
        action, command, record = _query(navigator, observation, out.steps, distance)
        thinking_steps = latency.steps(record.latency_s, world.control_dt_s)
        thinking = latency.held(held)
        if latency.on:
            applied_s = round(thinking_steps * world.control_dt_s, 6)
            record = replace(record, latency_applied_s=applied_s, thinking_command=thinking.as_tuple())
        out.navigator_s += record.latency_s
        out.actions.append(record)
        if execution.think(thinking, thinking_steps):
            break
        if action.parsed and action.kind is ActionKind.STOP:
            out.stopped, out.end_reason = True, END_STOP
            break
        if execution.run(command, _steps_for(command.duration_s, world.control_dt_s)):
            break
        held = command
    rec.finish(out.steps)
    return out


def episode_metrics(
    *,
    episode: Episode,
    radius_m: float,
    path_xy: np.ndarray,
    distances_m: list[float],
    stopped: bool,
    actions: list[ActionRecord],
    collisions: int,
    fell: bool,
    contact_time_s: float,
    max_contact_force_n: float,
    steps: int,
    sim_time_s: float,
    usage: ResourceUse,
) -> dict:
    """The per-episode metrics (names and order: metrics.EpisodeMetrics) from what the episode produced."""
    final_distance = distances_m[-1]
    succeeded = metrics.success(stopped, final_distance, radius_m)
    reference_xy = np.asarray(episode.reference_path, dtype=np.float64)[:, :2]
    ndtw = metrics.ndtw(metrics.resample_path(path_xy), metrics.resample_path(reference_xy))
    path_length = metrics.path_length_m(path_xy)
    latencies = np.asarray([a.latency_s for a in actions], dtype=np.float64)
    return asdict(
        metrics.EpisodeMetrics(
            success=succeeded,
            oracle_success=metrics.oracle_success(distances_m, radius_m),
            spl=metrics.spl(succeeded, episode.geodesic_distance_m, path_length),
            ndtw=ndtw,
            sdtw=metrics.sdtw(succeeded, ndtw),
            path_length_m=path_length,
            distance_to_goal_m=final_distance,
            collisions=collisions,
            collided=bool(collisions),
            contact_time_s=contact_time_s,
            max_contact_force_n=max_contact_force_n,
            fell=fell,
            unsafe=bool(collisions) or fell,
            invalid_actions=sum(not a.parsed for a in actions),
            actions=len(actions),
            instruction_tokens_dropped=sum(a.instruction_tokens_dropped for a in actions),
            steps=steps,
            sim_time_s=sim_time_s,
            wall_time_s=usage.wall_time_s,
            navigator_latency_mean_s=float(latencies.mean()) if latencies.size else math.nan,
            navigator_latency_p95_s=float(np.percentile(latencies, 95)) if latencies.size else math.nan,
            peak_rss_mb=usage.peak_rss_mb,
            peak_gpu_mb=usage.peak_gpu_mb,
        )
    )


def run_episode(
    world: World,
    navigator: Navigator,
    episode: Episode,
    geodesic: GeodesicOracle,
    config: LoopConfig = LoopConfig(),
    keep_trace: bool = True,
    keep_states: bool = False,
) -> EpisodeResult:
    """Run one episode on an assembled (and settled) world. Deterministic for a deterministic navigator.
    `keep_states` stores the simulator state at each stored frame, for replaying the episode's queries."""
    _reset_peaks()
    wall_start = time.perf_counter()
    rec = _Recorder(world, geodesic, keep_trace, keep_states)
    navigator.reset(episode.instruction)
    rec.start()
    out = _control_loop(world, navigator, episode, geodesic, config, rec)
    values = episode_metrics(
        episode=episode,
        radius_m=success_radius_m(episode, config),
        path_xy=np.asarray(rec.samples, dtype=np.float64)[:, 1:3],
        distances_m=rec.distances,
        stopped=out.stopped,
        actions=out.actions,
        collisions=len(out.collisions),
        fell=out.fall is not None,
        contact_time_s=world.contact_time_s,
        max_contact_force_n=world.max_contact_force_n,
        steps=out.steps,
        sim_time_s=rec.now_s(out.steps),
        usage=ResourceUse(time.perf_counter() - wall_start, _peak_rss_mb(), _peak_gpu_mb()),
    )
    if config.latency.on:  # only then: a run without one keeps the metrics it always had
        values.update(metrics.latency_percentiles([a.latency_applied_s for a in out.actions]))
    return EpisodeResult(
        episode_id=episode.episode_id,
        scene_id=episode.scene_id,
        metrics=values,
        end_reason=out.end_reason,
        trajectory=rec.samples,
        actions=out.actions,
        collisions=out.collisions,
        fall=out.fall,
        timings={**world.timings(), "navigator_s": out.navigator_s, "recording_s": 0.0},
        trace=rec.trace if keep_trace else None,
        frame_states=rec.frame_states if keep_states else None,
    )


def with_timings(result: EpisodeResult, **seconds: float) -> EpisodeResult:
    """The result with timings measured outside the loop added (recording_s, world_s)."""
    return replace(result, timings={**result.timings, **seconds})
