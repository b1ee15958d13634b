"""rerun 0.41 recordings of episodes: one recording per episode, written from the
`EpisodeResult` and its in-memory trace once the episode ends, so recording never perturbs the
simulation and its cost is timed on its own. A comparison recording overlays one episode across variants,
each under its own entity prefix and colour.

Entities: `world/scene` (static mesh), `world/<prefix>/{robot,trajectory,reference_path,goal,collisions}`,
`camera/<prefix>` (JPEG frames), `actions/<prefix>` (text log), `plots/<prefix>/...` (commands and
distance to goal; with a latency, `executing/...`: the command carried out while the navigator thinks,
then the answer's). Timelines: `sim_time` (seconds) and `step` (control steps).
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from PIL import Image
from rerun.chunk import RrdReader

from locomotion.config import CONTROL_DT_S
from navsim.engine.rerun_mode import RerunMode
from navsim.engine.trace import ActionRecord, EpisodeResult, EpisodeTrace
from navsim.support import rerun_process
from scenes.episode import Episode

APPLICATION_ID = "navsim"
JPEG_QUALITY = 80
#: a Go2-sized box for the robot body (half extents, m)
ROBOT_HALF_SIZE_M = (0.33, 0.14, 0.1)
_GOAL_CIRCLE_POINTS = 64
#: variant colours (RGB), in order of the variants given
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75))
REFERENCE_COLOR = (120, 120, 120)
GOAL_COLOR = (0, 200, 80)
COLLISION_COLOR = (230, 0, 0)


def variant_color(index: int) -> tuple[int, int, int]:
    return PALETTE[index % len(PALETTE)]


class _Layout(rrb.Blueprint):
    """A blueprint that keeps the stream rerun writes it into to send it with a recording's sink. rerun
    0.41 holds that stream and its memory sink in a cycle, so each one (two threads, about a megabyte)
    would stay for the life of the process, a worker's memory growing with every episode it records:
    `release` disconnects it once the layout is sent."""

    _stream: rr.RecordingStream | None = None

    def _log_to_stream(self, stream: rr.RecordingStream) -> None:
        self._stream = stream
        super()._log_to_stream(stream)

    def release(self) -> None:
        if self._stream is not None:
            self._stream.disconnect()
            self._stream = None


def blueprint(prefixes: Sequence[str]) -> rrb.Blueprint:
    """3D view of the world beside the camera(s), command and distance plots, and the action log."""
    side = [rrb.Spatial2DView(origin=f"/camera/{p}", name=f"camera {p}") for p in prefixes[:2]]
    side += [
        rrb.TimeSeriesView(origin="/plots", name="commands and distance to goal"),
        rrb.TextLogView(origin="/actions", name="actions"),
    ]
    return _Layout(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="world"), rrb.Vertical(*side), column_shares=[3, 2]
        ),
        collapse_panels=True,
    )


def open_stream(
    mode: RerunMode, recording_id: str, path: Path | None, prefixes: Sequence[str]
) -> rr.RecordingStream:
    """A recording stream with its sink attached; create it inside the worker that logs to it. rerun
    keeps the streams of finished recordings until `rr.init` frees them, which it is called for here
    (it starts no recording of its own), so that a process holds at most the last one."""
    if mode.kind == "off":
        raise ValueError("no recording stream for --rerun off")
    if mode.kind == "save" and path is None:
        raise ValueError("--rerun save needs a file path")
    rr.init(APPLICATION_ID, init_logging=False)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
    layout = blueprint(prefixes)
    try:
        if mode.kind == "save":
            path.parent.mkdir(parents=True, exist_ok=True)
            rec.save(path, default_blueprint=layout)
        elif mode.kind == "spawn":
            rec.connect_grpc(rerun_process.spawn_live(), default_blueprint=layout)
        else:
            rec.connect_grpc(mode.url, default_blueprint=layout)
    finally:
        layout.release()
    return rec


def log_static_scene(rec: rr.RecordingStream, glb_path: Path | None) -> None:
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if glb_path is not None and Path(glb_path).exists():
        rec.log("world/scene", rr.Asset3D(path=glb_path), static=True)


def _circle(centre: np.ndarray, radius_m: float) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, _GOAL_CIRCLE_POINTS)
    return np.stack(
        [centre[0] + radius_m * np.cos(a), centre[1] + radius_m * np.sin(a), np.full_like(a, centre[2])], 1
    )


def _times(rec: rr.RecordingStream, step: int, time_s: float) -> None:
    rec.set_time("step", sequence=int(step))
    rec.set_time("sim_time", duration=float(time_s))


def log_episode(
    rec: rr.RecordingStream,
    episode: Episode,
    result: EpisodeResult,
    prefix: str,
    color: tuple[int, int, int],
) -> None:
    """One episode under `world/<prefix>`, `camera/<prefix>`, `actions/<prefix>` and `plots/<prefix>`."""
    world = f"world/{prefix}"
    rec.log(
        f"{world}/reference_path",
        rr.LineStrips3D([np.asarray(episode.reference_path, dtype=np.float32)], colors=[REFERENCE_COLOR]),
        static=True,
    )
    goal = np.asarray(episode.goal.position, dtype=np.float64)
    rec.log(
        f"{world}/goal", rr.Points3D([goal], radii=[0.15], colors=[GOAL_COLOR], labels=["goal"]), static=True
    )
    rec.log(
        f"{world}/goal/radius",
        rr.LineStrips3D([_circle(goal, episode.goal.radius_m)], colors=[GOAL_COLOR]),
        static=True,
    )
    rec.log(f"{world}/robot/body", rr.Boxes3D(half_sizes=[ROBOT_HALF_SIZE_M], colors=[color]), static=True)
    trace = result.trace
    if trace is not None and trace.steps:
        _log_pose_columns(rec, f"{world}/robot", trace)
    else:  # a comparison from stored results: poses at the stored trajectory's rate
        _log_stored_positions(rec, f"{world}/robot", result)
    _log_trajectory(rec, f"{world}/trajectory", result, color)
    _log_actions(rec, prefix, result)
    for event in result.collisions:
        _times(rec, event.step, event.time_s)
        rec.log(
            f"{world}/collisions",
            rr.Points3D([event.position], radii=[0.08], colors=[COLLISION_COLOR], labels=[event.category]),
        )
        rec.log(
            f"actions/{prefix}",
            rr.TextLog(
                f"collision {event.robot_body} x {event.scene_object} ({event.category}), "
                f"{event.force_n:.0f} N",
                level=rr.TextLogLevel.WARN,
            ),
        )
    if result.fall is not None:
        _times(rec, result.fall.step, result.fall.time_s)
        rec.log(f"actions/{prefix}", rr.TextLog(f"fall ({result.fall.reason})", level=rr.TextLogLevel.ERROR))
    if trace is not None and trace.frames:
        _log_frames(rec, f"camera/{prefix}", trace)
    _times(rec, int(result.metrics.get("steps", 0)), float(result.metrics.get("sim_time_s", 0.0)))
    summary = ", ".join(
        f"{k}={result.metrics[k]}"
        for k in ("success", "spl", "distance_to_goal_m", "collisions")
        if k in result.metrics
    )
    rec.log(
        f"actions/{prefix}", rr.TextLog(f"end: {result.end_reason}; {summary}", level=rr.TextLogLevel.INFO)
    )


def _log_pose_columns(rec: rr.RecordingStream, entity: str, trace: EpisodeTrace) -> None:
    quats = np.asarray(trace.quats_wxyz, dtype=np.float64)
    rec.send_columns(
        entity,
        indexes=_time_columns(trace.steps, trace.times_s),
        columns=rr.Transform3D.columns(
            translation=np.asarray(trace.positions, dtype=np.float64), quaternion=quats[:, [1, 2, 3, 0]]
        ),
    )


def _log_stored_positions(rec: rr.RecordingStream, entity: str, result: EpisodeResult) -> None:
    if not result.trajectory:
        return
    traj = np.asarray(result.trajectory, dtype=np.float64)
    half_yaw = traj[:, 4] / 2
    quats_xyzw = np.stack(
        [np.zeros_like(half_yaw), np.zeros_like(half_yaw), np.sin(half_yaw), np.cos(half_yaw)], 1
    )
    rec.send_columns(
        entity,
        indexes=[rr.TimeColumn("sim_time", duration=_durations(traj[:, 0]))],
        columns=rr.Transform3D.columns(translation=traj[:, 1:4], quaternion=quats_xyzw),
    )


def _durations(times_s: Sequence[float]) -> np.ndarray:
    """Seconds as the nanoseconds rr.set_time(duration=...) rounds them to, in one array: a list of floats
    is converted by rr.TimeColumn one element at a time (a fifth of a recording's cost)."""
    return np.round(np.asarray(times_s, dtype=np.float64) * 1e9).astype(np.int64).astype("timedelta64[ns]")


def _time_columns(steps: Sequence[int], times_s: Sequence[float]) -> list[rr.TimeColumn]:
    return [
        rr.TimeColumn("step", sequence=np.asarray(steps, dtype=np.int64)),
        rr.TimeColumn("sim_time", duration=_durations(times_s)),
    ]


def _jpeg(frame: np.ndarray) -> bytes:
    """A frame as rr.Image(frame).compress(jpeg_quality=JPEG_QUALITY) encodes it."""
    out = io.BytesIO()
    Image.fromarray(frame).save(out, format="JPEG", quality=JPEG_QUALITY)
    return out.getvalue()


def _log_frames(rec: rr.RecordingStream, entity: str, trace: EpisodeTrace) -> None:
    """The stored frames, JPEG, in one columnar send (one log call a frame cost more than its encoding)."""
    steps, times_s, frames = zip(*trace.frames, strict=True)
    rec.send_columns(
        entity,
        indexes=_time_columns(steps, times_s),
        columns=rr.EncodedImage.columns(
            blob=[_jpeg(frame) for frame in frames], media_type=["image/jpeg"] * len(frames)
        ),
    )


def _log_trajectory(rec: rr.RecordingStream, entity: str, result: EpisodeResult, color) -> None:
    """The path so far at each navigator query, so it grows on both timelines, and the whole path at the
    end, in one columnar send."""
    traj = np.asarray(result.trajectory, dtype=np.float64).reshape(-1, 5)
    steps, times_s, strips = [], [], []
    for action in result.actions:
        upto = traj[traj[:, 0] <= action.time_s + 1e-9, 1:4]
        if len(upto) >= 2:
            steps.append(action.step)
            times_s.append(action.time_s)
            strips.append(upto)
    if len(traj) >= 2:
        steps.append(int(result.metrics.get("steps", 0)))
        times_s.append(float(traj[-1, 0]))
        strips.append(traj[:, 1:4])
    if strips:
        rec.send_columns(
            entity,
            indexes=_time_columns(steps, times_s),
            columns=rr.LineStrips3D.columns(strips=strips, colors=[color] * len(strips)),
        )


def _log_actions(rec: rr.RecordingStream, prefix: str, result: EpisodeResult) -> None:
    if not result.actions:
        return
    indexes = _time_columns([a.step for a in result.actions], [a.time_s for a in result.actions])
    rec.send_columns(
        f"actions/{prefix}",
        indexes=indexes,
        columns=rr.TextLog.columns(
            text=[a.text if a.parsed else f"invalid: {a.text!r}" for a in result.actions],
            level=[rr.TextLogLevel.INFO if a.parsed else rr.TextLogLevel.WARN for a in result.actions],
        ),
    )
    series = {
        "command/vx_mps": [a.command[0] for a in result.actions],
        "command/wz_radps": [a.command[2] for a in result.actions],
        "distance_to_goal_m": [a.distance_to_goal_m for a in result.actions],
        "navigator_latency_s": [a.latency_s for a in result.actions],
    }
    for name, values in series.items():
        rec.send_columns(
            f"plots/{prefix}/{name}", indexes=indexes, columns=rr.Scalars.columns(scalars=values)
        )
    _log_thinking(rec, prefix, result.actions)


def _log_thinking(rec: rr.RecordingStream, prefix: str, actions: Sequence[ActionRecord]) -> None:
    """A run with a latency: at each query, what the robot executes while the navigator thinks (a text
    line and `plots/<prefix>/executing/...`), and from the answer's arrival the answer's command."""
    thinking = [a for a in actions if a.thinking_command is not None]
    if not thinking:
        return
    steps, times, executed = [], [], []
    for a in thinking:
        _times(rec, a.step, a.time_s)
        rec.log(f"actions/{prefix}", rr.TextLog(thinking_line(a), level=rr.TextLogLevel.DEBUG))
        answered_step = a.step + round(a.latency_applied_s / CONTROL_DT_S)
        steps += [a.step, answered_step]
        times += [a.time_s, a.time_s + a.latency_applied_s]
        executed += [a.thinking_command, a.command[:3]]
    indexes = _time_columns(steps, times)
    for name, axis in (("executing/vx_mps", 0), ("executing/wz_radps", 2)):
        values = [command[axis] for command in executed]
        rec.send_columns(
            f"plots/{prefix}/{name}", indexes=indexes, columns=rr.Scalars.columns(scalars=values)
        )


def thinking_line(action: ActionRecord) -> str:
    """The action log's line at a query of a run with a latency: how long, and what the robot does."""
    vx, _, wz = action.thinking_command
    doing = "standing" if vx == 0.0 and wz == 0.0 else f"executing vx {vx:.2f} m/s, wz {wz:.2f} rad/s"
    return f"thinking {action.latency_applied_s * 1e3:.0f} ms, {doing}"


def record_episode(
    mode: RerunMode,
    recording_id: str,
    path: Path | None,
    episode: Episode,
    result: EpisodeResult,
    glb_path: Path | None,
    prefix: str,
) -> None:
    """One episode, one recording (a file in `save` mode); `prefix` is the variant's name."""
    rec = open_stream(mode, recording_id, path, [prefix])
    try:
        log_static_scene(rec, glb_path)
        log_episode(rec, episode, result, prefix, variant_color(0))
    finally:
        rec.flush()
        rec.disconnect()


def record_comparison(
    path: Path,
    recording_id: str,
    episode: Episode,
    results: Mapping[str, EpisodeResult],
    glb_path: Path | None,
) -> Path:
    """One episode across variants in one 3D view: `world/<variant>/...`, one colour per variant."""
    rec = open_stream(RerunMode("save"), recording_id, path, list(results))
    try:
        log_static_scene(rec, glb_path)
        for index, (variant, result) in enumerate(results.items()):
            log_episode(rec, episode, result, variant, variant_color(index))
    finally:
        rec.flush()
        rec.disconnect()
    return path


def read_frames(path: Path) -> list[tuple[int, float, np.ndarray]]:
    """The camera frames of an episode's recording, (step, time_s, H x W x 3), in time order: what a
    video shows of a run that saved its recordings."""
    frames = []
    for chunk in RrdReader(path).stream():
        if not str(chunk.entity_path).startswith("/camera/") or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        blobs = batch.column("EncodedImage:blob").to_pylist()
        steps = batch.column("step").to_pylist()
        times = batch.column("sim_time").cast("int64").to_pylist()  # ns
        for step, time_ns, blob in zip(steps, times, blobs, strict=True):
            image = Image.open(io.BytesIO(bytes(blob[0]))).convert("RGB")
            frames.append((int(step), time_ns / 1e9, np.asarray(image)))
    return sorted(frames, key=lambda f: f[0])
