"""The `navsim` command end to end, in process: eval -> report -> recordings; scenes view; bad input."""

import csv
import json
import re
import time
from types import SimpleNamespace

import pytest

from navsim.cli import build_parser, main
from navsim.cli.eval import progress_bar
from navsim.report.tables import REPORT_CSV, REPORT_MD
from navsim.run import variants
from navsim.run.results import COMPARISONS_DIR, EPISODES_FILE, RECORDINGS_DIR, SUMMARY_FILE, read_episodes
from navsim.run.spec import EvalSpec
from navsim.run.study import NAVIGATOR, SHORT_EPISODES, SHORT_VARIANTS, STUDY_VARIANTS
from navsim.view import viewer


def test_eval_writes_records_summary_recordings_and_report(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["eval", "--navigator", "forward", "--episodes", "1", "--max-steps", "50", "--out", str(out)]
    assert main(args) == 0
    assert len((out / EPISODES_FILE).read_text().splitlines()) == 1
    assert "dense" in json.loads((out / SUMMARY_FILE).read_text())["variants"]
    assert [p.name for p in (out / RECORDINGS_DIR).glob("*.rrd")] == ["dense__1.rrd"]
    assert (out / REPORT_MD).exists()
    assert "dense: 1 finished, 0 errors" in capsys.readouterr().out
    assert main(["report", str(out)]) == 0
    assert (out / REPORT_CSV).exists() and "| dense | 1 | 0 |" in capsys.readouterr().out


def test_scene_view_saves_the_scene_and_its_grid(tmp_path):
    path = tmp_path / "scene.rrd"
    assert main(["scenes", "view", "apt_1000000", "--save", str(path)]) == 0
    assert path.stat().st_size > 0


def _two_episode_run(tmp_path, rerun: str = "save"):
    out = tmp_path / "run"
    args = ["eval", "--navigator", "forward", "--episodes", "2", "--max-steps", "5", "--rerun", rerun]
    assert main([*args, "--out", str(out)]) == 0
    return out


@pytest.fixture
def opened(monkeypatch):
    """The files `navsim view` hands to the native viewer (a display is pretended, no window opens)."""
    monkeypatch.setenv("DISPLAY", ":0")
    files = []

    def call(argv):
        files.append(argv[3:])  # after `rerun --bind HOST`
        return 0

    monkeypatch.setattr(viewer, "subprocess", SimpleNamespace(call=call))
    return files


def test_a_comparison_is_kept_apart_from_the_episode_recordings(tmp_path, opened):
    run = _two_episode_run(tmp_path)
    assert main(["view", str(run), "--compare", "--episode", "1"]) == 0
    assert main(["view", str(run)]) == 0
    comparison = run / COMPARISONS_DIR / "compare__1.rrd"
    assert opened == [[str(comparison)], [str(run / RECORDINGS_DIR / f"dense__{e}.rrd") for e in (1, 2)]]
    assert comparison.stat().st_size > 0


def test_a_run_without_recordings_still_says_so_after_a_comparison(tmp_path, capsys, opened):
    run = _two_episode_run(tmp_path, rerun="off")
    assert main(["view", str(run), "--compare", "--episode", "2"]) == 0
    capsys.readouterr()
    assert main(["view", str(run)]) == 2
    assert "no recordings found (was the run made with --rerun off?)" in capsys.readouterr().err


def test_comparing_an_episode_the_run_never_ran_is_refused_naming_those_it_ran(tmp_path, capsys, opened):
    run = _two_episode_run(tmp_path)
    capsys.readouterr()
    assert main(["view", str(run), "--compare", "--episode", "3"]) == 2  # in the dataset, not in the run
    line = f"navsim: error: {run}: episode 3 has no finished results; episodes that have: 1, 2\n"
    assert capsys.readouterr().err == line
    assert opened == [] and not (run / COMPARISONS_DIR).exists()


def test_bad_rerun_mode_and_backend_fail_before_running(tmp_path, capsys):
    assert main(["eval", "--navigator", "oracle", "--rerun", "connect", "--out", str(tmp_path / "run")]) == 2
    assert "navsim: error: --rerun connect needs a URL" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["eval", "--navigator", "oracle", "--backend", "slurm", "--out", "x"])


def _spec_run_by(argv: list[str], monkeypatch) -> EvalSpec:
    """The spec a command hands to the run (which is not started)."""
    seen = []
    for command in ("eval", "study"):
        monkeypatch.setattr(f"navsim.cli.{command}.run_and_summarise", lambda spec: seen.append(spec) or 0)
    assert main(argv) == 0
    return seen[0]


@pytest.mark.parametrize(
    ("short", "placement"),
    [
        (True, ["--navigator-server", "cuda", "--gpus", "0,1"]),
        (False, ["--backend", "ray", "--address", "127.0.0.1:6379"]),
    ],
)
def test_study_runs_the_reference_as_eval_would_with_the_same_options(short, placement, monkeypatch):
    options = ["--split", "val_seen", "--languages", "en-US", "--workers", "3", "--rerun", "off",
               "--out", "x", *placement, "--retry-errors", "--fidelity", "off", "--latency", "1.5x",
               "--while-thinking", "stand", "--embodiment", "kinematic"]  # fmt: skip
    variants_, episodes = (SHORT_VARIANTS, SHORT_EPISODES) if short else (STUDY_VARIANTS, None)
    as_eval = ["eval", "--navigator", NAVIGATOR, "--variants", ",".join(variants_), *options]
    as_eval += ["--episodes", str(episodes)] if short else []
    study = _spec_run_by(["study", *(["--short"] if short else []), *options], monkeypatch)
    assert study == _spec_run_by(as_eval, monkeypatch)
    assert study.variants == variants_ and study.episodes == episodes


@pytest.mark.slow
def test_main_job_compares_the_reference_dense_pruned_and_glued_with_both_bounds(tmp_path, monkeypatch):
    monkeypatch.setattr(variants, "CALIBRATION_EPISODES", 2)  # the statistics' size is not under test
    out = tmp_path / "main"
    args = ["main", "--episodes", "1", "--workers", "1", "--rerun", "off", "--max-steps", "20"]
    assert main([*args, "--out", str(out)]) == 0  # episodes cut at 20 steps still give every variant its row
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


def _progress(done, total):
    return SimpleNamespace(done=done, total=total, success_rate=0.5, key=f"dense/{done}", status="ok")


def test_the_progress_rate_counts_from_the_start_of_the_run_not_its_first_episode(capsys):
    with progress_bar() as update:
        time.sleep(0.3)  # workers starting: the first episode ends at least 0.3 s after the run began
        update(_progress(1, 2))
        update(_progress(2, 2))
    err = capsys.readouterr().err
    assert "2/2" in err
    rates = [float(r) for r in re.findall(r"([0-9.]+)ep/s", err)]  # tqdm writes "s/ep" below 1 ep/s
    assert rates or "s/ep" in err
    assert all(rate < 10 for rate in rates)


def test_a_run_that_finishes_no_episode_prints_no_bar(capsys):
    with progress_bar():
        pass
    assert capsys.readouterr().err == ""


def test_an_interrupted_run_closes_its_bar_before_the_next_line(capsys):
    with pytest.raises(KeyboardInterrupt), progress_bar() as update:
        time.sleep(0.15)  # an episode's time: the bar draws at most every 0.1 s
        update(_progress(1, 4))
        raise KeyboardInterrupt
    assert capsys.readouterr().err.endswith("\n")


def test_eval_into_a_folder_another_process_writes_is_a_user_error_naming_its_pid(tmp_path, capsys):
    from tests.test_navsim_results import held_by_another_process

    out = tmp_path / "run"
    with held_by_another_process(out) as pid:
        args = ["eval", "--navigator", "forward", "--episodes", "1", "--max-steps", "5", "--out", str(out)]
        assert main(args) == 2
    err = capsys.readouterr().err
    assert f"pid {pid}" in err and "Traceback" not in err
    assert not (out / EPISODES_FILE).exists()


def test_episodes_that_failed_are_skipped_on_resume_and_said_so_until_retried(tmp_path, capsys):
    """The model failed: a resume skips those episodes and says how to run them again; with
    --retry-errors they run, and the folder counts each episode once."""
    flag = tmp_path / "broken"
    flag.touch()
    out = tmp_path / "run"
    argv = ["eval", "--navigator", f"py:tests.plugin_navigator:broken_while_flagged?flag={flag}"]
    argv += ["--episodes", "1", "--max-steps", "20", "--rerun", "off", "--out", str(out)]
    assert main(argv) == 1  # every episode failed
    flag.unlink()
    capsys.readouterr()
    assert main(argv) == 1
    hint = "1 of the skipped episodes had failed: --retry-errors runs them again"
    assert hint in capsys.readouterr().out
    assert main([*argv, "--retry-errors"]) == 0
    assert "ran 1, skipped 0 finished" in capsys.readouterr().out
    records = read_episodes(out / EPISODES_FILE)
    assert [r["status"] for r in records.records] == ["ok"] and records.skipped == []
    assert len((out / EPISODES_FILE).read_text().splitlines()) == 2, "the error's line stays: append-only"
    assert json.loads((out / SUMMARY_FILE).read_text())["errors"] == 0
    assert main([*argv, "--retry-errors"]) == 0 and "ran 0, skipped 1" in capsys.readouterr().out


def test_an_unreachable_navigator_server_is_not_a_result_a_resume_keeps(tmp_path, capsys):
    """The navigator's server was down: its episodes are run again when the same command resumes."""
    from tests.ports import free_port
    from vla_bridge import make_navigator
    from vla_bridge.remote.http_server import BackgroundHTTPServer

    port = free_port()
    out = tmp_path / "run"
    argv = ["eval", "--navigator", f"http://127.0.0.1:{port}", "--episodes", "1", "--max-steps", "20"]
    argv += ["--rerun", "off", "--out", str(out)]
    assert main(argv) == 1  # nothing listens there yet: every episode failed
    assert "NavigatorUnreachable" in capsys.readouterr().err
    (error,) = read_episodes(out / EPISODES_FILE).records
    assert error["error"]["infrastructure"] is True
    with BackgroundHTTPServer(make_navigator("forward"), port=port):
        assert main(argv) == 0
    assert "ran 1, skipped 0 finished" in capsys.readouterr().out
    assert [r["status"] for r in read_episodes(out / EPISODES_FILE).records] == ["ok"]


def test_a_run_that_failed_before_its_first_episode_leaves_a_folder_the_fixed_command_takes(
    tmp_path, capsys, caplog
):
    """The weights are missing: only loading them finds it, after the run folder was made."""
    from vla_bridge.llava_builder import TINY_SIZE, build_llava

    checkpoint = build_llava(tmp_path / "ckpt", TINY_SIZE)
    for weights in checkpoint.glob("*.safetensors*"):
        weights.unlink()
    capsys.readouterr()  # the builder's own output
    out = tmp_path / "run"
    common = ["--variants", "dense,magnitude-2:4", "--episodes", "1", "--max-steps", "20", "--rerun", "off"]
    assert main(["eval", "--navigator", f"hf:{checkpoint}", *common, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no file named model.safetensors" in err and "Traceback" not in err and len(err.splitlines()) == 1
    fixed = ["eval", "--navigator", "py:tests.plugin_navigator:build", *common, "--out", str(out)]
    assert main(fixed) == 0, capsys.readouterr().err
    assert "no episode recorded under its configuration: this run takes it over" in caplog.text
