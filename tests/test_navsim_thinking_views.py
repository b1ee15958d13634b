"""What the recordings and maps show of the thinking time: the command the robot executes while the
navigator thinks, recorded per query and logged to rerun, and the points on the map where it was asked."""

from collections import Counter

import numpy as np
import pytest
from rerun.chunk import RrdReader

from navsim.engine.latency import STANDING, Latency, parse_latency
from navsim.engine.recorder import record_episode, thinking_line
from navsim.engine.rerun_mode import RerunMode
from navsim.engine.trace import ActionRecord, EpisodeResult
from navsim.report.topdown import query_points
from tests.navsim_fixtures import episode
from tests.test_navsim_latency import GOAL, _run
from vla_bridge.actions import forward, turn

FORWARD_50, TURN_30 = forward(50).to_command().as_tuple(), turn(30, left=True).to_command().as_tuple()


@pytest.fixture(scope="module")
def continuing() -> EpisodeResult:
    return _run(parse_latency("200", "continue"))[0]


def test_each_query_records_what_the_robot_executes_while_it_thinks(continuing):
    # forward 50 cm, turn 30 degrees, forward 50 cm, stop: before the first answer it stands, then it goes
    # on with the last command
    assert [a.thinking_command for a in continuing.actions] == [
        STANDING.as_tuple(),
        FORWARD_50,
        TURN_30,
        FORWARD_50,
    ]
    assert EpisodeResult.from_json(continuing.to_json()).actions == continuing.actions


def test_standing_records_a_standing_robot_and_no_latency_records_nothing():
    standing, _ = _run(parse_latency("200", "stand"))
    assert {a.thinking_command for a in standing.actions} == {STANDING.as_tuple()}
    plain, _ = _run(Latency())
    assert all("thinking_command" not in a for a in plain.to_json()["actions"])


def test_the_recording_shows_the_command_executed_while_thinking(continuing, tmp_path):
    path = tmp_path / "ep.rrd"
    ep = episode((0.0, 0.0), 0.0, GOAL)
    record_episode(RerunMode("save"), "run:dense:ep1", path, ep, continuing, None, "dense")
    counts = Counter()
    for chunk in RrdReader(path).stream():
        counts[str(chunk.entity_path)] += chunk.num_rows
    queries = len(continuing.actions)
    # at each query the held command, at each answer's arrival the answer's
    assert counts["/plots/dense/executing/vx_mps"] == counts["/plots/dense/executing/wz_radps"] == 2 * queries
    assert counts["/actions/dense"] == 2 * queries + len(continuing.collisions) + 1  # + thinking lines


def test_the_thinking_line_says_how_long_and_what_the_robot_does(continuing):
    first, second = continuing.actions[:2]
    assert thinking_line(first) == "thinking 200 ms, standing"
    assert thinking_line(second) == "thinking 200 ms, executing vx 0.50 m/s, wz 0.00 rad/s"


def test_query_points_lie_on_the_trajectory_at_the_queries_times():
    trajectory = [(t, 0.5 * t, 1.0, 0.3, 0.0) for t in np.arange(0.0, 3.01, 0.2)]
    actions = [
        ActionRecord(round(t / 0.02), t, "move forward 50 cm", "forward", 50, True, (0.5, 0, 0, 1), 0.1, 1.0)
        for t in (0.0, 1.0, 2.1)
    ]
    result = EpisodeResult("ep", "s", {}, "stop", trajectory, actions, [], None, {})
    assert query_points(result) == pytest.approx(np.array([[0.0, 1.0], [0.5, 1.0], [1.05, 1.0]]))
