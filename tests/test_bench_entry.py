"""The benchmarks' command lines refuse a user's mistake in one line (exit status 2) before measuring, and
print a failed navigator server without a traceback (exit status 1)."""

import pytest

from bench.entry import description, run_main
from navsim.run.navigator_server import NavigatorServerError
from scenes.errors import InputError


@pytest.mark.parametrize(
    ("error", "status"),
    [
        (InputError("--thing: bad"), 2),
        (NavigatorServerError("navigator server for variant 'dense' exited; its log ends: --thing: bad"), 1),
    ],
)
def test_run_prints_a_user_error_or_a_failed_server_without_a_traceback(error, status, capsys):
    def main():
        raise error

    with pytest.raises(SystemExit) as exit_:
        run_main(main, "bench.x")
    assert exit_.value.code == status
    assert capsys.readouterr().err == f"bench.x: error: {error}\n"


def test_run_exits_with_mains_status():
    with pytest.raises(SystemExit) as exit_:
        run_main(lambda: {"figures": 1}, "bench.x")
    assert exit_.value.code == 0


def test_description_is_the_whole_first_paragraph():
    assert description("One sentence that\nwraps.\n\n    usage") == "One sentence that wraps."


@pytest.mark.parametrize(
    ("module", "argv"),
    [
        ("bench.episodes", ["--episodes", "0"]),
        ("bench.episodes", ["--workers", "0"]),
        ("bench.study_throughput", ["--episodes", "0"]),
        ("bench.teacher", ["--scenes", "0"]),
    ],
)
def test_counts_below_one_are_refused_by_argparse(module, argv, capsys):
    import importlib

    with pytest.raises(SystemExit) as exit_:
        importlib.import_module(module).main(argv)
    assert exit_.value.code == 2
    assert "expected an integer >= 1, got 0" in capsys.readouterr().err


def test_compress_on_cuda_without_cuda_is_an_input_error(monkeypatch):
    from bench import compress

    monkeypatch.setattr(compress.torch.cuda, "is_available", lambda: False)
    with pytest.raises(InputError, match="no CUDA device"):
        compress.main(["--device", "cuda", "--quick"])


def test_locomotion_with_a_missing_policy_is_an_input_error(tmp_path):
    from bench import locomotion

    with pytest.raises(InputError, match="no such policy file"):
        locomotion.main(["--policy", str(tmp_path / "nosuch.safetensors")])


def test_scenes_builtin_has_a_help_that_writes_nothing(monkeypatch, capsys):
    from scenes import builtin

    monkeypatch.setattr(builtin, "write_builtin", lambda: pytest.fail("--help rewrote the files"))
    with pytest.raises(SystemExit) as exit_:
        builtin.main(["--help"])
    assert exit_.value.code == 0 and "Regenerate" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("module", "argv", "says"),
    [
        ("bench.study_throughput", ["--variants", "wanda-9:4", "--episodes", "1", "--workers", "1"], "9:4"),
        ("bench.episodes", ["--navigator", "nosuch", "--episodes", "1", "--workers", "1"], "unknown"),
    ],
)
def test_a_bad_variant_or_navigator_is_an_input_error_before_any_episode(module, argv, says):
    import importlib

    with pytest.raises(InputError, match=says):
        importlib.import_module(module).main(argv)


RUN_ARGS = ["--episodes", "1", "--workers", "1"]


@pytest.mark.parametrize(
    ("module", "argv", "says"),
    [
        ("bench.study_throughput", [*RUN_ARGS, "--navigator-server", "gpu"], "invalid choice: 'gpu'"),
        ("bench.episodes", [*RUN_ARGS, "--frame-sizes", "128,abc"], "expected an integer, got 'abc'"),
        ("bench.reference", ["--threads", "0"], "expected an integer >= 1, got 0"),
        ("bench.compress", ["--device", "cpu", "--kernels", "cusparse"], "unknown kernel form(s) 'cusparse'"),
    ],
)
def test_bad_option_values_are_refused_by_argparse(module, argv, says, capsys):
    import importlib

    with pytest.raises(SystemExit) as exit_:
        importlib.import_module(module).main(argv)
    assert exit_.value.code == 2
    assert says in capsys.readouterr().err


@pytest.mark.parametrize(
    ("module", "argv", "says"),
    [
        ("bench.study_throughput", ["--variants", "dense", "--rerun", "bogus"], "--rerun must be one of"),
        ("bench.episodes", ["--rerun", "bogus"], "--rerun must be one of"),
        ("bench.study_throughput", ["--variants", ","], "at least one variant"),
    ],
)
def test_a_bad_rerun_mode_or_no_variant_is_an_input_error(module, argv, says):
    import importlib

    with pytest.raises(InputError, match=says):
        importlib.import_module(module).main([*RUN_ARGS, *argv])


def test_study_throughput_refuses_an_out_that_holds_a_run(tmp_path, capsys):
    from bench import study_throughput
    from navsim.run.results import RUN_FILE

    (tmp_path / RUN_FILE).write_text("{}")
    with pytest.raises(SystemExit) as exit_:
        study_throughput.main([*RUN_ARGS, "--variants", "dense", "--out", str(tmp_path)])
    assert exit_.value.code == 2
    assert "holds a run already" in capsys.readouterr().err


def test_a_failed_servers_log_outlives_the_temporary_run_folder(monkeypatch):
    import shutil
    from pathlib import Path

    from bench import study_throughput

    logs = []

    def failing_run(spec, progress):
        logs.append(Path(spec.out) / "dense.log")
        logs[0].write_text("why it failed")
        raise NavigatorServerError(f"navigator server exited; {logs[0]} ends:\nwhy it failed")

    monkeypatch.setattr(study_throughput, "run_eval", failing_run)
    argv = [*RUN_ARGS, "--variants", "dense", "--navigator-server", "cpu", "--rerun", "off"]
    with pytest.raises(NavigatorServerError):
        study_throughput.main(argv)
    assert logs[0].read_text() == "why it failed"
    shutil.rmtree(logs[0].parent)


def test_gpu_counts_default_to_powers_of_two_and_all_of_them():
    from bench.study_throughput import default_counts

    assert [default_counts(n) for n in (1, 2, 6, 8)] == [(1,), (1, 2), (1, 2, 4, 6), (1, 2, 4, 8)]


def test_scaling_efficiency_is_throughput_over_linear_from_the_smallest_count():
    from bench.study_throughput import scaling_efficiency

    assert scaling_efficiency({1: 100.0, 2: 190.0, 8: 680.0}) == pytest.approx({1: 1.0, 2: 0.95, 8: 0.85})
    assert scaling_efficiency({2: 200.0, 4: 300.0}) == pytest.approx({2: 1.0, 4: 0.75})


@pytest.mark.parametrize(
    ("env", "argv", "message"),
    [
        ("", [], "needs GPUs, and PyTorch sees none"),
        ("8000000000,8000000000", ["--gpus", "0,2"], "no GPU 2 here"),
        ("8000000000,8000000000", ["--gpu-counts", "1,4"], "only 2 GPUs to use"),
        ("8000000000", ["--model", "llava-8b-shaped"], r"dense needs 17\.\d\d GiB"),
    ],
)
def test_the_gpu_scaling_study_refuses_what_it_cannot_run_in_one_line(env, argv, message, monkeypatch):
    from bench import study_throughput
    from navsim.run.devices import FAKE_GPUS_ENV

    if env:
        monkeypatch.setenv(FAKE_GPUS_ENV, env)
    else:
        monkeypatch.delenv(FAKE_GPUS_ENV, raising=False)
    with pytest.raises(InputError, match=message):
        study_throughput.main(["--model", "llava-tiny-shaped", "--variants", "dense", *argv])


def test_gpu_counts_must_be_distinct_and_positive(capsys):
    from bench import study_throughput

    with pytest.raises(SystemExit):
        study_throughput.main(["--model", "llava-tiny-shaped", "--gpu-counts", "1,1"])
    assert "expected distinct GPU counts >= 1" in capsys.readouterr().err


def test_the_gpu_scaling_study_refuses_servers_on_the_cpu(monkeypatch):
    from bench import study_throughput
    from navsim.run.devices import FAKE_GPUS_ENV

    monkeypatch.setenv(FAKE_GPUS_ENV, "8000000000")
    with pytest.raises(InputError, match="serves on GPUs"):
        study_throughput.main(["--model", "llava-tiny-shaped", "--navigator-server", "cpu"])
