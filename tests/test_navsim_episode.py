"""The legged benchmark loop on the real robot and controller: step accounting, frames, invalid actions,
ends, determinism, and the oracle reaching a goal."""

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from navsim.engine.episode import LoopConfig, run_episode
from navsim.engine.metrics import TIMING_METRICS
from navsim.engine.trace import END_MAX_STEPS, END_STOP, END_STUCK, EpisodeResult
from navsim.engine.world import World
from tests.navsim_fixtures import episode, room_scene
from vla_bridge.actions import STOP, forward, parse_action, turn
from vla_bridge.navigator import Navigator
from vla_bridge.oracle import OracleNavigator

DEFAULT_LOOP = LoopConfig()


class Scripted(Navigator):
    """Plays a fixed list of actions, then stops; records what it was shown."""

    def __init__(self, actions):
        self.actions = actions
        self.seen = []

    def reset(self, instruction):
        self.i = 0
        self.seen = []

    def act(self, observation):
        self.seen.append((observation.elapsed_s, len(observation.frames), observation.privileged))
        self.i += 1
        return self.actions[self.i - 1] if self.i <= len(self.actions) else STOP


class Failing(Navigator):
    def act(self, observation):
        raise RuntimeError("model server went away")


def _run(navigator, start=(0.0, 0.0), yaw=0.0, goal=(2.0, 0.0), config=DEFAULT_LOOP):
    scene = room_scene()
    ep = episode(start, yaw, goal)
    world = World(scene, ep, settle_s=config.settle_s)
    try:
        return run_episode(world, navigator, ep, scene.grid.geodesic_field(np.array(goal)), config)
    finally:
        world.close()


def test_steps_frames_and_invalid_actions_follow_the_benchmark():
    nav = Scripted([forward(75), parse_action("banana"), turn(30, left=True)])
    result = _run(nav)
    m = result.metrics
    # 75 cm = 1.5 s = 75 steps; invalid text = forward 0.5 s = 25 steps; 30 degrees = 1.0 s = 50 steps
    assert m["steps"] == 150 and m["sim_time_s"] == pytest.approx(3.0)
    assert m["actions"] == 4 and m["invalid_actions"] == 1 and result.end_reason == END_STOP
    # a frame at t = 0 and every 0.5 s: the navigator sees 1, 4, 5, 7 frames when asked at 0, 1.5, 2, 3 s
    assert [(t, n) for t, n, _ in nav.seen] == [(0.0, 1), (1.5, 4), (2.0, 5), (3.0, 7)]
    assert all(p is None for _, _, p in nav.seen), "privileged state only for navigators that need it"
    assert len(result.trace.frames) == 7 and len(result.trace.steps) == 151
    assert [a.parsed for a in result.actions] == [True, False, True, True]
    assert result.actions[1].command == (0.5, 0.0, 0.0, 0.5)


def test_each_query_records_the_instruction_tokens_its_navigator_cut_and_the_episode_sums_them():
    nav = Scripted(
        [
            replace(forward(25), instruction_tokens_dropped=7),
            forward(25),
            replace(STOP, instruction_tokens_dropped=5),
        ]
    )
    result = _run(nav)
    assert [a.instruction_tokens_dropped for a in result.actions] == [7, 0, 5]
    assert result.metrics["instruction_tokens_dropped"] == 12
    assert EpisodeResult.from_json(json.loads(json.dumps(result.to_json()))).actions == result.actions


def test_stop_at_once_inside_the_radius_is_a_success_with_no_path():
    result = _run(Scripted([]), goal=(1.0, 0.0))
    m = result.metrics
    assert m["steps"] == 0 and m["success"] and m["spl"] == 1.0 and m["path_length_m"] == 0.0
    assert not m["unsafe"] and m["collisions"] == 0


def test_max_steps_and_stuck_end_the_episode():
    spin = Scripted([turn(45, left=True)] * 100)
    result = _run(spin, config=LoopConfig(max_steps=150, stuck_steps=1000))
    assert result.end_reason == END_MAX_STEPS and result.metrics["steps"] == 150
    assert not result.metrics["success"]
    result = _run(Scripted([turn(45, left=True)] * 100), config=LoopConfig(max_steps=2500, stuck_steps=100))
    assert result.end_reason == END_STUCK and result.metrics["steps"] == 100


def test_navigator_errors_propagate_to_the_runner():
    with pytest.raises(RuntimeError, match="model server went away"):
        _run(Failing())


def test_same_episode_twice_gives_the_same_metrics_bit_for_bit():
    actions = [forward(75), turn(15, left=False), forward(50), parse_action("??"), forward(25)]
    a, b = _run(Scripted(list(actions))), _run(Scripted(list(actions)))
    strip = lambda m: {k: v for k, v in m.items() if k not in TIMING_METRICS}  # noqa: E731
    assert strip(a.metrics) == strip(b.metrics)
    assert a.trajectory == b.trajectory


def test_oracle_walks_to_a_goal_across_the_room():
    result = _run(OracleNavigator(), start=(-2.0, -2.0), yaw=0.0, goal=(2.0, 2.0))
    m = result.metrics
    assert result.end_reason == END_STOP and m["success"], m
    assert m["distance_to_goal_m"] < 3.0 and 0.5 < m["spl"] <= 1.0
    assert not m["fell"]


@pytest.mark.skipif(not Path("/proc/self/clear_refs").exists(), reason="per-episode peaks need Linux /proc")
def test_an_episodes_peak_memory_is_its_own_not_an_earlier_one_in_the_same_worker():
    earlier = np.ones(60_000_000)  # 480 MB, touched: an earlier episode's (or variant's) peak
    del earlier
    m = _run(Scripted([STOP])).metrics
    with open("/proc/self/status") as f:
        rss_mb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024
    assert m["peak_rss_mb"] < rss_mb + 300  # without the reset it would be at least ~480 MB above
