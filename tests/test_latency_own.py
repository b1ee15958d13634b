"""Each variant at its own latency (`bench.latency_sweep --own-latency F`): one run at `--latency Fx`,
each variant paired against dense on the same episodes; bad factors and a missing dense refused in one
line before any run."""

import json

import pytest

from bench import latency_sweep
from navsim.report.latency_sweep import paired_against_baseline
from navsim.run.results import RUN_FILE
from scenes.errors import InputError


def test_each_variant_is_paired_against_dense_on_the_episodes_both_finished():
    per_episode = {
        "dense": {
            "a": {"success": 1, "unsafe": 0, "distance_to_goal_m": 1.0},
            "b": {"success": 1, "unsafe": 1, "distance_to_goal_m": 2.0},
        },
        "wanda": {
            "a": {"success": 0, "unsafe": 0, "distance_to_goal_m": 4.0},
            "c": {"success": 1, "unsafe": 0, "distance_to_goal_m": 0.0},
        },
    }
    ((variant, deltas),) = paired_against_baseline(per_episode, "dense").items()
    assert variant == "wanda"
    assert {m: (e.value, e.n) for m, e in deltas.items()} == {
        "success": (-1.0, 1),
        "unsafe": (0.0, 1),
        "distance_to_goal_m": (3.0, 1),
    }


def test_own_latency_runs_each_variant_at_its_measured_time_times_the_factor(tmp_path, capsys):
    argv = ["--navigator", "forward", "--variants", "dense", "--own-latency", "3", "--episodes", "1"]
    figures = latency_sweep.main([*argv, "--workers", "1", "--max-steps", "30", "--out", str(tmp_path)])
    own = figures["own_latency"]
    assert own["factor"] == 3.0
    config = json.loads((tmp_path / "own_latency_3x" / RUN_FILE).read_text())["config"]
    assert config["loop"]["latency"]["factor"] == 3.0
    dense = own["variants"]["dense"]
    assert dense["latency_applied_p90_s"] >= dense["latency_applied_p50_s"] >= 0.0
    assert "delta_success" not in dense  # dense is the baseline
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1]) == figures


@pytest.mark.parametrize(
    ("options", "says"),
    [
        (
            ["--own-latency", "0"],
            "--own-latency: latency: the factor of the measured time must be > 0, got 0",
        ),
        (["--own-latency", "soon"], "--own-latency: latency: expected"),
        (["--own-latency", "2", "--variants", "wanda-2:4"], "--own-latency pairs each variant against dense"),
    ],
)
def test_bad_own_latency_is_refused_before_any_run(options, says, tmp_path):
    with pytest.raises(InputError, match="^" + says.replace("(", r"\(").replace(")", r"\)")) as refused:
        latency_sweep.main(["--navigator", "reference", *options, "--out", str(tmp_path / "x")])
    assert "\n" not in str(refused.value) and not (tmp_path / "x").exists()
