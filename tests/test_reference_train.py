"""The training entry point end to end at toy size on the CPU: demonstrations, one DAgger round,
kinematic validation, and a checkpoint with its model card that the HF adapter loads."""

import json

import numpy as np
import pytest

from vla_bridge.hf import HFNavigator
from vla_bridge.observation import Observation
from vla_bridge.reference.train import CARD_NAME, parse_args, train


@pytest.mark.slow
def test_toy_training_run_writes_a_loadable_checkpoint_and_curves(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    args = [
        "--out",
        str(tmp_path),
        "--toy",
        "--train-scenes",
        "2",
        "--dagger-scenes",
        "1",
        "--steps",
        "6,3",
        "--eval-every",
        "3",
        "--val-scenes",
        "1",
        "--val-episodes-per-scene",
        "2",
    ]
    card = train(parse_args(args))
    assert [r["round"] for r in card["rounds"]] == [0, 1]
    assert card["rounds"][1]["samples"] > card["rounds"][0]["samples"]  # DAgger added labelled states
    assert card["data"]["oracle_kinematic_train"]["success_rate"] >= 0.8
    assert all("heldout_loss" in point for point in card["curve"])
    assert card["rounds"][-1]["val_kinematic"]["episodes"] == 2
    assert json.loads((tmp_path / CARD_NAME).read_text())["parameters"] == card["parameters"]
    navigator = HFNavigator(tmp_path)
    frame = np.zeros((128, 128, 3), np.uint8)
    action = navigator.act(Observation((frame,), "go into the kitchen", 0.0))
    assert action.raw_text is not None
