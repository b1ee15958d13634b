"""--embodiment walking|kinematic: the kinematic robot carries out each action as the training world does
(the same poses, its footprint test, no falls), the run's identity keeps the default out, the thinking
time passes whatever the body does, bad input is refused in one line, and a report over a walking and a
kinematic run shows each variant's locomotion gap."""

import numpy as np
import pytest

from navsim.cli import main
from navsim.engine.episode import LoopConfig, run_episode
from navsim.engine.kinematic_world import BUMP_BODY, KinematicWorld
from navsim.engine.latency import NO_LATENCY, parse_latency
from navsim.report.tables import GAP_CSV, REPORT_MD
from navsim.run.results import EPISODES_FILE, read_episodes
from navsim.run.spec import eval_spec
from navsim.train.kinematic import Footprint, Pose2D, execute
from tests.navsim_fixtures import episode, room_scene
from tests.test_navsim_latency import Scripted
from vla_bridge.actions import forward, turn

GOAL = (2.0, 0.0)
#: into the wall at x = 3 m, one metre and a half a step: the fourth forward is blocked in its last slice
ACTIONS = [forward(50), turn(30, left=True), forward(75), forward(75), forward(75), forward(75)]


def _kinematic(actions, latency=NO_LATENCY):
    scene, ep = room_scene(), episode((0.0, 0.0), 0.0, GOAL)
    config = LoopConfig(max_steps=600, latency=latency, embodiment="kinematic")
    world = KinematicWorld(scene, ep, settle_s=config.settle_s)
    navigator = Scripted(actions)
    try:
        result = run_episode(world, navigator, ep, scene.grid.geodesic_field(np.array(GOAL)), config)
    finally:
        world.close()
    return result, navigator.seen, scene


def _training_world_poses(scene, actions) -> list[Pose2D]:
    footprint, pose, poses = Footprint(scene.grid), Pose2D(np.zeros(2), 0.0), []
    for action in actions:
        step = execute(footprint, pose, action)
        poses += step.poses
        pose = step.poses[-1] if step.poses else pose
    return poses


def test_kinematic_actions_end_where_the_training_world_puts_them():
    result, seen, scene = _kinematic(ACTIONS)
    expected = _training_world_poses(scene, ACTIONS)
    end = result.trajectory[-1]
    assert end[1:3] == pytest.approx(expected[-1].xy, abs=1e-9)
    assert end[4] == pytest.approx(expected[-1].yaw_rad, abs=1e-6)
    # the blocked slice ends the fourth forward early (one control step for its bump), then the stop
    assert [t for t, _ in seen] == pytest.approx([0.0, 1.0, 2.0, 3.5, 5.0, 6.5, 6.52])
    (bump,) = result.collisions
    assert bump.robot_body == BUMP_BODY and bump.step == 325
    assert result.metrics["unsafe"] and not result.metrics["fell"] and result.end_reason == "stop"


def test_a_bump_while_thinking_leaves_the_robot_standing_until_the_answer_arrives():
    # continue: the last forward goes on while the model thinks 600 ms, until the wall stops it
    result, seen, _ = _kinematic([forward(75)] * 4, parse_latency("600", "continue"))
    times = [t for t, _ in seen]
    assert np.diff(times)[:2] == pytest.approx([2.1, 2.1])  # 0.6 s thinking + 1.5 s forward, free
    # at the wall (step 265 the third forward's bump): the held forward bumps at once and the robot stands
    # out the 0.6 s, then the answer's forward bumps (one control step), then the stop's thinking likewise
    assert times[-1] - times[-2] == pytest.approx(0.62)
    assert [c.step for c in result.collisions] == [265, 266, 296, 297]
    assert result.metrics["steps"] == 327 and result.end_reason == "stop"


def test_the_embodiment_at_its_default_leaves_the_run_identity_as_it_was():
    assert "embodiment" not in eval_spec(navigator="forward").identity()["loop"]
    told = eval_spec(navigator="forward", embodiment="kinematic").identity()["loop"]
    assert told["embodiment"] == "kinematic"


@pytest.mark.parametrize("command", ["eval", "study"])
def test_an_unknown_embodiment_is_one_line_before_the_run_folder_exists(command, tmp_path, capsys):
    out = tmp_path / "run"
    args = ["eval", "--navigator", "forward"] if command == "eval" else ["study", "--short"]
    assert main([*args, "--embodiment", "flying", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == "navsim: error: embodiment must be one of walking, kinematic, got 'flying'\n"
    assert not out.exists()


def test_an_embodiment_in_an_http_body_makes_the_spec_the_flags_make(tmp_path):
    from pydantic import ValidationError

    from navsim.service.config import ServiceConfig
    from navsim.service.spec import RunRequest, to_eval_spec

    flags = eval_spec(navigator="oracle", embodiment="kinematic", out="x")
    body = RunRequest(navigator="oracle", embodiment="kinematic")
    served = to_eval_spec(body, ServiceConfig(runs_dir=tmp_path), tmp_path / "run")
    assert served.identity() == flags.identity()
    with pytest.raises(ValidationError, match="embodiment"):
        RunRequest(navigator="oracle", embodiment="flying")


def _metrics(run) -> dict:
    return {r["episode_id"]: r["result"]["metrics"] for r in read_episodes(run / EPISODES_FILE).records}


def test_a_report_over_walking_and_kinematic_runs_shows_each_variants_locomotion_gap(tmp_path):
    walking, kinematic, out = tmp_path / "walking", tmp_path / "kinematic", tmp_path / "both"
    args = ["eval", "--navigator", "forward", "--episodes", "2", "--max-steps", "150", "--rerun", "off"]
    assert main([*args, "--out", str(walking)]) == 0
    assert main([*args, "--embodiment", "kinematic", "--out", str(kinematic)]) == 0
    assert main(["report", str(walking), str(kinematic), "--out", str(out)]) == 0
    report = (out / REPORT_MD).read_text()
    assert "| dense [walking] |" in report and "| dense [kinematic] |" in report
    section = report.split("## Locomotion gap")[1]
    row = next(line for line in section.splitlines() if line.startswith("| forward | dense |"))
    assert row.split(" | ")[2] == "2"  # both runs' two episodes, paired
    (gap,) = [line.split(",") for line in (out / GAP_CSV).read_text().splitlines()[1:]]
    columns = (out / GAP_CSV).read_text().splitlines()[0].split(",")
    walked, moved = _metrics(walking), _metrics(kinematic)
    expected = sum(walked[e]["distance_to_goal_m"] - moved[e]["distance_to_goal_m"] for e in walked) / 2
    assert float(gap[columns.index("gap_distance_to_goal_m")]) == pytest.approx(expected)
    assert not any(m["fell"] for m in moved.values())


def test_a_report_of_one_embodiment_has_no_gap(tmp_path):
    run = tmp_path / "run"
    args = ["eval", "--navigator", "forward", "--episodes", "1", "--max-steps", "30", "--rerun", "off"]
    assert main([*args, "--embodiment", "kinematic", "--out", str(run)]) == 0
    assert "Locomotion gap" not in (run / REPORT_MD).read_text() and not (run / GAP_CSV).exists()
    assert "[kinematic]" not in (run / REPORT_MD).read_text()
