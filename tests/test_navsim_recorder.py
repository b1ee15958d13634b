"""Recordings read back with rerun's own reader: entities, counts, timelines, distinct recording ids."""

import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from navsim.engine.recorder import record_comparison, record_episode
from navsim.engine.rerun_mode import RerunMode
from navsim.engine.trace import ActionRecord, CollisionEvent, EpisodeResult, EpisodeTrace
from tests.navsim_fixtures import episode

STEPS = 100
FRAME_EVERY = 25


def _result(shift_m=0.0) -> EpisodeResult:
    trace = EpisodeTrace()
    for i in range(STEPS + 1):
        trace.steps.append(i)
        trace.times_s.append(i * 0.02)
        trace.positions.append(np.array([i * 0.01, shift_m, 0.3]))
        trace.quats_wxyz.append(np.array([1.0, 0.0, 0.0, 0.0]))
        if i % FRAME_EVERY == 0:
            trace.frames.append((i, i * 0.02, np.full((16, 16, 3), i, dtype=np.uint8)))
    actions = [
        ActionRecord(s, s * 0.02, "move forward 25 cm", "forward", 25, True, (0.5, 0.0, 0.0, 0.5), 1e-3, 2.0)
        for s in (0, 25, 50, 75)
    ] + [ActionRecord(100, 2.0, "stop", "stop", 0, True, (0.0, 0.0, 0.0, 0.0), 1e-3, 1.0)]
    collision = CollisionEvent(1.0, 50, "go2/base", "wall_0", "wall_0", "wall", 12.5, (0.5, 0.0, 0.2))
    trajectory = [(i * 0.2, i * 0.1, shift_m, 0.3, 0.0) for i in range(11)]
    metrics = {"success": True, "steps": STEPS, "sim_time_s": 2.0, "spl": 1.0, "collisions": 1}
    return EpisodeResult(
        "ep1", "test_room", metrics, "stop", trajectory, actions, [collision], None, {}, trace
    )


def _rows(path) -> tuple[list, Counter, dict]:
    reader = RrdReader(path)
    counts = Counter()
    timelines = {}
    for chunk in reader.stream():
        counts[str(chunk.entity_path)] += chunk.num_rows
        timelines.setdefault(str(chunk.entity_path), set()).update(chunk.timeline_names)
    return reader.recordings(), counts, timelines


def test_episode_recording_holds_every_entity_with_the_right_counts(tmp_path):
    rr.set_strict_mode(True)
    path = tmp_path / "ep1.rrd"
    record_episode(
        RerunMode("save"), "run:dense:ep1", path, episode((0, 0), 0, (2, 0)), _result(), None, "dense"
    )
    recordings, counts, timelines = _rows(path)
    assert [r.recording_id for r in recordings] == ["run:dense:ep1"]
    assert RrdReader(path).blueprints(), "the layout is embedded in the file"
    assert counts["/world/dense/robot"] == STEPS + 1  # one pose per control step
    assert counts["/camera/dense"] == STEPS // FRAME_EVERY + 1  # the stored frames, JPEG
    assert counts["/world/dense/collisions"] == 1
    assert counts["/plots/dense/command/vx_mps"] == 5 and counts["/plots/dense/distance_to_goal_m"] == 5
    assert counts["/actions/dense"] == 5 + 1 + 1  # the actions, the collision, the end
    assert counts["/world/dense/trajectory"] >= 4  # grows at each query
    for static in ("/world/dense/reference_path", "/world/dense/goal", "/world/dense/goal/radius"):
        assert counts[static] == 1
    assert {"step", "sim_time"} <= timelines["/world/dense/robot"]


def test_recorded_times_are_the_nanoseconds_rerun_rounds_a_time_to(tmp_path):
    """Past 2 s of control steps, k x 2 ms in nanoseconds falls just below a whole number as often as not:
    the poses, frames and actions carry the rounded times that rr.set_time gives, not truncated ones."""
    result = _result()
    late_s = [(1000 + i) * 0.002 for i in range(len(result.trace.times_s))]
    result.trace.times_s[:] = late_s
    result.trace.frames[:] = [(step, late_s[step], frame) for step, _, frame in result.trace.frames]
    path = tmp_path / "late.rrd"
    record_episode(
        RerunMode("save"), "run:dense:late", path, episode((0, 0), 0, (2, 0)), result, None, "dense"
    )
    times = {}
    for chunk in RrdReader(path).stream():
        if "sim_time" in chunk.timeline_names:
            column = chunk.to_record_batch().column("sim_time").cast("int64").to_pylist()
            times.setdefault(str(chunk.entity_path), []).extend(column)
    assert times["/world/dense/robot"] == [round(t * 1e9) for t in late_s]
    assert times["/camera/dense"] == [round(late_s[step] * 1e9) for step, _, _ in result.trace.frames]
    assert any(int(t * 1e9) != round(t * 1e9) for t in late_s), "the case where truncating would differ"


def _threads() -> int:
    return len(os.listdir("/proc/self/task"))


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="counts threads in /proc (Linux)")
def test_a_process_that_records_many_episodes_keeps_no_thread_of_the_finished_ones(tmp_path):
    """rerun keeps a finished recording's streams (their threads and buffers) unless they are freed: a
    worker would grow with every episode it records, and so would the memory its later episodes report."""
    result, ep = _result(), episode((0, 0), 0, (2, 0))
    record_episode(RerunMode("save"), "run:dense:0", tmp_path / "0.rrd", ep, result, None, "dense")
    after_one = _threads()
    for i in range(1, 11):
        record_episode(RerunMode("save"), f"run:dense:{i}", tmp_path / f"{i}.rrd", ep, result, None, "dense")
    assert _threads() == after_one
    assert RrdReader(tmp_path / "10.rrd").blueprints(), "each file still carries the layout"


def test_comparison_overlays_variants_under_their_own_prefixes(tmp_path):
    path = tmp_path / "compare.rrd"
    results = {"dense": EpisodeResult.from_json(_result().to_json()), "wanda": _result(0.5)}
    record_comparison(path, "cmp:ep1", episode((0, 0), 0, (2, 0)), results, None)
    _, counts, _ = _rows(path)
    assert counts["/world/dense/robot"] == 11  # stored results carry the 5 Hz trajectory, no trace
    assert counts["/world/wanda/robot"] == STEPS + 1
    assert "/camera/dense" not in counts and counts["/camera/wanda"] == 5


def test_rerun_modes_parse_and_reject_bad_input():
    assert RerunMode.parse("connect rerun+http://127.0.0.1:9876/proxy").url.endswith("/proxy")
    assert RerunMode.parse("off").kind == "off"
    with pytest.raises(ValueError, match="needs a URL"):
        RerunMode.parse("connect")
    with pytest.raises(ValueError, match="must be one of"):
        RerunMode.parse("live")


def test_a_run_without_recording_never_imports_rerun(tmp_path):
    """A run with recording off must work where the rerun SDK is absent (a GPU box without its wheel):
    neither the engine, its CLI nor an episode imports it."""
    code = (
        "import sys, navsim.cli\n"
        "from navsim.run.runner import run_eval\nfrom navsim.run.spec import eval_spec\n"
        "spec = eval_spec(navigator='forward', episodes=1, max_steps=20, rerun='off', "
        f"out={str(tmp_path / 'run')!r})\n"
        "assert run_eval(spec).errors == 0\n"
        "assert 'rerun' not in sys.modules, 'rerun imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[1])
