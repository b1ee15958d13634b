"""The navigator's thinking time in the loop (--latency, --while-thinking): its words, what the robot does
while it thinks, what is recorded, the report's percentiles, and the refusals of bad input."""

import json
import math
import time

import numpy as np
import pytest

from locomotion.config import CONTROL_DT_S
from navsim.cli import main
from navsim.engine.episode import LoopConfig, run_episode
from navsim.engine.latency import STANDING, Latency, parse_latency
from navsim.engine.metrics import TIMING_METRICS
from navsim.engine.world import World
from navsim.report.tables import REPORT_CSV, REPORT_MD
from navsim.run.results import EPISODES_FILE, RUN_FILE, read_episodes
from navsim.run.spec import eval_spec
from tests.navsim_fixtures import episode, room_scene
from vla_bridge.actions import STOP, forward, turn
from vla_bridge.navigator import Navigator

GOAL = (2.0, 0.0)


class Scripted(Navigator):
    """Plays a fixed list of actions, then stops; records the time of each query and the frames it saw."""

    def __init__(self, actions, think_s: float = 0.0):
        self.actions = actions
        self.think_s = think_s

    def reset(self, instruction):
        self.seen = []

    def act(self, observation):
        self.seen.append((observation.elapsed_s, len(observation.frames)))
        time.sleep(self.think_s)
        i = len(self.seen) - 1
        return self.actions[i] if i < len(self.actions) else STOP


def _run(latency: Latency, think_s: float = 0.0):
    """Forward 50 cm, turn 30 degrees, forward 50 cm, stop, in the walled room; each answer takes at least
    `think_s` of wall time."""
    scene, ep = room_scene(), episode((0.0, 0.0), 0.0, GOAL)
    config = LoopConfig(max_steps=400, latency=latency)
    world = World(scene, ep, settle_s=config.settle_s)
    navigator = Scripted([forward(50), turn(30, left=True), forward(50)], think_s)
    try:
        result = run_episode(world, navigator, ep, scene.grid.geodesic_field(np.array(GOAL)), config)
    finally:
        world.close()
    return result, navigator.seen


@pytest.mark.parametrize(
    ("text", "fixed_s", "factor"),
    [
        ("off", None, None),
        ("measured", None, 1.0),
        ("250", 0.25, None),
        ("0", 0.0, None),
        ("2.5x", None, 2.5),
    ],
)
def test_latency_words_read_as_a_fixed_time_or_a_factor_of_the_measured_one(text, fixed_s, factor):
    parsed = parse_latency(text)
    assert (parsed.fixed_s, parsed.factor) == (fixed_s, factor)
    assert parsed.on == (text != "off")


def test_the_answer_is_acted_on_at_the_first_control_step_after_it_arrives():
    assert Latency(fixed_s=0.2).steps(measured_s=9.0, control_dt_s=0.02) == 10
    assert Latency(fixed_s=0.25).steps(measured_s=0.0, control_dt_s=0.02) == 13
    assert Latency(factor=3.0).steps(measured_s=0.1, control_dt_s=0.02) == 15
    assert Latency().steps(measured_s=0.1, control_dt_s=0.02) == 0


def test_the_robot_holds_its_last_command_or_stands_while_it_thinks():
    last = forward(50).to_command()
    assert parse_latency("200", "continue").held(last) == last
    assert parse_latency("200", "stand").held(last) == STANDING


def test_a_fixed_latency_is_recorded_per_query_and_delays_each_action():
    result, seen = _run(parse_latency("200", "stand"))
    assert [a.latency_applied_s for a in result.actions] == [0.2] * 4
    assert result.metrics["latency_applied_p50_s"] == result.metrics["latency_applied_p90_s"] == 0.2
    # forward 50 cm = 1.0 s, turn 30 deg = 1.0 s, forward 1.0 s, each started 0.2 s after its query; the
    # stop is answered 0.2 s after the last query, and the episode ends then
    assert [t for t, _ in seen] == pytest.approx([0.0, 1.2, 2.4, 3.6])
    assert [n for _, n in seen] == [1, 3, 5, 8]  # the frames of the moment of each query (one per 0.5 s)
    assert result.metrics["steps"] == 190 and result.end_reason == "stop"


def test_a_factor_of_the_measured_time_applies_each_calls_own_wall_time():
    result, seen = _run(parse_latency("2x"), think_s=0.03)
    for action in result.actions:
        assert action.latency_s >= 0.03
        steps = math.ceil(2 * action.latency_s / CONTROL_DT_S - 1e-9)
        assert action.latency_applied_s == pytest.approx(steps * CONTROL_DT_S)
    applied = [a.latency_applied_s for a in result.actions]
    assert [t for t, _ in seen] == pytest.approx(np.cumsum([0.0, *(a + 1.0 for a in applied[:-1])]))


def test_standing_and_continuing_while_thinking_walk_different_paths():
    stand, _ = _run(parse_latency("400", "stand"))
    keep, _ = _run(parse_latency("400", "continue"))
    assert stand.metrics["steps"] == keep.metrics["steps"]
    # going on with the last forward command while the model thinks covers more ground than standing
    assert keep.metrics["path_length_m"] > stand.metrics["path_length_m"] + 0.2
    assert not np.allclose(np.array(stand.trajectory)[-1, 1:3], np.array(keep.trajectory)[-1, 1:3], atol=0.05)


def test_without_a_latency_nothing_new_is_recorded():
    result, seen = _run(Latency())
    assert [t for t, _ in seen] == pytest.approx([0.0, 1.0, 2.0, 3.0])
    assert all("latency_applied_s" not in a for a in result.to_json()["actions"])
    assert not any(name.startswith("latency_applied") for name in result.metrics)


def test_latency_at_its_defaults_leaves_the_run_identity_as_it_was():
    assert "latency" not in eval_spec(navigator="forward").identity()["loop"]
    told = eval_spec(navigator="forward", latency="250", while_thinking="stand").identity()["loop"]
    assert told["latency"] == {"fixed_s": 0.25, "factor": None, "while_thinking": "stand"}


def _simulated_metrics(run) -> dict:
    """Each episode's metrics but the measured ones (wall time, memory)."""
    out = {}
    for r in read_episodes(run / EPISODES_FILE).records:
        out[r["key"]] = {k: v for k, v in r["result"]["metrics"].items() if k not in TIMING_METRICS}
    return out


def _eval(out, *options) -> int:
    args = ["eval", "--navigator", "forward", "--episodes", "1", "--max-steps", "60", "--rerun", "off"]
    return main([*args, *options, "--out", str(out)])


def test_latency_off_is_a_run_without_the_flag(tmp_path):
    assert _eval(tmp_path / "plain") == 0 and _eval(tmp_path / "off", "--latency", "off") == 0
    plain, off = (json.loads((tmp_path / r / RUN_FILE).read_text())["config"] for r in ("plain", "off"))
    assert plain == off
    assert _simulated_metrics(tmp_path / "plain") == _simulated_metrics(tmp_path / "off")
    assert "latency p50" not in (tmp_path / "off" / REPORT_MD).read_text()


def test_the_report_shows_each_variants_latency_percentiles(tmp_path):
    out = tmp_path / "run"
    assert _eval(out, "--latency", "200", "--while-thinking", "stand") == 0
    (record,) = read_episodes(out / EPISODES_FILE).records
    assert {a["latency_applied_s"] for a in record["result"]["actions"]} == {0.2}
    report = (out / REPORT_MD).read_text()
    header = next(line for line in report.splitlines() if line.startswith("| variant"))
    row = next(line for line in report.splitlines() if line.startswith("| dense"))
    assert header.endswith("| latency p50 ms | latency p90 ms |") and row.endswith("| 200 | 200 |")
    assert "latency_applied_p90_s" in (out / REPORT_CSV).read_text().splitlines()[0]


@pytest.mark.parametrize(
    ("options", "says"),
    [
        (["--latency", "-5"], "latency must be a non-negative number of milliseconds, got -5"),
        (["--latency", "soon"], "latency: expected off, measured, milliseconds (250)"),
        (["--latency", "nan"], "latency: expected off"),
        (["--latency", "0x"], "latency: the factor of the measured time must be > 0, got 0"),
        (["--while-thinking", "stand"], "while_thinking stand needs a latency"),
        (["--latency", "off", "--while-thinking", "stand"], "while_thinking stand needs a latency"),
    ],
)
@pytest.mark.parametrize("command", ["eval", "study"])
def test_bad_latency_options_are_one_line_before_the_run_folder_exists(
    command, options, says, tmp_path, capsys
):
    out = tmp_path / "run"
    args = ["eval", "--navigator", "forward"] if command == "eval" else ["study", "--short"]
    assert main([*args, *options, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"navsim: error: {err.removeprefix('navsim: error: ').strip()}\n" and says in err
    assert "Traceback" not in err and not out.exists()


def test_a_latency_in_an_http_body_makes_the_spec_the_flags_make(tmp_path):
    from navsim.service.config import ServiceConfig
    from navsim.service.spec import RunRequest, to_eval_spec

    flags = eval_spec(navigator="oracle", latency="1.5x", while_thinking="stand", out="x")
    body = RunRequest(navigator="oracle", latency="1.5x", while_thinking="stand")
    served = to_eval_spec(body, ServiceConfig(runs_dir=tmp_path), tmp_path / "run")
    assert served.identity() == flags.identity()


def test_a_sweeps_points_are_each_variants_runs_in_latency_order():
    from navsim.report.latency_sweep import sweep_points

    a, b, c = ({"success": {"value": v}} for v in (0.5, 0.4, 0.3))
    points = sweep_points({500.0: {"dense": b}, 0.0: {"dense": a, "wanda": c}})
    assert points == {"dense": [(0.0, a), (500.0, b)], "wanda": [(0.0, c)]}
