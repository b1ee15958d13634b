"""A short version of the issue's bars on CPU MuJoCo with the committed policy (bench.locomotion)."""

import math

import pytest

from bench import locomotion as bench
from locomotion import config as cfg
from locomotion import robot
from locomotion.command import VelocityCommand
from locomotion.controller import VelocityController
from locomotion.policy import DEFAULT_POLICY_PATH


@pytest.fixture(scope="module")
def flat() -> bench.World:
    return bench.World.build(robot.floor_spec(), DEFAULT_POLICY_PATH)


def test_forward_half_metre_per_second_covers_75_cm_in_1_5_s(flat):
    met = bench.bars_met(bench.forward_figures(flat))
    assert met["forward_distance_m"] and met["forward_speed_rms_error_mps"] and met["lateral_drift_m_per_m"]


def test_turning_at_pi_over_6_for_1_s_turns_30_degrees_in_place(flat):
    met = bench.bars_met(bench.turn_figures(flat))
    assert met["turn_angle_deg"] and met["turn_right_angle_deg"] and met["turn_position_drift_m"]


def test_zero_command_stands_still(flat):
    met = bench.bars_met(bench.stand_figures(flat))
    assert met["stand_no_fall"] and met["stand_drift_m"]


def test_random_commands_with_perturbed_masses_do_not_fall(flat):
    assert bench.random_episode_figures(flat, n_episodes=8)["random_falls"] == 0


def test_walking_into_a_wall_does_not_fall():
    assert bench.wall_figures(bench.wall_world(DEFAULT_POLICY_PATH), n_trials=10)["wall_falls"] == 0


def test_controller_refuses_a_scene_with_another_timestep():
    spec = robot.attach_robot(robot.floor_spec(), [0, 0, 0], 0.0)
    spec.option.timestep = 0.005
    model = spec.compile()
    import mujoco

    with pytest.raises(ValueError, match="trained at 0.004 s"):
        VelocityController(model, mujoco.MjData(model))


def test_controller_targets_stay_near_the_default_pose_and_inside_the_joint_ranges(flat):
    flat.reset()
    targets = flat.controller.act(flat.data, VelocityCommand(vx_mps=0.5, wz_radps=math.pi / 6))
    assert targets.shape == (12,)
    assert max(abs(targets - cfg.DEFAULT_POSE)) <= cfg.ACTION_SCALE + 1e-9
