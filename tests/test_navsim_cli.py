"""The `navsim` command end to end, in process: eval -> report -> recordings; scenes view; bad input."""

import csv
import json

import pytest

import navsim  # noqa: F401  (headless GL before mujoco loads)
from navsim.cli import build_parser, main
from navsim.report import REPORT_CSV, REPORT_MD
from navsim.results import EPISODES_FILE, RECORDINGS_DIR, SUMMARY_FILE


def test_eval_writes_records_summary_recordings_and_report(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["eval", "--navigator", "forward", "--episodes", "1", "--max-steps", "50", "--out", str(out)]
    assert main(args) == 0
    assert len((out / EPISODES_FILE).read_text().splitlines()) == 1
    assert "dense" in json.loads((out / SUMMARY_FILE).read_text())["variants"]
    assert [p.name for p in (out / RECORDINGS_DIR).glob("*.rrd")] == ["dense__1.rrd"]
    assert (out / REPORT_MD).exists()
    assert "dense: 1 episodes, 0 errors" in capsys.readouterr().out
    assert main(["report", str(out)]) == 0
    assert (out / REPORT_CSV).exists() and "| dense | 1 | 0 |" in capsys.readouterr().out


def test_scene_view_saves_the_scene_and_its_grid(tmp_path):
    path = tmp_path / "scene.rrd"
    assert main(["scenes", "view", "apt_1000000", "--save", str(path)]) == 0
    assert path.stat().st_size > 0


def test_bad_rerun_mode_and_backend_fail_before_running(tmp_path):
    with pytest.raises(ValueError, match="needs a URL"):
        main(["eval", "--navigator", "oracle", "--rerun", "connect", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval", "--navigator", "oracle", "--backend", "slurm", "--out", "x"])


@pytest.mark.slow
def test_main_job_compares_the_reference_dense_pruned_and_glued_with_both_bounds(tmp_path, capsys):
    out = tmp_path / "main"
    assert main(["main", "--episodes", "1", "--workers", "1", "--rerun", "off", "--out", str(out)]) == 0
    with open(out / REPORT_CSV, newline="") as f:
        rows = [row["variant"] for row in csv.DictReader(f)]
    assert rows == [
        "reference:dense",
        "reference:wanda-2:4",
        "reference:wanda-2:4+gluestick-48",
        "oracle:dense",
        "forward:dense",
    ]
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["forward", "oracle", "reference"]
